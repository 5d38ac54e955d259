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
from ..control.input_checks import InputGate
from ..control.input_checks import InputSpec
from ..control.input_checks import QUATERNION
from ..control.input_checks import RATE
from ..control.input_checks import VECTOR
from ..control.regulator import ACCELERATION_KEY
from ..control.regulator import ATTITUDE_KEY
from ..control.regulator import RATE_KEY
from ..control.regulator import SampledRegulator
from ..control.regulator import VELOCITY_KEY
from ..control.regulator import RegulatorState
from ..control.regulator_loop import RegulatorLoop
from ..control.supervision import LoopSupervisor
from ..control.supervision import statuses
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
        # The logic without ROS (control.regulator_loop): gate, sequencing, safe step,
        # supervision; this node translates messages and publishes what it hands out.
        self.loop = RegulatorLoop(
            SampledRegulator(cfg), InputGate(specs, limits), self.steps,
            lockstep=self.timing == LOCKSTEP, directions=self.nu, feedforward=self.feedforward,
            estimator=self.estimator, initial_attitude=config.vehicle_initial_pose(values),
            outputs=self)
        self.regulator = self.loop.regulator
        # Compile (or load from the disk cache) the step kernels before the first period.
        warm = self.regulator.warm_up(values['control_period'])
        self.get_logger().info(f'regulator: step kernels ready in {warm:.3f} s '
                               f'({self.regulator.backend})')
        self._cached_command = None
        self._next_diag_ns: Optional[int] = None     # ROS time of the next diagnostics
        self._diag_period_ns = int(values['diagnostics_period'] * 1e9)
        self._last_diag_wall = time.monotonic()
        self._last_step_wall = time.monotonic()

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
        self.loop.reset()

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
        return self.gate.rejected + self.supervisor.callback_errors

    @property
    def skipped_ticks(self) -> int:
        """Return the real-time watchdog ticks that found no new Imu sample and no step."""
        return self.loop.trigger.skipped_ticks

    gate = property(lambda self: self.loop.gate, doc='The input gate (control.input_checks).')
    supervisor = property(lambda self: self.loop.supervisor,
                          doc='The safe-hold state machine and counters (control.supervision).')
    sequencer = property(lambda self: self.loop.sequencer,
                         doc='The lockstep sequencer (control.sequencing).')
    trigger = property(lambda self: self.loop.trigger,
                       doc='The real-time trigger (control.sequencing).')

    @property
    def state(self) -> RegulatorState:
        """Return the regulator's state after the last step."""
        return self.loop.state

    @property
    def k(self) -> int:
        """Return the last step decided (-1: none yet)."""
        return self.loop.k

    # ---------------------------------------------------------------------- parameters
    def _apply_parameters(self, changes: dict[str, Any]) -> None:
        """Rebuild the regulator with new gains or limits, keeping its state (or refuse)."""
        values = {**self.values, **changes}
        cfg = config.build_regulator(values)
        limits = config.build_input_limits(values)
        self.values = values
        self.regulator = self.loop.regulator = SampledRegulator(cfg)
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
            self.supervisor.received += 1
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
            now_ns = None if self.timing == LOCKSTEP else self.get_clock().now().nanoseconds
            self.loop.sample(key, stamp_ns, frame_id, value, now_ns, reject)
        except Exception as err:  # noqa: B902 - a callback must never raise
            self._callback_error(f'input {key}', err)

    def _on_deadline_check(self) -> None:
        """Periodic check: the pending step's deadline is over -> decide it."""
        try:
            self.loop.deadline_check(self.values['lockstep_deadline'])
        except Exception as err:  # noqa: B902 - a callback must never raise
            self._callback_error('deadline', err)

    def on_deadline(self) -> None:
        """Lockstep deadline: decide the pending step with the inputs at hand."""
        try:
            self.loop.deadline()
        except Exception as err:  # noqa: B902 - a callback must never raise
            self._callback_error('deadline', err)

    def on_timer(self) -> None:
        """Real-time tick: cover a sample set that did not complete, or hold (never raises)."""
        try:
            now_ns = self.get_clock().now().nanoseconds
            self._tick = self.ticker.due(now_ns, self._tick)
            self._realtime_step(now_ns, on_arrival=False)
        except Exception as err:  # noqa: B902 - a callback must never raise
            self._callback_error('timer', err)

    def _realtime_step(self, now_ns: int, on_arrival: bool) -> None:
        """Step in real time when control.sequencing.RealtimeTrigger says a step is due."""
        self.loop.realtime_step(now_ns, on_arrival)

    # ------------------------------------------------------------------ loop outputs
    def step(self, k: int, command: np.ndarray, info: Any, delta: np.ndarray,
             now_ns: int) -> None:
        """Publish step k's command, internal model and metrics (and the diagnostics)."""
        self._last_step_wall = time.monotonic()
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

    def republish(self) -> None:
        """Send the cached command again (the plant repeated its step)."""
        self._pub_cmd.publish(self._cached_command)

    def rejected_input(self) -> None:
        """Log the gate's last rejection (throttled)."""
        self._log_rejection()

    def log(self, severity: str, text: str) -> None:
        """Log a line of the loop (throttled; one call site per severity, as rclpy needs)."""
        logger = self.get_logger()
        if severity == 'error':
            logger.error(text, throttle_duration_sec=LOG_THROTTLE_S)
        elif severity == 'warning':
            logger.warning(text, throttle_duration_sec=LOG_THROTTLE_S)
        else:
            logger.info(text, throttle_duration_sec=LOG_THROTTLE_S)

    # ------------------------------------------------------------------------- errors
    def _log_rejection(self) -> None:
        self.get_logger().warning(
            f'regulator: input rejected: {self.gate.last_rejection} '
            f'({self.gate.rejected} rejected so far)', throttle_duration_sec=LOG_THROTTLE_S)

    def _callback_error(self, where: str, err: BaseException) -> None:
        self.loop.error(where, err)

    # ---------------------------------------------------------------------- diagnostics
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
        arr = DiagnosticArray()
        arr.header.stamp = stamp if stamp is not None else self.get_clock().now().to_msg()
        self._last_diag_wall = time.monotonic()
        lockstep = self.timing == LOCKSTEP
        if lockstep:
            ages_at = self.steps.ns(self.k) if self.k >= 0 else None
        else:
            ages_at = self.get_clock().now().nanoseconds
        cfg = self.regulator.config
        parts = statuses(
            self.get_fully_qualified_name(), self.supervisor, self.gate,
            self.supervisor.period_counts(self.gate.rejected), assumption1=self.assumption1,
            assumption3=self.assumption3, regulator=cfg, mode=self.mode,
            feedforward=self.feedforward, timing=self.timing, ages_at=ages_at,
            disturbance=self.state.disturbance if cfg.disturbance_estimate else None,
            missed=None if lockstep else self.ticker.missed,
            skipped_ticks=None if lockstep else self.trigger.skipped_ticks)
        arr.status = [DiagnosticStatus(level=bytes([p.level]), name=p.name,
                                       hardware_id='lie_regulator_ros', message=p.message,
                                       values=[KeyValue(key=k, value=v) for k, v in p.values])
                      for p in parts]
        self._pub_diag.publish(cdr.encode_diagnostic_array(arr))


def _supervised(name: str) -> property:
    return property(lambda self: getattr(self.supervisor, name),
                    doc=f'The run\'s {name} (:class:`~..control.supervision.LoopSupervisor`).')


# The state and counters of the run, read as node attributes (tests, tools, the demo).
for _name in (*LoopSupervisor.COUNTERS, 'hold_counts', 'run_state', 'hold_reason',
              'hold_detail', 'last_error', 'last_info', 'last_command'):
    setattr(RegulatorNode, _name, _supervised(_name))


def main(args: Optional[Sequence[str]] = None) -> int:
    """Run ``regulator_node`` (``--help`` for usage; exit 0 on SIGINT, 2 on a bad parameter)."""
    return run_node('regulator_node', 'Internal-model attitude regulator of lie_regulator_ros '
                    '(Proposition 3 torque or Proposition 2 body rate); subscribes to the '
                    'body measurements and the Imu only.', 'regulator',
                    lambda context: RegulatorNode(context=context), args)


if __name__ == '__main__':
    import sys
    sys.exit(main())
