"""The compiled single-trajectory loop equals the batched numpy reference integrator."""

from pathlib import Path

import numpy as np
import pytest

from lie_regulator_ros.config import load_scenario, scenario_with
from lie_regulator_ros.control import so3 as laws
from lie_regulator_ros.control.measurements import so3_body_measurements
from lie_regulator_ros.sim.closed_loop import _ExactExosystemState, simulate
from lie_regulator_ros.sim.integrators import so3_rkmk4_step

CONFIG = Path(__file__).resolve().parents[2] / 'config'


@pytest.mark.parametrize('name', ['paper_so3_backstepping', 'paper_so3_uncertain_inertia',
                                  'paper_so3_kinematic'])
def test_compiled_loop_equals_numpy_rkmk4(name):
    """sim.kernels' RKMK4 closed loop = so3_rkmk4_step on the numpy laws, step by step."""
    scenario = scenario_with(load_scenario(CONFIG / f'{name}.yaml'), 'regulator',
                             direction_weights=[1.0, 0.6])
    dt, n = 0.01, 200
    traj = simulate(scenario, duration=n * dt, dt=dt, mode='continuous')
    reg, plant = scenario.regulator, scenario.plant
    rigid = plant.model == 'rigid_body'
    exo, model, meas = scenario.exosystem, reg.internal_model, reg.measurements
    w_of_t = _ExactExosystemState(exo.S, exo.w0)
    J, J_inv = plant.inertia, np.linalg.inv(plant.inertia)

    def field(t, R, z):
        # R: (2, 3, 3) = (plant, reference); z = (Omega, delta) or delta
        X, X_d = R[0], R[1]
        y = so3_body_measurements(X, X_d, meas.y_ring)
        xi_d = X_d.T @ exo.velocity(w_of_t(t))
        if rigid:
            om, delta = z[:3], z[3:]
            out = laws.backstepping_law(X, om, y, delta, reg.inertia, reg.gains, model, meas,
                                        law=reg.law)
            om_dot = J_inv @ (out.torque - np.cross(om, J @ om))
            return np.stack([om, xi_d]), np.concatenate([om_dot, out.delta_dot])
        command, delta_dot = laws.kinematic_law(X, y, z, reg.gains, model, meas)
        return np.stack([command, xi_d]), delta_dot

    R = np.stack([plant.initial_pose, scenario.exosystem_initial])
    z = np.concatenate([plant.initial_rate, np.zeros(model.state_dim)]) if rigid \
        else np.zeros(model.state_dim)
    for k in range(n):
        R, z = so3_rkmk4_step(field, k * dt, R, z, dt)
    np.testing.assert_allclose(traj.states['X'][-1], R[0], atol=1e-11)
    np.testing.assert_allclose(traj.states['X_d'][-1], R[1], atol=1e-11)
    np.testing.assert_allclose(traj.states['delta'][-1], z[3:] if rigid else z, atol=1e-10)
    if rigid:
        np.testing.assert_allclose(traj.states['rate'][-1], z[:3], atol=1e-10)
