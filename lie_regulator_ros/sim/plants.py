"""
Plants of the paper: the kinematic plant X' = X U and the rigid body on SO(3).

* Kinematic plant (paper eq. (System)): dX/dt = X mrp(u), u the body-velocity input, on any
  matrix group. :func:`kinematic_plant_field` builds its vector field for the generic
  integrators and :func:`step_kinematic` advances it exactly for a held input.
* Rigid body (paper eqs. (SO3system), (SO3systemDynamic))::

      dR/dt = R Omega_x,     J dOmega/dt = -Omega ^ J Omega + Gamma

  :class:`RigidBody` holds a validated inertia, :func:`rigid_body_field` is the vector
  field and :func:`step_rigid_body` advances it with the torque held constant over the
  step (zero-order hold, what a sampled-data plant does between commands) by RKMK4.

All functions are batched over leading axes ``...``; no ROS imports.
"""

from dataclasses import dataclass, field as dc_field
import math
from typing import Callable, Tuple

import numpy as np
from numpy.typing import ArrayLike

from .integrators import DEFAULT_METHOD, GroupField, GroupLike, SO3_STEPS

__all__ = [
    'RigidBody',
    'kinematic_plant_field',
    'rigid_body_energy',
    'rigid_body_field',
    'rigid_body_momentum',
    'step_kinematic',
    'step_rigid_body',
]

_I1 = np.array([1, 2, 0])
_I2 = np.array([2, 0, 1])
# Relative tolerance on |J - J^T| / |J| accepted as symmetric.
_SYM_RTOL = 1e-9


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product a ^ b; (..., 3), (..., 3) -> (..., 3)."""
    return a[..., _I1] * b[..., _I2] - a[..., _I2] * b[..., _I1]


@dataclass(frozen=True, eq=False)
class RigidBody:
    """
    A rigid body with inertia matrix J (body frame), validated and with J^-1 precomputed.

    Parameters
    ----------
    J
        Inertia, a symmetric positive definite (3, 3) matrix or its 3 diagonal entries
        (3,). Stored as a read-only float64 (3, 3) array.

    Attributes
    ----------
    J: (3, 3) inertia matrix.
    J_inv: (3, 3) its inverse (read-only).

    Raises
    ------
    ValueError: naming ``inertia J`` and what is wrong (shape, NaN/Inf, asymmetry, or
        ``inertia J: must be symmetric positive definite, eigenvalues [...]``).

    """

    J: np.ndarray
    J_inv: np.ndarray = dc_field(init=False, repr=False)

    def __post_init__(self) -> None:
        """Validate J (shape, finite, symmetric, positive definite); compute J^-1."""
        try:
            j = np.array(self.J, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f'inertia J: cannot convert to a float array ({exc})') from None
        if j.shape == (3,):
            j = np.diag(j)
        elif j.shape != (3, 3):
            raise ValueError(
                f'inertia J: expected shape (3, 3) or (3,) (diagonal), got {j.shape}')
        if not np.isfinite(j).all():
            raise ValueError('inertia J: contains NaN/Inf')
        asym = float(np.max(np.abs(j - j.T)))
        scale = float(np.max(np.abs(j)))
        if asym > _SYM_RTOL * scale:
            raise ValueError(
                f'inertia J: must be symmetric, max |J - J^T| = {asym:.3g} '
                f'(tolerance {_SYM_RTOL:g} x max |J|)')
        j = 0.5 * (j + j.T)
        eig = np.linalg.eigvalsh(j)
        if not eig[0] > 0.0:
            raise ValueError(
                'inertia J: must be symmetric positive definite, eigenvalues '
                f'{np.array2string(eig, precision=6)}')
        j_inv = np.linalg.inv(j)
        j_inv = 0.5 * (j_inv + j_inv.T)
        j.setflags(write=False)
        j_inv.setflags(write=False)
        object.__setattr__(self, 'J', j)
        object.__setattr__(self, 'J_inv', j_inv)

    def __repr__(self) -> str:
        """Short representation with the inertia matrix."""
        return f'RigidBody(J={self.J.tolist()!r})'


def rigid_body_field(R: np.ndarray, omega: np.ndarray, torque: np.ndarray, J: np.ndarray,
                     J_inv: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (Omega, dOmega/dt) of the rigid body, paper eqs. (SO3system), (SO3systemDynamic).

    dR/dt = R hat(Omega) (so the left-trivialised velocity of R is Omega itself) and
    dOmega/dt = J^-1 (-Omega ^ J Omega + Gamma).

    Parameters
    ----------
    R
        Attitude (..., 3, 3); unused (the body dynamics do not depend on R) but part of
        the signature so that the field reads as f(R, Omega, Gamma).
    omega
        Body angular velocity Omega (..., 3).
    torque
        Body torque Gamma (..., 3), broadcastable against omega.
    J
        Inertia (3, 3), symmetric.
    J_inv
        Its inverse (3, 3), symmetric.

    Returns
    -------
    ``(omega, omega_dot)``, both (..., 3).

    """
    del R
    jw = omega @ J
    return omega, (torque - _cross(omega, jw)) @ J_inv


def rigid_body_energy(omega: ArrayLike, body: RigidBody) -> np.ndarray:
    """Return the kinetic energy 1/2 Omega^T J Omega; omega (..., 3) -> (...)."""
    w = np.asarray(omega, dtype=np.float64)
    return 0.5 * np.vecdot(w, w @ body.J)


