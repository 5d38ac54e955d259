"""
``plant_node``: the rigid body (or kinematic) plant in place of the vehicle's hardware.

Subscribes to ``reference/direction_<i>`` (X_d y°_i from the exosystem) and the command
(``command/torque`` for the rigid body, ``command/body_rate`` for the kinematic plant).
Publishes, stamped with the sample time t_k: ``measurements/direction_<i>`` (y_i = R^T X_d
y°_i, seeded noise; not with ``publish_directions: false``), ``imu`` (the raw gyro, REP 145
without orientation; with ``estimator: true`` the estimator's output as MAVROS
``imu/data``: orientation R exp(eps) and the bias-corrected rate, the raw gyro then on
``imu/data_raw``), ``ground_truth/attitude`` and ``ground_truth/pose`` (R, for evaluation
and RViz2/Foxglove) and, in lockstep, ``/clock`` (the plant owns time).  Topics, frames and
covariances: docs/nodes.md.

The sensor errors are the seeded processes of :class:`~lie_regulator_ros.sim.sensors.
SensorErrors` applied by the simulator's kernel (``sim.kernels.plant_sense``); the plant
is :class:`~lie_regulator_ros.sim.components.SampledPlant` (with ``disturbance_torque``):
a lockstep run sends the sampled simulator's numbers.  Lockstep step k: publish /clock
t_k; when every reference direction of t_k is in, measure and publish; on the command of
t_k advance by dt and publish /clock t_{k+1} (start once the endpoints are matched; a
steady-clock watchdog re-publishes a step without progress; ``wait_for_nodes`` also waits
for named nodes, e.g. a recorder, :mod:`.graph_wait`).  Real time: a timer at
``imu_rate_multiple`` ticks per period integrates with the latest command, or zero after
``command_timeout`` without one.  Messages go out serialised and come in raw (:mod:`.cdr`);
a malformed input is counted in ``malformed`` and dropped.
"""

import math
import time
from typing import Optional, Sequence

from geometry_msgs.msg import (PoseStamped, QuaternionStamped, TwistStamped, Vector3Stamped,
                               WrenchStamped)
import numpy as np
from rclpy.clock import Clock as RclClock, ClockType
from rclpy.task import Future
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu

from .. import config, lie
from ..lie.so3 import matrix_to_quaternion
from ..sim.components import PlantState, SampledPlant
from ..sim.plant_timing import CommandTimeout, StartDelay
from ..sim.sensors import SensorErrors
from . import cdr
from .graph_wait import peer_topics, WaitForNodes
from .loop_node import LoopNode
from .messages import BODY_FRAME, direction_topic, WORLD_FRAME
from .process import run_node
from .qos import command_qos, lockstep_qos, sensor_qos
from .timing import LOCKSTEP, RealtimeTicker, Throttle

