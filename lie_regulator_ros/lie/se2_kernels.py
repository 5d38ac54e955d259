"""
SE(2) on scalars: the group operations of the compiled SE(2) kernels, each defined once.

An element X = [[R, t], [0, 1]] of SE(2) is a 9-tuple of floats (the row-major 3x3
homogeneous matrix), a tangent vector vrp(U) of se(2) a 3-tuple (vx, vy, w) with the
ordering and hat of :mod:`.se2` (mrp(xi) = [[0, -w, vx], [w, 0, vy], [0, 0, 0]], paper
Section 2), and the vectors acted on are homogeneous 3-vectors (points (x, y, 1)).  These
are the scalar twins of the batched numpy reference :mod:`.se2` (``exp``, ``log``,
``inverse``, ``adjoint``, ``project_to_algebra``, Q_g = diag(1, 1, 2)) and of the RKMK4
algebra of :mod:`lie_regulator_ros.sim.integrators` (``commutator``, ``dexpinv``,
``_dexpinv_left``) for a non-SO(3) group, with the same truncation of the dexp^-1 series;
test/sim/test_se2_kernels.py checks each against the reference at random points
(hypothesis) to 1e-12.  They are compiled by :func:`.jit.jit`; with ``NUMBA_DISABLE_JIT=1``
they are plain Python on floats (no float division by zero, no math.sin(inf): guarded).

The 3-vector helpers scale, axpy and rk4_combine of :mod:`.kernels` serve se(2) as well.
"""

import math

from .jit import jit

#: Q_g = D^T D = diag(1, 1, 2) of se(2) in the ordering (vx, vy, w): tr(U^T V) = u^T Q_g v.
Q_DIAG = (1.0, 1.0, 2.0)
_TWELFTH = 1.0 / 12.0


@jit(inline=True)
def _sinc_half(w: float) -> tuple:
    """Return (sin(w/2), cos(w/2), sin(w/2)/(w/2)), exact at w = 0 (as se2._sinc_half)."""
    half = 0.5 * w
    s_half = math.sin(half)
    return s_half, math.cos(half), (s_half / half if half != 0.0 else 1.0)


@jit
def exp(vx: float, vy: float, w: float) -> tuple:
    """
    Return the exponential of mrp(xi), xi = (vx, vy, w), as 9 floats like :func:`.se2.exp`.

    [[R(w), V v], [0, 1]] with V = [[a, -b], [b, a]], a = sin(w)/w, b = (1 - cos w)/w,
    both from q = sin(w/2)/(w/2): a = q cos(w/2), b = q sin(w/2), without cancellation down
    to w = 0 and without a branch other than w = 0 itself.  A non-finite w gives NaN
    (Python's math.sin raises on inf, the compiled one returns NaN: both now agree).
    """
    if not math.isfinite(w):
        nan = math.nan
        return (nan, nan, nan, nan, nan, nan, 0.0, 0.0, 1.0)
    s_half, c_half, q = _sinc_half(w)
    a = q * c_half                  # sin(w) / w
    b = q * s_half                  # (1 - cos w) / w
    c = 1.0 - 2.0 * s_half * s_half
    s = 2.0 * s_half * c_half
    return (c, -s, a * vx - b * vy, s, c, b * vx + a * vy, 0.0, 0.0, 1.0)


@jit
def log(x: tuple) -> tuple:
    """
    Return vrp of the principal logarithm of X, (vx, vy, w), as :func:`.se2.log`.

    w = atan2 of the rotation block in (-pi, pi], v = V^-1 t with V^-1 = [[h, w/2],
    [-w/2, h]], h = (w/2) cot(w/2) = cos(w/2) / (sin(w/2)/(w/2)) (never 0 on (-pi, pi]).
    """
    w = math.atan2(x[3] - x[1], x[0] + x[4])
    if not math.isfinite(w):
        nan = math.nan
        return (nan, nan, nan)
    _, c_half, q = _sinc_half(w)
    h = c_half / q
    half = 0.5 * w
    tx, ty = x[2], x[5]
    return (h * tx + half * ty, h * ty - half * tx, w)


@jit
def mul(a: tuple, b: tuple) -> tuple:
    """
    Return the group product A B of two SE(2) elements (9 floats, row-major).

    [[R_a R_b, R_a t_b + t_a], [0, 1]]: the 3x3 product with the bottom rows (0, 0, 1)
    used, not read (they are exactly (0, 0, 1) in every element of SE(2)).
    """
    a00, a01, a02, a10, a11, a12 = a[0], a[1], a[2], a[3], a[4], a[5]
    b00, b01, b02, b10, b11, b12 = b[0], b[1], b[2], b[3], b[4], b[5]
    return (a00 * b00 + a01 * b10, a00 * b01 + a01 * b11, a00 * b02 + a01 * b12 + a02,
            a10 * b00 + a11 * b10, a10 * b01 + a11 * b11, a10 * b02 + a11 * b12 + a12,
            0.0, 0.0, 1.0)


