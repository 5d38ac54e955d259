"""
Time in the loop nodes: the step grid, stamps, and the real-time timer's period count.

:class:`StepClock` maps step k to the ROS time t_k = start_time + k dt (integer
nanoseconds) and back; in lockstep every message of step k carries the stamp t_k.
:class:`RealtimeTicker` tells which control period a real-time timer tick is for and counts
the periods it skipped; :class:`Throttle` rate-limits logs.
"""

import math
import time
from typing import Optional

from builtin_interfaces.msg import Time as TimeMsg

from .parameters import NodeConfigError

LOCKSTEP = 'lockstep'
REALTIME = 'realtime'
_NS = 1_000_000_000


class StepClock:
    """Step index <-> ROS time: t_k = start_time + k dt, in integer nanoseconds."""

    def __init__(self, start_time: float, dt: float) -> None:
        """Build from start_time (s, > 0) and the control period dt (s)."""
        self.dt = float(dt)
        self.t0_ns = int(round(start_time * _NS))
        self.dt_ns = int(round(dt * _NS))
        if self.dt_ns <= 0:
            raise NodeConfigError(f'/**.control_period: {dt} s is shorter than 1 ns')

    def ns(self, k: int) -> int:
        """Return the ROS time of step k in nanoseconds."""
        return self.t0_ns + k * self.dt_ns

    def stamp(self, k: int) -> TimeMsg:
        """Return the ROS time of step k as a builtin_interfaces/Time."""
        return ns_to_stamp(self.ns(k))

    def step_of(self, stamp: TimeMsg) -> Optional[int]:
        """Return the step index of a stamp, or None if it is not on the step grid."""
        return self.step_of_ns(stamp.sec * _NS + stamp.nanosec)

    def step_of_ns(self, stamp_ns: int) -> Optional[int]:
        """Return the step index of a time (integer ns), or None if not on the step grid."""
        k, rest = divmod(stamp_ns - self.t0_ns, self.dt_ns)
        if rest or k < 0:
            return None
        return k

    def time_of(self, k: int) -> float:
        """Return the simulator time k dt (s) of step k (ROS time minus start_time)."""
        return k * self.dt


def ns_to_stamp(ns: int) -> TimeMsg:
    """Return a builtin_interfaces/Time for integer nanoseconds."""
    sec, nsec = divmod(int(ns), _NS)
    return TimeMsg(sec=sec, nanosec=nsec)


def stamp_to_ns(stamp: TimeMsg) -> int:
    """Return integer nanoseconds of a builtin_interfaces/Time."""
    return stamp.sec * _NS + stamp.nanosec


class Throttle:
    """At most one event per `period` seconds of wall time (for logs and re-publication)."""

    def __init__(self, period: float) -> None:
        """Allow the first event immediately."""
        self.period = period
        self._last = -math.inf

    def __call__(self) -> bool:
        """Return True (and restart the period) if an event may happen now."""
        now = time.monotonic()
        if now - self._last >= self.period:
            self._last = now
            return True
        return False


class RealtimeTicker:
    """
    Count the control periods of a real-time timer: which period a tick is for, which missed.

    Each call of :meth:`due` is one timer tick, at least one period after the previous one
    (rcl skips the calls a late timer could not make, keeping its phase).  The period grid
    is anchored at the least late tick seen: a timer's latency is >= 0, so a tick less late
    than the first one is on time (anchored at the first tick, an early tick would look
    like a repeat of the previous period and the next like a missed one).  A tick one or more
    whole periods behind the grid means that many periods were skipped: counted in
    ``missed``.
    """

    def __init__(self, dt_ns: int) -> None:
        """Start at the first call of :meth:`due`."""
        self.dt_ns = dt_ns
        self.start_ns: Optional[int] = None     # the grid: period j starts at start + j dt
        self.missed = 0
        self.ticks = 0
        self.max_late_s = 0.0

    def due(self, now_ns: int, current: int) -> int:
        """Return the step that is due at now_ns (> current after the first tick)."""
        self.ticks += 1
        if self.start_ns is None:
            self.start_ns = now_ns - current * self.dt_ns
            return current
        target = current + 1
        late = now_ns - (self.start_ns + target * self.dt_ns)
        if late < 0:
            self.start_ns += late
            late = 0
        skipped = late // self.dt_ns
        self.missed += int(skipped)
        target += int(skipped)
        self.max_late_s = max(self.max_late_s, (late - skipped * self.dt_ns) / _NS)
        return target
