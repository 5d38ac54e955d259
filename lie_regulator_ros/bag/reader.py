"""
Read rosbag2 MCAP bags, also unclosed ones.

A bag is a directory with ``metadata.yaml``, a directory of ``.mcap`` files, or a bare
``.mcap`` file. A file without summary (after a crash) is streamed up to its last complete
record. ROS-free.

A message is a :class:`BagMessage` ``(topic, type, data, log_time, publish_time)`` with the raw
CDR ``data`` bytes and times in integer nanoseconds.
"""

from dataclasses import dataclass, field
import io
import logging
from operator import itemgetter
import os
from pathlib import Path
import struct
from typing import Dict, Iterable, Iterator, List, NamedTuple, Optional, Tuple, Union

from lie_regulator_ros.bag import qos as qos_mod
from lie_regulator_ros.bag.metadata import BagMetadata
from lie_regulator_ros.bag.metadata import FileInfo
from lie_regulator_ros.bag.metadata import MAX_TIME_NS
from lie_regulator_ros.bag.metadata import METADATA_FILENAME
from lie_regulator_ros.bag.metadata import read_metadata_file
from lie_regulator_ros.bag.metadata import TopicInfo
from mcap.data_stream import ReadDataStream
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import get_chunk_data_stream
from mcap.stream_reader import StreamReader
from mcap.summary import Summary

PathLike = Union[str, os.PathLike]
_LOG = logging.getLogger(__name__)
_MAGIC = b'\x89MCAP0\r\n'


class BagMessage(NamedTuple):
    """One recorded message: raw CDR bytes and times in ns since the epoch."""

    topic: str
    type: str
    data: bytes
    log_time: int
    publish_time: int


class BagError(Exception):
    """A path is not a readable bag."""


@dataclass
class McapContents:
    """
    What one MCAP file holds, from its summary or, if it has none, from a full scan.

    :ivar complete: True if the file ends with a footer and a summary (closed properly).
    :ivar error: why a scan stopped early (truncated file), or None.
    """

    path: Path
    header: Optional[Header] = None
    schemas: Dict[int, Schema] = field(default_factory=dict)
    channels: Dict[int, Channel] = field(default_factory=dict)
    channel_counts: Dict[int, int] = field(default_factory=dict)
    metadata: List[Metadata] = field(default_factory=list)
    message_count: int = 0
    start_time: int = MAX_TIME_NS
    end_time: int = 0
    complete: bool = False
    error: Optional[str] = None

    def rosbag2_metadata(self) -> Optional[BagMetadata]:
        """Return the last valid ``rosbag2`` metadata record's metadata, or None."""
        for record in reversed(self.metadata):
            if record.name != 'rosbag2':
                continue
            try:
                return BagMetadata.from_yaml(record.metadata.get('serialized_metadata', ''))
            except ValueError:
                continue
        return None


def _summary(stream: io.BufferedReader) -> Optional[Summary]:
    """Return the summary of a properly closed MCAP file, None if it has none or is cut."""
    try:
        stream.seek(-len(_MAGIC), io.SEEK_END)
        if stream.read(len(_MAGIC)) != _MAGIC:
            return None
        stream.seek(0)
        summary = SeekingReader(stream).get_summary()
    except Exception:  # noqa: B902 - any parse failure means "no usable summary"
        return None
    if summary is None or summary.statistics is None:
        return None
    return summary


def scan_mcap(path: PathLike, keep_messages: bool = False
              ) -> Tuple[McapContents, List[Message]]:
    """
    Stream every record of an MCAP file, stopping quietly at a truncated tail.

    :param path: the ``.mcap`` file.
    :param keep_messages: also return the messages (else the list is empty).
    :returns: the contents and the messages in file order.
    :raises BagError: if the file does not start with the MCAP magic and a header.
    """
    contents = McapContents(path=Path(path))
    messages: List[Message] = []
    with open(path, 'rb') as stream:
        reader = StreamReader(stream, skip_magic=False)
        try:
            for record in reader.records:
                if isinstance(record, Header):
                    contents.header = record
                elif isinstance(record, Schema):
                    contents.schemas[record.id] = record
                elif isinstance(record, Channel):
                    contents.channels[record.id] = record
                elif isinstance(record, Message):
                    contents.message_count += 1
                    contents.channel_counts[record.channel_id] = (
                        contents.channel_counts.get(record.channel_id, 0) + 1)
                    contents.start_time = min(contents.start_time, record.log_time)
                    contents.end_time = max(contents.end_time, record.log_time)
                    if keep_messages:
                        messages.append(record)
                elif isinstance(record, Metadata):
                    contents.metadata.append(record)
                elif isinstance(record, Footer):
                    contents.complete = True
        except Exception as err:  # noqa: B902 - a cut file ends with any parse error
            contents.error = f'{type(err).__name__}: {err}'
    if contents.header is None:
        raise BagError(f'{str(path)!r} is not an MCAP file ({contents.error})')
    return contents, messages


