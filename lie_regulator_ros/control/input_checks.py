"""
Validation of measurements before they reach the regulator (pure functions and a gate).

A direction y_i must be finite, come in the expected frame, be newer than the last accepted
sample of the same direction, and have a norm close to the norm of its reference
|y_i^r| (a rotation preserves norms): within `normalize_tolerance` (relative) it is rescaled
to that norm (left as is within round-off), beyond it (or below `min_norm`) it is rejected.
A rate must be finite and below `max_rate`.  Every rejection carries a short reason code
for counting and reporting (:data:`REASONS`, documented in docs/safety.md).

:class:`InputGate` keeps the latest valid sample of each input and applies the decision
rule of one control step (:meth:`InputGate.select`): every input must have a valid sample
not older than `timeout`, else the step is a safe hold.  The ROS regulator node and the
fault simulation (:mod:`lie_regulator_ros.sim.faults`) use the same gate, so they decide
alike.  Time stamps are integer nanoseconds (exact comparisons on the step grid).
"""

from dataclasses import dataclass
import math
from typing import Hashable, NamedTuple, Optional

import numpy as np
from numpy.typing import ArrayLike

#: Reasons an input sample is rejected (counted per reason).  'future', 'off_grid' and
#: 'late' are also used by the regulator node's lockstep sequencing; 'stale' is a hold
#: reason (see HOLD_REASONS) kept here for compatibility.
REASONS = ('nonfinite', 'zero_norm', 'bad_norm', 'wrong_frame', 'out_of_order', 'too_fast',
           'future', 'off_grid', 'late', 'stale', 'malformed', 'no_orientation')
#: Why a step is a safe hold: an input never had a valid sample / its latest valid sample
#: is too old / the law produced NaN or Inf / the step raised.
HOLD_REASONS = ('no_data', 'stale', 'law_nonfinite', 'step_error')
#: Relative norm error left uncorrected (round-off of an exact rotation).
ROUNDOFF = 1e-12
DIRECTION = 'direction'
RATE = 'rate'
VECTOR = 'vector'
QUATERNION = 'quaternion'
_NS = 1_000_000_000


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


class Verdict(NamedTuple):
    """
    Outcome of a check: ok, the (possibly rescaled) value, and a reason if rejected.

    A named tuple rather than a dataclass: three are made per control step, and a tuple
    is built in a fraction of the time.
    """

    ok: bool
    value: Optional[np.ndarray]
    reason: str = ''
    detail: str = ''


def _floats3(vector: ArrayLike) -> Optional[list]:
    """Return a 3-vector as 3 Python floats, or None if it is not 3 finite numbers."""
    try:
        v = (vector.tolist() if isinstance(vector, np.ndarray) and vector.shape == (3,)
             else [float(c) for c in vector])
    except (TypeError, ValueError):
        return None
    if len(v) != 3 or not all(map(math.isfinite, v)):
        return None
    return v


def _shown(vector: ArrayLike) -> str:
    """Return a vector for an error message (whatever it is)."""
    return str(vector.tolist() if isinstance(vector, np.ndarray) else vector)


def check_direction(vector: ArrayLike, expected_norm: float, limits: InputLimits,
                    frame_id: str = '', expected_frame: str = '',
                    stamp: Optional[float] = None,
                    last_stamp: Optional[float] = None) -> Verdict:
    """
    Check one measured direction (3,) and rescale it to its expected norm.

    frame_id/expected_frame are compared when expected_frame is not empty; stamp (s) must
    be strictly newer than last_stamp when both are given.  Float arithmetic: this runs
    for every sample of every direction (the regulator node's input callbacks).
    """
    v = _floats3(vector)
    if v is None:
        return Verdict(False, None, 'nonfinite',
                       f'direction {_shown(vector)} is not 3 finite numbers')
    if expected_frame and frame_id != expected_frame:
        return Verdict(False, None, 'wrong_frame',
                       f'frame_id {frame_id!r}, expected {expected_frame!r}')
    if stamp is not None and last_stamp is not None and not stamp > last_stamp:
        return Verdict(False, None, 'out_of_order',
                       f'stamp {stamp:.9f} s is not newer than {last_stamp:.9f} s')
    x, y, z = v
    norm = math.sqrt(x * x + y * y + z * z)         # inf for huge values: rejected below
    if norm < limits.min_norm * max(expected_norm, 1e-300) or norm == 0.0:
        return Verdict(False, None, 'zero_norm', f'|y| = {norm:.3e} carries no direction')
    rel = abs(norm - expected_norm) / expected_norm
    if not rel <= limits.normalize_tolerance:
        return Verdict(False, None, 'bad_norm',
                       f'|y| = {norm:.6g}, expected {expected_norm:.6g} within '
                       f'{100 * limits.normalize_tolerance:g} %')
    if rel <= ROUNDOFF:
        return Verdict(True, np.array(v))
    scale = expected_norm / norm
    return Verdict(True, np.array((x * scale, y * scale, z * scale)))


