"""
``recorder_node``: record ROS topics, raw, into a rosbag2-compatible MCAP bag.

The node polls the ROS graph every ``poll_period`` seconds (``get_topic_names_and_types`` and
``get_publishers_info_by_topic``), and subscribes with ``raw=True`` (serialised CDR bytes, no
deserialisation) to every new topic that has a publisher and is selected:

* ``topics: []`` (default): every topic except ``exclude_topics`` (default ``/rosout`` and
  ``/parameter_events``) and hidden topics (a name token starting with ``_``);
* a non-empty ``topics`` list: those topics, plus ``/clock`` and ``/diagnostics``.

The subscription QoS adapts to the offers as rosbag2 does (``Rosbag2QoS::
adapt_request_to_offers``): reliable only if every publisher is reliable (else best effort, so
that sensor-data publishers are received too), transient local only if every publisher is;
history ``keep_all`` (``history_depth: 0``, default) so that no message is dropped from a full
queue. The offered profiles and the type hash (RIHS01) of the publishers are stored with the
topic. Log time = the message's ``received_timestamp`` (or the node clock with
``use_sim_time``), publish time = its ``source_timestamp``.

Nothing is lost on the recorder's side: the subscriptions are rclpy's public raw
subscriptions with message info, the executor takes every queued message and calls the
callback once per message (:func:`main` spins rclpy's EventsExecutor, which does so without
rebuilding a wait set per message), the reader history is keep_all, and
:func:`configure_fastdds_reader_limits` (called by :func:`main`; call it before
``rclpy.init`` when embedding :class:`Recorder` in another process) lifts Fast DDS's default
cap of 5000 unread samples per reader, beyond which even reliable keep_all readers drop data.
(A publisher's own keep_last history can still overwrite samples not yet acknowledged.)

In-process nodes can be tapped instead (:meth:`Recorder.tap`, what the demo does): rclpy has
no intra-process delivery, so a subscription in the same process costs the executor a take
and a callback per message, more than the loop's own work per message; a tapped publisher
writes its payload to the bag in the publish call (log time = publish time = the
recorder's clock at the call; message objects are serialised first).  A topic is
tapped only while every publisher the graph shows on it belongs to a tapped node; when
another one appears the topic goes back to a subscription (messages published before that
subscription is matched can be missing).

Recording can be paused and resumed from Python (:meth:`Recorder.pause`,
:meth:`Recorder.resume`; rosbag2's recorder has the same, as services): nothing is written
while paused, the taps give the publishers their own publish back and the subscriptions drop
what they receive (:attr:`Recorder.skipped_while_paused`).

Types without Python bindings cannot be subscribed to and are skipped with a warning; types
without an installed ``.msg`` are recorded with an empty schema (as rosbag2 does).
SIGINT/SIGTERM close the bag after taking what was already delivered (summary, indexes,
``metadata.yaml``); after ``kill -9`` the chunks flushed every ``flush_period`` seconds are
readable and ``lie-regulator bag-recover BAG`` rebuilds the summary and ``metadata.yaml``.
"""

import argparse
import datetime
import os
import re
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Dict, List, MutableMapping, Optional, Sequence

from lie_regulator_ros.bag import qos as qos_mod
from lie_regulator_ros.bag.metadata import BagMetadata
from lie_regulator_ros.bag.msgdefs import get_message_definition
from lie_regulator_ros.bag.rostypes import import_message_type
from lie_regulator_ros.bag.rostypes import type_hash_string
from lie_regulator_ros.bag.writer import BagWriter
from lie_regulator_ros.bag.writer import COMPRESSIONS
from lie_regulator_ros.bag.writer import DEFAULT_ZSTD_LEVEL
from lie_regulator_ros.bag.writer import MAX_CHUNK_SIZE
from lie_regulator_ros.bag.writer import MCAP_PYTHON_ZSTD_LEVEL
from lie_regulator_ros.bag.writer import MIN_CHUNK_SIZE
from lie_regulator_ros.bag.writer import ZSTD_LEVELS
from lie_regulator_ros.nodes.process import close
from lie_regulator_ros.nodes.process import DEFAULT_EXECUTOR
from lie_regulator_ros.nodes.process import EXECUTORS
from lie_regulator_ros.nodes.process import make_executor
from lie_regulator_ros.nodes.messages import MessageInfoCallback
from lie_regulator_ros.nodes.process import SignalStop
from lie_regulator_ros.nodes.process import spin_until
from rcl_interfaces.msg import FloatingPointRange
from rcl_interfaces.msg import IntegerRange
from rcl_interfaces.msg import ParameterDescriptor
from rcl_interfaces.msg import ParameterType
import rclpy
from rclpy.context import Context
from rclpy.exceptions import ParameterException
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import ReliabilityPolicy
from rclpy.serialization import serialize_message
from rclpy.signals import SignalHandlerOptions
from std_srvs.srv import SetBool

