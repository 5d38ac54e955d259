"""
``recorder_node``: record ROS topics, raw, into a rosbag2-compatible MCAP bag (docs/bags.md).

The node polls the ROS graph every ``poll_period`` s and subscribes with ``raw=True`` (CDR
bytes, no deserialisation) to every new selected topic that has a publisher
(:class:`~lie_regulator_ros.bag.recording.TopicSelection`), with the QoS adapted to the
offers as rosbag2 does and keep_all history; the offers and the type hash (RIHS01) are
stored with the topic.  Log time = the message's ``received_timestamp`` (or the node clock
with ``use_sim_time``), publish time = its ``source_timestamp``; payloads lose the DDS
padding (:func:`~lie_regulator_ros.bag.padding.strip_padding`) and pass the writer's
``reorder_window`` (the file in log-time order).  Nothing is dropped on the
recorder's side: one callback per message on the EventsExecutor, keep_all, and Fast DDS's
5000-sample reader cap lifted (:func:`~lie_regulator_ros.bag.recording.
configure_fastdds_reader_limits`, before ``rclpy.init``).  In-process publishers can be
tapped instead (:meth:`Recorder.tap`, :mod:`~lie_regulator_ros.nodes.recorder_taps`);
recording can be paused (:meth:`Recorder.pause`, ``~/set_paused``, as rosbag2).  SIGINT and
SIGTERM close the bag after taking what was delivered; after ``kill -9`` the chunks flushed
every ``flush_period`` s are kept and ``lie-regulator bag-recover BAG`` repairs the bag.
"""

import argparse
import sys
import threading
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from lie_regulator_ros.bag import qos as qos_mod
from lie_regulator_ros.bag.metadata import BagMetadata
from lie_regulator_ros.bag.padding import strip_padding
from lie_regulator_ros.bag.recording import configure_fastdds_reader_limits
from lie_regulator_ros.bag.recording import help_lines
from lie_regulator_ros.bag.recording import open_bag
from lie_regulator_ros.bag.recording import OPTIONS
from lie_regulator_ros.bag.recording import RecorderConfigError
from lie_regulator_ros.bag.recording import topic_entry
from lie_regulator_ros.bag.recording import TopicSelection
from lie_regulator_ros.bag.recording import validate_options
from lie_regulator_ros.bag.rostypes import import_message_type
from lie_regulator_ros.bag.writer import BagWriter, COMPRESSIONS
from lie_regulator_ros.nodes.messages import MessageInfoCallback
from lie_regulator_ros.nodes.parameters import declare_read_only
from lie_regulator_ros.nodes.process import close
from lie_regulator_ros.nodes.process import DEFAULT_EXECUTOR
from lie_regulator_ros.nodes.process import drain
from lie_regulator_ros.nodes.process import EXECUTORS
from lie_regulator_ros.nodes.process import make_executor
from lie_regulator_ros.nodes.process import SignalStop
from lie_regulator_ros.nodes.process import spin_until
from lie_regulator_ros.nodes.recorder_taps import PublisherTaps
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_srvs.srv import SetBool

NODE_NAME = 'recorder'


