"""
``regulator_node``: the internal-model regulator (Proposition 3 torque or Proposition 2 rate).

Subscribes only to what a vehicle measures: ``measurements/direction_<i>``
(geometry_msgs/Vector3Stamped, body frame) and ``imu`` (sensor_msgs/Imu, angular rate only).
With ``attitude_source: estimator`` it takes the vehicle estimator's attitude: from the
same ``imu`` message's orientation (``attitude_topic_type: imu``, used when
``orientation_covariance[0] != -1``, REP 145; an Imu without it is a rejected attitude,
reason ``no_orientation``), or from ``attitude`` (geometry_msgs/QuaternionStamped) or
``odom`` (nav_msgs/Odometry, child_frame_id = body_frame); the attitude is one more gated
input (``attitude``: finite, unit within normalize_tolerance, fresh, in step), aligned with
the rate by stamp (:func:`~lie_regulator_ros.control.regulator.estimator_attitude`), and
the first estimate initialises the regulator (no X(0) needed).
With ``feedforward: true`` (a baseline, off by default) it also subscribes to
``reference/velocity`` and ``reference/acceleration`` and uses the known reference velocity
instead of its internal model.  Publishes, stamped with the measurement time t_k:

* ``command/torque`` (geometry_msgs/WrenchStamped, torque part; mode backstepping) or
  ``command/body_rate`` (geometry_msgs/TwistStamped, angular part; mode kinematic);
* ``regulator/internal_model`` (std_msgs/Float64MultiArray): delta(t_k), the internal model
  state used at this step (not published in feedforward mode);
* ``regulator/metrics`` (std_msgs/Float64MultiArray, layout label METRICS_LABEL):
  [cost (1/2) sum w_i |e_i|^2, |Omega~| (NaN in kinematic mode), |command|] (cost NaN in
  a safe hold);
* ``/diagnostics`` (diagnostic_msgs/DiagnosticArray) every diagnostics_period s of ROS
  time (and of wall time while the loop is stalled): assumptions, inputs, actuators, loop.

Every input goes through an :class:`~lie_regulator_ros.control.input_checks.InputGate`
(frame, order, finiteness, norm, rate bound); a step uses the latest valid sample of each
input if none is older than ``input_timeout``, else it is a safe hold (zero command,
internal model without innovation: :func:`~lie_regulator_ros.control.regulator.safe_step`).
States WAITING -> ACTIVE <-> SAFE_HOLD and every reason code: docs/safety.md.

Lockstep: the regulator decides step k when every input stamped t_k is in (valid or not) or
``lockstep_deadline`` s (wall, checked every quarter of it) after the first of them; only
the step after the last one can be next (a plant that insists on another step,
re-publishing it, resynchronises the regulator with a fresh state); a repeated step
re-publishes the cached command.  Real-time: a step runs as soon as a complete sample set
(every direction with the stamp of a new Imu sample) is in, dt from the Imu stamps; a
watchdog timer (every control_period, at most every input_timeout / 5 or 10 ms) steps on
the freshest valid inputs when a set does not complete and holds when an input is stale.
Callbacks never raise: an error is counted, logged (throttled) and, in a step, turned into
a safe hold.  The per-step messages come in raw and go out serialised (:mod:`.cdr`: no
rclpy message objects on the per-step path); a malformed payload is a rejected input
(reason ``malformed``).
"""

import math
import time
from typing import Any, Optional, Sequence

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
from geometry_msgs.msg import QuaternionStamped
from geometry_msgs.msg import TwistStamped
from geometry_msgs.msg import Vector3Stamped
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.clock import Clock as RclClock
from rclpy.clock import ClockType
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64MultiArray

from .. import config
from ..control.assumptions import check_assumption1
from ..control.assumptions import check_assumption3
from ..control.input_checks import DIRECTION
from ..control.input_checks import HOLD_REASONS
from ..control.input_checks import InputGate
from ..control.input_checks import InputSpec
from ..control.input_checks import QUATERNION
from ..control.input_checks import RATE
from ..control.input_checks import REASONS
from ..control.input_checks import Selection
from ..control.input_checks import VECTOR
from ..control.regulator import ACCELERATION_KEY
from ..control.regulator import ATTITUDE_KEY
from ..control.regulator import estimator_attitude
from ..control.regulator import RATE_KEY
from ..control.regulator import safe_step
from ..control.regulator import SampledRegulator
from ..control.regulator import VELOCITY_KEY
from . import cdr
from .common import command_qos
from .common import direction_topic
from .common import LOCKSTEP
from .common import LoopNode
from .common import monitor_qos
from .common import NodeConfigError
from .common import ns_to_stamp
from .common import RealtimeTicker
from .common import run_node
from .common import runtime_parameter_check
from .common import sensor_qos
from .common import stamp_to_ns
from .common import WORLD_FRAME

METRICS_LABEL = 'cost,rate_error_norm,command_norm'
#: Regulator mode -> (command topic, message type).
COMMAND_TOPICS = {'backstepping': ('command/torque', WrenchStamped),
                  'kinematic': ('command/body_rate', TwistStamped)}