#: Plant model -> (command topic, message type, reader of its vector).
COMMAND_TOPICS = {'rigid_body': ('command/torque', WrenchStamped, cdr.READ_TORQUE),
                  'kinematic': ('command/body_rate', TwistStamped, cdr.READ_BODY_RATE)}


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
        # Compile (or load from the disk cache) the plant kernels before the first period.
        warm = self.plant.warm_up(values['control_period'])
        self.get_logger().info(f'plant: step kernels ready in {warm:.3f} s')
        self.model = cfg.model
        self.state: PlantState = self.plant.initial_state()
        self.rng = np.random.default_rng(cfg.noise_seed)
        self.sensors = SensorErrors(cfg, self.steps.dt)
        self.estimator = cfg.estimator
        self.imu_per_period = cfg.imu_rate_multiple
        self.publish_directions = values['publish_directions']
        self.nu = config.build_directions(values).shape[0]
        self.k = 0
        duration = values['duration']
        self.last_step = int(round(duration / self.steps.dt)) if duration > 0 else None
        self.started = False
        self.finished = False
        # Done when the plant finishes: executors can spin on it (demo, bench).
        self.finished_future = Future()
        self.measured = False      # measurements of step k published
        # real time: the held command or zero (sim.plant_timing)
        self.hold = CommandTimeout(int(round(values['command_timeout'] * 1e9)),
                                   self.group.tangent_dim)
        self._dirs: dict[int, list] = {}
        # Outgoing messages: serialised per step into these templates (see .cdr).
        self._meas_writer = cdr.vector3_writer(BODY_FRAME)
        self._imu_writer = cdr.imu_rate_writer(BODY_FRAME, cfg.rate_noise_std ** 2)
        self._estimate_writer = cdr.imu_estimate_writer(
            BODY_FRAME, cfg.estimator_attitude_noise ** 2, cfg.rate_noise_std ** 2)
        self._truth_writer = cdr.quaternion_writer(WORLD_FRAME)
        self._pose_writer = cdr.pose_writer(WORLD_FRAME)
        self._clock_writer = cdr.ClockWriter()
        self._payloads: list[bytes] = []        # measurements, Imu, ground truth of step k
        self.stale = 0
        self.malformed = 0
        self.watchdog_republished = 0
        self._latest_dirs: dict[int, np.ndarray] = {}

        qos = sensor_qos(self.timing)
        self._pub_meas = [self.create_publisher(Vector3Stamped,
                                                direction_topic('measurements', i), qos)
                          for i in range(self.nu)] if self.publish_directions else []
        self._pub_imu = self.create_publisher(Imu, 'imu', qos)
        self._pub_raw = (self.create_publisher(Imu, 'imu/data_raw', qos) if self.estimator
                         else None)
        self._pub_truth = self.create_publisher(QuaternionStamped, 'ground_truth/attitude', qos)
        self._pub_pose = self.create_publisher(PoseStamped, 'ground_truth/pose', qos)
        self._pubs_out = self._pub_meas + [self._pub_imu, self._pub_truth, self._pub_pose] + (
            [self._pub_raw] if self._pub_raw is not None else [])
        self._subs_dirs = [
            self.create_subscription(Vector3Stamped, direction_topic('reference', i),
                                     lambda data, i=i: self._on_direction(i, data), qos,
                                     raw=True)
            for i in range(self.nu)]
        topic, msg_type, self._read_command = COMMAND_TOPICS[self.model]
        self._sub_cmd = self.create_subscription(msg_type, topic, self._on_command,
                                                 command_qos(self.timing), raw=True)
        if self.timing == LOCKSTEP:
            self._pub_clock = self.create_publisher(Clock, '/clock', lockstep_qos())
            self.watchdog_period = values['watchdog_period']
            self._start = StartDelay(values['start_delay'])
            self.waiting = WaitForNodes(values['wait_for_nodes'], values['wait_for_nodes_timeout'])
            self._wait_log = Throttle(5.0)
            self._wait_log()                   # first report after 5 s of waiting
            self._last_progress = time.monotonic()
            self._steady = RclClock(clock_type=ClockType.STEADY_TIME)
            self._watchdog = self.create_timer(min(0.05, self.watchdog_period / 2.0),
                                               self._on_watchdog, clock=self._steady)
        else:
            # the IMU's rate: imu_rate_multiple ticks per control period
            self._sub_k = 0
            self.ticker = RealtimeTicker(self.steps.dt_ns // self.imu_per_period)
            self._timer = self.create_timer(self.steps.dt / self.imu_per_period, self._on_timer)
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
        for pub in self._pubs_out + [self._pub_clock]:
            need = len(self.get_subscriptions_info_by_topic(pub.topic_name))
            if pub in self._pub_meas or pub is self._pub_imu or pub is self._pub_clock:
                # the loop's own topics need a peer; ground truth and the raw gyro only
                # the subscribers the graph shows
                need = max(need, 1)
            if pub.get_subscription_count() < need:
                missing.append(pub.topic_name)
        return missing + self.waiting.missing(self._loop_topics, lambda topic: [
            (e.node_namespace, e.node_name) for e in self.get_subscriptions_info_by_topic(topic)])

    def _loop_topics(self) -> set[str]:
        """Return the plant's topics and those of the nodes publishing what it takes."""
        peers = {(e.node_name, e.node_namespace) for s in self._subs_dirs + [self._sub_cmd]
                 for e in self.get_publishers_info_by_topic(s.topic_name)}
        return {pub.topic_name for pub in self.publishers} | peer_topics(peers, lambda n, ns: [
            topic for topic, _ in self.get_publisher_names_and_types_by_node(n, ns)])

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
        self._pub_clock.publish(self._clock_writer.encode(*cdr.split_stamp(self.steps.ns(self.k))))

    def _on_watchdog(self) -> None:
        if self.finished:
            return
        if not self.started:
            if not self.autostart:
                return
            missing, now = self.unmatched_endpoints(), time.monotonic()
            if self.waiting.deadline is None and self.waiting.names:
                self.get_logger().info(f'plant: {self.waiting.describe()}')
            if self.waiting.expired(now, missing):
                self.get_logger().warning(f'plant: {self.waiting.describe()}')
                missing = self.unmatched_endpoints()
            if missing and self._wait_log():
                self.get_logger().info(f'plant: waiting for peers on {", ".join(missing)}')
            if self._start.ready(not missing, now):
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

    def _read(self, reader: cdr.StampedReader, data: bytes) -> Optional[tuple]:
        """Return (stamp_ns, frame_id, values) of a raw input, or None if malformed."""
        try:
            return reader(data)
        except cdr.CdrError as err:
            self.malformed += 1
            self.get_logger().error(f'plant: input dropped ({self.malformed} so far): {err}',
                                    throttle_duration_sec=2.0)
            return None

    def _on_direction(self, i: int, data: bytes) -> None:
        sample = self._read(cdr.READ_VECTOR3, data)
        if sample is None:
            return
        stamp_ns, _, v = sample
        if self.timing != LOCKSTEP:
            self._latest_dirs[i] = list(v)
            return
        k = self.steps.step_of_ns(stamp_ns)
        if k != self.k or self.measured or not self.started:
            self.stale += 1
            return
        self._dirs[i] = list(v)
        if len(self._dirs) == self.nu:
            self._measure_and_publish(self.steps.ns(self.k),
                                      [self._dirs[j] for j in range(self.nu)])

    def _on_command(self, data: bytes) -> None:
        sample = self._read(self._read_command, data)
        if sample is None:
            return
        stamp_ns, _, command = sample
        finite = math.isfinite(sum(command))
        if self.timing != LOCKSTEP:
            if finite:
                # Timed by its arrival on the plant's clock: a wrong stamp cannot keep a
                # command alive (or kill it).
                self.hold.receive(command, self.get_clock().now().nanoseconds)
            return
        k = self.steps.step_of_ns(stamp_ns)
        if k != self.k or not self.measured or self.finished:
            self.stale += 1
            return
        if not finite:
            self.stale += 1
            self.get_logger().error(f'plant: non-finite command at step {k}; waiting')
            return
        if self.last_step is not None and self.k >= self.last_step:
            self._finish(f' ({self.steps.time_of(self.k)} s)')
            return
        self.state = self.plant.advance(self.state, command, self.steps.dt)
        self.k += 1
        self.measured = False
        self._dirs = {}
        self._progress()
        self._publish_clock()

    def _finish(self, detail: str) -> None:
        self.finished = True
        self.get_logger().info(f'plant: finished after {self.k} steps{detail}')
        self.finished_future.set_result(self.k)

    # ---------------------------------------------------------------------- measurement
    def _imu_payloads(self, sec: int, nanosec: int, rate: list, control_instant: bool) -> list:
        """
        Return the Imu payloads of one IMU sample: imu (and imu/data_raw, estimator).

        rate: the body rate with the white gyro noise; control_instant: see
        :meth:`.SensorErrors.imu`; without bias or estimator the rate goes out as it is.
        """
        if not (self.sensors.active or self.estimator):
            return [self._imu_writer.encode(sec, nanosec, rate)]
        imu_rate, q, raw = self.sensors.imu(self.state.X, rate, control_instant)
        if not self.estimator:
            return [self._imu_writer.encode(sec, nanosec, imu_rate)]
        return [self._estimate_writer.encode(sec, nanosec, q + imu_rate),
                self._imu_writer.encode(sec, nanosec, raw)]

    def _measure_and_publish(self, stamp_ns: int, inertial: list) -> None:
        y, rate = self.plant.measure_lists(self.state, inertial, self.rng)
        sec, nanosec = cdr.split_stamp(stamp_ns)
        encode = self._meas_writer.encode
        payloads = [encode(sec, nanosec, v) for v in y] if self.publish_directions else []
        # real time: one IMU sample per tick
        imu = self._imu_payloads(sec, nanosec, rate, self.timing == LOCKSTEP)
        q = matrix_to_quaternion(self.state.X)
        payloads += [imu[0], self._truth_writer.encode(sec, nanosec, q),
                     self._pose_writer.encode(sec, nanosec, q)] + imu[1:]
        self._payloads = payloads
        self.measured = True
        self._progress()
        self._republish_measurements()

    def _republish_measurements(self) -> None:
        for pub, payload in zip(self._pubs_out, self._payloads):
            pub.publish(payload)

    # ------------------------------------------------------------------------ real time
    def applied_command(self, now_ns: int) -> np.ndarray:
        """Return the command to apply at now_ns: the held one, or zero once it is stale."""
        command, change = self.hold.applied(now_ns)
        if change == 'timed_out':
            self.get_logger().warning(
                f'plant: no command for more than {self.hold.timeout_ns / 1e9:g} s '
                '(command_timeout); applying zero until a fresh command comes')
        elif change == 'fresh':
            self.get_logger().info('plant: fresh command again; applying it')
        return command

    @property
    def timed_out_periods(self) -> int:
        """Return the real-time periods that applied zero for want of a fresh command."""
        return self.hold.timed_out_periods

    def _on_timer(self) -> None:
        now = self.get_clock().now()
        K = self.imu_per_period
        j = self.ticker.due(now.nanoseconds, self._sub_k)
        while self._sub_k < j:
            command = self.applied_command(now.nanoseconds)
            self.state = self.plant.advance(self.state, command, self.steps.dt / K)
            self._sub_k += 1
        self.k = self._sub_k // K
        if self.last_step is not None and self.k >= self.last_step:
            if not self.finished:
                self._timer.cancel()
                self._finish('')
            return
        if self._sub_k % K:
            # an IMU sample between two control instants: the Imu only
            rate = self.plant.measure_rate(self.state, self.rng).tolist()
            for pub, payload in zip([self._pub_imu, self._pub_raw], self._imu_payloads(
                    *cdr.split_stamp(now.nanoseconds), rate, False)):
                pub.publish(payload)
            return
        if len(self._latest_dirs) == self.nu:
            self._measure_and_publish(
                now.nanoseconds, [self._latest_dirs[j] for j in range(self.nu)])

    def destroy_node(self) -> None:
        """Log the run statistics, then destroy the node."""
        if getattr(self, 'plant', None) is not None:
            extra = (f', {self.ticker.missed} missed periods, {self.timed_out_periods} '
                     'periods with a timed-out command' if self.timing != LOCKSTEP
                     else f', {self.watchdog_republished} watchdog re-publications')
            self.get_logger().info(f'plant: {self.k} steps{extra}')
        super().destroy_node()


def main(args: Optional[Sequence[str]] = None) -> int:
    """Run ``plant_node`` (``--help``; exit 0 at its duration or on SIGINT, 2: bad parameter)."""
    return run_node('plant_node', 'Rigid-body / kinematic plant of the lie_regulator_ros loop: '
                    'measures the reference directions in the body frame, integrates the '
                    'command and (lockstep) publishes /clock.', 'plant',
                    lambda context: PlantNode(context=context), args)


if __name__ == '__main__':
    import sys
    sys.exit(main())
