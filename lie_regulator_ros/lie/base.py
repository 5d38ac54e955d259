"""
Common pieces of the matrix Lie groups: the group bundle and validation helpers.

Notation follows Section 2 of the paper: ``hat`` is mrp, ``vee`` is vrp, ``adjoint`` is
Ad_X U = X U X^-1, ``project_to_algebra`` is P_g, ``duplication`` is D with
vec(U) = D vrp(U) (vec stacks columns, i.e. ``A.reshape(-1, order='F')``) and ``q`` is
Q_g = D^T D, so that tr(U^T V) = vrp(U)^T Q_g vrp(V).

All arrays are float64 and batched over leading axes ``...``. The hot functions (hat, vee,
exp, log, ...) never validate their input; validation lives in the explicit ``check_*``
helpers below and in each group's ``check_element`` / ``check_tangent``.
"""

from dataclasses import dataclass
from typing import Callable, Sequence, Tuple

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    'MatrixLieGroup',
    'adjoint_matrix_from_basis',
    'as_float_array',
    'check_finite',
    'check_homogeneous_bottom_row',
    'check_residual',
    'check_rotation_block',
    'check_shape',
    'check_tangent',
    'duplication_from_basis',
    'format_shape',
    'hat_map_from_basis',
    'unvec',
    'vec',
    'vee_map_from_basis',
]


def format_shape(trailing: Sequence[int]) -> str:
    """Format a trailing shape as ``(..., 3, 3)`` for error messages."""
    return '(' + ', '.join(['...'] + [str(int(d)) for d in trailing]) + ')'


def as_float_array(a: ArrayLike, name: str) -> np.ndarray:
    """Convert ``a`` to a float64 array, raising ValueError naming ``name`` on failure."""
    try:
        return np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name}: cannot convert to a float array ({exc})') from None


def check_shape(a: ArrayLike, trailing: Sequence[int], name: str) -> np.ndarray:
    """
    Check that ``a`` has shape ``(..., *trailing)`` and return it as a float64 array.

    Raises ValueError such as ``X: expected shape (..., 3, 3), got (2, 2)``.
    """
    arr = as_float_array(a, name)
    trailing = tuple(int(d) for d in trailing)
    m = len(trailing)
    if arr.ndim < m or tuple(arr.shape[arr.ndim - m:]) != trailing:
        raise ValueError(
            f'{name}: expected shape {format_shape(trailing)}, got {tuple(arr.shape)}')
    return arr


def check_finite(a: ArrayLike, name: str) -> np.ndarray:
    """
    Check that ``a`` has no NaN/Inf entry and return it as a float64 array.

    Raises ValueError ``X: contains NaN/Inf``.
    """
    arr = as_float_array(a, name)
    if not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f'{name}: contains NaN/Inf (first at index {tuple(int(i) for i in bad)})')
    return arr


def check_residual(residual: ArrayLike, tol: float, name: str, group: str, what: str) -> None:
    """
    Raise ValueError if any batch entry of ``residual`` exceeds ``tol``.

    ``residual`` has the batch shape ``...`` of the checked element (one non-negative
    number per element, e.g. max |X^T X - I|). The message reads
    ``X: not in SO(3): |XᵀX − I| = 3.1e-02 exceeds tolerance 1e-06``, with the index of
    the worst element for batched input.
    """
    res = np.asarray(residual, dtype=np.float64)
    if res.size == 0:
        return
    flat = int(np.argmax(res))
    worst = float(res.reshape(-1)[flat])
    if worst <= tol:
        return
    where = ''
    if res.ndim > 0:
        where = f' (worst at index {tuple(int(i) for i in np.unravel_index(flat, res.shape))})'
    raise ValueError(
        f'{name}: not in {group}: {what} = {worst:.1e} exceeds tolerance {tol:g}{where}')


def check_rotation_block(r: np.ndarray, name: str, tol: float, group: str,
                         what: str = '|XᵀX − I|') -> None:
    """
    Raise ValueError unless every r (..., m, m) satisfies max |r^T r - I| <= tol, det r > 0.

    ``group`` (e.g. ``'SE(3)'``) and ``what`` (the residual's name) go in the message.
    """
    m = r.shape[-1]
    err = np.abs(np.swapaxes(r, -1, -2) @ r - np.eye(m)).max(axis=(-2, -1))
    check_residual(err, tol, name, group, what)
    det = np.linalg.det(r)
    if np.any(det <= 0.0):
        raise ValueError(f'{name}: not in {group}: det = {float(np.min(det)):.3g} of the '
                         f'rotation part is not positive (a reflection)')


