"""
The regulator node's logic without ROS: input samples in, steps and their outputs out.

:class:`RegulatorLoop` owns the input gate, the lockstep sequencer or the real-time
trigger (:mod:`.sequencing`), the safe step (:func:`.regulator.safe_step`) and the
safe-hold state machine (:mod:`.supervision`).  The regulator node translates messages into
samples, calls it, and publishes what it hands to its `outputs` (docs/safety.md describes
the rules; test/control/test_sequencing.py runs them without rclpy).
"""

import time
from typing import Any, Hashable, Optional, Protocol

import numpy as np

from .input_checks import DIRECTION, InputGate, InputSpec, QUATERNION, RATE, Selection, VECTOR
from .regulator import ACCELERATION_KEY, ATTITUDE_KEY, estimator_attitude, RATE_KEY
from .regulator import RegulatorState, safe_step, SampledRegulator, StepInfo, VELOCITY_KEY
from .sequencing import describe, LockstepSequencer, RealtimeTrigger
from .supervision import LoopSupervisor, statuses


class Outputs(Protocol):
    """What the loop hands out: a step's outputs, a re-publication, log lines."""

    def step(self, k: int, command: np.ndarray, info: StepInfo, delta: np.ndarray,
             now_ns: int) -> None:
        """Publish step k's command (and its monitoring) stamped now_ns."""

    def republish(self) -> None:
        """Send the last command again (the plant repeated a step)."""

    def rejected_input(self) -> None:
        """Log the gate's last rejection."""

    def log(self, severity: str, text: str) -> None:
        """Log a line ('info', 'warning' or 'error')."""


