"""A batch of SO(3) trajectories (compiled, in parallel) equals each trajectory run alone."""

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lie_regulator_ros.config import load_scenario, scenario_with
from lie_regulator_ros.sim import closed_loop
from lie_regulator_ros.sim.closed_loop import simulate

CONFIG = Path(__file__).resolve().parents[2] / 'config'
SCENARIOS = ['paper_so3_backstepping', 'paper_so3_uncertain_inertia', 'paper_so3_kinematic']
METRICS = ('attitude_error', 'rate_error', 'internal_model_error')
#: Batch size of the tests (the parallel loop splits it between the threads).
N = 6


def _scenario(name: str, **regulator):
    scenario = load_scenario(CONFIG / f'{name}.yaml')
    return scenario_with(scenario, 'regulator', **regulator) if regulator else scenario


def _starts(scenario, n: int, seed: int) -> tuple:
    """Return n random attitudes (n, 3, 3), rates (n, 3) or None and deltas (n, m)."""
    rng = np.random.default_rng(seed)
    R0 = Rotation.random(n, random_state=rng).as_matrix()
    rates = (rng.normal(size=(n, 3)) if scenario.plant.model == 'rigid_body' else None)
    deltas = rng.normal(size=(n, scenario.regulator.internal_model.state_dim))
    return R0, rates, deltas


def _single(scenario, R0, rate, delta, **kw):
    return simulate(scenario, mode='continuous', initial_poses=R0, initial_rates=rate,
                    initial_deltas=delta, **kw)


@pytest.mark.parametrize('name', SCENARIOS)
def test_batched_metrics_equal_single_trajectories(name):
    """full_state=False: the per-step metrics of a batch equal those of each single run."""
    scenario = _scenario(name, direction_weights=[1.0, 0.6])
    R0, rates, deltas = _starts(scenario, N, seed=11)
    batch = _single(scenario, R0, rates, deltas, duration=1.5, dt=0.01, full_state=False)
    assert batch.states == {}
    for b in range(N):
        one = _single(scenario, R0[b], None if rates is None else rates[b], deltas[b],
                      duration=1.5, dt=0.01, full_state=False)
        np.testing.assert_allclose(batch.t, one.t)
        for key in METRICS:
            if one.metrics[key] is None:
                assert batch.metrics[key] is None
                continue
            assert batch.metrics[key].shape == (len(batch.t), N)
            np.testing.assert_allclose(batch.metrics[key][:, b], one.metrics[key],
                                       rtol=0.0, atol=1e-12, err_msg=key)


@pytest.mark.parametrize('name', SCENARIOS)
def test_batched_states_equal_single_trajectories(name):
    """full_state=True with record_every: states and metrics, in today's shapes."""
    scenario = _scenario(name)
    R0, rates, deltas = _starts(scenario, 2 * N, seed=5)
    shape = (2, N)
    batch = _single(scenario, R0.reshape(shape + (3, 3)),
                    None if rates is None else rates.reshape(shape + (3,)),
                    deltas.reshape(shape + (-1,)), duration=1.0, dt=0.01, record_every=7)
    T = len(batch.t)
    assert T == len(range(0, 100, 7)) + 1 and batch.t[-1] == pytest.approx(1.0)
    m = deltas.shape[-1]
    assert batch.states['X'].shape == (T,) + shape + (3, 3)
    assert batch.states['X_d'].shape == (T,) + shape + (3, 3)
    assert batch.states['delta'].shape == (T,) + shape + (m,)
    assert batch.states['w'].shape == (T, scenario.exosystem.state_dim)
    assert ('rate' in batch.states) == (rates is not None)
    for b in range(2 * N):
        i, j = divmod(b, N)
        one = _single(scenario, R0[b], None if rates is None else rates[b], deltas[b],
                      duration=1.0, dt=0.01, record_every=7)
        for key in ('X', 'X_d', 'delta', 'rate'):
            if key in one.states:
                np.testing.assert_allclose(batch.states[key][:, i, j], one.states[key],
                                           rtol=0.0, atol=1e-12, err_msg=key)
        for key in METRICS:
            if one.metrics[key] is not None:
                np.testing.assert_allclose(batch.metrics[key][:, i, j], one.metrics[key],
                                           rtol=0.0, atol=1e-12, err_msg=key)


