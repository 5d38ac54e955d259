"""
The SO(3) plant, reference and closed loops on scalars: whole trajectories compiled.

One source, compiled by numba (:func:`lie_regulator_ros.lie.jit.jit`), for

* the per-sample steps the nodes call once per period: the rigid body
  (:func:`rigid_body_step`, RKMK4 with the torque held, eq. of :func:`.plants.step_rigid_body`),
  the kinematic plant (:func:`kinematic_step`, X exp(dt v)) and the exosystem's X_d
  (:func:`reference_step`, fourth-order Magnus with w exact at the Gauss nodes);
* the sampled-data closed loop (:func:`sampled_run`): measurement, the regulator step of
  ``control.kernels`` (the node's), plant and reference, recorded, in one call;
* the continuous closed loop (:func:`continuous_chunk`): the RKMK4 scheme of
  :func:`.integrators.so3_rkmk4_step` on (R, R_d, Omega, delta) with the law in the stages,
  for N trajectories in parallel over every core (prange), metrics computed in the loop.

The batched numpy transcription (:mod:`.plants`, :mod:`.integrators`, :mod:`.components`'
generic path, ``control.so3``) is the reference these are tested against
(test/sim/test_kernels.py, to 1e-12 per step).  Layout of a continuous trajectory's state
row z: R (9), R_d (9), Omega (3), delta (m).
"""

import math

import numpy as np

from ..control import kernels as reg
from ..lie import kernels as so3
from ..lie.jit import jit, prange

_SQRT3_12 = math.sqrt(3.0) / 12.0


def record_rows(n: int, every: int) -> int:
    """Return the number of recorded samples of an n-step run: k % every == 0, plus k = n."""
    return n // every + 1 + (1 if n % every else 0)


#: Steps of stage velocities built per numpy call (bounds the complex temporaries).
_VELOCITY_CHUNK = 4096


def stage_velocities(velocity_at, k0: int, k1: int, dt: float) -> np.ndarray:
    """
    Return Omega_d at the RKMK4 stage times t_k, t_k + dt/2, t_k + dt of steps k0 .. k1 - 1.

    velocity_at(times) is the exact reference velocity C w(t) (e.g.
    ``closed_loop._ExactExosystemState.output(C)``); shape (k1 - k0, 3, k), C-contiguous.
    t_k = k dt and t_k + dt as a step computes them (not (k + 1) dt), so the velocity is
    evaluated at the same floats as a stage-by-stage loop.
    """
    def at(a: int, b: int) -> np.ndarray:
        tk = np.arange(a, b) * dt
        return velocity_at(np.stack([tk, tk + 0.5 * dt, tk + dt], axis=1))

    parts = [at(a, min(k1, a + _VELOCITY_CHUNK)) for a in range(k0, k1, _VELOCITY_CHUNK)]
    return np.ascontiguousarray(np.concatenate(parts) if parts else at(k0, k0))


@jit(inline=True)
def omega_dot(o: tuple, g: tuple, j: np.ndarray, ji: np.ndarray) -> tuple:
    """Euler's equation Omega' = (Gamma - Omega x J^T Omega) J^-T (the reference's order)."""
    o0, o1, o2 = o
    jo0 = o0 * j[0] + o1 * j[3] + o2 * j[6]
    jo1 = o0 * j[1] + o1 * j[4] + o2 * j[7]
    jo2 = o0 * j[2] + o1 * j[5] + o2 * j[8]
    x0 = g[0] - (o1 * jo2 - o2 * jo1)
    x1 = g[1] - (o2 * jo0 - o0 * jo2)
    x2 = g[2] - (o0 * jo1 - o1 * jo0)
    return (x0 * ji[0] + x1 * ji[3] + x2 * ji[6], x0 * ji[1] + x1 * ji[4] + x2 * ji[7],
            x0 * ji[2] + x1 * ji[5] + x2 * ji[8])


