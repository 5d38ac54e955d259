"""
Fault injection in the sampled-data loop (deterministic, sim/faults.py).

Paper backstepping scenario (k_p = 2, k_i = 0.4, k_d = 2, dt = 0.01 s, input_timeout
0.05 s = 5 periods).  Measured (this machine; the fault-free sampled loop has
max tr(I - R_e) = 3.5e-3 over [90 s, 100 s]):

* none (gate in the loop): bit-identical to simulate(mode='sampled'); 3.5e-3.
* drop 20 % of the measurement messages (seed 1): bounded (max abs(Omega) 4.3),
  converged: 1.9e-3 over [90, 100] s.
* noise 0.01 on directions and rates alone (not a test case, same run time): 3.5e-3.
* drop 20 % + noise 0.01: converged, 3.5e-3.
* 10 % corrupt messages (NaN, Inf, 1e308, zero, 10x, wrong frame): every one rejected;
  bounded, 0.04 over [40, 60] s.
* delay 3 periods (30 ms <= timeout): bounded, not converged (0.21 over [30, 60] s).
* delay 8 periods (> timeout): SAFE_HOLD throughout (zero command): bounded.
* 0.5 s blackout at t = 20 s: safe command from the first step after the timeout;
  error 0.16 before, peak 1.2 in [20, 30] s, 0.069 over [50, 60] s.
* regulator restart at t = 10 s (fresh internal model): converges again, 0.05 over
  [45, 50] s (fault-free 0.03).

The stated tolerance for drops and noise is 1e-2 over [90 s, 100 s].
"""

from pathlib import Path

import numpy as np
import pytest

from lie_regulator_ros.config import load_scenario, scenario_with
from lie_regulator_ros.sim.closed_loop import simulate
from lie_regulator_ros.sim.faults import drops_message, FaultModel, simulate_faults

BACKSTEPPING = Path(__file__).resolve().parents[2] / 'config' / 'paper_so3_backstepping.yaml'
TOLERANCE = 1e-2


@pytest.fixture(scope='module')
def scenario():
    return load_scenario(BACKSTEPPING)


def _window_max(run, start, end=None):
    tr = run.trajectory
    err = tr.metrics['attitude_error']
    sel = (tr.t >= start - 1e-9) & (tr.t <= (tr.t[-1] if end is None else end) + 1e-9)
    return float(err[sel].max())


def _bounded(run, max_rate=10.0):
    tr = run.trajectory
    assert np.all(np.isfinite(tr.states['X'])) and np.all(np.isfinite(run.commands))
    assert np.max(np.abs(tr.states['rate'])) < max_rate
    assert np.all(np.isfinite(tr.states['delta']))


def test_no_faults_is_the_sampled_loop(scenario):
    run = simulate_faults(scenario, FaultModel(), duration=2.0)
    ref = simulate(scenario, mode='sampled', duration=2.0)
    np.testing.assert_array_equal(run.trajectory.states['X'], ref.states['X'])
    np.testing.assert_array_equal(run.commands, ref.states['command'])
    assert not run.held.any() and sum(run.rejected.values()) == 0


def test_drop_decisions_are_seeded_and_about_the_rate():
    faults = FaultModel(drop=0.2, seed=5)
    lost = [drops_message(faults, k, c, 0) for k in range(2000) for c in range(3)]
    assert lost == [drops_message(faults, k, c, 0) for k in range(2000) for c in range(3)]
    assert 0.18 < np.mean(lost) < 0.22
    assert lost != [drops_message(FaultModel(drop=0.2, seed=6), k, c, 0)
                    for k in range(2000) for c in range(3)]