def read_contents(path: PathLike) -> McapContents:
    """
    Return what an MCAP file holds: from its summary if closed, else from a full scan.

    :raises BagError: if the file is not MCAP.
    """
    path = Path(path)
    with open(path, 'rb') as stream:
        summary = _summary(stream)
        if summary is not None:
            stream.seek(0)
            reader = SeekingReader(stream)
            stats = summary.statistics
            contents = McapContents(
                path=path, header=reader.get_header(), schemas=dict(summary.schemas),
                channels=dict(summary.channels),
                channel_counts=dict(stats.channel_message_counts),
                metadata=list(reader.iter_metadata()), message_count=stats.message_count,
                start_time=stats.message_start_time if stats.message_count else MAX_TIME_NS,
                end_time=stats.message_end_time, complete=True)
            return contents
    return scan_mcap(path)[0]


_RECORD_HEADER = struct.Struct('<BQ')       # opcode, record length
_MESSAGE_FIELDS = struct.Struct('<HIQQ')    # channel_id, sequence, log_time, publish_time
_MESSAGE_OPCODE = 0x05
_ORDER_KEY = itemgetter(0, 1, 2)


def _chunk_messages(chunk: Chunk, offset: int, ids: Optional[set], out: list) -> None:
    """
    Append (log_time, offset, index, channel_id, publish_time, data) per wanted message.

    The chunk is decompressed and CRC-checked by mcap (``get_chunk_data_stream``); its
    records are walked with one struct unpack per record instead of mcap's record classes
    (about 15 Python calls per message, the replay's largest cost after publishing).
    index = the record's position in the chunk (the order of ties).
    """
    stream, size = get_chunk_data_stream(chunk, validate_crc=True)
    data = stream.read(size)
    pos = index = 0
    header, fields = _RECORD_HEADER.unpack_from, _MESSAGE_FIELDS.unpack_from
    while pos < size:
        if pos + 9 > size:
            raise BagError(f'chunk at offset {offset}: record header cut at byte {pos}')
        opcode, length = header(data, pos)
        body, pos = pos + 9, pos + 9 + length
        if pos > size or (opcode == _MESSAGE_OPCODE and length < 22):
            raise BagError(f'chunk at offset {offset}: record of {length} bytes at byte '
                           f'{body - 9} exceeds the chunk ({size} bytes)')
        if opcode == _MESSAGE_OPCODE:
            channel_id, _sequence, log_time, publish_time = fields(data, body)
            if ids is None or channel_id in ids:
                out.append((log_time, offset, index, channel_id, publish_time,
                            data[body + 22:pos]))
        index += 1


@dataclass
class LogTimeOrder:
    """
    How the messages of a bag lie in log-time order, in the order the file stores them.

    :ivar messages: messages read.
    :ivar backward_steps: neighbouring messages (file order, within one file) whose log time
        goes back: what a reader that plays the file in log-time order must merge.
    :ivar worst_step_back_ns: the largest such step back.
    :ivar chunks: chunks holding messages.
    :ivar overlapping_chunks: chunks whose first log time is before the last log time of an
        earlier chunk of their file.
    """

    messages: int = 0
    backward_steps: int = 0
    worst_step_back_ns: int = 0
    chunks: int = 0
    overlapping_chunks: int = 0

    def add(self, other: 'LogTimeOrder') -> None:
        """Add the counts of another file."""
        self.messages += other.messages
        self.backward_steps += other.backward_steps
        self.worst_step_back_ns = max(self.worst_step_back_ns, other.worst_step_back_ns)
        self.chunks += other.chunks
        self.overlapping_chunks += other.overlapping_chunks


def _chunk_log_times(chunk: Chunk) -> List[int]:
    """Return the log times of a chunk's messages in record order (CRC checked by mcap)."""
    stream, size = get_chunk_data_stream(chunk, validate_crc=True)
    data = stream.read(size)
    times = []
    pos = 0
    header, log_time = _RECORD_HEADER.unpack_from, struct.Struct('<Q').unpack_from
    while pos + 9 <= size:
        opcode, length = header(data, pos)
        if opcode == _MESSAGE_OPCODE and pos + 9 + 14 <= size:
            times.append(log_time(data, pos + 9 + 6)[0])
        pos += 9 + length
    return times


