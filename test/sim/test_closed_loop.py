"""Closed-loop runs of the shipped scenarios: the paper's Section 5 and the SE(2) example."""

from pathlib import Path

import numpy as np
import pytest

from lie_regulator_ros.config import load_scenario
from lie_regulator_ros.sim.closed_loop import simulate
from lie_regulator_ros.sim.report import checkpoints, window_max

CONFIG = Path(__file__).resolve().parents[2] / 'config'


def _scenario(name: str):
    return load_scenario(CONFIG / f'{name}.yaml')


def _window(traj, key: str, t0: float, t1: float) -> np.ndarray:
    mask = (traj.t >= t0 - 1e-9) & (traj.t <= t1 + 1e-9)
    return traj.metrics[key][mask]


@pytest.mark.slow
def test_backstepping_paper_scenario_converges():
    """
    Perfect inertia, corrected law, continuous mode, dt = 0.01, horizon 200 s.

    tr(I - R_e) drops below 1e-6 between 100 and 200 s (1.8e-4 at 100 s, 1.3e-8 at 200 s in
    the 400 s run); the whole last 10 s must be below 1e-6 and the velocity and
    internal-model errors must have decayed too.
    """
    traj = simulate(_scenario('paper_so3_backstepping'), duration=200.0, dt=0.01,
                    mode='continuous', record_every=50, full_state=False)
    assert traj.t[-1] == pytest.approx(200.0)
    att = traj.metrics['attitude_error']
    assert att[0] > 3.0                                  # starts almost upside down
    assert np.max(_window(traj, 'attitude_error', 190.0, 200.0)) < 1e-6
    assert np.max(_window(traj, 'rate_error', 190.0, 200.0)) < 1e-3
    assert traj.metrics['internal_model_error'][-1] < 1e-2
    assert traj.metrics['internal_model_error'][-1] < 1e-2 * traj.metrics[
        'internal_model_error'][0]


@pytest.mark.slow
def test_uncertain_inertia_is_bounded_with_nonzero_residual():
    """
    Plant J = diag(2.2, 1.3, 1.1), controller J = diag(2, 1.5, 1), horizon 150 s.

    Practical regulation as the paper reports: over the last 50 s the attitude error stays
    bounded and small (< 0.2) but does not go to zero (max > 5e-3, where the perfect-inertia
    run is ~1e-4), the velocity error keeps a residual of order 0.1 rad/s and the internal
    model does not converge.
    """
    traj = simulate(_scenario('paper_so3_uncertain_inertia'), duration=150.0,
                    record_every=10, full_state=False)
    steady = window_max(traj, 50.0)
    assert np.all(np.isfinite(traj.metrics['attitude_error']))
    assert 5e-3 < steady['attitude_error'] < 0.2
    assert 0.05 < steady['rate_error'] < 2.0
    assert np.min(_window(traj, 'internal_model_error', 100.0, 150.0)) > 0.1


def test_se2_run_converges():
    """
    SE(2) mobile robots, Theorem 1, its file's 120 s horizon at dt = 0.01.

    |log E_r| falls from ~2.9 to below 0.05 over the last 30 s and the internal-model error
    decreases steadily (a 600 s run reaches |log E_r| ~ 1e-5).
    """
    scenario = _scenario('se2_two_robots')
    assert scenario.group.name == 'SE2'
    traj = simulate(scenario, record_every=10, full_state=False)
    att, im = traj.metrics['attitude_error'], traj.metrics['internal_model_error']
    assert att[0] > 2.0
    assert np.max(_window(traj, 'attitude_error', 90.0, 120.0)) < 0.05
    assert np.max(_window(traj, 'internal_model_error', 100.0, 120.0)) < 0.2 * im[0]
    assert traj.metrics['rate_error'] is None


@pytest.mark.slow
def test_kinematic_paper_scenario_converges():
    """
    Proposition 2 (body rate as input), horizon 300 s at dt = 0.01.

    Slower than the backstepping loop: tr(I - R_e) = 2e-2 at 100 s, 9e-4 at 200 s,
    7e-5 at 300 s (5e-6 at 400 s).
    """
    traj = simulate(_scenario('paper_so3_kinematic'), duration=300.0, record_every=50,
                    full_state=False)
    assert traj.metrics['attitude_error'][-1] < 1e-3
    assert np.max(_window(traj, 'attitude_error', 250.0, 300.0)) < 2e-3
    assert np.max(_window(traj, 'attitude_error', 250.0, 300.0)) < 0.05 * np.max(
        _window(traj, 'attitude_error', 50.0, 100.0))
    assert traj.metrics['internal_model_error'][-1] < 0.2
    assert traj.metrics['rate_error'] is None


