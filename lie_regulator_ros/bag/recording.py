"""
What the recorder records and with which options: ROS-free, so that it is tested without rclpy.

* :data:`OPTIONS`, the recorder's parameters (name, default, type, range, description): the
  one table that ``recorder_node`` declares as ROS parameters, prints in ``--help`` and
  validates with :func:`validate_options`, whose errors name the parameter and the allowed
  values;
* :class:`TopicSelection`, which topics a recording takes (the ``topics`` /
  ``exclude_topics`` rules, rosbag2's defaults: hidden topics and ``/rosout``,
  ``/parameter_events`` left out, ``/clock`` and ``/diagnostics`` always in);
* :func:`configure_fastdds_reader_limits`, the Fast DDS reader profile that keeps a burst
  the recorder cannot take at once queued instead of dropped;
* :func:`topic_entry`, what the bag stores of a topic from its publishers' endpoints, and
  the CDR layout with which the recorder removes the DDS padding of received payloads
  (:mod:`.padding`);
* :func:`open_bag`, the recorder's bag writer from the options;
* :func:`default_bag_path`, ``runs/<UTC timestamp>``.
"""

from dataclasses import dataclass
import datetime
import os
from pathlib import Path
import re
import tempfile
import time
from typing import Any, Callable, Dict, List, Mapping, MutableMapping, Optional, Sequence
from typing import Tuple

from lie_regulator_ros.bag import qos as qos_mod
from lie_regulator_ros.bag.msgdefs import get_message_definition
from lie_regulator_ros.bag.msgdefs import MessageDefinition
from lie_regulator_ros.bag.padding import CdrLayout
from lie_regulator_ros.bag.padding import layout_for
from lie_regulator_ros.bag.rostypes import type_hash_string
from lie_regulator_ros.bag.writer import BagWriter
from lie_regulator_ros.bag.writer import COMPRESSIONS
from lie_regulator_ros.bag.writer import DEFAULT_ZSTD_LEVEL
from lie_regulator_ros.bag.writer import MAX_CHUNK_SIZE
from lie_regulator_ros.bag.writer import MCAP_PYTHON_ZSTD_LEVEL
from lie_regulator_ros.bag.writer import MIN_CHUNK_SIZE
from lie_regulator_ros.bag.writer import REORDER_WINDOWS
from lie_regulator_ros.bag.writer import ZSTD_LEVELS

#: Recorded whenever a ``topics`` list is given (as ``ros2 bag record`` records /clock).
ALWAYS_RECORDED = ('/clock', '/diagnostics')
DEFAULT_EXCLUDE = ('/rosout', '/parameter_events')
MAX_HISTORY_DEPTH = 100000
_TOPIC_RE = re.compile(r'^/[A-Za-z0-9_~{}/]*$')


class RecorderConfigError(ValueError):
    """A recorder parameter has an invalid value (the message names it and the allowed ones)."""


@dataclass(frozen=True)
class Option:
    """
    One recorder parameter: kind is 'string', 'string_array', 'double', 'integer' or 'bool'.

    ``low``/``high`` bound a number (inclusive), ``choices`` a string; the node declares it
    read-only with these as its descriptor's ranges.
    """

    name: str
    default: Any
    kind: str
    description: str
    low: Optional[float] = None
    high: Optional[float] = None
    choices: Tuple[str, ...] = ()


