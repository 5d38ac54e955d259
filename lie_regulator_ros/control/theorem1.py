"""
General output regulator of Theorem 1 for any matrix Lie group.

U = Ad_{X^-1} Delta - k_p sum_i P(e_i (y_i^r - e_i)^T)          (U_TH)
Delta = mrp(C delta)                                              (Delta_TH)
delta' = S delta + C^T Q vrp(beta)                                (delta_TH)
beta = -k_I sum_i P(X^-T e_i (y_i^r - e_i)^T X^T)                 (beta_TH)

The printed law is correct (see docs/derivations.md, section Theorem 1); with weights w_i the
sums are weighted, matching the weighted cost (1/2) sum_i w_i |e_i|^2.
"""

from dataclasses import dataclass

import numpy as np

from ..lie.base import MatrixLieGroup
from .exosystem import Exosystem
from .measurements import MeasurementModel


@dataclass(frozen=True)
class Gains:
    """
    Positive gains of the regulator: k_p (proportional), k_i (internal model), k_d.

    k_i = 0 disables the internal-model update (proportional feedback only); k_d is used
    by the SO(3) backstepping law only.
    """

    k_p: float
    k_i: float
    k_d: float = 0.0

    def __post_init__(self) -> None:
        """Validate ranges: k_p > 0, k_i >= 0, k_d >= 0, all finite."""
        for name, value, low_ok in (('k_p', self.k_p, False), ('k_i', self.k_i, True),
                                    ('k_d', self.k_d, True)):
            if not np.isfinite(value) or value < 0.0 or (value == 0.0 and not low_ok):
                bound = '>= 0' if low_ok else '> 0'
                raise ValueError(f'{name}: must be finite and {bound}, got {value}')


def weighted_error_outer(y: np.ndarray, meas: MeasurementModel) -> np.ndarray:
    """Return A = sum_i w_i e_i y_i^T, e_i = y_i^r - y_i; y: (..., nu, n) -> (..., n, n)."""
    e = meas.y_ref - y
    return np.einsum('i,...ia,...ib->...ab', meas.weights, e, y)


def theorem1_law(group: MatrixLieGroup, X: np.ndarray, y: np.ndarray, delta: np.ndarray,
                 gains: Gains, exo: Exosystem, meas: MeasurementModel
                 ) -> tuple[np.ndarray, np.ndarray]:
    """
    Theorem 1, eqs. (U_TH), (Delta_TH), (delta_TH), (beta_TH).

    X: (..., n, n) plant state; y: (..., nu, n) measurements y_i; delta: (..., m).
    Returns (vrp(U) (..., k) body velocity input, delta' (..., m)).
    """
    A = weighted_error_outer(y, meas)
    X_inv = group.inverse(X)
    Delta = group.hat(exo.velocity(delta))
    U = group.adjoint(X_inv, Delta) - gains.k_p * group.project_to_algebra(A)
    beta = -gains.k_i * group.project_to_algebra(
        np.swapaxes(X_inv, -1, -2) @ A @ np.swapaxes(X, -1, -2))
    delta_dot = delta @ exo.S_T + (group.vee(beta) @ group.q.T) @ exo.C
    return group.vee(U), delta_dot


def theorem1_lyapunov(y: np.ndarray, w: np.ndarray, delta: np.ndarray, gains: Gains,
                      meas: MeasurementModel) -> np.ndarray:
    """Lyapunov function (LyapCandidate): (1/2) sum w_i |e_i|^2 + |w - delta|^2 / (2 k_I)."""
    e = meas.y_ref - y
    value = 0.5 * np.einsum('i,...ia,...ia->...', meas.weights, e, e)
    if gains.k_i > 0.0:
        dw = w - delta
        value = value + 0.5 / gains.k_i * np.einsum('...a,...a->...', dw, dw)
    return value


def theorem1_lyapunov_rate(group: MatrixLieGroup, y: np.ndarray, gains: Gains,
                           meas: MeasurementModel) -> np.ndarray:
    """
    Predicted dL/dt = -k_p |P(sum_i w_i e_i y_i^T)|_F^2 along the Theorem 1 closed loop.

    The paper prints -k_p sum_i |P(...)|^2; the derivation gives the norm of the sum
    (docs/derivations.md).  y: (..., nu, n) -> (...).
    """
    P = group.project_to_algebra(weighted_error_outer(y, meas))
    return -gains.k_p * np.einsum('...ab,...ab->...', P, P)
