"""
``plant_node``: the rigid body (or kinematic) plant in place of the vehicle's hardware.

Subscribes to ``reference/direction_<i>`` (inertial directions X_d y°_i from the exosystem)
and to the command: ``command/torque`` (geometry_msgs/WrenchStamped, torque part) for the
rigid body, ``command/body_rate`` (geometry_msgs/TwistStamped, angular part) for the
kinematic plant.  Publishes, stamped with the sample time t_k:

* ``measurements/direction_<i>`` (Vector3Stamped, frame ``base_link``): y_i = R^T X_d y°_i,
  with optional seeded Gaussian noise;
* ``imu`` (sensor_msgs/Imu, ``base_link``): angular_velocity = Omega; no orientation and no
  linear acceleration (``orientation_covariance[0] = -1`` and
  ``linear_acceleration_covariance[0] = -1``, REP 145);
* ``ground_truth/attitude`` (QuaternionStamped, ``world``): R, for evaluation only;
* ``/clock`` (rosgraph_msgs/Clock, lockstep only): the plant owns time.

Lockstep step k: publish /clock t_k; when every reference direction stamped t_k is in,
measure and publish; on the command stamped t_k advance by dt
(:meth:`~lie_regulator_ros.sim.components.SampledPlant.advance`) and publish /clock t_{k+1}.
Start waits until the endpoints are matched; a steady-clock watchdog re-publishes the
current step after watchdog_period s without progress.  Real-time: a timer at
control_period integrates with the latest command held.
"""

import math
import time
from typing import Optional, Sequence

from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import QuaternionStamped
from geometry_msgs.msg import TwistStamped
from geometry_msgs.msg import Vector3Stamped
from geometry_msgs.msg import WrenchStamped
import numpy as np
from rclpy.clock import Clock as RclClock
from rclpy.clock import ClockType
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu

from .. import config
from .. import lie
from ..sim.components import PlantState, SampledPlant
from .common import BODY_FRAME
from .common import command_qos
from .common import direction_topic
from .common import lockstep_qos
from .common import LOCKSTEP
from .common import LoopNode
from .common import matrix_to_quaternion
from .common import RealtimeTicker
from .common import run_node
from .common import sensor_qos
from .common import set_vector3
from .common import stamped
from .common import Throttle
from .common import WORLD_FRAME
from .common import write_stamp

#: Plant model -> (command topic, message type).
COMMAND_TOPICS = {'rigid_body': ('command/torque', WrenchStamped),
                  'kinematic': ('command/body_rate', TwistStamped)}


