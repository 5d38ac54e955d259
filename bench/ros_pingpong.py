"""
Bare rclpy ping-pong with the lockstep loop's messages: the floor that rclpy sets.

Three nodes (``exosystem``, ``plant``, ``regulator``) send per step exactly the messages of
the lockstep loop of ``lie_regulator_ros.nodes`` (paper backstepping scenario: nu = 2
reference directions, mode backstepping, internal model on), with the same types, topic
names, QoS and subscriptions, in the same order of causality, and do nothing else (no
computation; the messages are built once and only their stamps change):

1. plant: ``/clock`` t_k;
2. exosystem, on ``/clock``: ``reference/direction_<i>``, ``reference/velocity``,
   ``reference/acceleration``, ``reference/attitude``, ``reference/pose``;
3. plant, when all ``reference/direction_<i>`` of t_k are in: ``measurements/direction_<i>``,
   ``imu``, ``ground_truth/attitude``, ``ground_truth/pose``;
4. regulator, when all ``measurements/direction_<i>`` and ``imu`` of t_k are in:
   ``command/torque``, ``regulator/internal_model``, ``regulator/metrics``, and every
   ``diag_every`` steps (``diagnostics_period / control_period``) ``/diagnostics``;
5. plant, on the command of t_k: ``/clock`` t_{k+1}.

That is 2 nu + 9 publications per step (13 here, plus /diagnostics every 100 steps).  The
loop's nodes do not use ``use_sim_time`` in lockstep (no rclpy TimeSource subscription),
and neither do these.

Two floors: ``serialized=False`` sends rclpy message objects (a plain rclpy program: rclpy
converts each message to and from its C form), ``serialized=True`` publishes the same
messages pre-serialised (``Publisher.publish(bytes)``, stamps patched in the CDR bytes) and
takes them with raw subscriptions, as the package's nodes do: what rclpy and the rmw cost
with no message conversion at all.  ``test/bench/test_ros_bench.py`` checks the
publications per step (topic, type, QoS, count) and the subscriptions against the real
loop, for both.

In-process use: :func:`build_pingpong` and :class:`StepProbe` (bench/bench_ros_lockstep.py);
as separate processes (the three-process floor): ``python bench/ros_pingpong.py --role
plant|exosystem|regulator [--steps N]``; the plant prints ``pingpong: start <unix s>`` and
``pingpong: finished <N> steps <unix s>`` and exits, the others run until SIGINT/SIGTERM.
"""

import argparse
from dataclasses import dataclass
import signal
import struct
import sys
import threading
import time
from typing import Any, Callable, Iterable, Optional

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
from geometry_msgs.msg import PoseStamped
from geometry_msgs.msg import QuaternionStamped
from geometry_msgs.msg import Vector3Stamped
from geometry_msgs.msg import WrenchStamped
import rclpy
from rclpy.context import Context
from rclpy.executors import Executor
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.serialization import serialize_message
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64MultiArray
from std_msgs.msg import MultiArrayDimension

from lie_regulator_ros.nodes.process import make_executor as package_make_executor
from lie_regulator_ros.nodes.qos import command_qos      # the loop's own QoS profiles
from lie_regulator_ros.nodes.qos import lockstep_qos
from lie_regulator_ros.nodes.qos import sensor_qos
from lie_regulator_ros.nodes.timing import REALTIME

NS = 1_000_000_000
#: Executors tried by the benchmark (names as in the report).
EXECUTOR_KINDS = ('events', 'single', 'multi')
IGNORED_TOPICS = ('/rosout', '/parameter_events')


@dataclass(frozen=True)
class LoopShape:
    """What the floor must match: directions, internal-model size, diagnostics period."""

    nu: int = 2
    delta_size: int = 18
    diag_every: int = 100
    start_ns: int = NS
    dt_ns: int = 10_000_000

    def stamp(self, k: int) -> TimeMsg:
        """Return the stamp t_k = start + k dt of step k."""
        sec, nsec = divmod(self.start_ns + k * self.dt_ns, NS)
        return TimeMsg(sec=sec, nanosec=nsec)

    def stamp_tuple(self, k: int) -> tuple[int, int]:
        """Return the stamp t_k as (sec, nanosec)."""
        return divmod(self.start_ns + k * self.dt_ns, NS)


