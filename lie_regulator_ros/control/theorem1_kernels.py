"""
The general regulator of Theorem 1 on SE(2) scalars: one compiled law evaluation.

A transcription of :func:`.theorem1.theorem1_law` for ``group = lie.SE2`` on floats and
tuples (elements as 9-tuples, tangents as 3-tuples, :mod:`lie_regulator_ros.lie.se2_kernels`),
compiled by numba (:func:`lie_regulator_ros.lie.jit.jit`), so that the continuous SE(2)
simulator (``sim.se2_kernels``) evaluates it inside its RKMK4 stages without a Python call.
With e_i = y_i^r - y_i and the weights w_i of the cost (LyapCandidate)::

    U = Ad_{X^-1} Delta - k_p P(sum_i w_i e_i y_i^T)                 (U_TH)
    Delta = mrp(C delta)                                             (Delta_TH)
    delta' = S delta + C^T Q vrp(beta)                               (delta_TH)
    beta = -k_I P(X^-T (sum_i w_i e_i y_i^T) X^T)                    (beta_TH)

test/sim/test_se2_kernels.py checks it against the numpy reference at random states
(hypothesis) to 1e-12.
"""

import numpy as np

from ..lie import kernels as so3
from ..lie import se2_kernels as se2
from ..lie.jit import jit


@jit(inline=True)
def law(X: tuple, y: np.ndarray, delta: np.ndarray, S: np.ndarray, C: np.ndarray,
        k_p: float, k_i: float, weights: np.ndarray, y_ref: np.ndarray,
        delta_dot: np.ndarray) -> tuple:
    """
    Evaluate Theorem 1 on SE(2), eqs. (U_TH), (Delta_TH), (delta_TH), (beta_TH).

    X: the plant's element (9-tuple); y (nu, 3): the measurements y_i (homogeneous);
    delta (m,): the internal model's state; S (m, m), C (3, m): the internal model (dense);
    weights (nu,) and y_ref (nu, 3): w_i and y_i^r of the measurement model.  Returns vrp(U)
    (3-tuple, the body velocity input) and writes delta' (m,) into delta_dot.  A =
    sum_i w_i e_i y_i^T is the weighted error outer product of ``weighted_error_outer``.
    """
    a00 = a01 = a02 = a10 = a11 = a12 = a20 = a21 = a22 = 0.0
    for i in range(y.shape[0]):
        w = weights[i]
        y0, y1, y2 = y[i, 0], y[i, 1], y[i, 2]
        e0, e1, e2 = w * (y_ref[i, 0] - y0), w * (y_ref[i, 1] - y1), w * (y_ref[i, 2] - y2)
        a00 += e0 * y0
        a01 += e0 * y1
        a02 += e0 * y2
        a10 += e1 * y0
        a11 += e1 * y1
        a12 += e1 * y2
        a20 += e2 * y0
        a21 += e2 * y1
        a22 += e2 * y2
    A = (a00, a01, a02, a10, a11, a12, a20, a21, a22)
    m = delta.shape[0]
    d0 = d1 = d2 = 0.0                      # C delta (Delta_TH)
    for j in range(m):
        dj = delta[j]
        d0 += C[0, j] * dj
        d1 += C[1, j] * dj
        d2 += C[2, j] * dj
    ad = se2.adjoint_inv(X, (d0, d1, d2))   # vrp(Ad_{X^-1} Delta)
    pa = se2.project_to_algebra(A)          # vrp(P(A))
    u = (ad[0] - k_p * pa[0], ad[1] - k_p * pa[1], ad[2] - k_p * pa[2])     # (U_TH)
    X_inv = se2.inverse(X)
    M = so3.mul(so3.mul(se2.transpose(X_inv), A), se2.transpose(X))     # any 3 x 3 product
    pb = se2.project_to_algebra(M)          # vrp(P(X^-T A X^T))
    q0 = -k_i * pb[0] * se2.Q_DIAG[0]       # Q vrp(beta), beta = -k_I P(...) (beta_TH)
    q1 = -k_i * pb[1] * se2.Q_DIAG[1]
    q2 = -k_i * pb[2] * se2.Q_DIAG[2]
    for r in range(m):                      # (delta_TH)
        acc = 0.0
        for j in range(m):
            acc += S[r, j] * delta[j]
        delta_dot[r] = acc + (C[0, r] * q0 + C[1, r] * q1 + C[2, r] * q2)
    return u