NODE_NAME = 'recorder'
ALWAYS_RECORDED = ('/clock', '/diagnostics')
DEFAULT_EXCLUDE = ['/rosout', '/parameter_events']
MAX_HISTORY_DEPTH = 100000
_TOPIC_RE = re.compile(r'^/[A-Za-z0-9_~{}/]*$')


FASTDDS_PROFILES_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'
READER_MAX_SAMPLES = 1_000_000
_FASTDDS_PROFILE = f"""<?xml version="1.0" encoding="UTF-8" ?>
<!-- Written by lie_regulator_ros recorder_node: Fast DDS readers keep up to
     {READER_MAX_SAMPLES} unread samples instead of the default 5000, so that a burst the
     recorder cannot take at once is queued, not dropped. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <data_reader profile_name="lie_regulator_recorder_reader" is_default_profile="true">
      <topic>
        <resourceLimitsQos>
          <max_samples>{READER_MAX_SAMPLES}</max_samples>
          <max_samples_per_instance>{READER_MAX_SAMPLES}</max_samples_per_instance>
          <allocated_samples>100</allocated_samples>
        </resourceLimitsQos>
      </topic>
    </data_reader>
  </profiles>
</dds>
"""


def configure_fastdds_reader_limits(environ: Optional[MutableMapping[str, str]] = None
                                    ) -> Optional[str]:
    """
    Raise Fast DDS's reader sample limit (default 5000) for this process, before rclpy.init.

    Fast DDS drops samples beyond ``max_samples`` (5000 by default) even for reliable keep_all
    readers, so a recorder that falls behind by more than 5000 messages on a topic would lose
    data. This writes a Fast DDS XML profile whose default data reader allows
    :data:`READER_MAX_SAMPLES` and points ``FASTRTPS_DEFAULT_PROFILES_FILE`` at it. It must
    run before the first rclpy context of the process is initialised; it does nothing if a
    profiles file is already configured or another RMW is selected.

    :param environ: environment to update (default ``os.environ``).
    :returns: the profile path it set, or None if it left the environment alone.
    """
    environ = os.environ if environ is None else environ
    if environ.get(FASTDDS_PROFILES_ENV) or environ.get('FASTDDS_DEFAULT_PROFILES_FILE'):
        return None
    if 'fastrtps' not in environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp'):
        return None
    path = Path(tempfile.gettempdir()) / f'lie_regulator_ros_recorder_fastdds_{os.getuid()}.xml'
    try:
        if not path.is_file() or path.read_text() != _FASTDDS_PROFILE:
            tmp = path.with_name(f'{path.name}.{os.getpid()}.tmp')
            tmp.write_text(_FASTDDS_PROFILE)
            os.replace(tmp, path)
    except OSError:
        return None
    environ[FASTDDS_PROFILES_ENV] = str(path)
    return str(path)


class RecorderConfigError(ValueError):
    """A recorder parameter has an invalid value (the message names it and the allowed ones)."""


def default_bag_path(root: str = 'runs') -> str:
    """Return ``<root>/<UTC timestamp>`` (``YYYYmmddTHHMMSSZ``), suffixed if it exists."""
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime('%Y%m%dT%H%M%SZ')
    path = Path(root) / stamp
    index = 1
    while path.exists():
        path = Path(root) / f'{stamp}_{index}'
        index += 1
    return str(path)