OPTIONS: Tuple[Option, ...] = (
    Option('bag_path', '', 'string',
           "Output bag directory (created; must not hold a bag). '' = runs/<UTC timestamp>."),
    Option('topics', (), 'string_array',
           'Topics to record. [] = every published topic except exclude_topics and hidden '
           'topics; otherwise these topics plus /clock and /diagnostics.'),
    Option('exclude_topics', DEFAULT_EXCLUDE, 'string_array',
           'Topics never recorded when topics is [].'),
    Option('poll_period', 0.2, 'double',
           'Seconds between two polls of the ROS graph for new topics, in [0.01, 60].',
           0.01, 60.0),
    Option('chunk_size', 1024 * 1024, 'integer',
           f'Uncompressed MCAP chunk size in bytes, in [{MIN_CHUNK_SIZE}, {MAX_CHUNK_SIZE}].',
           MIN_CHUNK_SIZE, MAX_CHUNK_SIZE),
    Option('compression', 'zstd', 'string',
           'MCAP chunk compression: one of ' + ', '.join(sorted(COMPRESSIONS)) + '.',
           choices=tuple(sorted(COMPRESSIONS))),
    Option('zstd_level', DEFAULT_ZSTD_LEVEL, 'integer',
           f'zstd level of the chunks (compression zstd), in [{ZSTD_LEVELS[0]}, '
           f'{ZSTD_LEVELS[1]}]; {DEFAULT_ZSTD_LEVEL} as rosbag2, {MCAP_PYTHON_ZSTD_LEVEL} as '
           'mcap-python.', *ZSTD_LEVELS),
    Option('flush_period', 1.0, 'double',
           'Seconds after which a partial chunk is written to disk (bounds the loss on '
           'kill -9), in [0.05, 60].', 0.05, 60.0),
    Option('reorder_window', 0.5, 'double',
           'Seconds of log time a message is held so that messages of other topics that '
           'arrive later with older log times are written before it (the file in log-time '
           'order); 0 = write as received. Adds to the kill -9 loss bound. In [0, 10].',
           *REORDER_WINDOWS),
    Option('history_depth', 0, 'integer',
           f'Subscription history depth; 0 = keep_all (never drop). In [0, '
           f'{MAX_HISTORY_DEPTH}].', 0, MAX_HISTORY_DEPTH),
    Option('start_paused', False, 'bool',
           "Start with recording paused (true or false; as rosbag2's --start-paused); the "
           'service ~/set_paused (std_srvs/srv/SetBool) pauses (true) and resumes (false).'),
)


def validate_options(values: Mapping[str, Any]) -> Dict[str, Any]:
    """
    Return the validated recorder options (every :data:`OPTIONS` name; defaults filled in).

    ``bag_path`` '' becomes :func:`default_bag_path`; topic lists become lists of absolute
    names.  Raises RecorderConfigError "parameter '<name>': <value> ... (allowed: ...)".
    """
    out: Dict[str, Any] = {}
    for option in OPTIONS:
        value = values.get(option.name)
        value = option.default if value is None else value
        if option.choices and value not in option.choices:
            raise RecorderConfigError(
                f"parameter '{option.name}': {value!r} is not allowed "
                f"(allowed: {', '.join(option.choices)})")
        if option.low is not None and not option.low <= value <= option.high:
            raise RecorderConfigError(
                f"parameter '{option.name}': {value!r} out of range "
                f'(allowed: [{option.low}, {option.high}])')
        if option.kind == 'string_array':
            value = _check_topic_list(option.name, value)
        out[option.name] = value
    out['bag_path'] = str(out['bag_path'] or default_bag_path())
    return out


def help_lines() -> List[str]:
    """Return the ``--help`` lines of the recorder's ROS parameters."""
    return ['ROS parameters (--ros-args -p name:=value):'] + [
        f'  {o.name} (default {_shown(o.default)!r}): {o.description}' for o in OPTIONS]