@pytest.mark.parametrize('faults', [
    FaultModel(drop=0.2, seed=1),
    FaultModel(drop=0.2, direction_noise_std=0.01, rate_noise_std=0.01, seed=3),
], ids=['drop20', 'drop20+noise'])
def test_drops_and_noise_stay_bounded_and_converge(scenario, faults):
    run = simulate_faults(scenario, faults, duration=100.0, record_every=5)
    _bounded(run)
    final = _window_max(run, 90.0)
    print(f'{faults}: max tr(I - R_e) over [90, 100] s = {final:.2e}, dropped '
          f'{run.dropped}, corrupted {run.corrupted}, rejected {run.rejected}, fallback '
          f'steps {run.fallback_steps}, holds {run.hold_reasons}, re-sent {run.republished}')
    assert final < TOLERANCE
    if faults.drop:
        assert run.dropped > 0.15 * 3 * 10000 and run.fallback_steps > 1000


def test_corrupt_messages_are_all_rejected_and_the_loop_stays_bounded(scenario):
    run = simulate_faults(scenario, FaultModel(corrupt=0.1, seed=4), duration=60.0,
                          record_every=5)
    _bounded(run)
    late = _window_max(run, 40.0)
    print(f'corrupt 10 %: {run.corrupted} corrupted, rejected {run.rejected}, max '
          f'tr(I - R_e) over [40, 60] s = {late:.3f}')
    assert run.corrupted > 0.08 * 3 * 6000
    assert sum(run.rejected.values()) == run.corrupted      # every corrupt message refused
    assert late < 0.2


def test_delay_within_the_timeout_stays_bounded(scenario):
    run = simulate_faults(scenario, FaultModel(delay_steps=3), duration=60.0, record_every=5)
    _bounded(run)
    late = _window_max(run, 30.0)
    print(f'delay 3 periods: max tr(I - R_e) over [30, 60] s = {late:.3f}, holds '
          f'{run.hold_reasons}')
    assert late < 0.5
    assert run.hold_reasons == {'no_data': 3}        # the first 3 steps, before any data


def test_delay_beyond_the_timeout_holds_safely(scenario):
    run = simulate_faults(scenario, FaultModel(delay_steps=8), duration=5.0)
    _bounded(run)
    assert run.held.all() and np.all(run.commands == 0.0)
    assert set(run.hold_reasons) == {'no_data', 'stale'}


def test_blackout_gives_the_safe_command_after_the_timeout_and_recovers(scenario):
    dt, timeout = scenario.control_period, 0.05
    run = simulate_faults(scenario, FaultModel(blackout=((20.0, 20.5),)), duration=60.0)
    t = run.trajectory.t
    held_t = t[run.held]
    # Last valid sample at 20 - dt; stale when older than the timeout: from 20 - dt + 0.06.
    assert held_t[0] == pytest.approx(20.0 - dt + timeout + dt)
    assert held_t[-1] == pytest.approx(20.5 - dt)
    assert np.all(run.commands[run.held] == 0.0)
    assert run.hold_reasons == {'stale': len(held_t)}
    assert run.fallback_steps == int(round(timeout / dt))    # the last valid sample, reused
    _bounded(run)
    err = run.trajectory.metrics['attitude_error']
    print(f'blackout: tr(I - R_e) {err[t.searchsorted(19.99)]:.3f} before, max '
          f'{err[(t > 20) & (t < 30)].max():.3f} in [20, 30] s, max {_window_max(run, 50.0):.3f}'
          ' over [50, 60] s')
    assert _window_max(run, 50.0) < 0.1


def test_restart_starts_a_fresh_internal_model_and_converges_again(scenario):
    run = simulate_faults(scenario, FaultModel(restart_steps=(1000,)), duration=50.0,
                          record_every=10)
    tr = run.trajectory
    k = np.searchsorted(tr.t, 10.0)
    assert np.all(tr.states['delta'][k] == 0.0)
    assert np.linalg.norm(tr.states['delta'][k - 1]) > 1.0
    _bounded(run)
    assert _window_max(run, 45.0) < 0.1


def test_saturation_is_reported_and_bounds_the_command(scenario):
    limited = scenario_with(scenario, 'regulator', torque_limit=[5.0, 5.0, np.inf])
    run = simulate_faults(limited, FaultModel(), duration=10.0)
    assert run.saturated > 0
    assert np.all(np.abs(run.commands[:, :2]) <= 5.0)
    assert np.abs(run.commands[:, 2]).max() > 5.0      # inf: no limit on z