def _descriptor(description: str, ptype: int, **ranges: Any) -> ParameterDescriptor:
    return ParameterDescriptor(description=description, type=ptype, read_only=True, **ranges)


# name -> (default, descriptor); the single table used by declare, --help and the docs.
PARAMETERS: Dict[str, Any] = {
    'bag_path': ('', _descriptor(
        "Output bag directory (created; must not hold a bag). '' = runs/<UTC timestamp>.",
        ParameterType.PARAMETER_STRING)),
    'topics': ([], _descriptor(
        'Topics to record. [] = every published topic except exclude_topics and hidden '
        'topics; otherwise these topics plus /clock and /diagnostics.',
        ParameterType.PARAMETER_STRING_ARRAY)),
    'exclude_topics': (list(DEFAULT_EXCLUDE), _descriptor(
        'Topics never recorded when topics is [].', ParameterType.PARAMETER_STRING_ARRAY)),
    'poll_period': (0.2, _descriptor(
        'Seconds between two polls of the ROS graph for new topics, in [0.01, 60].',
        ParameterType.PARAMETER_DOUBLE,
        floating_point_range=[FloatingPointRange(from_value=0.01, to_value=60.0)])),
    'chunk_size': (1024 * 1024, _descriptor(
        f'Uncompressed MCAP chunk size in bytes, in [{MIN_CHUNK_SIZE}, {MAX_CHUNK_SIZE}].',
        ParameterType.PARAMETER_INTEGER,
        integer_range=[IntegerRange(from_value=MIN_CHUNK_SIZE, to_value=MAX_CHUNK_SIZE)])),
    'compression': ('zstd', _descriptor(
        'MCAP chunk compression: one of ' + ', '.join(sorted(COMPRESSIONS)) + '.',
        ParameterType.PARAMETER_STRING,
        additional_constraints='one of: ' + ', '.join(sorted(COMPRESSIONS)))),
    'zstd_level': (DEFAULT_ZSTD_LEVEL, _descriptor(
        f'zstd level of the chunks (compression zstd), in [{ZSTD_LEVELS[0]}, {ZSTD_LEVELS[1]}]; '
        f'{DEFAULT_ZSTD_LEVEL} as rosbag2, {MCAP_PYTHON_ZSTD_LEVEL} as mcap-python.',
        ParameterType.PARAMETER_INTEGER,
        integer_range=[IntegerRange(from_value=ZSTD_LEVELS[0], to_value=ZSTD_LEVELS[1])])),
    'flush_period': (1.0, _descriptor(
        'Seconds after which a partial chunk is written to disk (bounds the loss on kill -9), '
        'in [0.05, 60].',
        ParameterType.PARAMETER_DOUBLE,
        floating_point_range=[FloatingPointRange(from_value=0.05, to_value=60.0)])),
    'history_depth': (0, _descriptor(
        f'Subscription history depth; 0 = keep_all (never drop). In [0, {MAX_HISTORY_DEPTH}].',
        ParameterType.PARAMETER_INTEGER,
        integer_range=[IntegerRange(from_value=0, to_value=MAX_HISTORY_DEPTH)])),
    'start_paused': (False, _descriptor(
        'Start with recording paused (true or false; as rosbag2\'s --start-paused); the '
        'service ~/set_paused (std_srvs/srv/SetBool) pauses (true) and resumes (false).',
        ParameterType.PARAMETER_BOOL)),
}


def _check_topic_list(name: str, value: Sequence[str]) -> List[str]:
    topics = [str(t) for t in value]
    for topic in topics:
        if not _TOPIC_RE.match(topic) or '//' in topic:
            raise RecorderConfigError(
                f"parameter '{name}': {topic!r} is not an absolute topic name "
                "(allowed: a list of names like '/lie_regulator/attitude')")
    return topics


