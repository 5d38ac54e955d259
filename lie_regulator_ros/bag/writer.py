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
* chunked and compressed (zstd by default, at level 1 as rosbag2's MCAP storage compresses:
  mcap C++ ``CompressionLevel::Default``; mcap-python's writer has its zstd level fixed at
  3, which costs 1.9x the CPU for the same ratio on the loop's messages: see
  :class:`_LevelledMcapWriter`), message/chunk/metadata indexes and a summary at close.

Per message, :class:`_ChunkAppender` packs the Message record header and queues the
record; queued records go into mcap's open chunk in one write, with the chunk index and
statistics kept as ``Writer.add_message`` keeps them (that call costs about 15 Python calls
per message, the recorder's largest cost); the file is byte-identical to one written
through ``add_message`` (test/bag/test_writer.py).  It uses the internals of mcap 1.6 (pinned in
requirements.txt) and is checked when the writer opens: with another mcap layout the
writer uses ``add_message``.

Crash safety: a chunk is closed and written to the OS (no fsync) when it exceeds
``chunk_size`` bytes or when ``flush_period`` seconds have passed since the last flush, so
after ``kill -9`` every message older than about ``flush_period`` is in the file;
:func:`lie_regulator_ros.bag.recover.recover_bag` rebuilds the summary and ``metadata.yaml``.
"""

from importlib import metadata as importlib_metadata
import io
import os
from pathlib import Path
import struct
import threading
import time
import zlib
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
from mcap.opcode import Opcode
from mcap.records import Chunk
from mcap.records import ChunkIndex
from mcap.records import MessageIndex
from mcap.writer import CompressionType
from mcap.writer import IndexType
from mcap.writer import Writer as McapWriter
import zstandard

PROFILE = 'ros2'
COMPRESSIONS = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE}
MIN_CHUNK_SIZE = 1024
#: zstd level of the chunks: 1 as rosbag2 (mcap C++ ``CompressionLevel::Default``).
DEFAULT_ZSTD_LEVEL = 1
ZSTD_LEVELS = (1, 22)
#: mcap-python's own level (``zstandard.compress``): the file is then mcap's, byte for byte.
MCAP_PYTHON_ZSTD_LEVEL = 3
#: Messages between two reads of the flush clock in :meth:`BagWriter.write`.
FLUSH_CHECK_EVERY = 32
MAX_CHUNK_SIZE = 64 * 1024 * 1024
PathLike = Union[str, os.PathLike]
try:        # the compiled record queue (setup.py; LIE_REGULATOR_NATIVE=0 disables it)
    if os.environ.get('LIE_REGULATOR_NATIVE', '1') == '0':
        raise ImportError('LIE_REGULATOR_NATIVE=0')
    from lie_regulator_ros.bag import _mcap_native
except ImportError:
    _mcap_native = None
#: MCAP Message record header: opcode 0x05, record length, channel_id, sequence, log_time,
#: publish_time (the spec's field order, little-endian).
_MESSAGE_HEADER = struct.Struct('<BQHIQQ')
_MESSAGE_OPCODE = 0x05
_MESSAGE_FIXED = 22          # bytes of the record after its length field, without the data


class _LevelledMcapWriter(McapWriter):
    """
    mcap's ``Writer`` with the zstd level of its chunks chosen (mcap 1.6 fixes it at 3).

    ``Writer.__finalize_chunk`` (called by mcap wherever a chunk is closed: full, flush,
    finish) is replaced by mcap 1.6's own code with one change, the zstd call; at level 3
    the file is byte-identical to mcap's (test/bag/test_writer.py).  :meth:`usable` says
    whether mcap's internals are the expected ones; otherwise the plain ``Writer`` is used.
    """

    _INTERNALS = ('chunk_builder', 'statistics', 'compression', 'enable_crcs', 'stream',
                  'record_builder', 'index_types', 'chunk_indices')

    def __init__(self, *args: Any, zstd_level: int, **kwargs: Any) -> None:
        """Create the mcap writer (mcap's arguments) compressing zstd chunks at zstd_level."""
        super().__init__(*args, **kwargs)
        self.zstd_level = zstd_level
        self._zstd = zstandard.ZstdCompressor(level=zstd_level)

    def usable(self) -> bool:
        """Return True if mcap's private attributes and methods this class uses exist."""
        return (all(hasattr(self, f'_Writer__{name}') for name in self._INTERNALS)
                and callable(getattr(McapWriter, '_Writer__finalize_chunk', None))
                and callable(getattr(self, '_Writer__flush', None)))

    def _Writer__finalize_chunk(self) -> None:  # noqa: N802 - mcap's name-mangled method
        builder = self._Writer__chunk_builder
        if not builder or builder.num_messages == 0:
            return
        self._Writer__statistics.chunk_count += 1
        chunk_data = builder.end()
        if self._Writer__compression == CompressionType.ZSTD:
            compression, compressed = 'zstd', self._zstd.compress(chunk_data)
        elif self._Writer__compression == CompressionType.LZ4:
            import lz4.frame
            compression, compressed = 'lz4', lz4.frame.compress(chunk_data)
        else:
            compression, compressed = '', chunk_data
        chunk = Chunk(compression=compression, data=compressed,
                      message_start_time=builder.message_start_time,
                      message_end_time=builder.message_end_time,
                      uncompressed_crc=(zlib.crc32(chunk_data)
                                        if self._Writer__enable_crcs else 0),
                      uncompressed_size=len(chunk_data))
        records, stream = self._Writer__record_builder, self._Writer__stream
        self._Writer__flush()
        chunk_start_offset = stream.tell()
        chunk.write(records)
        index = ChunkIndex(message_start_time=chunk.message_start_time,
                           message_end_time=chunk.message_end_time,
                           chunk_start_offset=chunk_start_offset, chunk_length=records.count,
                           message_index_offsets={}, message_index_length=0,
                           compression=chunk.compression, compressed_size=len(compressed),
                           uncompressed_size=chunk.uncompressed_size)
        self._Writer__flush()
        message_index_start_offset = stream.tell()
        if self._Writer__index_types & IndexType.MESSAGE:
            for channel_id, message_index in builder.message_indices.items():
                index.message_index_offsets[channel_id] = (message_index_start_offset
                                                           + records.count)
                message_index.write(records)
        index.message_index_length = records.count
        self._Writer__flush()
        self._Writer__chunk_indices.append(index)
        builder.reset()


class _PyRecordQueue:
    """
    The queue of MCAP Message records in Python (reference of ``_mcap_native.RecordQueue``).

    ``append(channel_id, log_time, data, publish_time, sequence)`` returns True when the
    chunk (base + queued bytes) exceeds chunk_size; ``take()`` returns (records, {channel:
    packed (log_time, offset) uint64 pairs}, count, min log_time, max log_time, {channel:
    count}) and empties the queue; ``base`` is the chunk offset of the queued records.
    """

    def __init__(self, chunk_size: int) -> None:
        self.chunk_size = chunk_size
        self.base = 0
        self._parts: list = []
        self._entries: list = []        # (channel_id, log_time, offset in the queue)
        self._len = 0

    @property
    def pending(self) -> int:
        """Return the number of queued messages."""
        return len(self._entries)

    def append(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
               sequence: int) -> bool:
        """Queue one record; return True if the chunk is full."""
        size = len(data)
        self._parts += (_MESSAGE_HEADER.pack(_MESSAGE_OPCODE, _MESSAGE_FIXED + size,
                                             channel_id, sequence, log_time, publish_time),
                        data)
        self._entries.append((channel_id, log_time, self._len))
        self._len += _MESSAGE_FIXED + 9 + size
        return self.base + self._len > self.chunk_size

    def take(self) -> tuple:
        """Return and remove the queued records with their index (see the class)."""
        entries, base = self._entries, self.base
        runs: Dict[int, list] = {}
        for channel_id, log_time, offset in entries:
            runs.setdefault(channel_id, []).extend((log_time, base + offset))
        times = [e[1] for e in entries]
        out = (b''.join(self._parts),
               {c: struct.pack(f'<{len(r)}Q', *r) for c, r in runs.items()}, len(entries),
               min(times, default=0), max(times, default=0),
               {c: len(r) // 2 for c, r in runs.items()})
        self.base += self._len
        self._parts, self._entries, self._len = [], [], 0
        return out


class _PackedMessageIndex(MessageIndex):
    """A MessageIndex whose entries are kept packed (uint64 log_time, offset pairs)."""

    def write(self, stream: Any) -> None:
        """Write the record as MessageIndex.write does, from the packed entries."""
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(self.packed))
        stream.write(bytes(self.packed))
        stream.finish_record()


class _ChunkAppender:
    """
    Append Message records to an mcap ``Writer``'s open chunk without ``add_message``.

    Messages go into a record queue (compiled ``_mcap_native.RecordQueue`` or
    :class:`_PyRecordQueue`); :meth:`sync` hands the queued records to mcap's chunk in one
    write and does what ``Writer.add_message`` and ``ChunkBuilder.add_message`` of mcap 1.6
    do per message (message index entries (log_time, offset), the chunk's and the file's
    start and end times, the counts).  The owner calls :meth:`sync` before and
    :meth:`rebase` after any other call on the mcap writer; a chunk that exceeds
    chunk_size is synced and finalised by the writer's own code at the same message as
    ``add_message`` would, so the file is the same byte for byte.  :meth:`attach` returns
    None when the writer's internals are not the expected ones.
    """

    def __init__(self, writer: McapWriter, chunk_size: int, native: bool) -> None:
        self._builder = writer._Writer__chunk_builder
        self._stats = writer._Writer__statistics
        self._finalize = writer._Writer__maybe_finalize_chunk
        queue_type = _mcap_native.RecordQueue if native else _PyRecordQueue
        self.queue = queue_type(chunk_size)
        self.native = native

    @classmethod
    def attach(cls, writer: McapWriter, chunk_size: int,
               native: bool = True) -> Optional['_ChunkAppender']:
        """Return an appender for `writer`, or None if mcap's internals differ."""
        try:
            appender = cls(writer, chunk_size, native and _mcap_native is not None)
            builder, stats = appender._builder, appender._stats
            ok = (callable(appender._finalize)
                  and isinstance(builder.record_writer._buffer, io.BytesIO)
                  and isinstance(builder.message_indices, dict)
                  and all(isinstance(getattr(builder, name), int) for name in (
                      'num_messages', 'message_start_time', 'message_end_time'))
                  and all(isinstance(getattr(stats, name), int) for name in (
                      'message_count', 'message_start_time', 'message_end_time'))
                  and isinstance(stats.channel_message_counts, dict))
        except AttributeError:
            return None
        if not ok:
            return None
        appender.rebase()
        return appender

    def append(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
               sequence: int) -> None:
        """Append one message (as ``Writer.add_message(channel_id, log_time, ...)``)."""
        if self.queue.append(channel_id, log_time, data, publish_time, sequence):
            self.chunk_full()

    def chunk_full(self) -> None:
        """Hand the queue to mcap and finalise the chunk (it exceeds chunk_size)."""
        self.sync()
        self._finalize()
        self.rebase()

    def rebase(self) -> None:
        """Take the chunk's current size as the offset of the next queued record."""
        self.queue.base = self._builder.record_writer._buffer.tell()

    def sync(self) -> None:
        """Move the queued records into mcap's chunk, with their index and statistics."""
        if not self.queue.pending:
            return
        records, runs, n, low, high, counts = self.queue.take()
        builder, stats = self._builder, self._stats
        builder.record_writer._buffer.write(records)
        indices, totals = builder.message_indices, stats.channel_message_counts
        for channel_id, run in runs.items():
            entry = indices.get(channel_id)
            if not isinstance(entry, _PackedMessageIndex):
                entry = indices[channel_id] = _PackedMessageIndex(channel_id=channel_id,
                                                                  records=[])
                entry.packed = bytearray()
            entry.packed += run
            totals[channel_id] += counts[channel_id]
        _add_messages(builder, 'num_messages', n, low, high)
        _add_messages(stats, 'message_count', n, low, high)


def _add_messages(record: Any, count: str, n: int, low: int, high: int) -> None:
    """Count n messages with log times in [low, high] in a chunk builder or statistics."""
    first = getattr(record, count) == 0
    record.message_start_time = low if first else min(record.message_start_time, low)
    record.message_end_time = max(record.message_end_time, high)
    setattr(record, count, getattr(record, count) + n)


def _no_op() -> None:
    """Do nothing (the mcap writer's own add_message needs no sync)."""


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
                 clock: Callable[[], float] = time.monotonic, fast_path: bool = True,
                 native: bool = True, zstd_level: int = DEFAULT_ZSTD_LEVEL) -> None:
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
        :param fast_path: append messages with :class:`_ChunkAppender` (False: mcap's
            ``add_message``; the file is the same).
        :param native: the appender's queue compiled (``_mcap_native``) when it is built.
        :param zstd_level: zstd level of the chunks (``compression: zstd``), in [1, 22];
            default 1 as rosbag2; 3 gives mcap-python's file.
        :raises ValueError: for an out-of-range ``chunk_size``/``flush_period``/``zstd_level``
            or unknown ``compression``.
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
        if isinstance(zstd_level, bool) or not isinstance(zstd_level, int) \
                or not ZSTD_LEVELS[0] <= zstd_level <= ZSTD_LEVELS[1]:
            raise ValueError(f'zstd_level must be an integer in [{ZSTD_LEVELS[0]}, '
                             f'{ZSTD_LEVELS[1]}], got {zstd_level!r}')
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
        options = dict(chunk_size=self.chunk_size, compression=COMPRESSIONS[compression],
                       index_types=IndexType.ALL, repeat_channels=True, repeat_schemas=True,
                       use_chunking=True, use_statistics=True, use_summary_offsets=True)
        self._mcap = _LevelledMcapWriter(self._stream, zstd_level=zstd_level, **options)
        if not self._mcap.usable():
            self._mcap = McapWriter(self._stream, **options)
        #: The zstd level the chunks get (mcap's 3 if its internals are not the expected ones).
        self.zstd_level = getattr(self._mcap, 'zstd_level', MCAP_PYTHON_ZSTD_LEVEL)
        self._mcap.start(profile=PROFILE, library=LIBRARY)
        appender = (_ChunkAppender.attach(self._mcap, self.chunk_size, native)
                    if fast_path else None)
        self._appender = appender
        self._add_message = appender.append if appender is not None else self._mcap.add_message
        #: Called before (sync) and after (rebase) any other call on the mcap writer.
        self._sync: Callable[[], None] = appender.sync if appender is not None else _no_op
        self._rebase: Callable[[], None] = appender.rebase if appender is not None else _no_op
        self._stats = appender._stats if appender is not None else None
        self.fast_path = appender is not None
        self.native = appender is not None and appender.native
        self._schemas: Dict[str, int] = {}
        self._channels: Dict[str, int] = {}
        self._topics: Dict[str, TopicInfo] = {}
        self._counts: Dict[str, int] = {}       # without the fast path (mcap's own counts)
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
            self._sync()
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
            self._rebase()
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
            self._count_message(topic, log_time)

    def channel_writer(self, topic: str) -> Callable[[bytes, int], None]:
        """
        Return ``write(data, time_ns)`` for one registered topic (log = publish time).

        The lean form of :meth:`write` for a caller that already has CDR bytes and an int
        time (the recorder's publisher taps): no argument normalisation, the channel bound.
        """
        channel_id = self._channels[topic]
        lock, append, count = self._lock, self._add_message, self._count_message

        def write(data: bytes, time_ns: int) -> None:
            with lock:
                if self._closed:
                    self._check_open()
                append(channel_id, time_ns, data, time_ns, 0)
                count(topic, time_ns)

        return write

    def tap(self, topic: str, publish: Callable[[Any], None],
            fallback: Callable[[Any], None]) -> Callable[[Any], None]:
        """
        Return ``publish(msg)`` that calls `publish` and records a bytes `msg` on `topic`.

        log time = publish time = the system clock at the call; anything that is not bytes
        goes to ``fallback(msg)`` (e.g. serialise, then :meth:`channel_writer`).  Compiled
        (``_mcap_native.Tap``) with the compiled queue, else a Python function.
        """
        channel_id = self._channels[topic]
        if self.native:
            return _mcap_native.Tap(publish, self._appender.queue, channel_id,
                                    self._chunk_full_locked, fallback)
        write = self.channel_writer(topic)

        def tapped(msg: Any) -> None:
            publish(msg)
            if type(msg) is bytes:
                write(msg, time.time_ns())
            else:
                fallback(msg)

        return tapped

    def _chunk_full_locked(self) -> None:
        with self._lock:
            if not self._closed:
                self._appender.chunk_full()

    def _count_message(self, topic: str, log_time: int) -> None:
        """Count one message (mcap keeps the counts on the fast path); check the flush."""
        self._count += 1
        if self._stats is None:
            self._counts[topic] += 1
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
        self._sync()
        self._mcap.flush()
        self._rebase()
        self._last_flush = self._clock()

    # -- metadata ------------------------------------------------------------------------
    @property
    def message_count(self) -> int:
        """Return the number of messages written so far."""
        with self._lock:
            if self._stats is None:
                return self._count
            self._sync()
            return self._stats.message_count

    @property
    def closed(self) -> bool:
        """Return True once :meth:`close` has run."""
        return self._closed

    def topic_counts(self) -> Dict[str, int]:
        """Return messages written per topic."""
        with self._lock:
            if self._stats is None:
                return dict(self._counts)
            self._sync()
            counts = self._stats.channel_message_counts
            return {name: counts.get(cid, 0) for name, cid in self._channels.items()}

    def metadata(self) -> BagMetadata:
        """Return the bag metadata as of now (``bag_size`` = current MCAP file size)."""
        with self._lock:
            meta = self._meta
            count = self.message_count
            meta.message_count = count
            counts = self.topic_counts()
            for name, topic in self._topics.items():
                topic.message_count = counts[name]
            meta.topics = list(self._topics.values())
            if self._stats is not None and count:
                self._start = self._stats.message_start_time
                self._end = self._stats.message_end_time
            if count:
                meta.starting_time = self._start
                meta.duration = self._end - self._start
            self._file.starting_time = meta.starting_time
            self._file.duration = meta.duration
            self._file.message_count = count
            try:
                meta.bag_size = self.mcap_path.stat().st_size
            except OSError:
                meta.bag_size = 0
            return meta

    def _write_metadata_record(self) -> None:
        self._sync()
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
                self._sync()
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
