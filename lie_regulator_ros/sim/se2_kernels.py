"""
The continuous SE(2) closed loop of Theorem 1 on scalars: a whole trajectory compiled.

The plant X' = X mrp(U) (kinematic, U of eq. U_TH), the exosystem's X_d' = mrp(Omega_d)
X_d (eq. ExoSystem, Omega_d(t) = C w(t), integrated in its body form xi_d =
vrp(Ad_{X_d^-1} mrp(Omega_d))) and the internal model delta' (eq. delta_TH), integrated by
the generic RKMK4 scheme of :func:`.integrators.rkmk4_step` on SE(2) x SE(2) x R^m with the
law evaluated in each stage at the measurements y_i = X^-1 X_d y°_i: what
``closed_loop._generic_continuous`` computes with numpy one Python call per stage, here in
one compiled call (:func:`continuous_run`) for the whole trajectory.

* :func:`continuous_run` (compiled, :func:`lie_regulator_ros.lie.jit.jit`): steps 0 .. n
  with the recording, from the stage velocities Omega_d(t_k), Omega_d(t_k + h/2),
  Omega_d(t_k + h) computed beforehand (the exosystem's w(t) is exact, closed form);
* :func:`simulate_se2` (Python): builds those arrays from a Scenario, compiles (timed
  separately) and runs.

test/sim/test_se2_kernels.py checks the whole run against ``_generic_continuous``.
"""

import time
from typing import Tuple

import numpy as np

from ..config import Scenario
from ..control import theorem1_kernels as th1
from ..lie import jit as jit_mod
from ..lie import kernels as vec3
from ..lie import se2_kernels as se2
from ..lie.jit import jit
from . import kernels as sim_kernels

_SIXTH = 1.0 / 6.0


@jit(inline=True)
def field(X: tuple, Xd: tuple, om_d: tuple, delta: np.ndarray, y_ring: np.ndarray,
          y_ref: np.ndarray, weights: np.ndarray, S: np.ndarray, C: np.ndarray, k_p: float,
          k_i: float, y: np.ndarray, delta_dot: np.ndarray) -> tuple:
    """
    Return the body velocities (U, xi_d) of the closed loop and write delta' into delta_dot.

    y_i = X^-1 X_d y°_i (the invariant measurements, Section 2.2) into the scratch y
    (nu, 3); U and delta' from Theorem 1 (:func:`.theorem1_kernels.law`); xi_d =
    vrp(Ad_{X_d^-1} mrp(Omega_d)), the exosystem's right-invariant velocity (eq. ExoSystem)
    in the left-trivialised form of the integrator.
    """
    E = se2.mul(se2.inverse(X), Xd)
    for i in range(y_ring.shape[0]):
        v = vec3.apply(E, (y_ring[i, 0], y_ring[i, 1], y_ring[i, 2]))     # the action X y
        y[i, 0], y[i, 1], y[i, 2] = v[0], v[1], v[2]
    u = th1.law(X, y, delta, S, C, k_p, k_i, weights, y_ref, delta_dot)
    return u, se2.adjoint_inv(Xd, om_d)