def make_executor(context: Context, kind: str) -> Executor:
    """Return an executor: 'events' or 'single' as the package makes them, or 'multi'."""
    if kind == 'multi':
        return MultiThreadedExecutor(context=context)
    if kind not in EXECUTOR_KINDS:
        raise ValueError(f'executor: must be one of {", ".join(EXECUTOR_KINDS)}, got {kind!r}')
    return package_make_executor(context, kind)


def _vector_msg(frame: str) -> Vector3Stamped:
    msg = Vector3Stamped()
    msg.header.frame_id = frame
    msg.vector.x, msg.vector.y, msg.vector.z = 0.1, 0.2, 0.3
    return msg


def _quaternion_msg(frame: str) -> QuaternionStamped:
    msg = QuaternionStamped()
    msg.header.frame_id = frame
    msg.quaternion.w = 1.0
    return msg


def _pose_msg(frame: str) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.pose.orientation.w = 1.0
    return msg


def _diagnostics(node_name: str) -> DiagnosticArray:
    """Return a /diagnostics message of the regulator's shape (4 statuses)."""
    arr = DiagnosticArray()
    for part, n_values in (('assumptions', 2), ('inputs', 20), ('actuators', 4),
                           ('loop', 15)):
        arr.status.append(DiagnosticStatus(
            level=DiagnosticStatus.OK, name=f'/{node_name}: {part}',
            hardware_id='lie_regulator_ros', message=f'{part}: ok',
            values=[KeyValue(key=f'key_{j}', value='0.000000') for j in range(n_values)]))
    return arr


_STAMP = struct.Struct('<iI')      # header.stamp (or Clock.clock) after the CDR header


class _Wire:
    """
    How a floor node sends and reads its messages: rclpy message objects or CDR bytes.

    ``out(msg)`` returns what is published (the object, or a serialised copy to patch);
    ``send(pub, out, stamp)`` publishes it stamped (sec, nanosec); ``stamp(msg)`` reads it.
    """

    def __init__(self, serialized: bool) -> None:
        """Choose message objects (False) or serialised messages (True)."""
        self.serialized = serialized

    def out(self, msg: Any) -> Any:
        """Return the outgoing form of `msg`."""
        return bytearray(serialize_message(msg)) if self.serialized else msg

    def send(self, pub: Any, out: Any, stamp: tuple[int, int]) -> None:
        """Publish `out` with this stamp."""
        if self.serialized:
            _STAMP.pack_into(out, 4, *stamp)
            pub.publish(bytes(out))
            return
        target = out.clock if isinstance(out, Clock) else out.header.stamp
        target.sec, target.nanosec = stamp
        pub.publish(out)

    def stamp(self, msg: Any) -> tuple[int, int]:
        """Return the (sec, nanosec) stamp of an incoming message."""
        if self.serialized:
            return _STAMP.unpack_from(msg, 4)
        stamp = msg.header.stamp
        return stamp.sec, stamp.nanosec


class PingExosystem(Node):
    """On /clock t_k publish the reference messages stamped t_k (no computation)."""

    def __init__(self, shape: LoopShape, *, context: Context, serialized: bool = False) -> None:
        """Create the publishers and the /clock subscriptions."""
        super().__init__('exosystem', context=context)
        self.wire = wire = _Wire(serialized)
        qos = lockstep_qos()
        self._pubs = [self.create_publisher(Vector3Stamped, f'reference/direction_{i}', qos)
                      for i in range(shape.nu)]
        self._pubs += [self.create_publisher(Vector3Stamped, 'reference/velocity', qos),
                       self.create_publisher(Vector3Stamped, 'reference/acceleration', qos),
                       self.create_publisher(QuaternionStamped, 'reference/attitude', qos),
                       self.create_publisher(PoseStamped, 'reference/pose', qos)]
        self._msgs = [wire.out(_vector_msg('world')) for _ in range(shape.nu + 2)]
        self._msgs += [wire.out(_quaternion_msg('world')), wire.out(_pose_msg('world'))]
        self.create_subscription(Clock, '/clock', self._on_clock, qos, raw=serialized)

    def _on_clock(self, msg: Any) -> None:
        wire = self.wire
        if wire.serialized:
            stamp = _STAMP.unpack_from(msg, 4)
        else:
            stamp = msg.clock.sec, msg.clock.nanosec
        for pub, out in zip(self._pubs, self._msgs):
            wire.send(pub, out, stamp)


