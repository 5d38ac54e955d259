"""
The special Euclidean group SE(3) and its algebra se(3) (paper Section 2).

Elements are homogeneous 4x4 matrices X = [[R, t], [0, 1]] with R in SO(3), t in R^3.
Tangent ordering: xi = (vx, vy, vz, w1, w2, w3) (translational part first) and::

    mrp(xi) = [[Omega_x, v],
               [0,       0]]

with Omega_x as in :mod:`so3`. Q_g = D^T D = diag(1, 1, 1, 2, 2, 2). The adjoint matrix
in this ordering is [[R, t_x R], [0, R]]. The action is on homogeneous vectors
y = (p, 1) (points) or (d, 0) (directions) of R^4.

exp/log are closed form (V matrix, Taylor expansions near angle 0); all functions are
batched over leading axes ``...`` and do not validate their input.
"""

import functools

import numpy as np
from numpy.typing import ArrayLike

from . import base
from . import so3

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
    'project_to_algebra',
    'vee',
]

MATRIX_DIM: int = 4
TANGENT_DIM: int = 6

# Below this angle the V-matrix coefficients use their Taylor expansions.
_SMALL_ANGLE = 1e-2


def _basis() -> np.ndarray:
    """Return the basis mrp(e_i) of se(3), shape (6, 4, 4)."""
    e = np.zeros((6, 4, 4))
    for i in range(3):
        e[i, i, 3] = 1.0
    e[3:, :3, :3] = so3._BASIS
    return e


_BASIS = _basis()
_HAT = base.hat_map_from_basis(_BASIS)     # (6, 16)
_VEE = base.vee_map_from_basis(_BASIS)     # (16, 6)


def hat(xi: ArrayLike) -> np.ndarray:
    """Return mrp(xi) = [[Omega_x, v], [0, 0]] (mrp in the paper); (..., 6) -> (..., 4, 4)."""
    xi = np.asarray(xi, dtype=np.float64)
    return (xi @ _HAT).reshape(xi.shape[:-1] + (4, 4))


def vee(u: ArrayLike) -> np.ndarray:
    """
    Return vrp(U) = (v, Omega) (vrp in the paper); (..., 4, 4) -> (..., 6).

    For any 4x4 A this is vrp(P_se3(A)): the translation column and the antisymmetric
    part of the rotation block.
    """
    u = np.asarray(u, dtype=np.float64)
    return u.reshape(u.shape[:-2] + (16,)) @ _VEE


