"""
``regulator_node``: the internal-model regulator (Proposition 3 torque or Proposition 2 rate).

Subscribes only to what a vehicle measures: ``measurements/direction_<i>``
(geometry_msgs/Vector3Stamped, body frame) and ``imu`` (sensor_msgs/Imu: the rate, and with
``attitude_source: estimator`` its orientation per REP 145, or the estimator's attitude on
``attitude`` (QuaternionStamped) or ``odom`` (Odometry)); with ``feedforward: true`` (a
baseline) also ``reference/velocity`` and ``reference/acceleration``.  Publishes, stamped
with the measurement time t_k, ``command/torque`` (WrenchStamped; backstepping) or
``command/body_rate`` (TwistStamped; kinematic), ``regulator/internal_model`` (delta(t_k)),
``regulator/metrics`` ([cost, |Omega~|, |command|], layout METRICS_LABEL) and
``/diagnostics`` every diagnostics_period s (assumptions, inputs, actuators, loop).

The logic is ROS-free (:class:`~lie_regulator_ros.control.regulator_loop.RegulatorLoop`;
rules in docs/safety.md, topics and timing in docs/nodes.md).  This node reads the raw
messages (:mod:`.cdr`; a malformed payload is a rejected input), hands the samples to the
loop, publishes what it hands out, and never lets a callback raise.
"""

import math
import time
from typing import Any, Optional, Sequence

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import QuaternionStamped, TwistStamped, Vector3Stamped, WrenchStamped
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.clock import Clock as RclClock, ClockType
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64MultiArray

from .. import config
from ..control.assumptions import check_assumption1, check_assumption3
from ..control.input_checks import InputGate
from ..control.regulator import ACCELERATION_KEY, ATTITUDE_KEY, RATE_KEY, SampledRegulator
from ..control.regulator import VELOCITY_KEY
from ..control.regulator_loop import imu_samples, input_specs, RegulatorLoop, startup_summary
from ..control.supervision import LoopSupervisor
from . import cdr
from .loop_node import LoopNode
from .messages import direction_topic, WORLD_FRAME
from .parameters import NodeConfigError, runtime_parameter_check
from .process import run_node
from .qos import command_qos, monitor_qos, sensor_qos
from .timing import LOCKSTEP, ns_to_stamp, RealtimeTicker, stamp_to_ns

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


#: Real time: watchdog ticks per input_timeout, and the longest watchdog period (s).
WATCHDOG_RATE = 5
WATCHDOG_MAX_S = 0.01
#: Deadline checks per lockstep_deadline (control.sequencing.LockstepSequencer).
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
        self.estimator = values['attitude_source'] == 'estimator'
        self.attitude_topic_type = values['attitude_topic_type']
        specs = input_specs(values, cfg.measurements.y_ref, WORLD_FRAME)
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
            topics[VELOCITY_KEY] = (Vector3Stamped, 'reference/velocity', cdr.READ_VECTOR3)
            topics[ACCELERATION_KEY] = (Vector3Stamped, 'reference/acceleration',
                                        cdr.READ_VECTOR3)
        self._subs = [self.create_subscription(
            msg_type, topic, lambda data, key=key, read=read: self.on_raw(key, data, read),
            qos, raw=True) for key, (msg_type, topic, read) in topics.items()]
        topic, self._command_type = COMMAND_TOPICS[mode]
        self._pub_cmd = self.create_publisher(self._command_type, topic, command_qos(self.timing))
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
            # executor's timer thread every step.
            self._deadline = self.create_timer(
                values['lockstep_deadline'] / DEADLINE_CHECKS, self._on_deadline_check,
                clock=steady)
        else:
            # Steps run on the arrival of a complete sample set; the timer is the watchdog
            # (stale inputs, sets that never complete): at most every control period, and
            # no faster than WATCHDOG_RATE per input_timeout (each tick wakes the process).
            self._steps_at_tick = 0
            self._timer = self.create_timer(self._set_watchdog(limits.timeout), self.on_timer)
        self.get_logger().info(startup_summary(values, cfg, self.timing, self.steps.dt,
                                               limits.timeout))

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
        """Take an Imu sample as a message object, as :meth:`on_raw` does (never raises)."""
        if not (self.estimator and self.attitude_topic_type == 'imu'):
            self._on_message(_IMU, msg, msg.angular_velocity)
            return
        o, w = msg.orientation, msg.angular_velocity
        for sample in imu_samples(stamp_to_ns(msg.header.stamp), msg.header.frame_id,
                                  [w.x, w.y, w.z], [o.x, o.y, o.z, o.w],
                                  msg.orientation_covariance[0] != -1.0, self.loop.lockstep):
            self.on_sample(*sample)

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
            self.supervisor.received += 1     # no stamp to sequence it by: counted, logged
            for bad in [key] + ([_ATT] if read is cdr.READ_IMU_ESTIMATE else []):
                self.gate.reject(bad, 'malformed', str(err))
            self._log_rejection()
            return
        if read is cdr.READ_IMU_ESTIMATE:
            # one Imu: the rate (at 5..7), the attitude (0..3) if covariance[0] != -1
            for sample in imu_samples(stamp_ns, frame_id, value[5:8], value[0:4],
                                      value[4] != -1.0, self.loop.lockstep):
                self.on_sample(*sample)
        elif read is cdr.READ_ODOMETRY and self.gate.specs[_IMU].frame not in ('', *child):
            # rejected in sequence (lockstep: its step need not wait for the deadline)
            self.on_sample(_ATT, stamp_ns, frame_id, None, reject=(
                'wrong_frame', f'child_frame_id {child[0]!r}, expected '
                f'{self.gate.specs[_IMU].frame!r}'))
        else:
            self.on_sample(key, stamp_ns, frame_id, value[0:4] if key == _ATT else value)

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
        parts = self.loop.statuses(self.get_fully_qualified_name(), self.assumption1,
                                   self.assumption3, self.mode, self.timing, ages_at,
                                   None if lockstep else self.ticker.missed)
        arr.status = [DiagnosticStatus(level=bytes([p.level]), name=p.name,
                                       hardware_id='lie_regulator_ros', message=p.message,
                                       values=[KeyValue(key=k, value=v) for k, v in p.values])
                      for p in parts]
        self._pub_diag.publish(cdr.encode_diagnostic_array(arr))


def _delegated(part: str, name: str) -> property:
    """Return a read-only node attribute that is `name` of the node's `part`."""
    return property(lambda self: getattr(getattr(self, part), name), doc=f'{part}.{name}')


# The loop's parts and state (gate, supervisor, sequencer, trigger, state, k: the last step
# decided) and the run's state and counters, read as node attributes (tests, tools, demo).
for _name in ('gate', 'supervisor', 'sequencer', 'trigger', 'state', 'k'):
    setattr(RegulatorNode, _name, _delegated('loop', _name))
for _name in (*LoopSupervisor.COUNTERS, 'hold_counts', 'run_state', 'hold_reason',
              'hold_detail', 'last_error', 'last_info', 'last_command'):
    setattr(RegulatorNode, _name, _delegated('supervisor', _name))


def main(args: Optional[Sequence[str]] = None) -> int:
    """Run ``regulator_node`` (``--help`` for usage; exit 0 on SIGINT, 2 on a bad parameter)."""
    return run_node('regulator_node', 'Internal-model attitude regulator of lie_regulator_ros '
                    '(Proposition 3 torque or Proposition 2 body rate); subscribes to the '
                    'body measurements and the Imu only.', 'regulator',
                    lambda context: RegulatorNode(context=context), args)


if __name__ == '__main__':
    import sys
    sys.exit(main())