class PingPlant(Node):
    """Own /clock; measure when all directions of t_k are in; step on the command."""

    def __init__(self, shape: LoopShape, *, context: Context, steps: int = 0,
                 serialized: bool = False) -> None:
        """Create the publishers and subscriptions; `steps` > 0 stops after that many."""
        super().__init__('plant', context=context)
        self.wire = wire = _Wire(serialized)
        self.shape = shape
        self.k = 0
        self.last_step = steps or None
        self.finished = False
        self.started = False
        #: Called with the new step index after each command (the benchmark's probe).
        self.on_step: Optional[Callable[[int], None]] = None
        self._stamp = shape.stamp_tuple(0)
        self._got = 0
        qos = lockstep_qos()
        self._pub_clock = self.create_publisher(Clock, '/clock', qos)
        self._pubs = [self.create_publisher(Vector3Stamped, f'measurements/direction_{i}', qos)
                      for i in range(shape.nu)]
        self._pubs += [self.create_publisher(Imu, 'imu', qos),
                       self.create_publisher(QuaternionStamped, 'ground_truth/attitude', qos),
                       self.create_publisher(PoseStamped, 'ground_truth/pose', qos)]
        imu = Imu()
        imu.header.frame_id = 'base_link'
        imu.orientation_covariance[0] = -1.0
        imu.linear_acceleration_covariance[0] = -1.0
        self._msgs = [wire.out(_vector_msg('base_link')) for _ in range(shape.nu)]
        self._msgs += [wire.out(imu), wire.out(_quaternion_msg('world')),
                       wire.out(_pose_msg('world'))]
        self._clock = wire.out(Clock())
        for i in range(shape.nu):
            self.create_subscription(Vector3Stamped, f'reference/direction_{i}',
                                     self._on_direction, qos, raw=serialized)
        self.create_subscription(WrenchStamped, 'command/torque', self._on_command, qos,
                                 raw=serialized)

    def start(self) -> None:
        """Publish /clock of step 0."""
        self.started = True
        self.wire.send(self._pub_clock, self._clock, self._stamp)

    def _on_direction(self, msg: Any) -> None:
        if self.wire.stamp(msg) != self._stamp:
            return
        self._got += 1
        if self._got == self.shape.nu:
            for pub, out in zip(self._pubs, self._msgs):
                self.wire.send(pub, out, self._stamp)

    def _on_command(self, msg: Any) -> None:
        if self.finished or self.wire.stamp(msg) != self._stamp:
            return
        if self.last_step is not None and self.k >= self.last_step:
            self.finished = True
            return
        self.k += 1
        self._got = 0
        self._stamp = self.shape.stamp_tuple(self.k)
        self.wire.send(self._pub_clock, self._clock, self._stamp)
        if self.on_step is not None:
            self.on_step(self.k)


class PingRegulator(Node):
    """When all measurements of t_k are in, publish the command and monitoring messages."""

    def __init__(self, shape: LoopShape, *, context: Context, serialized: bool = False) -> None:
        """Create the publishers and subscriptions."""
        super().__init__('regulator', context=context)
        self.wire = wire = _Wire(serialized)
        self.shape = shape
        self._stamp = shape.stamp_tuple(0)
        self._k = 0
        self._got = 0
        self._need = shape.nu + 1
        qos = lockstep_qos()
        for i in range(shape.nu):
            self.create_subscription(Vector3Stamped, f'measurements/direction_{i}',
                                     self._on_input, qos, raw=serialized)
        self.create_subscription(Imu, 'imu', self._on_input, qos, raw=serialized)
        self._pub_cmd = self.create_publisher(WrenchStamped, 'command/torque', qos)
        self._pub_delta = self.create_publisher(Float64MultiArray, 'regulator/internal_model',
                                                qos)
        self._pub_metrics = self.create_publisher(Float64MultiArray, 'regulator/metrics', qos)
        self._pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', qos)
        cmd = WrenchStamped()
        cmd.header.frame_id = 'base_link'
        self._cmd = wire.out(cmd)
        delta = Float64MultiArray()
        delta.layout.dim = [MultiArrayDimension(label='delta', size=shape.delta_size,
                                                stride=shape.delta_size)]
        delta.data = [0.0] * shape.delta_size
        metrics = Float64MultiArray()
        metrics.layout.dim = [MultiArrayDimension(
            label='cost,rate_error_norm,command_norm', size=3, stride=3)]
        metrics.data = [0.0, 0.0, 0.0]
        # Unstamped: published as they are (bytes when serialised).
        self._delta = bytes(wire.out(delta)) if serialized else delta
        self._metrics = bytes(wire.out(metrics)) if serialized else metrics
        self._diag = wire.out(_diagnostics(self.get_name()))

    def _on_input(self, msg: Any) -> None:
        if self.wire.stamp(msg) != self._stamp:
            return
        self._got += 1
        if self._got < self._need:
            return
        self.wire.send(self._pub_cmd, self._cmd, self._stamp)
        self._pub_delta.publish(self._delta)
        self._pub_metrics.publish(self._metrics)
        if self._k % self.shape.diag_every == 0:
            self.wire.send(self._pub_diag, self._diag, self._stamp)
        self._k += 1
        self._got = 0
        self._stamp = self.shape.stamp_tuple(self._k)