def check_homogeneous_bottom_row(x: np.ndarray, name: str, tol: float, group: str) -> None:
    """Raise ValueError unless the last row of every x (..., n+1, n+1) is (0, ..., 0, 1)."""
    m = x.shape[-1]
    expected = np.zeros(m)
    expected[-1] = 1.0
    err = np.abs(x[..., -1, :] - expected).max(axis=-1)
    row = ', '.join(['0'] * (m - 1) + ['1'])
    check_residual(err, tol, name, group, f'|bottom row − ({row})|')


def check_tangent(v: ArrayLike, dim: int, name: str = 'v') -> np.ndarray:
    """
    Check a tangent vector vrp(U) of shape ``(..., dim)``: shape and finiteness.

    Returns it as a float64 array; raises ValueError naming ``name``.
    """
    arr = check_shape(v, (dim,), name)
    return check_finite(arr, name)


def vec(a: np.ndarray) -> np.ndarray:
    """Stack the columns of ``a`` (the paper's column-major vec); (..., n, n) -> (..., n*n)."""
    a = np.asarray(a)
    n = a.shape[-1]
    return np.swapaxes(a, -1, -2).reshape(a.shape[:-2] + (a.shape[-2] * n,))


def unvec(a: np.ndarray, n: int) -> np.ndarray:
    """Invert :func:`vec`: (..., n*n) -> (..., n, n), column-major."""
    a = np.asarray(a)
    return np.swapaxes(a.reshape(a.shape[:-1] + (n, n)), -1, -2)


def duplication_from_basis(basis: np.ndarray) -> np.ndarray:
    """
    Return the duplication matrix D (n*n, k) whose column i is vec(E_i).

    ``basis`` has shape (k, n, n) with E_i = mrp(e_i); then vec(mrp(v)) = D v.
    """
    d = vec(np.asarray(basis, dtype=np.float64)).T.copy()
    d.setflags(write=False)
    return d


def hat_map_from_basis(basis: np.ndarray) -> np.ndarray:
    """Return H (k, n*n) with mrp(v) = (v @ H).reshape(..., n, n) (row-major flattening)."""
    basis = np.asarray(basis, dtype=np.float64)
    h = basis.reshape(basis.shape[0], -1).copy()
    h.setflags(write=False)
    return h


def vee_map_from_basis(basis: np.ndarray) -> np.ndarray:
    """
    Return V (n*n, k) with vrp(P_g(A)) = A.reshape(..., n*n) @ V.

    V = H^T Q_g^-1: the coordinates of the orthogonal projection of A onto the algebra
    (Q_g^-1 D^T vec(A)), hence vrp(mrp(v)) = v and vrp(A) = vrp(P_g(A)).
    """
    h = hat_map_from_basis(basis)
    v = np.linalg.solve(h @ h.T, h).T.copy()
    v[np.abs(v) < 1e-15] = 0.0
    v.setflags(write=False)
    return v


