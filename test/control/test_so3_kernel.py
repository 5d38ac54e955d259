"""The Python SO(3) kernel equals the reference numpy path (the native one: test_so3_native)."""

import numpy as np
import pytest

from lie_regulator_ros.control.exosystem import harmonic_exosystem, paper_harmonics
from lie_regulator_ros.control.measurements import MeasurementModel
from lie_regulator_ros.control.regulator import RegulatorConfig, SampledRegulator
from lie_regulator_ros.control.theorem1 import Gains

from .closed_loop_fd import random_rotation

EXO = harmonic_exosystem(paper_harmonics(), 3, include_constant=True)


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
    fast, ref = SampledRegulator(cfg, native=False), SampledRegulator(cfg, fast=False)
    assert fast._kernel is not None and ref._kernel is None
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
    fast, ref = SampledRegulator(cfg, native=False), SampledRegulator(cfg, fast=False)
    y = np.eye(3)[:2]
    _u, state, _info = fast.step(fast.initial_state(), y, np.array([0.1, 0.2, 0.3]), 0.01)
    rate = np.array([0.1, bad, 0.3])
    uf, sf, inf = fast.step(state, y, rate, 0.01)
    ur, sr, inr = ref.step(state, y, rate, 0.01)
    assert inf.held and inr.held and np.all(uf == 0.0) and np.all(ur == 0.0)
    np.testing.assert_allclose(sf.delta, sr.delta, atol=1e-12)
    np.testing.assert_allclose(sf.attitude, sr.attitude, atol=1e-12)
    np.testing.assert_array_equal(sf.last_rate, sr.last_rate)
