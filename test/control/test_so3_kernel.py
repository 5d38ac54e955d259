"""
The compiled SO(3) regulator step (control.kernels) equals the reference numpy path.

Runs compiled, and (marker jit_fallback) with NUMBA_DISABLE_JIT=1 as plain Python.
"""

import pickle

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from lie_regulator_ros.control.exosystem import harmonic_exosystem, paper_harmonics
from lie_regulator_ros.control.measurements import MeasurementModel
from lie_regulator_ros.control.regulator import RegulatorConfig, SampledRegulator
from lie_regulator_ros.control.theorem1 import Gains

from .closed_loop_fd import random_rotation

EXO = harmonic_exosystem(paper_harmonics(), 3, include_constant=True)
pytestmark = pytest.mark.jit_fallback


@pytest.mark.parametrize('mode, law, limit', [
    ('backstepping', 'corrected', None), ('backstepping', 'printed', None),
    ('kinematic', 'corrected', None), ('backstepping', 'corrected', [0.3, 0.3, 0.3]),
    ('kinematic', 'corrected', [0.5, np.inf, 0.5])])
def test_kernel_matches_reference(mode, law, limit):
    rng = np.random.default_rng(0)
    J = np.array([[2.0, 0.1, 0.0], [0.1, 1.5, 0.2], [0.0, 0.2, 1.0]])
    meas = MeasurementModel(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.6, 0.0, 0.8]]),
                            X_r=random_rotation(rng), weights=np.array([1.0, 0.5, 0.8]))
    cfg = RegulatorConfig(mode=mode, gains=Gains(2.0, 0.4, 2.0), internal_model=EXO,
                          measurements=meas, law=law, inertia=J, command_limit=limit)
    fast, ref = SampledRegulator(cfg), SampledRegulator(cfg, fast=False)
    assert fast.backend in ('numba', 'python') and ref.backend == 'numpy'
    sf = sr = fast.initial_state(attitude=random_rotation(rng),
                                 delta=rng.normal(size=EXO.state_dim))
    for k in range(30):
        y = np.stack([random_rotation(rng)[:, 0] for _ in range(3)])
        rate = rng.normal(size=3)
        dt = 0.01 if k % 3 else 0.013
        uf, sf, inf = fast.step(sf, y, rate, dt)
        ur, sr, inr = ref.step(sr, y, rate, dt)
        np.testing.assert_allclose(uf, ur, atol=1e-12, rtol=1e-12)
        np.testing.assert_allclose(sf.delta, sr.delta, atol=1e-12, rtol=1e-12)
        np.testing.assert_allclose(sf.attitude, sr.attitude, atol=1e-12)
        assert inf.cost == pytest.approx(inr.cost, rel=1e-12)
        assert inf.saturated == inr.saturated
        if mode == 'backstepping':
            np.testing.assert_allclose(inf.rate_error, inr.rate_error, atol=1e-12)
            np.testing.assert_allclose(inf.omega_c, inr.omega_c, atol=1e-12)


def test_kernel_falls_back_to_hold_on_nonfinite_input():
    meas = MeasurementModel(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    reg = SampledRegulator(RegulatorConfig(mode='backstepping', gains=Gains(2.0, 0.4, 2.0),
                                           internal_model=EXO, measurements=meas))
    state = reg.initial_state()
    u, nxt, info = reg.step(state, np.array([[np.nan, 0.0, 0.0], [0.0, 1.0, 0.0]]),
                            np.zeros(3), 0.01)
    assert info.held and np.all(u == 0.0) and np.all(np.isfinite(nxt.delta))


@pytest.mark.filterwarnings('ignore:invalid value encountered:RuntimeWarning')
@pytest.mark.parametrize('bad', [np.inf, -np.inf, np.nan])
def test_kernel_holds_on_nonfinite_rate_like_reference(bad):
    """An Inf rate holds (math.sin(inf) would raise) exactly as the numpy path does."""
    meas = MeasurementModel(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    cfg = RegulatorConfig(mode='backstepping', gains=Gains(2.0, 0.4, 2.0),
                          internal_model=EXO, measurements=meas)
    fast, ref = SampledRegulator(cfg), SampledRegulator(cfg, fast=False)
    y = np.eye(3)[:2]
    _u, state, _info = fast.step(fast.initial_state(), y, np.array([0.1, 0.2, 0.3]), 0.01)
    rate = np.array([0.1, bad, 0.3])
    uf, sf, inf = fast.step(state, y, rate, 0.01)
    ur, sr, inr = ref.step(state, y, rate, 0.01)
    assert inf.held and inr.held and np.all(uf == 0.0) and np.all(ur == 0.0)
    np.testing.assert_allclose(sf.delta, sr.delta, atol=1e-12)
    np.testing.assert_allclose(sf.attitude, sr.attitude, atol=1e-12)
    np.testing.assert_array_equal(sf.last_rate, sr.last_rate)


def _config(mode='backstepping', **kw):
    J = np.array([[2.0, 0.1, 0.0], [0.1, 1.5, 0.2], [0.0, 0.2, 1.0]])
    meas = MeasurementModel(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.6, 0.0, 0.8]]),
                            weights=np.array([1.0, 0.5, 0.8]))
    return RegulatorConfig(mode=mode, gains=Gains(2.0, 0.4, 2.0), internal_model=EXO,
                           measurements=meas, inertia=J, **kw)