# ---------------------------------------------------------------------------- real time
class RealtimePingSource(Node):
    """
    Real-time floor of the exosystem or the plant: a timer at `period` publishing its set.

    role 'exosystem': reference/direction_<i>, velocity, acceleration, attitude; role
    'plant': measurements/direction_<i>, imu, ground_truth/attitude, subscribed to the
    reference directions and the command as the plant is.  Stamped with the node clock's
    now; the same types and real-time QoS as the loop; no computation; message objects or
    (`serialized`) CDR bytes and raw subscriptions.
    """

    def __init__(self, role: str, shape: LoopShape, period: float, *,
                 context: Context, serialized: bool = False) -> None:
        """Create the publishers, the subscriptions (plant) and the timer."""
        super().__init__(role, context=context)
        self.wire = wire = _Wire(serialized)
        qos = sensor_qos(REALTIME)
        if role == 'exosystem':
            topics = [f'reference/direction_{i}' for i in range(shape.nu)] + [
                'reference/velocity', 'reference/acceleration']
            self._pubs = [self.create_publisher(Vector3Stamped, t, qos) for t in topics]
            self._msgs = [wire.out(_vector_msg('world')) for _ in topics]
            self._pubs.append(self.create_publisher(QuaternionStamped, 'reference/attitude',
                                                    qos))
            self._msgs.append(wire.out(_quaternion_msg('world')))
            self._pubs.append(self.create_publisher(PoseStamped, 'reference/pose', qos))
            self._msgs.append(wire.out(_pose_msg('world')))
        else:
            self._pubs = [self.create_publisher(Vector3Stamped, f'measurements/direction_{i}',
                                                qos) for i in range(shape.nu)]
            self._msgs = [wire.out(_vector_msg('base_link')) for _ in range(shape.nu)]
            imu = Imu()
            imu.header.frame_id = 'base_link'
            self._pubs.append(self.create_publisher(Imu, 'imu', qos))
            self._msgs.append(wire.out(imu))
            self._pubs.append(self.create_publisher(QuaternionStamped, 'ground_truth/attitude',
                                                    qos))
            self._msgs.append(wire.out(_quaternion_msg('world')))
            self._pubs.append(self.create_publisher(PoseStamped, 'ground_truth/pose', qos))
            self._msgs.append(wire.out(_pose_msg('world')))
            for i in range(shape.nu):
                self.create_subscription(Vector3Stamped, f'reference/direction_{i}',
                                         lambda msg: None, qos, raw=serialized)
            self.create_subscription(WrenchStamped, 'command/torque', lambda msg: None,
                                     command_qos(REALTIME), raw=serialized)
        self.create_timer(period, self._on_timer)

    def _on_timer(self) -> None:
        stamp = divmod(self.get_clock().now().nanoseconds, NS)
        for pub, msg in zip(self._pubs, self._msgs):
            self.wire.send(pub, msg, stamp)


