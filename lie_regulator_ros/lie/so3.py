"""
The special orthogonal group SO(3) and its algebra so(3) (paper Sections 2 and 4).

Tangent ordering: v = (w1, w2, w3) = Omega, and ``hat(Omega)`` is Omega_x of the paper::

    Omega_x = [[  0, -w3,  w2],
               [ w3,   0, -w1],
               [-w2,  w1,   0]]

so that Omega_x a = Omega ^ a (``wedge``, the cross product). Q_g = D^T D = 2 I_3, i.e.
tr(Omega_x^T Lambda_x) = 2 Omega^T Lambda.

exp is Rodrigues' formula, log its closed-form inverse (principal branch, angle in [0, pi]),
numerically safe near the identity and near angle pi. All functions are batched over
leading axes ``...`` and do not validate their input (use :func:`check_element` /
:func:`check_tangent`).
"""

import functools
from typing import Tuple

import numpy as np
from numpy.typing import ArrayLike

from . import base
from . import kernels

__all__ = [
    'DUPLICATION',
    'GROUP',
    'MATRIX_DIM',
    'Q',
    'TANGENT_DIM',
    'act',
    'adjoint',
    'adjoint_matrix',
    'check_element',
    'check_tangent',
    'exp',
    'hat',
    'identity',
    'inverse',
    'log',
    'matrix_to_quaternion',
    'project_to_algebra',
    'quaternion_to_matrix',
    'vee',
    'wedge',
]

MATRIX_DIM: int = 3
TANGENT_DIM: int = 3

# Above this cos(angle) threshold the axis is read from the antisymmetric part of R,
# below it (angle > 2 pi / 3) from the symmetric part, which stays accurate up to pi.
_COS_SYMMETRIC_BRANCH = -0.5


def _basis() -> np.ndarray:
    """Return the basis E_i = (e_i)_x of so(3), shape (3, 3, 3)."""
    e = np.zeros((3, 3, 3))
    for i, (j, k) in enumerate(((2, 1), (0, 2), (1, 0))):
        e[i, j, k] = 1.0
        e[i, k, j] = -1.0
    return e


_BASIS = _basis()
_HAT = base.hat_map_from_basis(_BASIS)     # (3, 9)
_VEE = base.vee_map_from_basis(_BASIS)     # (9, 3), entries 0, +-1/2
_EYE9 = np.eye(3).reshape(9)


def hat(w: ArrayLike) -> np.ndarray:
    """Return Omega_x (mrp in the paper) of w = Omega; (..., 3) -> (..., 3, 3)."""
    w = np.asarray(w, dtype=np.float64)
    return (w @ _HAT).reshape(w.shape[:-1] + (3, 3))


def vee(u: ArrayLike) -> np.ndarray:
    """
    Return vrp(U) (vrp in the paper); (..., 3, 3) -> (..., 3).

    Computed from the antisymmetric part, so vee(A) = vrp(P_so3(A)) for any 3x3 A and
    vee(hat(w)) = w exactly.
    """
    u = np.asarray(u, dtype=np.float64)
    return u.reshape(u.shape[:-2] + (9,)) @ _VEE