@jit
def rigid_body_step(R: tuple, omega: tuple, torque: tuple, dt: float, j: np.ndarray,
                    ji: np.ndarray, substeps: int) -> tuple:
    """
    Advance R' = R hat(Omega), J Omega' = -Omega x J Omega + Gamma over dt, torque held.

    RKMK4 in ``substeps`` equal steps: the rotation's velocity is Omega itself, so each
    stage needs Euler's equation and one dexp^-1 correction.  j, ji: J and J^-1 (9,).
    """
    h = dt / substeps
    hh, hs = 0.5 * h, h / 6.0
    for _ in range(substeps):
        o = omega
        k1 = omega_dot(o, torque, j, ji)
        w2 = so3.axpy(o, hh, k1)
        k2 = omega_dot(w2, torque, j, ji)
        d2 = so3.dexpinv(so3.scale(hh, o), w2)
        w3 = so3.axpy(o, hh, k2)
        k3 = omega_dot(w3, torque, j, ji)
        d3 = so3.dexpinv(so3.scale(hh, d2), w3)
        w4 = so3.axpy(o, h, k3)
        k4 = omega_dot(w4, torque, j, ji)
        d4 = so3.dexpinv(so3.scale(h, d3), w4)
        th = so3.rk4_combine(hs, o, d2, d3, d4)
        R = so3.mul(R, so3.exp(th[0], th[1], th[2]))
        inc = so3.rk4_combine(hs, k1, k2, k3, k4)
        omega = (o[0] + inc[0], o[1] + inc[1], o[2] + inc[2])
    return R, omega


@jit
def kinematic_step(R: tuple, v: tuple, dt: float) -> tuple:
    """Advance X' = X hat(v) over dt with v held: X exp(dt v) (exact)."""
    return so3.mul(R, so3.exp(dt * v[0], dt * v[1], dt * v[2]))


@jit
def reference_step(X: tuple, w: np.ndarray, stacked: np.ndarray, h: float, substeps: int,
                   w_out: np.ndarray) -> tuple:
    """
    Advance the exosystem X_d' = hat(C w) X_d, w' = S w by `substeps` steps of size h.

    stacked = [C Phi(c1 h); C Phi(c2 h); Phi(h)] with the Gauss nodes c = 1/2 -+ sqrt(3)/6:
    the velocity a_i = C w(t + c_i h) is exact, X_d advances by exp(Omega) X_d with Omega =
    h/2 (a1 + a2) + sqrt(3)/12 h^2 (a2 x a1) (fourth-order Magnus), w by Phi(h) exactly.
    Writes w(t + substeps h) into w_out; returns X_d.
    """
    m = w.shape[0]
    for i in range(m):
        w_out[i] = w[i]
    tmp = np.empty(m)
    c = _SQRT3_12 * h * h
    hh = 0.5 * h
    for _ in range(substeps):
        p0 = p1 = p2 = q0 = q1 = q2 = 0.0
        for k in range(m):
            wk = w_out[k]
            p0 += stacked[0, k] * wk
            p1 += stacked[1, k] * wk
            p2 += stacked[2, k] * wk
            q0 += stacked[3, k] * wk
            q1 += stacked[4, k] * wk
            q2 += stacked[5, k] * wk
        for r in range(m):
            acc = 0.0
            for k in range(m):
                acc += stacked[6 + r, k] * w_out[k]
            tmp[r] = acc
        for r in range(m):
            w_out[r] = tmp[r]
        X = so3.mul(so3.exp(hh * (p0 + q0) + c * (q1 * p2 - q2 * p1),
                            hh * (p1 + q1) + c * (q2 * p0 - q0 * p2),
                            hh * (p2 + q2) + c * (q0 * p1 - q1 * p0)), X)
    return X


@jit
def plant_step(X: np.ndarray, rate: np.ndarray, command: np.ndarray, dt: float,
               j: np.ndarray, ji: np.ndarray, substeps: int, rigid: bool, X_out: np.ndarray,
               rate_out: np.ndarray) -> None:
    """
    Advance one vehicle held at `command` over dt, on arrays: the plant node's call.

    X (9,) row-major, rate and command (3,); rigid body (:func:`rigid_body_step`, rate =
    Omega) or kinematic plant (:func:`kinematic_step`, rate = the command applied).  Writes
    X_out (9,) and rate_out (3,).
    """
    R = so3.read9(X, 0)
    u = so3.read3(command, 0)
    if rigid:
        R, om = rigid_body_step(R, so3.read3(rate, 0), u, dt, j, ji, substeps)
    else:
        R, om = kinematic_step(R, u, dt), u
    so3.write(X_out, 0, R)
    so3.write(rate_out, 0, om)


