"""
When the regulator takes a step: the lockstep sequencer and the real-time trigger (no ROS).

Both decide from stamps, the input gate (:class:`.input_checks.InputGate`) and the step
grid only, so the rules of docs/safety.md ("Lockstep: what a lost message is", "Real
time") are tested here without rclpy (test/control/test_sequencing.py); the regulator
node feeds them its messages and timer ticks and carries out their decisions.
"""

from typing import Hashable, NamedTuple, Optional

from .input_checks import InputGate, Selection

#: Lockstep: Imu messages of one unexpected step that make the regulator resynchronise.
RESYNC_VOTES = 2


class Offer(NamedTuple):
    """
    The lockstep sequencer's verdict on one input message of step j.

    action: 'reject' (reason, detail: off_grid, late, future, out_of_order), 'repeat' (a
    message of the step just decided that was part of it: a re-publication), 'take' (an
    input of the pending step: offer it to the gate; `complete` when it was the last).
    republish: the cached command should go out again (an Imu of the decided step: the
    plant's watchdog repeats a step whose command was lost); resync: the plant insists
    on another step, start afresh at it.
    """

    action: str
    reason: str = ''
    detail: str = ''
    republish: bool = False
    resync: bool = False
    complete: bool = False


class LockstepSequencer:
    """
    Step sequencing of the lockstep loop (docs/safety.md, 'Lockstep').

    A step is decided when every input of it has arrived (valid or not) or
    `lockstep_deadline` s (wall) after its first message: :meth:`deadline_due` is asked
    every quarter deadline; the first time past the deadline only arms it, the next
    decides, so that messages queued by then are taken in between.  Only the step after
    the last decided one can be next; a plant that keeps sending another step (an Imu of
    it RESYNC_VOTES times) makes the regulator resynchronise there.
    """

    def __init__(self, keys: list, rate_key: Hashable) -> None:
        """Sequence the inputs `keys` (rate_key: the Imu's, which votes and re-publishes)."""
        self.keys = list(keys)
        self.rate_key = rate_key
        self._resync_step: Optional[int] = None
        self._resync_votes = 0
        self.reset()

    def reset(self, k: int = -1) -> None:
        """Forget the pending step; k: the last step decided (-1: none yet)."""
        self.k = k
        self.pending: Optional[int] = None
        self.pending_since: Optional[float] = None      # monotonic time of its first input
        self.received: set = set()
        self.decided_keys: set = set()
        self._armed: Optional[int] = None

    def offer(self, key: Hashable, j: Optional[int], now: float,
              has_command: bool) -> Offer:
        """
        Judge an input of step j (None: off the grid) arriving at monotonic time `now`.

        has_command: a command of the decided step is cached (it can be re-published).
        """
        if j is None:
            return Offer('reject', 'off_grid', 'is not on the step grid start_time + k '
                         'control_period')
        is_rate = key == self.rate_key
        if self.k >= 0 and j == self.k:
            republish = is_rate and has_command
            if key not in self.decided_keys:
                return Offer('reject', 'late', f'step {j} was decided without it '
                             '(lockstep_deadline)', republish=republish)
            return Offer('repeat', republish=republish)
        expected = self.pending if self.pending is not None else (
            self.k + 1 if self.k >= 0 else j)
        if j != expected:
            return Offer('reject', 'future' if j > expected else 'out_of_order',
                         f'step {j} while step {expected} is expected',
                         resync=is_rate and self._vote(j))
        if self.pending is None:
            self.pending, self.pending_since = j, now
        self.received.add(key)
        return Offer('take', complete=len(self.received) == len(self.keys))

    def _vote(self, j: int) -> bool:
        """Count an Imu of unexpected step j; True when the plant insists on it."""
        if self._resync_step != j:
            self._resync_step, self._resync_votes = j, 0
        self._resync_votes += 1
        if self._resync_votes < RESYNC_VOTES:
            return False
        self._resync_step, self._resync_votes = None, 0
        return True

    def deadline_due(self, now: float, deadline: float) -> bool:
        """Return whether the pending step must be decided now (see the class docstring)."""
        since = self.pending_since
        if since is None or now - since < deadline:
            return False
        if self._armed != self.pending:
            self._armed = self.pending
            return False
        return True

    def decide(self) -> int:
        """Close the pending step and return it (the inputs it had are kept as decided)."""
        k = self.pending
        self.decided_keys, self.received = self.received, set()
        self.pending = self.pending_since = None
        self.k = k
        return k


class RealtimeTrigger:
    """
    When a real-time step runs, and with which dt (docs/safety.md, 'Real time').

    On arrival (an input was accepted): as soon as every direction carries the stamp of
    the newest Imu sample, the plant's complete set.  On the watchdog timer: on what is
    there if the set has not completed within half a period (an earlier sample stands in
    for a lost one), nothing if no Imu sample is new, and a hold when an input is stale.
    dt comes from the Imu stamps, bounded by input_timeout + dt0 and quantised to dt0/100
    (the internal model caches its matrices per dt).
    """

    def __init__(self, directions: int, rate_key: Hashable, dt0: float, dt0_ns: int) -> None:
        """Trigger on the set of directions 0 .. directions-1 and the rate; dt0: the period."""
        self.directions, self.rate_key = directions, rate_key
        self.dt0, self.dt0_ns = dt0, dt0_ns
        self.skipped_ticks = 0
        self.reset()

    def reset(self) -> None:
        """Forget the last step's stamps."""
        self._last_ref_ns: Optional[int] = None
        self.last_imu_ns: Optional[int] = None      # the Imu stamp of the last step

    def due(self, gate: InputGate, now_ns: int, on_arrival: bool,
            stepped_since_tick: bool = False) -> Optional[tuple[Selection, float, int]]:
        """
        Return (selection, dt, stamp of the step) if a step is due now, else None.

        stepped_since_tick (timer only): a step ran since the previous tick (a tick with
        neither a step nor a new Imu sample counts as skipped).
        """
        imu = gate.latest(self.rate_key)
        new_imu = imu is not None and imu[0] != self.last_imu_ns
        if on_arrival:
            if not new_imu or now_ns - imu[0] > gate.timeout_ns:
                return None                 # nothing new, or a late sample: the timer decides
            for i in range(self.directions):
                sample = gate.latest(i)
                if sample is None or sample[0] != imu[0]:
                    return None             # the set is not complete yet
            selection = gate.select(imu[0])
            if not selection.ok:
                return None                 # an input is stale: the timer holds
        else:
            selection = gate.select(now_ns)
            if selection.ok and not new_imu:
                if not stepped_since_tick:
                    self.skipped_ticks += 1     # a whole tick without a new Imu sample
                return None
            if selection.ok and now_ns - imu[0] < self.dt0_ns // 2:
                return None                 # just arrived: its set may still complete
        if selection.ok:
            self.last_imu_ns = ref_ns = imu[0]
        else:
            ref_ns = now_ns
        if self._last_ref_ns is None:
            dt = self.dt0
        else:
            raw = min(max((ref_ns - self._last_ref_ns) / 1e9, 0.0),
                      gate.limits.timeout + self.dt0)
            dt = round(raw / self.dt0 * 100.0) * self.dt0 / 100.0
        self._last_ref_ns = ref_ns
        return selection, dt, ref_ns


def describe(offer: Offer, stamp_ns: int) -> str:
    """Return the detail of a rejection, with the stamp for an off-grid one."""
    if offer.reason == 'off_grid':
        return f'stamp {stamp_ns / 1e9:.9f} s {offer.detail}'
    return offer.detail
