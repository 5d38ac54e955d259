"""
The lockstep sequencer, the real-time trigger and the safe-hold state machine, without ROS.

docs/safety.md's rules, checked on the ROS-free classes the regulator node delegates to
(control.sequencing, control.supervision, control.regulator_loop): which step an input
belongs to, when a step is decided, when a real-time step runs and with which dt, the
state transitions and the diagnostics levels.
"""

from pathlib import Path
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from lie_regulator_ros.config import build_input_limits, build_regulator, load_scenario
from lie_regulator_ros.control.input_checks import InputGate
from lie_regulator_ros.control.regulator import RATE_KEY, SampledRegulator
from lie_regulator_ros.control.regulator_loop import input_specs, RegulatorLoop
from lie_regulator_ros.control.sequencing import LockstepSequencer, RealtimeTrigger
from lie_regulator_ros.control.supervision import ACTIVE, ERROR, LoopSupervisor, OK, SAFE_HOLD
from lie_regulator_ros.control.supervision import statuses, WAITING, WARN

from .closed_loop_fd import random_rotation

PAPER = load_scenario(Path(__file__).resolve().parents[2] / 'config'
                      / 'paper_so3_backstepping.yaml')
KEYS = [0, 1, RATE_KEY]


def test_a_step_is_decided_when_its_last_input_arrives_in_any_order():
    seq = LockstepSequencer(KEYS, RATE_KEY)
    for k, order in enumerate(([0, 1, RATE_KEY], [RATE_KEY, 1, 0], [1, RATE_KEY, 0])):
        offers = [seq.offer(key, k, 0.0, has_command=k > 0) for key in order]
        assert [o.action for o in offers] == ['take'] * 3
        assert [o.complete for o in offers] == [False, False, True]
        assert seq.decide() == k and seq.k == k


def test_wrong_steps_are_rejected_with_their_reason():
    seq = LockstepSequencer(KEYS, RATE_KEY)
    assert seq.offer(0, None, 0.0, False).reason == 'off_grid'
    seq.offer(0, 5, 0.0, False)                    # the first message fixes the step
    assert seq.offer(1, 6, 0.0, False).reason == 'future'
    assert seq.offer(1, 4, 0.0, False).reason == 'out_of_order'
    assert seq.pending == 5


def test_a_repeated_step_republishes_and_a_missed_input_is_late():
    seq = LockstepSequencer(KEYS, RATE_KEY)
    seq.offer(0, 0, 0.0, False)
    seq.offer(RATE_KEY, 0, 0.0, False)
    seq.decide()                                    # at the deadline, without direction 1
    late = seq.offer(1, 0, 0.0, True)
    assert late.action == 'reject' and late.reason == 'late' and not late.republish
    repeat = seq.offer(RATE_KEY, 0, 0.0, True)
    assert repeat.action == 'repeat' and repeat.republish


def test_the_plant_insisting_on_another_step_resynchronises():
    seq = LockstepSequencer(KEYS, RATE_KEY)
    seq.offer(0, 0, 0.0, False)
    first = seq.offer(RATE_KEY, 7, 0.0, False)
    second = seq.offer(RATE_KEY, 7, 0.0, False)
    assert first.reason == second.reason == 'future'
    assert not first.resync and second.resync
    assert not seq.offer(0, 7, 0.0, False).resync       # directions do not vote


def test_the_deadline_arms_at_one_check_and_decides_at_the_next():
    seq = LockstepSequencer(KEYS, RATE_KEY)
    assert not seq.deadline_due(10.0, 0.1)              # nothing pending
    seq.offer(0, 0, 1.0, False)
    assert not seq.deadline_due(1.05, 0.1)              # before the deadline
    assert not seq.deadline_due(1.10, 0.1)              # past it: armed
    assert seq.deadline_due(1.125, 0.1)                 # next check: decide
    seq.decide()
    seq.offer(0, 1, 2.0, False)
    assert not seq.deadline_due(2.2, 0.1)               # a new step is armed afresh


def _gate():
    specs = input_specs(PAPER.values['regulator'], PAPER.regulator.measurements.y_ref,
                        'world')
    return InputGate(specs, build_input_limits(PAPER.values['regulator']))