class RegulatorLoop:
    """
    Inputs to steps for one regulator (see the module docstring).

    steps: the step grid (``dt``, ``dt_ns``, ``ns(k)``, ``step_of_ns(t)``); lockstep: the
    lockstep sequencing, else real time; estimator: the attitude input (ATTITUDE_KEY) is
    the estimator's, aligned with the rate by stamp; initial_attitude: X(0) of a fresh
    start.
    """

    def __init__(self, regulator: SampledRegulator, gate: InputGate, steps: Any, *,
                 lockstep: bool, directions: int, feedforward: bool, estimator: bool,
                 initial_attitude: np.ndarray, outputs: Outputs) -> None:
        """Wire the parts; start WAITING with a fresh state."""
        self.regulator, self.gate, self.steps = regulator, gate, steps
        self.lockstep, self.nu = lockstep, directions
        self.feedforward, self.estimator = feedforward, estimator
        self.initial_attitude, self.outputs = initial_attitude, outputs
        self.supervisor = LoopSupervisor()
        self.sequencer = LockstepSequencer(list(gate.specs), RATE_KEY)
        self.trigger = RealtimeTrigger(directions, RATE_KEY, steps.dt, steps.dt_ns)
        self.has_command = False            # a command was sent (it can be re-sent)
        self._steps_at_tick = 0
        self.reset()

    def reset(self) -> None:
        """Start afresh: internal model delta = 0, attitude X(0), no input kept."""
        self.state: RegulatorState = self.regulator.initial_state(
            attitude=self.initial_attitude)
        self.gate.reset()
        self.k = -1                         # last step decided
        self.sequencer.reset()
        self.trigger.reset()
        self.supervisor.restart()
        self.any_input = False
        self._estimate_used = False         # an estimator's attitude has been stepped on

    # ------------------------------------------------------------------------- inputs
    def sample(self, key: Hashable, stamp_ns: int, frame_id: str, value: Any,
               now_ns: Optional[int] = None, reject: Optional[tuple[str, str]] = None) -> None:
        """
        Take one input: its key, stamp (integer ns), frame and values.

        now_ns: the node's clock (real time); reject: (reason, detail) of a sample already
        found invalid, sequenced and counted as such.
        """
        self.supervisor.received += 1
        self.any_input = True
        if not self.lockstep:
            verdict = (self.gate.reject(key, *reject) if reject is not None else
                       self.gate.offer(key, value, stamp_ns, frame_id, now_ns=now_ns))
            if verdict.ok:
                self.realtime_step(now_ns, on_arrival=True)
            elif verdict.reason != 'duplicate':
                self.outputs.rejected_input()
            return
        self._lockstep_input(key, value, stamp_ns, frame_id, reject)

    def _lockstep_input(self, key: Hashable, value: Any, stamp_ns: int, frame_id: str,
                        reject: Optional[tuple[str, str]]) -> None:
        j = self.steps.step_of_ns(stamp_ns)
        offer = self.sequencer.offer(key, j, time.monotonic(), self.has_command)
        if offer.action == 'reject':
            self.gate.reject(key, offer.reason, describe(offer, stamp_ns))
            self.outputs.rejected_input()
        if offer.republish:
            # A repeated set (the plant's watchdog): re-publish the cached command.
            self.supervisor.republished += 1
            self.outputs.republish()
        if offer.resync:
            self._resync(j)
            self._lockstep_input(key, value, stamp_ns, frame_id, reject)
        if offer.action != 'take':
            return
        verdict = (self.gate.reject(key, *reject) if reject is not None else
                   self.gate.offer(key, value, stamp_ns, frame_id))
        if not verdict.ok and verdict.reason != 'duplicate':
            self.outputs.rejected_input()
        if offer.complete:
            self._decide()

    def _resync(self, j: int) -> None:
        """Start afresh at step j, which the plant insists on (a fresh internal model)."""
        self.supervisor.resyncs += 1
        expected = self.sequencer.pending if self.sequencer.pending is not None else self.k + 1
        self.outputs.log('warning', f'regulator: the plant keeps sending step {j} while step '
                         f'{expected} is expected: resynchronising with a fresh internal '
                         f'model ({self.supervisor.resyncs} so far)')
        self.reset()
        self.k = j - 1
        self.sequencer.reset(k=j - 1)

    # ------------------------------------------------------------------------- timing
    def deadline_check(self, deadline: float) -> None:
        """Lockstep, every quarter deadline: decide the pending step when it is due."""
        if self.sequencer.deadline_due(time.monotonic(), deadline):
            self.deadline()

    def deadline(self) -> None:
        """Lockstep deadline: decide the pending step with the inputs at hand."""
        if self.sequencer.pending is not None:
            self.supervisor.deadline_steps += 1
            self._decide()

    def _decide(self) -> None:
        k = self.sequencer.decide()
        now_ns = self.steps.ns(k)
        self.step(k, self.gate.select(now_ns), self.steps.dt, now_ns)

    def realtime_step(self, now_ns: int, on_arrival: bool) -> None:
        """Real time: step when the trigger says a step is due (an arrival or a tick)."""
        if not self.any_input:
            return                          # WAITING: nothing received yet
        stepped = False
        if not on_arrival:
            done = self.supervisor.steps_done
            stepped, self._steps_at_tick = done != self._steps_at_tick, done
        due = self.trigger.due(self.gate, now_ns, on_arrival, stepped)
        if due is not None:
            selection, dt, ref_ns = due
            self.step(self.k + 1, selection, dt, ref_ns)

    # --------------------------------------------------------------------------- step
    def step(self, k: int, selection: Selection, dt: float, now_ns: int) -> None:
        """Run step k (or the safe hold) on the inputs of time now_ns; hand out its outputs."""
        delta = self.state.delta
        state = self.state
        attitude = None
        if self.estimator and selection.ok:
            q, rate = self.gate.latest(ATTITUDE_KEY), self.gate.latest(RATE_KEY)
            attitude = estimator_attitude(q[1], q[0], rate[1], rate[0])
            if not self._estimate_used and state.last_rate is not None:
                # safe holds came before the first estimate: it still initialises the
                # attitude (no previous rate: no complementary filter on X(0))
                state = state.replace(last_rate=None)
        command, state, info, reason = safe_step(self.regulator, state, selection,
                                                 self.nu, dt, self.feedforward, attitude)
        if attitude is not None and not reason:
            self._estimate_used = True
        self.state, self.k = state, k
        sup = self.supervisor
        sup.last_info = info
        if sup.steps_done == 0:
            self.outputs.log('info', f'regulator: first step k = {k} (t = {now_ns} ns) with a '
                             'fresh internal model')
        event = sup.record_step(k, reason, selection.detail, bool(selection.fallback),
                                info.saturated)
        if event is not None:
            self.outputs.log(*event)
        # safe_step's command is finite and within command_limit (its contract, tested).
        sup.last_command = command
        self.has_command = True
        self.outputs.step(k, command, info, delta, now_ns)

    def statuses(self, name: str, assumption1: Any, assumption3: Any, mode: str,
                 timing: str, ages_at: Optional[int], missed: Optional[int]) -> list:
        """Return what /diagnostics reports now (:func:`.supervision.statuses`)."""
        cfg = self.regulator.config
        return statuses(name, self.supervisor, self.gate,
                        self.supervisor.period_counts(self.gate.rejected),
                        assumption1=assumption1, assumption3=assumption3, regulator=cfg,
                        mode=mode, feedforward=self.feedforward, timing=timing,
                        ages_at=ages_at, disturbance=self.state.disturbance
                        if cfg.disturbance_estimate else None, missed=missed,
                        skipped_ticks=None if missed is None else self.trigger.skipped_ticks)

    def error(self, where: str, err: BaseException) -> None:
        """Count and log what a callback raised (callbacks never raise)."""
        self.outputs.log('error', self.supervisor.record_error(where, err))