def test_chunks_printed_law_and_inputs_untouched(monkeypatch):
    """Chunking the steps changes nothing; the printed law; the inputs are not written."""
    scenario = _scenario('paper_so3_backstepping', law='printed')
    R0, rates, deltas = _starts(scenario, 7, seed=2)
    copies = [a.copy() for a in (R0, rates, deltas)]

    def run():
        return _single(scenario, R0, rates, deltas, duration=0.3, dt=0.01, record_every=3,
                       full_state=False)

    whole = run()
    monkeypatch.setattr(closed_loop, 'CHUNK_STEPS', 7)
    split = run()
    for key in METRICS:
        np.testing.assert_array_equal(whole.metrics[key], split.metrics[key])
    for a, b in zip((R0, rates, deltas), copies):
        np.testing.assert_array_equal(a, b)
    one = _single(scenario, R0[4], rates[4], deltas[4], duration=0.3, dt=0.01,
                  record_every=3, full_state=False)
    for key in METRICS:
        np.testing.assert_allclose(whole.metrics[key][:, 4], one.metrics[key], atol=1e-12)


def test_large_rotation_steps_and_progress():
    """Fast tumbling (|Omega| dt ~ 0.5 rad per step) still matches; progress is reported."""
    scenario = _scenario('paper_so3_backstepping')
    R0, rates, deltas = _starts(scenario, N, seed=8)
    rates[:3] = [[50.0, 0.0, 0.0], [0.0, -30.0, 20.0], [1e-9, 0.0, 0.0]]
    seen = []
    batch = _single(scenario, R0, rates, deltas, duration=0.2, dt=0.01, full_state=True,
                    progress=seen.append)
    assert seen and all(0.0 <= f < 1.0 for f in seen)
    X = batch.states['X']
    np.testing.assert_allclose(np.einsum('...ba,...bc->...ac', X, X) - np.eye(3), 0.0, atol=1e-13)
    for b in range(3):
        one = _single(scenario, R0[b], rates[b], deltas[b], duration=0.2, dt=0.01)
        np.testing.assert_allclose(X[:, b], one.states['X'], atol=1e-12)
        np.testing.assert_allclose(batch.states['rate'][:, b], one.states['rate'],
                                   rtol=1e-13, atol=1e-11)


@pytest.mark.parametrize('name', ['paper_so3_backstepping', 'paper_so3_kinematic'])
@pytest.mark.parametrize('variant', ['constant_term', 'constant', 'none'])
def test_internal_model_variants(name, variant):
    """Harmonic model with a constant term and S = 0 models (other sparsity patterns)."""
    scenario = _scenario(name)
    if variant == 'constant_term':
        scenario = scenario_with(scenario, '/**', include_constant=True)
    else:
        scenario = scenario_with(scenario, 'regulator', internal_model=variant)
    R0, rates, deltas = _starts(scenario, N, seed=4)
    batch = _single(scenario, R0, rates, deltas, duration=0.5, dt=0.01, full_state=False)
    for b in range(N):
        one = _single(scenario, R0[b], None if rates is None else rates[b], deltas[b],
                      duration=0.5, dt=0.01, full_state=False)
        for key in METRICS:
            if one.metrics[key] is None:
                assert batch.metrics[key] is None
            else:
                np.testing.assert_allclose(batch.metrics[key][:, b], one.metrics[key],
                                           rtol=0.0, atol=1e-12, err_msg=key)


@pytest.mark.parametrize('full_state', [True, False])
def test_batch_size_does_not_change_a_trajectory(full_state):
    """Two trajectories alone or among six: same shapes and values."""
    scenario = _scenario('paper_so3_backstepping')
    R0, rates, deltas = _starts(scenario, N, seed=9)
    big = _single(scenario, R0, rates, deltas, duration=0.3, dt=0.01, record_every=4,
                  full_state=full_state)
    small = _single(scenario, R0[:2], rates[:2], deltas[:2], duration=0.3, dt=0.01,
                    record_every=4, full_state=full_state)
    np.testing.assert_allclose(small.t, big.t)
    assert small.states.keys() == big.states.keys()
    for key, value in small.states.items():
        ref = big.states[key] if key == 'w' else big.states[key][:, :2]
        assert value.shape == ref.shape
        np.testing.assert_allclose(value, ref, rtol=0.0, atol=1e-12, err_msg=key)
    for key in METRICS:
        np.testing.assert_allclose(small.metrics[key], big.metrics[key][:, :2], rtol=0.0,
                                   atol=1e-12, err_msg=key)