#: States of the regulator (docs/safety.md).
WAITING = 'WAITING'
ACTIVE = 'ACTIVE'
SAFE_HOLD = 'SAFE_HOLD'
#: Lockstep: Imu messages of one unexpected step that make the regulator resynchronise.
RESYNC_VOTES = 2
#: Seconds between two logs of the same kind (rclpy throttle_duration_sec).
LOG_THROTTLE_S = 2.0
_IMU = RATE_KEY
_ATT = ATTITUDE_KEY
#: attitude_topic_type -> (message type, topic, reader) of an estimator's attitude.
ATTITUDE_TOPICS = {'imu': (Imu, 'imu', cdr.READ_IMU_ESTIMATE),
                   'quaternion': (QuaternionStamped, 'attitude', cdr.READ_QUATERNION),
                   'odometry': (Odometry, 'odom', cdr.READ_ODOMETRY)}
_VEL = VELOCITY_KEY
_ACC = ACCELERATION_KEY


#: Real time: watchdog ticks per input_timeout, and the longest watchdog period (s).
WATCHDOG_RATE = 5
WATCHDOG_MAX_S = 0.01
#: Deadline checks per lockstep_deadline: a step is decided 1 + 1/DEADLINE_CHECKS to
#: 1 + 2/DEADLINE_CHECKS deadlines after its first input when an input is missing (the
#: first check past the deadline arms it, the next decides).
DEADLINE_CHECKS = 4