@jit
def rkmk4_step(X: tuple, Xd: tuple, delta: np.ndarray, vel: np.ndarray, h: float,
               y_ring: np.ndarray, y_ref: np.ndarray, weights: np.ndarray, S: np.ndarray,
               C: np.ndarray, k_p: float, k_i: float, y: np.ndarray,
               work: np.ndarray) -> tuple:
    """
    Advance (X, X_d, delta) by one RKMK4 step of size h; return (X, X_d), delta in place.

    The scheme of :func:`.integrators.rkmk4_step` with two SE(2) factors: the RK4 tableau
    in the algebra with dexp^-1 truncated after the double commutator
    (:func:`.se2_kernels.dexpinv`), each factor updated as X exp(Theta) (exact
    exponential), delta by classical RK4.  vel (3, 3): Omega_d at t, t + h/2, t + h.
    work: (5, m) scratch (four stage slopes of delta and a stage delta).
    """
    m = delta.shape[0]
    ds = work[4]
    hh = 0.5 * h
    u1, b1 = field(X, Xd, vec3.read3(vel[0], 0), delta, y_ring, y_ref, weights, S, C, k_p,
                   k_i, y, work[0])
    # stages 2, 3, 4 at c = h/2, h/2, h from the last stage's dexp^-1 (both factors) and
    # delta slope; (b + c) kept for the RK4 weights
    du, db = u1, b1
    mid_u, mid_b = u1, b1
    for s in range(1, 4):
        c = h if s == 3 else hh
        ta, tb = vec3.scale(c, du), vec3.scale(c, db)
        for i in range(m):
            ds[i] = delta[i] + c * work[s - 1, i]
        u, b = field(se2.mul(X, se2.exp(ta[0], ta[1], ta[2])),
                     se2.mul(Xd, se2.exp(tb[0], tb[1], tb[2])),
                     vec3.read3(vel[1 if s < 3 else 2], 0), ds, y_ring, y_ref, weights, S, C,
                     k_p, k_i, y, work[s])
        du, db = se2.dexpinv(ta, u), se2.dexpinv(tb, b)
        if s == 1:
            mid_u, mid_b = du, db
        elif s == 2:
            mid_u = (mid_u[0] + du[0], mid_u[1] + du[1], mid_u[2] + du[2])
            mid_b = (mid_b[0] + db[0], mid_b[1] + db[1], mid_b[2] + db[2])
    hs = h * _SIXTH
    tha = (hs * (u1[0] + 2.0 * mid_u[0] + du[0]), hs * (u1[1] + 2.0 * mid_u[1] + du[1]),
           hs * (u1[2] + 2.0 * mid_u[2] + du[2]))
    thb = (hs * (b1[0] + 2.0 * mid_b[0] + db[0]), hs * (b1[1] + 2.0 * mid_b[1] + db[1]),
           hs * (b1[2] + 2.0 * mid_b[2] + db[2]))
    l1, l2, l3, l4 = work[0], work[1], work[2], work[3]
    for i in range(m):
        delta[i] = delta[i] + hs * (l1[i] + 2.0 * (l2[i] + l3[i]) + l4[i])
    return (se2.mul(X, se2.exp(tha[0], tha[1], tha[2])),
            se2.mul(Xd, se2.exp(thb[0], thb[1], thb[2])))


@jit(nogil=True)
def continuous_run(x: np.ndarray, xd: np.ndarray, delta: np.ndarray, vel: np.ndarray,
                   h: float, n: int, every: int, y_ring: np.ndarray, y_ref: np.ndarray,
                   weights: np.ndarray, S: np.ndarray, C: np.ndarray, k_p: float,
                   k_i: float, rec_x: np.ndarray, rec_xd: np.ndarray,
                   rec_delta: np.ndarray) -> None:
    """
    Integrate the Theorem 1 loop on SE(2) from step 0 to n (t_k = k h), recording.

    x, xd (9,): X(0), X_d(0) (row-major), delta (m,): delta(0); all three are overwritten
    with the state at step n.  vel (>= n, 3, 3): Omega_d = C w at t_k, t_k + h/2, t_k + h
    (the stage times of step k).  y_ring, y_ref (nu, 3), weights (nu,): the measurement
    model; S (m, m), C (3, m): the internal model; k_p, k_i: the gains (Theorem 1).  The
    state at k % every == 0 goes to row k // every of rec_x, rec_xd (T, 9) and rec_delta
    (T, m), the state at k = n (if not a multiple of every) to row n // every + 1.
    """
    m = delta.shape[0]
    y = np.empty((y_ring.shape[0], 3))
    work = np.empty((5, m))
    X = vec3.read9(x, 0)
    Xd = vec3.read9(xd, 0)
    for k in range(n + 1):
        if k % every == 0 or k == n:
            row = k // every if k % every == 0 else n // every + 1
            vec3.write(rec_x[row], 0, X)
            vec3.write(rec_xd[row], 0, Xd)
            for i in range(m):
                rec_delta[row, i] = delta[i]
        if k == n:
            break
        X, Xd = rkmk4_step(X, Xd, delta, vel[k], h, y_ring, y_ref, weights, S, C, k_p, k_i,
                           y, work)
    vec3.write(x, 0, X)
    vec3.write(xd, 0, Xd)


