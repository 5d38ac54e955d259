"""
Open-loop replay: feed a recorded bag's measurements to a fresh regulator node, step by step.

This is how a user re-tunes or debugs the regulator on recorded data: ``lie-regulator
replay-regulator BAG [--params-file CONFIG] [-p NAME=VALUE ...] [--out BAG2] [--check]``.

A fresh :class:`~lie_regulator_ros.nodes.regulator_node.RegulatorNode` (lockstep, the
params file of the run unless another is given) runs in process with a feeder node on one
executor. The topics fed are exactly those the regulator subscribes to (read from the ROS
graph: ``measurements/direction_<i>`` and ``imu``, plus ``reference/velocity`` and
``reference/acceleration`` in feedforward mode); the outputs compared are those it
publishes (the command, ``regulator/internal_model``, ``regulator/metrics``,
``/diagnostics``). For every step stamp t_k of the bag with a complete input set, in stamp
order, the feeder publishes ``/clock`` = t_k and the recorded input messages (raw CDR bytes,
through :class:`~lie_regulator_ros.tools.replay.BagPlayer` publishers with the recorded
QoS), then spins until the regulator has published its outputs for t_k: lockstep, nothing
queued or lost, as fast as the machine allows. The regulator does the message to array
conversion and the :meth:`~lie_regulator_ros.control.regulator.SampledRegulator.step` call
itself, so the replay exercises the node as it ran.

Each regenerated output is compared with the recorded one of the same step: stamped
messages by stamp, header-less ones (Float64MultiArray) by their order among the steps.
With the run's own parameters every message is byte-identical (same CDR); with other
gains the report gives how much the command changes (max and RMS of |delta command|).
That is open loop: the measurements do not respond to the new commands, and the
regulator's own state (the internal model delta) gets no feedback through the plant, so
over a long horizon it can drift away (docs/bags.md shows how far); the report says from
when the change exceeds the recorded command's peak.

The replay context runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=OFF`` by default: its nodes
(one DDS participant) match each other but no other process sees them, so replaying never
sends commands to a live loop on the same domain (``isolated=False`` / ``--visible``
joins the configured domain instead, e.g. to watch with Foxglove).
"""

from dataclasses import dataclass
from dataclasses import field
import math
import os
from pathlib import Path
import time
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Union

from lie_regulator_ros.bag import qos as qos_mod
from lie_regulator_ros.bag.loopbag import bag_scenario
from lie_regulator_ros.bag.loopbag import decode
from lie_regulator_ros.bag.loopbag import find_topic
from lie_regulator_ros.bag.loopbag import namespace_of
from lie_regulator_ros.bag.loopbag import scenario_custom_data
from lie_regulator_ros.bag.loopbag import stamp_ns
from lie_regulator_ros.bag.reader import BagError
from lie_regulator_ros.bag.reader import BagMessage
from lie_regulator_ros.bag.reader import BagReader
from lie_regulator_ros.bag.rostypes import import_message_type
from lie_regulator_ros.bag.rostypes import type_hash_string
from lie_regulator_ros.bag.writer import BagWriter
from lie_regulator_ros.nodes.messages import vector3
from lie_regulator_ros.nodes.parameters import NodeConfigError
from lie_regulator_ros.nodes.process import make_executor
from lie_regulator_ros.nodes.process import SignalStop
from lie_regulator_ros.nodes.regulator_node import RegulatorNode
from lie_regulator_ros.tools.replay import BagPlayer
import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions

PathLike = Union[str, os.PathLike]
NODE_NAME = 'lie_regulator_open_loop'
DISCOVERY_ENV = 'ROS_AUTOMATIC_DISCOVERY_RANGE'
_IGNORED = ('/clock', '/parameter_events', '/rosout')
#: Consecutive steps without a command after which the replay gives up.
MAX_CONSECUTIVE_MISSING = 20
_UNITS = {'geometry_msgs/msg/WrenchStamped': 'N m', 'geometry_msgs/msg/TwistStamped': 'rad/s'}