def _topic_is_hidden(name: str) -> bool:
    return any(token.startswith('_') for token in name.split('/') if token)


class Recorder(Node):
    """
    The recorder node; also the in-process API (one executor with other nodes).

    Example::

        rec = Recorder(bag_path='runs/test', context=ctx)
        executor.add_node(rec)
        ...  # spin
        meta = rec.close()       # finalises the bag; rec.destroy_node() also closes it

    Keyword arguments override the parameters of the same name (see :data:`PARAMETERS`).
    """

    def __init__(self, *, bag_path: Optional[str] = None, topics: Optional[Sequence[str]] = None,
                 exclude_topics: Optional[Sequence[str]] = None,
                 poll_period: Optional[float] = None, chunk_size: Optional[int] = None,
                 compression: Optional[str] = None, zstd_level: Optional[int] = None,
                 flush_period: Optional[float] = None, history_depth: Optional[int] = None,
                 start_paused: Optional[bool] = None,
                 custom_data: Optional[Dict[str, str]] = None, tap: Sequence[Node] = (),
                 node_name: str = NODE_NAME,
                 namespace: Optional[str] = None, context: Optional[Context] = None,
                 parameter_overrides: Optional[List[Parameter]] = None,
                 cli_args: Optional[List[str]] = None) -> None:
        """
        Declare and validate the parameters, open the bag and start polling the graph.

        :param custom_data: extra ``custom_data`` entries of the bag metadata (str -> str),
            e.g. the scenario a loop ran with (the demo stores it, see docs/bags.md).
        :param tap: nodes of this process whose publishers are tapped (:meth:`tap`).
        :raises RecorderConfigError: for an invalid parameter (the node is destroyed).
        :raises FileExistsError: if ``bag_path`` already holds a bag.
        """
        given = {'bag_path': bag_path, 'topics': topics, 'exclude_topics': exclude_topics,
                 'poll_period': poll_period, 'chunk_size': chunk_size,
                 'compression': compression, 'zstd_level': zstd_level,
                 'flush_period': flush_period,
                 'history_depth': history_depth, 'start_paused': start_paused}
        overrides = list(parameter_overrides or [])
        for name, value in given.items():
            if value is not None:
                if isinstance(value, (list, tuple)):
                    value = Parameter(name, Parameter.Type.STRING_ARRAY, [str(v) for v in value])
                else:
                    value = Parameter(name, value=value)
                overrides.append(value)
        super().__init__(node_name, namespace=namespace, context=context,
                         parameter_overrides=overrides, cli_args=cli_args)
        self._lock = threading.Lock()
        self._writer: Optional[BagWriter] = None
        self._subs: Dict[str, Any] = {}
        self._tap_nodes: set = set()                     # (namespace, name) of tapped nodes
        self._tap_candidates: Dict[str, List[Any]] = {}  # topic -> their publishers
        # topic -> [(publisher, its own instance-level publish or None, the tap)]
        self._tapped: Dict[str, List[Any]] = {}
        self._warned: set = set()
        self._dropped = 0
        self._paused = False
        self._skipped_paused = 0
        try:
            self._config = self._read_parameters()
            cfg = self._config
            self._writer = BagWriter(
                cfg['bag_path'], chunk_size=cfg['chunk_size'], compression=cfg['compression'],
                zstd_level=cfg['zstd_level'], flush_period=cfg['flush_period'],
                custom_data={'recorder': 'lie_regulator_ros.recorder_node',
                             **{str(k): str(v) for k, v in (custom_data or {}).items()}})
        except BaseException:
            super().destroy_node()
            raise
        self.get_logger().info(f"Recording to '{self._writer.path}'")
        self._poll_timer = self.create_timer(cfg['poll_period'], self.poll_graph)
        self._flush_timer = self.create_timer(cfg['flush_period'] / 2.0, self._maybe_flush)
        self._pause_service = self.create_service(SetBool, '~/set_paused', self._on_set_paused)
        if cfg['start_paused']:
            self.pause()
        self.tap(tap)

    # -- parameters ----------------------------------------------------------------------
    def _read_parameters(self) -> Dict[str, Any]:
        values: Dict[str, Any] = {}
        for name, (default, descriptor) in PARAMETERS.items():
            try:
                if descriptor.type == ParameterType.PARAMETER_STRING_ARRAY:
                    param = self.declare_parameter(
                        name, Parameter.Type.STRING_ARRAY, descriptor)
                    value = param.value
                    if value is None:
                        value = list(default)
                else:
                    value = self.declare_parameter(name, default, descriptor).value
            except ParameterException as err:
                raise RecorderConfigError(
                    f"parameter '{name}': {err} (allowed: {descriptor.description})") from None
            except (TypeError, ValueError) as err:
                raise RecorderConfigError(
                    f"parameter '{name}': {err} (allowed: {descriptor.description})") from None
            values[name] = value
        return self._validate(values)

    @staticmethod
    def _validate(values: Dict[str, Any]) -> Dict[str, Any]:
        out = dict(values)
        out['bag_path'] = str(values['bag_path'] or default_bag_path())
        if values['compression'] not in COMPRESSIONS:
            raise RecorderConfigError(
                f"parameter 'compression': {values['compression']!r} is not allowed "
                f"(allowed: {', '.join(sorted(COMPRESSIONS))})")
        checks = (('poll_period', 0.01, 60.0), ('flush_period', 0.05, 60.0),
                  ('chunk_size', MIN_CHUNK_SIZE, MAX_CHUNK_SIZE),
                  ('zstd_level', ZSTD_LEVELS[0], ZSTD_LEVELS[1]),
                  ('history_depth', 0, MAX_HISTORY_DEPTH))
        for name, low, high in checks:
            if not low <= values[name] <= high:
                raise RecorderConfigError(
                    f"parameter '{name}': {values[name]!r} out of range "
                    f'(allowed: [{low}, {high}])')
        out['topics'] = _check_topic_list('topics', values['topics'])
        out['exclude_topics'] = _check_topic_list('exclude_topics', values['exclude_topics'])
        return out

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
        return sorted(self._tapped)

    @property
    def recorded_topics(self) -> List[str]:
        """Return every topic recorded so far (subscribed or tapped)."""
        return sorted(set(self._subs) | set(self._tapped))

    def tap(self, nodes: Sequence[Node]) -> None:
        """
        Record the selected topics that `nodes` (this process) publish by tapping publish.

        Call before the nodes publish (or pass them to the constructor): a topic already
        subscribed to stays a subscription.  See the module docstring for the rules.
        """
        for node in nodes:
            self._tap_nodes.add((node.get_namespace(), node.get_name()))
            for pub in node.publishers:
                if self.wants(pub.topic_name) and pub.topic_name not in self._subs:
                    self._tap_candidates.setdefault(pub.topic_name, []).append(pub)
        self.poll_graph()

    def _tap_state(self, name: str, endpoints: Sequence[Any]) -> str:
        """Return 'tap', 'subscribe' or 'wait' (the graph does not show every tapped one)."""
        candidates = self._tap_candidates.get(name)
        if not candidates:
            return 'subscribe'
        foreign = [e for e in endpoints
                   if (e.node_namespace, e.node_name) not in self._tap_nodes]
        if foreign or len(endpoints) > len(candidates):
            return 'subscribe'
        return 'tap' if len(endpoints) == len(candidates) else 'wait'

    def _tap_topic(self, name: str, type_name: str, endpoints: Sequence[Any]) -> None:
        if self._register(name, type_name, endpoints) is None:
            return
        write = self._writer.channel_writer(name)
        use_clock = self.get_parameter('use_sim_time').value
        clock = self.get_clock()

        def record(msg: Any) -> None:
            try:
                write(msg if type(msg) is bytes else serialize_message(msg),
                      clock.now().nanoseconds if use_clock else time.time_ns())
            except ValueError:
                self._dropped += 1         # published after close(): nothing to write to

        taps = []
        for pub in self._tap_candidates[name]:
            publish = pub.publish
            own = vars(pub).get('publish')      # an instance-level wrapper (e.g. faults)
            if use_clock:
                def tapped(msg: Any, _publish: Any = publish) -> None:
                    _publish(msg)
                    record(msg)
            else:   # the system clock: the bag writer's own tap
                tapped = self._writer.tap(name, publish, record)
            taps.append((pub, own, tapped))
        self._tapped[name] = taps
        self._install_taps(name, not self._paused)
        self.get_logger().info(f"Tapped topic '{name}' ({len(taps)} in-process publishers)")

    def _install_taps(self, name: str, on: bool) -> None:
        """Put the taps of `name` in its publishers (on) or give them their publish back."""
        for pub, own, tapped in self._tapped.get(name, ()):
            installed = vars(pub).get('publish') is tapped
            if on and not installed:
                pub.publish = tapped
            elif not on and installed:
                if own is None:
                    del pub.publish         # the class's publish again
                else:
                    pub.publish = own

    def _untap(self, name: str) -> None:
        self._install_taps(name, False)
        self._tapped.pop(name, None)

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
        """
        Stop writing messages until :meth:`resume`; the bag stays open.

        Tapped publishers get their own publish back (they cost nothing while paused);
        subscriptions stay (their matches and QoS too) and drop what they receive.
        """
        self._paused = True
        for name in self._tapped:
            self._install_taps(name, False)

    def resume(self) -> None:
        """Write messages again (after :meth:`pause`); does nothing once closed."""
        if self._writer is None or self._writer.closed:
            return
        self._paused = False
        for name in self._tapped:
            self._install_taps(name, True)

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
        if self._config['topics']:
            return topic in self._config['topics'] or topic in ALWAYS_RECORDED
        return topic not in self._config['exclude_topics'] and not _topic_is_hidden(topic)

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
            if name in self._tapped:
                endpoints = self.get_publishers_info_by_topic(name)
                if self._tap_state(name, endpoints) != 'subscribe':
                    continue
                self._warn_once(f'untap:{name}', f"a publisher outside the tapped nodes "
                                f"appeared on '{name}': recording it by subscription")
                self._untap(name)
                self._tap_candidates.pop(name, None)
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
        state = self._tap_state(name, endpoints)
        if state == 'wait':
            return
        if state == 'tap':
            self._tap_topic(name, type_name, endpoints)
            return
        msg_cls = self._register(name, type_name, endpoints)
        if msg_cls is None:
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
        offers = qos_mod.profiles_from_endpoints(endpoints)
        hashes = {type_hash_string(e.topic_type_hash) for e in endpoints} - {''}
        if len(hashes) > 1:
            self._warn_once(f'hash:{name}', f"type description hashes for topic '{name}' "
                            f'conflict: {sorted(hashes)}; storing none')
        type_hash = hashes.pop() if len(hashes) == 1 else ''
        for policy in qos_mod.mixed_offers(offers):
            self._warn_once(f'mixed:{name}:{policy}', f"publishers on '{name}' offer mixed "
                            f'{policy}; subscribing with the least strict one')
        definition = get_message_definition(type_name)
        if not definition.text:
            self._warn_once(f'def:{type_name}', 'no message definition found for '
                            f"'{type_name}'; recording '{name}' with an empty schema")
        self._writer.add_topic(name, type_name, offers, type_hash, definition=definition)
        return msg_cls

    def _check_new_offers(self, name: str) -> None:
        sub = self._subs[name]
        if sub.qos_profile.reliability != ReliabilityPolicy.RELIABLE:
            return
        for endpoint in self.get_publishers_info_by_topic(name):
            if endpoint.qos_profile.reliability != ReliabilityPolicy.RELIABLE:
                self._warn_once(f'newqos:{name}', f"a new best-effort publisher on '{name}' "
                                'is incompatible with the reliable subscription; its '
                                'messages are not recorded')

    def _make_callback(self, topic: str) -> MessageInfoCallback:
        """Return the raw subscription's callback(data, info): one message per call."""
        write = self._writer.write
        use_clock = self.get_parameter('use_sim_time').value
        clock = self.get_clock()

        def callback(data: bytes, info: Dict[str, Any]) -> None:
            if self._paused:
                self._skipped_paused += 1
                return
            received = info.get('received_timestamp') or 0
            if use_clock or received <= 0:
                received = clock.now().nanoseconds
            try:
                write(topic, data, received, info.get('source_timestamp') or received)
            except ValueError:
                self._dropped += 1  # a message taken after close(): nothing to write to

        return MessageInfoCallback(callback)

    def _maybe_flush(self) -> None:
        if self._writer is not None:
            self._writer.maybe_flush()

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
                for name in list(self._tapped):
                    self._untap(name)
                for sub in list(self._subs.values()):
                    self.destroy_subscription(sub)
                self.destroy_timer(self._poll_timer)
                self.destroy_timer(self._flush_timer)
                meta = self._writer.close()
                self.get_logger().info(
                    f"Closed bag '{self._writer.path}': {meta.message_count} messages on "
                    f'{len(meta.topics)} topics')
                return meta
            return self._writer.metadata()

    def destroy_node(self) -> None:
        """Close the bag, then destroy the node."""
        self.close()
        super().destroy_node()