def rigid_body_momentum(R: ArrayLike, omega: ArrayLike, body: RigidBody) -> np.ndarray:
    """
    Return the spatial angular momentum R J Omega; (..., 3, 3), (..., 3) -> (..., 3).

    Constant along torque-free motion.
    """
    r = np.asarray(R, dtype=np.float64)
    w = np.asarray(omega, dtype=np.float64)
    return (r @ (w @ body.J)[..., None])[..., 0]


def kinematic_plant_field(velocity: Callable[[float, np.ndarray], np.ndarray]) -> GroupField:
    """
    Return the generic-integrator field of the kinematic plant dX/dt = X mrp(u(t, X)).

    Parameters
    ----------
    velocity
        ``velocity(t, X) -> u``, X (..., n, n), u (..., k) the body velocity.

    Returns
    -------
    ``field(t, (X,), z) -> ((u,), zeros_like(z))`` for :func:`rkmk4_step` /
    :func:`cf4_step` with ``groups=(group,)`` (z is unused, typically shape (..., 0)).

    """
    def field(t: float, xs: Tuple[np.ndarray, ...],
              z: np.ndarray) -> Tuple[Tuple[np.ndarray], np.ndarray]:
        return (np.asarray(velocity(t, xs[0]), dtype=np.float64),), np.zeros_like(z)

    return field


def _check_dt(dt: float) -> float:
    try:
        h = float(dt)
    except (TypeError, ValueError):
        raise ValueError(f'dt: must be a positive finite number, got {dt!r}') from None
    if not (math.isfinite(h) and h > 0.0):
        raise ValueError(f'dt: must be a positive finite number, got {dt!r}')
    return h


def _check_trailing(a: ArrayLike, trailing: Tuple[int, ...], name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    m = len(trailing)
    if arr.ndim < m or arr.shape[arr.ndim - m:] != trailing:
        want = '(' + ', '.join(['...'] + [str(d) for d in trailing]) + ')'
        raise ValueError(f'{name}: expected shape {want}, got {arr.shape}')
    if not np.isfinite(arr).all():
        raise ValueError(f'{name}: contains NaN/Inf')
    return arr


def step_kinematic(X: ArrayLike, xi: ArrayLike, dt: float, group: GroupLike) -> np.ndarray:
    """
    Advance dX/dt = X mrp(xi) exactly over dt for a held body velocity: X exp(dt xi).

    Parameters
    ----------
    X
        Group element (..., n, n).
    xi
        Body velocity (..., k), held constant over the step (zero-order hold).
    dt
        Step size (> 0).
    group
        The group (``MatrixLieGroup``; needs ``exp``).

    Returns
    -------
    X exp(dt xi), shape (..., n, n) (broadcast batch of X and xi).

    """
    h = _check_dt(dt)
    x = np.asarray(X, dtype=np.float64)
    v = np.asarray(xi, dtype=np.float64)
    if x.ndim < 2 or x.shape[-1] != x.shape[-2]:
        raise ValueError(f'X: expected shape (..., n, n), got {x.shape}')
    if v.ndim < 1:
        raise ValueError(f'xi: expected shape (..., k), got {v.shape}')
    if not np.isfinite(v).all():
        raise ValueError('xi: contains NaN/Inf')
    return x @ group.exp(h * v)


def step_rigid_body(R: ArrayLike, omega: ArrayLike, torque: ArrayLike, dt: float,
                    body: RigidBody, substeps: int = 1,
                    method: str = DEFAULT_METHOD) -> Tuple[np.ndarray, np.ndarray]:
    """
    Advance the rigid body over dt with the torque held constant (zero-order hold).

    Integrates dR/dt = R hat(Omega), J dOmega/dt = -Omega ^ J Omega + Gamma with ``substeps``
    equal steps of the SO(3) fast-path integrator (RKMK4 by default, ``method='cf4'`` for
    the commutator-free one). R stays in SO(3) to round-off.

    Parameters
    ----------
    R
        Attitude (..., 3, 3).
    omega
        Body angular velocity (..., 3).
    torque
        Body torque Gamma (..., 3), broadcastable against omega; held over dt.
    dt
        Sampling period (> 0).
    body
        The :class:`RigidBody`.
    substeps
        Number of integrator steps of size dt / substeps (>= 1).
    method
        ``'rkmk4'`` or ``'cf4'``.

    Returns
    -------
    ``(R_new, omega_new)``, shapes (..., 3, 3) and (..., 3) (common batch shape).

    """
    h = _check_dt(dt)
    n = int(substeps) if isinstance(substeps, (int, np.integer)) else -1
    if n < 1:
        raise ValueError(f'substeps: must be an integer >= 1, got {substeps!r}')
    try:
        step = SO3_STEPS[method]
    except KeyError:
        raise ValueError(
            f'method: must be one of {sorted(SO3_STEPS)}, got {method!r}') from None
    r = _check_trailing(R, (3, 3), 'R')
    w = _check_trailing(omega, (3,), 'omega')
    g = _check_trailing(torque, (3,), 'torque')
    try:
        batch = np.broadcast_shapes(r.shape[:-2], w.shape[:-1], g.shape[:-1])
    except ValueError:
        raise ValueError(
            f'R, omega, torque: batch shapes {r.shape[:-2]}, {w.shape[:-1]}, {g.shape[:-1]} '
            'do not broadcast') from None
    r = np.broadcast_to(r, batch + (3, 3))[..., None, :, :]
    w = np.broadcast_to(w, batch + (3,))
    j, j_inv = body.J, body.J_inv

    def field(t: float, rr: np.ndarray, ww: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        return ww[..., None, :], (g - _cross(ww, ww @ j)) @ j_inv

    hs = h / n
    for i in range(n):
        r, w = step(field, i * hs, r, w, hs)
    return r[..., 0, :, :], w