class RegulatorNode(LoopNode):
    """The regulator node (see the module docstring for topics and timing)."""

    SECTION = 'regulator'

    def setup(self) -> None:
        """Build the regulator from the parameters, check the assumptions, wire the topics."""
        values = self.values
        mode = values['mode']
        if mode not in COMMAND_TOPICS:
            raise NodeConfigError(
                f"regulator.mode: the regulator node runs 'backstepping' or 'kinematic' on "
                f"SO3, got '{mode}' (the general law runs in the simulator)")
        cfg = config.build_regulator(values)
        limits = config.build_input_limits(values)
        self.mode = mode
        self.feedforward = values['feedforward']
        self.regulator = SampledRegulator(cfg)
        # Compile (or load from the disk cache) the step kernels before the first period.
        warm = self.regulator.warm_up(values['control_period'])
        self.get_logger().info(f'regulator: step kernels ready in {warm:.3f} s '
                               f'({self.regulator.backend})')
        self.nu = cfg.measurements.y_ring.shape[0]
        self.assumption1 = check_assumption1(cfg.group, cfg.measurements)
        self.assumption3 = check_assumption3(cfg.measurements, cfg.gains.k_p)
        if not self.assumption1.ok:
            raise NodeConfigError(f'/**.reference_directions: {self.assumption1.message}')
        if not self.assumption3.ok:
            self.get_logger().warning(self.assumption3.message)
        frame = values['body_frame']
        norms = np.linalg.norm(cfg.measurements.y_ref, axis=1)
        specs: dict[Any, InputSpec] = {
            i: InputSpec(DIRECTION, f'direction {i}', float(norms[i]), frame)
            for i in range(self.nu)}
        specs[_IMU] = InputSpec(RATE, 'imu', 1.0, frame)
        self.estimator = values['attitude_source'] == 'estimator'
        self.attitude_topic_type = values['attitude_topic_type']
        if self.estimator:
            # Imu: the body frame; QuaternionStamped / Odometry: their world frame (any)
            specs[_ATT] = InputSpec(QUATERNION, 'attitude',
                                    frame=frame if self.attitude_topic_type == 'imu' else '')
        if self.feedforward:
            specs[_VEL] = InputSpec(VECTOR, 'reference velocity', frame=WORLD_FRAME)
            specs[_ACC] = InputSpec(VECTOR, 'reference acceleration', frame=WORLD_FRAME)
        self.gate = InputGate(specs, limits)
        self._keys = list(specs)
        self.reset_state()
        # Counters (totals since start; docs/safety.md).
        self.steps_done = 0
        self.holds = 0
        self.hold_counts = {reason: 0 for reason in HOLD_REASONS}
        self.stale = 0
        self.saturated = 0
        self.fallback_steps = 0
        self.deadline_steps = 0
        self.resyncs = 0
        self.republished = 0
        self.callback_errors = 0
        self.skipped_ticks = 0
        self.received = 0
        self.last_error = ''
        self.last_info = None
        self.last_command: Optional[np.ndarray] = None
        self._cached_command = None
        self._diag_period_ns = int(values['diagnostics_period'] * 1e9)
        self._last_diag_wall = time.monotonic()
        self._last_step_wall = time.monotonic()
        self._diag_snapshot = self._counters()
        self._resync_step: Optional[int] = None
        self._resync_votes = 0

        qos = sensor_qos(self.timing)
        topics = {i: (Vector3Stamped, direction_topic('measurements', i), cdr.READ_VECTOR3)
                  for i in range(self.nu)}
        topics[_IMU] = (Imu, 'imu', cdr.READ_IMU_RATE)
        if self.estimator and self.attitude_topic_type == 'imu':
            topics[_IMU] = (Imu, 'imu', cdr.READ_IMU_ESTIMATE)
        elif self.estimator:
            topics[_ATT] = ATTITUDE_TOPICS[self.attitude_topic_type]
        if self.feedforward:
            topics[_VEL] = (Vector3Stamped, 'reference/velocity', cdr.READ_VECTOR3)
            topics[_ACC] = (Vector3Stamped, 'reference/acceleration', cdr.READ_VECTOR3)
        self._subs = [
            self.create_subscription(msg_type, topic,
                                     lambda data, key=key, read=read: self.on_raw(key, data,
                                                                                  read),
                                     qos, raw=True)
            for key, (msg_type, topic, read) in topics.items()]
        topic, self._command_type = COMMAND_TOPICS[mode]
        self._pub_cmd = self.create_publisher(self._command_type, topic,
                                              command_qos(self.timing))
        self._pub_delta = (None if self.feedforward else self.create_publisher(
            Float64MultiArray, 'regulator/internal_model', monitor_qos()))
        self._pub_metrics = self.create_publisher(Float64MultiArray, 'regulator/metrics',
                                                  monitor_qos())
        self._pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', monitor_qos())
        # Outgoing per-step messages: serialised into templates (see .cdr).
        self._cmd_writer = cdr.command_writer(self._command_type, frame or 'base_link')
        self._delta_writer = cdr.ArrayWriter('delta', cfg.internal_model.state_dim)
        self._metrics_writer = cdr.ArrayWriter(METRICS_LABEL, 3)
        self.add_on_set_parameters_callback(
            runtime_parameter_check(self.SECTION, self._apply_parameters))
        steady = RclClock(clock_type=ClockType.STEADY_TIME)
        self._diag_timer = self.create_timer(values['diagnostics_period'],
                                             self._on_diag_timer, clock=steady)
        if self.timing == LOCKSTEP:
            # A periodic check, not a one-shot timer re-armed per step: re-arming wakes the
            # executor's timer thread every step (~5 % of the loop's CPU).
            self._deadline = self.create_timer(
                values['lockstep_deadline'] / DEADLINE_CHECKS, self._on_deadline_check,
                clock=steady)
        else:
            # Steps run on the arrival of a complete sample set; the timer is the watchdog
            # (stale inputs, sets that never complete): at most every control period, and
            # no faster than WATCHDOG_RATE per input_timeout (each tick wakes the process).
            self._steps_at_tick = 0
            self._timer = self.create_timer(self._set_watchdog(limits.timeout), self.on_timer)
        limit = cfg.command_limit
        self.get_logger().info(
            f'regulator: mode {mode}, law {cfg.law}, internal model '
            f'{values["internal_model"]} ({cfg.internal_model.state_dim} states)'
            + (', FEEDFORWARD baseline' if self.feedforward else '')
            + (f', attitude from the estimator ({self.attitude_topic_type}, gain '
               f'{cfg.estimator_gain:g})' if self.estimator else ', attitude from the gyro')
            + (f', disturbance estimate (k_gamma {cfg.k_gamma:g})' if
               cfg.disturbance_estimate else '')
            + f', timing {self.timing}, dt {self.steps.dt} s, input_timeout '
            f'{limits.timeout} s, command limit '
            + ('none' if limit is None else str(limit.tolist())))

    def reset_state(self) -> None:
        """Start afresh: internal model delta = 0, attitude estimate X(0), no input kept."""
        self.state = self.regulator.initial_state(
            attitude=config.vehicle_initial_pose(self.values))
        self.gate.reset()
        self.k = -1                       # last step decided
        self._pending_step: Optional[int] = None
        self._received: set = set()
        self._decided_keys: set = set()
        self._last_ref_ns: Optional[int] = None
        self._last_imu_ns: Optional[int] = None
        self.run_state = WAITING
        self.hold_reason = ''
        self.hold_detail = ''
        self._any_input = False
        self._estimate_used = False     # an estimator's attitude has been stepped on
        self._next_diag_ns: Optional[int] = None     # ROS time of the next diagnostics
        self._pending_since: Optional[float] = None    # monotonic time of its first input
        self._deadline_armed: Optional[int] = None     # step whose deadline a check saw over

    def _set_watchdog(self, timeout: float) -> float:
        """Set the real-time watchdog period for `timeout` (and its tick counter); return it."""
        period = max(self.steps.dt, min(timeout / WATCHDOG_RATE, WATCHDOG_MAX_S))
        self.watchdog_period = period
        self.ticker = RealtimeTicker(int(round(period * 1e9)))
        self._tick = 0                      # timer period index (ticker.due's 'current')
        return period

    @property
    def rejected(self) -> int:
        """Return the number of rejected inputs plus callback errors."""
        return self.gate.rejected + self.callback_errors

    # ---------------------------------------------------------------------- parameters
    def _apply_parameters(self, changes: dict[str, Any]) -> None:
        """Rebuild the regulator with new gains or limits, keeping its state (or refuse)."""
        values = {**self.values, **changes}
        cfg = config.build_regulator(values)
        limits = config.build_input_limits(values)
        self.values = values
        self.regulator = SampledRegulator(cfg)
        self.gate.limits = limits
        self.assumption3 = check_assumption3(cfg.measurements, cfg.gains.k_p)
        self._diag_period_ns = int(values['diagnostics_period'] * 1e9)
        if 'diagnostics_period' in changes:
            self._diag_timer.timer_period_ns = int(values['diagnostics_period'] * 1e9)
        if 'input_timeout' in changes and self.timing != LOCKSTEP:
            self._timer.timer_period_ns = int(round(self._set_watchdog(limits.timeout) * 1e9))
            self._timer.reset()
        if 'lockstep_deadline' in changes and self.timing == LOCKSTEP:
            self._deadline.timer_period_ns = int(values['lockstep_deadline'] / DEADLINE_CHECKS
                                                 * 1e9)
            self._deadline.reset()
        self.get_logger().info(f'regulator: parameters changed: {changes}')

    # ------------------------------------------------------------------------- inputs
    def on_direction(self, i: int, msg: Vector3Stamped) -> None:
        """Take measurement direction i as a message object (never raises)."""
        self._on_message(i, msg, msg.vector)

    def on_imu(self, msg: Imu) -> None:
        """
        Take an Imu sample as a message object (never raises).

        Its angular velocity, and with attitude_source estimator (attitude_topic_type imu)
        its orientation (when orientation_covariance[0] != -1), as :meth:`on_raw` does.
        """
        if not (self.estimator and self.attitude_topic_type == 'imu'):
            self._on_message(_IMU, msg, msg.angular_velocity)
            return
        o, w = msg.orientation, msg.angular_velocity
        self._take_imu(stamp_to_ns(msg.header.stamp), msg.header.frame_id, [w.x, w.y, w.z],
                       [o.x, o.y, o.z, o.w], msg.orientation_covariance[0] != -1.0)

    def _take_imu(self, stamp_ns: int, frame_id: str, rate: Sequence[float],
                  q: Sequence[float], present: bool) -> None:
        """
        Take an Imu carrying the rate and the estimator's attitude (REP 145: present).

        Real time: the attitude first, so that the step the rate's arrival triggers uses
        this Imu's attitude; lockstep: the rate first (a resynchronisation happens on it).
        """
        if self.timing != LOCKSTEP:
            self.on_attitude(stamp_ns, frame_id, q, present)
        self.on_sample(_IMU, stamp_ns, frame_id, rate)
        if self.timing == LOCKSTEP:
            self.on_attitude(stamp_ns, frame_id, q, present)

    def on_vector(self, key: str, msg: Vector3Stamped) -> None:
        """Take the reference velocity or acceleration (feedforward; never raises)."""
        self._on_message(key, msg, msg.vector)

    def _on_message(self, key: Any, msg: Any, v: Any) -> None:
        self.on_sample(key, stamp_to_ns(msg.header.stamp), msg.header.frame_id,
                       [v.x, v.y, v.z])

    def on_raw(self, key: Any, data: bytes, read: cdr.StampedReader) -> None:
        """Take a serialised input (the subscriptions are raw; never raises)."""
        try:
            stamp_ns, frame_id, value, *child = read(data)
        except cdr.CdrError as err:
            self.received += 1
            self.gate.reject(key, 'malformed', str(err))
            if key == _IMU and self.estimator and self.attitude_topic_type == 'imu':
                self.gate.reject(_ATT, 'malformed', str(err))
            self._log_rejection()
            return
        if read is cdr.READ_IMU_ESTIMATE:
            # one Imu: the rate, and the estimator's attitude (REP 145: covariance[0] = -1
            # means there is none)
            self._take_imu(stamp_ns, frame_id, value[5:8], value[0:4], value[4] != -1.0)
        elif read is cdr.READ_ODOMETRY:
            body = self.gate.specs[_IMU].frame
            if body and child and child[0] != body:
                # rejected in sequence (lockstep: its step need not wait for the deadline)
                self.on_sample(_ATT, stamp_ns, frame_id, None, reject=(
                    'wrong_frame', f'child_frame_id {child[0]!r}, expected {body!r}'))
                return
            self.on_attitude(stamp_ns, frame_id, value[0:4], True)
        elif key == _ATT:
            self.on_attitude(stamp_ns, frame_id, value, True)
        else:
            self.on_sample(key, stamp_ns, frame_id, value)

    def on_attitude(self, stamp_ns: int, frame_id: str, q: Sequence[float],
                    present: bool) -> None:
        """Take an estimator's attitude quaternion (x, y, z, w) (never raises)."""
        # None: the gate rejects it ('no_orientation'), in sequence with the step's inputs
        self.on_sample(_ATT, stamp_ns, frame_id, q if present else None)

    def on_sample(self, key: Any, stamp_ns: int, frame_id: str, value: Sequence[float],
                  reject: Optional[tuple[str, str]] = None) -> None:
        """
        Take one input sample (stamp in integer ns, its frame, its floats; never raises).

        reject: (reason, detail) of a sample already found invalid (it is sequenced and
        counted as such).
        """
        try:
            self.received += 1
            self._any_input = True
            if self.timing != LOCKSTEP:
                now_ns = self.get_clock().now().nanoseconds
                verdict = (self.gate.reject(key, *reject) if reject is not None else
                           self.gate.offer(key, value, stamp_ns, frame_id, now_ns=now_ns))
                if verdict.ok:
                    self._realtime_step(now_ns, on_arrival=True)
                elif verdict.reason != 'duplicate':
                    self._log_rejection()
                return
            self._lockstep_input(key, value, stamp_ns, frame_id, reject)
        except Exception as err:  # noqa: B902 - a callback must never raise
            self._callback_error(f'input {key}', err)

    def _lockstep_input(self, key: Any, value: Sequence[float], stamp_ns: int,
                        frame_id: str, reject: Optional[tuple[str, str]] = None) -> None:
        """Sequence one lockstep input (docs/safety.md, 'Lockstep')."""
        j = self.steps.step_of_ns(stamp_ns)
        if j is None:
            self.gate.reject(key, 'off_grid', f'stamp {stamp_ns / 1e9:.9f} s is not on the '
                             'step grid start_time + k control_period')
            self._log_rejection()
            return
        if self.k >= 0 and j == self.k:
            if key not in self._decided_keys:
                self.gate.reject(key, 'late', f'step {j} was decided without it '
                                 '(lockstep_deadline)')
                self._log_rejection()
            if key == _IMU and self._cached_command is not None:
                # A repeated set (the plant's watchdog): re-publish the cached command.
                self.republished += 1
                self._pub_cmd.publish(self._cached_command)
            return
        if self._pending_step is not None:
            expected = self._pending_step
        else:
            expected = self.k + 1 if self.k >= 0 else j
        if j != expected:
            reason = 'future' if j > expected else 'out_of_order'
            self.gate.reject(key, reason, f'step {j} while step {expected} is expected')
            self._log_rejection()
            if key == _IMU and self._vote_resync(j):
                self._lockstep_input(key, value, stamp_ns, frame_id)
            return
        if self._pending_step is None:
            self._pending_step = j
            self._pending_since = time.monotonic()
        self._received.add(key)
        verdict = (self.gate.reject(key, *reject) if reject is not None else
                   self.gate.offer(key, value, stamp_ns, frame_id))
        if not verdict.ok and verdict.reason != 'duplicate':
            self._log_rejection()
        if len(self._received) == len(self._keys):
            self._decide()

    def _vote_resync(self, j: int) -> bool:
        """Count an Imu of unexpected step j; resynchronise to j when the plant insists."""
        if self._resync_step != j:
            self._resync_step, self._resync_votes = j, 0
        self._resync_votes += 1
        if self._resync_votes < RESYNC_VOTES:
            return False
        self.resyncs += 1
        self.get_logger().warning(
            f'regulator: the plant keeps sending step {j} while step '
            f'{self._pending_step if self._pending_step is not None else self.k + 1} is '
            f'expected: resynchronising with a fresh internal model ({self.resyncs} so far)')
        self.reset_state()
        self.k = j - 1
        self._resync_step, self._resync_votes = None, 0
        return True

    def _on_deadline_check(self) -> None:
        """
        Periodic check: the pending step's deadline is over -> :meth:`on_deadline`.

        The check that first finds the deadline over only arms it; the step is decided at
        the next check, a quarter deadline later.  The executor may run this timer before
        message events that arrived earlier (e.g. after the process was descheduled): they
        are taken in between, so what was already queued is not lost.
        """
        since = self._pending_since
        if since is None or time.monotonic() - since < self.values['lockstep_deadline']:
            return
        if self._deadline_armed != self._pending_step:
            self._deadline_armed = self._pending_step
            return
        self.on_deadline()

    def on_deadline(self) -> None:
        """Lockstep deadline: decide the pending step with the inputs at hand."""
        try:
            if self._pending_step is not None:
                self.deadline_steps += 1
                self._decide()
        except Exception as err:  # noqa: B902 - a callback must never raise
            self._callback_error('deadline', err)

    def _decide(self) -> None:
        """Decide the pending lockstep step (complete set or deadline)."""
        self._pending_since = None
        k = self._pending_step
        self._decided_keys, self._received = self._received, set()
        self._pending_step = None
        now_ns = self.steps.ns(k)
        self._run_step(k, self.gate.select(now_ns), self.steps.dt, now_ns)

    def on_timer(self) -> None:
        """Real-time tick: cover a sample set that did not complete, or hold (never raises)."""
        try:
            now_ns = self.get_clock().now().nanoseconds
            self._tick = self.ticker.due(now_ns, self._tick)
            self._realtime_step(now_ns, on_arrival=False)
        except Exception as err:  # noqa: B902 - a callback must never raise
            self._callback_error('timer', err)

    def _realtime_step(self, now_ns: int, on_arrival: bool) -> None:
        """
        Step in real time on the freshest valid inputs when a new Imu sample is in.

        On arrival (an input was accepted): step as soon as every direction carries the
        stamp of the newest Imu sample, the plant's complete set; no wait for a timer tick.
        On the timer: step on what is there if the set has not completed within half a
        period (a direction sample lost or rejected: the earlier one stands in), skip the
        tick if no Imu is new, and hold when an input is stale.
        """
        if not self._any_input:
            return                          # WAITING: nothing received yet
        gate = self.gate
        imu = gate.latest(_IMU)
        new_imu = imu is not None and imu[0] != self._last_imu_ns
        if on_arrival:
            if not new_imu or now_ns - imu[0] > gate.timeout_ns:
                return                      # nothing new, or a late sample: the timer decides
            for i in range(self.nu):
                sample = gate.latest(i)
                if sample is None or sample[0] != imu[0]:
                    return                  # the set is not complete yet
            selection = gate.select(imu[0])
            if not selection.ok:
                return                      # an input is stale: the timer holds
        else:
            selection = gate.select(now_ns)
            stepped, self._steps_at_tick = (self.steps_done != self._steps_at_tick,
                                            self.steps_done)
            if selection.ok and not new_imu:
                if not stepped:
                    self.skipped_ticks += 1     # a whole tick without a new Imu sample
                return
            if selection.ok and now_ns - imu[0] < self.steps.dt_ns // 2:
                return                      # just arrived: its set may still complete
        if selection.ok:
            self._last_imu_ns = ref_ns = imu[0]
        else:
            ref_ns = now_ns
        dt0 = self.steps.dt
        if self._last_ref_ns is None:
            dt = dt0
        else:
            # Bounded, and quantised to dt0/100 (the internal model caches expm per dt).
            raw = min(max((ref_ns - self._last_ref_ns) / 1e9, 0.0),
                      gate.limits.timeout + dt0)
            dt = round(raw / dt0 * 100.0) * dt0 / 100.0
        self._last_ref_ns = ref_ns
        self._run_step(self.k + 1, selection, dt, ref_ns)

    # --------------------------------------------------------------------------- step
    def _run_step(self, k: int, selection: Selection, dt: float, now_ns: int) -> None:
        """Run one step (or the safe hold) on the inputs of time now_ns; publish its outputs."""
        delta = self.state.delta
        state = self.state
        attitude = None
        if self.estimator and selection.ok:
            q, rate = self.gate.latest(_ATT), self.gate.latest(_IMU)
            attitude = estimator_attitude(q[1], q[0], rate[1], rate[0])
            if not self._estimate_used and state.last_rate is not None:
                # safe holds came before the first estimate: it still initialises the
                # attitude (no previous rate: no complementary filter on X(0))
                state = state.replace(last_rate=None)
        command, state, info, reason = safe_step(self.regulator, state, selection,
                                                 self.nu, dt, self.feedforward, attitude)
        if attitude is not None and not reason:
            self._estimate_used = True
        self.state = state
        self.k = k
        self.steps_done += 1
        self.last_info = info
        self._last_step_wall = time.monotonic()
        if self.steps_done == 1:
            self.get_logger().info(f'regulator: first step k = {k} (t = {now_ns} ns) with a '
                                   'fresh internal model')
        if reason:
            self.holds += 1
            self.hold_counts[reason] = self.hold_counts.get(reason, 0) + 1
            if reason in ('stale', 'no_data'):
                self.stale += 1
            detail = selection.detail if reason in ('stale', 'no_data') else {
                'law_nonfinite': 'the law gave NaN or Inf', 'step_error': 'the law raised'
            }.get(reason, reason)
            if self.run_state != SAFE_HOLD or self.hold_reason != reason:
                self.get_logger().warning(
                    f'regulator: SAFE_HOLD at step {k} ({reason}: {detail}); publishing the '
                    'zero command', throttle_duration_sec=LOG_THROTTLE_S)
            self.run_state, self.hold_reason, self.hold_detail = SAFE_HOLD, reason, detail
        else:
            if self.run_state == SAFE_HOLD:
                self.get_logger().info(f'regulator: ACTIVE again at step {k} after a safe '
                                       f'hold ({self.hold_reason})',
                                       throttle_duration_sec=LOG_THROTTLE_S)
            self.run_state, self.hold_reason, self.hold_detail = ACTIVE, '', ''
            if selection.fallback:
                self.fallback_steps += 1
        if info.saturated:
            self.saturated += 1
        # safe_step's command is finite and within command_limit (its contract, tested).
        self.last_command = command
        c = command.tolist()
        sec, nanosec = cdr.split_stamp(now_ns)
        payload = self._cached_command = self._cmd_writer.encode(sec, nanosec, c)
        self._pub_cmd.publish(payload)
        if self._pub_delta is not None:
            if self._delta_writer.n != delta.size:
                self._delta_writer = cdr.ArrayWriter('delta', delta.size)
            self._pub_delta.publish(self._delta_writer.encode_bytes(
                delta.astype('<f8', copy=False).tobytes()))
        rate_err = (math.hypot(*info.rate_error.tolist()) if info.rate_error is not None
                    else float('nan'))
        self._pub_metrics.publish(self._metrics_writer.encode(
            (float(info.cost), rate_err, math.hypot(*c))))
        if self._next_diag_ns is None or now_ns >= self._next_diag_ns:
            self._next_diag_ns = now_ns + self._diag_period_ns
            self.publish_diagnostics(ns_to_stamp(now_ns))

    # ------------------------------------------------------------------------- errors
    def _log_rejection(self) -> None:
        self.get_logger().warning(
            f'regulator: input rejected: {self.gate.last_rejection} '
            f'({self.gate.rejected} rejected so far)', throttle_duration_sec=LOG_THROTTLE_S)

    def _callback_error(self, where: str, err: BaseException) -> None:
        self.callback_errors += 1
        self.last_error = f'{where}: {type(err).__name__}: {err}'
        self.get_logger().error(f'regulator: {self.last_error} ({self.callback_errors} '
                                'callback errors so far)', throttle_duration_sec=LOG_THROTTLE_S)

    # ---------------------------------------------------------------------- diagnostics
    def _counters(self) -> dict[str, int]:
        return {'steps': self.steps_done, 'rejected': self.gate.rejected,
                'saturated': self.saturated, 'fallback': self.fallback_steps,
                'holds': self.holds, 'errors': self.callback_errors}

    def _on_diag_timer(self) -> None:
        """Publish diagnostics by wall time when the loop is stalled (no step for a period)."""
        try:
            now, period = time.monotonic(), self._diag_period_ns / 1e9
            if now - self._last_step_wall >= period and \
                    now - self._last_diag_wall >= 0.9 * period:
                # Lockstep: stamped on the step grid (the loop's time), not the wall clock.
                self.publish_diagnostics(ns_to_stamp(self.steps.ns(max(self.k, 0)))
                                         if self.timing == LOCKSTEP else None)
        except Exception as err:  # noqa: B902 - a callback must never raise
            self._callback_error('diagnostics', err)

    def publish_diagnostics(self, stamp: Optional[TimeMsg] = None) -> None:
        """Publish the assumptions, inputs, actuators and loop statuses on /diagnostics."""
        name = self.get_fully_qualified_name()
        arr = DiagnosticArray()
        arr.header.stamp = stamp if stamp is not None else self.get_clock().now().to_msg()
        now = self._counters()
        last = self._diag_snapshot
        since = {key: now[key] - last[key] for key in now}
        self._diag_snapshot = now
        self._last_diag_wall = time.monotonic()
        arr.status = [self._assumptions_status(name), self._inputs_status(name, since),
                      self._actuator_status(name, since), self._loop_status(name, since)]
        self._pub_diag.publish(cdr.encode_diagnostic_array(arr))

    def _assumptions_status(self, name: str) -> DiagnosticStatus:
        ok = self.assumption3.ok
        return DiagnosticStatus(
            level=DiagnosticStatus.OK if ok else DiagnosticStatus.WARN,
            name=f'{name}: assumptions', hardware_id='lie_regulator_ros',
            message='Assumptions 1 and 3 hold' if ok else self.assumption3.message,
            values=[KeyValue(key='assumption1', value=self.assumption1.message),
                    KeyValue(key='assumption3', value=self.assumption3.message)])

    def _inputs_status(self, name: str, since: dict[str, int]) -> DiagnosticStatus:
        gate = self.gate
        counts = {r: c for r, c in gate.counts.items() if c}
        if self.run_state == SAFE_HOLD and self.hold_reason in ('stale', 'no_data'):
            level, message = DiagnosticStatus.ERROR, f'{self.hold_reason}: {self.hold_detail}'
        elif since['rejected'] or since['fallback']:
            level = DiagnosticStatus.WARN
            message = (f'{since["rejected"]} inputs rejected and {since["fallback"]} steps on '
                       f'an earlier sample in the last period; last: {gate.last_rejection}')
        elif self.run_state == WAITING:
            level, message = DiagnosticStatus.WARN, 'waiting for the first input'
        else:
            level, message = DiagnosticStatus.OK, 'all inputs valid and fresh'
        values = [KeyValue(key='rejected', value=str(gate.rejected))]
        values += [KeyValue(key=f'rejected_{reason}', value=str(gate.counts.get(reason, 0)))
                   for reason in REASONS]
        values += [KeyValue(key='rejected_by_reason', value=str(counts)),
                   KeyValue(key='duplicates', value=str(gate.duplicates)),
                   KeyValue(key='fallback_steps', value=str(self.fallback_steps)),
                   KeyValue(key='last_rejection', value=gate.last_rejection),
                   KeyValue(key='input_timeout', value=f'{gate.limits.timeout:g}')]
        if self.k >= 0 or self.timing != LOCKSTEP:
            now_ns = (self.steps.ns(self.k) if self.timing == LOCKSTEP
                      else self.get_clock().now().nanoseconds)
            for key, spec in gate.specs.items():
                sample = gate.latest(key)
                age = 'none' if sample is None else f'{(now_ns - sample[0]) / 1e9:.6g}'
                values.append(KeyValue(key=f'age_{spec.label.replace(" ", "_")}', value=age))
        return DiagnosticStatus(level=level, name=f'{name}: inputs',
                                hardware_id='lie_regulator_ros', message=message,
                                values=values)

    def _actuator_status(self, name: str, since: dict[str, int]) -> DiagnosticStatus:
        limit = self.regulator.config.command_limit
        what = 'torque_limit' if self.mode == 'backstepping' else 'rate_limit'
        if since['saturated']:
            level = DiagnosticStatus.WARN
            message = (f'command saturated in {since["saturated"]} of {since["steps"]} steps '
                       f'of the last period ({what} {limit.tolist()})')
        else:
            level = DiagnosticStatus.OK
            message = 'no saturation' if limit is not None else f'no limit ({what} empty)'
        values = [KeyValue(key='saturated_steps', value=str(self.saturated)),
                  KeyValue(key=what, value='none' if limit is None else str(limit.tolist())),
                  KeyValue(key='anti_windup',
                           value=str(self.regulator.config.anti_windup).lower())]
        if self.last_command is not None:
            values.append(KeyValue(key='command',
                                   value=str([round(float(c), 9) for c in self.last_command])))
        if self.regulator.config.disturbance_estimate:
            values.append(KeyValue(key='disturbance_estimate', value=str(
                [round(float(c), 9) for c in self.state.disturbance])))
        return DiagnosticStatus(level=level, name=f'{name}: actuators',
                                hardware_id='lie_regulator_ros', message=message,
                                values=values)

    def _loop_status(self, name: str, since: dict[str, int]) -> DiagnosticStatus:
        info = self.last_info
        if self.run_state == SAFE_HOLD:
            level = DiagnosticStatus.ERROR
            message = f'SAFE_HOLD ({self.hold_reason}: {self.hold_detail})'
        elif self.run_state == WAITING:
            level, message = DiagnosticStatus.WARN, 'WAITING for the first input'
        elif since['errors'] or since['rejected'] or since['holds']:
            level = DiagnosticStatus.WARN
            message = (f'ACTIVE; last period: {since["holds"]} safe holds, '
                       f'{since["rejected"]} inputs rejected, {since["errors"]} callback '
                       f'errors' + (f'; last error: {self.last_error}' if self.last_error
                                    else ''))
        else:
            level, message = DiagnosticStatus.OK, 'ACTIVE: regulating'
        values = [KeyValue(key='state', value=self.run_state),
                  KeyValue(key='hold_reason', value=self.hold_reason),
                  KeyValue(key='mode', value=self.mode),
                  KeyValue(key='feedforward', value=str(self.feedforward).lower()),
                  KeyValue(key='timing', value=self.timing),
                  KeyValue(key='steps', value=str(self.steps_done)),
                  KeyValue(key='holds', value=str(self.holds)),
                  KeyValue(key='holds_by_reason', value=str(
                      {r: c for r, c in self.hold_counts.items() if c})),
                  KeyValue(key='rejected', value=str(self.rejected)),
                  KeyValue(key='stale', value=str(self.stale)),
                  KeyValue(key='deadline_steps', value=str(self.deadline_steps)),
                  KeyValue(key='resyncs', value=str(self.resyncs)),
                  KeyValue(key='callback_errors', value=str(self.callback_errors))]
        if info is not None:
            values.append(KeyValue(key='cost', value=f'{info.cost:.6g}'))
            if info.rate_error is not None:
                values.append(KeyValue(key='rate_error_norm',
                                       value=f'{float(np.linalg.norm(info.rate_error)):.6g}'))
        if self.last_command is not None:
            values.append(KeyValue(key='command_norm',
                                   value=f'{float(np.linalg.norm(self.last_command)):.6g}'))
        if self.timing != LOCKSTEP:
            values.append(KeyValue(key='missed_periods', value=str(self.ticker.missed)))
            values.append(KeyValue(key='skipped_ticks', value=str(self.skipped_ticks)))
        return DiagnosticStatus(level=level, name=f'{name}: loop',
                                hardware_id='lie_regulator_ros', message=message,
                                values=values)


def main(args: Optional[Sequence[str]] = None) -> int:
    """Run ``regulator_node`` (``--help`` for usage; exit 0 on SIGINT, 2 on a bad parameter)."""
    return run_node('regulator_node', 'Internal-model attitude regulator of lie_regulator_ros '
                    '(Proposition 3 torque or Proposition 2 body rate); subscribes to the '
                    'body measurements and the Imu only.', 'regulator',
                    lambda context: RegulatorNode(context=context), args)


if __name__ == '__main__':
    import sys
    sys.exit(main())
