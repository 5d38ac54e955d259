"""
The special Euclidean group SE(2) and its algebra se(2) (paper Section 2).

Elements are homogeneous 3x3 matrices X = [[R, t], [0, 1]] with R in SO(2), t in R^2.
Tangent ordering: xi = (vx, vy, w) and::

    mrp(xi) = [[0, -w, vx],
               [w,  0, vy],
               [0,  0,  0]]

Q_g = D^T D = diag(1, 1, 2). The adjoint matrix in this ordering is
[[R, (ty, -tx)^T], [0, 0, 1]]. The action is on homogeneous vectors y = (p, 1) (points)
or (d, 0) (directions) of R^3.

exp/log are closed form (no branch: the coefficients use sin(w/2)/(w/2)); all functions
are batched over leading axes ``...`` and do not validate their input.
"""

import functools
from typing import Tuple

import numpy as np
from numpy.typing import ArrayLike

from . import base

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

MATRIX_DIM: int = 3
TANGENT_DIM: int = 3


def _basis() -> np.ndarray:
    """Return the basis mrp(e_i) of se(2), shape (3, 3, 3)."""
    e = np.zeros((3, 3, 3))
    e[0, 0, 2] = 1.0
    e[1, 1, 2] = 1.0
    e[2, 1, 0] = 1.0
    e[2, 0, 1] = -1.0
    return e


_BASIS = _basis()
_HAT = base.hat_map_from_basis(_BASIS)     # (3, 9)
_VEE = base.vee_map_from_basis(_BASIS)     # (9, 3)


def hat(xi: ArrayLike) -> np.ndarray:
    """Return mrp(xi) = [[w J, v], [0, 0]] (mrp in the paper); (..., 3) -> (..., 3, 3)."""
    xi = np.asarray(xi, dtype=np.float64)
    return (xi @ _HAT).reshape(xi.shape[:-1] + (3, 3))


def vee(u: ArrayLike) -> np.ndarray:
    """
    Return vrp(U) = (vx, vy, w) (vrp in the paper); (..., 3, 3) -> (..., 3).

    For any 3x3 A this is vrp(P_se2(A)): the translation column and the antisymmetric
    part of the rotation block.
    """
    u = np.asarray(u, dtype=np.float64)
    return u.reshape(u.shape[:-2] + (9,)) @ _VEE