@jit
def inverse(x: tuple) -> tuple:
    """Return X^-1 = [[R^T, -R^T t], [0, 1]] (9 floats), as :func:`.se2.inverse`."""
    r00, r01, tx, r10, r11, ty = x[0], x[1], x[2], x[3], x[4], x[5]
    return (r00, r10, -(r00 * tx + r10 * ty), r01, r11, -(r01 * tx + r11 * ty),
            0.0, 0.0, 1.0)


@jit
def transpose(a: tuple) -> tuple:
    """Return A^T of a 3x3 matrix given as 9 floats (row-major)."""
    return (a[0], a[3], a[6], a[1], a[4], a[7], a[2], a[5], a[8])


@jit
def adjoint(x: tuple, xi: tuple) -> tuple:
    """
    Return vrp(Ad_X mrp(xi)) = vrp(X mrp(xi) X^-1) = (R v + w (ty, -tx), w).

    The adjoint matrix [[R, (ty, -tx)^T], [0, 0, 1]] of :func:`.se2.adjoint_matrix` applied
    to xi = (v, w).
    """
    vx, vy, w = xi
    return (x[0] * vx + x[1] * vy + w * x[5], x[3] * vx + x[4] * vy - w * x[2], w)


@jit
def adjoint_inv(x: tuple, xi: tuple) -> tuple:
    """
    Return vrp(Ad_{X^-1} mrp(xi)) = vrp(X^-1 mrp(xi) X) = (R^T (v + w J t), w).

    J t = (-ty, tx); the body velocity of a right-invariant (inertial) velocity xi, e.g.
    xi_d = vrp(Ad_{X_d^-1} mrp(Omega_d)) of the exosystem X_d' = mrp(Omega_d) X_d (eq.
    ExoSystem), or Ad_{X^-1} Delta of eq. (U_TH), without forming X^-1.
    """
    w = xi[2]
    u0 = xi[0] - w * x[5]
    u1 = xi[1] + w * x[2]
    return (x[0] * u0 + x[3] * u1, x[1] * u0 + x[4] * u1, w)


@jit
def project_to_algebra(a: tuple) -> tuple:
    """
    Return vrp(P(A)) of any 3x3 A (9 floats): (A_02, A_12, (A_10 - A_01) / 2).

    P = P_se2, the orthogonal projection onto se(2) for tr(A^T B) (paper Section 2), as
    ``se2.vee(se2.project_to_algebra(A))``: translation column, antisymmetric part of the
    rotation block.
    """
    return (a[2], a[5], 0.5 * a[3] - 0.5 * a[1])


@jit
def bracket(a: tuple, b: tuple) -> tuple:
    """
    Return the Lie bracket vrp([mrp(a), mrp(b)]) on se(2), as integrators.commutator.

    [(v_a, w_a), (v_b, w_b)] = (w_a J v_b - w_b J v_a, 0) with J v = (-vy, vx): the
    rotation parts commute.
    """
    return (b[2] * a[1] - a[2] * b[1], a[2] * b[0] - b[2] * a[0], 0.0)


@jit
def dexpinv(th: tuple, xi: tuple) -> tuple:
    """
    Return dexp^-1_{-th}(xi) = xi + 1/2 [th, xi] + 1/12 [th, [th, xi]] on se(2).

    The left-trivialised inverse differential of exp truncated after the double commutator,
    what the generic RKMK4 (integrators.rkmk4_step, ``_dexpinv_left``) computes for a
    non-SO(3) group: with X(t) = X0 exp(Theta(t)), dTheta/dt = dexp^-1_{-Theta}(xi) to
    fourth order.
    """
    c = bracket(th, xi)
    d = bracket(th, c)
    return (xi[0] + 0.5 * c[0] + _TWELFTH * d[0], xi[1] + 0.5 * c[1] + _TWELFTH * d[1],
            xi[2] + 0.5 * c[2] + _TWELFTH * d[2])


@jit
def dexpinv_right(u: tuple, v: tuple) -> tuple:
    """
    Return dexp^-1_u(v) = v - 1/2 [u, v] + 1/12 [u, [u, v]] (Munthe-Kaas' convention).

    The right-trivialised series of integrators.dexpinv, same truncation;
    dexpinv_right(-th, xi) = dexpinv(th, xi).
    """
    c = bracket(u, v)
    d = bracket(u, c)
    return (v[0] - 0.5 * c[0] + _TWELFTH * d[0], v[1] - 0.5 * c[1] + _TWELFTH * d[1],
            v[2] - 0.5 * c[2] + _TWELFTH * d[2])
