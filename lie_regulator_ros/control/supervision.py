"""
The regulator loop's safe-hold state machine, counters and diagnostics (no ROS).

:class:`LoopSupervisor` keeps the states WAITING -> ACTIVE <-> SAFE_HOLD of docs/safety.md
with the reason of a hold and the run's counters; :func:`statuses` assembles the four
/diagnostics statuses (assumptions, inputs, actuators, loop) as plain values, which the
regulator node turns into diagnostic_msgs/DiagnosticStatus.  Tested without rclpy
(test/control/test_sequencing.py).
"""

import math
from typing import Any, NamedTuple, Optional

from .input_checks import HOLD_REASONS, REASONS

WAITING = 'WAITING'
ACTIVE = 'ACTIVE'
SAFE_HOLD = 'SAFE_HOLD'
#: diagnostic_msgs/DiagnosticStatus levels.
OK, WARN, ERROR = 0, 1, 2
#: Detail of a hold the law caused (the input reasons carry the gate's own detail).
LAW_HOLDS = {'law_nonfinite': 'the law gave NaN or Inf', 'step_error': 'the law raised'}


class Status(NamedTuple):
    """One diagnostics status: level (OK/WARN/ERROR), name, message, (key, value) pairs."""

    level: int
    name: str
    message: str
    values: list


class LoopSupervisor:
    """
    Safe-hold state machine and counters of one regulator run (docs/safety.md, 'States').

    :meth:`record_step` takes each step's outcome (a hold reason or none) and returns the
    log line of a state change; the counters are totals since start, and
    :meth:`period_counts` the changes since the last diagnostics.
    """

    COUNTERS = ('steps_done', 'holds', 'stale', 'saturated', 'fallback_steps',
                'deadline_steps', 'resyncs', 'republished', 'callback_errors', 'received')

    def __init__(self) -> None:
        """Start WAITING with every counter at zero."""
        for name in self.COUNTERS:
            setattr(self, name, 0)
        self.hold_counts = {reason: 0 for reason in HOLD_REASONS}
        self.last_error = ''
        self.last_info: Any = None
        self.last_command: Any = None
        self._snapshot: Optional[dict] = None
        self.restart()

    def restart(self) -> None:
        """Return to WAITING (a fresh start or a resynchronisation; counters kept)."""
        self.run_state, self.hold_reason, self.hold_detail = WAITING, '', ''

    def record_step(self, k: int, reason: str, input_detail: str, fallback: bool,
                    saturated: bool) -> Optional[tuple[str, str]]:
        """
        Count step k and move the state; return (severity, log text) of a change, or None.

        reason: the hold reason ('' for a step); input_detail: the gate's detail for the
        input reasons (stale, no_data); fallback: an earlier sample stood in for an input.
        """
        self.steps_done += 1
        self.saturated += bool(saturated)
        if not reason:
            event = None
            if self.run_state == SAFE_HOLD:
                event = ('info', f'regulator: ACTIVE again at step {k} after a safe hold '
                         f'({self.hold_reason})')
            self.run_state, self.hold_reason, self.hold_detail = ACTIVE, '', ''
            self.fallback_steps += bool(fallback)
            return event
        self.holds += 1
        self.hold_counts[reason] = self.hold_counts.get(reason, 0) + 1
        if reason in ('stale', 'no_data'):
            self.stale += 1
            detail = input_detail
        else:
            detail = LAW_HOLDS.get(reason, reason)
        event = None
        if self.run_state != SAFE_HOLD or self.hold_reason != reason:
            event = ('warning', f'regulator: SAFE_HOLD at step {k} ({reason}: {detail}); '
                     'publishing the zero command')
        self.run_state, self.hold_reason, self.hold_detail = SAFE_HOLD, reason, detail
        return event

    def record_error(self, where: str, err: BaseException) -> str:
        """Count a callback error; return its log text."""
        self.callback_errors += 1
        self.last_error = f'{where}: {type(err).__name__}: {err}'
        return f'regulator: {self.last_error} ({self.callback_errors} callback errors so far)'

    def counters(self, rejected: int) -> dict[str, int]:
        """Return the totals the diagnostics compare between periods."""
        return {'steps': self.steps_done, 'rejected': rejected, 'saturated': self.saturated,
                'fallback': self.fallback_steps, 'holds': self.holds,
                'errors': self.callback_errors}

    def period_counts(self, rejected: int) -> dict[str, int]:
        """Return the counters' changes since the last call (the first: since start)."""
        now = self.counters(rejected)
        last = self._snapshot or {key: 0 for key in now}
        self._snapshot = now
        return {key: now[key] - last[key] for key in now}


def _fmt(values: Any) -> str:
    return str([round(float(c), 9) for c in values])


