"""Sampled regulator: attitude propagation, exact internal-model update, law dispatch."""

import numpy as np
import pytest
import scipy.integrate

from lie_regulator_ros import lie
from lie_regulator_ros.control import so3 as laws
from lie_regulator_ros.control.exosystem import harmonic_exosystem, paper_harmonics
from lie_regulator_ros.control.measurements import MeasurementModel
from lie_regulator_ros.control.regulator import RegulatorConfig, SampledRegulator
from lie_regulator_ros.control.theorem1 import Gains

from .closed_loop_fd import random_rotation, skew

EXO = harmonic_exosystem(paper_harmonics(), 3)
MEAS = MeasurementModel(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
GAINS = Gains(2.0, 0.4, 2.0)
J = np.diag([2.0, 1.5, 1.0])


def _regulator(mode='backstepping', **kw):
    return SampledRegulator(RegulatorConfig(mode=mode, gains=GAINS, internal_model=EXO,
                                            measurements=MEAS, inertia=J, **kw))


def test_coning_update_matches_ode_for_linear_rate():
    reg = _regulator()
    rng = np.random.default_rng(0)
    dt = 0.05
    v0 = rng.normal(size=3)
    v1 = v0 + dt * rng.normal(size=3) * 5.0     # a rate that changes by O(dt) per step
    state = reg.initial_state()
    _, state, _ = reg.step(state, MEAS.y_ref, v0, dt)

    def f(t, x):
        return (x.reshape(3, 3) @ skew(v0 + (v1 - v0) * t / dt)).ravel()

    sol = scipy.integrate.solve_ivp(f, (0, dt), np.eye(3).ravel(), rtol=1e-13, atol=1e-13,
                                    method='DOP853')
    R = reg.propagate_attitude(state, v1, dt)
    coning_error = np.abs(R - sol.y[:, -1].reshape(3, 3)).max()
    plain = lie.SO3.exp(0.5 * dt * (v0 + v1))
    assert coning_error < 1e-7
    assert coning_error < 1e-2 * np.abs(plain - sol.y[:, -1].reshape(3, 3)).max()


def test_zoh_propagation_is_exact_for_held_rate():
    reg = _regulator('kinematic')
    rng = np.random.default_rng(1)
    v = rng.normal(size=3)
    state = reg.initial_state(attitude=random_rotation(rng))
    _, state1, _ = reg.step(state, MEAS.y_ref, v, 0.1)
    R = reg.propagate_attitude(state1, v, 0.1)
    np.testing.assert_allclose(R, state.attitude @ lie.SO3.exp(0.1 * v), atol=1e-14)


def test_step_uses_the_law_and_exact_internal_model_update():
    reg = _regulator()
    rng = np.random.default_rng(2)
    R = random_rotation(rng)
    y = np.stack([random_rotation(rng)[:, 0], random_rotation(rng)[:, 0]])
    om = rng.normal(size=3)
    state = reg.initial_state(attitude=R, delta=rng.normal(size=EXO.state_dim))
    torque, nxt, info = reg.step(state, y, om, 0.02)
    out = laws.backstepping_law(R, om, y, state.delta, J, GAINS, EXO, MEAS)
    np.testing.assert_allclose(torque, out.torque, atol=1e-14)
    b = out.delta_dot - EXO.S @ state.delta
    sol = scipy.integrate.solve_ivp(lambda t, d: EXO.S @ d + b, (0, 0.02), state.delta,
                                    rtol=1e-12, atol=1e-12, method='DOP853')
    np.testing.assert_allclose(nxt.delta, sol.y[:, -1], atol=1e-10)
    assert nxt.steps == 1 and info.cost > 0.0


def test_general_mode_needs_matching_dimensions():
    with pytest.raises(ValueError, match="needs mode 'general'"):
        RegulatorConfig(mode='kinematic', gains=GAINS, internal_model=EXO, measurements=MEAS,
                        group=lie.SE3)
    with pytest.raises(ValueError, match='internal_model: C has 3 rows'):
        RegulatorConfig(mode='general', gains=GAINS, internal_model=EXO, measurements=MEAS,
                        group=lie.SE3)


def test_saturation_and_anti_windup():
    rng = np.random.default_rng(3)
    limit = np.array([0.1, 0.2, np.inf])
    reg = SampledRegulator(RegulatorConfig(mode='backstepping', gains=GAINS, internal_model=EXO,
                                           measurements=MEAS, inertia=J, command_limit=limit))
    free = _regulator()
    R = random_rotation(rng)
    y = np.stack([random_rotation(rng)[:, 0], random_rotation(rng)[:, 0]])
    om = 3.0 * rng.normal(size=3)
    state = reg.initial_state(attitude=R, delta=rng.normal(size=EXO.state_dim))
    u, nxt, info = reg.step(state, y, om, 0.01)
    u_free, _, _ = free.step(state, y, om, 0.01)
    assert info.saturated
    np.testing.assert_allclose(u, np.clip(u_free, -limit, limit))
    # anti-windup: no innovation, delta only follows its own dynamics
    np.testing.assert_allclose(nxt.delta, EXO.transition(0.01) @ state.delta, atol=1e-14)


def test_hold_preserves_internal_model_error_and_commands_zero():
    reg = _regulator()
    rng = np.random.default_rng(4)
    w = rng.normal(size=EXO.state_dim)
    state = reg.initial_state(delta=rng.normal(size=EXO.state_dim))
    err0 = np.linalg.norm(w - state.delta)
    for _ in range(50):
        u, state, info = reg.hold(state, None, 0.01)
        w = EXO.transition(0.01) @ w
        assert info.held and not np.any(u)
    assert np.linalg.norm(w - state.delta) == pytest.approx(err0, rel=1e-12)


def test_bad_command_limit():
    with pytest.raises(ValueError, match='command_limit: each axis must be > 0'):
        RegulatorConfig(mode='backstepping', gains=GAINS, internal_model=EXO,
                        measurements=MEAS, command_limit=[1.0, 0.0, 1.0])


@pytest.mark.parametrize('prediction', ['linear', 'none'])
def test_command_prediction(prediction):
    rng = np.random.default_rng(5)
    cfg = dict(mode='backstepping', gains=GAINS, internal_model=EXO, measurements=MEAS,
               inertia=J)
    reg = SampledRegulator(RegulatorConfig(command_prediction=prediction, **cfg))
    state = reg.initial_state(delta=rng.normal(size=EXO.state_dim))
    y = np.stack([random_rotation(rng)[:, 0], random_rotation(rng)[:, 0]])
    u0, state, _ = reg.step(state, y, rng.normal(size=3), 0.01)
    raw0 = state.last_command
    np.testing.assert_array_equal(u0, raw0)           # nothing to extrapolate from yet
    u1, state, _ = reg.step(state, y, rng.normal(size=3), 0.01)
    expected = 1.5 * state.last_command - 0.5 * raw0 if prediction == 'linear' \
        else state.last_command
    np.testing.assert_allclose(u1, expected, atol=1e-14)
    _, held, _ = reg.hold(state, None, 0.01)
    assert held.last_command is None                   # no extrapolation across a hold
