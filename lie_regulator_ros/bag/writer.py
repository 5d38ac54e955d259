"""
Write a rosbag2-compatible bag: ``<bag>/<bag>_0.mcap`` plus ``<bag>/metadata.yaml``.

ROS-free (pure Python + ``mcap``). The MCAP file is what rosbag2 Jazzy's
``rosbag2_storage_mcap`` writes:

* header profile ``ros2``;
* one schema per message type: name ``pkg/msg/Type``, encoding ``ros2msg`` and the complete
  ``.msg`` definition (:mod:`.msgdefs`), or an empty schema when no definition is installed;
* one channel per topic: ``message_encoding`` ``cdr``, metadata ``offered_qos_profiles`` (the
  YAML string of ``serialize_rclcpp_qos_vector``) and ``topic_type_hash`` (``RIHS01_...``);
* messages with ``log_time`` = receive time and ``publish_time`` = source time (ns);
* a metadata record ``rosbag2`` with ``serialized_metadata`` written at open and again at
  close (``SequentialWriter::open``/``close`` call ``update_metadata`` both times);
* chunked and compressed (zstd by default), message/chunk/metadata indexes and a summary at
  close.

Crash safety: a chunk is closed and written to the OS (no fsync) when it exceeds
``chunk_size`` bytes or when ``flush_period`` seconds have passed since the last flush, so
after ``kill -9`` every message older than about ``flush_period`` is in the file;
:func:`lie_regulator_ros.bag.recover.recover_bag` rebuilds the summary and ``metadata.yaml``.
"""

from importlib import metadata as importlib_metadata
import os
from pathlib import Path
import threading
import time
from typing import Any, Callable, Dict, Mapping, Optional, Sequence, Union

from lie_regulator_ros.bag import qos as qos_mod
from lie_regulator_ros.bag.metadata import BagMetadata
from lie_regulator_ros.bag.metadata import FileInfo
from lie_regulator_ros.bag.metadata import MAX_TIME_NS
from lie_regulator_ros.bag.metadata import METADATA_FILENAME
from lie_regulator_ros.bag.metadata import ros_distro_from_env
from lie_regulator_ros.bag.metadata import TopicInfo
from lie_regulator_ros.bag.metadata import write_metadata_file
from lie_regulator_ros.bag.msgdefs import get_message_definition
from lie_regulator_ros.bag.msgdefs import MessageDefinition
from mcap.writer import CompressionType
from mcap.writer import IndexType
from mcap.writer import Writer as McapWriter

PROFILE = 'ros2'
COMPRESSIONS = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE}
MIN_CHUNK_SIZE = 1024
#: Messages between two reads of the flush clock in :meth:`BagWriter.write`.
FLUSH_CHECK_EVERY = 32
MAX_CHUNK_SIZE = 64 * 1024 * 1024
PathLike = Union[str, os.PathLike]


def _version(dist: str) -> str:
    try:
        return importlib_metadata.version(dist)
    except importlib_metadata.PackageNotFoundError:
        return 'unknown'


LIBRARY = f'lie_regulator_ros/{_version("lie_regulator_ros")}; mcap-python/{_version("mcap")}'


def default_mcap_name(bag_dir: PathLike) -> str:
    """Return rosbag2's first storage file name for a bag directory: ``<dirname>_0.mcap``."""
    return Path(bag_dir).name + '_0.mcap'


