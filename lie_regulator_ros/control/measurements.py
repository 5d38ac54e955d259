"""
Invariant measurements of the paper (Section 2.2).

y_i = X^-1 X_d y°_i (body measurement), y_i^r = X_r y°_i (reference), e_i = y_i^r - y_i.
"""

from dataclasses import dataclass
from typing import Optional

import numpy as np


@dataclass(frozen=True, eq=False)
class MeasurementModel:
    """
    Reference directions y°_i, reference element X_r and positive weights.

    y_ring: (nu, n) known constant vectors y°_i; X_r: (n, n) constant group element
    (identity by default); weights: (nu,) positive weights of the cost (LyapCandidate)
    (the paper uses equal weights 1).
    """

    y_ring: np.ndarray
    X_r: Optional[np.ndarray] = None
    weights: Optional[np.ndarray] = None

    def __post_init__(self) -> None:
        """Validate shapes, finiteness and positivity of the weights."""
        y_ring = np.asarray(self.y_ring, dtype=float)
        if y_ring.ndim != 2 or y_ring.shape[0] < 1:
            raise ValueError(
                f'reference_directions: expected shape (nu, n) with nu >= 1, got {y_ring.shape}')
        n = y_ring.shape[1]
        X_r = np.eye(n) if self.X_r is None else np.asarray(self.X_r, dtype=float)
        if X_r.shape != (n, n):
            raise ValueError(f'reference_element: expected shape ({n}, {n}), got {X_r.shape}')
        nu = y_ring.shape[0]
        weights = np.ones(nu) if self.weights is None else np.asarray(self.weights, float)
        if weights.shape != (nu,):
            raise ValueError(
                f'direction_weights: expected {nu} values (one per reference direction), '
                f'got {weights.size}')
        for name, arr in (('reference_directions', y_ring), ('reference_element', X_r),
                          ('direction_weights', weights)):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f'{name}: contains NaN or Inf')
        if np.any(weights <= 0.0):
            raise ValueError(f'direction_weights: must all be > 0, got {weights.tolist()}')
        object.__setattr__(self, 'y_ring', y_ring)
        object.__setattr__(self, 'X_r', X_r)
        object.__setattr__(self, 'weights', weights)
        object.__setattr__(self, 'y_ref', y_ring @ X_r.T)

    @property
    def count(self) -> int:
        """Return the number nu of reference directions."""
        return self.y_ring.shape[0]


def body_measurements(X: np.ndarray, X_d: np.ndarray, y_ring: np.ndarray) -> np.ndarray:
    """
    Measured outputs y_i = X^-1 X_d y°_i.

    X, X_d: (..., n, n); y_ring: (nu, n) -> y: (..., nu, n).
    """
    E = np.linalg.solve(X, X_d)
    return np.einsum('...ab,ib->...ia', E, y_ring)


def so3_body_measurements(R: np.ndarray, R_d: np.ndarray, y_ring: np.ndarray) -> np.ndarray:
    """SO(3) outputs y_i = R^T R_d y°_i; R, R_d: (..., 3, 3) -> (..., nu, 3)."""
    # Two 2-operand products: numpy's 3-operand einsum takes a slow unoptimised path.
    inertial = np.einsum('...bc,ic->...ib', R_d, y_ring)            # R_d y°_i
    return np.einsum('...ba,...ib->...ia', R, inertial)


def errors(y: np.ndarray, y_ref: np.ndarray) -> np.ndarray:
    """Error vectors e_i = y_i^r - y_i; y: (..., nu, n), y_ref: (nu, n)."""
    return y_ref - y


def relative_error(X: np.ndarray, X_d: np.ndarray, X_r: np.ndarray) -> np.ndarray:
    """Group error E_r = X^-1 X_d X_r^-1 (eq. stateError); (..., n, n)."""
    return np.linalg.solve(X, X_d) @ np.linalg.inv(X_r)
