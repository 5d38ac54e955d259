"""
SO(3) laws: Proposition 2 (Omega as input) and Proposition 3 (backstepping torque).

Notation: R body attitude, Omega body rate, y_i body measurements, y_i^r references,
e_i = y_i^r - y_i, sigma = sum_i w_i (e_i x y_i^r), alpha = (k_p / 2) sigma,
M = sum_i w_i (y_i^r)_x (y_i)_x, Omega~ = Omega - Omega^c.

Proposition 2, eqs. (Omega_CoSO3)-(beta_CoSO3):
    Omega^c = R^T C delta + (k_p/2) sum_i e_i x y_i^r
    delta'  = S delta + C^T Q beta,  Q = 2 I,  beta = (k_I/2) R sum_i e_i x y_i^r

Proposition 3, eqs. (SO3-BS-Gamma), (SO3-BS-Beta): the printed form has three coefficient
typos (docs/derivations.md derives the correction; test/control shows that only the
corrected law makes dL_bs/dt <= 0):
    corrected:  Gamma = Omega x J Omega - J (Omega x R^T Delta) + J R^T Delta'
                        + sigma + (k_p/2) J M (Omega~ + alpha) - k_D Omega~
                beta  = (k_I/2) R (sigma + (k_p/2) M^T J Omega~)
    printed:    2 sigma in place of sigma, k_p in place of k_p/2 in Gamma and in beta.

Disturbance estimate (docs/derivations.md, "Constant disturbance torque"): for a plant
J Omega' = -Omega x J Omega + Gamma + d with d a constant body-frame torque, the torque is
Gamma - d_hat and d_hat' = k_gamma Omega~, which makes L_bs + |d - d_hat|^2 / (2 k_gamma)
non-increasing (its rate is the nominal -(k_p/2)|sigma|^2 - k_D |Omega~|^2).
"""

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .exosystem import Exosystem
from .measurements import MeasurementModel
from .theorem1 import Gains, theorem1_lyapunov