@dataclass
class TopicComparison:
    """
    Recorded against regenerated messages of one output topic, step by step.

    :ivar compared: steps with both a recorded and a regenerated message.
    :ivar identical: of those, byte-identical (CDR).
    :ivar first_difference_ns: stamp of the first step whose bytes differ.
    """

    topic: str
    compared: int = 0
    identical: int = 0
    only_recorded: int = 0
    only_regenerated: int = 0
    first_difference_ns: Optional[int] = None

    @property
    def all_identical(self) -> bool:
        """Return True if every step has the same bytes on both sides (and one step at least)."""
        return (self.compared > 0 and self.identical == self.compared
                and self.only_recorded == 0 and self.only_regenerated == 0)


@dataclass
class CommandDifference:
    """How much the regenerated command differs from the recorded one (per step |delta|)."""

    topic: str
    unit: str
    steps: int
    max_abs: float
    max_at_ns: Optional[int]
    rms: float
    final: float
    recorded_peak: float
    exceeds_peak_at_ns: Optional[int] = None


@dataclass
class OpenLoopReport:
    """The result of :func:`replay_regulator`."""

    bag: str
    params_source: str
    parameters: Dict[str, Any]
    start_ns: int
    dt_ns: int
    steps_fed: int = 0
    incomplete_steps: int = 0
    missing_commands: int = 0
    wall_s: float = 0.0
    interrupted: bool = False
    command_topic: Optional[str] = None
    topics: Dict[str, TopicComparison] = field(default_factory=dict)
    command: Optional[CommandDifference] = None
    out_bag: Optional[str] = None

    @property
    def identical(self) -> bool:
        """Return True if every regulator output was reproduced byte for byte."""
        return bool(self.topics) and self.command_topic in self.topics and all(
            c.all_identical for c in self.topics.values()) and self.missing_commands == 0

    def time_of(self, stamp: int) -> float:
        """Return the simulator time (s) of a stamp."""
        return (stamp - self.start_ns) / 1e9

    def step_of(self, stamp: int) -> int:
        """Return the step index of a stamp."""
        return (stamp - self.start_ns) // self.dt_ns

    def summary(self) -> str:
        """Return the text ``lie-regulator replay-regulator`` prints."""
        rate = self.steps_fed / self.wall_s if self.wall_s > 0 else float('nan')
        given = ', '.join(f'{k}={v}' for k, v in self.parameters.items())
        lines = [f'open-loop replay of {self.bag}: {self.steps_fed} steps fed in '
                 f'{self.wall_s:.1f} s ({rate:.0f} steps/s)'
                 + (' (interrupted)' if self.interrupted else ''),
                 f'  regulator parameters: {self.params_source}'
                 + (f' + {given}' if given else '')]
        if self.incomplete_steps:
            lines.append(f'  {self.incomplete_steps} recorded steps had an incomplete input '
                         'set and were skipped')
        if self.missing_commands:
            lines.append(f'  {self.missing_commands} steps got no command from the regulator')
        for name in sorted(self.topics):
            c = self.topics[name]
            text = f'  {name}: {c.identical} of {c.compared} byte-identical'
            if c.only_recorded or c.only_regenerated:
                text += (f' ({c.only_recorded} only recorded, {c.only_regenerated} only '
                         'regenerated)')
            if c.first_difference_ns is not None:
                text += (f'; first difference at t = {self.time_of(c.first_difference_ns):g} s'
                         f' (step {self.step_of(c.first_difference_ns)})')
            lines.append(text)
        d = self.command
        if d is not None and d.max_abs > 0:
            lines.append(
                f'  command change |regenerated - recorded| over {d.steps} steps: max '
                f'{d.max_abs:.4g} {d.unit} at t = {self.time_of(d.max_at_ns):g} s, RMS '
                f'{d.rms:.4g} {d.unit}, last step {d.final:.4g} {d.unit} (recorded |command| '
                f'peaks at {d.recorded_peak:.4g} {d.unit})')
            if d.exceeds_peak_at_ns is not None:
                lines.append(
                    f'  the change exceeds the recorded peak from t = '
                    f'{self.time_of(d.exceeds_peak_at_ns):g} s on: open loop, the regulator '
                    'state (internal model) gets no feedback through the plant and drifts; '
                    'compare over a shorter horizon (--max-steps)')
        lines.append('  result: ' + ('every regulator output reproduced byte for byte'
                                     if self.identical else 'outputs differ'))
        if self.out_bag:
            lines.append(f'  wrote {self.out_bag}')
        return '\n'.join(lines)


