"""
Straight numpy transcription of the paper's printed SO(3) laws: the benchmark baseline.

This is the code a first implementation would write from the paper, one numpy call per
symbol (``np.cross`` for a wedge, a 3x3 ``hat`` matrix for each ``(.)_x``, one ``@`` per
product, a Python loop over the sum) and no precomputation beyond the constant matrices.
It is *not* used by the package; test/bench/test_baselines.py checks that it computes the
same thing as :func:`lie_regulator_ros.control.so3.backstepping_law` and
:func:`lie_regulator_ros.control.theorem1.theorem1_law` (to 1e-12), so that the speed
comparison in bench_regulator_step.py is honest.

Printed equations (paper Section 4.2, with (Delta_TH), (delta_TH) of Theorem 1)::

    Gamma = Omega_x J Omega - J Omega_x R^T Delta + J R^T Delta'
            + 2 sum_i (e_i ^ y_i^r)
            + J k_p sum_i (y_i^r)_x (y_i^r - e_i)_x (Omega~ + alpha) - k_D Omega~
    beta  = k_I / 2 sum_i (k_p R (y_i^r - e_i)_x (y_i^r)_x J^T Omega~ + R (e_i ^ y_i^r))
    Delta = C delta,  delta' = S delta + C^T Q vrp(beta),  Q = Q_so(3) = 2 I
    alpha = k_p sum_i 0.5 (e_i ^ y_i^r),  Omega^c = R^T Delta + alpha,  Omega~ = Omega - Omega^c

with the corrected coefficients (docs/derivations.md) selectable: c_sigma multiplies the
sum in Gamma (printed 2, corrected 1), c_gamma and c_beta multiply k_p in the Gamma and
beta feedback terms (printed 1, corrected 1/2).  The paper's sums are unweighted.
"""

import numpy as np

#: (c_sigma, c_gamma, c_beta) of the printed law and of the Lyapunov-consistent correction.
PRINTED = (2.0, 1.0, 1.0)
CORRECTED = (1.0, 0.5, 0.5)

#: Q_so(3) = D^T D: tr(a_x^T b_x) = a^T Q b.
Q_SO3 = 2.0 * np.eye(3)


def hat(v: np.ndarray) -> np.ndarray:
    """Return the 3x3 skew matrix v_x with v_x a = v ^ a."""
    return np.array([[0.0, -v[2], v[1]],
                     [v[2], 0.0, -v[0]],
                     [-v[1], v[0], 0.0]])


def vee(A: np.ndarray) -> np.ndarray:
    """Return vrp(A) of a skew 3x3 matrix (inverse of :func:`hat`)."""
    return np.array([A[2, 1], A[0, 2], A[1, 0]])


def backstepping_transcription(R: np.ndarray, Omega: np.ndarray, y: np.ndarray,
                               delta: np.ndarray, J: np.ndarray, k_p: float, k_i: float,
                               k_d: float, S: np.ndarray, C: np.ndarray, y_ref: np.ndarray,
                               coefficients: tuple = PRINTED
                               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Evaluate (SO3-BS-Gamma), (SO3-BS-Beta), (Delta_TH), (delta_TH) as printed.

    R (3, 3) attitude; Omega (3,) body rate; y (nu, 3) body measurements; delta (m,);
    J (3, 3) the controller's inertia; S (m, m), C (3, m) the internal model; y_ref (nu, 3)
    the references y_i^r; coefficients (c_sigma, c_gamma, c_beta), :data:`PRINTED` or
    :data:`CORRECTED`.  Returns (Gamma (3,), beta (3,), delta' (m,)).
    """
    c_sigma, c_gamma, c_beta = coefficients
    nu = len(y_ref)
    e = [y_ref[i] - y[i] for i in range(nu)]
    sum_wedge = np.zeros(3)
    for i in range(nu):
        sum_wedge = sum_wedge + np.cross(e[i], y_ref[i])
    alpha = k_p * 0.5 * sum_wedge
    Delta = C @ delta
    Omega_c = R.T @ Delta + alpha
    Omega_t = Omega - Omega_c
    # beta (SO3-BS-Beta)
    beta_sum = np.zeros(3)
    for i in range(nu):
        beta_sum = beta_sum + (c_beta * k_p * R @ hat(y_ref[i] - e[i]) @ hat(y_ref[i]) @ J.T
                               @ Omega_t
                               + R @ np.cross(e[i], y_ref[i]))
    beta = k_i / 2.0 * beta_sum
    # (delta_TH), (Delta_TH)
    delta_dot = S @ delta + C.T @ Q_SO3 @ beta
    Delta_dot = C @ delta_dot
    # Gamma (SO3-BS-Gamma)
    gamma_sum = np.zeros(3)
    for i in range(nu):
        gamma_sum = gamma_sum + hat(y_ref[i]) @ hat(y_ref[i] - e[i]) @ (Omega_t + alpha)
    Gamma = (hat(Omega) @ J @ Omega
             - J @ hat(Omega) @ R.T @ Delta
             + J @ R.T @ Delta_dot
             + c_sigma * sum_wedge
             + J @ (c_gamma * k_p * gamma_sum)
             - k_d * Omega_t)
    return Gamma, beta, delta_dot


def theorem1_transcription(X: np.ndarray, y: np.ndarray, delta: np.ndarray, k_p: float,
                           k_i: float, S: np.ndarray, C: np.ndarray, y_ref: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray]:
    """
    Evaluate (U_TH), (Delta_TH), (delta_TH), (beta_TH) as printed, on SO(3).

    P(A) = (A - A^T) / 2 is the orthogonal projection onto so(3) and Ad_{X^-1} Delta =
    X^-1 Delta X.  Shapes as in :func:`backstepping_transcription`.  Returns
    (vrp(U) (3,), delta' (m,)).
    """
    def P(A: np.ndarray) -> np.ndarray:
        return 0.5 * (A - A.T)

    nu = len(y_ref)
    e = [y_ref[i] - y[i] for i in range(nu)]
    X_inv = np.linalg.inv(X)
    Delta = hat(C @ delta)
    u_sum = np.zeros((3, 3))
    b_sum = np.zeros((3, 3))
    for i in range(nu):
        u_sum = u_sum + P(np.outer(e[i], y_ref[i] - e[i]))
        b_sum = b_sum + P(X_inv.T @ np.outer(e[i], y_ref[i] - e[i]) @ X.T)
    U = X_inv @ Delta @ X - k_p * u_sum
    beta = -k_i * b_sum
    delta_dot = S @ delta + C.T @ Q_SO3 @ vee(beta)
    return vee(U), delta_dot