LAWS = ('corrected', 'printed')
#: (c_sigma, c_gamma, c_beta) of :func:`backstepping_terms`; the printed eqs. (SO3-BS-Gamma),
#: (SO3-BS-Beta) have (2, 1, 1) where the Lyapunov derivation gives (1, 1/2, 1/2).
LAW_COEFFICIENTS = {'corrected': (1.0, 0.5, 0.5), 'printed': (2.0, 1.0, 1.0)}


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product a x b (the paper's a ^ b) over the last axis."""
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def _rot_T(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R^T v; R (..., 3, 3), v (..., 3)."""
    return np.einsum('...ba,...b->...a', R, v)


def _rot(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R v; R (..., 3, 3), v (..., 3)."""
    return np.einsum('...ab,...b->...a', R, v)


def error_torque(y: np.ndarray, meas: MeasurementModel) -> np.ndarray:
    """Return sigma = sum_i w_i e_i x y_i^r, e_i = y_i^r - y_i; y (..., nu, 3) -> (..., 3)."""
    e = meas.y_ref - y
    return np.einsum('i,...ia->...a', meas.weights, _cross(e, meas.y_ref))


def kinematic_law(R: np.ndarray, y: np.ndarray, delta: np.ndarray, gains: Gains,
                  exo: Exosystem, meas: MeasurementModel) -> tuple[np.ndarray, np.ndarray]:
    """
    Proposition 2, eqs. (Omega_CoSO3), (Delta_CoSO3), (delta_CoSO3), (beta_CoSO3).

    R: (..., 3, 3); y: (..., nu, 3); delta: (..., m).
    Returns (Omega^c (..., 3) body-rate command, delta' (..., m)).
    """
    sigma = error_torque(y, meas)
    omega_c = _rot_T(R, exo.velocity(delta)) + 0.5 * gains.k_p * sigma
    beta = 0.5 * gains.k_i * _rot(R, sigma)
    delta_dot = delta @ exo.S_T + 2.0 * (beta @ exo.C)
    return omega_c, delta_dot


@dataclass(frozen=True)
class BacksteppingOutput:
    """
    Everything Proposition 3 computes at one instant (all batched over leading axes).

    torque: (..., 3) Gamma (less the disturbance estimate d_hat); delta_dot: (..., m);
    omega_c: (..., 3) virtual rate Omega^c; rate_error: (..., 3) Omega~ = Omega - Omega^c;
    sigma: (..., 3) sum_i w_i e_i x y_i^r; disturbance_dot: (..., 3) d_hat' = k_gamma Omega~
    (zero for k_gamma = 0).
    """

    torque: np.ndarray
    delta_dot: np.ndarray
    omega_c: np.ndarray
    rate_error: np.ndarray
    sigma: np.ndarray
    disturbance_dot: np.ndarray


def backstepping_law(R: np.ndarray, omega: np.ndarray, y: np.ndarray, delta: np.ndarray,
                     J: np.ndarray, gains: Gains, exo: Exosystem, meas: MeasurementModel,
                     law: str = 'corrected', disturbance: Optional[np.ndarray] = None,
                     k_gamma: float = 0.0) -> BacksteppingOutput:
    """
    Proposition 3, eqs. (SO3-BS-Gamma), (SO3-BS-Beta) with (Delta_TH), (delta_TH).

    R: (..., 3, 3); omega: (..., 3); y: (..., nu, 3); delta: (..., m); J: (3, 3) symmetric,
    the controller's inertia; law: 'corrected' (default, Lyapunov-consistent) or 'printed'
    (the equations exactly as printed in the paper); disturbance: d_hat (..., 3), the
    estimate of a constant body-frame torque, subtracted from Gamma (None: zero); k_gamma:
    its adaptation gain (d_hat' = k_gamma Omega~, module docstring).
    """
    if law not in LAWS:
        raise ValueError(f'law: must be one of {LAWS}, got {law!r}')
    return backstepping_terms(R, omega, y, delta, J, gains, exo, meas,
                              *LAW_COEFFICIENTS[law], disturbance=disturbance,
                              k_gamma=k_gamma)


def backstepping_terms(R: np.ndarray, omega: np.ndarray, y: np.ndarray, delta: np.ndarray,
                       J: np.ndarray, gains: Gains, exo: Exosystem, meas: MeasurementModel,
                       c_sigma: float, c_gamma: float, c_beta: float,
                       disturbance: Optional[np.ndarray] = None,
                       k_gamma: float = 0.0) -> BacksteppingOutput:
    """
    Proposition 3 with explicit coefficients (see LAW_COEFFICIENTS).

    Gamma = Omega x J Omega - J (Omega x R^T Delta) + J R^T Delta' + c_sigma sigma
            + c_gamma k_p J M (Omega~ + alpha) - k_D Omega~ - d_hat,
    beta  = (k_I/2) R (sigma + c_beta k_p M^T J Omega~),  delta' = S delta + 2 C^T beta,
    d_hat' = k_gamma Omega~ (disturbance estimate, module docstring).
    """
    y_ref = meas.y_ref
    w = meas.weights
    sigma = np.einsum('i,...ia->...a', w, _cross(y_ref - y, y_ref))
    alpha = 0.5 * gains.k_p * sigma
    body_Delta = _rot_T(R, exo.velocity(delta))
    omega_c = body_Delta + alpha
    rate_error = omega - omega_c
    # M = sum_i w_i (y_i^r)x (y_i)x = sum_i w_i (y_i y_i^r^T - (y_i^r . y_i) I)
    wy_ref = w[:, None] * y_ref
    M = (np.einsum('...ia,ib->...ab', y, wy_ref)
         - np.sum(y * wy_ref, axis=(-2, -1))[..., None, None] * np.eye(3))
    J_T = np.ascontiguousarray(J.T)
    feed = np.einsum('...ba,...b->...a', M, rate_error @ J_T)          # M^T J Omega~
    beta = 0.5 * gains.k_i * _rot(R, sigma + c_beta * gains.k_p * feed)
    delta_dot = delta @ exo.S_T + 2.0 * (beta @ exo.C)
    torque = (_cross(omega, omega @ J_T)
              + (_rot_T(R, exo.velocity(delta_dot)) - _cross(omega, body_Delta)
                 + c_gamma * gains.k_p * np.einsum('...ab,...b->...a', M, rate_error + alpha)
                 ) @ J_T
              + c_sigma * sigma
              - gains.k_d * rate_error)
    if disturbance is not None:
        torque = torque - disturbance
    return BacksteppingOutput(torque=torque, delta_dot=delta_dot, omega_c=omega_c,
                              rate_error=rate_error, sigma=sigma,
                              disturbance_dot=k_gamma * rate_error)


def backstepping_lyapunov(y: np.ndarray, w: np.ndarray, delta: np.ndarray,
                          rate_error: np.ndarray, J: np.ndarray, gains: Gains,
                          meas: MeasurementModel,
                          disturbance_error: Optional[np.ndarray] = None,
                          k_gamma: float = 0.0) -> np.ndarray:
    """
    L_bs = L + (1/2) Omega~^T J Omega~ (proof of Proposition 3); returns (...).

    With disturbance_error d - d_hat (..., 3) and k_gamma > 0, adds |d - d_hat|^2 /
    (2 k_gamma), the disturbance estimate's term (docs/derivations.md).
    """
    out = (theorem1_lyapunov(y, w, delta, gains, meas)
           + 0.5 * np.einsum('...a,ab,...b->...', rate_error, J, rate_error))
    if disturbance_error is not None:
        out = out + np.einsum('...a,...a->...', disturbance_error,
                              disturbance_error) / (2.0 * k_gamma)
    return out


def backstepping_lyapunov_rate(sigma: np.ndarray, rate_error: np.ndarray,
                               gains: Gains) -> np.ndarray:
    """Predicted dL_bs/dt = -(k_p/2)|sigma|^2 - k_D |Omega~|^2 for the corrected law."""
    return (-0.5 * gains.k_p * np.einsum('...a,...a->...', sigma, sigma)
            - gains.k_d * np.einsum('...a,...a->...', rate_error, rate_error))


def kinematic_lyapunov_rate(sigma: np.ndarray, gains: Gains) -> np.ndarray:
    """Predicted dL/dt = -(k_p/2)|sigma|^2 along the Proposition 2 closed loop."""
    return -0.5 * gains.k_p * np.einsum('...a,...a->...', sigma, sigma)
