"""
Validation of measurements before they reach the regulator (pure functions).

A direction y_i must be finite, come in the expected frame, be newer than the last accepted
sample of the same direction, and have a norm close to the norm of its reference
|y_i^r| (a rotation preserves norms): within `normalize_tolerance` (relative) it is rescaled
to that norm, beyond it (or below `min_norm`) it is rejected.  A rate must be finite and
below `max_rate`.  Every rejection carries a short reason code for counting and reporting.
"""

from dataclasses import dataclass
import math
from typing import Optional

import numpy as np

REASONS = ('nonfinite', 'zero_norm', 'bad_norm', 'wrong_frame', 'out_of_order', 'too_fast',
           'stale')


@dataclass(frozen=True)
class InputLimits:
    """
    Acceptance limits for measurements.

    normalize_tolerance: relative norm error rescaled silently (0.05 = 5 %); min_norm:
    below this a direction carries no information; max_rate: |Omega| bound (rad/s);
    timeout: a measurement older than this (s) is stale.
    """

    normalize_tolerance: float = 0.05
    min_norm: float = 1e-6
    max_rate: float = 100.0
    timeout: float = 0.05

    def __post_init__(self) -> None:
        """Validate the ranges."""
        checks = (('normalize_tolerance', self.normalize_tolerance, 0.0, 1.0),
                  ('min_norm', self.min_norm, 0.0, 1.0),
                  ('max_rate', self.max_rate, 0.0, 1e6),
                  ('timeout', self.timeout, 0.0, 1e6))
        for name, value, low, high in checks:
            if not (math.isfinite(value) and low < value <= high):
                raise ValueError(f'{name}: must be in ({low:g}, {high:g}], got {value!r}')


@dataclass(frozen=True)
class Verdict:
    """Outcome of a check: ok, the (possibly rescaled) value, and a reason if rejected."""

    ok: bool
    value: Optional[np.ndarray]
    reason: str = ''
    detail: str = ''


def check_direction(vector: np.ndarray, expected_norm: float, limits: InputLimits,
                    frame_id: str = '', expected_frame: str = '',
                    stamp: Optional[float] = None,
                    last_stamp: Optional[float] = None) -> Verdict:
    """
    Check one measured direction (3,) and rescale it to its expected norm.

    frame_id/expected_frame are compared when expected_frame is not empty; stamp (s) must
    be strictly newer than last_stamp when both are given.
    """
    v = np.asarray(vector, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        return Verdict(False, None, 'nonfinite', f'direction {v.tolist()} is not finite')
    if expected_frame and frame_id != expected_frame:
        return Verdict(False, None, 'wrong_frame',
                       f'frame_id {frame_id!r}, expected {expected_frame!r}')
    if stamp is not None and last_stamp is not None and not stamp > last_stamp:
        return Verdict(False, None, 'out_of_order',
                       f'stamp {stamp:.9f} s is not newer than {last_stamp:.9f} s')
    norm = float(np.sqrt(v @ v))
    if norm < limits.min_norm * max(expected_norm, 1e-300) or norm == 0.0:
        return Verdict(False, None, 'zero_norm', f'|y| = {norm:.3e} carries no direction')
    rel = abs(norm - expected_norm) / expected_norm
    if rel > limits.normalize_tolerance:
        return Verdict(False, None, 'bad_norm',
                       f'|y| = {norm:.6g}, expected {expected_norm:.6g} within '
                       f'{100 * limits.normalize_tolerance:g} %')
    return Verdict(True, v * (expected_norm / norm))


def check_rate(rate: np.ndarray, limits: InputLimits,
               stamp: Optional[float] = None, last_stamp: Optional[float] = None) -> Verdict:
    """Check a measured body rate (3,): finite, |rate| <= max_rate, newer than the last."""
    r = np.asarray(rate, dtype=float)
    if r.shape != (3,) or not np.all(np.isfinite(r)):
        return Verdict(False, None, 'nonfinite', f'rate {r.tolist()} is not finite')
    if stamp is not None and last_stamp is not None and not stamp > last_stamp:
        return Verdict(False, None, 'out_of_order',
                       f'stamp {stamp:.9f} s is not newer than {last_stamp:.9f} s')
    n = float(np.sqrt(r @ r))
    if n > limits.max_rate:
        return Verdict(False, None, 'too_fast',
                       f'|rate| = {n:.6g} rad/s exceeds max_rate {limits.max_rate:g}')
    return Verdict(True, r)


def is_stale(stamp: Optional[float], now: float, limits: InputLimits) -> bool:
    """Return True when a sample stamped `stamp` (s) is older than the timeout at `now`."""
    return stamp is None or (now - stamp) > limits.timeout