unit = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).map(np.array).filter(
    lambda v: np.linalg.norm(v) > 0.1).map(lambda v: v / np.linalg.norm(v))


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from(['backstepping', 'kinematic']),
       st.sampled_from(['corrected', 'printed']), st.booleans())
def test_measured_attitude_and_feedforward_match_reference(seed, mode, law, feedforward):
    """step(attitude=X) and step_feedforward on the kernel = the numpy path, to 1e-12."""
    cfg = _config(mode, law=law)
    fast, ref = SampledRegulator(cfg), SampledRegulator(cfg, fast=False)
    rng = np.random.default_rng(seed)
    sf = sr = fast.initial_state(attitude=random_rotation(rng),
                                 delta=rng.normal(size=EXO.state_dim))
    for k in range(4):
        y = np.stack([random_rotation(rng)[:, 0] for _ in range(3)])
        rate, X = rng.normal(size=3), random_rotation(rng)
        att = X if k % 2 else None
        if feedforward:
            v, a = rng.normal(size=3), rng.normal(size=3)
            uf, sf, inf = fast.step_feedforward(sf, y, rate, 0.01, v, a, attitude=att)
            ur, sr, inr = ref.step_feedforward(sr, y, rate, 0.01, v, a, attitude=att)
        else:
            uf, sf, inf = fast.step(sf, y, rate, 0.01, attitude=att)
            ur, sr, inr = ref.step(sr, y, rate, 0.01, attitude=att)
        np.testing.assert_allclose(uf, ur, atol=1e-12, rtol=1e-12)
        np.testing.assert_allclose(sf.delta, sr.delta, atol=1e-12, rtol=1e-12)
        np.testing.assert_allclose(sf.attitude, sr.attitude, atol=1e-12)
        np.testing.assert_allclose(sf.last_command, sr.last_command, atol=1e-12, rtol=1e-12)
        assert sf.steps == sr.steps == k + 1
        assert inf.cost == pytest.approx(inr.cost, rel=1e-12)
        if mode == 'backstepping':
            np.testing.assert_allclose(inf.omega_c, inr.omega_c, atol=1e-12)
        else:
            assert inf.omega_c is None and inf.rate_error is None


@pytest.mark.parametrize('rate', [np.array([0.1, 0.2, 0.3]), np.array([np.nan, 0.0, 0.0]),
                                  None])
def test_hold_matches_reference(rate):
    """The compiled hold = the numpy hold (model propagated, attitude by the valid rate)."""
    cfg = _config()
    fast, ref = SampledRegulator(cfg), SampledRegulator(cfg, fast=False)
    y = np.eye(3)
    _, state, _ = ref.step(ref.initial_state(delta=np.arange(EXO.state_dim) / 10.0), y,
                           np.array([0.3, -0.2, 0.1]), 0.01)
    uf, sf, inf = fast.hold(state, rate, 0.02)
    ur, sr, inr = ref.hold(state, rate, 0.02)
    np.testing.assert_array_equal(uf, ur)
    np.testing.assert_allclose(sf.delta, sr.delta, atol=1e-13)
    np.testing.assert_allclose(sf.attitude, sr.attitude, atol=1e-13)
    assert sf.last_command is None and sr.last_command is None
    assert inf.held and inr.held and np.isnan(inf.cost)
    np.testing.assert_array_equal(sf.last_rate, sr.last_rate)


def test_state_is_immutable_picklable_and_replaceable():
    """RegulatorState: read-only fields, replace(), pickle round trip, repr."""
    reg = SampledRegulator(_config())
    _, state, info = reg.step(reg.initial_state(), np.eye(3), np.ones(3), 0.01)
    with pytest.raises(ValueError):
        state.delta[0] = 1.0
    with pytest.raises(AttributeError):
        state.delta = np.zeros(EXO.state_dim)
    assert state.replace(steps=7).steps == 7 and state.steps == 1
    clone = pickle.loads(pickle.dumps(state))
    np.testing.assert_array_equal(clone.delta, state.delta)
    np.testing.assert_array_equal(clone.last_command, state.last_command)
    assert 'RegulatorState(' in repr(state) and 'StepInfo(' in repr(info)
    info2 = pickle.loads(pickle.dumps(info))
    assert info2.cost == info.cost and info2.saturated == info.saturated
    again = pickle.loads(pickle.dumps(reg))
    assert again.backend == reg.backend


def test_wrong_shapes_raise_like_the_reference():
    """A y of the wrong shape is refused by the kernel and raises on the numpy path."""
    reg = SampledRegulator(_config())
    with pytest.raises(ValueError):
        reg.step(reg.initial_state(), np.eye(3)[:2], np.zeros(3), 0.01)
