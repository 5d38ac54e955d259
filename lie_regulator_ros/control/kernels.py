"""
The SO(3) regulator on scalars: Propositions 2 and 3, one compiled step per control period.

One source for every place the SO(3) laws run per sample: the regulator node (through
:meth:`~.regulator.SampledRegulator.step`), the sampled simulator, the continuous
simulator's RKMK4 stages and Monte-Carlo (``sim.kernels``).  It transcribes what the
batched numpy reference computes (:mod:`.so3`, :mod:`.regulator`), on floats and tuples,
compiled by numba (:func:`lie_regulator_ros.lie.jit.jit`); test/control/test_kernels.py
checks it against that reference at random states (hypothesis) to 1e-12.

Layouts (all float64 arrays, so that one call carries everything):

* ``params`` (:data:`P_SIZE`): the law's constants, see :func:`pack_params` in
  :mod:`.regulator`;
* ``refs`` (nu, 4): per direction (w_i, y_i^r);
* ``model`` = (rows, transition), ``G`` (m, 3): per period, ``rows @ delta = [C delta; C S
  delta]``, ``transition @ delta = A delta`` and ``A delta + G beta`` is the exact ZOH update
  delta+ (A = expm(S dt), G = 2 Psi C^T) or, in continuous time, delta' (A = S, G = 2 C^T).
  Both are stored by rows of (column, value) pairs (:func:`sparse_model`), each block as
  wide as its fullest row: the harmonic exosystem's C has three non-zeros per row, S one
  and Phi two, so a product costs a few multiplications per row instead of m;
* ``consts`` (:func:`pack`): all of these in one 2-D array, one block of rows each (params
  in row 0), which :func:`unpack` splits into views without copying;
* the regulator state (:func:`state_size`, m = the rows of the transition block): delta (m),
  attitude (9, row-major), last rate (3), last command (3), steps, has-last-rate,
  has-last-command, the disturbance estimate d_hat (3) (a longer buffer is read up to
  there);
* a step's output (:func:`output_size`): the next state, then the command (3), the cost,
  Omega~ (3), Omega^c (3), saturated, held, defined (Omega~ and Omega^c are: backstepping,
  no hold) (:data:`INFO_SIZE` after the state);
* every state buffer ends with the layout tags (m, n, k) = (m, 3, 3), which the step checks
  before it reads the buffer (a state of another layout is refused, never misread).
"""

import math

import numpy as np

from ..lie import kernels as so3
from ..lie.jit import jit

# params indices
BACKSTEPPING, C_SIGMA, C_GAMMA, C_BETA, K_P, K_I, K_D = 0, 1, 2, 3, 4, 5, 6
CONING, LINEAR_PREDICTION, ANTI_WINDUP, HAS_LIMIT, LIMIT, INERTIA, CC = 7, 8, 9, 10, 11, 14, 23
#: the packed constants' shape: nu, m and the widths of the two sparse model blocks
NU, M, KS, KA = 32, 33, 34, 41
#: disturbance estimate: on/off, k_gamma, per-axis bound (3; inf = none)
DISTURBANCE, K_GAMMA, D_LIMIT = 35, 36, 37
#: the estimator attitude's weight kappa in the attitude used (:func:`measured_attitude`)
ESTIMATOR_GAIN = 40
P_SIZE = 42
#: Entries of a step's output after the next state: command 3, cost, Omega~ 3, Omega^c 3,
#: saturated, held.
INFO_SIZE = 13
# offsets inside the info block
CMD, COST, RATE_ERR, OMEGA_C, SATURATED, HELD, DEFINED = 0, 3, 4, 7, 10, 11, 12
#: Layout tags (m, n, k) at the end of every state buffer.
TAGS = 3


@jit
def state_size(m: int) -> int:
    """Return the length of the SO(3) regulator state (no tags) for an internal model m."""
    return m + 21


@jit
def output_size(m: int) -> int:
    """Return the length of a step's output buffer: state, info block and layout tags."""
    return m + 21 + INFO_SIZE + TAGS