def adjoint_matrix_from_basis(x: np.ndarray, x_inv: np.ndarray, basis: np.ndarray,
                              vee: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """
    Return the (..., k, k) matrix of Ad_X in the basis ``basis`` (k, n, n).

    Column i is vrp(X E_i X^-1), so that vrp(Ad_X mrp(v)) = M v.
    """
    m = np.einsum('...ab,ibc,...cd->...iad', x, basis, x_inv)
    return np.swapaxes(vee(m), -1, -2)


@dataclass(frozen=True, eq=False)
class MatrixLieGroup:
    """
    The functions and constants of one matrix Lie group G (paper Section 2).

    Shapes: n = ``matrix_dim`` (X is n x n), k = ``tangent_dim`` (vrp(U) in R^k); every
    function is batched over leading axes ``...``.

    Fields:
        name: canonical name, e.g. ``'SO3'`` (accepted by ``lie.get_group``).
        matrix_dim: n.
        tangent_dim: k.
        hat: mrp, (..., k) -> (..., n, n).
        vee: vrp, (..., n, n) -> (..., k); equals vrp(P_g(A)) off the algebra.
        exp: exp(mrp(v)), (..., k) -> (..., n, n).
        log: vrp of the principal logarithm, (..., n, n) -> (..., k).
        inverse: X^-1, (..., n, n) -> (..., n, n).
        adjoint: Ad_X U = X U X^-1, ((..., n, n), (..., n, n)) -> (..., n, n).
        adjoint_matrix: (..., n, n) -> (..., k, k) with vrp(Ad_X mrp(v)) = M v.
        project_to_algebra: P_g, (..., n, n) -> (..., n, n).
        duplication: D, (n*n, k), vec(U) = D vrp(U).
        q: Q_g = D^T D, (k, k).
        act: left action (X, y) -> X y, ((..., n, n), (..., n)) -> (..., n).
        check_element: ``check_element(X, name='X', tol=1e-6)`` validates and returns X.
        check_tangent: ``check_tangent(v, name='v')`` validates and returns v.
    """

    name: str
    matrix_dim: int
    tangent_dim: int
    hat: Callable[[ArrayLike], np.ndarray]
    vee: Callable[[ArrayLike], np.ndarray]
    exp: Callable[[ArrayLike], np.ndarray]
    log: Callable[[ArrayLike], np.ndarray]
    inverse: Callable[[ArrayLike], np.ndarray]
    adjoint: Callable[[ArrayLike, ArrayLike], np.ndarray]
    adjoint_matrix: Callable[[ArrayLike], np.ndarray]
    project_to_algebra: Callable[[ArrayLike], np.ndarray]
    duplication: np.ndarray
    q: np.ndarray
    act: Callable[[ArrayLike, ArrayLike], np.ndarray]
    check_element: Callable[..., np.ndarray]
    check_tangent: Callable[..., np.ndarray]

    def __post_init__(self) -> None:
        """Validate the constant matrices D and Q_g against the dimensions."""
        n, k = self.matrix_dim, self.tangent_dim
        if self.duplication.shape != (n * n, k):
            raise ValueError(f'{self.name}: duplication must have shape {(n * n, k)}, '
                             f'got {self.duplication.shape}')
        if self.q.shape != (k, k):
            raise ValueError(f'{self.name}: q must have shape {(k, k)}, got {self.q.shape}')
        if not np.allclose(self.q, self.duplication.T @ self.duplication, atol=1e-12):
            raise ValueError(f'{self.name}: q must equal duplication^T duplication')

    @property
    def basis(self) -> np.ndarray:
        """Return the basis E_i = mrp(e_i) of the algebra, shape (k, n, n)."""
        return self.hat(np.eye(self.tangent_dim))

    def identity(self, batch_shape: Tuple[int, ...] = ()) -> np.ndarray:
        """Return the identity element I, shape (*batch_shape, n, n)."""
        n = self.matrix_dim
        return np.broadcast_to(np.eye(n), tuple(batch_shape) + (n, n)).copy()

    def compose(self, x: ArrayLike, y: ArrayLike) -> np.ndarray:
        """Return the group product X Y (matrix product), batched."""
        return np.matmul(x, y)

    def inner(self, u: ArrayLike, v: ArrayLike) -> np.ndarray:
        """Return tr(U^T V) = vrp(U)^T Q_g vrp(V) from tangent vectors u, v (..., k)."""
        return np.einsum('...i,ij,...j->...', u, self.q, v)

    def __repr__(self) -> str:
        """Short representation, e.g. ``MatrixLieGroup('SO3', n=3, k=3)``."""
        return f'MatrixLieGroup({self.name!r}, n={self.matrix_dim}, k={self.tangent_dim})'


def act(x: ArrayLike, y: ArrayLike) -> np.ndarray:
    """Return the left action X y on R^n; (..., n, n), (..., n) -> (..., n)."""
    return np.matmul(x, np.asarray(y, dtype=np.float64)[..., None])[..., 0]


def identity_matrix(n: int, batch_shape: Tuple[int, ...] = ()) -> np.ndarray:
    """Return the identity I_n, shape (*batch_shape, n, n)."""
    return np.broadcast_to(np.eye(n), tuple(batch_shape) + (n, n)).copy()


def group_from_module(name: str, namespace: dict, basis: np.ndarray
                      ) -> Tuple[np.ndarray, np.ndarray, 'MatrixLieGroup']:
    """
    Build (D, Q, group) for a group module from its functions and algebra basis.

    namespace: the module's globals with hat, vee, exp, log, inverse, adjoint,
    adjoint_matrix, project_to_algebra, act, check_element, check_tangent, MATRIX_DIM,
    TANGENT_DIM.  D = duplication_from_basis(basis), Q = D^T D (read-only; rounded to 12
    decimals so that an orthonormal basis gives exactly I despite 1/sqrt(2)^2 rounding).
    """
    duplication = duplication_from_basis(basis)
    q = np.round(duplication.T @ duplication, 12)
    q.setflags(write=False)
    group = MatrixLieGroup(
        name=name, matrix_dim=namespace['MATRIX_DIM'], tangent_dim=namespace['TANGENT_DIM'],
        duplication=duplication, q=q,
        **{key: namespace[key] for key in (
            'hat', 'vee', 'exp', 'log', 'inverse', 'adjoint', 'adjoint_matrix',
            'project_to_algebra', 'act', 'check_element', 'check_tangent')})
    return duplication, q, group
