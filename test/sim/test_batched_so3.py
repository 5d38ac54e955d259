"""The batched structure-of-arrays SO(3) path equals the single-trajectory float path."""

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lie_regulator_ros.config import load_scenario, scenario_with
from lie_regulator_ros.sim import batched_so3
from lie_regulator_ros.sim.closed_loop import _ExactExosystemState, SCALAR_MAX_BATCH, simulate

CONFIG = Path(__file__).resolve().parents[2] / 'config'
SCENARIOS = ['paper_so3_backstepping', 'paper_so3_uncertain_inertia', 'paper_so3_kinematic']
METRICS = ('attitude_error', 'rate_error', 'internal_model_error')
#: Batches larger than SCALAR_MAX_BATCH take the structure-of-arrays path.
N = SCALAR_MAX_BATCH + 2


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


def test_blocks_printed_law_and_inputs_untouched():
    """Blocks change only round-off (BLAS kernels); the printed law; inputs not written."""
    scenario = _scenario('paper_so3_backstepping', law='printed')
    R0, rates, deltas = _starts(scenario, 7, seed=2)
    copies = [a.copy() for a in (R0, rates, deltas)]
    w_of_t = _ExactExosystemState(scenario.exosystem.S, scenario.exosystem.w0)

    def run(max_block):
        return batched_so3.run_batch(scenario, 30, 0.01, R0, scenario.exosystem_initial,
                                     rates, deltas, w_of_t, 3, False, True,
                                     max_block=max_block)

    whole, split = run(7), run(3)
    for key in METRICS:
        np.testing.assert_allclose(whole.metrics[key], split.metrics[key], atol=1e-14)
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
    """Harmonic model with a constant term (row-operation path) and S = 0 models (dense)."""
    scenario = _scenario(name)
    if variant == 'constant_term':
        scenario = scenario_with(scenario, '/**', include_constant=True)
        assert batched_so3._harmonic_pairs(scenario.regulator.internal_model.S,
                                           scenario.regulator.internal_model.C) is not None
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


def test_harmonic_layout_detection():
    """Only the exact harmonic layout takes the row-operation path."""
    exo = _scenario('paper_so3_backstepping').regulator.internal_model
    f = batched_so3._harmonic_pairs(exo.S, exo.C)
    np.testing.assert_array_equal(f[:, :, 0], [[1.0] * 3, [5.0] * 3, [7.0] * 3])
    C = exo.C.copy()
    C[0, 1] = 0.5                                      # reads a sine component too
    assert batched_so3._harmonic_pairs(exo.S, C) is None
    S = exo.S.copy()
    S[0, 3], S[3, 0] = 0.1, -0.1                       # couples two pairs
    assert batched_so3._harmonic_pairs(S, exo.C) is None


@pytest.mark.parametrize('full_state', [True, False])
def test_small_batches_take_the_float_path_with_the_same_result(full_state):
    """Up to SCALAR_MAX_BATCH trajectories: one float run each, same shapes and values."""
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