def _has_header(type_name: str) -> bool:
    cls = import_message_type(type_name)
    return cls is not None and 'header' in cls.get_fields_and_field_types()


def _command_vector(msg: Any) -> np.ndarray:
    if hasattr(msg, 'wrench'):
        return vector3(msg.wrench.torque)
    if hasattr(msg, 'twist'):
        return vector3(msg.twist.angular)
    raise BagError(f'not a command message: {type(msg).__name__}')


def _ros_parameters(values: Mapping[str, Any]) -> list:
    out = []
    for name, value in values.items():
        if isinstance(value, tuple):
            value = list(value)
        out.append(Parameter(str(name), value=value))
    return out


class _Outputs:
    """Raw subscriptions on the regulator's outputs, collecting bytes per topic."""

    def __init__(self, node: Any, topics: Mapping[str, str]) -> None:
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.data: Dict[str, List[bytes]] = {t: [] for t in topics}
        self.classes = {t: import_message_type(type_name) for t, type_name in topics.items()}
        self.subscriptions = [
            node.create_subscription(self.classes[topic], topic, self._callback(topic), qos,
                                     raw=True)
            for topic in topics]

    def _callback(self, topic: str) -> Callable[[bytes], None]:
        store = self.data[topic]
        return store.append


def _wait(executor: Any, done: Callable[[], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline:
            return done()
        executor.spin_once(timeout_sec=0.01)
    return True


def replay_regulator(bag: PathLike, params_file: Optional[PathLike] = None,
                     parameters: Optional[Mapping[str, Any]] = None, *,
                     namespace: Optional[str] = None, out: Optional[PathLike] = None,
                     domain_id: Optional[int] = None, isolated: bool = True,
                     executor_kind: str = 'events', step_timeout: float = 2.0,
                     max_steps: Optional[int] = None,
                     progress: Optional[Callable[[str], None]] = None) -> OpenLoopReport:
    """
    Feed a bag's measurements to a fresh regulator node and compare its outputs.

    :param bag: a bag of the loop (directory or ``.mcap``), recorded from step 0.
    :param params_file: the regulator's params file (default: the scenario stored in the
        bag by ``lie-regulator demo``, with its recorded regulator overrides).
    :param parameters: regulator parameter overrides ``{name: value}`` (e.g.
        ``{'k_p': 3.0}``), applied on top of the file.
    :param namespace: the loop's namespace when the bag holds several loops.
    :param out: write the fed inputs and the regenerated outputs to this new bag (original
        log times, so it lines up with the source bag in Foxglove).
    :param domain_id: ROS domain of the replay context (default ``$ROS_DOMAIN_ID``).
    :param isolated: run with discovery off (see the module docstring).
    :param executor_kind: ``events`` or ``single``.
    :param step_timeout: wall seconds to wait for the outputs of one step.
    :param max_steps: feed at most this many steps.
    :param progress: called with a progress line every 10 % of the steps.
    :raises BagError: if the bag lacks what the regulator subscribes to.
    :raises ValueError: for an invalid params file or parameter.
    """
    say = progress or (lambda text: None)
    reader = BagReader(bag)
    topics = reader.topics
    imu_topic = find_topic(topics, 'imu', namespace)
    if imu_topic is None:
        raise BagError(f'{bag}: no imu topic of the loop (recorded: '
                       f'{", ".join(sorted(topics)) or "none"})')
    ns = namespace_of(imu_topic, 'imu')
    source = bag_scenario(reader.metadata, params_file)
    if source is None:
        raise ValueError(f'{bag}: the bag stores no scenario (not written by lie-regulator '
                         'demo); give the regulator\'s params file (--params-file)')
    given = dict(parameters or {})
    values = {**source.overrides.get('regulator', {}), **given}
    reg_values = source.scenario.values['regulator']
    report = OpenLoopReport(
        bag=str(bag), params_source=source.source, parameters=given,
        start_ns=int(round(reg_values['start_time'] * 1e9)),
        dt_ns=int(round(reg_values['control_period'] * 1e9)))

    saved_env = os.environ.get(DISCOVERY_ENV)
    if isolated:
        os.environ[DISCOVERY_ENV] = 'OFF'
    context = Context()
    with SignalStop() as stop:
        try:
            rclpy.init(context=context, domain_id=domain_id,
                       signal_handler_options=SignalHandlerOptions.NO)
        finally:
            if saved_env is None:
                os.environ.pop(DISCOVERY_ENV, None)
            else:
                os.environ[DISCOVERY_ENV] = saved_env
        nodes: List[Any] = []
        executor = None
        try:
            try:
                reg = RegulatorNode(
                    context=context, namespace=ns,
                    cli_args=['--ros-args', '--params-file', str(source.path)],
                    parameter_overrides=_ros_parameters({**values, 'timing': 'lockstep'}))
            except NodeConfigError as err:
                raise ValueError(str(err)) from None
            nodes.append(reg)
            feeder = rclpy.create_node(NODE_NAME, context=context,
                                       start_parameter_services=False)
            nodes.append(feeder)
            executor = make_executor(context, executor_kind)
            for node in nodes:
                executor.add_node(node)
            inputs, outputs = _regulator_graph(executor, feeder, reg)
            missing = [t for t in inputs if t not in topics]
            if missing:
                raise BagError(f'{bag}: the regulator subscribes to {", ".join(missing)}, '
                               'which the bag does not hold')
            command_topics = [t for t in outputs if t.startswith(ns.rstrip('/') + '/command/')]
            report.command_topic = command_topics[0] if command_topics else None
            player = BagPlayer(feeder, bag, topics=inputs, publish_clock=True,
                               clock_frequency=0.0)
            collected = _Outputs(feeder, outputs)
            if not _wait(executor, lambda: all(
                    p.get_subscription_count() > 0 for p in player.publishers.values())
                    and all(s.get_publisher_count() > 0 for s in collected.subscriptions),
                    timeout=10.0):
                raise BagError('the replay endpoints did not match within 10 s')
            recorded = _read_recorded(reader, inputs, outputs)
            steps = sorted(s for s, got in recorded.inputs.items() if len(got) == len(inputs))
            report.incomplete_steps = len(recorded.inputs) - len(steps)
            if max_steps is not None:
                steps = steps[:max_steps]
            stamped = [t for t in outputs if recorded.stamped.get(t) is not None]
            sequential = [t for t in outputs if t not in stamped]
            regenerated_stamped = {t: {} for t in stamped}
            order = sorted(inputs, key=lambda t: (t == imu_topic, t))   # the Imu last
            cmd = report.command_topic
            command_seen: List[int] = []
            consecutive = 0
            next_report = 0.1
            start = time.perf_counter()
            for j, stamp in enumerate(steps):
                if stop.signum is not None:
                    report.interrupted = True
                    break
                player.publish_clock_at(stamp)
                for topic in order:
                    player.publish(recorded.inputs[stamp][topic])

                def done() -> bool:
                    _sort_stamped(collected, stamped, regenerated_stamped)
                    if cmd is None or stamp not in regenerated_stamped.get(cmd, {}):
                        return False
                    return all(len(collected.data[t]) >= len(command_seen) + 1
                               for t in sequential)

                if _wait(executor, done, step_timeout):
                    command_seen.append(stamp)
                    consecutive = 0
                else:
                    report.missing_commands += 1
                    consecutive += 1
                    if consecutive >= MAX_CONSECUTIVE_MISSING:
                        say(f'replay-regulator: no command for {consecutive} steps; stopping')
                        break
                report.steps_fed = j + 1
                if (j + 1) >= next_report * len(steps):
                    wall = time.perf_counter() - start
                    say(f'replay-regulator: t = {report.time_of(stamp):8.2f} s  '
                        f'({(j + 1) / max(wall, 1e-9):6.0f} steps/s)')
                    next_report += 0.1
            report.wall_s = time.perf_counter() - start
            _wait(executor, lambda: False, 0.1)         # late /diagnostics
            _sort_stamped(collected, stamped, regenerated_stamped)
            regenerated_seq = {t: dict(zip(command_seen, collected.data[t]))
                               for t in sequential}
            _compare(report, recorded, steps[:report.steps_fed], stamped, sequential,
                     regenerated_stamped, regenerated_seq)
            if out is not None:
                report.out_bag = str(_write_bag(
                    out, feeder, topics, inputs, outputs, recorded,
                    steps[:report.steps_fed], regenerated_stamped, regenerated_seq, source,
                    values, bag))
            player.close()
        finally:
            if executor is not None:
                executor.shutdown(timeout_sec=1.0)
            for node in reversed(nodes):
                node.destroy_node()
            rclpy.try_shutdown(context=context)
            source.cleanup()
    return report


def _regulator_graph(executor: Any, feeder: Any, reg: Any
                     ) -> tuple[List[str], Dict[str, str]]:
    """Return the topics the regulator subscribes to and {topic: type} it publishes."""
    name, ns = reg.get_name(), reg.get_namespace()
    result: Dict[str, Any] = {}

    def ready() -> bool:
        subs = feeder.get_subscriber_names_and_types_by_node(name, ns)
        pubs = feeder.get_publisher_names_and_types_by_node(name, ns)
        result['subs'] = [t for t, _ in subs if t not in _IGNORED]
        result['pubs'] = {t: types[0] for t, types in pubs if t not in _IGNORED}
        return bool(result['subs']) and bool(result['pubs'])

    if not _wait(executor, ready, timeout=10.0):
        raise BagError('the regulator node did not appear in the ROS graph within 10 s')
    return sorted(result['subs']), result['pubs']


@dataclass
class _Recorded:
    """The bag's messages of the replayed topics, per step."""

    inputs: Dict[int, Dict[str, BagMessage]] = field(default_factory=dict)
    stamped: Dict[str, Optional[Dict[int, BagMessage]]] = field(default_factory=dict)
    sequential: Dict[str, List[BagMessage]] = field(default_factory=dict)
    duplicates: int = 0

    def sequence_stamps(self, command_topic: Optional[str]) -> List[int]:
        """Return the recorded command stamps in the order they were first published."""
        table = self.stamped.get(command_topic) if command_topic else None
        if not table:
            return []
        return sorted(table, key=lambda s: table[s].log_time)


def _read_recorded(reader: BagReader, inputs: Sequence[str], outputs: Mapping[str, str]
                   ) -> _Recorded:
    """Group the bag's input messages by stamp and its outputs by stamp or in order."""
    rec = _Recorded()
    headers = {t: _has_header(type_name) for t, type_name in outputs.items()}
    for topic in outputs:
        if headers[topic]:
            rec.stamped[topic] = {}
        else:
            rec.sequential[topic] = []
    wanted = set(inputs) | set(outputs)
    for message in reader.messages(sorted(wanted & set(reader.topics))):
        if message.topic in rec.sequential:
            rec.sequential[message.topic].append(message)
            continue
        stamp = stamp_ns(decode(message))
        if message.topic in rec.stamped:
            table = rec.stamped[message.topic]
        else:
            table = rec.inputs.setdefault(stamp, {})
            if message.topic in table:
                rec.duplicates += 1
                continue
            table[message.topic] = message
            continue
        if stamp in table:
            rec.duplicates += 1       # a re-publication (watchdog): keep the first
        else:
            table[stamp] = message
    for topic in list(rec.stamped):
        if not headers[topic]:
            rec.stamped[topic] = None
    return rec


def _sort_stamped(collected: _Outputs, stamped: Sequence[str],
                  regenerated: Dict[str, Dict[int, bytes]]) -> None:
    """Move newly received stamped outputs into {topic: {stamp: bytes}} (first one wins)."""
    for topic in stamped:
        pending = collected.data[topic]
        if not pending:
            continue
        cls = collected.classes[topic]
        table = regenerated[topic]
        for data in pending:
            stamp = stamp_ns(deserialize_message(data, cls))
            if stamp not in table:
                table[stamp] = data
        pending.clear()


def _rms(values: np.ndarray) -> float:
    """Return the root mean square of ``values`` without overflowing for huge ones."""
    scale = float(np.max(np.abs(values))) if values.size else 0.0
    if scale == 0.0 or not math.isfinite(scale):
        return scale
    return scale * math.sqrt(float(np.mean((values / scale) ** 2)))


def _compare(report: OpenLoopReport, recorded: _Recorded, steps: Sequence[int],
             stamped: Sequence[str], sequential: Sequence[str],
             regenerated_stamped: Mapping[str, Mapping[int, bytes]],
             regenerated_seq: Mapping[str, Mapping[int, bytes]]) -> None:
    """Fill ``report.topics`` and ``report.command`` for the steps fed."""
    fed = set(steps)
    seq_stamps = recorded.sequence_stamps(report.command_topic)
    for topic in list(stamped) + list(sequential):
        if topic in stamped:
            rec = {s: m.data for s, m in recorded.stamped[topic].items() if s in fed}
        else:
            rec = {s: m.data for s, m in zip(seq_stamps, recorded.sequential[topic])
                   if s in fed}
        new = {s: d for s, d in (regenerated_stamped.get(topic) or
                                 regenerated_seq.get(topic) or {}).items() if s in fed}
        c = TopicComparison(topic)
        for s in sorted(set(rec) | set(new)):
            if s not in new:
                c.only_recorded += 1
            elif s not in rec:
                c.only_regenerated += 1
            else:
                c.compared += 1
                if bytes(rec[s]) == bytes(new[s]):
                    c.identical += 1
                elif c.first_difference_ns is None:
                    c.first_difference_ns = s
        if c.compared or c.only_recorded or c.only_regenerated:
            report.topics[topic] = c
    cmd = report.command_topic
    if cmd is None or not recorded.stamped.get(cmd):
        return
    type_name = next(iter(recorded.stamped[cmd].values())).type
    cls = import_message_type(type_name)
    both = sorted(s for s in recorded.stamped[cmd] if s in fed
                  and s in regenerated_stamped.get(cmd, {}))
    if not both:
        return
    old = np.stack([_command_vector(decode(recorded.stamped[cmd][s])) for s in both])
    new = np.stack([_command_vector(deserialize_message(regenerated_stamped[cmd][s], cls))
                    for s in both])
    diff = np.linalg.norm(new - old, axis=1)
    worst = int(np.argmax(diff))
    peak = float(np.max(np.linalg.norm(old, axis=1)))
    above = np.flatnonzero(diff > peak)
    report.command = CommandDifference(
        topic=cmd, unit=_UNITS.get(type_name, ''), steps=len(both),
        max_abs=float(diff[worst]), max_at_ns=both[worst],
        rms=_rms(diff), final=float(diff[-1]), recorded_peak=peak,
        exceeds_peak_at_ns=both[int(above[0])] if above.size else None)


def _write_bag(out: PathLike, feeder: Any, topics: Mapping[str, Any], inputs: Sequence[str],
               outputs: Mapping[str, str], recorded: _Recorded, steps: Sequence[int],
               regenerated_stamped: Mapping[str, Mapping[int, bytes]],
               regenerated_seq: Mapping[str, Mapping[int, bytes]], source: Any,
               values: Mapping[str, Any], bag: PathLike) -> Path:
    """Write the fed inputs and the regenerated outputs, at the source bag's log times."""
    custom = scenario_custom_data(source.path, {'regulator': dict(values)} if values else None)
    custom['lie_regulator_ros.open_loop_source'] = str(Path(bag).resolve())
    writer = BagWriter(out, custom_data=custom)
    try:
        for topic in inputs:
            info = topics[topic]
            writer.add_topic(topic, info.type, info.offered_qos_profiles,
                             info.type_description_hash)
        for topic, type_name in outputs.items():
            endpoints = feeder.get_publishers_info_by_topic(topic)
            hashes = {type_hash_string(e.topic_type_hash) for e in endpoints} - {''}
            writer.add_topic(topic, type_name, qos_mod.profiles_from_endpoints(endpoints),
                             hashes.pop() if len(hashes) == 1 else '')
        for stamp in steps:
            fed = recorded.inputs[stamp]
            log_time = max(m.log_time for m in fed.values())
            for topic in sorted(fed):
                m = fed[topic]
                writer.write(topic, m.data, m.log_time, m.publish_time)
            for topic in outputs:
                data = (regenerated_stamped.get(topic) or regenerated_seq.get(topic) or {}
                        ).get(stamp)
                if data is not None:
                    writer.write(topic, data, log_time, log_time)
    finally:
        writer.close()
    return writer.path
