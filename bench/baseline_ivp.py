"""
The continuous closed loop as one ODE for ``scipy.integrate.solve_ivp``: simulator baseline.

State vector (length 21 + 2 m): R (9, row-major), R_d (9), Omega (3), delta (m), w (m)::

    R'      = R Omega_x                       rigid-body attitude (body rate)
    R_d'    = (C_true w)_x R_d                exosystem attitude, X_d' = mrp(C w) X_d
    J Omega' = -Omega x J Omega + Gamma       true inertia J (plant section)
    delta'  = from the law                    internal model
    w'      = S_true w                        exosystem state (integrated, not exact)

with Gamma and delta' from :func:`lie_regulator_ros.control.so3.backstepping_law` (the
controller's inertia and the law of the regulator section) at the measurements
y_i = R^T R_d y°_i.  This is the same closed loop as the package's continuous mode
(:func:`lie_regulator_ros.sim.closed_loop.simulate`), written the way a user of scipy
would: a flat state and a general-purpose adaptive integrator.
"""

from typing import Callable

import numpy as np
from scipy.integrate import solve_ivp

from lie_regulator_ros.control import so3 as so3_laws
from lie_regulator_ros.control.measurements import so3_body_measurements

#: The tolerances the benchmark prescribes (issue 7).
RTOL = 1e-9
ATOL = 1e-12


def _hat(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def closed_loop_rhs(scenario) -> tuple[Callable[[float, np.ndarray], np.ndarray], np.ndarray]:
    """Return (rhs(t, x), x0) of the scenario's continuous backstepping closed loop."""
    reg = scenario.regulator
    if scenario.plant.model != 'rigid_body' or reg.mode != 'backstepping':
        raise ValueError('closed_loop_rhs: needs a rigid_body plant with a backstepping law')
    model, meas = reg.internal_model, reg.measurements
    exo = scenario.exosystem
    m, m_true = model.state_dim, exo.state_dim
    J_true = scenario.plant.inertia
    J_true_inv = np.linalg.inv(J_true)
    S_true, C_true = exo.S, exo.C
    y_ring = meas.y_ring
    i_om, i_d = 18, 21
    i_w = i_d + m

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        R = x[0:9].reshape(3, 3)
        R_d = x[9:18].reshape(3, 3)
        om = x[i_om:i_d]
        delta = x[i_d:i_w]
        w = x[i_w:]
        y = so3_body_measurements(R, R_d, y_ring)
        out = so3_laws.backstepping_law(R, om, y, delta, reg.inertia, reg.gains, model, meas,
                                        law=reg.law)
        dx = np.empty_like(x)
        dx[0:9] = (R @ _hat(om)).ravel()
        dx[9:18] = (_hat(C_true @ w) @ R_d).ravel()
        dx[i_om:i_d] = J_true_inv @ (out.torque - np.cross(om, J_true @ om))
        dx[i_d:i_w] = out.delta_dot
        dx[i_w:] = S_true @ w
        return dx

    x0 = np.concatenate([np.asarray(scenario.plant.initial_pose, float).ravel(),
                         np.asarray(scenario.exosystem_initial, float).ravel(),
                         np.asarray(scenario.plant.initial_rate, float), np.zeros(m),
                         np.asarray(exo.w0, float)])
    assert x0.shape == (21 + m + m_true,)
    return rhs, x0


def split_state(x: np.ndarray, m: int) -> dict:
    """Split a state vector into R (3, 3), R_d (3, 3), rate (3,), delta (m,), w."""
    return {'X': x[0:9].reshape(3, 3), 'X_d': x[9:18].reshape(3, 3), 'rate': x[18:21],
            'delta': x[21:21 + m], 'w': x[21 + m:]}


def solve(scenario, duration: float, rtol: float = RTOL, atol: float = ATOL,
          method: str = 'RK45') -> tuple[dict, object]:
    """Integrate the closed loop over [0, duration]; return (final state dict, OdeResult)."""
    rhs, x0 = closed_loop_rhs(scenario)
    sol = solve_ivp(rhs, (0.0, float(duration)), x0, method=method, rtol=rtol, atol=atol,
                    t_eval=[float(duration)])
    if not sol.success:
        raise RuntimeError(f'solve_ivp failed: {sol.message}')
    return split_state(sol.y[:, -1], scenario.regulator.internal_model.state_dim), sol


def rotation_distance(A: np.ndarray, B: np.ndarray) -> float:
    """Frobenius distance |A - B|_F of two 3x3 matrices (~ sqrt(2) x angle for small angles)."""
    return float(np.linalg.norm(np.asarray(A) - np.asarray(B)))


def final_state_errors(a: dict, b: dict) -> dict:
    """Compare two final states: attitude / exosystem attitude distance, rate, delta."""
    return {'attitude_fro': rotation_distance(a['X'], b['X']),
            'exo_attitude_fro': rotation_distance(a['X_d'], b['X_d']),
            'rate': float(np.linalg.norm(a['rate'] - b['rate'])),
            'internal_model': float(np.linalg.norm(a['delta'] - b['delta']))}
