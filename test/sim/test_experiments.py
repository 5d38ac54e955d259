"""Experiments: scenario variants, compare, Monte Carlo (batched) and the equilibria."""

from pathlib import Path

import numpy as np
import pytest

from lie_regulator_ros.config import load_scenario, scenario_with
from lie_regulator_ros.sim import closed_loop, experiments
from lie_regulator_ros.sim.experiments import (compare, equilibrium_escape, montecarlo,
                                               settling_times, uniform_rotations)

CONFIG = Path(__file__).resolve().parents[2] / 'config'


@pytest.fixture(scope='module')
def paper():
    return load_scenario(CONFIG / 'paper_so3_backstepping.yaml')


def test_scenario_with_rebuilds_through_the_config_validation(paper):
    """Overrides go through build_regulator: 'none' zeroes k_I, bad values name the key."""
    none = scenario_with(paper, 'regulator', internal_model='none')
    assert none.regulator.gains.k_i == 0.0
    assert none.regulator.internal_model.state_dim == 3          # S = 0, C = I
    assert paper.regulator.gains.k_i == 0.4                      # original untouched
    const = scenario_with(paper, 'regulator', internal_model='constant')
    np.testing.assert_array_equal(const.regulator.internal_model.S, np.zeros((3, 3)))
    np.testing.assert_array_equal(const.regulator.internal_model.C, np.eye(3))
    assert const.regulator.gains.k_i == 0.4
    w = scenario_with(paper, 'regulator', direction_weights=[1.0, 0.5])
    np.testing.assert_allclose(w.regulator.measurements.weights, [1.0, 0.5])
    shared = scenario_with(paper, '/**', control_period=0.02)
    assert shared.control_period == 0.02
    assert all(v['control_period'] == 0.02 for v in shared.values.values())
    with pytest.raises(ValueError, match=r'regulator\.k_p: must be > 0'):
        scenario_with(paper, 'regulator', k_p=-1.0)
    with pytest.raises(ValueError, match=r'regulator\.k_pp: unknown'):
        scenario_with(paper, 'regulator', k_pp=1.0)
    with pytest.raises(ValueError, match=r'/\*\*\.k_p: unknown shared'):
        scenario_with(paper, '/**', k_p=1.0)


def test_uniform_rotations_are_reproducible_rotations():
    """Seeded, orthogonal with det 1, and Haar-uniform to sampling accuracy."""
    a, b, c = uniform_rotations(2000, 7), uniform_rotations(2000, 7), uniform_rotations(5, 8)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a[:5], c)
    np.testing.assert_allclose(np.swapaxes(a, -1, -2) @ a, np.broadcast_to(np.eye(3), a.shape),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(a), 1.0, atol=1e-12)
    # Haar measure: E[R] = 0 and the angle density is (1 - cos th) / pi, mean pi/2 + 2/pi.
    assert np.max(np.abs(a.mean(axis=0))) < 0.05
    angle = np.arccos(np.clip((np.trace(a, axis1=1, axis2=2) - 1) / 2, -1, 1))
    assert abs(angle.mean() - (np.pi / 2 + 2 / np.pi)) < 0.05


def test_settling_times():
    """First time after which err stays below the threshold; NaN if it ends above."""
    t = np.arange(6.0)
    err = np.array([[5, 5, 5, 5],
                    [5, 0, 0, 5],
                    [0, 5, 0, 5],
                    [0, 0, 0, 5],
                    [0, 0, 0, 5],
                    [0, 0, 0, 0]], dtype=float)
    out = settling_times(t, err, 1.0)
    np.testing.assert_array_equal(out[:3], [2.0, 3.0, 1.0])
    assert out[3] == 5.0
    assert np.isnan(settling_times(t[:5], err[:5], 1.0)[3])
    assert settling_times(t, np.zeros((6, 1)), 1.0)[0] == 0.0