def test_sampled_and_continuous_agree_at_small_dt():
    """
    Independent consistency: ZOH control at period h vs the law inside the RK stages.

    Over the first 3 s at h = 5 ms the attitudes agree to < 1e-2 rad (6.8e-3), and halving
    h halves the gap (zero-order hold is first order: 1.36e-2 at 10 ms).
    """
    scenario = _scenario('paper_so3_backstepping')

    def gap(h: float) -> float:
        cont = simulate(scenario, duration=3.0, dt=h, mode='continuous')
        samp = simulate(scenario, duration=3.0, dt=h, mode='sampled')
        assert cont.t.shape == samp.t.shape
        np.testing.assert_allclose(cont.t, samp.t, atol=1e-9)
        R_rel = np.swapaxes(cont.states['X'], -1, -2) @ samp.states['X']
        angle = np.arccos(np.clip((np.trace(R_rel, axis1=-2, axis2=-1) - 1.0) / 2, -1, 1))
        return float(np.max(angle))

    g1, g2 = gap(0.01), gap(0.005)
    assert g2 < 1e-2
    assert 1.8 < g1 / g2 < 2.2


def test_batched_metrics_only_run_matches_single_runs():
    """A batch of initial attitudes with full_state=False equals one run per attitude."""
    scenario = _scenario('paper_so3_backstepping')
    rng = np.random.default_rng(3)
    from scipy.spatial.transform import Rotation
    R0 = Rotation.random(3, random_state=rng).as_matrix()
    batch = simulate(scenario, duration=1.0, initial_poses=R0, record_every=5,
                     full_state=False)
    assert batch.states == {}
    for key in ('attitude_error', 'rate_error', 'internal_model_error'):
        assert batch.metrics[key].shape == (len(batch.t), 3)
    full = simulate(scenario, duration=1.0, initial_poses=R0, record_every=5)
    for b in range(3):
        single = simulate(scenario, duration=1.0, initial_poses=R0[b], record_every=5)
        for key in ('attitude_error', 'rate_error', 'internal_model_error'):
            np.testing.assert_allclose(batch.metrics[key][:, b], single.metrics[key],
                                       rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(full.metrics[key][:, b], single.metrics[key],
                                       rtol=1e-10, atol=1e-12)


def test_initial_rates_and_deltas_override_the_start():
    """initial_rates / initial_deltas set Omega(0) and delta(0) (continuous mode only)."""
    scenario = _scenario('paper_so3_backstepping')
    w0 = scenario.exosystem.w0
    traj = simulate(scenario, duration=0.1, initial_rates=[0.1, 0.2, 0.3],
                    initial_deltas=w0)
    np.testing.assert_allclose(traj.states['rate'][0], [0.1, 0.2, 0.3])
    np.testing.assert_allclose(traj.states['delta'][0], w0)
    assert traj.metrics['internal_model_error'][0] == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match='initial_rates'):
        simulate(scenario, duration=0.1, mode='sampled', initial_rates=[0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match='initial_rates'):
        simulate(_scenario('paper_so3_kinematic'), duration=0.1,
                 initial_rates=[0.0, 0.0, 0.0])


def test_checkpoints_report_the_times_within_the_run():
    """Checkpoints are taken at 0, 10, ... s, only within the duration; None if undefined."""
    traj = simulate(_scenario('paper_so3_kinematic'), duration=12.0, record_every=10,
                    full_state=False)
    entries = checkpoints(traj)
    assert [e['t'] for e in entries] == [0.0, 10.0]
    assert all(e['rate_error'] is None for e in entries)
    assert entries[0]['attitude_error'] == pytest.approx(traj.metrics['attitude_error'][0])
    i10 = int(np.argmin(np.abs(traj.t - 10.0)))
    assert entries[1]['internal_model_error'] == pytest.approx(
        traj.metrics['internal_model_error'][i10])