def statuses(name: str, sup: LoopSupervisor, gate: Any, since: dict, *, assumption1: Any,
             assumption3: Any, regulator: Any, mode: str, feedforward: bool, timing: str,
             ages_at: Optional[int], disturbance: Any = None, missed: Optional[int] = None,
             skipped_ticks: Optional[int] = None) -> list[Status]:
    """
    Return the statuses '<name>: assumptions', 'inputs', 'actuators', 'loop'.

    gate: the :class:`.input_checks.InputGate`; since: :meth:`LoopSupervisor.period_counts`;
    regulator: the :class:`.regulator.RegulatorConfig`; ages_at: the time (ns) the inputs'
    ages are taken at (None: no ages yet); disturbance: d_hat when estimated; missed and
    skipped_ticks: real-time tick counts (None in lockstep).
    """
    ok = assumption3.ok
    out = [Status(OK if ok else WARN, f'{name}: assumptions',
                  'Assumptions 1 and 3 hold' if ok else assumption3.message,
                  [('assumption1', assumption1.message), ('assumption3', assumption3.message)])]
    # inputs
    if sup.run_state == SAFE_HOLD and sup.hold_reason in ('stale', 'no_data'):
        level, message = ERROR, f'{sup.hold_reason}: {sup.hold_detail}'
    elif since['rejected'] or since['fallback']:
        level = WARN
        message = (f'{since["rejected"]} inputs rejected and {since["fallback"]} steps on an '
                   f'earlier sample in the last period; last: {gate.last_rejection}')
    elif sup.run_state == WAITING:
        level, message = WARN, 'waiting for the first input'
    else:
        level, message = OK, 'all inputs valid and fresh'
    values = [('rejected', str(gate.rejected))]
    values += [(f'rejected_{reason}', str(gate.counts.get(reason, 0))) for reason in REASONS]
    values += [('rejected_by_reason', str({r: c for r, c in gate.counts.items() if c})),
               ('duplicates', str(gate.duplicates)),
               ('fallback_steps', str(sup.fallback_steps)),
               ('last_rejection', gate.last_rejection),
               ('input_timeout', f'{gate.limits.timeout:g}')]
    if ages_at is not None:
        for key, spec in gate.specs.items():
            sample = gate.latest(key)
            age = 'none' if sample is None else f'{(ages_at - sample[0]) / 1e9:.6g}'
            values.append((f'age_{spec.label.replace(" ", "_")}', age))
    out.append(Status(level, f'{name}: inputs', message, values))
    # actuators
    limit = regulator.command_limit
    what = 'torque_limit' if mode == 'backstepping' else 'rate_limit'
    if since['saturated']:
        level = WARN
        message = (f'command saturated in {since["saturated"]} of {since["steps"]} steps of '
                   f'the last period ({what} {limit.tolist()})')
    else:
        level = OK
        message = 'no saturation' if limit is not None else f'no limit ({what} empty)'
    values = [('saturated_steps', str(sup.saturated)),
              (what, 'none' if limit is None else str(limit.tolist())),
              ('anti_windup', str(regulator.anti_windup).lower())]
    if sup.last_command is not None:
        values.append(('command', _fmt(sup.last_command)))
    if disturbance is not None:
        values.append(('disturbance_estimate', _fmt(disturbance)))
    out.append(Status(level, f'{name}: actuators', message, values))
    out.append(_loop_status(name, sup, gate, since, mode, feedforward, timing, missed,
                            skipped_ticks))
    return out


def _loop_status(name: str, sup: LoopSupervisor, gate: Any, since: dict, mode: str,
                 feedforward: bool, timing: str, missed: Optional[int],
                 skipped_ticks: Optional[int]) -> Status:
    if sup.run_state == SAFE_HOLD:
        level, message = ERROR, f'SAFE_HOLD ({sup.hold_reason}: {sup.hold_detail})'
    elif sup.run_state == WAITING:
        level, message = WARN, 'WAITING for the first input'
    elif since['errors'] or since['rejected'] or since['holds']:
        level = WARN
        message = (f'ACTIVE; last period: {since["holds"]} safe holds, {since["rejected"]} '
                   f'inputs rejected, {since["errors"]} callback errors'
                   + (f'; last error: {sup.last_error}' if sup.last_error else ''))
    else:
        level, message = OK, 'ACTIVE: regulating'
    values = [('state', sup.run_state), ('hold_reason', sup.hold_reason), ('mode', mode),
              ('feedforward', str(feedforward).lower()), ('timing', timing),
              ('steps', str(sup.steps_done)), ('holds', str(sup.holds)),
              ('holds_by_reason', str({r: c for r, c in sup.hold_counts.items() if c})),
              ('rejected', str(gate.rejected + sup.callback_errors)),
              ('stale', str(sup.stale)), ('deadline_steps', str(sup.deadline_steps)),
              ('resyncs', str(sup.resyncs)), ('callback_errors', str(sup.callback_errors))]
    info = sup.last_info
    if info is not None:
        values.append(('cost', f'{info.cost:.6g}'))
        if info.rate_error is not None:
            values.append(('rate_error_norm', f'{math.hypot(*info.rate_error.tolist()):.6g}'))
    if sup.last_command is not None:
        values.append(('command_norm', f'{math.hypot(*sup.last_command.tolist()):.6g}'))
    if missed is not None:
        values.append(('missed_periods', str(missed)))
        values.append(('skipped_ticks', str(skipped_ticks)))
    return Status(level, f'{name}: loop', message, values)