def _homogeneous(r: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Assemble [[R, t], [0, 1]] from R (..., 3, 3) and t (..., 3)."""
    x = np.zeros(np.broadcast_shapes(r.shape[:-2], t.shape[:-1]) + (4, 4))
    x[..., :3, :3] = r
    x[..., :3, 3] = t
    x[..., 3, 3] = 1.0
    return x


def exp(xi: ArrayLike) -> np.ndarray:
    """
    Return the matrix exponential of mrp(xi); (..., 6) -> (..., 4, 4).

    The result is [[R, V v], [0, 1]] with R the rotation of Omega (Rodrigues) and
    V = I + (1 - cos t)/t^2 Omega_x + (t - sin t)/t^3 Omega_x^2 with t = |Omega|.
    """
    xi = np.asarray(xi, dtype=np.float64)
    v, w = xi[..., :3], xi[..., 3:]
    theta2 = np.einsum('...i,...i->...', w, w)
    theta = np.sqrt(theta2)
    a, b, c, _, _ = so3._exp_coefficients(theta)
    small = theta < _SMALL_ANGLE
    # (t - sin t) / t^3 = (1 - sin(t)/t) / t^2
    cc = np.where(small, 1.0 / 6.0 - theta2 * (1.0 / 120.0 - theta2 / 5040.0),
                  (1.0 - a) / (theta2 + small))
    # V v = sin(t)/t v + (1 - cos t)/t^2 w x v + (t - sin t)/t^3 (w . v) w
    t = (a[..., None] * v + b[..., None] * so3.wedge(w, v)
         + (cc * np.einsum('...i,...i->...', w, v))[..., None] * w)
    return _homogeneous(so3._rodrigues(w, a, b, c), t)


def log(x: ArrayLike) -> np.ndarray:
    """
    Return vrp of the principal logarithm of X, (v, Omega); (..., 4, 4) -> (..., 6).

    Omega = so3.log(R) (angle in [0, pi]) and v = V^-1 t with
    V^-1 = I - Omega_x / 2 + (1 - (t/2) cot(t/2)) / t^2 Omega_x^2.
    """
    x = np.asarray(x, dtype=np.float64)
    t = x[..., :3, 3]
    w = so3.log(x[..., :3, :3])
    theta2 = np.einsum('...i,...i->...', w, w)
    theta = np.sqrt(theta2)
    _, c_half, sinc_half = so3._sinc_half(theta)
    small = theta < _SMALL_ANGLE
    # (1 - (t/2) cot(t/2)) / t^2, with (t/2) cot(t/2) = cos(t/2) / sinc(t/2)
    d = np.where(small, 1.0 / 12.0 + theta2 * (1.0 / 720.0 + theta2 / 30240.0),
                 (1.0 - c_half / sinc_half) / (theta2 + small))
    wt = np.einsum('...i,...i->...', w, t)
    v = (t - 0.5 * so3.wedge(w, t)
         + d[..., None] * (wt[..., None] * w - theta2[..., None] * t))
    return np.concatenate([v, w], axis=-1)


def inverse(x: ArrayLike) -> np.ndarray:
    """Return X^-1 = [[R^T, -R^T t], [0, 1]]; (..., 4, 4) -> (..., 4, 4)."""
    x = np.asarray(x, dtype=np.float64)
    rt = np.swapaxes(x[..., :3, :3], -1, -2)
    return _homogeneous(rt, -(rt @ x[..., :3, 3:])[..., 0])


def adjoint(x: ArrayLike, u: ArrayLike) -> np.ndarray:
    """Return Ad_X U = X U X^-1 (Ad in the paper); (..., 4, 4), (..., 4, 4) -> (..., 4, 4)."""
    x = np.asarray(x, dtype=np.float64)
    return x @ np.asarray(u, dtype=np.float64) @ inverse(x)


def adjoint_matrix(x: ArrayLike) -> np.ndarray:
    """Return [[R, t_x R], [0, R]], the matrix of Ad_X on (v, Omega); (..., 6, 6)."""
    x = np.asarray(x, dtype=np.float64)
    r = x[..., :3, :3]
    m = np.zeros(x.shape[:-2] + (6, 6))
    m[..., :3, :3] = r
    m[..., 3:, 3:] = r
    m[..., :3, 3:] = so3.hat(x[..., :3, 3]) @ r
    return m


def project_to_algebra(a: ArrayLike) -> np.ndarray:
    """
    Return P_se3(A) (P_g in the paper); (..., 4, 4) -> (..., 4, 4).

    The orthogonal projection for tr(A^T B): antisymmetric part of the rotation block,
    translation column kept, bottom row zeroed.
    """
    return hat(vee(a))


act = base.act                  # left action (X, y) -> X y on R^n


identity = functools.partial(base.identity_matrix, 4)   # identity(batch_shape)


def check_tangent(v: ArrayLike, name: str = 'v') -> np.ndarray:
    """Validate xi = (v, Omega) of shape (..., 6) (finite) and return it as float64."""
    return base.check_tangent(v, TANGENT_DIM, name)


def check_element(x: ArrayLike, name: str = 'X', tol: float = 1e-6) -> np.ndarray:
    """
    Validate X in SE(3) and return it as a float64 array of shape (..., 4, 4).

    Checks the shape, finiteness, the rotation block (max |R^T R - I| <= tol, det R > 0)
    and the bottom row (0, 0, 0, 1) within tol; raises ValueError naming ``name``.
    """
    x = base.check_shape(x, (4, 4), name)
    base.check_finite(x, name)
    base.check_rotation_block(x[..., :3, :3], name, tol, 'SE(3)', '|RᵀR − I|')
    base.check_homogeneous_bottom_row(x, name, tol, 'SE(3)')
    return x


DUPLICATION, Q, GROUP = base.group_from_module('SE3', globals(), _BASIS)