class RealtimePingRegulator(PingRegulator):
    """Real-time floor of the regulator: answer each complete set stamped like its Imu."""

    def __init__(self, shape: LoopShape, *, context: Context, serialized: bool = False) -> None:
        """Create the publishers (as the lockstep floor) and sensor-QoS subscriptions."""
        Node.__init__(self, 'regulator', context=context)
        self.wire = wire = _Wire(serialized)
        self.shape = shape
        self._k = 0
        self._need = shape.nu + 1
        self._seen: dict = {}
        qos = sensor_qos(REALTIME)
        for i in range(shape.nu):
            self.create_subscription(Vector3Stamped, f'measurements/direction_{i}',
                                     self._on_sample, qos, raw=serialized)
        self.create_subscription(Imu, 'imu', self._on_sample, qos, raw=serialized)
        self._pub_cmd = self.create_publisher(WrenchStamped, 'command/torque',
                                              command_qos(REALTIME))
        self._pub_delta = self.create_publisher(Float64MultiArray, 'regulator/internal_model',
                                                lockstep_qos())
        self._pub_metrics = self.create_publisher(Float64MultiArray, 'regulator/metrics',
                                                  lockstep_qos())
        self._pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', lockstep_qos())
        cmd = WrenchStamped()
        cmd.header.frame_id = 'base_link'
        self._cmd = wire.out(cmd)
        delta = Float64MultiArray()
        delta.data = [0.0] * shape.delta_size
        metrics = Float64MultiArray()
        metrics.data = [0.0, 0.0, 0.0]
        self._delta = bytes(wire.out(delta)) if serialized else delta
        self._metrics = bytes(wire.out(metrics)) if serialized else metrics
        self._diag = wire.out(_diagnostics(self.get_name()))

    def _on_sample(self, msg: Any) -> None:
        key = self.wire.stamp(msg)
        got = self._seen.get(key, 0) + 1
        if got < self._need:
            if len(self._seen) > 16:
                self._seen.clear()
            self._seen[key] = got
            return
        self._seen.pop(key, None)
        self.wire.send(self._pub_cmd, self._cmd, key)
        self._pub_delta.publish(self._delta)
        self._pub_metrics.publish(self._metrics)
        if self._k % self.shape.diag_every == 0:
            self.wire.send(self._pub_diag, self._diag, key)
        self._k += 1


def build_pingpong(context: Context, shape: LoopShape = LoopShape(), steps: int = 0,
                   serialized: bool = False
                   ) -> tuple[PingExosystem, PingPlant, PingRegulator]:
    """Return the three ping-pong nodes in `context` (not added to any executor)."""
    return (PingExosystem(shape, context=context, serialized=serialized),
            PingPlant(shape, context=context, steps=steps, serialized=serialized),
            PingRegulator(shape, context=context, serialized=serialized))


# ----------------------------------------------------------------------- measuring helpers
def publishers_matched(nodes: Iterable[Node]) -> bool:
    """Return True if every publisher of `nodes` is matched to every subscription in the graph."""
    for node in nodes:
        for pub in node.publishers:
            if pub.topic_name in IGNORED_TOPICS:
                continue
            if pub.get_subscription_count() < len(
                    node.get_subscriptions_info_by_topic(pub.topic_name)):
                return False
    return True


def subscriptions_matched(nodes: Iterable[Node]) -> bool:
    """Return True if every subscription of `nodes` (but /clock's TimeSource) has a publisher."""
    return all(sub.get_publisher_count() > 0 for node in nodes for sub in node.subscriptions
               if sub.topic_name not in IGNORED_TOPICS)


def wait_until(executor: Executor, done: Callable[[], bool], timeout: float) -> bool:
    """Spin `executor` until done() or `timeout` s (wall) pass; return done()."""
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline:
            return False
        executor.spin_once(timeout_sec=0.01)
    return True


class StepProbe:
    """
    Count the steps of a wall-time window after a warm-up; complete `future` at its end.

    Call it with the step index after each step (PingPlant.on_step, or a wrapper of the
    real plant's command callback).  ``rate`` = steps per second of the window, ``cpu_s``
    the CPU time of this process (all threads) over the window.
    """

    def __init__(self, warmup_s: float, window_s: float, future: Any) -> None:
        """Start the warm-up at the first step."""
        self.warmup_s, self.window_s, self.future = warmup_s, window_s, future
        self.t_first: Optional[float] = None
        self.t0 = self.t1 = self.cpu0 = self.cpu1 = 0.0
        self.k0 = self.k1 = 0
        self.done = False
        self._measuring = False

    def __call__(self, k: int) -> None:
        """Take step k."""
        if self.done:
            return
        now = time.perf_counter()
        if self.t_first is None:
            self.t_first = now
        elif not self._measuring:
            if now - self.t_first >= self.warmup_s:
                self._measuring = True
                self.t0, self.k0, self.cpu0 = now, k, time.process_time()
        elif now - self.t0 >= self.window_s:
            self.t1, self.k1, self.cpu1 = now, k, time.process_time()
            self.done = True
            self.future.set_result(True)

    @property
    def steps(self) -> int:
        """Return the steps of the window."""
        return self.k1 - self.k0

    @property
    def rate(self) -> float:
        """Return steps per second of the window."""
        return self.steps / (self.t1 - self.t0) if self.done else float('nan')

    @property
    def cpu_per_step_us(self) -> float:
        """Return the process CPU time per step of the window (microseconds)."""
        return 1e6 * (self.cpu1 - self.cpu0) / self.steps if self.done else float('nan')