def _build_parser() -> argparse.ArgumentParser:
    lines = ['ROS parameters (--ros-args -p name:=value):']
    for name, (default, descriptor) in PARAMETERS.items():
        lines.append(f'  {name} (default {default!r}): {descriptor.description}')
    parser = argparse.ArgumentParser(
        prog='recorder_node', formatter_class=argparse.RawDescriptionHelpFormatter,
        description='Record ROS topics (raw CDR) into a rosbag2-compatible MCAP bag. '
                    'SIGINT/SIGTERM close the bag; after kill -9 run '
                    '`lie-regulator bag-recover BAG`.',
        epilog='\n'.join(lines))
    parser.add_argument('-o', '--output', help='bag directory (parameter bag_path)')
    parser.add_argument('--topics', nargs='+', metavar='TOPIC',
                        help='topics to record (parameter topics)')
    parser.add_argument('--compression', choices=sorted(COMPRESSIONS),
                        help='chunk compression (parameter compression)')
    parser.add_argument('--executor', choices=EXECUTORS, default=DEFAULT_EXECUTOR,
                        help=f'rclpy executor (default {DEFAULT_EXECUTOR}: it takes and '
                             'dispatches each message without rebuilding a wait set)')
    return parser


def _drain(executor: Executor, recorder: Recorder, quiet: float = 0.1,
           limit: float = 2.0) -> None:
    """Take the messages already delivered: spin until ``quiet`` s pass without one (<= limit)."""
    deadline = time.monotonic() + limit
    last_count, last_change = recorder.message_count, time.monotonic()
    while time.monotonic() < deadline and time.monotonic() - last_change < quiet:
        executor.spin_once(timeout_sec=0.01)
        if recorder.message_count != last_count:
            last_count, last_change = recorder.message_count, time.monotonic()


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
    kwargs: Dict[str, Any] = {}
    if options.output:
        kwargs['bag_path'] = options.output
    if options.topics:
        kwargs['topics'] = options.topics
    if options.compression:
        kwargs['compression'] = options.compression

    configure_fastdds_reader_limits()
    context = Context()
    recorder = None
    executor = None
    with SignalStop() as stop:
        rclpy.init(args=['recorder_node'] + argv[ros_start:], context=context,
                   signal_handler_options=SignalHandlerOptions.NO)
        try:
            try:
                recorder = Recorder(context=context, **kwargs)
            except (RecorderConfigError, FileExistsError, OSError) as err:
                print(f'recorder_node: error: {err}', file=sys.stderr)
                return 2
            executor = make_executor(context, options.executor)
            executor.add_node(recorder)
            spin_until(executor, lambda: stop.is_set() or not context.ok())
            if context.ok():
                _drain(executor, recorder)
            return 0
        finally:
            close(executor, [recorder] if recorder is not None else [], context)


if __name__ == '__main__':
    sys.exit(main())
