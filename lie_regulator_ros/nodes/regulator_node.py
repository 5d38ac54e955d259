"""
``regulator_node``: the internal-model regulator (Proposition 3 torque or Proposition 2 rate).

Subscribes only to what a vehicle measures: ``measurements/direction_<i>``
(geometry_msgs/Vector3Stamped, body frame) and ``imu`` (sensor_msgs/Imu, angular rate only).
With ``feedforward: true`` (a baseline, off by default) it also subscribes to
``reference/velocity`` and ``reference/acceleration`` and uses the known reference velocity
instead of its internal model.  Publishes, stamped with the measurement time t_k:

* ``command/torque`` (geometry_msgs/WrenchStamped, torque part; mode backstepping) or
  ``command/body_rate`` (geometry_msgs/TwistStamped, angular part; mode kinematic);
* ``regulator/internal_model`` (std_msgs/Float64MultiArray): delta(t_k), the internal model
  state used at this step (not published in feedforward mode);
* ``regulator/metrics`` (std_msgs/Float64MultiArray, layout label METRICS_LABEL):
  [cost (1/2) sum w_i |e_i|^2, |Omega~| (NaN in kinematic mode), |command|];
* ``/diagnostics`` (diagnostic_msgs/DiagnosticArray) every diagnostics_period s of ROS
  time: the Assumption 1/3 checks (Assumption 3 failing is a WARN) and the loop status.

Lockstep: when the complete measurement set stamped t_k (all directions and the Imu) is in,
:meth:`~lie_regulator_ros.control.regulator.SampledRegulator.step` runs once with dt =
control_period; a repeated set re-publishes the cached command.  Real-time: a timer at
control_period steps on the latest measurements with dt from the Imu stamps.
A failing step is counted and logged (throttled); callbacks never raise.
"""

from typing import Any, Optional, Sequence

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
from geometry_msgs.msg import TwistStamped
from geometry_msgs.msg import Vector3Stamped
from geometry_msgs.msg import WrenchStamped
import numpy as np
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64MultiArray
from std_msgs.msg import MultiArrayDimension

from .. import config
from ..control.assumptions import check_assumption1
from ..control.assumptions import check_assumption3
from ..control.regulator import SampledRegulator
from .common import BODY_FRAME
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
from .common import set_vector3
from .common import stamp_to_ns
from .common import Throttle
from .common import vector3

METRICS_LABEL = 'cost,rate_error_norm,command_norm'
#: Lockstep: incomplete measurement sets kept at most (older ones are dropped).
MAX_PENDING_STEPS = 100
#: Regulator mode -> (command topic, message type).
COMMAND_TOPICS = {'backstepping': ('command/torque', WrenchStamped),
                  'kinematic': ('command/body_rate', TwistStamped)}
_IMU = 'imu'
_VEL = 'velocity'
_ACC = 'acceleration'