def input_specs(values: dict, y_ref: np.ndarray, world_frame: str) -> dict:
    """
    Return the regulator's inputs {key: InputSpec} from its resolved parameters.

    The directions 0 .. nu-1 (norm |y_i^r|), the Imu rate, with attitude_source estimator
    the attitude (the Imu's frame is the body frame; a QuaternionStamped or Odometry is in
    its world frame, not checked), with feedforward the reference velocity and
    acceleration (world frame).
    """
    frame = values['body_frame']
    norms = np.linalg.norm(y_ref, axis=1)
    specs = {i: InputSpec(DIRECTION, f'direction {i}', float(n), frame)
             for i, n in enumerate(norms)}
    specs[RATE_KEY] = InputSpec(RATE, 'imu', 1.0, frame)
    if values['attitude_source'] == 'estimator':
        specs[ATTITUDE_KEY] = InputSpec(
            QUATERNION, 'attitude', frame=frame if values['attitude_topic_type'] == 'imu'
            else '')
    if values['feedforward']:
        specs[VELOCITY_KEY] = InputSpec(VECTOR, 'reference velocity', frame=world_frame)
        specs[ACCELERATION_KEY] = InputSpec(VECTOR, 'reference acceleration',
                                            frame=world_frame)
    return specs


def imu_samples(stamp_ns: int, frame_id: str, rate: Any, q: Any, present: bool,
                lockstep: bool) -> list[tuple]:
    """
    Return the samples (key, stamp_ns, frame_id, value) of an Imu carrying an estimate.

    The rate and the attitude q (None when the Imu has no orientation, REP 145: the gate
    rejects it as 'no_orientation').  Real time: the attitude first, so that the step the
    rate's arrival triggers uses this Imu's attitude; lockstep: the rate first (a
    resynchronisation happens on it).
    """
    att = (ATTITUDE_KEY, stamp_ns, frame_id, q if present else None)
    imu = (RATE_KEY, stamp_ns, frame_id, rate)
    return [imu, att] if lockstep else [att, imu]


def startup_summary(values: dict, cfg: Any, timing: str, dt: float, timeout: float) -> str:
    """Return the regulator's start-up log line: law, model, inputs, timing, limits."""
    limit = cfg.command_limit
    estimator = values['attitude_source'] == 'estimator'
    return (f'regulator: mode {cfg.mode}, law {cfg.law}, internal model '
            f'{values["internal_model"]} ({cfg.internal_model.state_dim} states)'
            + (', FEEDFORWARD baseline' if values['feedforward'] else '')
            + (f', attitude from the estimator ({values["attitude_topic_type"]}, gain '
               f'{cfg.estimator_gain:g})' if estimator else ', attitude from the gyro')
            + (f', disturbance estimate (k_gamma {cfg.k_gamma:g})' if
               cfg.disturbance_estimate else '')
            + f', timing {timing}, dt {dt} s, input_timeout {timeout} s, command limit '
            + ('none' if limit is None else str(limit.tolist())))
