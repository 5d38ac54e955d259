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
  mcap C++ ``CompressionLevel::Default``), message/chunk/metadata indexes, statistics and
  summary offsets at close.

The file is laid out by :class:`McapFile`, built on mcap's public record classes
(``mcap.records``, serialised through ``mcap.data_stream.RecordBuilder``): the records, their
order and their offsets are those of ``mcap.writer.Writer`` with the options used here, so
that at zstd level 3 (mcap-python's fixed level) the file is mcap's byte for byte
(test/bag/test_writer.py).  It exists because ``mcap.writer.Writer`` has no zstd level to
choose and builds a ``Message`` object and about 15 Python calls per message, the recorder's
largest cost.  Here a message is queued as one tuple (:meth:`BagWriter.tap` is the
recorder's per-message path: the publish call, the clock, the queue) and the queue is packed
into the open chunk every :data:`BATCH_MESSAGES` messages, one Message record (the MCAP
spec's layout) and one index entry each.

Log-time order: with ``reorder_window`` > 0 the queued messages pass through a
:class:`ReorderWindow` before they are packed, which holds them until the newest log time
seen (or the log clock) is more than the window past them and releases them sorted by log
time, so that the chunks of a recording hold their messages in log-time order and do not
overlap in time, although a recorder's callbacks run topic by topic and not in receive
order.  A message older than what was already released is still written (at once, out of
order) and counted (:attr:`BagWriter.late_messages`).

Crash safety: a chunk is closed and written to the OS (no fsync) when it exceeds
``chunk_size`` bytes or when ``flush_period`` seconds have passed since the last flush
(checked every :data:`BATCH_MESSAGES` messages and by :meth:`BagWriter.maybe_flush`, which
the recorder calls from a timer), so after ``kill -9`` every message older than about
``flush_period`` + ``reorder_window`` is in the file;
:func:`lie_regulator_ros.bag.recover.recover_bag` rebuilds the summary and ``metadata.yaml``.
"""

from array import array
from bisect import bisect_left, bisect_right
from importlib import metadata as importlib_metadata
from itertools import chain
from operator import itemgetter
import os
from pathlib import Path
import struct
import sys
import threading
import time
import zlib
from typing import Any, BinaryIO, Callable, Dict, List, Mapping, Optional, Sequence, Union

from lie_regulator_ros.bag import qos as qos_mod
from lie_regulator_ros.bag.metadata import BagMetadata
from lie_regulator_ros.bag.metadata import FileInfo
from lie_regulator_ros.bag.metadata import METADATA_FILENAME
from lie_regulator_ros.bag.metadata import ros_distro_from_env
from lie_regulator_ros.bag.metadata import TopicInfo
from lie_regulator_ros.bag.metadata import write_metadata_file
from lie_regulator_ros.bag.msgdefs import get_message_definition
from lie_regulator_ros.bag.msgdefs import MessageDefinition
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import Channel
from mcap.records import Chunk
from mcap.records import ChunkIndex
from mcap.records import DataEnd
from mcap.records import Footer
from mcap.records import Header
from mcap.records import McapRecord
from mcap.records import Metadata
from mcap.records import MetadataIndex
from mcap.records import Schema
from mcap.records import Statistics
from mcap.records import SummaryOffset
import zstandard

try:        # lz4 chunks only (compression 'lz4'); requirements.txt pins it
    import lz4.frame as lz4_frame
except ImportError:
    lz4_frame = None

PROFILE = 'ros2'
#: compression name -> the Chunk record's ``compression`` string.
COMPRESSIONS = {'zstd': 'zstd', 'lz4': 'lz4', 'none': ''}
MIN_CHUNK_SIZE = 1024
#: zstd level of the chunks: 1 as rosbag2 (mcap C++ ``CompressionLevel::Default``).
DEFAULT_ZSTD_LEVEL = 1
ZSTD_LEVELS = (1, 22)
#: mcap-python's own level (``zstandard.compress``): the file is then mcap's, byte for byte.
MCAP_PYTHON_ZSTD_LEVEL = 3
#: Queued messages after which the writer packs them into the chunk and reads the flush clock.
BATCH_MESSAGES = 256
MAX_CHUNK_SIZE = 64 * 1024 * 1024
#: Allowed reorder window in seconds (0 = packed in arrival order).
REORDER_WINDOWS = (0.0, 10.0)
PathLike = Union[str, os.PathLike]
#: The MCAP spec's magic, at the start and at the end of a file.
MCAP_MAGIC = b'\x89MCAP0\r\n'
_UINT32_MAX, _UINT64_MAX = 2**32 - 1, 2**64 - 1
#: MCAP Message record header: opcode 0x05, record length, channel_id, sequence, log_time,
#: publish_time (the spec's field order, little-endian), then the data.
_MESSAGE_HEADER = struct.Struct('<BQHIQQ')
_MESSAGE_FIXED = 22          # bytes of the record after its length field, without the data
_FOOTER_START = struct.Struct('<BQQQ')  # the Footer's fields covered by the summary CRC


_LOG_TIME = itemgetter(1)        # the log time of a queued message tuple


class ReorderWindow:
    """
    A bounded reorder buffer: queued messages in, the same messages out in log-time order.

    Messages are the writer's queue tuples ``(channel_id, log_time, publish_time, sequence,
    data)``.  :meth:`push` takes a batch in arrival order and holds it; :meth:`release`
    returns, sorted by log time (ties in arrival order), every held message whose log time
    is at most ``max(newest log time seen, now_ns) - window_ns``, and :meth:`release_all`
    everything.  The released log times therefore never go back, except for a message that
    arrives older than one already released: it is released at the next call, out of
    order, and counted in :attr:`late` (:attr:`worst_late_ns`: how far back).  Nothing is
    ever dropped.

    The held messages are kept as the sorted batches they arrived in (one C-level sort per
    batch, none per message); a release cuts each batch at the cut-off and merges the parts
    with one sort.  Memory: the messages of one window.  Not thread-safe (the writer calls
    it under its lock).
    """

    def __init__(self, window_ns: int) -> None:
        """Hold messages until the log time is more than `window_ns` (>= 0) past them."""
        if window_ns < 0:
            raise ValueError(f'window_ns must be >= 0, got {window_ns!r}')
        self.window_ns = int(window_ns)
        self._runs: List[list] = []
        # True while the runs' first log times never decrease (an in-order stream): a
        # release then stops at the first run it keeps whole.
        self._ordered_runs = True
        #: Messages held now.
        self.held = 0
        #: Newest log time pushed (-1 before the first message).
        self.newest = -1
        #: Newest log time released (-1 before the first release).
        self.released_until = -1
        #: Messages that arrived older than a message already released.
        self.late = 0
        #: The largest of (newest released log time - a late message's log time), ns.
        self.worst_late_ns = 0

    def push(self, batch: list) -> None:
        """Hold `batch` (a list the window then owns; sorted in place by log time)."""
        if not batch:
            return
        batch.sort(key=_LOG_TIME)
        if batch[-1][1] > self.newest:
            self.newest = batch[-1][1]
        if batch[0][1] < self.released_until:
            self.late += bisect_left(batch, self.released_until, key=_LOG_TIME)
            self.worst_late_ns = max(self.worst_late_ns, self.released_until - batch[0][1])
        if self._runs and batch[0][1] < self._runs[-1][0][1]:
            self._ordered_runs = False
        self._runs.append(batch)
        self.held += len(batch)

    def release(self, now_ns: int = -1) -> list:
        """Return the held messages at least the window older than the newest or `now_ns`."""
        if not self._runs:
            return []
        cutoff = max(self.newest, now_ns) - self.window_ns
        runs = self._runs
        if runs[0][0][1] > cutoff and self._ordered_runs:
            return []
        parts, keep = [], []
        for index, run in enumerate(runs):
            if run[0][1] > cutoff:
                if self._ordered_runs:
                    rest = runs[index:]
                    self._ordered_runs = all(
                        a[0][1] <= b[0][1] for a, b in zip(keep, keep[1:] + rest[:1]))
                    return self._out(parts, keep + rest)
                keep.append(run)
            elif run[-1][1] <= cutoff:
                parts.append(run)
            else:
                cut = bisect_right(run, cutoff, key=_LOG_TIME)
                parts.append(run[:cut])
                keep.append(run[cut:])
        self._ordered_runs = all(a[0][1] <= b[0][1] for a, b in zip(keep, keep[1:]))
        return self._out(parts, keep)

    def release_all(self) -> list:
        """Return every held message, sorted by log time."""
        self._ordered_runs = True
        return self._out(self._runs, [])

    def _out(self, parts: List[list], keep: List[list]) -> list:
        self._runs = keep
        if not parts:
            return []
        if len(parts) == 1:
            out = parts[0]
        else:
            out = list(chain.from_iterable(parts))
            out.sort(key=_LOG_TIME)
        self.held -= len(out)
        if out[-1][1] > self.released_until:
            self.released_until = out[-1][1]
        return out

    def held_counts(self) -> Dict[int, int]:
        """Return channel id -> messages held now."""
        counts: Dict[int, int] = {}
        for run in self._runs:
            for item in run:
                counts[item[0]] = counts.get(item[0], 0) + 1
        return counts


def _serialise(*records: McapRecord) -> bytes:
    """Return the bytes of MCAP records (their public ``write`` into a RecordBuilder)."""
    builder = RecordBuilder()
    for record in records:
        record.write(builder)
    return builder.end()


class McapFile:
    """
    A chunked MCAP file written with mcap's public record classes.

    The calls mirror ``mcap.writer.Writer`` (``start``, ``register_schema``,
    ``register_channel``, ``add_message``, ``add_metadata``, ``flush``, ``finish``) with
    ``index_types=ALL``, chunking, repeated schemas and channels, statistics, summary
    offsets and chunk CRCs, and the file is the same record for record.  The differences
    are the zstd level (`zstd_level`) and the message path: :meth:`add_message` only
    appends to :attr:`pending` and :meth:`sync` packs the pending messages into the open
    chunk (Message records without record objects, index entries in packed arrays); every
    other call syncs first.  A chunk is closed after the message that makes its records
    exceed `chunk_size` bytes, by :meth:`flush` and by :meth:`finish`.  Appending to
    :attr:`pending` is safe from any thread (``list.append`` is atomic); every other call
    needs the owner's lock.
    """

    def __init__(self, stream: BinaryIO, chunk_size: int, compression: str = 'zstd',
                 zstd_level: int = DEFAULT_ZSTD_LEVEL) -> None:
        """Write to `stream` (binary, positioned at 0) chunks of `chunk_size` bytes."""
        if compression not in COMPRESSIONS:
            raise ValueError(f'compression must be one of {sorted(COMPRESSIONS)}, '
                             f'got {compression!r}')
        if compression == 'lz4' and lz4_frame is None:
            raise ValueError("compression 'lz4' needs the lz4 package")
        self.chunk_size = chunk_size
        self.compression = COMPRESSIONS[compression]
        self._zstd = zstandard.ZstdCompressor(level=zstd_level)
        self._stream = stream
        self._pos = 0
        #: Messages added and not packed yet: (channel_id, log_time, publish_time, sequence,
        #: data) tuples, packed into the chunk by :meth:`sync`.
        self.pending: List[tuple] = []
        self._chunk = bytearray()                # the open chunk's records
        # channel -> its message index entries in the open chunk: log_time, offset, ...
        self._entries: Dict[int, array] = {}
        self._order: List[int] = []              # channels in the open chunk, first seen first
        self.schemas: Dict[int, Schema] = {}
        self.channels: Dict[int, Channel] = {}
        self._chunk_indexes: List[ChunkIndex] = []
        self._metadata_indexes: List[MetadataIndex] = []
        self._counts: Dict[int, int] = {}        # channel -> messages in closed chunks
        self._closed_messages = 0
        self._start_time = 0
        self._end_time = 0
        self._chunk_count = 0
        self._metadata_count = 0

    # -- output ---------------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._pos += len(data)

    def start(self, profile: str, library: str) -> None:
        """Write the magic and the Header record."""
        self._write(MCAP_MAGIC)
        self._write(_serialise(Header(profile=profile, library=library)))

    def _add_to_chunk(self, record: McapRecord) -> None:
        self.sync()
        self._chunk += _serialise(record)
        if len(self._chunk) > self.chunk_size:
            self._close_chunk()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Add a Schema record (in the open chunk and in the summary); return its id."""
        schema = Schema(id=len(self.schemas) + 1, data=data, encoding=encoding, name=name)
        self.schemas[schema.id] = schema
        self._add_to_chunk(schema)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: Mapping[str, str]) -> int:
        """Add a Channel record (in the open chunk and in the summary); return its id."""
        channel = Channel(id=len(self.channels) + 1, topic=topic,
                          message_encoding=message_encoding, metadata=dict(metadata),
                          schema_id=schema_id)
        self.channels[channel.id] = channel
        self._entries[channel.id] = array('Q')
        self._add_to_chunk(channel)
        return channel.id

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        """
        Add one message (``Writer.add_message``'s arguments) to :attr:`pending`.

        `channel_id` must be registered, the times uint64 ns, `sequence` uint32 and `data`
        bytes (:meth:`BagWriter.write` checks them): :meth:`sync` raises for a bad one.
        """
        self.pending.append((channel_id, log_time, publish_time, sequence, data))

    def sync(self) -> None:
        """
        Pack the pending messages into the open chunk, in the order they were added.

        Each becomes a Message record with its (log time, offset) index entry; the chunk is
        closed after the message that makes it exceed chunk_size, as mcap's writer does.
        Messages appended to :attr:`pending` meanwhile (another thread) stay pending.
        """
        pending = self.pending
        n = len(pending)
        if not n:
            return
        batch = pending[:n]
        del pending[:n]
        chunk, entries, order, limit = self._chunk, self._entries, self._order, self.chunk_size
        pack, fixed = _MESSAGE_HEADER.pack, _MESSAGE_FIXED
        for channel_id, log_time, publish_time, sequence, data in batch:
            entry = entries[channel_id]
            if not entry:
                order.append(channel_id)
            entry.append(log_time)
            entry.append(len(chunk))
            chunk += pack(0x05, fixed + len(data), channel_id, sequence, log_time, publish_time)
            chunk += data
            if len(chunk) > limit:
                self._close_chunk()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write a Metadata record (outside the chunks) and index it."""
        self.sync()
        record = _serialise(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(MetadataIndex(offset=self._pos, length=len(record),
                                                    name=name))
        self._metadata_count += 1
        self._write(record)

    def _compress(self, data: bytes) -> bytes:
        if self.compression == 'zstd':
            return self._zstd.compress(data)
        if self.compression == 'lz4':
            return lz4_frame.compress(data)
        return data

    def _close_chunk(self) -> None:
        """Write the open chunk (if it holds messages) and its message indexes."""
        order, entries = self._order, self._entries
        if not order:
            return       # schemas and channels alone stay in the open chunk, as mcap's
        data = bytes(self._chunk)
        start = min(min(entries[c][0::2]) for c in order)
        end = max(max(entries[c][0::2]) for c in order)
        compressed = self._compress(data)
        chunk = _serialise(Chunk(compression=self.compression, data=compressed,
                                 message_start_time=start, message_end_time=end,
                                 uncompressed_crc=zlib.crc32(data),
                                 uncompressed_size=len(data)))
        index = ChunkIndex(message_start_time=start, message_end_time=end,
                           chunk_start_offset=self._pos, chunk_length=len(chunk),
                           message_index_offsets={}, message_index_length=0,
                           compression=self.compression, compressed_size=len(compressed),
                           uncompressed_size=len(data))
        self._write(chunk)
        # The MessageIndex records, one per channel of the chunk, written from the packed
        # entries with RecordBuilder's public calls (MessageIndex.write takes a list of
        # tuples and makes two calls per entry).
        builder = RecordBuilder()
        first_message = self._closed_messages == 0
        for channel_id in order:
            entry = entries[channel_id]
            index.message_index_offsets[channel_id] = self._pos + builder.count
            builder.start_record(Opcode.MESSAGE_INDEX)
            builder.write2(channel_id)
            builder.write4(8 * len(entry))
            if sys.byteorder != 'little':
                entry.byteswap()
            builder.write(entry.tobytes())
            builder.finish_record()
            count = len(entry) // 2
            self._counts[channel_id] = self._counts.get(channel_id, 0) + count
            self._closed_messages += count
            del entry[:]
        indexes = builder.end()
        index.message_index_length = len(indexes)
        self._write(indexes)
        self._chunk_indexes.append(index)
        self._chunk_count += 1
        self._start_time = start if first_message else min(self._start_time, start)
        self._end_time = max(self._end_time, end)
        order.clear()
        self._chunk.clear()

    def flush(self) -> None:
        """Close the open chunk (if it holds messages) and flush the stream (no fsync)."""
        self.sync()
        self._close_chunk()
        self._stream.flush()

    # -- counts ---------------------------------------------------------------------------
    @property
    def message_count(self) -> int:
        """Return the number of messages added (packed: after :meth:`sync`)."""
        return self._closed_messages + sum(len(self._entries[c]) for c in self._order) // 2

    def channel_message_counts(self) -> Dict[int, int]:
        """Return channel id -> messages added, in the order of each channel's first one."""
        counts = dict(self._counts)
        for channel_id in self._order:
            counts[channel_id] = counts.get(channel_id, 0) + len(self._entries[channel_id]) // 2
        return counts

    def message_times(self) -> tuple:
        """Return (earliest, latest) log time of the messages added ((0, 0) if none)."""
        times = [t for c in self._order for t in self._entries[c][0::2]]
        if self._closed_messages:
            times += [self._start_time, self._end_time]
        return (min(times), max(times)) if times else (0, 0)

    # -- summary --------------------------------------------------------------------------
    def finish(self) -> None:
        """Close the last chunk; write DataEnd, the summary, the Footer and the magic."""
        self.sync()
        self._close_chunk()
        self._write(_serialise(DataEnd(data_section_crc=0)))
        summary_start = self._pos
        start, end = self.message_times()
        statistics = Statistics(
            attachment_count=0, channel_count=len(self.channels),
            channel_message_counts=self.channel_message_counts(),
            chunk_count=self._chunk_count, message_count=self.message_count,
            message_end_time=end, message_start_time=start,
            metadata_count=self._metadata_count, schema_count=len(self.schemas))
        groups = ((Opcode.SCHEMA, list(self.schemas.values())),
                  (Opcode.CHANNEL, list(self.channels.values())),
                  (Opcode.STATISTICS, [statistics]),
                  (Opcode.CHUNK_INDEX, self._chunk_indexes),
                  (Opcode.ATTACHMENT_INDEX, []),
                  (Opcode.METADATA_INDEX, self._metadata_indexes))
        summary, offsets = b'', []
        for opcode, records in groups:
            data = _serialise(*records)
            offsets.append(SummaryOffset(group_opcode=opcode,
                                         group_start=summary_start + len(summary),
                                         group_length=len(data)))
            summary += data
        offset_start = summary_start + len(summary)
        summary += _serialise(*offsets)
        crc = zlib.crc32(_FOOTER_START.pack(Opcode.FOOTER, 20, summary_start, offset_start),
                         zlib.crc32(summary))
        self._write(summary)
        self._write(_serialise(Footer(summary_start=summary_start,
                                      summary_offset_start=offset_start, summary_crc=crc)))
        self._write(MCAP_MAGIC)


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

    :meth:`write`, :meth:`channel_writer` and :meth:`tap` queue a message without the lock
    (one ``list.append``, atomic); every :data:`BATCH_MESSAGES` messages, and before any
    other call reads or writes the file, the queue is packed into the chunk under the lock,
    through the :class:`ReorderWindow` if ``reorder_window`` > 0.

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
                 clock: Callable[[], float] = time.monotonic,
                 zstd_level: int = DEFAULT_ZSTD_LEVEL, reorder_window: float = 0.0,
                 log_clock: Optional[Callable[[], int]] = None) -> None:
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
        :param zstd_level: zstd level of the chunks (``compression: zstd``), in [1, 22];
            default 1 as rosbag2; 3 gives mcap-python's file.
        :param reorder_window: seconds of log time a message is held so that later-arriving
            older ones are written before it (:class:`ReorderWindow`), in [0, 10]; 0 packs
            the messages in arrival order.
        :param log_clock: the current time in the log times' clock (ns), read by
            :meth:`maybe_flush` when no newer message arrived since its previous call: held
            messages are then released once it is the window past them, so that an idle
            recording reaches the file.  None: only newer messages (and close) release.
        :raises ValueError: for an out-of-range ``chunk_size``/``flush_period``/``zstd_level``
            /``reorder_window`` or unknown ``compression``.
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
        if isinstance(reorder_window, bool) or not isinstance(reorder_window, (int, float)) \
                or not REORDER_WINDOWS[0] <= reorder_window <= REORDER_WINDOWS[1]:
            raise ValueError(f'reorder_window must be in [{REORDER_WINDOWS[0]:g}, '
                             f'{REORDER_WINDOWS[1]:g}] s, got {reorder_window!r}')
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
        #: The zstd level of the chunks (``compression: zstd``).
        self.zstd_level = zstd_level
        self._clock = clock
        self._definitions = definitions or get_message_definition
        self._lock = threading.RLock()
        self._stream = open(self.mcap_path, 'xb')
        self._mcap = McapFile(self._stream, self.chunk_size, compression, zstd_level)
        #: The reorder window's length in seconds (0: none).
        self.reorder_window = float(reorder_window)
        self._log_clock = log_clock
        self._newest_at_check = -1              # the window's newest log time at maybe_flush
        self._reorder: Optional[ReorderWindow] = None
        if reorder_window > 0:
            self._reorder = ReorderWindow(round(reorder_window * 1e9))
            self._pending: List[tuple] = []     # messages written, not in the window yet
        else:
            self._pending = self._mcap.pending  # messages written, not packed yet
        self._mcap.start(profile=PROFILE, library=LIBRARY)
        self._schemas: Dict[str, int] = {}
        self._channels: Dict[str, int] = {}
        self._topics: Dict[str, TopicInfo] = {}
        self._file = FileInfo(path=self.mcap_name)
        self._meta = BagMetadata(
            relative_file_paths=[self.mcap_name], files=[self._file],
            custom_data=dict(custom_data or {}),
            ros_distro=ros_distro if ros_distro is not None else ros_distro_from_env())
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
        :param sequence: MCAP sequence number, uint32 (rosbag2 writes 0).
        :raises KeyError: for an unregistered topic.
        :raises ValueError: if the writer is closed, or for a time or sequence out of range.
        """
        if type(log_time) is not int or log_time < 0:
            log_time = max(0, int(log_time))
        if publish_time is None:
            publish_time = log_time
        elif type(publish_time) is not int or publish_time < 0:
            publish_time = max(0, int(publish_time))
        if type(sequence) is not int:
            sequence = int(sequence)
        if log_time > _UINT64_MAX or publish_time > _UINT64_MAX \
                or not 0 <= sequence <= _UINT32_MAX:
            raise ValueError(f'log_time and publish_time must be uint64 ns and sequence '
                             f'uint32, got {log_time}, {publish_time}, {sequence}')
        if type(data) is not bytes:
            data = bytes(data)
        if self._closed:
            self._check_open()
        channel_id = self._channels[topic]
        pending = self._pending
        pending.append((channel_id, log_time, publish_time, sequence, data))
        if len(pending) >= BATCH_MESSAGES:
            self._sync()

    def channel_writer(self, topic: str) -> Callable[[bytes, int], None]:
        """
        Return ``write(data, time_ns)`` for one registered topic (log = publish time).

        The lean form of :meth:`write` for a caller that already has CDR bytes and an int
        time (the recorder's publisher taps): no argument normalisation, the channel bound.
        """
        channel_id, pending = self._channels[topic], self._pending
        append = pending.append

        def write(data: bytes, time_ns: int) -> None:
            if self._closed:
                self._check_open()
            append((channel_id, time_ns, time_ns, 0, data))
            if len(pending) >= BATCH_MESSAGES:
                self._sync()

        return write

    def tap(self, topic: str, publish: Callable[[Any], None],
            fallback: Callable[[Any], None]) -> Callable[[Any], None]:
        """
        Return ``publish(msg)`` that calls `publish` and records a bytes `msg` on `topic`.

        log time = publish time = the system clock at the call; anything that is not bytes
        goes to ``fallback(msg)`` (e.g. serialise, then :meth:`channel_writer`).  Once the
        bag is closed the tap only publishes: a publisher must not fail because the
        recording ended.
        """
        channel_id, pending, time_ns = self._channels[topic], self._pending, time.time_ns
        append = pending.append

        def tapped(msg: Any) -> None:
            publish(msg)
            if type(msg) is not bytes:
                fallback(msg)
                return
            now = time_ns()
            append((channel_id, now, now, 0, msg))
            if len(pending) >= BATCH_MESSAGES:
                self._sync()

        return tapped

    def _sync(self) -> None:
        """Pack the queued messages (every BATCH_MESSAGES); flush if flush_period passed."""
        with self._lock:
            self._pack_locked()
            if not self._closed and self._clock() - self._last_flush >= self.flush_period:
                self._flush_locked()

    def _pack_locked(self, release_all: bool = False, now_ns: int = -1) -> None:
        """
        Pack the queued messages into the chunk; once closed, drop them (taps).

        With a reorder window the queue goes into the window first and what it releases (all
        of it if `release_all`; those the window older than the newest log time or `now_ns`
        otherwise) is packed, in log-time order.
        """
        if self._closed:
            self._pending.clear()
            return
        reorder = self._reorder
        if reorder is not None:
            pending = self._pending
            n = len(pending)
            if n:
                batch = pending[:n]
                del pending[:n]
                reorder.push(batch)
            released = reorder.release_all() if release_all else reorder.release(now_ns)
            self._mcap.pending.extend(released)
        self._mcap.sync()

    @property
    def held_messages(self) -> int:
        """Return the messages held in the reorder window now (written at release)."""
        with self._lock:
            self._pack_locked()
            return self._reorder.held if self._reorder is not None else 0

    @property
    def late_messages(self) -> int:
        """Return the messages that arrived older than one already written (the window's)."""
        return self._reorder.late if self._reorder is not None else 0

    @property
    def worst_late_ns(self) -> int:
        """Return how far (ns) the latest-arriving late message was behind the written ones."""
        return self._reorder.worst_late_ns if self._reorder is not None else 0

    def late_report(self) -> str:
        """Return a line saying how many messages came too late for the reorder window."""
        return (f'{self.late_messages} messages arrived more than reorder_window '
                f'({self.reorder_window:g} s) late (worst {self.worst_late_ns / 1e6:.1f} ms '
                'behind): written out of log-time order')

    def maybe_flush(self) -> bool:
        """
        Flush if ``flush_period`` has elapsed since the last flush; returns True if it did.

        With a reorder window and a log clock, a recording that received nothing newer since
        the previous call (idle) also releases what the log clock puts the window behind.
        A busy one does not: its newest log time releases, and a clock release would make
        the messages of a recorder that lags behind its publishers late.
        """
        with self._lock:
            if self._closed or self._clock() - self._last_flush < self.flush_period:
                return False
            now_ns = -1
            reorder = self._reorder
            if reorder is not None and self._log_clock is not None:
                self._pack_locked()
                if reorder.newest == self._newest_at_check:
                    now_ns = self._log_clock()
                self._newest_at_check = reorder.newest
            self._flush_locked(now_ns=now_ns)
            return True

    def flush(self) -> None:
        """
        Close the current chunk (if it holds messages) and write it to the OS, no fsync.

        Everything held in the reorder window is written too (a message arriving afterwards
        with an older log time is then late).
        """
        with self._lock:
            if not self._closed:
                self._flush_locked(release_all=True)

    def _flush_locked(self, release_all: bool = False, now_ns: int = -1) -> None:
        self._pack_locked(release_all, now_ns)
        self._mcap.flush()
        self._last_flush = self._clock()

    # -- metadata ------------------------------------------------------------------------
    @property
    def message_count(self) -> int:
        """Return the number of messages written so far (those in the reorder window too)."""
        with self._lock:
            self._pack_locked()
            return self._mcap.message_count + (self._reorder.held if self._reorder else 0)

    @property
    def closed(self) -> bool:
        """Return True once :meth:`close` has run."""
        return self._closed

    def topic_counts(self) -> Dict[str, int]:
        """Return messages written per topic (those in the reorder window too)."""
        with self._lock:
            self._pack_locked()
            counts = self._mcap.channel_message_counts()
            held = self._reorder.held_counts() if self._reorder else {}
            return {name: counts.get(cid, 0) + held.get(cid, 0)
                    for name, cid in self._channels.items()}

    def metadata(self) -> BagMetadata:
        """
        Return the bag metadata as of now: the messages packed into the file so far.

        ``bag_size`` is the current MCAP file size; messages held in the reorder window are
        not counted until they are released.
        """
        with self._lock:
            self._pack_locked()
            meta = self._meta
            count = meta.message_count = self._mcap.message_count
            in_file = self._mcap.channel_message_counts()
            counts = {name: in_file.get(cid, 0) for name, cid in self._channels.items()}
            for name, topic in self._topics.items():
                topic.message_count = counts[name]
            meta.topics = list(self._topics.values())
            if count:
                start, end = self._mcap.message_times()
                meta.starting_time = start
                meta.duration = end - start
            self._file.starting_time = meta.starting_time
            self._file.duration = meta.duration
            self._file.message_count = count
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
                self._pack_locked(release_all=True)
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