def check_rate(rate: ArrayLike, limits: InputLimits,
               stamp: Optional[float] = None, last_stamp: Optional[float] = None) -> Verdict:
    """Check a measured body rate (3,): finite, |rate| <= max_rate, newer than the last."""
    r = _floats3(rate)
    if r is None:
        return Verdict(False, None, 'nonfinite',
                       f'rate {_shown(rate)} is not 3 finite numbers')
    if stamp is not None and last_stamp is not None and not stamp > last_stamp:
        return Verdict(False, None, 'out_of_order',
                       f'stamp {stamp:.9f} s is not newer than {last_stamp:.9f} s')
    x, y, z = r
    n = math.sqrt(x * x + y * y + z * z)
    if n > limits.max_rate:
        return Verdict(False, None, 'too_fast',
                       f'|rate| = {n:.6g} rad/s exceeds max_rate {limits.max_rate:g}')
    return Verdict(True, np.array(r))


def is_stale(stamp: Optional[float], now: float, limits: InputLimits) -> bool:
    """Return True when a sample stamped `stamp` (s) is older than the timeout at `now`."""
    return stamp is None or (now - stamp) > limits.timeout


def check_vector(vector: ArrayLike, frame_id: str = '', expected_frame: str = '') -> Verdict:
    """Check a (3,) vector input (e.g. the reference velocity): finite, expected frame."""
    v = _floats3(vector)
    if v is None:
        return Verdict(False, None, 'nonfinite',
                       f'vector {_shown(vector)} is not 3 finite numbers')
    if expected_frame and frame_id != expected_frame:
        return Verdict(False, None, 'wrong_frame',
                       f'frame_id {frame_id!r}, expected {expected_frame!r}')
    return Verdict(True, np.array(v))


def check_quaternion(q: ArrayLike, limits: InputLimits) -> Verdict:
    """
    Check an estimator's attitude quaternion (x, y, z, w): 4 finite numbers of norm ~1.

    None stands for a message without an orientation ('no_orientation').
    A norm within normalize_tolerance of 1 is accepted as sent (the conversion to a
    rotation normalises it, :func:`..lie.kernels.from_quaternion`); beyond, 'bad_norm'.
    """
    if q is None:
        return Verdict(False, None, 'no_orientation',
                       'no orientation (REP 145: orientation_covariance[0] = -1)')
    try:
        v = [float(c) for c in q]
    except (TypeError, ValueError):
        v = []
    if len(v) != 4 or not all(map(math.isfinite, v)):
        return Verdict(False, None, 'nonfinite',
                       f'quaternion {_shown(q)} is not 4 finite numbers')
    norm = math.sqrt(sum(c * c for c in v))
    if norm == 0.0:
        return Verdict(False, None, 'zero_norm', 'quaternion of norm 0 is no rotation')
    if not abs(norm - 1.0) <= limits.normalize_tolerance:
        return Verdict(False, None, 'bad_norm',
                       f'|q| = {norm:.6g}, expected 1 within '
                       f'{100 * limits.normalize_tolerance:g} %')
    return Verdict(True, np.array(v))


@dataclass(frozen=True)
class InputSpec:
    """
    One input of the regulator.

    kind: DIRECTION (norm checked against expected_norm and rescaled), RATE (check_rate),
    VECTOR (finite only) or QUATERNION (an estimator's attitude, check_quaternion);
    frame: required frame_id ('' = not checked); label: its name in
    messages ('direction 0', 'imu').
    """

    kind: str
    label: str
    expected_norm: float = 1.0
    frame: str = ''


class Selection(NamedTuple):
    """
    Decision of one control step.

    ok: every input has a valid sample not older than the timeout; values: key -> the
    latest valid value of each input that is fresh; reason ('no_data' or 'stale') and
    detail when not ok; fallback: keys whose latest valid sample is older than `now` (an
    earlier sample stands in for a lost or rejected one); ages: key -> age (s) of the
    latest valid sample (None: never had one).  A named tuple (one per control step).
    """

    ok: bool
    values: dict
    reason: str = ''
    detail: str = ''
    fallback: tuple = ()
    ages: Optional[dict] = None