@jit
def body_frame(X: np.ndarray, inertial: np.ndarray, out: np.ndarray) -> None:
    """Write R^T d_i for every inertial direction d_i (rows of inertial) into out (nu, 3)."""
    R = so3.read9(X, 0)
    for i in range(inertial.shape[0]):
        v = so3.apply_transpose(R, so3.read3(inertial[i], 0))
        out[i, 0], out[i, 1], out[i, 2] = v[0], v[1], v[2]


@jit
def reference_advance(X: np.ndarray, w: np.ndarray, stacked: np.ndarray, h: float,
                      substeps: int, X_out: np.ndarray, w_out: np.ndarray) -> None:
    """:func:`reference_step` on arrays (X (9,) in, X_out (9,) out): the exosystem node's call."""
    so3.write(X_out, 0, reference_step(so3.read9(X, 0), w, stacked, h, substeps, w_out))


@jit(inline=True)
def body_directions(R: tuple, Rd: tuple, y_ring: np.ndarray, out: np.ndarray) -> None:
    """Write y_i = R^T R_d y°_i (eq. of the measurements y_i = X^-1 X_d y°_i) into out."""
    for i in range(y_ring.shape[0]):
        d = so3.apply(Rd, (y_ring[i, 0], y_ring[i, 1], y_ring[i, 2]))
        v = so3.apply_transpose(R, d)
        out[i, 0], out[i, 1], out[i, 2] = v[0], v[1], v[2]


@jit(inline=True)
def imu_rate(om: tuple, noise: tuple, offset: tuple) -> tuple:
    """
    Return the rate the vehicle's IMU reports (:mod:`.sensors`): Omega + noise + offset.

    noise: the white gyro noise; offset: the gyro bias (raw gyro) or the estimator's
    residual bias (bias-corrected rate).
    """
    return (om[0] + noise[0] + offset[0], om[1] + noise[1] + offset[1],
            om[2] + noise[2] + offset[2])


@jit(inline=True)
def attitude_estimate(R: tuple, eps: tuple) -> tuple:
    """
    Return (R_est, q_est): the estimator attitude R exp(eps) (:mod:`.sensors`).

    q_est (x, y, z, w) is the quaternion it is sent as, R_est that quaternion's rotation:
    what a regulator reading the quaternion sees, bit for bit.
    """
    q = so3.to_quaternion(so3.mul(R, so3.exp(eps[0], eps[1], eps[2])))
    return so3.from_quaternion(q[0], q[1], q[2], q[3]), q


@jit
def plant_sense(X: np.ndarray, rate: np.ndarray, noise: np.ndarray, offset: np.ndarray,
                eps: np.ndarray, rate_out: np.ndarray, q_out: np.ndarray) -> None:
    """:func:`imu_rate` and :func:`attitude_estimate` on arrays: the plant node's call."""
    so3.write(rate_out, 0, imu_rate(so3.read3(rate, 0), so3.read3(noise, 0),
                                    so3.read3(offset, 0)))
    _, q = attitude_estimate(so3.read9(X, 0), so3.read3(eps, 0))
    q_out[0], q_out[1], q_out[2], q_out[3] = q


