"""
Structure-preserving 4th-order integrators on a product of matrix Lie groups and R^p.

The state is ``(Xs, z)``: ``Xs`` a tuple of K group elements X_j of shape (..., n_j, n_j)
(one per factor, each described by a ``MatrixLieGroup`` of :mod:`lie_regulator_ros.lie`)
and ``z`` a Euclidean part of shape (..., p) (p may be 0). Everything is batched over the
leading axes ``...``; no Python loop runs over the batch.

A vector field is *left-trivialised*: ``field(t, Xs, z) -> (xis, zdot)`` returns for each
factor a body velocity ``xi_j`` (..., k_j), meaning dX_j/dt = X_j hat(xi_j), and
``zdot`` (..., p). A right-invariant equation dX/dt = hat(u) X is passed as
xi = Ad_{X^-1} u (i.e. ``adjoint_matrix(inverse(X)) @ u``).

Every group update is X <- X exp(Theta) with an exact exponential, so X stays in its group
to round-off for any number of steps (no re-orthonormalisation anywhere).

Methods (both 4th order, 4 field evaluations per step):

* ``rkmk4`` -- Runge-Kutta-Munthe-Kaas with the classical RK4 tableau in the algebra.
  With X(t) = X0 exp(Theta(t)), dX/dt = X hat(xi) gives
  dTheta/dt = dexp^-1_{-Theta}(xi) = xi + 1/2 [Theta, xi] + 1/12 [Theta, [Theta, xi]] + ...
  (left-trivialised form of Munthe-Kaas' dexp^-1_u(v) = v - 1/2 [u, v] + 1/12 [u, [u, v]]);
  the series truncated after the double commutator is enough for order 4.
* ``cf4`` -- the commutator-free method of Celledoni, Marthinsen and Owren (2003), here in
  its left-trivialised (mirrored) form: five exponentials per step, no commutators.

``rkmk4`` is the default (:data:`DEFAULT_METHOD`). Measured when it was chosen: both have
order 4.00 +- 0.02 and the same classical RK4 update of the R^p part; their cost on the SO(3)
fast path is equal within the timing noise (RKMK4: 4 exponentials + 3 dexp^-1 series of
two cross products, CF4: 5 exponentials). Which one is more accurate depends on the problem,
by less than a factor 2: CF4 by 15-45 % on slowly rotating kinematic / closed-loop tests,
RKMK4 by 10-40 % once the rotation per step is large (|Omega| dt >= 0.25 rad, tumbling
bodies, random exp(ta) exp(tb) with |a|, |b| ~ 10). RKMK4 is kept as default for that
coarse-step regime (sampled plants at dt = 1e-2 with fast manoeuvres); CF4 is selectable
(``method='cf4'``) and has no commutators, which makes it cheaper on generic groups whose
products are expensive (e.g. batched SE(3)).

Two families of step functions are provided:

* generic, any matrix groups: :func:`rkmk4_step`, :func:`cf4_step`, with
  ``field(t, Xs, z) -> (xis, zdot)`` and ``Xs``/``xis`` tuples;
* an SO(3) fast path for the common case of several rotations (plant R, reference R_d)
  plus R^p: :func:`so3_rkmk4_step`, :func:`so3_cf4_step`. There the rotations are stacked
  in one array ``R`` (..., K, 3, 3) and ``field(t, R, z) -> (omega, zdot)`` returns the
  stacked body angular velocities ``omega`` (..., K, 3), so each stage costs a handful of
  batched numpy calls (Rodrigues' formula, exact to round-off down to angle 0).
"""

import math
from typing import Callable, Protocol, Sequence, Tuple, Union

import numpy as np

__all__ = [
    'DEFAULT_METHOD',
    'GENERIC_STEPS',
    'GroupField',
    'GroupLike',
    'SO3Field',
    'SO3_STEPS',
    'cf4_step',
    'commutator',
    'dexpinv',
    'integrate',
    'rkmk4_step',
    'so3_cf4_step',
    'so3_exp',
    'so3_rkmk4_step',
]


class GroupLike(Protocol):
    """
    What the integrators need from a group: a ``MatrixLieGroup`` satisfies it.

    ``hat`` (..., k) -> (..., n, n), ``vee`` (..., n, n) -> (..., k) and ``exp``
    (..., k) -> (..., n, n). If ``name == 'SO3'`` the commutator is the cross product.
    """

    name: str
    hat: Callable[[np.ndarray], np.ndarray]
    vee: Callable[[np.ndarray], np.ndarray]
    exp: Callable[[np.ndarray], np.ndarray]