class Recorder(Node):
    """
    The recorder node; also the in-process API (one executor with other nodes).

    ``Recorder(bag_path=..., context=ctx)`` on an executor, then :meth:`close` (or
    ``destroy_node``) finalises the bag.

    Keyword arguments override the parameters of the same name
    (:data:`lie_regulator_ros.bag.recording.OPTIONS`).
    """

    def __init__(self, *, custom_data: Optional[Dict[str, str]] = None, tap: Sequence[Node] = (),
                 node_name: str = NODE_NAME, namespace: Optional[str] = None,
                 context: Optional[Context] = None,
                 parameter_overrides: Optional[List[Parameter]] = None,
                 cli_args: Optional[List[str]] = None, **options: Any) -> None:
        """
        Declare and validate the parameters, open the bag and start polling the graph.

        :param custom_data: extra ``custom_data`` entries of the bag metadata (str -> str),
            e.g. the scenario a loop ran with (the demo stores it, see docs/bags.md).
        :param tap: nodes of this process whose publishers are tapped (:meth:`tap`).
        :param options: recorder parameters by name (bag_path=..., topics=[...]), given as
            parameter overrides; None leaves one to the params file or its default.
        :raises RecorderConfigError: for an invalid parameter (the node is destroyed).
        :raises FileExistsError: if ``bag_path`` already holds a bag.
        """
        unknown = sorted(set(options) - {option.name for option in OPTIONS})
        if unknown:
            raise TypeError(f'Recorder() got unknown options {unknown}')
        overrides = list(parameter_overrides or []) + [
            Parameter(name, Parameter.Type.STRING_ARRAY, [str(v) for v in value])
            if isinstance(value, (list, tuple)) else Parameter(name, value=value)
            for name, value in options.items() if value is not None]
        super().__init__(node_name, namespace=namespace, context=context,
                         parameter_overrides=overrides, cli_args=cli_args)
        self._lock = threading.Lock()
        self._writer: Optional[BagWriter] = None
        self._subs: Dict[str, Any] = {}
        self._layouts: Dict[str, Any] = {}       # topic -> CdrLayout (padding removal)
        self._warned: set = set()
        self._dropped = 0
        self._paused = False
        self._skipped_paused = 0
        try:
            self._config = cfg = validate_options(
                declare_read_only(self, OPTIONS, RecorderConfigError))
            self._selection = TopicSelection(cfg['topics'], cfg['exclude_topics'])
            clock = self.get_clock()
            self._writer = open_bag(cfg, custom_data, (lambda: clock.now().nanoseconds)
                                    if self.get_parameter('use_sim_time').value else None)
        except BaseException:
            super().destroy_node()
            raise
        self._taps = PublisherTaps(self._writer, lambda: self.get_clock().now().nanoseconds,
                                   self.get_parameter('use_sim_time').value)
        self.get_logger().info(f"Recording to '{self._writer.path}'")
        self._poll_timer = self.create_timer(cfg['poll_period'], self.poll_graph)
        self._flush_timer = self.create_timer(cfg['flush_period'] / 2.0,
                                              self._writer.maybe_flush)
        self._pause_service = self.create_service(SetBool, '~/set_paused', self._on_set_paused)
        if cfg['start_paused']:
            self.pause()
        self.tap(tap)

    # -- discovery -----------------------------------------------------------------------
    @property
    def bag_path(self) -> Path:
        """Return the bag directory."""
        return self._writer.path

    @property
    def config(self) -> Dict[str, Any]:
        """Return the validated parameter values."""
        return dict(self._config)

    @property
    def subscribed_topics(self) -> List[str]:
        """Return the topics subscribed to so far."""
        return sorted(self._subs)

    @property
    def tapped_topics(self) -> List[str]:
        """Return the topics recorded by publisher taps (:meth:`tap`)."""
        return sorted(self._taps.tapped)

    @property
    def recorded_topics(self) -> List[str]:
        """Return every topic recorded so far (subscribed or tapped)."""
        return sorted(set(self._subs) | set(self._taps.tapped))

    def tap(self, nodes: Sequence[Node]) -> None:
        """
        Record the selected topics that `nodes` (this process) publish by tapping publish.

        Call before the nodes publish (or pass them to the constructor): a topic already
        subscribed to stays a subscription.  See the module docstring for the rules.
        """
        self._taps.add_nodes(nodes, self.wants, self._subs.__contains__)
        self.poll_graph()

    # -- pause / resume (as rosbag2's recorder: nothing is written while paused) ----------
    @property
    def paused(self) -> bool:
        """Return True between :meth:`pause` and :meth:`resume`."""
        return self._paused

    @property
    def skipped_while_paused(self) -> int:
        """Return the messages the subscriptions received while paused (not written)."""
        return self._skipped_paused

    def pause(self) -> None:
        """Stop writing until :meth:`resume`: taps removed, subscriptions drop what comes."""
        self._paused = True
        self._taps.install_all(False)

    def resume(self) -> None:
        """Write messages again (after :meth:`pause`); does nothing once closed."""
        if self._writer is None or self._writer.closed:
            return
        self._paused = False
        self._taps.install_all(True)

    def _on_set_paused(self, request: Any, response: Any) -> Any:
        """Serve ~/set_paused (std_srvs/srv/SetBool): data true pauses, false resumes."""
        if self._writer is None or self._writer.closed:
            response.success, response.message = False, 'the bag is closed'
            return response
        (self.pause if request.data else self.resume)()
        response.success = True
        response.message = 'paused' if self._paused else 'recording'
        self.get_logger().info(f'Recording {response.message} (~/set_paused)')
        return response

    def wants(self, topic: str) -> bool:
        """Return True if ``topic`` is selected by the ``topics``/``exclude_topics`` params."""
        return self._selection.wants(topic)

    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.get_logger().warning(text)

    def poll_graph(self) -> None:
        """Subscribe to every selected topic that appeared since the last poll; never raises."""
        if self._writer is None or self._writer.closed:
            return
        try:
            names_and_types = self.get_topic_names_and_types()
        except Exception as err:  # noqa: B902 - the graph may be gone during shutdown
            self._warn_once('graph', f'cannot query the ROS graph: {err}')
            return
        for name, types in names_and_types:
            if not self.wants(name):
                continue
            if name in self._subs:
                self._check_new_offers(name)
                continue
            if name in self._taps.tapped:
                endpoints = self.get_publishers_info_by_topic(name)
                if self._taps.state(name, endpoints) != 'subscribe':
                    continue
                self._warn_once(f'untap:{name}', f"a publisher outside the tapped nodes "
                                f"appeared on '{name}': recording it by subscription")
                self._taps.untap(name, forget=True)
            if len(types) != 1:
                self._warn_once(f'types:{name}', f"Topic '{name}' has more than one type "
                                f'({types}); only topics with one type are recorded')
                continue
            try:
                self._subscribe(name, types[0])
            except Exception as err:  # noqa: B902 - one bad topic must not stop the recorder
                self._warn_once(f'sub:{name}', f"cannot record topic '{name}': {err}")

    def _subscribe(self, name: str, type_name: str) -> None:
        endpoints = self.get_publishers_info_by_topic(name)
        if not endpoints:
            return  # unpublished topics are not recorded (rosbag2's default)
        state = self._taps.state(name, endpoints)
        msg_cls = None if state == 'wait' else self._register(name, type_name, endpoints)
        if msg_cls is None:
            return
        if state == 'tap':
            count = self._taps.start(name, on=not self._paused)
            self.get_logger().info(f"Tapped topic '{name}' ({count} in-process publishers)")
            return
        request = qos_mod.adapt_request_to_offers(
            qos_mod.profiles_from_endpoints(endpoints),
            depth=self._config['history_depth'] or None)
        subscription = self.create_subscription(
            msg_cls, name, self._make_callback(name), qos_mod.profile_to_rclpy(request),
            raw=True)
        self._subs[name] = subscription
        self.get_logger().info(f"Subscribed to topic '{name}'")

    def _register(self, name: str, type_name: str, endpoints: Sequence[Any]) -> Any:
        """Add the topic to the bag (offers, type hash, definition); return its class."""
        msg_cls = import_message_type(type_name)
        if msg_cls is None:
            self._warn_once(f'type:{type_name}', f"Topic '{name}' has unknown type "
                            f"'{type_name}' (no Python bindings installed); not recorded")
            return
        entry = topic_entry(name, type_name, endpoints)
        for key, text in entry.warnings:
            self._warn_once(key, text)
        self._writer.add_topic(name, type_name, entry.offers, entry.type_hash,
                               definition=entry.definition)
        self._layouts[name] = entry.layout
        return msg_cls

    def _check_new_offers(self, name: str) -> None:
        if self._subs[name].qos_profile.reliability == ReliabilityPolicy.RELIABLE and any(
                endpoint.qos_profile.reliability != ReliabilityPolicy.RELIABLE
                for endpoint in self.get_publishers_info_by_topic(name)):
            self._warn_once(f'newqos:{name}', f"a new best-effort publisher on '{name}' "
                            'is incompatible with the reliable subscription; its '
                            'messages are not recorded')

    def _make_callback(self, topic: str) -> MessageInfoCallback:
        """Return the raw subscription's callback(data, info): one message per call."""
        write = self._writer.write
        use_clock = self.get_parameter('use_sim_time').value
        clock = self.get_clock()
        layout = self._layouts.get(topic)

        def callback(data: bytes, info: Dict[str, Any]) -> None:
            if self._paused:
                self._skipped_paused += 1
                return
            received = info.get('received_timestamp') or 0
            if use_clock or received <= 0:
                received = clock.now().nanoseconds
            try:   # MCAP sequence: the publisher's sequence number (a gap = a lost message)
                write(topic, strip_padding(data, layout), received, info.get('source_timestamp')
                      or received, (info.get('publication_sequence_number') or 0) & 0xFFFFFFFF)
            except ValueError:
                self._dropped += 1  # a message taken after close(): nothing to write to

        return MessageInfoCallback(callback)

    # -- results -------------------------------------------------------------------------
    def topic_counts(self) -> Dict[str, int]:
        """Return messages recorded per topic so far."""
        return self._writer.topic_counts() if self._writer else {}

    @property
    def message_count(self) -> int:
        """Return the messages recorded so far."""
        return self._writer.message_count if self._writer else 0

    def flush(self) -> None:
        """Write the current chunk to disk now (no fsync)."""
        if self._writer is not None:
            self._writer.flush()

    def close(self) -> Optional[BagMetadata]:
        """Stop recording and finalise the bag (summary, indexes, metadata.yaml); idempotent."""
        with self._lock:
            if self._writer is None:
                return None
            if not self._writer.closed:
                for name in list(self._taps.tapped):
                    self._taps.untap(name)
                for sub in list(self._subs.values()):
                    self.destroy_subscription(sub)
                self.destroy_timer(self._poll_timer)
                self.destroy_timer(self._flush_timer)
                meta = self._writer.close()
                self.get_logger().info(
                    f"Closed bag '{self._writer.path}': {meta.message_count} messages on "
                    f'{len(meta.topics)} topics')
                if self._writer.late_messages:
                    self.get_logger().warning(self._writer.late_report())
                return meta
            return self._writer.metadata()

    def destroy_node(self) -> None:
        """Close the bag, then destroy the node."""
        self.close()
        super().destroy_node()


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='recorder_node', formatter_class=argparse.RawDescriptionHelpFormatter,
        description='Record ROS topics (raw CDR) into a rosbag2-compatible MCAP bag. '
                    'SIGINT/SIGTERM close the bag; after kill -9 run '
                    '`lie-regulator bag-recover BAG`.',
        epilog='\n'.join(help_lines()))
    parser.add_argument('-o', '--output', help='bag directory (parameter bag_path)')
    parser.add_argument('--topics', nargs='+', metavar='TOPIC',
                        help='topics to record (parameter topics)')
    parser.add_argument('--compression', choices=sorted(COMPRESSIONS),
                        help='chunk compression (parameter compression)')
    parser.add_argument('--executor', choices=EXECUTORS, default=DEFAULT_EXECUTOR,
                        help=f'rclpy executor (default {DEFAULT_EXECUTOR}: it takes and '
                             'dispatches each message without rebuilding a wait set)')
    return parser