class RegulatorNode(LoopNode):
    """The regulator node (see the module docstring for topics and timing)."""

    SECTION = 'regulator'
    SIM_TIME = True

    def setup(self) -> None:
        """Build the regulator from the parameters, check the assumptions, wire the topics."""
        values = self.values
        mode = values['mode']
        if mode not in COMMAND_TOPICS:
            raise NodeConfigError(
                f"regulator.mode: the regulator node runs 'backstepping' or 'kinematic' on "
                f"SO3, got '{mode}' (the general law runs in the simulator)")
        cfg = config.build_regulator(values)
        self.mode = mode
        self.feedforward = values['feedforward']
        self.regulator = SampledRegulator(cfg)
        self.state = self.regulator.initial_state(
            attitude=config.vehicle_initial_pose(values))
        self.nu = cfg.measurements.y_ring.shape[0]
        self.assumption1 = check_assumption1(cfg.group, cfg.measurements)
        self.assumption3 = check_assumption3(cfg.measurements, cfg.gains.k_p)
        if not self.assumption1.ok:
            raise NodeConfigError(f'/**.reference_directions: {self.assumption1.message}')
        if not self.assumption3.ok:
            self.get_logger().warning(self.assumption3.message)
        self.k = -1                       # last step computed
        self.last_stamp_ns: Optional[int] = None
        self.steps_done = 0
        self.rejected = 0
        self.stale = 0
        self.republished = 0
        self.last_error = ''
        self.last_info = None
        self.last_command: Optional[np.ndarray] = None
        self._pending: dict[int, dict[Any, np.ndarray]] = {}
        self._latest: dict[Any, tuple[int, np.ndarray]] = {}
        self._cached_command = None
        self._log_throttle = Throttle(2.0)
        self._diag_period_ns = int(values['diagnostics_period'] * 1e9)
        self._next_diag_ns: Optional[int] = None
        self._keys: list[Any] = list(range(self.nu)) + [_IMU]
        if self.feedforward:
            self._keys += [_VEL, _ACC]

        qos = sensor_qos(self.timing)
        self._subs = [
            self.create_subscription(Vector3Stamped, direction_topic('measurements', i),
                                     lambda msg, i=i: self._on_input(i, msg, msg.vector), qos)
            for i in range(self.nu)]
        self._subs.append(self.create_subscription(
            Imu, 'imu', lambda msg: self._on_input(_IMU, msg, msg.angular_velocity), qos))
        if self.feedforward:
            self._subs.append(self.create_subscription(
                Vector3Stamped, 'reference/velocity',
                lambda msg: self._on_input(_VEL, msg, msg.vector), qos))
            self._subs.append(self.create_subscription(
                Vector3Stamped, 'reference/acceleration',
                lambda msg: self._on_input(_ACC, msg, msg.vector), qos))
        topic, self._command_type = COMMAND_TOPICS[mode]
        self._pub_cmd = self.create_publisher(self._command_type, topic,
                                              command_qos(self.timing))
        self._pub_delta = (None if self.feedforward else self.create_publisher(
            Float64MultiArray, 'regulator/internal_model', monitor_qos()))
        self._pub_metrics = self.create_publisher(Float64MultiArray, 'regulator/metrics',
                                                  monitor_qos())
        self._pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', monitor_qos())
        self.add_on_set_parameters_callback(
            runtime_parameter_check(self.SECTION, self._apply_parameters))
        if self.timing != LOCKSTEP:
            self.ticker = RealtimeTicker(self.steps.dt_ns)
            self._timer = self.create_timer(self.steps.dt, self._on_timer)
        self.get_logger().info(
            f'regulator: mode {mode}, law {cfg.law}, internal model '
            f'{values["internal_model"]} ({cfg.internal_model.state_dim} states)'
            + (', FEEDFORWARD baseline' if self.feedforward else '')
            + f', timing {self.timing}, dt {self.steps.dt} s')

    # ---------------------------------------------------------------------- parameters
    def _apply_parameters(self, changes: dict[str, Any]) -> None:
        """Rebuild the regulator with new gains (raises ValueError to refuse)."""
        values = {**self.values, **changes}
        cfg = config.build_regulator(values)
        self.values = values
        self.regulator = SampledRegulator(cfg)
        self.assumption3 = check_assumption3(cfg.measurements, cfg.gains.k_p)
        self._diag_period_ns = int(values['diagnostics_period'] * 1e9)
        self.get_logger().info(f'regulator: parameters changed: {changes}')

    # ------------------------------------------------------------------------- inputs
    def _on_input(self, key: Any, msg: Any, vec: Any) -> None:
        try:
            value = vector3(vec)
            stamp_ns = stamp_to_ns(msg.header.stamp)
            if self.timing != LOCKSTEP:
                self._latest[key] = (stamp_ns, value)
                return
            k = self.steps.step_of(msg.header.stamp)
            if k is None or k < self.k:
                self.stale += 1
                return
            if k == self.k:
                # A repeated set (watchdog): re-publish the cached command once per set.
                if key == _IMU and self._cached_command is not None:
                    self.republished += 1
                    self._pub_cmd.publish(self._cached_command)
                return
            slot = self._pending.setdefault(k, {})
            slot[key] = value
            if len(self._pending) > MAX_PENDING_STEPS:      # incomplete sets: keep the newest
                del self._pending[min(self._pending)]
            if len(slot) == len(self._keys):
                for old in [j for j in self._pending if j <= k]:
                    del self._pending[old]
                self._step(k, slot, self.steps.dt)
        except Exception as err:  # noqa: B902 - a callback must never raise
            self._reject(f'input {key}: {err}')

    def _reject(self, reason: str) -> None:
        self.rejected += 1
        self.last_error = reason
        if self._log_throttle():
            self.get_logger().error(f'regulator: {reason} ({self.rejected} rejected so far)')

    # --------------------------------------------------------------------------- step
    def _step(self, k: int, inputs: dict[Any, np.ndarray], dt: float,
              stamp=None) -> None:
        """Run one regulator step on a complete input set and publish the outputs."""
        y = np.stack([inputs[i] for i in range(self.nu)])
        rate = inputs[_IMU]
        delta = self.state.delta
        try:
            if self.feedforward:
                command, state, info = self.regulator.step_feedforward(
                    self.state, y, rate, dt, inputs[_VEL], inputs[_ACC])
            else:
                command, state, info = self.regulator.step(self.state, y, rate, dt)
            if not np.all(np.isfinite(command)):
                raise FloatingPointError(f'non-finite command {command.tolist()}')
        except Exception as err:  # noqa: B902 - a callback must never raise
            self._reject(f'step {k}: {err}')
            return
        self.state = state
        self.k = k
        self.steps_done += 1
        self.last_info = info
        self.last_command = command
        stamp = stamp if stamp is not None else self.steps.stamp(k)
        msg = self._command_type()
        msg.header.stamp = stamp
        msg.header.frame_id = BODY_FRAME
        set_vector3(msg.wrench.torque if self.mode == 'backstepping' else msg.twist.angular,
                    command)
        self._cached_command = msg
        self._pub_cmd.publish(msg)
        if self._pub_delta is not None:
            dmsg = Float64MultiArray()
            dmsg.layout.dim = [MultiArrayDimension(label='delta', size=delta.size,
                                                   stride=delta.size)]
            dmsg.data = delta.tolist()
            self._pub_delta.publish(dmsg)
        rate_err = (float(np.linalg.norm(info.rate_error)) if info.rate_error is not None
                    else float('nan'))
        mmsg = Float64MultiArray()
        mmsg.layout.dim = [MultiArrayDimension(label=METRICS_LABEL, size=3, stride=3)]
        mmsg.data = [info.cost, rate_err, float(np.linalg.norm(command))]
        self._pub_metrics.publish(mmsg)
        now_ns = stamp_to_ns(stamp)
        if self._next_diag_ns is None or now_ns >= self._next_diag_ns:
            self._next_diag_ns = now_ns + self._diag_period_ns
            self.publish_diagnostics(stamp)

    def _on_timer(self) -> None:
        try:
            self.ticker.due(self.get_clock().now().nanoseconds, max(self.k, 0))
            imu = self._latest.get(_IMU)
            if imu is None or (self.last_stamp_ns is not None and imu[0] <= self.last_stamp_ns) \
                    or any(key not in self._latest for key in self._keys):
                self.stale += 1        # no new measurement this period: hold the command
                return
            stamp_ns = imu[0]
            dt = (self.steps.dt if self.last_stamp_ns is None
                  else (stamp_ns - self.last_stamp_ns) / 1e9)
            self.last_stamp_ns = stamp_ns
            inputs = {key: self._latest[key][1] for key in self._keys}
            self._step(self.k + 1, inputs, dt, stamp=ns_to_stamp(stamp_ns))
        except Exception as err:  # noqa: B902 - a callback must never raise
            self._reject(f'timer: {err}')

    # ---------------------------------------------------------------------- diagnostics
    def publish_diagnostics(self, stamp=None) -> None:
        """Publish the assumption checks and the loop status on /diagnostics."""
        name = self.get_fully_qualified_name()
        arr = DiagnosticArray()
        arr.header.stamp = stamp if stamp is not None else self.get_clock().now().to_msg()
        level = DiagnosticStatus.OK
        if not self.assumption3.ok:
            level = DiagnosticStatus.WARN
        assumptions = DiagnosticStatus(
            level=level, name=f'{name}: assumptions', hardware_id='lie_regulator_ros',
            message=(self.assumption3.message if not self.assumption3.ok
                     else 'Assumptions 1 and 3 hold'),
            values=[KeyValue(key='assumption1', value=self.assumption1.message),
                    KeyValue(key='assumption3', value=self.assumption3.message)])
        info = self.last_info
        loop_level = DiagnosticStatus.OK if self.rejected == 0 else DiagnosticStatus.WARN
        values = [KeyValue(key='mode', value=self.mode),
                  KeyValue(key='feedforward', value=str(self.feedforward).lower()),
                  KeyValue(key='timing', value=self.timing),
                  KeyValue(key='steps', value=str(self.steps_done)),
                  KeyValue(key='rejected', value=str(self.rejected)),
                  KeyValue(key='stale', value=str(self.stale))]
        if info is not None:
            values.append(KeyValue(key='cost', value=f'{info.cost:.6g}'))
            if info.rate_error is not None:
                values.append(KeyValue(key='rate_error_norm',
                                       value=f'{float(np.linalg.norm(info.rate_error)):.6g}'))
        if self.timing != LOCKSTEP:
            values.append(KeyValue(key='missed_periods', value=str(self.ticker.missed)))
        loop = DiagnosticStatus(
            level=loop_level, name=f'{name}: loop', hardware_id='lie_regulator_ros',
            message=('regulating' if self.rejected == 0
                     else f'{self.rejected} inputs rejected; last: {self.last_error}'),
            values=values)
        arr.status = [assumptions, loop]
        self._pub_diag.publish(arr)


def main(args: Optional[Sequence[str]] = None) -> int:
    """Run ``regulator_node`` (``--help`` for usage; exit 0 on SIGINT, 2 on a bad parameter)."""
    return run_node('regulator_node', 'Internal-model attitude regulator of lie_regulator_ros '
                    '(Proposition 3 torque or Proposition 2 body rate); subscribes to the '
                    'body measurements and the Imu only.', 'regulator',
                    lambda context: RegulatorNode(context=context), args)


if __name__ == '__main__':
    import sys
    sys.exit(main())
