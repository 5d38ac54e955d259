"""The input gate's step rule, safe_step and the actuator limits from the parameter table."""

import numpy as np
import pytest

from lie_regulator_ros import config
from lie_regulator_ros.control.input_checks import (
    DIRECTION, InputGate, InputLimits, InputSpec, RATE, Selection)
from lie_regulator_ros.control.regulator import guard_command, safe_step, SampledRegulator

MS = 1_000_000
SPECS = {0: InputSpec(DIRECTION, 'direction 0', 1.0, 'base_link'),
         1: InputSpec(DIRECTION, 'direction 1', 2.0, 'base_link'),
         'imu': InputSpec(RATE, 'imu', 1.0, 'base_link')}


def _gate(timeout=0.05):
    return InputGate(SPECS, InputLimits(normalize_tolerance=0.05, max_rate=10.0,
                                        timeout=timeout))


def _offer_all(gate, stamp_ns):
    gate.offer(0, np.array([1.0, 0.0, 0.0]), stamp_ns, 'base_link')
    gate.offer(1, np.array([0.0, 2.0, 0.0]), stamp_ns, 'base_link')
    gate.offer('imu', np.array([0.1, 0.0, 0.0]), stamp_ns, 'base_link')


def test_no_data_then_fresh_then_fallback_then_stale():
    gate = _gate()
    sel = gate.select(0)
    assert not sel.ok and sel.reason == 'no_data' and 'direction 0' in sel.detail
    _offer_all(gate, 100 * MS)
    assert gate.select(100 * MS).ok and gate.select(100 * MS).fallback == ()
    sel = gate.select(150 * MS)                     # age == timeout: still valid
    assert sel.ok and set(sel.fallback) == {0, 1, 'imu'}
    sel = gate.select(150 * MS + 1)
    assert not sel.ok and sel.reason == 'stale' and 'input_timeout 0.05 s' in sel.detail
    assert sel.values == {}


def test_rejections_keep_the_last_valid_sample_and_are_counted():
    gate = _gate()
    _offer_all(gate, 100 * MS)
    cases = [(0, [np.nan, 0, 0], 110, 'base_link', 'nonfinite'),
             (0, [1e308, 1e308, 0], 110, 'base_link', 'bad_norm'),
             (1, [0, 0, 0], 110, 'base_link', 'zero_norm'),
             (1, [0, 2.0, 0], 110, 'camera', 'wrong_frame'),
             (1, [0, 2.0, 0], 90, 'base_link', 'out_of_order'),
             ('imu', [11.0, 0, 0], 110, 'base_link', 'too_fast')]
    for key, v, t_ms, frame, reason in cases:
        verdict = gate.offer(key, np.array(v, dtype=float), t_ms * MS, frame)
        assert not verdict.ok and verdict.reason == reason, (key, v, verdict)
    assert gate.offer(0, np.array([1.0, 0, 0]), 100 * MS, 'base_link').reason == 'duplicate'
    assert gate.duplicates == 1 and gate.rejected == len(cases)
    assert gate.offer(0, np.array([1.0, 0, 0]), 10**12, 'base_link',
                      now_ns=200 * MS).reason == 'future'
    sel = gate.select(110 * MS)
    assert sel.ok and set(sel.fallback) == {0, 1, 'imu'}
    np.testing.assert_array_equal(sel.values[1], [0.0, 2.0, 0.0])


def test_norm_within_tolerance_is_rescaled_and_exact_norm_left_alone():
    gate = _gate()
    exact = np.array([0.0, 0.6, 0.8])
    assert gate.offer(0, exact, 1, 'base_link').value is not None
    np.testing.assert_array_equal(gate.latest(0)[1], exact)      # round-off: untouched
    gate.offer(1, np.array([0.0, 0.0, 2.08]), 1, 'base_link')
    np.testing.assert_allclose(gate.latest(1)[1], [0.0, 0.0, 2.0], rtol=1e-15)


@pytest.fixture(scope='module')
def scenario():
    from pathlib import Path
    return config.load_scenario(Path(__file__).resolve().parents[2] / 'config'
                                / 'paper_so3_backstepping.yaml')


def test_safe_step_holds_on_a_bad_selection_and_bounds_the_command(scenario):
    cfg = scenario.values['regulator']
    reg = SampledRegulator(config.build_regulator({**cfg, 'torque_limit': [0.2, 0.2, 0.2]}))
    state = reg.initial_state()
    y = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    good = Selection(True, {0: y[0], 1: y[1], 'imu': np.array([1.0, 0.0, 0.0])})
    command, nxt, info, reason = safe_step(reg, state, good, 2, 0.01)
    assert reason == '' and info.saturated and np.max(np.abs(command)) == pytest.approx(0.2)
    bad = Selection(False, {'imu': np.array([1.0, 0.0, 0.0])}, 'stale', 'old')
    command, held, info, reason = safe_step(reg, nxt, bad, 2, 0.01)
    assert reason == 'stale' and info.held and np.all(command == 0.0)
    np.testing.assert_allclose(held.delta, reg.config.internal_model.transition(0.01)
                               @ nxt.delta)
    broken = Selection(True, {0: y[0], 'imu': np.zeros(3)})      # direction 1 missing
    assert safe_step(reg, state, broken, 2, 0.01)[3] == 'step_error'
    nan = Selection(True, {0: y[0], 1: np.array([np.nan, 0, 0]), 'imu': np.zeros(3)})
    command, _, _, reason = safe_step(reg, state, nan, 2, 0.01)
    assert reason == 'law_nonfinite' and np.all(command == 0.0)


def test_guard_command():
    assert guard_command(np.array([np.nan, 0, 0]), None) is None
    np.testing.assert_array_equal(guard_command(np.array([3.0, -3.0, 1.0]),
                                                np.array([1.0, 2.0, np.inf])), [1, -2, 1])


def test_limits_and_timeouts_from_the_table(scenario):
    values = scenario.values['regulator']
    assert config.build_regulator(values).command_limit is None
    cfg = config.build_regulator({**values, 'torque_limit': [1.0, 2.0, np.inf]})
    np.testing.assert_array_equal(cfg.command_limit, [1.0, 2.0, np.inf])
    assert config.build_regulator({**values, 'torque_limit': [np.inf] * 3}).command_limit \
        is None
    kin = config.build_regulator({**values, 'mode': 'kinematic', 'rate_limit': [1, 1, 1],
                                  'torque_limit': [5, 5, 5]})
    np.testing.assert_array_equal(kin.command_limit, [1, 1, 1])
    assert not config.build_regulator({**values, 'anti_windup': False}).anti_windup
    with pytest.raises(ValueError, match=r'regulator\.rate_limit: expected 3 values'):
        config.build_regulator({**values, 'rate_limit': [1.0]})
    with pytest.raises(ValueError, match=r'regulator\.torque_limit\[2\]: must be > 0 '
                                         r'\(inf = no limit\), got -1\.0'):
        config.resolve('regulator', {'torque_limit': [1.0, 1.0, -1.0]})
    limits = config.build_input_limits(values)
    assert limits.timeout == 0.05 and limits.normalize_tolerance == 0.05
    with pytest.raises(ValueError, match=r'input_timeout: must be >= control_period'):
        config.build_input_limits({**values, 'input_timeout': 0.005})