def main(args: Optional[Sequence[str]] = None) -> int:
    """
    Console-script entry point: record until SIGINT/SIGTERM, then close the bag.

    :param args: command-line arguments without the program name (default ``sys.argv[1:]``);
        ``--ros-args ...`` is passed to ROS, ``--help`` prints usage without starting ROS.
    :returns: exit code: 0 after a clean close, 2 for an invalid parameter or bag path.
    """
    argv = list(sys.argv[1:] if args is None else args)
    ros_start = argv.index('--ros-args') if '--ros-args' in argv else len(argv)
    options = _build_parser().parse_args(argv[:ros_start])
    configure_fastdds_reader_limits()
    context = Context()
    recorder = None
    executor = None
    with SignalStop() as stop:
        rclpy.init(args=['recorder_node'] + argv[ros_start:], context=context,
                   signal_handler_options=SignalHandlerOptions.NO)
        try:
            try:
                recorder = Recorder(context=context, bag_path=options.output or None,
                                    topics=options.topics or None,
                                    compression=options.compression)
            except (RecorderConfigError, FileExistsError, OSError) as err:
                print(f'recorder_node: error: {err}', file=sys.stderr)
                return 2
            executor = make_executor(context, options.executor)
            executor.add_node(recorder)
            spin_until(executor, lambda: stop.is_set() or not context.ok(), wake=stop.future)
            if context.ok():
                # Take what was already delivered: until 0.1 s pass without a message.
                drain(executor, lambda: recorder.message_count, quiet=0.1, limit=2.0)
            return 0
        finally:
            close(executor, [recorder] if recorder is not None else [], context)


if __name__ == '__main__':
    sys.exit(main())