def _sinc_half(w: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (sin(w/2), cos(w/2), sin(w/2)/(w/2)) elementwise, exact at w = 0."""
    half = 0.5 * w
    s_half = np.sin(half)
    zero = half == 0.0
    return s_half, np.cos(half), s_half / (half + zero) + zero


def _homogeneous(c: np.ndarray, s: np.ndarray, tx: np.ndarray, ty: np.ndarray) -> np.ndarray:
    """Assemble [[c, -s, tx], [s, c, ty], [0, 0, 1]] from (...,) arrays."""
    x = np.zeros(np.broadcast_shapes(c.shape, tx.shape, ty.shape) + (3, 3))
    x[..., 0, 0] = c
    x[..., 0, 1] = -s
    x[..., 1, 0] = s
    x[..., 1, 1] = c
    x[..., 0, 2] = tx
    x[..., 1, 2] = ty
    x[..., 2, 2] = 1.0
    return x


def exp(xi: ArrayLike) -> np.ndarray:
    """
    Return the matrix exponential of mrp(xi); (..., 3) -> (..., 3, 3).

    The result is [[R(w), V v], [0, 1]] with V = [[a, -b], [b, a]], a = sin(w)/w and
    b = (1 - cos w)/w.
    """
    xi = np.asarray(xi, dtype=np.float64)
    vx, vy, w = xi[..., 0], xi[..., 1], xi[..., 2]
    s_half, c_half, sinc_half = _sinc_half(w)
    a = sinc_half * c_half           # sin(w) / w
    b = sinc_half * s_half           # (1 - cos w) / w
    c = 1.0 - 2.0 * s_half * s_half  # cos w
    s = 2.0 * s_half * c_half        # sin w
    return _homogeneous(c, s, a * vx - b * vy, b * vx + a * vy)


def log(x: ArrayLike) -> np.ndarray:
    """
    Return vrp of the principal logarithm of X, (vx, vy, w); (..., 3, 3) -> (..., 3).

    w = atan2 of the rotation block in (-pi, pi], v = V^-1 t with
    V^-1 = [[h, w/2], [-w/2, h]], h = (w/2) cot(w/2).
    """
    x = np.asarray(x, dtype=np.float64)
    w = np.arctan2(x[..., 1, 0] - x[..., 0, 1], x[..., 0, 0] + x[..., 1, 1])
    _, c_half, sinc_half = _sinc_half(w)
    h = c_half / sinc_half
    tx, ty = x[..., 0, 2], x[..., 1, 2]
    half = 0.5 * w
    return np.stack([h * tx + half * ty, h * ty - half * tx, w], axis=-1)


def inverse(x: ArrayLike) -> np.ndarray:
    """Return X^-1 = [[R^T, -R^T t], [0, 1]]; (..., 3, 3) -> (..., 3, 3)."""
    x = np.asarray(x, dtype=np.float64)
    out = np.zeros(x.shape)
    rt = np.swapaxes(x[..., :2, :2], -1, -2)
    out[..., :2, :2] = rt
    out[..., :2, 2] = -(rt @ x[..., :2, 2:])[..., 0]
    out[..., 2, 2] = 1.0
    return out


def adjoint(x: ArrayLike, u: ArrayLike) -> np.ndarray:
    """Return Ad_X U = X U X^-1 (Ad in the paper); (..., 3, 3), (..., 3, 3) -> (..., 3, 3)."""
    x = np.asarray(x, dtype=np.float64)
    return x @ np.asarray(u, dtype=np.float64) @ inverse(x)


def adjoint_matrix(x: ArrayLike) -> np.ndarray:
    """Return [[R, (ty, -tx)^T], [0, 0, 1]], the matrix of Ad_X; (..., 3, 3) -> (..., 3, 3)."""
    x = np.asarray(x, dtype=np.float64)
    m = np.zeros(x.shape)
    m[..., :2, :2] = x[..., :2, :2]
    m[..., 0, 2] = x[..., 1, 2]
    m[..., 1, 2] = -x[..., 0, 2]
    m[..., 2, 2] = 1.0
    return m


def project_to_algebra(a: ArrayLike) -> np.ndarray:
    """
    Return P_se2(A) (P_g in the paper); (..., 3, 3) -> (..., 3, 3).

    The orthogonal projection for tr(A^T B): antisymmetric part of the rotation block,
    translation column kept, bottom row zeroed.
    """
    return hat(vee(a))


act = base.act                  # left action (X, y) -> X y on R^n


identity = functools.partial(base.identity_matrix, 3)   # identity(batch_shape)


def check_tangent(v: ArrayLike, name: str = 'v') -> np.ndarray:
    """Validate xi = (vx, vy, w) of shape (..., 3) (finite) and return it as float64."""
    return base.check_tangent(v, TANGENT_DIM, name)


def check_element(x: ArrayLike, name: str = 'X', tol: float = 1e-6) -> np.ndarray:
    """
    Validate X in SE(2) and return it as a float64 array of shape (..., 3, 3).

    Checks the shape, finiteness, the rotation block (max |R^T R - I| <= tol, det R > 0)
    and the bottom row (0, 0, 1) within tol; raises ValueError naming ``name``.
    """
    x = base.check_shape(x, (3, 3), name)
    base.check_finite(x, name)
    base.check_rotation_block(x[..., :2, :2], name, tol, 'SE(2)', '|RᵀR − I|')
    base.check_homogeneous_bottom_row(x, name, tol, 'SE(2)')
    return x


DUPLICATION, Q, GROUP = base.group_from_module('SE2', globals(), _BASIS)