@jit(inline=True)
def write_tags(out: np.ndarray, m: int) -> None:
    """Write the layout tags (m, 3, 3) at the end of a state or output buffer."""
    e = out.shape[0]
    out[e - 3], out[e - 2], out[e - 1] = float(m), 3.0, 3.0


@jit(inline=True)
def tags_ok(state: np.ndarray, m: int) -> bool:
    """Return whether `state` is an SO(3) state buffer of internal-model dimension m."""
    e = state.shape[0]
    return (e >= m + 21 + TAGS and state[e - 3] == m and state[e - 2] == 3.0
            and state[e - 1] == 3.0)


@jit(inline=True)
def law(p: np.ndarray, refs: np.ndarray, R: tuple, y: np.ndarray, rate: tuple,
        D: tuple, cs: tuple, learn: bool, dh: tuple) -> tuple:
    """
    Evaluate Proposition 3 (backstepping) or Proposition 2 (kinematic) at one instant.

    R: attitude (9); y (nu, 3) body directions; rate: Omega (3); D = C delta, the internal
    model's inertial velocity (Delta_TH); cs: the beta-free part of Delta' = C delta', i.e.
    C S delta (the known acceleration for the feedforward baseline); learn=False sets k_I =
    0 (the feedforward baseline learns nothing, beta = 0).  With sigma = sum_i w_i
    (y_i^r x y_i) (= sum w e x y^r), alpha = k_p/2 sigma, M = sum_i w_i (y_i^r)_x (y_i)_x:

    * Omega^c = R^T Delta + alpha (eq. Omega_CoSO3 and the virtual rate of Prop. 3);
    * kinematic: beta = k_I/2 R sigma (eq. beta_CoSO3), command Omega^c;
    * backstepping (eqs. SO3-BS-Gamma, SO3-BS-Beta with the coefficients (c_sigma,
      c_gamma, c_beta) of :data:`.so3.LAW_COEFFICIENTS`): beta = k_I/2 R (sigma + c_beta k_p
      M^T J Omega~), Delta' = cs + 2 C C^T beta, Gamma = Omega x J Omega + J (R^T Delta' -
      Omega x R^T Delta + c_gamma k_p M (Omega~ + alpha)) + c_sigma sigma - k_D Omega~ - dh,
      dh the disturbance estimate d_hat (:func:`disturbance_update`; zeros when off).

    Returns (command, beta, Omega^c, Omega~, cost = 1/2 sum w |y^r - y|^2).
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    D0, D1, D2 = D
    backstepping = p[BACKSTEPPING] != 0.0
    s0 = s1 = s2 = 0.0
    m00 = m01 = m02 = m10 = m11 = m12 = m20 = m21 = m22 = 0.0
    cost = 0.0
    for i in range(refs.shape[0]):
        w, q0, q1, q2 = refs[i, 0], refs[i, 1], refs[i, 2], refs[i, 3]
        y0, y1, y2 = y[i, 0], y[i, 1], y[i, 2]
        s0 += w * (q1 * y2 - q2 * y1)
        s1 += w * (q2 * y0 - q0 * y2)
        s2 += w * (q0 * y1 - q1 * y0)
        e0, e1, e2 = q0 - y0, q1 - y1, q2 - y2
        cost += w * (e0 * e0 + e1 * e1 + e2 * e2)
        if backstepping:
            d = w * (q0 * y0 + q1 * y1 + q2 * y2)
            wy0, wy1, wy2 = w * y0, w * y1, w * y2
            m00 += wy0 * q0 - d
            m01 += wy0 * q1
            m02 += wy0 * q2
            m10 += wy1 * q0
            m11 += wy1 * q1 - d
            m12 += wy1 * q2
            m20 += wy2 * q0
            m21 += wy2 * q1
            m22 += wy2 * q2 - d
    kp = p[K_P]
    a0, a1, a2 = 0.5 * kp * s0, 0.5 * kp * s1, 0.5 * kp * s2
    bd0 = r00 * D0 + r10 * D1 + r20 * D2          # R^T Delta
    bd1 = r01 * D0 + r11 * D1 + r21 * D2
    bd2 = r02 * D0 + r12 * D1 + r22 * D2
    oc = (bd0 + a0, bd1 + a1, bd2 + a2)
    hk = 0.5 * p[K_I] if learn else 0.0
    if not backstepping:
        beta = (hk * (r00 * s0 + r01 * s1 + r02 * s2), hk * (r10 * s0 + r11 * s1 + r12 * s2),
                hk * (r20 * s0 + r21 * s1 + r22 * s2))
        return oc, beta, oc, (0.0, 0.0, 0.0), 0.5 * cost
    j = (p[INERTIA], p[INERTIA + 1], p[INERTIA + 2], p[INERTIA + 3], p[INERTIA + 4],
         p[INERTIA + 5], p[INERTIA + 6], p[INERTIA + 7], p[INERTIA + 8])
    o0, o1, o2 = rate
    x0, x1, x2 = o0 - oc[0], o1 - oc[1], o2 - oc[2]
    jx0 = j[0] * x0 + j[1] * x1 + j[2] * x2
    jx1 = j[3] * x0 + j[4] * x1 + j[5] * x2
    jx2 = j[6] * x0 + j[7] * x1 + j[8] * x2
    cb = p[C_BETA] * kp
    v0 = s0 + cb * (m00 * jx0 + m10 * jx1 + m20 * jx2)
    v1 = s1 + cb * (m01 * jx0 + m11 * jx1 + m21 * jx2)
    v2 = s2 + cb * (m02 * jx0 + m12 * jx1 + m22 * jx2)
    be0 = hk * (r00 * v0 + r01 * v1 + r02 * v2)
    be1 = hk * (r10 * v0 + r11 * v1 + r12 * v2)
    be2 = hk * (r20 * v0 + r21 * v1 + r22 * v2)
    c = (p[CC], p[CC + 1], p[CC + 2], p[CC + 3], p[CC + 4], p[CC + 5], p[CC + 6], p[CC + 7],
         p[CC + 8])
    dd0 = cs[0] + c[0] * be0 + c[1] * be1 + c[2] * be2
    dd1 = cs[1] + c[3] * be0 + c[4] * be1 + c[5] * be2
    dd2 = cs[2] + c[6] * be0 + c[7] * be1 + c[8] * be2
    # R^T Delta' - Omega x R^T Delta + c_gamma k_p M (Omega~ + alpha)
    cg = p[C_GAMMA] * kp
    p0, p1, p2 = x0 + a0, x1 + a1, x2 + a2
    u0 = (r00 * dd0 + r10 * dd1 + r20 * dd2 - (o1 * bd2 - o2 * bd1)
          + cg * (m00 * p0 + m01 * p1 + m02 * p2))
    u1 = (r01 * dd0 + r11 * dd1 + r21 * dd2 - (o2 * bd0 - o0 * bd2)
          + cg * (m10 * p0 + m11 * p1 + m12 * p2))
    u2 = (r02 * dd0 + r12 * dd1 + r22 * dd2 - (o0 * bd1 - o1 * bd0)
          + cg * (m20 * p0 + m21 * p1 + m22 * p2))
    jo0 = j[0] * o0 + j[1] * o1 + j[2] * o2
    jo1 = j[3] * o0 + j[4] * o1 + j[5] * o2
    jo2 = j[6] * o0 + j[7] * o1 + j[8] * o2
    csg, kd = p[C_SIGMA], p[K_D]
    torque = (o1 * jo2 - o2 * jo1 + j[0] * u0 + j[1] * u1 + j[2] * u2 + csg * s0 - kd * x0
              - dh[0],
              o2 * jo0 - o0 * jo2 + j[3] * u0 + j[4] * u1 + j[5] * u2 + csg * s1 - kd * x1
              - dh[1],
              o0 * jo1 - o1 * jo0 + j[6] * u0 + j[7] * u1 + j[8] * u2 + csg * s2 - kd * x2
              - dh[2])
    return torque, (be0, be1, be2), oc, (x0, x1, x2), 0.5 * cost


def sparse(A: np.ndarray) -> np.ndarray:
    """
    Return the rows of A as (column, value) pairs, (rows, 2 k), k the most non-zeros in a row.

    Pairs are in increasing column order and padded with (0, 0.0), so :func:`row_dot` adds
    the same products in the same order as a dense row product (the zeros add nothing).
    The padding keeps the loop bounds fixed (a loop ending at each row's own length is
    slower), so a block should be stored on its own when its rows are sparser than the
    others' (:func:`sparse_model`).
    """
    A = np.asarray(A, dtype=float)
    cols = [np.flatnonzero(row) for row in A]
    k = max(1, max(len(c) for c in cols))
    out = np.zeros((A.shape[0], 2 * k))
    for r, c in enumerate(cols):
        out[r, 0:2 * len(c):2] = c
        out[r, 1:2 * len(c):2] = A[r, c]
    return out


def sparse_model(stacked: np.ndarray) -> tuple:
    """
    Return the internal model's blocks (rows, transition) of stacked = [C; C S; A], sparse.

    rows = :func:`sparse` ([C; C S]) and transition = :func:`sparse` (A), each as wide as
    its own fullest row: A (S or Phi) has one or two non-zeros per row where C has three.
    """
    stacked = np.asarray(stacked, dtype=float)
    return sparse(stacked[:6]), sparse(stacked[6:])


@jit(inline=True)
def row_dot(sp: np.ndarray, r: int, x: np.ndarray) -> float:
    """Return row r of the :func:`sparse` matrix sp times x."""
    acc = 0.0
    for k in range(0, sp.shape[1], 2):
        acc += sp[r, k + 1] * x[int(sp[r, k])]
    return acc


@jit(inline=True)
def model_rows(model: tuple, delta: np.ndarray) -> tuple:
    """Return (C delta, C S delta) from the rows block of `model` (see module doc)."""
    rows = model[0]
    return ((row_dot(rows, 0, delta), row_dot(rows, 1, delta), row_dot(rows, 2, delta)),
            (row_dot(rows, 3, delta), row_dot(rows, 4, delta), row_dot(rows, 5, delta)))


@jit(inline=True)
def model_update(model: tuple, G: np.ndarray, delta: np.ndarray, beta: tuple,
                 innovate: bool, out: np.ndarray) -> None:
    """
    Write A delta + G beta (or A delta without innovation) into out (m,).

    Sampled: the exact zero-order-hold update delta+ = Phi delta + 2 Psi C^T beta of the
    internal model (eq. delta_TH held over the period); continuous: delta' itself.
    """
    transition = model[1]
    for r in range(delta.shape[0]):
        acc = row_dot(transition, r, delta)
        if innovate:
            acc = acc + (G[r, 0] * beta[0] + G[r, 1] * beta[1] + G[r, 2] * beta[2])
        out[r] = acc


@jit(inline=True)
def coning_increment(a: tuple, b: tuple, dt: float, coning: bool) -> tuple:
    """
    Rotation vector of one period from the rates at its two ends.

    coning: dt (a + b)/2 + dt^2/12 a x b (fourth-order Magnus for a rate varying linearly
    from a to b, the rigid body's gyro); else dt b (the rate held over the period).
    """
    if coning:
        h, c = 0.5 * dt, dt * dt / 12.0
        return (h * (a[0] + b[0]) + c * (a[1] * b[2] - a[2] * b[1]),
                h * (a[1] + b[1]) + c * (a[2] * b[0] - a[0] * b[2]),
                h * (a[2] + b[2]) + c * (a[0] * b[1] - a[1] * b[0]))
    return (dt * b[0], dt * b[1], dt * b[2])


@jit(inline=True)
def disturbance_update(p: np.ndarray, dh: tuple, rate_error: tuple, dt: float,
                       innovate: bool) -> tuple:
    """
    Return d_hat after one period: d_hat + dt k_gamma Omega~, clamped per axis to +-limit.

    The exact ZOH update of d_hat' = k_gamma Omega~ (docs/derivations.md, "Constant
    disturbance torque") with Omega~ held over the period; not innovated while the command
    saturates (anti-windup) or on a hold; zeros when the estimate is off.
    """
    if p[DISTURBANCE] == 0.0:
        return (0.0, 0.0, 0.0)
    g = dt * p[K_GAMMA] if innovate else 0.0
    l0, l1, l2 = p[D_LIMIT], p[D_LIMIT + 1], p[D_LIMIT + 2]
    return (min(max(dh[0] + g * rate_error[0], -l0), l0),
            min(max(dh[1] + g * rate_error[1], -l1), l1),
            min(max(dh[2] + g * rate_error[2], -l2), l2))


@jit(inline=True)
def propagate(p: np.ndarray, m: int, state: np.ndarray, rate: tuple, dt: float) -> tuple:
    """Gyro attitude estimate R_k = R_{k-1} exp(increment) (module regulator, item 1)."""
    R = so3.read9(state, m)
    if state[m + 16] == 0.0:
        return R
    inc = coning_increment(so3.read3(state, m + 9), rate, dt, p[CONING] != 0.0)
    return so3.mul(R, so3.exp(inc[0], inc[1], inc[2]))


@jit(inline=True)
def measured_attitude(p: np.ndarray, m: int, state: np.ndarray, Rm: tuple, rate: tuple,
                      dt: float) -> tuple:
    """
    Return the attitude a step uses given an estimator's attitude Rm.

    kappa = 1 (or the first step: initialised from the first estimate): Rm itself; 0 <
    kappa < 1: a complementary filter, the gyro propagation R_p of :func:`propagate`
    corrected by the fraction kappa of the way to Rm, R_p exp(kappa log(R_p^T Rm)): the
    estimator's white error is averaged over about dt / kappa, its slow error kept
    (docs/derivations.md, "Attitude from an estimator").
    """
    kappa = p[ESTIMATOR_GAIN]
    if kappa >= 1.0 or state[m + 16] == 0.0:
        return Rm
    Rp = propagate(p, m, state, rate, dt)
    e = so3.log(so3.mul(so3.transpose(Rp), Rm))
    return so3.mul(Rp, so3.exp(kappa * e[0], kappa * e[1], kappa * e[2]))


@jit
def hold(p: np.ndarray, model: tuple, state: np.ndarray, rate: np.ndarray, dt: float,
         out: np.ndarray) -> None:
    """
    Safe step: zero command, no innovation (delta+ = Phi delta, d_hat kept).

    The gyro attitude is propagated with `rate` if it is finite, else with the last rate;
    the last command is forgotten (no extrapolation across a hold).
    """
    m = model[1].shape[0]
    r = so3.read3(rate, 0)
    valid = math.isfinite(r[0]) and math.isfinite(r[1]) and math.isfinite(r[2])
    if not valid:
        r = so3.read3(state, m + 9)
    has_rate = valid or state[m + 16] != 0.0
    if has_rate:
        R = propagate(p, m, state, r, dt)
    else:
        R = so3.read9(state, m)
    model_update(model, model[1], state[:m], (0.0, 0.0, 0.0), False, out)
    so3.write(out, m, R)
    so3.write(out, m + 9, r)
    so3.write(out, m + 12, (0.0, 0.0, 0.0))
    out[m + 15] = state[m + 15] + 1.0
    out[m + 16] = 1.0 if has_rate else 0.0
    out[m + 17] = 0.0
    so3.write(out, m + 18, so3.read3(state, m + 18))       # d_hat held, not innovated
    n = m + 21
    for k in range(INFO_SIZE):
        out[n + k] = 0.0
    out[n + COST] = math.nan
    out[n + HELD] = 1.0
    write_tags(out, m)


@jit(inline=True)
def command_output(p: np.ndarray, raw: tuple, state: np.ndarray, m: int) -> tuple:
    """
    Return (command sent, saturated): linear prediction, then per-axis saturation.

    Prediction u_k + (u_k - u_{k-1})/2 (the law at mid-period, docs/derivations.md) when
    enabled and a last command exists; saturation to +-limit per axis when configured.
    """
    out = raw
    if p[LINEAR_PREDICTION] != 0.0 and state[m + 17] != 0.0:
        out = (1.5 * raw[0] - 0.5 * state[m + 12], 1.5 * raw[1] - 0.5 * state[m + 13],
               1.5 * raw[2] - 0.5 * state[m + 14])
    if p[HAS_LIMIT] == 0.0:
        return out, False
    l0, l1, l2 = p[LIMIT], p[LIMIT + 1], p[LIMIT + 2]
    saturated = abs(out[0]) > l0 or abs(out[1]) > l1 or abs(out[2]) > l2
    return (min(max(out[0], -l0), l0), min(max(out[1], -l1), l1),
            min(max(out[2], -l2), l2)), saturated


@jit(inline=True)
def unpack(consts: np.ndarray) -> tuple:
    """
    Split :func:`pack` output into (params, refs (nu, 4), model, G (m, 3)): views, no copy.

    Slices of the 2-D array, not reshapes of a 1-D one: a reshape is a helper call per
    block, on every step.
    """
    p = consts[0]
    nu, m, kc, ka = int(p[NU]), int(p[M]), int(p[KS]), int(p[KA])
    a = 1 + nu
    b = a + 6
    c = b + m
    return p, consts[1:a, :4], (consts[a:b, :kc], consts[b:c, :ka]), consts[c:c + m, :3]


def pack(params: np.ndarray, refs: np.ndarray, stacked: np.ndarray,
         G: np.ndarray) -> np.ndarray:
    """
    Return the one constants array of :func:`node_step` (what :func:`unpack` splits).

    stacked: the dense (6 + m, m) matrix; it is stored :func:`sparse_model`.  One block of
    rows per constant, left-aligned and zero-padded to the widest: params (row 0), refs,
    the two model blocks, G.
    """
    rows, transition = sparse_model(stacked)
    blocks = [np.asarray(params, dtype=float)[None], np.asarray(refs, dtype=float), rows,
              transition, np.asarray(G, dtype=float)]
    out = np.zeros((sum(b.shape[0] for b in blocks), max(b.shape[1] for b in blocks)))
    r = 0
    for b in blocks:
        out[r:r + b.shape[0], :b.shape[1]] = b
        r += b.shape[0]
    out[0, NU], out[0, M] = refs.shape[0], stacked.shape[1]
    out[0, KS], out[0, KA] = rows.shape[1], transition.shape[1]
    return out


_NO_ARRAY = np.zeros(0)


@jit(refcount=False)
def node_step(consts: np.ndarray, state: np.ndarray, y: np.ndarray, rate: np.ndarray,
              dt: float, out: np.ndarray) -> int:
    """
    :func:`node_step_ext` without a measured attitude or feedforward: the node's call.

    Six arguments: numba's dispatch cost grows with each argument, and it is the largest
    part of a step.
    """
    return node_step_ext(consts, state, y, rate, dt, _NO_ARRAY, _NO_ARRAY, out)


@jit(inline=True)
def node_step_ext(consts: np.ndarray, state: np.ndarray, y: np.ndarray, rate: np.ndarray,
                  dt: float, attitude: np.ndarray, feed: np.ndarray, out: np.ndarray) -> int:
    """
    :func:`step` with its constants in one array (:func:`pack`): fewer arguments to pass.

    Returns -1 without touching `out` when the shapes do not fit the constants (y not
    (nu, 3), rate not (3,), state not tagged (m, 3, 3), attitude neither empty nor (9,)),
    so the caller can refuse them; else 1 for a step, 0 for a hold.
    """
    p, refs, model, G = unpack(consts)
    m = model[1].shape[0]
    if (y.shape[0] != refs.shape[0] or y.shape[1] != 3 or rate.shape[0] != 3
            or not tags_ok(state, m) or out.shape[0] != m + 21 + INFO_SIZE + TAGS
            or (attitude.shape[0] != 0 and attitude.shape[0] != 9)
            or (feed.shape[0] != 0 and feed.shape[0] != 6)):
        return -1
    return 1 if step(p, refs, model, G, state, y, rate, dt, attitude, feed, out) else 0


@jit
def node_hold(consts: np.ndarray, state: np.ndarray, rate: np.ndarray, dt: float,
              out: np.ndarray) -> int:
    """:func:`hold` with its constants in one array (:func:`pack`); -1 for a bad layout."""
    p, _, model, _ = unpack(consts)
    m = model[1].shape[0]
    if (rate.shape[0] != 3 or not tags_ok(state, m)
            or out.shape[0] != m + 21 + INFO_SIZE + TAGS):
        return -1
    hold(p, model, state, rate, dt, out)
    return 0


@jit(inline=True)
def step(p: np.ndarray, refs: np.ndarray, model: tuple, G: np.ndarray,
         state: np.ndarray, y: np.ndarray, rate: np.ndarray, dt: float,
         attitude: np.ndarray, feed: np.ndarray, out: np.ndarray) -> bool:
    """
    Write one sampled regulator step into out (items 1-3 of the module regulator).

    attitude: (9,) an externally measured attitude replacing the gyro estimate, or an empty
    array; feed: (6,) the known reference velocity and acceleration (feedforward baseline:
    Delta = Omega_d, Delta' = Omega_d', k_I unused, delta held) or an empty array.  A
    non-finite law output takes :func:`hold`.  Returns False when it held.
    """
    m = model[1].shape[0]
    om = so3.read3(rate, 0)
    if attitude.shape[0] == 9:
        R = measured_attitude(p, m, state, so3.read9(attitude, 0), om, dt)
    else:
        R = propagate(p, m, state, om, dt)
    feedforward = feed.shape[0] == 6
    if feedforward:
        D, cs = so3.read3(feed, 0), so3.read3(feed, 3)
    else:
        D, cs = model_rows(model, state[:m])
    # d_hat: the feedforward baseline neither uses nor learns it
    dh = (0.0, 0.0, 0.0) if feedforward else so3.read3(state, m + 18)
    command, beta, omega_c, rate_error, cost = law(p, refs, R, y, om, D, cs, not feedforward,
                                                   dh)
    if not math.isfinite(command[0] + command[1] + command[2] + beta[0] + beta[1] + beta[2]):
        hold(p, model, state, rate, dt, out)
        return False
    sent, saturated = command_output(p, command, state, m)
    innovate = not (saturated and p[ANTI_WINDUP] != 0.0)
    if feedforward:
        for k in range(m):
            out[k] = state[k]
    else:
        model_update(model, G, state[:m], beta, innovate, out)
    if feedforward:
        so3.write(out, m + 18, so3.read3(state, m + 18))
    else:
        so3.write(out, m + 18, disturbance_update(p, dh, rate_error, dt, innovate))
    so3.write(out, m, R)
    so3.write(out, m + 9, om)
    so3.write(out, m + 12, command)
    out[m + 15] = state[m + 15] + 1.0
    out[m + 16] = 1.0
    out[m + 17] = 1.0
    n = m + 21
    so3.write(out, n + CMD, sent)
    out[n + COST] = cost
    so3.write(out, n + RATE_ERR, rate_error)
    so3.write(out, n + OMEGA_C, omega_c)
    out[n + SATURATED] = 1.0 if saturated else 0.0
    out[n + HELD] = 0.0
    out[n + DEFINED] = p[BACKSTEPPING]
    write_tags(out, m)
    return True