class InputGate:
    """
    Latest valid sample of each input, with per-reason rejection counts.

    :meth:`offer` validates a sample (frame, order, finiteness, norm or rate bound, and
    with `now_ns` not more than the timeout in the future) and keeps it if valid; a sample
    stamped like the last accepted one is a duplicate (ignored, counted apart).
    :meth:`select` applies the step rule at time now_ns.
    """

    def __init__(self, specs: dict, limits: InputLimits) -> None:
        """Build from {key: InputSpec} and the acceptance limits."""
        self.specs = dict(specs)
        self.limits = limits
        self.counts = {reason: 0 for reason in REASONS}
        self.duplicates = 0
        self.accepted = 0
        self.last_rejection = ''
        self.reset()

    @property
    def timeout_ns(self) -> int:
        """Return the timeout in integer nanoseconds."""
        return int(round(self.limits.timeout * _NS))

    @property
    def rejected(self) -> int:
        """Return the total number of rejected samples."""
        return sum(self.counts.values())

    def reset(self) -> None:
        """Forget every sample (the counts are kept)."""
        self._latest: dict = {}

    def latest(self, key: Hashable) -> Optional[tuple[int, np.ndarray]]:
        """Return (stamp_ns, value) of the latest valid sample of `key`, or None."""
        return self._latest.get(key)

    def reject(self, key: Hashable, reason: str, detail: str) -> Verdict:
        """Count a rejection decided outside the gate (e.g. lockstep sequencing)."""
        self.counts[reason] = self.counts.get(reason, 0) + 1
        label = self.specs[key].label if key in self.specs else str(key)
        self.last_rejection = f'{label}: {reason}: {detail}'
        return Verdict(False, None, reason, detail)

    def offer(self, key: Hashable, vector: np.ndarray, stamp_ns: int, frame_id: str = '',
              now_ns: Optional[int] = None) -> Verdict:
        """Validate one sample of input `key` stamped stamp_ns; keep it if valid."""
        spec = self.specs[key]
        last = self._latest.get(key)
        if spec.frame and frame_id != spec.frame:
            return self.reject(key, 'wrong_frame',
                               f'frame_id {frame_id!r}, expected {spec.frame!r}')
        if last is not None and stamp_ns == last[0]:
            self.duplicates += 1
            return Verdict(False, None, 'duplicate', 'same stamp as the last accepted sample')
        if last is not None and stamp_ns < last[0]:
            return self.reject(key, 'out_of_order',
                               f'stamp {stamp_ns / _NS:.9f} s is older than the last '
                               f'accepted {last[0] / _NS:.9f} s')
        if now_ns is not None and stamp_ns > now_ns + self.timeout_ns:
            return self.reject(key, 'future',
                               f'stamp {stamp_ns / _NS:.9f} s is more than input_timeout '
                               f'{self.limits.timeout:g} s ahead of now {now_ns / _NS:.9f} s')
        if spec.kind == DIRECTION:
            verdict = check_direction(vector, spec.expected_norm, self.limits)
        elif spec.kind == RATE:
            verdict = check_rate(vector, self.limits)
        elif spec.kind == QUATERNION:
            verdict = check_quaternion(vector, self.limits)
        else:
            verdict = check_vector(vector)
        if not verdict.ok:
            return self.reject(key, verdict.reason, verdict.detail)
        self._latest[key] = (int(stamp_ns), verdict.value)
        self.accepted += 1
        return verdict

    def select(self, now_ns: int) -> Selection:
        """Return the inputs for a step at now_ns, or why the step must be a safe hold."""
        values, ages, fallback, missing, stale = {}, {}, [], [], []
        limit = self.timeout_ns
        for key, spec in self.specs.items():
            sample = self._latest.get(key)
            if sample is None:
                ages[key] = None
                missing.append(spec.label)
                continue
            age = now_ns - sample[0]
            ages[key] = max(age, 0) / _NS
            if age > limit:
                stale.append(f'{spec.label} {age / _NS:.3g} s')
                continue
            values[key] = sample[1]
            if age > 0:
                fallback.append(key)
        if missing:
            return Selection(False, values, 'no_data',
                             'no valid sample yet of ' + ', '.join(missing), tuple(fallback),
                             ages)
        if stale:
            return Selection(False, values, 'stale',
                             f'last valid sample older than input_timeout '
                             f'{self.limits.timeout:g} s: ' + ', '.join(stale),
                             tuple(fallback), ages)
        return Selection(True, values, fallback=tuple(fallback), ages=ages)
