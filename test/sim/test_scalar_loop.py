"""The float single-trajectory path equals the batched numpy path of the simulator."""

from pathlib import Path

import numpy as np
import pytest

from lie_regulator_ros.config import load_scenario, scenario_with
from lie_regulator_ros.sim.closed_loop import simulate

CONFIG = Path(__file__).resolve().parents[2] / 'config'


@pytest.mark.parametrize('name', ['paper_so3_backstepping', 'paper_so3_uncertain_inertia',
                                  'paper_so3_kinematic'])
def test_scalar_path_equals_batched_path(name):
    scenario = scenario_with(load_scenario(CONFIG / f'{name}.yaml'), 'regulator',
                             direction_weights=[1.0, 0.6])
    single = simulate(scenario, duration=3.0, dt=0.01, mode='continuous')
    batch = simulate(scenario, duration=3.0, dt=0.01, mode='continuous',
                     initial_poses=scenario.plant.initial_pose[None])
    for key in ('X', 'X_d', 'delta') + (('rate',) if 'rate' in single.states else ()):
        np.testing.assert_allclose(single.states[key], batch.states[key][:, 0], atol=1e-12,
                                   err_msg=key)
    np.testing.assert_allclose(single.metrics['attitude_error'],
                               batch.metrics['attitude_error'][:, 0], atol=1e-12)
