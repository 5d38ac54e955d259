"""
The plant node's two small state machines, without ROS: its start and its command timeout.

:class:`StartDelay`: the lockstep loop starts once its endpoints have stayed matched for
start_delay s (late subscribers such as recorders match first).  :class:`CommandTimeout`:
in real time the plant applies the held command, or zero once none has come for
command_timeout (a dead or stalled regulator).  test/sim/test_plant_timing.py.
"""

from typing import Optional

import numpy as np


class StartDelay:
    """Start when the endpoints have been matched for `delay` s without a break."""

    def __init__(self, delay: float) -> None:
        """delay: seconds (monotonic) the endpoints must stay matched."""
        self.delay = delay
        self._since: Optional[float] = None

    def ready(self, matched: bool, now: float) -> bool:
        """Return whether to start now, given whether everything is matched at `now`."""
        if not matched:
            self._since = None
            return False
        if self._since is None:
            self._since = now
        return now - self._since >= self.delay


class CommandTimeout:
    """The command a real-time plant applies: the held one, or zero once it is too old."""

    def __init__(self, timeout_ns: int, dim: int) -> None:
        """timeout_ns: how long a command holds (0: forever); dim: its length."""
        self.timeout_ns = timeout_ns
        self.command = np.zeros(dim)
        self.timed_out_periods = 0
        self._received_ns: Optional[int] = None
        self._timed_out = False

    def receive(self, command: np.ndarray, now_ns: int) -> None:
        """Hold a fresh (finite) command, timed by its arrival on the plant's clock."""
        self.command = np.array(command, dtype=float)
        self._received_ns = now_ns

    def applied(self, now_ns: int) -> tuple[np.ndarray, Optional[str]]:
        """
        Return (the command to apply at now_ns, a change or None).

        The change is 'timed_out' when the held command has just become too old,
        'fresh' when a fresh one came after that.  A timed-out period is counted.
        """
        stale = (self.timeout_ns > 0 and self._received_ns is not None
                 and now_ns - self._received_ns > self.timeout_ns)
        change = None
        if stale != self._timed_out:
            self._timed_out = stale
            change = 'timed_out' if stale else 'fresh'
        if stale:
            self.timed_out_periods += 1
            return np.zeros_like(self.command), change
        return self.command, change