#: Generic vector field: ``(t, Xs, z) -> (xis, zdot)``, Xs[j] (..., n_j, n_j),
#: xis[j] (..., k_j), z and zdot (..., p).
GroupField = Callable[[float, Tuple[np.ndarray, ...], np.ndarray],
                      Tuple[Sequence[np.ndarray], np.ndarray]]

#: SO(3) fast-path vector field: ``(t, R, z) -> (omega, zdot)``, R (..., K, 3, 3),
#: omega (..., K, 3) with dR_j/dt = R_j hat(omega_j), z and zdot (..., p).
SO3Field = Callable[[float, np.ndarray, np.ndarray], Tuple[np.ndarray, np.ndarray]]

DEFAULT_METHOD: str = 'rkmk4'

_SIXTH = 1.0 / 6.0
_TWELFTH = 1.0 / 12.0
_EYE3 = np.eye(3)
_EYE3.setflags(write=False)
# hat(v) = (v[..., _HAT_IDX] * _HAT_SGN).reshape(..., 3, 3), row-major:
# [[0, -v3, v2], [v3, 0, -v1], [-v2, v1, 0]] (cheaper than a matmul for large batches).
_HAT_IDX = np.array([0, 2, 1, 2, 0, 0, 1, 0, 0])
_HAT_SGN = np.array([0.0, -1.0, 1.0, 1.0, 0.0, -1.0, -1.0, 1.0, 0.0])
_HAT_SGN.setflags(write=False)
_HAT_IDX.setflags(write=False)
_OUT_A = np.array([0, 0, 0, 1, 1, 1, 2, 2, 2])
_OUT_B = np.array([0, 1, 2, 0, 1, 2, 0, 1, 2])
_OUT_A.setflags(write=False)
_OUT_B.setflags(write=False)
_EYE9 = _EYE3.reshape(9).copy()
_EYE9.setflags(write=False)
_I1 = np.array([1, 2, 0])
_I2 = np.array([2, 0, 1])
_I1.setflags(write=False)
_I2.setflags(write=False)
# sin(x)/x is evaluated at max(x, _TINY): exactly 1 in floating point below ~1e-8.
_TINY = 1e-300
# From this many entries of R (384 rotations) the flat SO(3) kernels are used.
_FLAT_MIN_SIZE = 384 * 9


# --------------------------------------------------------------------------- algebra


def _is_so3(group: GroupLike) -> bool:
    return getattr(group, 'name', None) == 'SO3'


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., _I1] * b[..., _I2] - a[..., _I2] * b[..., _I1]


def commutator(group: GroupLike, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """
    Return the Lie bracket in coordinates, vee([hat(u), hat(v)]); (..., k) -> (..., k).

    For SO(3) (``group.name == 'SO3'``) this is the cross product u x v.
    """
    if _is_so3(group):
        return _cross(np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64))
    uu = group.hat(u)
    vv = group.hat(v)
    return group.vee(uu @ vv - vv @ uu)