def _offer_set(gate, stamp, directions=(0, 1)):
    for i in directions:
        gate.offer(i, PAPER.regulator.measurements.y_ref[i], stamp, 'base_link')
    gate.offer(RATE_KEY, [0.1, 0.0, 0.0], stamp, 'base_link')


def test_a_realtime_step_runs_when_the_set_completes_with_dt_from_the_stamps():
    dt_ns = 10_000_000
    trig, gate = RealtimeTrigger(2, RATE_KEY, 0.01, dt_ns), _gate()
    _offer_set(gate, 1_000_000_000, directions=(0,))
    assert trig.due(gate, 1_000_000_000, True) is None           # direction 1 missing
    gate.offer(1, PAPER.regulator.measurements.y_ref[1], 1_000_000_000, 'base_link')
    selection, dt, ref = trig.due(gate, 1_000_000_000, True)
    assert selection.ok and dt == 0.01 and ref == 1_000_000_000
    _offer_set(gate, 1_000_000_000 + 2 * dt_ns + 123)         # a period late, jittered
    _, dt, _ = trig.due(gate, 1_020_000_123, True)
    assert dt == pytest.approx(0.02)                           # quantised to dt0/100


def test_the_realtime_timer_covers_a_lost_direction_and_counts_idle_ticks():
    dt_ns = 10_000_000
    trig, gate = RealtimeTrigger(2, RATE_KEY, 0.01, dt_ns), _gate()
    _offer_set(gate, 1_000_000_000)
    trig.due(gate, 1_000_000_000, True)
    gate.offer(RATE_KEY, [0.1, 0.0, 0.0], 1_010_000_000, 'base_link')   # no directions
    assert trig.due(gate, 1_012_000_000, False) is None         # within half a period
    selection, _, ref = trig.due(gate, 1_016_000_000, False)
    assert selection.ok and {0, 1} <= set(selection.fallback) and ref == 1_010_000_000
    assert trig.due(gate, 1_020_000_000, False, stepped_since_tick=False) is None
    assert trig.skipped_ticks == 1


def test_the_state_machine_and_its_log_lines():
    sup = LoopSupervisor()
    assert sup.run_state == WAITING
    assert sup.record_step(0, '', '', False, False) is None and sup.run_state == ACTIVE
    severity, text = sup.record_step(1, 'stale', 'imu 0.2 s', False, False)
    assert severity == 'warning' and 'SAFE_HOLD at step 1 (stale: imu 0.2 s)' in text
    assert sup.record_step(2, 'stale', 'imu 0.21 s', False, False) is None   # no repeat
    severity, text = sup.record_step(3, 'law_nonfinite', '', False, False)
    assert 'the law gave NaN or Inf' in text and sup.hold_reason == 'law_nonfinite'
    severity, text = sup.record_step(4, '', '', True, True)
    assert severity == 'info' and 'ACTIVE again at step 4' in text
    assert (sup.steps_done, sup.holds, sup.stale, sup.fallback_steps, sup.saturated) == (
        5, 3, 2, 1, 1)
    assert sup.hold_counts['stale'] == 2 and sup.hold_counts['law_nonfinite'] == 1
    assert sup.period_counts(7) == {'steps': 5, 'rejected': 7, 'saturated': 1,
                                    'fallback': 1, 'holds': 3, 'errors': 0}
    assert sup.period_counts(9)['rejected'] == 2 and sup.period_counts(9)['steps'] == 0


def _statuses(sup, since):
    ok = SimpleNamespace(ok=True, message='holds')
    return {s.name.split(': ')[1]: s for s in statuses(
        '/regulator', sup, _gate(), since, assumption1=ok, assumption3=ok,
        regulator=PAPER.regulator, mode='backstepping', feedforward=False,
        timing='lockstep', ages_at=None)}


