"""
The special linear group SL(3) and its algebra sl(3) (paper Section 2; homographies).

Elements are real 3x3 matrices with det X = 1; sl(3) is the traceless 3x3 matrices.

Basis (orthonormal for tr(A^T B), hence Q_g = D^T D = I_8). With E_ij the matrix unit
(1 at row i, column j, 1-based) the tangent vector v = (v1, ..., v8) maps to
mrp(v) = sum_i v_i B_i with::

    B1 = E12   B2 = E13   B3 = E21   B4 = E23   B5 = E31   B6 = E32
    B7 = (E11 - E22) / sqrt(2)
    B8 = (E11 + E22 - 2 E33) / sqrt(6)

that is::

    mrp(v) = [[v7/sqrt2 + v8/sqrt6,  v1,                   v2          ],
              [v3,                   -v7/sqrt2 + v8/sqrt6,  v4          ],
              [v5,                   v6,                   -2 v8/sqrt6 ]]

(the off-diagonal entries in row-major order, then the two diagonal directions). B2, B4
(E13, E23) are the image-plane translations of a homography, B1 - B3 a rotation about the
optical axis and B5, B6 its projective part.

exp uses ``scipy.linalg.expm`` and log ``scipy.linalg.logm`` (both batched, no Python loop);
log raises ValueError where the principal real logarithm does not exist (a real eigenvalue
<= 0) or is not in sl(3) (det X != 1). The action is X y on R^3 (homogeneous image points).
"""

import functools

import numpy as np
from numpy.typing import ArrayLike
import scipy.linalg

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
TANGENT_DIM: int = 8

# Tolerances of log: |tr log X| (i.e. |log det X|) and the relative imaginary part of logm.
_LOG_TRACE_TOL = 1e-6
_LOG_IMAG_TOL = 1e-8


def _basis() -> np.ndarray:
    """Return the orthonormal basis B_1..B_8 of sl(3) documented above, shape (8, 3, 3)."""
    e = np.zeros((8, 3, 3))
    for i, (j, k) in enumerate(((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))):
        e[i, j, k] = 1.0
    e[6] = np.diag([1.0, -1.0, 0.0]) / np.sqrt(2.0)
    e[7] = np.diag([1.0, 1.0, -2.0]) / np.sqrt(6.0)
    return e


_BASIS = _basis()
_HAT = base.hat_map_from_basis(_BASIS)     # (8, 9)
_VEE = base.vee_map_from_basis(_BASIS)     # (9, 8), = _HAT^T since the basis is orthonormal


def hat(v: ArrayLike) -> np.ndarray:
    """Return mrp(v) = sum_i v_i B_i (mrp in the paper); (..., 8) -> (..., 3, 3)."""
    v = np.asarray(v, dtype=np.float64)
    return (v @ _HAT).reshape(v.shape[:-1] + (3, 3))


def vee(u: ArrayLike) -> np.ndarray:
    """
    Return vrp(U) = (tr(B_i^T U))_i (vrp in the paper); (..., 3, 3) -> (..., 8).

    For any 3x3 A this is vrp(P_sl3(A)) (the trace part is ignored).
    """
    u = np.asarray(u, dtype=np.float64)
    return u.reshape(u.shape[:-2] + (9,)) @ _VEE


def exp(v: ArrayLike) -> np.ndarray:
    """Return the matrix exponential of mrp(v) (scipy expm, batched); (..., 8) -> (..., 3, 3)."""
    u = hat(v)
    if u.size == 0:
        return u + np.eye(3)
    return scipy.linalg.expm(u)


def log(x: ArrayLike, name: str = 'X') -> np.ndarray:
    """
    Return vrp of the principal real logarithm of X; (..., 3, 3) -> (..., 8).

    Uses ``scipy.linalg.logm`` (real part). Raises ValueError naming ``name`` if some X has
    a real eigenvalue <= 0 (no principal real logarithm) or if tr(log X) = log det X is not
    0 within 1e-6 (the logarithm is not in sl(3)).
    """
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0:
        return np.zeros(x.shape[:-2] + (TANGENT_DIM,))
    ev = np.linalg.eigvals(x)
    bad = (ev.imag == 0.0) & (ev.real <= 0.0)
    if bad.any():
        idx = np.argwhere(bad)[0]
        where = f' at index {tuple(int(i) for i in idx[:-1])}' if x.ndim > 2 else ''
        raise ValueError(
            f'{name}: no real principal logarithm in sl(3){where}: eigenvalue '
            f'{float(ev.real[tuple(idx)]):.3g} is on the closed negative real axis')
    lg = scipy.linalg.logm(x)
    if np.iscomplexobj(lg):
        scale = np.maximum(np.abs(lg).max(axis=(-2, -1)), 1.0)
        imag = np.abs(lg.imag).max(axis=(-2, -1)) / scale
        base.check_residual(imag, _LOG_IMAG_TOL, name, 'the domain of the real log of SL(3)',
                            'relative |Im logm(X)|')
        lg = lg.real
    tr = np.abs(lg[..., 0, 0] + lg[..., 1, 1] + lg[..., 2, 2])
    base.check_residual(tr, _LOG_TRACE_TOL, name, 'SL(3) (log X not in sl(3))',
                        '|tr log X| = |log det X|')
    return vee(lg)


def inverse(x: ArrayLike) -> np.ndarray:
    """Return X^-1 (``np.linalg.inv``); (..., 3, 3) -> (..., 3, 3)."""
    return np.linalg.inv(np.asarray(x, dtype=np.float64))


def adjoint(x: ArrayLike, u: ArrayLike) -> np.ndarray:
    """Return Ad_X U = X U X^-1 (Ad in the paper); (..., 3, 3), (..., 3, 3) -> (..., 3, 3)."""
    x = np.asarray(x, dtype=np.float64)
    return x @ np.asarray(u, dtype=np.float64) @ inverse(x)


def adjoint_matrix(x: ArrayLike) -> np.ndarray:
    """Return the matrix M of Ad_X in the basis B_i, vrp(Ad_X mrp(v)) = M v; (..., 8, 8)."""
    x = np.asarray(x, dtype=np.float64)
    return base.adjoint_matrix_from_basis(x, inverse(x), _BASIS, vee)


def project_to_algebra(a: ArrayLike) -> np.ndarray:
    """Return P_sl3(A) = A - tr(A)/3 I (P_g in the paper); (..., 3, 3) -> (..., 3, 3)."""
    a = np.asarray(a, dtype=np.float64)
    tr3 = (a[..., 0, 0] + a[..., 1, 1] + a[..., 2, 2]) / 3.0
    return a - tr3[..., None, None] * np.eye(3)


act = base.act                  # left action (X, y) -> X y on R^n


identity = functools.partial(base.identity_matrix, 3)   # identity(batch_shape)


def check_tangent(v: ArrayLike, name: str = 'v') -> np.ndarray:
    """Validate v of shape (..., 8) (finite) and return it as float64."""
    return base.check_tangent(v, TANGENT_DIM, name)


def check_element(x: ArrayLike, name: str = 'X', tol: float = 1e-6) -> np.ndarray:
    """
    Validate X in SL(3) and return it as a float64 array of shape (..., 3, 3).

    Checks the shape, finiteness and |det X - 1| <= tol; raises ValueError naming ``name``.
    """
    x = base.check_shape(x, (3, 3), name)
    base.check_finite(x, name)
    base.check_residual(np.abs(np.linalg.det(x) - 1.0), tol, name, 'SL(3)', '|det X − 1|')
    return x


DUPLICATION, Q, GROUP = base.group_from_module('SL3', globals(), _BASIS)