def test_compare_full_internal_model_has_the_smallest_steady_error(paper):
    """
    The internal model matters: 40 s sampled-data runs, steady state = last 20 s.

    max tr(I - R_e) over 20..40 s: proportional ~1.35, constant-velocity PI ~1.86, full ~0.2.
    """
    result = compare(paper, duration=40.0, mode='sampled', window=20.0)
    rows = {r['variant']: r for r in result['rows']}
    assert list(rows) == ['none', 'constant', 'full']
    assert result['best'] == 'full'
    full = rows['full']['steady_attitude_error']
    assert full < 0.5 * min(rows['none']['steady_attitude_error'],
                            rows['constant']['steady_attitude_error'])
    assert set(result['curves']) == {r['label'] for r in result['rows']}


class _Spy:
    """Count the calls of closed_loop.simulate and record the batch shapes."""

    def __init__(self):
        self.calls = []
        self.real = closed_loop.simulate

    def __call__(self, *args, **kwargs):
        poses = kwargs.get('initial_poses')
        self.calls.append(None if poses is None else np.shape(poses))
        return self.real(*args, **kwargs)


def test_montecarlo_is_one_batched_call_and_reproducible(paper, monkeypatch):
    """N attitudes in ONE simulate call with (N, 3, 3) poses; the same seed, same result."""
    spy = _Spy()
    monkeypatch.setattr(experiments.closed_loop, 'simulate', spy)
    a = montecarlo(paper, 6, duration=2.0, seed=11, threshold=0.5)
    assert spy.calls == [(6, 3, 3)]
    assert a.attitude_error.shape == (len(a.t), 6)
    assert a.report['n'] == 6 and a.report['batched_calls'] == 1
    b = montecarlo(paper, 6, duration=2.0, seed=11, threshold=0.5)
    np.testing.assert_array_equal(a.attitude_error, b.attitude_error)
    assert a.report['settling_times_s'] == b.report['settling_times_s']
    c = montecarlo(paper, 6, duration=2.0, seed=12, threshold=0.5)
    assert not np.allclose(a.attitude_error[0], c.attitude_error[0])
    conv = a.attitude_error[-1] < 0.5
    assert a.report['n_converged'] == int(conv.sum())
    assert a.report['fraction_converged'] == pytest.approx(conv.mean())


def test_equilibrium_starts_are_next_to_the_equilibria_and_leave(monkeypatch):
    """
    R(0) = R_d(0) X_r^-1 R_e(0)^T puts R_e(0) 1e-3 rad from R_ej*, at rest otherwise.

    Unequal weights (1, 0.5) satisfy Assumption 3 (Y eigenvalues 0, 0.5, 1); within 20 s
    every start leaves its equilibrium (angle > 0.1 rad), in one batched call.
    """
    scenario = scenario_with(load_scenario(CONFIG / 'paper_so3_backstepping.yaml'),
                             'regulator', direction_weights=[1.0, 0.5])
    spy = _Spy()
    monkeypatch.setattr(experiments.closed_loop, 'simulate', spy)
    res = equilibrium_escape(scenario, 20.0, perturbation=1e-3, per_equilibrium=2, seed=1)
    assert spy.calls == [(6, 3, 3)]
    rep = res.report
    assert rep['assumption3_ok'] is True
    np.testing.assert_allclose(rep['Y_eigenvalues'], [0.0, 0.5, 1.0], atol=1e-12)
    np.testing.assert_allclose(res.distance[0], 1e-3, rtol=1e-6)
    np.testing.assert_allclose(res.attitude_error[0], 4.0, atol=1e-5)   # tr(I - R_ej*) = 4
    assert rep['n_left'] == 6
    for e in rep['equilibria']:
        assert e['n_left'] == 2 and e['time_to_leave_s']['max'] < 20.0
    assert 'note' not in rep


def test_equilibrium_report_notes_the_degenerate_paper_weights(paper):
    """With the paper's equal weights Assumption 3 fails: the report says so."""
    res = equilibrium_escape(paper, 0.5, per_equilibrium=1)
    assert res.report['assumption3_ok'] is False
    assert 'Assumption 3 fails' in res.report['note']
