"""
Assumption checks of the paper: Assumption 1 (any group) and Assumption 3 (SO(3)).

Assumption 1 (cost locally positive definite) is necessary for the regulator to work at all,
so its violation is an error.  Assumption 3 (three distinct eigenvalues of Y) is what makes
the equilibria isolated and gives the almost-global result of Proposition 2; when it fails
the identity is still locally exponentially stable (Theorem 1 only needs Assumption 1), so it
is reported as a warning.  The paper's own example (y°_1 = e1, y°_2 = e2, equal weights) has
Y = (k_p/2) diag(1, 1, 0): a repeated eigenvalue, hence a warning.
"""

from dataclasses import dataclass

import numpy as np

from ..lie.base import MatrixLieGroup
from .measurements import MeasurementModel


@dataclass(frozen=True)
class AssumptionReport:
    """Outcome of one assumption check: `ok`, a human-readable `message`, `eigenvalues`."""

    name: str
    ok: bool
    message: str
    eigenvalues: tuple[float, ...]


def cost_hessian(group: MatrixLieGroup, meas: MeasurementModel) -> np.ndarray:
    """
    Hessian at E_r = I of the cost (ll) in exponential coordinates, (k, k).

    l(exp(xi)) = (1/2) sum_i w_i |hat(xi) y_i^r|^2 + O(|xi|^3), so H = sum_i w_i G_i^T G_i
    with G_i[:, a] = hat(e_a) y_i^r.
    """
    basis = group.hat(np.eye(group.tangent_dim))                      # (k, n, n)
    G = np.einsum('kab,ib->iak', basis, meas.y_ref)                     # (nu, n, k)
    return np.einsum('i,iak,ial->kl', meas.weights, G, G)


def check_assumption1(group: MatrixLieGroup, meas: MeasurementModel,
                      rel_tol: float = 1e-9) -> AssumptionReport:
    """Assumption 1: the cost (ll) is locally positive definite around E_r = I."""
    eig = np.linalg.eigvalsh(cost_hessian(group, meas))
    scale = max(float(eig[-1]), 1e-300)
    ok = bool(eig[0] > rel_tol * scale)
    if ok:
        msg = (f'Assumption 1 holds for {group.name}: cost Hessian eigenvalues '
               f'{np.round(eig, 6).tolist()} all > 0')
    else:
        null = int(np.sum(eig <= rel_tol * scale))
        msg = (f'Assumption 1 fails for {group.name}: the cost is not locally positive '
               f'definite ({null} of {group.tangent_dim} directions of the group are not '
               f'observed; Hessian eigenvalues {np.round(eig, 6).tolist()}). '
               f'Add reference_directions that are linearly independent '
               f'(SO(3) needs two non-parallel directions, SE(2) two distinct points, '
               f'SE(3) three non-collinear points, SL(3) three independent vectors).')
    return AssumptionReport('assumption1', ok, msg, tuple(float(v) for v in eig))


def check_assumption3(meas: MeasurementModel, k_p: float,
                      rel_tol: float = 1e-6) -> AssumptionReport:
    """Assumption 3: nu >= 2 independent directions and Y = (k_p/2) sum w_i y^r y^r^T distinct."""
    Y = 0.5 * k_p * np.einsum('i,ia,ib->ab', meas.weights, meas.y_ref, meas.y_ref)
    eig = np.linalg.eigvalsh(Y)
    rank = int(np.linalg.matrix_rank(meas.y_ref, tol=1e-9))
    gaps = np.diff(eig)
    scale = max(float(eig[-1]), 1e-300)
    distinct = bool(np.all(gaps > rel_tol * scale))
    ok = rank >= 2 and distinct
    eig_list = np.round(eig, 9).tolist()
    if ok:
        msg = f'Assumption 3 holds: Y eigenvalues {eig_list} are distinct'
    elif rank < 2:
        msg = (f'Assumption 3 fails: only {rank} linearly independent reference direction(s); '
               f'two or more are needed (Y eigenvalues {eig_list})')
    else:
        msg = (f'Assumption 3 fails: Y = (k_p/2) sum_i w_i y_i^r y_i^r^T has repeated '
               f'eigenvalues {eig_list}, so the equilibria of Proposition 2 are not isolated '
               f'and almost-global convergence is not guaranteed (local exponential stability '
               f'still holds). Use unequal direction_weights (e.g. [1.0, 0.5]) or add a third '
               f'direction.')
    return AssumptionReport('assumption3', ok, msg, tuple(float(v) for v in eig))


def so3_equilibria(meas: MeasurementModel, k_p: float) -> np.ndarray:
    """
    Return the four equilibria R_ej* of Proposition 2 (proof, step 1), (4, 3, 3).

    R_e1* = I and R_ej* = 2 u_j u_j^T - I (rotation by pi about the eigenvector u_j of Y)
    written as in the paper: u1 u1^T - u2 u2^T - u3 u3^T etc.
    """
    Y = 0.5 * k_p * np.einsum('i,ia,ib->ab', meas.weights, meas.y_ref, meas.y_ref)
    _, U = np.linalg.eigh(Y)
    out = [np.eye(3)]
    for j in range(3):
        u = U[:, j]
        out.append(2.0 * np.outer(u, u) - np.eye(3))
    return np.stack(out)