class PlantNode(LoopNode):
    """
    The plant node (see the module docstring for topics and timing).

    autostart=False (in-process use, e.g. the demo) waits for :meth:`start` instead of
    starting by itself once the endpoints are matched.
    """

    SECTION = 'plant'

    def __init__(self, node_name: Optional[str] = None, *, autostart: bool = True,
                 **kwargs) -> None:
        """Create the plant node; keyword arguments as for rclpy.node.Node."""
        self.autostart = autostart
        super().__init__(node_name, **kwargs)

    def setup(self) -> None:
        """Build the plant from the parameters and wire the topics and timers."""
        values = self.values
        if values['model'] == 'auto':
            self.get_logger().info("plant.model 'auto': the plant node does not see "
                                   'regulator.mode; assuming rigid_body (torque input)')
        cfg = config.build_plant(values, 'backstepping')
        self.group = lie.get_group(values['group'])
        self.plant = SampledPlant(cfg, self.group)
        self.model = cfg.model
        self.state: PlantState = self.plant.initial_state()
        self.rng = np.random.default_rng(cfg.noise_seed)
        self.nu = config.build_directions(values).shape[0]
        self.k = 0
        duration = values['duration']
        self.last_step = int(round(duration / self.steps.dt)) if duration > 0 else None
        self.started = False
        self.finished = False
        self.measured = False      # measurements of step k published
        self.command: np.ndarray = np.zeros(self.group.tangent_dim)
        self._dirs: dict[int, list] = {}
        # Outgoing messages, built once; one shared stamp (see common.stamped).
        self._stamp = TimeMsg()
        self._msgs_meas = [stamped(Vector3Stamped, BODY_FRAME, self._stamp)
                           for _ in range(self.nu)]
        imu = self._msg_imu = stamped(Imu, BODY_FRAME, self._stamp)
        imu.orientation_covariance[0] = -1.0
        imu.linear_acceleration_covariance[0] = -1.0
        var = cfg.rate_noise_std ** 2
        imu.angular_velocity_covariance[0] = var
        imu.angular_velocity_covariance[4] = var
        imu.angular_velocity_covariance[8] = var
        self._msg_truth = stamped(QuaternionStamped, WORLD_FRAME, self._stamp)
        self._msg_clock = Clock()
        self.stale = 0
        self.watchdog_republished = 0
        self._latest_dirs: dict[int, np.ndarray] = {}

        qos = sensor_qos(self.timing)
        self._pub_meas = [self.create_publisher(Vector3Stamped,
                                                direction_topic('measurements', i), qos)
                          for i in range(self.nu)]
        self._pub_imu = self.create_publisher(Imu, 'imu', qos)
        self._pub_truth = self.create_publisher(QuaternionStamped, 'ground_truth/attitude', qos)
        self._subs_dirs = [
            self.create_subscription(Vector3Stamped, direction_topic('reference', i),
                                     lambda msg, i=i: self._on_direction(i, msg), qos)
            for i in range(self.nu)]
        topic, msg_type = COMMAND_TOPICS[self.model]
        self._sub_cmd = self.create_subscription(msg_type, topic, self._on_command,
                                                 command_qos(self.timing))
        if self.timing == LOCKSTEP:
            self._pub_clock = self.create_publisher(Clock, '/clock', lockstep_qos())
            self.watchdog_period = values['watchdog_period']
            self.start_delay = values['start_delay']
            self._matched_since: Optional[float] = None
            self._wait_log = Throttle(5.0)
            self._wait_log()                   # first report after 5 s of waiting
            self._last_progress = time.monotonic()
            self._steady = RclClock(clock_type=ClockType.STEADY_TIME)
            self._watchdog = self.create_timer(min(0.05, self.watchdog_period / 2.0),
                                               self._on_watchdog, clock=self._steady)
        else:
            self.ticker = RealtimeTicker(self.steps.dt_ns)
            self._timer = self.create_timer(self.steps.dt, self._on_timer)
        self.get_logger().info(
            f'plant: {self.model}, {self.nu} directions, timing {self.timing}, '
            f'dt {self.steps.dt} s, duration '
            + (f'{duration} s' if self.last_step is not None else 'unlimited'))

    # ------------------------------------------------------------------------- lockstep
    def endpoints_matched(self) -> bool:
        """Return True if the plant's endpoints are matched (lockstep start condition)."""
        return not self.unmatched_endpoints()

    def unmatched_endpoints(self) -> list[str]:
        """
        Return the topics whose peers are not matched yet (lockstep start condition).

        Every topic needs at least one peer (the exosystem's directions, the regulator's
        command and subscriptions, /clock), and every subscription that the ROS graph shows
        on a published topic (e.g. a recorder) must be matched too.
        """
        missing = [s.topic_name for s in self._subs_dirs + [self._sub_cmd]
                   if s.get_publisher_count() == 0]
        for pub in self._pub_meas + [self._pub_imu, self._pub_clock, self._pub_truth]:
            need = len(self.get_subscriptions_info_by_topic(pub.topic_name))
            if pub is not self._pub_truth:     # ground truth is for evaluation only
                need = max(need, 1)
            if pub.get_subscription_count() < need:
                missing.append(pub.topic_name)
        return missing

    def start(self) -> None:
        """Start the lockstep loop: publish /clock of step 0."""
        if self.started:
            return
        self.started = True
        self.get_logger().info(f'plant: starting lockstep at t = {self.steps.ns(0) / 1e9} s')
        self._progress()
        self._publish_clock()

    def _progress(self) -> None:
        self._last_progress = time.monotonic()

    def _publish_clock(self) -> None:
        msg = self._msg_clock
        write_stamp(msg.clock, self.steps.ns(self.k))
        self._pub_clock.publish(msg)

    def _on_watchdog(self) -> None:
        if self.finished:
            return
        if not self.started:
            if not self.autostart:
                return
            missing = self.unmatched_endpoints()
            if missing:
                self._matched_since = None
                if self._wait_log():
                    self.get_logger().info(f'plant: waiting for peers on {", ".join(missing)}')
            elif self._matched_since is None:
                self._matched_since = time.monotonic()
            elif time.monotonic() - self._matched_since >= self.start_delay:
                self.start()
            return
        if time.monotonic() - self._last_progress < self.watchdog_period:
            return
        self.watchdog_republished += 1
        if self.watchdog_republished <= 3 or self.watchdog_republished % 100 == 0:
            self.get_logger().warning(
                f'plant: no progress at step {self.k} for {self.watchdog_period} s; '
                f're-publishing ({"measurements" if self.measured else "/clock"}, '
                f'{self.watchdog_republished} times so far)')
        self._progress()
        if self.measured:
            self._republish_measurements()
        else:
            self._publish_clock()

    def _on_direction(self, i: int, msg: Vector3Stamped) -> None:
        v = msg.vector
        if self.timing != LOCKSTEP:
            self._latest_dirs[i] = [v.x, v.y, v.z]
            return
        k = self.steps.step_of(msg.header.stamp)
        if k != self.k or self.measured or not self.started:
            self.stale += 1
            return
        self._dirs[i] = [v.x, v.y, v.z]
        if len(self._dirs) == self.nu:
            self._measure_and_publish(self.steps.ns(self.k),
                                      [self._dirs[j] for j in range(self.nu)])

    def _on_command(self, msg) -> None:
        command = self._command_vector(msg)
        finite = math.isfinite(sum(command))
        if self.timing != LOCKSTEP:
            if finite:
                self.command = np.array(command)
            return
        k = self.steps.step_of(msg.header.stamp)
        if k != self.k or not self.measured or self.finished:
            self.stale += 1
            return
        if not finite:
            self.stale += 1
            self.get_logger().error(f'plant: non-finite command at step {k}; waiting')
            return
        self.command = np.array(command)
        if self.last_step is not None and self.k >= self.last_step:
            self.finished = True
            self.get_logger().info(f'plant: finished after {self.k} steps '
                                   f'({self.steps.time_of(self.k)} s)')
            return
        self.state = self.plant.advance(self.state, command, self.steps.dt)
        self.k += 1
        self.measured = False
        self._dirs = {}
        self._progress()
        self._publish_clock()

    def _command_vector(self, msg) -> list:
        v = msg.wrench.torque if self.model == 'rigid_body' else msg.twist.angular
        return [v.x, v.y, v.z]

    # ---------------------------------------------------------------------- measurement
    def _measure_and_publish(self, stamp_ns: int, inertial: list) -> None:
        y, rate = self.plant.measure_lists(self.state, inertial, self.rng)
        write_stamp(self._stamp, stamp_ns)
        for msg, v in zip(self._msgs_meas, y):
            set_vector3(msg.vector, v)
        set_vector3(self._msg_imu.angular_velocity, rate)
        q = self._msg_truth.quaternion
        q.x, q.y, q.z, q.w = matrix_to_quaternion(self.state.X)
        self.measured = True
        self._progress()
        self._republish_measurements()

    def _republish_measurements(self) -> None:
        for pub, msg in zip(self._pub_meas, self._msgs_meas):
            pub.publish(msg)
        self._pub_imu.publish(self._msg_imu)
        self._pub_truth.publish(self._msg_truth)

    # ------------------------------------------------------------------------ real time
    def _on_timer(self) -> None:
        now = self.get_clock().now()
        k = self.ticker.due(now.nanoseconds, self.k)
        while self.k < k:
            self.state = self.plant.advance(self.state, self.command, self.steps.dt)
            self.k += 1
        if self.last_step is not None and self.k >= self.last_step:
            if not self.finished:
                self.finished = True
                self._timer.cancel()
                self.get_logger().info(f'plant: finished after {self.k} steps')
            return
        if len(self._latest_dirs) == self.nu:
            self._measure_and_publish(
                now.nanoseconds, [self._latest_dirs[j] for j in range(self.nu)])

    def destroy_node(self) -> None:
        """Log the run statistics, then destroy the node."""
        if getattr(self, 'plant', None) is not None:
            extra = (f', {self.ticker.missed} missed periods' if self.timing != LOCKSTEP
                     else f', {self.watchdog_republished} watchdog re-publications')
            self.get_logger().info(f'plant: {self.k} steps{extra}')
        super().destroy_node()


def main(args: Optional[Sequence[str]] = None) -> int:
    """Run ``plant_node`` (``--help`` for usage; exit 0 on SIGINT, 2 on a bad parameter)."""
    return run_node('plant_node', 'Rigid-body / kinematic plant of the lie_regulator_ros loop: '
                    'measures the reference directions in the body frame, integrates the '
                    'command and (lockstep) publishes /clock.', 'plant',
                    lambda context: PlantNode(context=context), args)


if __name__ == '__main__':
    import sys
    sys.exit(main())