@jit(nogil=True)
def sampled_run(consts: np.ndarray, gs: np.ndarray, ps: np.ndarray, rd: np.ndarray,
                w: np.ndarray, ref_stacked: np.ndarray, y_ring: np.ndarray, j: np.ndarray,
                ji: np.ndarray, rigid: bool, substeps: int, k0: int, k1: int, n: int,
                dt: float, noise_y: np.ndarray, noise_rate: np.ndarray,
                offsets: np.ndarray, eps: np.ndarray, use_estimate: bool,
                disturbance: np.ndarray, every: int, rec: np.ndarray) -> None:
    """
    Run periods k0 .. k1 - 1 (and k = n when k1 = n) of the sampled-data loop of the nodes.

    Per period k: y = R^T R_d y° (+ noise_y[k - k0]), rate = Omega (+ noise_rate[k - k0])
    (+ offsets[k - k0], the gyro bias or the estimator's residual bias: :func:`imu_rate`),
    the estimator attitude R exp(eps[k - k0]) (:func:`attitude_estimate`) given to the
    regulator when use_estimate, the regulator step of ``control.kernels`` (state gs),
    then the plant held at the command plus the disturbance torque (3,) over dt and the
    reference advanced by dt.  The states are updated in place: gs (the regulator's),
    ps = (R (9), Omega (3)), rd = R_d (9), w.  Rows of rec (at k % every == 0
    and k = n; row k // every, the last row for k = n): t, X (9), X_d (9), rate (3), delta
    (m), w (m_w), command (3), Omega^c (3), the regulator's attitude after its step (9).
    Noise, offset and eps arrays are empty when there is none.
    """
    p, refs, model, G = reg.unpack(consts)
    m = model[1].shape[0]
    mw = w.shape[0]
    nu = y_ring.shape[0]
    y = np.empty((nu, 3))
    rate = np.empty(3)
    L = reg.state_size(m)
    out = np.empty(reg.output_size(m))
    no_array = np.empty(0)
    att = np.empty(9)
    zero = (0.0, 0.0, 0.0)
    dist = so3.read3(disturbance, 0)
    w_next = np.empty(mw)
    R = so3.read9(ps, 0)
    om = (ps[9], ps[10], ps[11])
    Rd = so3.read9(rd, 0)
    last = k1 if k1 < n else n + 1
    for k in range(k0, last):
        body_directions(R, Rd, y_ring, y)
        if noise_y.shape[0] > 0:
            for i in range(nu):
                for a in range(3):
                    y[i, a] += noise_y[k - k0, 3 * i + a]
        i = k - k0
        rate[0], rate[1], rate[2] = imu_rate(
            om, so3.read3(noise_rate[i], 0) if noise_rate.shape[0] > 0 else zero,
            so3.read3(offsets[i], 0) if offsets.shape[0] > 0 else zero)
        if use_estimate:
            R_est, _ = attitude_estimate(R, so3.read3(eps[i], 0) if eps.shape[0] > 0
                                         else zero)
            so3.write(att, 0, R_est)
            reg.step(p, refs, model, G, gs, y, rate, dt, att, no_array, out)
        else:
            reg.step(p, refs, model, G, gs, y, rate, dt, no_array, no_array, out)
        cmd = (out[L + reg.CMD], out[L + reg.CMD + 1], out[L + reg.CMD + 2])
        if k % every == 0 or k == n:
            r = rec[k // every if k % every == 0 else n // every + 1]
            r[0] = k * dt
            so3.write(r, 1, R)
            so3.write(r, 10, Rd)
            so3.write(r, 19, om)
            r[22:22 + m] = gs[:m]
            r[22 + m:22 + m + mw] = w
            o = 22 + m + mw
            so3.write(r, o, cmd)
            if p[reg.BACKSTEPPING] != 0.0 and out[L + reg.HELD] == 0.0:
                r[o + 3:o + 6] = out[L + reg.OMEGA_C:L + reg.OMEGA_C + 3]
            else:
                r[o + 3:o + 6] = np.nan
            r[o + 6:o + 15] = out[m:m + 9]
        if k == n:
            break
        gs[:L] = out[:L]
        if rigid:
            R, om = rigid_body_step(R, om, (cmd[0] + dist[0], cmd[1] + dist[1],
                                            cmd[2] + dist[2]), dt, j, ji, substeps)
        else:
            R = kinematic_step(R, cmd, dt)
            om = cmd
        Rd = reference_step(Rd, w, ref_stacked, dt, 1, w_next)
        w[:] = w_next
    so3.write(ps, 0, R)
    so3.write(ps, 9, om)
    so3.write(rd, 0, Rd)


@jit(inline=True)
def continuous_field(p: np.ndarray, refs: np.ndarray, model: tuple, G: np.ndarray,
                     y_ring: np.ndarray, j: np.ndarray, ji: np.ndarray, rigid: bool,
                     R: tuple, Rd: tuple, om: tuple, delta: np.ndarray, y: np.ndarray,
                     delta_dot: np.ndarray) -> tuple:
    """
    Return (xi_R, Omega', Omega^c) of the closed loop and write delta' into delta_dot.

    The law (Proposition 3, or 2 for a kinematic plant) at the true state, continuous-time
    internal model (model = [C; C S] and S, :func:`..control.kernels.sparse_model`; G = 2
    C^T); rigid body: xi_R =
    Omega, Omega' = J^-1 (Gamma - Omega x J Omega); kinematic: xi_R = Omega^c.  Omega^c =
    R^T C delta + k_p/2 sigma is the virtual rate the metric |Omega - Omega^c| uses
    (:func:`metrics`).  y: (nu, 3) scratch.  (The reference's own velocity R_d^T Omega_d
    is in :func:`reference_stages`.)
    """
    body_directions(R, Rd, y_ring, y)
    D, cs = reg.model_rows(model, delta)
    rate = om if rigid else (0.0, 0.0, 0.0)
    command, beta, oc, _, _ = reg.law(p, refs, R, y, rate, D, cs, True, (0.0, 0.0, 0.0))
    reg.model_update(model, G, delta, beta, True, delta_dot)
    if not rigid:
        return command, (0.0, 0.0, 0.0), oc
    o0, o1, o2 = om
    jo0 = j[0] * o0 + j[1] * o1 + j[2] * o2
    jo1 = j[3] * o0 + j[4] * o1 + j[5] * o2
    jo2 = j[6] * o0 + j[7] * o1 + j[8] * o2
    g0 = command[0] - (o1 * jo2 - o2 * jo1)
    g1 = command[1] - (o2 * jo0 - o0 * jo2)
    g2 = command[2] - (o0 * jo1 - o1 * jo0)
    return om, (ji[0] * g0 + ji[1] * g1 + ji[2] * g2, ji[3] * g0 + ji[4] * g1 + ji[5] * g2,
                ji[6] * g0 + ji[7] * g1 + ji[8] * g2), oc


@jit(nogil=True)
def reference_stages(Rd0: np.ndarray, vel: np.ndarray, h: float, out: np.ndarray) -> None:
    """
    Integrate the exosystem's X_d' = hat(Omega_d) X_d by RKMK4, keeping its stage values.

    The R_d part of the closed loop's RKMK4 scheme (:func:`rkmk4_step`), the same for every
    trajectory of a batch (R_d(0) and Omega_d(t) are shared), so it is computed once:
    out[k, s] (s = 0 .. 3) is R_d at the four stages of step k, out[K, 0] R_d after the
    last of the K = len(vel) steps; vel (K, 3, 3) is Omega_d at t_k, t_k + h/2, t_k + h.
    """
    Rd = so3.read9(Rd0, 0)
    hh, hs = 0.5 * h, h / 6.0
    for k in range(vel.shape[0]):
        b1 = so3.apply_transpose(Rd, so3.read3(vel[k, 0], 0))     # xi_d = R_d^T Omega_d
        so3.write(out[k, 0], 0, Rd)
        db, mid = b1, b1
        for s in range(1, 4):                   # the stage scheme of rkmk4_step
            c = h if s == 3 else hh
            tb = so3.scale(c, db)
            Rs = so3.mul(Rd, so3.exp(tb[0], tb[1], tb[2]))
            so3.write(out[k, s], 0, Rs)
            db = so3.dexpinv(tb, so3.apply_transpose(Rs, so3.read3(vel[k, 1 if s < 3 else 2],
                                                                   0)))
            if s == 1:
                mid = db
            elif s == 2:
                mid = (mid[0] + db[0], mid[1] + db[1], mid[2] + db[2])
        thb = (hs * (b1[0] + 2.0 * mid[0] + db[0]), hs * (b1[1] + 2.0 * mid[1] + db[1]),
               hs * (b1[2] + 2.0 * mid[2] + db[2]))
        Rd = so3.mul(Rd, so3.exp(thb[0], thb[1], thb[2]))
    so3.write(out[vel.shape[0], 0], 0, Rd)


@jit(inline=True)
def rkmk4_stages(p: np.ndarray, refs: np.ndarray, model: tuple, G: np.ndarray,
                 y_ring: np.ndarray, j: np.ndarray, ji: np.ndarray, rigid: bool,
                 ref2: tuple, ref3: tuple, ref4: tuple, R: tuple, om: tuple,
                 delta: np.ndarray, a1: tuple, k1: tuple, h: float, y: np.ndarray,
                 work: np.ndarray) -> tuple:
    """
    Finish one RKMK4 step of (R, Omega, delta) from its first stage; return (R, Omega).

    The RK4 tableau in the algebra with the left-trivialised dexp^-1 of :mod:`..lie.kernels`
    (the scheme of :func:`.integrators.so3_rkmk4_step`), the update X exp(theta).  The
    first stage (a1, k1, and delta' in work[0]) is :func:`continuous_field` at the step's
    start, which the caller has evaluated (its Omega^c also gives the metrics there);
    ref2 .. ref4: R_d at stages 2 to 4 (:func:`reference_stages`).  delta is advanced in
    place; work: (5, m) scratch (four stage slopes and a stage delta).
    """
    m = delta.shape[0]
    ds = work[4]
    hh = 0.5 * h
    # stages 2, 3, 4 at c = h/2, h/2, h: theta = c dexp^-1 of the last stage, Omega and
    # delta advanced by c times the last stage's slope; (b + c) kept for the RK4 weights
    da, k = a1, k1
    mid_a, mid_k = a1, k1
    for s in range(1, 4):
        c = h if s == 3 else hh
        th = so3.scale(c, da)
        for i in range(m):
            ds[i] = delta[i] + c * work[s - 1, i]
        Rd = ref2 if s == 1 else ref3 if s == 2 else ref4
        a, k, _ = continuous_field(p, refs, model, G, y_ring, j, ji, rigid,
                                   so3.mul(R, so3.exp(th[0], th[1], th[2])), Rd,
                                   so3.axpy(om, c, k), ds, y, work[s])
        da = so3.dexpinv(th, a)
        if s == 1:
            mid_a, mid_k = da, k
        elif s == 2:
            mid_a = (mid_a[0] + da[0], mid_a[1] + da[1], mid_a[2] + da[2])
            mid_k = (mid_k[0] + k[0], mid_k[1] + k[1], mid_k[2] + k[2])
    hs = h / 6.0
    tha = (hs * (a1[0] + 2.0 * mid_a[0] + da[0]), hs * (a1[1] + 2.0 * mid_a[1] + da[1]),
           hs * (a1[2] + 2.0 * mid_a[2] + da[2]))
    if rigid:
        om = (om[0] + hs * (k1[0] + 2.0 * mid_k[0] + k[0]),
              om[1] + hs * (k1[1] + 2.0 * mid_k[1] + k[1]),
              om[2] + hs * (k1[2] + 2.0 * mid_k[2] + k[2]))
    for i in range(m):
        delta[i] = delta[i] + hs * (work[0, i] + 2.0 * (work[1, i] + work[2, i]) + work[3, i])
    return so3.mul(R, so3.exp(tha[0], tha[1], tha[2])), om


@jit
def rkmk4_step(p: np.ndarray, refs: np.ndarray, model: tuple, G: np.ndarray,
               y_ring: np.ndarray, j: np.ndarray, ji: np.ndarray, rigid: bool,
               ref: np.ndarray, ref_next: np.ndarray, z: np.ndarray, h: float, y: np.ndarray,
               work: np.ndarray) -> None:
    """
    Advance one trajectory z = (R, R_d, Omega, delta) by one RKMK4 step of size h, in place.

    :func:`continuous_field` at the start, then :func:`rkmk4_stages`; the reference's stage
    values ref (4, 9) and next value ref_next (9,) come from :func:`reference_stages`.
    work: (5, m) scratch.
    """
    R = so3.read9(z, 0)
    om = (z[18], z[19], z[20])
    delta = z[21:]
    a1, k1, _ = continuous_field(p, refs, model, G, y_ring, j, ji, rigid, R,
                                 so3.read9(ref[0], 0), om, delta, y, work[0])
    R, om = rkmk4_stages(p, refs, model, G, y_ring, j, ji, rigid, so3.read9(ref[1], 0),
                         so3.read9(ref[2], 0), so3.read9(ref[3], 0), R, om, delta, a1, k1,
                         h, y, work)
    so3.write(z, 0, R)
    so3.write(z, 9, so3.read9(ref_next, 0))
    so3.write(z, 18, om)


@jit(inline=True)
def metrics(xr_inv: np.ndarray, rigid: bool, R: tuple, Rd: tuple, om: tuple, oc: tuple,
            delta: np.ndarray, w_rec: np.ndarray, row: int) -> tuple:
    """
    Return (tr(I - R_e), |Omega - Omega^c|, |w - delta|) of one state.

    R_e = R^T R_d X_r^-1; Omega^c = R^T C delta + k_p/2 sigma (from :func:`continuous_field`
    at this state; NaN for a kinematic plant); w = w_rec[row], the exosystem's state at
    that instant.
    """
    E = so3.mul(so3.mul((R[0], R[3], R[6], R[1], R[4], R[7], R[2], R[5], R[8]), Rd),
                so3.read9(xr_inv, 0))
    att = 3.0 - (E[0] + E[4] + E[8])
    rerr = math.nan
    if rigid:
        x0, x1, x2 = om[0] - oc[0], om[1] - oc[1], om[2] - oc[2]
        rerr = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    acc = 0.0
    for i in range(min(delta.shape[0], w_rec.shape[1])):
        d = w_rec[row, i] - delta[i]
        acc += d * d
    return att, rerr, math.sqrt(acc)


@jit(nogil=True, refcount=False, contract=True)
def trajectory(p: np.ndarray, refs: np.ndarray, model: tuple, G: np.ndarray,
               y_ring: np.ndarray, j: np.ndarray, ji: np.ndarray, rigid: bool,
               xr_inv: np.ndarray, ref: np.ndarray, w_rec: np.ndarray, k0: int, k1: int,
               n: int, dt: float, every: int, Z: np.ndarray, b: int, met: np.ndarray,
               states: np.ndarray, work: np.ndarray, y: np.ndarray) -> None:
    """
    Advance trajectory b of Z from step k0 to k1 of n, recording (:func:`continuous_chunk`).

    The state lives in local values for the whole chunk (R and Omega as floats, delta in a
    scratch array) and Z[b] is written once at the end, so a step touches no shared memory
    but the read-only constants and its metrics; ref: the flat stage values (4 x 9 per step).
    """
    m = Z.shape[1] - 21
    delta = work[5]
    for i in range(m):
        delta[i] = Z[b, 21 + i]
    R = so3.read9(Z[b], 0)
    om = (Z[b, 18], Z[b, 19], Z[b, 20])
    Rd = R
    for k in range(k0, k1 + 1):
        o = 36 * (k - k0)
        Rd = so3.read9(ref, o)
        a1, s1, oc = continuous_field(p, refs, model, G, y_ring, j, ji, rigid, R, Rd, om,
                                      delta, y, work[0])
        if k % every == 0 or k == n:
            row = k // every if k % every == 0 else (n // every) + 1
            a, r, e = metrics(xr_inv, rigid, R, Rd, om, oc, delta, w_rec, row)
            met[row, b, 0], met[row, b, 1], met[row, b, 2] = a, r, e
            if states.shape[0] > 0:
                so3.write(states[row, b], 0, R)
                so3.write(states[row, b], 9, Rd)
                so3.write(states[row, b], 18, om)
                for i in range(m):
                    states[row, b, 21 + i] = delta[i]
        if k == k1:
            break
        R, om = rkmk4_stages(p, refs, model, G, y_ring, j, ji, rigid, so3.read9(ref, o + 9),
                             so3.read9(ref, o + 18), so3.read9(ref, o + 27), R, om, delta,
                             a1, s1, dt, y, work)
    so3.write(Z[b], 0, R)
    so3.write(Z[b], 9, Rd)
    so3.write(Z[b], 18, om)
    for i in range(m):
        Z[b, 21 + i] = delta[i]


@jit(parallel=True, nogil=True)
def continuous_chunk(p: np.ndarray, refs: np.ndarray, model: tuple, G: np.ndarray,
                     y_ring: np.ndarray, j: np.ndarray, ji: np.ndarray, rigid: bool,
                     xr_inv: np.ndarray, ref: np.ndarray, w_rec: np.ndarray, k0: int, k1: int,
                     n: int, dt: float, every: int, Z: np.ndarray, met: np.ndarray,
                     states: np.ndarray) -> None:
    """
    Advance N trajectories Z (N, 21 + m) from step k0 to k1 of n, in parallel, recording.

    ref (k1 - k0 + 1, 4, 9): the shared reference's stage values (:func:`reference_stages`
    from the R_d of step k0); w_rec (T, m) the exosystem
    state at the recorded instants (k % every == 0 and k = n); met (T, N, 3) receives the
    metrics of :func:`metrics` there and states (T, N, 21 + m), if not empty, the states.
    One parallel iteration runs one whole trajectory (:func:`trajectory`).
    """
    flat = ref.reshape(ref.size)
    m = Z.shape[1] - 21
    for b in prange(Z.shape[0]):
        work = np.empty((6, m))
        y = np.empty((y_ring.shape[0], 3))
        trajectory(p, refs, model, G, y_ring, j, ji, rigid, xr_inv, flat, w_rec, k0, k1, n,
                   dt, every, Z, b, met, states, work, y)
