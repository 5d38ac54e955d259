"""Measurement validation: rescaling within tolerance, rejection with a reason beyond."""

import numpy as np
import pytest

from lie_regulator_ros.control.input_checks import (
    check_direction, check_rate, InputLimits, is_stale)

LIM = InputLimits(normalize_tolerance=0.05, max_rate=10.0, timeout=0.05)


@pytest.mark.parametrize('vector, reason', [
    ([np.nan, 0.0, 1.0], 'nonfinite'), ([np.inf, 0.0, 0.0], 'nonfinite'),
    ([0.0, 0.0, 0.0], 'zero_norm'), ([1e-300, 0.0, 0.0], 'zero_norm'),
    ([2.0, 0.0, 0.0], 'bad_norm'), ([1e308, 1e308, 0.0], 'bad_norm'),
])
def test_rejections(vector, reason):
    with np.errstate(over='ignore'):
        v = check_direction(np.array(vector), 1.0, LIM)
    assert not v.ok and v.reason == reason and v.value is None


def test_rescale_within_tolerance():
    v = check_direction(np.array([0.0, 1.03, 0.0]), 1.0, LIM)
    assert v.ok
    np.testing.assert_allclose(v.value, [0.0, 1.0, 0.0])


def test_frame_and_order():
    assert check_direction(np.ones(3) / np.sqrt(3), 1.0, LIM, 'camera', 'base_link').reason \
        == 'wrong_frame'
    assert check_direction(np.ones(3) / np.sqrt(3), 1.0, LIM, stamp=1.0,
                           last_stamp=1.0).reason == 'out_of_order'


def test_rate_and_staleness():
    assert check_rate(np.array([20.0, 0.0, 0.0]), LIM).reason == 'too_fast'
    assert check_rate(np.array([1.0, 0.0, np.nan]), LIM).reason == 'nonfinite'
    assert check_rate(np.array([1.0, 0.0, 0.0]), LIM).ok
    assert is_stale(None, 1.0, LIM) and is_stale(0.9, 1.0, LIM) and not is_stale(0.97, 1.0, LIM)


def test_bad_limits():
    with pytest.raises(ValueError, match='timeout: must be in'):
        InputLimits(timeout=0.0)
