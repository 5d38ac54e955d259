"""
The simulator's single-trajectory integrator keeps R in SO(3) over 10^6 steps.

Issue 3: R stays orthogonal to 1e-12 over 10^6 steps without re-orthonormalising.  This
runs the compiled RKMK4 loop the simulator uses for one trajectory
(:func:`lie_regulator_ros.sim.kernels.continuous_chunk`) on the paper's closed loop from a
tumbling start; the batched numpy integrator has its own long-run tests in
test_integrators.py.
"""

from pathlib import Path

import numpy as np
import pytest

from lie_regulator_ros.config import load_scenario, scenario_with
from lie_regulator_ros.sim.closed_loop import simulate

CONFIG = Path(__file__).resolve().parents[2] / 'config'


def _max_orthogonality_error(X: np.ndarray) -> tuple[float, float]:
    err = np.abs(np.swapaxes(X, -1, -2) @ X - np.eye(3)).max()
    return float(err), float(np.abs(np.linalg.det(X) - 1.0).max())


def _run(steps: int, record_every: int):
    scenario = scenario_with(load_scenario(CONFIG / 'paper_so3_backstepping.yaml'), 'plant',
                             initial_rate=[3.0, -2.0, 1.5])
    return simulate(scenario, duration=steps * 0.01, dt=0.01, mode='continuous',
                    record_every=record_every)


@pytest.mark.slow
def test_million_steps_stay_in_so3():
    """R and R_d stay orthogonal to 1e-12 over 10^6 RKMK4 steps."""
    traj = _run(1_000_000, 100_000)
    for key in ('X', 'X_d'):
        err, det = _max_orthogonality_error(traj.states[key])
        assert err < 1e-12 and det < 1e-12, (key, err, det)


def test_ten_thousand_steps_stay_in_so3():
    """R stays orthogonal to 1e-13 over 10^4 steps."""
    traj = _run(10_000, 1000)
    assert _max_orthogonality_error(traj.states['X'])[0] < 1e-13
    assert traj.steps == 10_000