def test_diagnostics_levels_follow_the_state():
    quiet = {'steps': 1, 'rejected': 0, 'saturated': 0, 'fallback': 0, 'holds': 0,
             'errors': 0}
    sup = LoopSupervisor()
    assert _statuses(sup, quiet)['loop'].level == WARN               # WAITING
    sup.record_step(0, '', '', False, False)
    st = _statuses(sup, quiet)
    assert st['loop'].level == OK and st['inputs'].level == OK
    assert dict(st['loop'].values)['state'] == ACTIVE
    sup.record_step(1, 'stale', 'imu 0.2 s', False, False)
    st = _statuses(sup, {**quiet, 'holds': 1})
    assert st['loop'].level == ERROR and st['inputs'].level == ERROR
    assert st['inputs'].message == 'stale: imu 0.2 s'
    assert dict(st['loop'].values)['state'] == SAFE_HOLD
    sup.record_step(2, '', '', False, False)
    st = _statuses(sup, {**quiet, 'rejected': 3})
    assert st['inputs'].level == WARN and st['loop'].level == WARN


class _Outputs:
    """Records what the loop hands out."""

    def __init__(self):
        self.steps, self.republished, self.rejections, self.lines = [], 0, 0, []

    def step(self, k, command, info, delta, now_ns):
        self.steps.append((k, command.copy(), now_ns))

    def republish(self):
        self.republished += 1

    def rejected_input(self):
        self.rejections += 1

    def log(self, severity, text):
        self.lines.append((severity, text))


def _loop(outputs):
    values = PAPER.values['regulator']
    steps = SimpleNamespace(dt=0.01, dt_ns=10_000_000, ns=lambda k: 1_000_000_000 + k * 10**7,
                            step_of_ns=lambda t: (t - 10**9) // 10**7 if t >= 10**9 and
                            (t - 10**9) % 10**7 == 0 else None)
    return RegulatorLoop(SampledRegulator(build_regulator(values)), _gate(), steps,
                         lockstep=True, directions=2, feedforward=False, estimator=False,
                         initial_attitude=np.eye(3), outputs=outputs)


def test_the_loop_steps_republishes_resyncs_and_holds_without_ros():
    out = _Outputs()
    loop = _loop(out)
    R = random_rotation(np.random.default_rng(0))
    y = PAPER.regulator.measurements.y_ref @ R          # y_i = R^T y_i^r
    for k in range(3):
        t = loop.steps.ns(k)
        for i in range(2):
            loop.sample(i, t, 'base_link', y[i])
        loop.sample(RATE_KEY, t, 'base_link', [0.0, 0.0, 0.0])
    assert [k for k, _, _ in out.steps] == [0, 1, 2]
    assert all(np.all(np.isfinite(c)) and np.any(c != 0.0) for _, c, _ in out.steps)
    assert loop.supervisor.run_state == ACTIVE and out.lines[0][0] == 'info'
    loop.sample(RATE_KEY, loop.steps.ns(2), 'base_link', [0.0, 0.0, 0.0])   # repeated step
    assert out.republished == 1
    # step 3 without its Imu, decided at the deadline: the earlier Imu stands in
    for i in range(2):
        loop.sample(i, loop.steps.ns(3), 'base_link', y[i])
    loop.deadline()
    assert out.steps[-1][0] == 3 and loop.supervisor.fallback_steps == 1
    # the plant insists on step 9: a fresh start there
    for _ in range(2):
        loop.sample(RATE_KEY, loop.steps.ns(9), 'base_link', [0.0, 0.0, 0.0])
    assert loop.supervisor.resyncs == 1 and loop.sequencer.pending == 9
    assert any('resynchronising' in text for _, text in out.lines)
    # a NaN direction: rejected, and its step holds once the deadline passes the timeout
    n_steps = len(out.steps)
    loop.sample(0, loop.steps.ns(9), 'base_link', [np.nan, 0.0, 0.0])
    loop.sample(1, loop.steps.ns(9), 'base_link', y[1])
    assert out.rejections >= 1 and len(out.steps) == n_steps + 1
    assert loop.supervisor.run_state == SAFE_HOLD and np.all(out.steps[-1][1] == 0.0)


def test_the_loop_logic_imports_no_ros():
    code = ('import sys; import lie_regulator_ros.control.regulator_loop; '
            "bad = [m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rosidl_runtime_py')"
            " or m.endswith('_msgs')]; assert not bad, bad")
    subprocess.run([sys.executable, '-c', code], check=True)