def wedge(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """
    Return a ^ b (the paper's wedge, the cross product); (..., 3), (..., 3) -> (..., 3).

    Satisfies (a ^ b)_x = b a^T - a b^T.
    """
    b = np.asarray(b, dtype=np.float64)
    return (hat(a) @ b[..., None])[..., 0]


def _sinc_half(theta: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (sin(t/2), cos(t/2), sin(t/2)/(t/2)) for t >= 0, exact at t = 0."""
    half = 0.5 * theta
    s_half = np.sin(half)
    zero = half == 0.0
    return s_half, np.cos(half), s_half / (half + zero) + zero


def _exp_coefficients(theta: np.ndarray) -> Tuple[np.ndarray, ...]:
    """Return (sin t / t, (1 - cos t) / t^2, cos t, sin(t/2) / (t/2), cos(t/2)) for t >= 0."""
    s_half, c_half, sinc_half = _sinc_half(theta)
    return (sinc_half * c_half, 0.5 * sinc_half * sinc_half, 1.0 - 2.0 * s_half * s_half,
            sinc_half, c_half)


def _rodrigues(w: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Return c I + a w_x + b w w^T, shape (..., 3, 3)."""
    bw = b[..., None] * w
    r = ((a[..., None] * w) @ _HAT + c[..., None] * _EYE9
         + (bw[..., :, None] * w[..., None, :]).reshape(w.shape[:-1] + (9,)))
    return r.reshape(w.shape[:-1] + (3, 3))


def exp(w: ArrayLike) -> np.ndarray:
    """
    Return the matrix exponential of Omega_x by Rodrigues' formula; (..., 3) -> (..., 3, 3).

    R = cos(t) I + sin(t)/t Omega_x + (1 - cos(t))/t^2 Omega Omega^T with t = |Omega|; the
    coefficients are computed from sin(t/2)/(t/2), without cancellation, down to t = 0.
    """
    w = np.asarray(w, dtype=np.float64)
    theta = np.sqrt(np.einsum('...i,...i->...', w, w))
    a, b, c, _, _ = _exp_coefficients(theta)
    return _rodrigues(w, a, b, c)


def log(r: ArrayLike) -> np.ndarray:
    """
    Return vrp of the principal logarithm of R, the rotation vector; (..., 3, 3) -> (..., 3).

    The angle t = atan2(|s|, (tr R - 1)/2) in [0, pi] with s = vrp((R - R^T)/2) = sin(t) a.
    For t <= 2 pi / 3 the result is s t / sin(t) (exact near t = 0); above, the unit axis a
    is the dominant column of (R + R^T)/2 - cos(t) I = (1 - cos t) a a^T, signed so that
    a . s >= 0 (if s vanishes exactly, e.g. R = diag(1, -1, -1), where both signs are valid,
    the largest-magnitude component of a is positive).
    """
    r = np.asarray(r, dtype=np.float64)
    s = vee(r)
    sin_t = np.sqrt(np.einsum('...i,...i->...', s, s))
    cos_t = 0.5 * (r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2] - 1.0)
    cos_t = np.minimum(np.maximum(cos_t, -1.0), 1.0)
    theta = np.arctan2(sin_t, cos_t)
    zero = sin_t == 0.0
    # t / sin(t) (= 1 at t = 0; values at sin t = 0, t = pi are replaced below).
    w = (theta / (sin_t + zero) + zero)[..., None] * s
    near_pi = cos_t < _COS_SYMMETRIC_BRANCH
    if near_pi.any():
        sym = 0.5 * (r + np.swapaxes(r, -1, -2))
        onehot = (np.arange(3) == np.argmax(np.diagonal(sym, axis1=-2, axis2=-1), axis=-1)[
            ..., None]).astype(np.float64)
        # Column k of sym minus cos(t) e_k, with k the largest diagonal entry: (1 - cos t) a a_k.
        col = (sym @ onehot[..., None])[..., 0] - cos_t[..., None] * onehot
        norm = np.sqrt(np.einsum('...i,...i->...', col, col))
        axis = col / (norm + (norm == 0.0))[..., None]
        sign = 1.0 - 2.0 * (np.einsum('...i,...i->...', axis, s) < 0.0)
        w_pi = (sign * theta)[..., None] * axis
        w = np.where(near_pi[..., None], w_pi, w)
    return w


def inverse(r: ArrayLike) -> np.ndarray:
    """Return R^-1 = R^T; (..., 3, 3) -> (..., 3, 3)."""
    return np.swapaxes(np.asarray(r, dtype=np.float64), -1, -2).copy()


def adjoint(r: ArrayLike, u: ArrayLike) -> np.ndarray:
    """Return Ad_R U = R U R^T (Ad in the paper); (..., 3, 3), (..., 3, 3) -> (..., 3, 3)."""
    r = np.asarray(r, dtype=np.float64)
    return r @ np.asarray(u, dtype=np.float64) @ np.swapaxes(r, -1, -2)


def adjoint_matrix(r: ArrayLike) -> np.ndarray:
    """Return the matrix of Ad_R on vrp coordinates, which is R itself; (..., 3, 3)."""
    return np.array(r, dtype=np.float64, copy=True)


def project_to_algebra(a: ArrayLike) -> np.ndarray:
    """Return P_so3(A) = (A - A^T)/2 (P_g in the paper); (..., 3, 3) -> (..., 3, 3)."""
    a = np.asarray(a, dtype=np.float64)
    return 0.5 * (a - np.swapaxes(a, -1, -2))


act = base.act                  # left action (X, y) -> X y on R^n


identity = functools.partial(base.identity_matrix, 3)   # identity(batch_shape)


def check_tangent(v: ArrayLike, name: str = 'v') -> np.ndarray:
    """Validate Omega of shape (..., 3) (finite) and return it as a float64 array."""
    return base.check_tangent(v, TANGENT_DIM, name)


def check_element(r: ArrayLike, name: str = 'X', tol: float = 1e-6) -> np.ndarray:
    """
    Validate R in SO(3) and return it as a float64 array of shape (..., 3, 3).

    Checks the shape, finiteness, max |R^T R - I| <= tol (entrywise) and det R > 0;
    raises ValueError naming ``name``.
    """
    r = base.check_shape(r, (3, 3), name)
    base.check_finite(r, name)
    base.check_rotation_block(r, name, tol, 'SO(3)')
    return r


DUPLICATION, Q, GROUP = base.group_from_module('SO3', globals(), _BASIS)


def matrix_to_quaternion(r: ArrayLike) -> tuple[float, float, float, float]:
    """
    Return the unit quaternion (x, y, z, w), w >= 0, of one rotation (Shepperd's method).

    r: (3, 3), or its 9 entries row-major.  The scalar kernel :func:`.kernels.to_quaternion`
    (the simulator's own conversion, so that the nodes send the simulator's numbers).
    """
    flat = r.ravel().tolist() if isinstance(r, np.ndarray) else [float(v) for v in r]
    return kernels.to_quaternion(tuple(flat))


def quaternion_to_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """Return the rotation (3, 3) of a quaternion (x, y, z, w), normalised first."""
    return np.array(kernels.from_quaternion(float(x), float(y), float(z),
                                            float(w))).reshape(3, 3)