def log_time_order(path: PathLike) -> LogTimeOrder:
    """
    Read an MCAP file (closed or not) in file order and return its :class:`LogTimeOrder`.

    Every chunk is decompressed (mcap's public stream reader, ``emit_chunks``); a cut file
    is read up to its last complete record.
    """
    order = LogTimeOrder()
    previous, chunks_end = -1, -1

    def step(times: List[int]) -> None:
        nonlocal previous
        order.messages += len(times)
        for t in times:
            if t < previous:
                order.backward_steps += 1
                if previous - t > order.worst_step_back_ns:
                    order.worst_step_back_ns = previous - t
            previous = t

    with open(path, 'rb') as stream:
        try:
            for record in StreamReader(stream, skip_magic=False, emit_chunks=True).records:
                if isinstance(record, Chunk):
                    times = _chunk_log_times(record)
                    if not times:
                        continue
                    order.chunks += 1
                    if min(times) < chunks_end:
                        order.overlapping_chunks += 1
                    chunks_end = max(chunks_end, max(times))
                    step(times)
                elif isinstance(record, Message):
                    step([record.log_time])
        except Exception as err:  # noqa: B902 - a cut file ends with any parse error
            _LOG.debug('%s ends early (%s); order of what precedes', path, err)
    return order


def _iter_chunks_in_time_order(stream: io.BufferedReader, summary: Summary,
                               wanted: Optional[set]) -> Iterator[BagMessage]:
    """
    Yield the messages of a chunked MCAP in log-time order (ties: file order).

    Chunks whose time ranges overlap are read together and sorted as one group, the others
    one by one: the order of mcap's log-time-ordered reader, with one C-level sort per group
    instead of a Python heap comparison per message (~20 us each: a replay at twice the rate
    of a lockstep bag publishes ~25k messages/s).  Memory: one group of chunks.
    """
    channels = summary.channels
    ids = None if wanted is None else {c.id for c in channels.values() if c.topic in wanted}
    indexes = [ci for ci in summary.chunk_indexes
               if ids is None or ids & set(ci.message_index_offsets)]
    indexes.sort(key=lambda ci: (ci.message_start_time, ci.chunk_start_offset))

    names = {cid: (channel.topic, summary.schemas[channel.schema_id].name
                   if channel.schema_id in summary.schemas else '')
             for cid, channel in channels.items()}

    def read_group(group: list) -> Iterator[BagMessage]:
        found: list = []
        for ci in group:
            stream.seek(ci.chunk_start_offset + 1 + 8)
            _chunk_messages(Chunk.read(ReadDataStream(stream)), ci.chunk_start_offset, ids,
                            found)
        found.sort(key=_ORDER_KEY)
        for log_time, _offset, _index, channel_id, publish_time, data in found:
            topic, type_name = names[channel_id]
            yield BagMessage(topic, type_name, data, log_time, publish_time)

    group: list = []
    group_end = -1
    for ci in indexes:
        if group and ci.message_start_time > group_end:
            yield from read_group(group)
            group = []
        group.append(ci)
        group_end = max(group_end, ci.message_end_time)
    if group:
        yield from read_group(group)


def _iter_file(path: Path, topics: Optional[Iterable[str]]) -> Iterator[BagMessage]:
    wanted = set(topics) if topics is not None else None
    with open(path, 'rb') as stream:
        summary = _summary(stream)
        if summary is not None and summary.chunk_indexes:
            yield from _iter_chunks_in_time_order(stream, summary, wanted)
            return
        if summary is not None:
            stream.seek(0)
            reader = SeekingReader(stream)
            for schema, channel, message in reader.iter_messages(
                    topics=list(wanted) if wanted is not None else None,
                    log_time_order=True):
                yield BagMessage(channel.topic, schema.name if schema else '', message.data,
                                 message.log_time, message.publish_time)
            return
    schemas: Dict[int, Schema] = {}
    channels: Dict[int, Channel] = {}
    with open(path, 'rb') as stream:
        try:
            for record in StreamReader(stream).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    channel = channels.get(record.channel_id)
                    if channel is None or (wanted is not None and channel.topic not in wanted):
                        continue
                    schema = schemas.get(channel.schema_id)
                    yield BagMessage(channel.topic, schema.name if schema else '', record.data,
                                     record.log_time, record.publish_time)
        except Exception as err:  # noqa: B902 - a cut file ends with any parse error
            _LOG.warning('%s has no summary and ends early (%s); read what precedes', path, err)