def dexpinv(group: GroupLike, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """
    Return dexp^-1_u(v) truncated for 4th order: v - 1/2 [u, v] + 1/12 [u, [u, v]].

    Munthe-Kaas' (right-trivialised) convention: d/dt exp(u) = dexp_u(du/dt) exp(u).
    Shapes: u, v (..., k) -> (..., k). The omitted terms are O(|u|^4 |v|).
    The left-trivialised integrators use dexp^-1_{-Theta}.
    """
    c1 = commutator(group, u, v)
    return v - 0.5 * c1 + _TWELFTH * commutator(group, u, c1)


def _dexpinv_left(group: GroupLike, theta: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """dexp^-1_{-theta}(xi) = xi + 1/2 [theta, xi] + 1/12 [theta, [theta, xi]] (truncated)."""
    if _is_so3(group):
        c1 = _cross(theta, xi)
        return xi + 0.5 * c1 + _TWELFTH * _cross(theta, c1)
    # in matrix form: two hats, four products and one vee
    u = group.hat(theta)
    v = group.hat(xi)
    c1 = u @ v - v @ u
    return group.vee(v + 0.5 * c1 + _TWELFTH * (u @ c1 - c1 @ u))


# --------------------------------------------------------------------------- generic steps


def _right_mul_exp(groups: Sequence[GroupLike], xs: Sequence[np.ndarray],
                   thetas: Sequence[np.ndarray]) -> Tuple[np.ndarray, ...]:
    return tuple(x @ g.exp(th) for g, x, th in zip(groups, xs, thetas))


def rkmk4_step(field: GroupField, t: float, Xs: Sequence[np.ndarray], z: np.ndarray,
               dt: float, groups: Sequence[GroupLike]) -> Tuple[Tuple[np.ndarray, ...],
                                                                np.ndarray]:
    """
    Advance ``(Xs, z)`` from t to t + dt by RKMK4 on G_1 x ... x G_K x R^p.

    With no group factor this is exactly the classical RK4 method.

    Parameters
    ----------
    field
        ``field(t, Xs, z) -> (xis, zdot)``, left-trivialised body velocities
        xis[j] (..., k_j) (dX_j/dt = X_j hat(xi_j)) and zdot (..., p).
    t
        Current time.
    Xs
        K group elements, Xs[j] of shape (..., n_j, n_j); K may be 0.
    z
        Euclidean state (..., p); p may be 0.
    dt
        Step size.
    groups
        K group objects (``MatrixLieGroup`` or anything with hat, vee, exp).

    Returns
    -------
    ``(Xs_new, z_new)`` with the shapes of the input; Xs_new[j] = Xs[j] exp(Theta_j).

    """
    h = float(dt)
    hh = 0.5 * h
    xs = tuple(Xs)
    xi1, k1 = field(t, xs, z)
    th2 = [hh * x for x in xi1]
    xi2, k2 = field(t + hh, _right_mul_exp(groups, xs, th2), z + hh * k1)
    d2 = [_dexpinv_left(g, a, x) for g, a, x in zip(groups, th2, xi2)]
    th3 = [hh * d for d in d2]
    xi3, k3 = field(t + hh, _right_mul_exp(groups, xs, th3), z + hh * k2)
    d3 = [_dexpinv_left(g, a, x) for g, a, x in zip(groups, th3, xi3)]
    th4 = [h * d for d in d3]
    xi4, k4 = field(t + h, _right_mul_exp(groups, xs, th4), z + h * k3)
    d4 = [_dexpinv_left(g, a, x) for g, a, x in zip(groups, th4, xi4)]
    hs = h * _SIXTH
    theta = [hs * (a + 2.0 * (b + c) + d) for a, b, c, d in zip(xi1, d2, d3, d4)]
    z_new = z + hs * (k1 + 2.0 * (k2 + k3) + k4)
    return _right_mul_exp(groups, xs, theta), z_new


def cf4_step(field: GroupField, t: float, Xs: Sequence[np.ndarray], z: np.ndarray,
             dt: float, groups: Sequence[GroupLike]) -> Tuple[Tuple[np.ndarray, ...],
                                                              np.ndarray]:
    """
    Advance ``(Xs, z)`` from t to t + dt by the commutator-free CF4 method.

    Same arguments and return value as :func:`rkmk4_step`. Left-trivialised form of
    Celledoni-Marthinsen-Owren's 4th-order method (F_i = xi at stage i)::

        X2 = X exp(h/2 F1)            X3 = X exp(h/2 F2)
        X4 = X2 exp(h (F3 - F1/2))
        X+ = X exp(h (F1/4 + F2/6 + F3/6 - F4/12)) exp(h (-F1/12 + F2/6 + F3/6 + F4/4))

    and the classical RK4 update of z. Five exponentials per factor, no commutators.
    """
    h = float(dt)
    hh = 0.5 * h
    xs = tuple(Xs)
    xi1, k1 = field(t, xs, z)
    x2 = _right_mul_exp(groups, xs, [hh * a for a in xi1])
    xi2, k2 = field(t + hh, x2, z + hh * k1)
    xi3, k3 = field(t + hh, _right_mul_exp(groups, xs, [hh * a for a in xi2]), z + hh * k2)
    x4 = _right_mul_exp(groups, x2, [h * c - hh * a for a, c in zip(xi1, xi3)])
    xi4, k4 = field(t + h, x4, z + h * k3)
    hs = h * _SIXTH
    hq = 0.25 * h
    ht = h * _TWELFTH
    th_a = [hq * a + hs * (b + c) - ht * d for a, b, c, d in zip(xi1, xi2, xi3, xi4)]
    th_b = [hq * d + hs * (b + c) - ht * a for a, b, c, d in zip(xi1, xi2, xi3, xi4)]
    x_half = _right_mul_exp(groups, xs, th_a)
    z_new = z + hs * (k1 + 2.0 * (k2 + k3) + k4)
    return _right_mul_exp(groups, x_half, th_b), z_new


# --------------------------------------------------------------------------- SO(3) fast path
#
# Two equivalent kernel pairs (exponential, dexp^-1 series), equal to round-off:
# the "matrix" pair builds hat(v) and hat(v)^2 as (..., 3, 3) matrices (fewest numpy calls,
# fastest for small batches); the "flat" pair works on (..., 9) rows and cross products and
# avoids small stacked matmuls (about 25 % faster from a few hundred rotations on).


def _so3_coeffs(v: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return (theta^2, sin(theta)/theta, (1 - cos theta)/theta^2), each (...), for v (..., 3).

    Both coefficients come from q = sin(theta/2)/(theta/2) (exactly 1 in floating point for
    theta below ~1e-8), so there is no cancellation and no branch near theta = 0.
    """
    th2 = np.vecdot(v, v)
    half = np.sqrt(0.25 * th2)
    hm = np.maximum(half, _TINY)
    q = np.sin(hm) / hm
    return th2, q * np.cos(half), 0.5 * q * q


def _exp_matrix(v: np.ndarray) -> Tuple[tuple, np.ndarray]:
    """Matrix kernel: ((hat(v), hat(v)^2), exp(hat(v))); v (..., 3) -> (..., 3, 3)."""
    t1 = (v[..., _HAT_IDX] * _HAT_SGN).reshape(v.shape[:-1] + (3, 3))
    t2 = t1 @ t1
    _, a, b = _so3_coeffs(v)
    return (t1, t2), a[..., None, None] * t1 + b[..., None, None] * t2 + _EYE3


def _dexp_matrix(v: np.ndarray, aux: tuple, xi: np.ndarray) -> np.ndarray:
    """Matrix kernel of xi + 1/2 v x xi + 1/12 v x (v x xi); aux from :func:`_exp_matrix`."""
    t1, t2 = aux
    return xi + ((0.5 * t1 + _TWELFTH * t2) @ xi[..., None])[..., 0]


def _exp_flat(v: np.ndarray) -> Tuple[tuple, np.ndarray]:
    """Flat kernel: ((), exp(hat(v))), Rodrigues (1 - b t^2) I + a hat(v) + b v v^T."""
    th2, a, b = _so3_coeffs(v)
    e9 = a[..., None] * (v[..., _HAT_IDX] * _HAT_SGN)
    e9 += b[..., None] * (v[..., _OUT_A] * v[..., _OUT_B])
    e9 += (1.0 - b * th2)[..., None] * _EYE9
    return (), e9.reshape(v.shape[:-1] + (3, 3))


def _dexp_flat(v: np.ndarray, aux: tuple, xi: np.ndarray) -> np.ndarray:
    """Flat kernel of xi + 1/2 v x xi + 1/12 v x (v x xi) (two cross products)."""
    c1 = _cross(v, xi)
    return xi + 0.5 * c1 + _TWELFTH * _cross(v, c1)


def _so3_kernels(r: np.ndarray) -> tuple:
    """Pick the (exp, dexp^-1) kernel pair for the stacked rotations r (..., K, 3, 3)."""
    if r.size >= _FLAT_MIN_SIZE:
        return _exp_flat, _dexp_flat
    return _exp_matrix, _dexp_matrix


def so3_exp(v: np.ndarray) -> np.ndarray:
    """
    Return exp(hat(v)) in SO(3) by Rodrigues' formula; (..., 3) -> (..., 3, 3).

    Unchecked kernel of the SO(3) fast path (``lie.so3.exp`` is the public one); the
    coefficients sin(t)/t and (1 - cos t)/t^2 are exact to round-off down to t = 0.
    """
    v = np.asarray(v, dtype=np.float64)
    kernel = _exp_flat if v.size >= _FLAT_MIN_SIZE // 3 else _exp_matrix
    return kernel(v)[1]


def so3_rkmk4_step(field: SO3Field, t: float, R: np.ndarray, z: np.ndarray,
                   dt: float) -> Tuple[np.ndarray, np.ndarray]:
    """
    Advance ``(R, z)`` from t to t + dt by RKMK4 on SO(3)^K x R^p (fast path).

    Equal (to round-off) to :func:`rkmk4_step` with K SO(3) factors. Cost: 4 field
    evaluations, 4 Rodrigues exponentials and 4 batched 3x3 products per step.

    Parameters
    ----------
    field
        ``field(t, R, z) -> (omega, zdot)`` with omega (..., K, 3) the body angular
        velocities, dR_j/dt = R_j hat(omega_j), and zdot (..., p).
    t
        Current time.
    R
        K stacked rotations, shape (..., K, 3, 3).
    z
        Euclidean state (..., p); p may be 0.
    dt
        Step size.

    Returns
    -------
    ``(R_new, z_new)``, shapes (..., K, 3, 3) and (..., p).

    """
    exp_k, dexp_k = _so3_kernels(R)
    h = float(dt)
    hh = 0.5 * h
    w1, k1 = field(t, R, z)
    th = hh * w1
    aux, e = exp_k(th)
    w2, k2 = field(t + hh, R @ e, z + hh * k1)
    d2 = dexp_k(th, aux, w2)
    th = hh * d2
    aux, e = exp_k(th)
    w3, k3 = field(t + hh, R @ e, z + hh * k2)
    d3 = dexp_k(th, aux, w3)
    th = h * d3
    aux, e = exp_k(th)
    w4, k4 = field(t + h, R @ e, z + h * k3)
    d4 = dexp_k(th, aux, w4)
    hs = h * _SIXTH
    e = exp_k(hs * (w1 + 2.0 * (d2 + d3) + d4))[1]
    return R @ e, z + hs * (k1 + 2.0 * (k2 + k3) + k4)


def so3_cf4_step(field: SO3Field, t: float, R: np.ndarray, z: np.ndarray,
                 dt: float) -> Tuple[np.ndarray, np.ndarray]:
    """
    Advance ``(R, z)`` from t to t + dt by CF4 on SO(3)^K x R^p (fast path).

    Same arguments and return value as :func:`so3_rkmk4_step`; same scheme as
    :func:`cf4_step` (4 field evaluations, 5 exponentials and 5 products per step).
    """
    exp_k = _so3_kernels(R)[0]
    h = float(dt)
    hh = 0.5 * h
    w1, k1 = field(t, R, z)
    r2 = R @ exp_k(hh * w1)[1]
    w2, k2 = field(t + hh, r2, z + hh * k1)
    w3, k3 = field(t + hh, R @ exp_k(hh * w2)[1], z + hh * k2)
    w4, k4 = field(t + h, r2 @ exp_k(h * w3 - hh * w1)[1], z + h * k3)
    hs = h * _SIXTH
    hq = 0.25 * h
    ht = h * _TWELFTH
    mid = hs * (w2 + w3)
    ea = exp_k(hq * w1 + mid - ht * w4)[1]
    eb = exp_k(hq * w4 + mid - ht * w1)[1]
    return (R @ ea) @ eb, z + hs * (k1 + 2.0 * (k2 + k3) + k4)


#: Generic step functions by method name (signature of :func:`rkmk4_step`).
GENERIC_STEPS = {'rkmk4': rkmk4_step, 'cf4': cf4_step}
#: SO(3) fast-path step functions by method name (signature of :func:`so3_rkmk4_step`).
SO3_STEPS = {'rkmk4': so3_rkmk4_step, 'cf4': so3_cf4_step}


def integrate(step: Callable, field: Callable, t0: float,
              X: Union[np.ndarray, Tuple[np.ndarray, ...]], z: np.ndarray, dt: float,
              n_steps: int) -> Tuple[Union[np.ndarray, Tuple[np.ndarray, ...]], np.ndarray]:
    """
    Apply ``step(field, t, X, z, dt)`` ``n_steps`` times from t0; return final (X, z).

    ``step`` is an SO(3) fast-path step (X the stacked rotations (..., K, 3, 3)) or a
    generic step with its groups bound, e.g. ``functools.partial(rkmk4_step,
    groups=groups)`` (X a tuple). Times are t0 + i dt (no accumulated round-off).
    """
    n = int(n_steps)
    if n < 0 or n != n_steps:
        raise ValueError(f'n_steps: must be a non-negative integer, got {n_steps!r}')
    h = float(dt)
    if not math.isfinite(h):
        raise ValueError(f'dt: must be finite, got {dt!r}')
    t0 = float(t0)
    for i in range(n):
        X, z = step(field, t0 + i * h, X, z, h)
    return X, z