def count_publications(nodes: Iterable[Node]) -> dict[str, int]:
    """
    Wrap every publisher of `nodes` to count its publications; return the live counters.

    Keys are '<node>:<topic>'; for the test that the floor sends what the loop sends.
    """
    counts: dict[str, int] = {}
    for node in nodes:
        for pub in node.publishers:
            if pub.topic_name in IGNORED_TOPICS:
                continue
            key = f'{node.get_name()}:{pub.topic_name}'
            counts[key] = 0

            def counted(msg: Any, _orig: Callable = pub.publish, _key: str = key) -> None:
                counts[_key] += 1
                _orig(msg)

            pub.publish = counted
    return counts


def graph_signature(nodes: Iterable[Node]) -> dict[str, list]:
    """Return {'<node>:pub|sub:<topic>': [type, reliability, durability, history, depth]}."""
    out: dict[str, list] = {}
    for node in nodes:
        for kind, endpoints in (('pub', node.publishers), ('sub', node.subscriptions)):
            for ep in endpoints:
                if ep.topic_name in IGNORED_TOPICS:
                    continue
                qos = ep.qos_profile
                key = f'{node.get_name()}:{kind}:{ep.topic_name}'
                sig = [ep.msg_type.__name__, int(qos.reliability), int(qos.durability),
                       int(qos.history), qos.depth]
                out.setdefault(key, []).append(sig)
    return {key: sorted(value) for key, value in out.items()}


# ------------------------------------------------------------------------ separate process
def main(argv: Optional[list] = None) -> int:
    """Run one ping-pong node as a process (the three-process floor)."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--role', choices=('exosystem', 'plant', 'regulator'), required=True)
    parser.add_argument('--steps', type=int, default=2000, help='plant: steps to run')
    parser.add_argument('--start-delay', type=float, default=1.0,
                        help='plant: wall s all endpoints must stay matched before step 0')
    parser.add_argument('--executor', choices=EXECUTOR_KINDS, default='events')
    parser.add_argument('--realtime-period', type=float, default=0.0, metavar='S',
                        help='real-time floor: timers at this period (s) instead of lockstep')
    parser.add_argument('--diag-every', type=int, default=LoopShape.diag_every, metavar='N',
                        help='regulator: /diagnostics every N sample sets')
    parser.add_argument('--serialized', action='store_true',
                        help='publish serialised messages and take them raw (no conversion)')
    args = parser.parse_args(argv)
    stop = threading.Event()

    def on_signal(signum: int, frame: Any) -> None:
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    shape = LoopShape(diag_every=max(1, args.diag_every))
    period = args.realtime_period
    if period > 0.0:
        node = (RealtimePingRegulator(shape, context=context, serialized=args.serialized)
                if args.role == 'regulator' else
                RealtimePingSource(args.role, shape, period, context=context,
                                   serialized=args.serialized))
    else:
        wire = {'context': context, 'serialized': args.serialized}
        node = {'exosystem': lambda: PingExosystem(shape, **wire),
                'plant': lambda: PingPlant(shape, steps=args.steps, **wire),
                'regulator': lambda: PingRegulator(shape, **wire)}[args.role]()
    executor = make_executor(context, args.executor)
    executor.add_node(node)
    try:
        if isinstance(node, PingPlant) and period <= 0.0:
            matched_since = None
            while not stop.is_set():
                executor.spin_once(timeout_sec=0.02)
                if publishers_matched([node]) and subscriptions_matched([node]) and all(
                        pub.get_subscription_count() > 0 for pub in node.publishers
                        if pub.topic_name not in IGNORED_TOPICS
                        and pub.topic_name not in ('/ground_truth/attitude',
                                                   '/ground_truth/pose')):
                    matched_since = matched_since or time.monotonic()
                    if time.monotonic() - matched_since >= args.start_delay:
                        break
                else:
                    matched_since = None
            print(f'pingpong: start {time.time():.6f}', flush=True)
            node.start()
            while not node.finished and not stop.is_set():
                executor.spin_once(timeout_sec=0.1)
            print(f'pingpong: finished {node.k} steps {time.time():.6f}', flush=True)
        else:
            while not stop.is_set() and context.ok():
                executor.spin_once(timeout_sec=0.1)
        return 0
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)


if __name__ == '__main__':
    sys.exit(main())