def metadata_from_contents(contents: Iterable[McapContents],
                           bag_size: int = 0) -> BagMetadata:
    """
    Build rosbag2 metadata from MCAP files, as ``MCAPStorage::read_metadata`` does.

    Message counts and times come from the statistics (or the scan); types from the schemas;
    QoS and type hashes from the channel metadata; ``ros_distro``, ``custom_data`` and the
    compression fields from the last ``rosbag2`` metadata record.
    """
    contents = list(contents)
    meta = BagMetadata(bag_size=bag_size)
    topics: Dict[str, TopicInfo] = {}
    start, end, count = MAX_TIME_NS, 0, 0
    for item in contents:
        stored = item.rosbag2_metadata()
        if stored is not None:
            meta.ros_distro = stored.ros_distro or meta.ros_distro
            meta.custom_data.update(stored.custom_data)
            meta.compression_format = stored.compression_format
            meta.compression_mode = stored.compression_mode
        for channel_id, channel in sorted(item.channels.items()):
            schema = item.schemas.get(channel.schema_id)
            topic = topics.get(channel.topic)
            if topic is None:
                try:
                    profiles = qos_mod.parse_profiles(
                        channel.metadata.get('offered_qos_profiles', ''))
                except ValueError:
                    profiles = []
                topic = TopicInfo(
                    name=channel.topic, type=schema.name if schema else '',
                    serialization_format=channel.message_encoding,
                    offered_qos_profiles=profiles,
                    type_description_hash=channel.metadata.get('topic_type_hash', ''))
                topics[channel.topic] = topic
            topic.message_count += item.channel_counts.get(channel_id, 0)
        name = item.path.name
        meta.relative_file_paths.append(name)
        file_start = item.start_time if item.message_count else MAX_TIME_NS
        meta.files.append(FileInfo(
            path=name, starting_time=file_start,
            duration=(item.end_time - item.start_time) if item.message_count else 0,
            message_count=item.message_count))
        if item.message_count:
            start = min(start, item.start_time)
            end = max(end, item.end_time)
        count += item.message_count
    meta.topics = list(topics.values())
    meta.message_count = count
    meta.starting_time = start
    meta.duration = end - start if count else 0
    return meta


class BagReader:
    """
    A bag opened for reading: its metadata, topics and messages.

    :param path: a bag directory (with or without ``metadata.yaml``) or a ``.mcap`` file.
    :raises BagError: if nothing readable is found.
    """

    def __init__(self, path: PathLike) -> None:
        """Locate the storage files and load (or rebuild) the metadata."""
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f'bag {str(self.path)!r} does not exist')
        self.metadata_source = 'mcap'
        meta: Optional[BagMetadata] = None
        if self.path.is_dir():
            self.bag_dir = self.path
            if (self.path / METADATA_FILENAME).is_file():
                try:
                    meta = read_metadata_file(self.path)
                    self.metadata_source = METADATA_FILENAME
                except ValueError as err:
                    _LOG.warning('%s: %s; rebuilding metadata from the MCAP files',
                                 self.path / METADATA_FILENAME, err)
            if meta is not None and meta.relative_file_paths:
                self.files = [self.path / Path(p).name for p in meta.relative_file_paths]
            else:
                self.files = sorted(self.path.glob('*.mcap'))
        else:
            self.bag_dir = self.path.parent
            self.files = [self.path]
        if not self.files or not all(f.is_file() for f in self.files):
            raise BagError(f'no MCAP storage file found in {str(self.path)!r}')
        self._contents: Optional[List[McapContents]] = None
        if meta is None:
            size = sum(f.stat().st_size for f in self.files)
            meta = metadata_from_contents(self.contents(), bag_size=size)
        self.metadata = meta

    def contents(self) -> List[McapContents]:
        """Return the per-file :class:`McapContents` (read lazily, cached)."""
        if self._contents is None:
            self._contents = [read_contents(f) for f in self.files]
        return self._contents

    @property
    def complete(self) -> bool:
        """Return True if every storage file was closed properly (has a summary)."""
        return all(c.complete for c in self.contents())

    @property
    def topics(self) -> Dict[str, TopicInfo]:
        """Return topic name -> :class:`TopicInfo` (type, count, offered QoS, type hash)."""
        return {t.name: t for t in self.metadata.topics}

    def schema_texts(self) -> Dict[str, Tuple[str, str]]:
        """Return type name -> ``(encoding, definition text)`` of the stored schemas."""
        out: Dict[str, Tuple[str, str]] = {}
        for item in self.contents():
            for schema in item.schemas.values():
                out.setdefault(schema.name, (schema.encoding, schema.data.decode('utf-8')))
        return out

    def messages(self, topics: Optional[Iterable[str]] = None) -> Iterator[BagMessage]:
        """
        Yield the messages, in log-time order within each closed file.

        :param topics: only these topic names (default all).
        """
        topics = list(topics) if topics is not None else None
        for path in self.files:
            yield from _iter_file(path, topics)

    def __iter__(self) -> Iterator[BagMessage]:
        """Iterate all messages."""
        return self.messages()


def read_messages(path: PathLike, topics: Optional[Iterable[str]] = None
                  ) -> Iterator[BagMessage]:
    """
    Iterate ``(topic, type, data, log_time, publish_time)`` of a bag dir or a ``.mcap`` file.

    :param path: bag directory or ``.mcap`` file.
    :param topics: only these topic names (default all).
    :raises BagError: if the path is not a readable bag.
    """
    return BagReader(path).messages(topics)