def simulate_se2(scenario: Scenario, n: int, dt: float, X0: np.ndarray, X_d0: np.ndarray,
                 delta0: np.ndarray, w_of_t, record_every: int
                 ) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, float]:
    """
    Run the continuous Theorem 1 loop of an SE(2) scenario with :func:`continuous_run`.

    The compiled twin of ``closed_loop._generic_continuous`` (same arguments but progress
    and start): n steps of dt from X0 (..., 3, 3) (a batch runs one compiled call per
    trajectory), X_d0 (3, 3) or (..., 3, 3), delta0 (..., m); w_of_t gives the true
    exosystem's state (``output(C)``, e.g. ``closed_loop._ExactExosystemState``).  The
    gains, the internal model (S, C) and the measurement model (y°, y^r, weights) come from
    ``scenario.regulator``, the true C from ``scenario.exosystem``.  Records at k %
    record_every == 0 and at k = n.

    Returns (X (T, ..., 3, 3), X_d (T, ..., 3, 3), delta (T, ..., m), t (T,), wall_s,
    compile_s): wall_s is the run (velocity tables and the compiled loop), compile_s the
    compilation, or the load from numba's cache, timed on a one-step run on copies.
    """
    if scenario.group.name != 'SE2':
        raise ValueError(f'group: simulate_se2 needs SE2, got {scenario.group.name}')
    n, every = int(n), int(record_every)
    if n < 0 or every < 1:
        raise ValueError(f'n >= 0 and record_every >= 1 required, got {n}, {every}')
    reg = scenario.regulator
    meas, model = reg.measurements, reg.internal_model
    X0 = np.asarray(X0, dtype=float)
    batch = X0.shape[:-2]
    m = model.state_dim
    X0 = np.ascontiguousarray(X0).reshape((-1, 9))
    N = X0.shape[0]
    X_d0 = np.broadcast_to(np.asarray(X_d0, dtype=float), batch + (3, 3)).reshape((N, 9))
    delta0 = np.broadcast_to(np.asarray(delta0, dtype=float), batch + (m,)).reshape((N, m))
    consts = (np.ascontiguousarray(meas.y_ring, dtype=float),
              np.ascontiguousarray(meas.y_ref, dtype=float),
              np.ascontiguousarray(meas.weights, dtype=float),
              np.ascontiguousarray(model.S, dtype=float),
              np.ascontiguousarray(model.C, dtype=float),
              float(reg.gains.k_p), float(reg.gains.k_i))
    h = float(dt)
    T = sim_kernels.record_rows(n, every)
    velocity_at = w_of_t.output(scenario.exosystem.C)

    def warm() -> None:
        # the same argument types on copies: compiles (or loads) before the clock starts
        vel1 = sim_kernels.stage_velocities(velocity_at, 0, 1, h)
        continuous_run(X0[0].copy(), X_d0[0].copy(), delta0[0].copy(), vel1, h, 1, every,
                       *consts, np.empty((2, 9)), np.empty((2, 9)), np.empty((2, m)))

    compile_s = jit_mod.timed(warm)
    start = time.perf_counter()
    vel = sim_kernels.stage_velocities(velocity_at, 0, n, h)
    rec_x = np.empty((T, N, 9))
    rec_xd = np.empty((T, N, 9))
    rec_delta = np.empty((T, N, m))
    for b in range(N):
        x, xd, d = X0[b].copy(), X_d0[b].copy(), delta0[b].copy()
        rx, rxd, rd = np.empty((T, 9)), np.empty((T, 9)), np.empty((T, m))
        continuous_run(x, xd, d, vel, h, n, every, *consts, rx, rxd, rd)
        rec_x[:, b], rec_xd[:, b], rec_delta[:, b] = rx, rxd, rd
    wall = time.perf_counter() - start
    t = np.minimum(np.arange(T) * every, n) * h
    return (rec_x.reshape((T,) + batch + (3, 3)), rec_xd.reshape((T,) + batch + (3, 3)),
            rec_delta.reshape((T,) + batch + (m,)), t, wall, compile_s)