class BagWriter:
    """
    Thread-safe writer of one rosbag2 bag directory with a single MCAP file.

    Usage::

        with BagWriter('runs/demo') as bag:
            bag.add_topic('/x', 'std_msgs/msg/Float64', offered_qos_profiles=[...])
            bag.write('/x', cdr_bytes, log_time=t_ns, publish_time=t_ns)
    """

    def __init__(self, bag_dir: PathLike, *, mcap_name: Optional[str] = None,
                 chunk_size: int = 1024 * 1024, compression: str = 'zstd',
                 flush_period: float = 1.0, custom_data: Optional[Mapping[str, str]] = None,
                 ros_distro: Optional[str] = None,
                 definitions: Optional[Callable[[str], MessageDefinition]] = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        """
        Create the bag directory and the MCAP file and write the header.

        :param bag_dir: bag directory; created (with parents). It must not already contain a
            ``metadata.yaml`` or the MCAP file (rosbag2 refuses to overwrite a bag).
        :param mcap_name: MCAP file name inside the directory (default ``<dirname>_0.mcap``).
        :param chunk_size: bytes of uncompressed records after which a chunk is closed,
            in [1024, 64 MiB].
        :param compression: chunk compression, ``zstd``, ``lz4`` or ``none``.
        :param flush_period: seconds (> 0) after which a partial chunk is closed and written.
        :param custom_data: ``custom_data`` of the metadata (str -> str).
        :param ros_distro: ``ros_distro`` of the metadata (default ``$ROS_DISTRO`` or jazzy).
        :param definitions: type name -> :class:`MessageDefinition` (default: installed files).
        :param clock: monotonic time source in seconds, for the flush period.
        :raises ValueError: for an out-of-range ``chunk_size``/``flush_period`` or unknown
            ``compression``.
        :raises FileExistsError: if the bag already exists.
        """
        if compression not in COMPRESSIONS:
            raise ValueError(f'compression must be one of {sorted(COMPRESSIONS)}, '
                             f'got {compression!r}')
        if not MIN_CHUNK_SIZE <= int(chunk_size) <= MAX_CHUNK_SIZE:
            raise ValueError(f'chunk_size must be in [{MIN_CHUNK_SIZE}, {MAX_CHUNK_SIZE}] '
                             f'bytes, got {chunk_size!r}')
        if not flush_period > 0:
            raise ValueError(f'flush_period must be > 0 s, got {flush_period!r}')
        self.path = Path(bag_dir)
        self.mcap_name = mcap_name or default_mcap_name(self.path)
        self.mcap_path = self.path / self.mcap_name
        if (self.path / METADATA_FILENAME).exists() or self.mcap_path.exists():
            raise FileExistsError(f'bag {str(self.path)!r} already exists; '
                                  'refusing to overwrite it')
        self.path.mkdir(parents=True, exist_ok=True)
        self.compression = compression
        self.chunk_size = int(chunk_size)
        self.flush_period = float(flush_period)
        self._clock = clock
        self._definitions = definitions or get_message_definition
        self._lock = threading.RLock()
        self._stream = open(self.mcap_path, 'xb')
        self._mcap = McapWriter(
            self._stream, chunk_size=self.chunk_size, compression=COMPRESSIONS[compression],
            index_types=IndexType.ALL, repeat_channels=True, repeat_schemas=True,
            use_chunking=True, use_statistics=True, use_summary_offsets=True)
        self._mcap.start(profile=PROFILE, library=LIBRARY)
        self._add_message = self._mcap.add_message
        self._schemas: Dict[str, int] = {}
        self._channels: Dict[str, int] = {}
        self._topics: Dict[str, TopicInfo] = {}
        self._counts: Dict[str, int] = {}
        self._file = FileInfo(path=self.mcap_name)
        self._meta = BagMetadata(
            relative_file_paths=[self.mcap_name], files=[self._file],
            custom_data=dict(custom_data or {}),
            ros_distro=ros_distro if ros_distro is not None else ros_distro_from_env())
        self._start = MAX_TIME_NS
        self._end = 0
        self._count = 0
        self._closed = False
        self._last_flush = clock()
        self._write_metadata_record()
        self._stream.flush()

    # -- topics --------------------------------------------------------------------------
    def add_topic(self, name: str, type_name: str,
                  offered_qos_profiles: Sequence[Mapping[str, Any]] = (),
                  type_description_hash: str = '', serialization_format: str = 'cdr',
                  definition: Optional[MessageDefinition] = None) -> int:
        """
        Register a topic (schema once per type, one channel per topic); idempotent.

        :param name: topic name.
        :param type_name: ``pkg/msg/Type``.
        :param offered_qos_profiles: publishers' offered profiles (dicts, see :mod:`.qos`).
        :param type_description_hash: ``RIHS01_...`` or ``''``.
        :param serialization_format: channel message encoding, ``cdr``.
        :param definition: schema definition (default: looked up from installed files).
        :returns: the MCAP channel id.
        """
        with self._lock:
            self._check_open()
            if name in self._channels:
                return self._channels[name]
            schema_id = self._schemas.get(type_name)
            if schema_id is None:
                definition = definition or self._definitions(type_name)
                schema_id = self._mcap.register_schema(
                    name=type_name, encoding=definition.encoding, data=definition.data)
                self._schemas[type_name] = schema_id
            profiles = [qos_mod.normalize_profile(p) for p in offered_qos_profiles]
            channel_id = self._mcap.register_channel(
                topic=name, message_encoding=serialization_format, schema_id=schema_id,
                metadata={'offered_qos_profiles': qos_mod.dump_profiles(profiles),
                          'topic_type_hash': type_description_hash})
            self._channels[name] = channel_id
            self._counts[name] = 0
            self._topics[name] = TopicInfo(
                name=name, type=type_name, serialization_format=serialization_format,
                offered_qos_profiles=profiles, type_description_hash=type_description_hash)
            return channel_id

    def has_topic(self, name: str) -> bool:
        """Return True if ``name`` was registered with :meth:`add_topic`."""
        return name in self._channels

    # -- messages ------------------------------------------------------------------------
    def write(self, topic: str, data: bytes, log_time: int,
              publish_time: Optional[int] = None, sequence: int = 0) -> None:
        """
        Append one serialised message.

        :param topic: a topic registered with :meth:`add_topic`.
        :param data: serialised (CDR) bytes.
        :param log_time: receive time, ns since the epoch (>= 0).
        :param publish_time: source time in ns (default ``log_time``).
        :param sequence: MCAP sequence number (rosbag2 writes 0).
        :raises KeyError: for an unregistered topic.
        :raises ValueError: if the writer is closed.
        """
        # The recorder's hot path (one call per recorded message): positional calls, int
        # counters, and the flush clock read every FLUSH_CHECK_EVERY messages only.
        if type(log_time) is not int or log_time < 0:
            log_time = max(0, int(log_time))
        if publish_time is None:
            publish_time = log_time
        elif type(publish_time) is not int or publish_time < 0:
            publish_time = max(0, int(publish_time))
        if type(data) is not bytes:
            data = bytes(data)
        with self._lock:
            if self._closed:
                self._check_open()
            self._add_message(self._channels[topic], log_time, data, publish_time,
                              int(sequence))
            self._counts[topic] += 1
            self._count += 1
            if log_time < self._start:
                self._start = log_time
            if log_time > self._end:
                self._end = log_time
            if not self._count % FLUSH_CHECK_EVERY and \
                    self._clock() - self._last_flush >= self.flush_period:
                self._flush_locked()

    def maybe_flush(self) -> bool:
        """Flush if ``flush_period`` has elapsed since the last flush; returns True if it did."""
        with self._lock:
            if self._closed or self._clock() - self._last_flush < self.flush_period:
                return False
            self._flush_locked()
            return True

    def flush(self) -> None:
        """Close the current chunk (if it holds messages) and write it to the OS, no fsync."""
        with self._lock:
            if not self._closed:
                self._flush_locked()

    def _flush_locked(self) -> None:
        self._mcap.flush()
        self._last_flush = self._clock()

    # -- metadata ------------------------------------------------------------------------
    @property
    def message_count(self) -> int:
        """Return the number of messages written so far."""
        return self._count

    @property
    def closed(self) -> bool:
        """Return True once :meth:`close` has run."""
        return self._closed

    def topic_counts(self) -> Dict[str, int]:
        """Return messages written per topic."""
        with self._lock:
            return dict(self._counts)

    def metadata(self) -> BagMetadata:
        """Return the bag metadata as of now (``bag_size`` = current MCAP file size)."""
        with self._lock:
            meta = self._meta
            meta.message_count = self._count
            for name, topic in self._topics.items():
                topic.message_count = self._counts[name]
            meta.topics = list(self._topics.values())
            if self._count:
                meta.starting_time = self._start
                meta.duration = self._end - self._start
            self._file.starting_time = meta.starting_time
            self._file.duration = meta.duration
            self._file.message_count = self._count
            try:
                meta.bag_size = self.mcap_path.stat().st_size
            except OSError:
                meta.bag_size = 0
            return meta

    def _write_metadata_record(self) -> None:
        self._mcap.add_metadata('rosbag2', {'serialized_metadata': self.metadata().serialize()})

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f'bag {str(self.path)!r} is closed')

    def close(self) -> BagMetadata:
        """
        Finish the MCAP (last chunk, metadata record, indexes, summary), write metadata.yaml.

        Idempotent; returns the final metadata.
        """
        with self._lock:
            if self._closed:
                return self.metadata()
            try:
                self._mcap.flush()
                self._write_metadata_record()
                self._mcap.finish()
                self._stream.flush()
                os.fsync(self._stream.fileno())
            finally:
                self._stream.close()
                self._closed = True
            meta = self.metadata()
            write_metadata_file(self.path, meta)
            return meta

    def __enter__(self) -> 'BagWriter':
        """Return self."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Close the bag."""
        self.close()