def _shown(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def _check_topic_list(name: str, value: Sequence[str]) -> List[str]:
    topics = [str(t) for t in value]
    for topic in topics:
        if not _TOPIC_RE.match(topic) or '//' in topic:
            raise RecorderConfigError(
                f"parameter '{name}': {topic!r} is not an absolute topic name "
                "(allowed: a list of names like '/lie_regulator/attitude')")
    return topics


class TopicSelection:
    """
    Which topics a recording takes, from the ``topics`` and ``exclude_topics`` options.

    An empty ``topics`` takes every topic except ``exclude`` and hidden ones (a name token
    starting with '_', as rosbag2); a non-empty one takes those plus :data:`ALWAYS_RECORDED`.
    """

    def __init__(self, topics: Sequence[str], exclude: Sequence[str]) -> None:
        """Select `topics` (all if empty) minus `exclude`."""
        self.topics = frozenset(topics)
        self.exclude = frozenset(exclude)

    def wants(self, topic: str) -> bool:
        """Return True if `topic` is recorded."""
        if self.topics:
            return topic in self.topics or topic in ALWAYS_RECORDED
        return topic not in self.exclude and not any(
            token.startswith('_') for token in topic.split('/') if token)


@dataclass(frozen=True)
class TopicEntry:
    """
    What the bag stores of a topic: its publishers' offered QoS, type hash and definition.

    ``layout`` is the definition's CDR layout (None without a ``ros2msg`` definition), which
    :func:`~lie_regulator_ros.bag.padding.strip_padding` needs to tell the DDS padding at
    the end of a received payload from data.  ``warnings`` are (key, text) pairs the
    recorder logs once per key: conflicting type hashes (none stored), mixed
    reliability/durability offers (the least strict one is subscribed with), no message
    definition (an empty schema, as rosbag2).
    """

    offers: List[Dict[str, Any]]
    type_hash: str
    definition: MessageDefinition
    warnings: List[Tuple[str, str]]
    layout: Optional[CdrLayout] = None


def topic_entry(name: str, type_name: str, endpoints: Sequence[Any]) -> TopicEntry:
    """Return the :class:`TopicEntry` of `name` from its publishers' endpoint infos."""
    warnings = []
    offers = qos_mod.profiles_from_endpoints(endpoints)
    hashes = {type_hash_string(e.topic_type_hash) for e in endpoints} - {''}
    if len(hashes) > 1:
        warnings.append((f'hash:{name}', f"type description hashes for topic '{name}' "
                                         f'conflict: {sorted(hashes)}; storing none'))
    for policy in qos_mod.mixed_offers(offers):
        warnings.append((f'mixed:{name}:{policy}', f"publishers on '{name}' offer mixed "
                                                   f'{policy}; subscribing with the least '
                                                   'strict one'))
    definition = get_message_definition(type_name)
    if not definition.text:
        warnings.append((f'def:{type_name}', 'no message definition found for '
                                             f"'{type_name}'; recording '{name}' with an "
                                             'empty schema'))
    layout = layout_for(type_name, definition.text) if definition.encoding == 'ros2msg' \
        else None
    return TopicEntry(offers, hashes.pop() if len(hashes) == 1 else '', definition, warnings,
                      layout)


def open_bag(options: Mapping[str, Any], custom_data: Optional[Mapping[str, Any]] = None,
             log_clock: Optional[Callable[[], int]] = None) -> BagWriter:
    """
    Open the recorder's bag as the validated `options` (:func:`validate_options`) say.

    `custom_data` is added to the bag's ``custom_data`` (values as str) after
    ``recorder: lie_regulator_ros.recorder_node``; `log_clock` gives the time of the log
    times (ns; the node clock with ``use_sim_time``), default the system clock.
    """
    return BagWriter(
        options['bag_path'], chunk_size=options['chunk_size'],
        compression=options['compression'], zstd_level=options['zstd_level'],
        flush_period=options['flush_period'], reorder_window=float(options['reorder_window']),
        log_clock=log_clock or time.time_ns,
        custom_data={'recorder': 'lie_regulator_ros.recorder_node',
                     **{str(k): str(v) for k, v in (custom_data or {}).items()}})


def default_bag_path(root: str = 'runs') -> str:
    """Return ``<root>/<UTC timestamp>`` (``YYYYmmddTHHMMSSZ``), suffixed if it exists."""
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime('%Y%m%dT%H%M%SZ')
    path = Path(root) / stamp
    index = 1
    while path.exists():
        path = Path(root) / f'{stamp}_{index}'
        index += 1
    return str(path)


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
