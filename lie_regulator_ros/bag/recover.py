"""
Recover a bag after a crash (``kill -9``, power loss): ``lie-regulator bag-recover BAG``.

A recorder killed without closing leaves an MCAP file with every chunk flushed before the
kill but no summary, indexes or ``metadata.yaml``. :func:`recover_bag` streams each such file
up to its last complete record, rewrites it as a properly closed MCAP (same schemas, channels
with their QoS metadata, messages and times, the ``rosbag2`` metadata record) through a
temporary directory and an atomic rename, then regenerates ``metadata.yaml`` from all the
storage files (like ``ros2 bag reindex``). Files that were closed properly are not rewritten.
ROS-free.
"""

from dataclasses import dataclass, field
import os
from pathlib import Path
import shutil
from typing import Dict, List, Optional, Union

from lie_regulator_ros.bag.metadata import BagMetadata
from lie_regulator_ros.bag.metadata import write_metadata_file
from lie_regulator_ros.bag.msgdefs import MessageDefinition
from lie_regulator_ros.bag.qos import parse_profiles
from lie_regulator_ros.bag.reader import BagError
from lie_regulator_ros.bag.reader import metadata_from_contents
from lie_regulator_ros.bag.reader import read_contents
from lie_regulator_ros.bag.writer import BagWriter
from mcap.records import Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

PathLike = Union[str, os.PathLike]


@dataclass
class FileRecovery:
    """
    What happened to one storage file.

    :ivar rewritten: True if the file had no summary and was rewritten.
    :ivar message_count: messages in the (recovered) file.
    :ivar error: the parse error at which the damaged tail starts, or None.
    """

    path: Path
    rewritten: bool
    message_count: int
    error: Optional[str] = None


@dataclass
class RecoveryReport:
    """Result of :func:`recover_bag`."""

    bag_dir: Path
    metadata_path: Path
    metadata: BagMetadata
    files: List[FileRecovery] = field(default_factory=list)

    def summary(self) -> str:
        """Return a short human-readable account of the recovery."""
        lines = [f'Recovered bag {self.bag_dir} ({self.metadata.message_count} messages, '
                 f'metadata written to {self.metadata_path})']
        for item in self.files:
            state = 'rewritten' if item.rewritten else 'intact'
            tail = f'; damaged tail: {item.error}' if item.error else ''
            lines.append(f'  {item.path.name}: {state}, {item.message_count} messages{tail}')
        return '\n'.join(lines)


def _rewrite(path: Path, chunk_size: int, compression: str) -> FileRecovery:
    """Rewrite one unclosed MCAP file in place (via a temporary directory)."""
    tmp_dir = path.parent / f'.recover-{path.name}'
    if tmp_dir.exists():
        shutil.rmtree(tmp_dir)
    writer: Optional[BagWriter] = None
    pending_meta: List[Metadata] = []
    schemas: Dict[int, Schema] = {}
    channels: Dict[int, str] = {}
    count = 0
    error: Optional[str] = None

    def open_writer() -> BagWriter:
        stored = None
        for record in reversed(pending_meta):
            if record.name == 'rosbag2':
                try:
                    stored = BagMetadata.from_yaml(record.metadata.get('serialized_metadata', ''))
                    break
                except ValueError:
                    continue
        return BagWriter(tmp_dir, mcap_name=path.name, chunk_size=chunk_size,
                         compression=compression,
                         custom_data=stored.custom_data if stored else None,
                         ros_distro=stored.ros_distro if stored else None)

    try:
        with open(path, 'rb') as stream:
            try:
                for record in StreamReader(stream).records:
                    if isinstance(record, (Header, Metadata)):
                        if isinstance(record, Metadata) and writer is None:
                            pending_meta.append(record)
                        continue
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                        continue
                    if not isinstance(record, (Channel, Message)):
                        continue
                    if writer is None:
                        writer = open_writer()
                    if isinstance(record, Channel):
                        schema = schemas.get(record.schema_id)
                        type_name = schema.name if schema else ''
                        definition = MessageDefinition(
                            type_name, schema.encoding if schema else '',
                            schema.data.decode('utf-8', 'replace') if schema else '')
                        try:
                            profiles = parse_profiles(
                                record.metadata.get('offered_qos_profiles', ''))
                        except ValueError:
                            profiles = []
                        writer.add_topic(
                            record.topic, type_name, offered_qos_profiles=profiles,
                            type_description_hash=record.metadata.get('topic_type_hash', ''),
                            serialization_format=record.message_encoding,
                            definition=definition)
                        channels[record.id] = record.topic
                    else:
                        topic = channels.get(record.channel_id)
                        if topic is None:
                            continue
                        writer.write(topic, record.data, record.log_time, record.publish_time,
                                     record.sequence)
                        count += 1
            except Exception as err:  # noqa: B902 - the damaged tail raises any parse error
                error = f'{type(err).__name__}: {err}'
        if writer is None:
            writer = open_writer()
        writer.close()
        os.replace(tmp_dir / path.name, path)
    finally:
        if writer is not None and not writer.closed:
            writer.close()
        shutil.rmtree(tmp_dir, ignore_errors=True)
    return FileRecovery(path=path, rewritten=True, message_count=count, error=error)


def recover_bag(path: PathLike, *, chunk_size: int = 1024 * 1024,
                compression: str = 'zstd', keep_backup: bool = False) -> RecoveryReport:
    """
    Make a crashed bag whole again: closed MCAP files and a fresh ``metadata.yaml``.

    :param path: bag directory or one of its ``.mcap`` files (then only that file is used).
    :param chunk_size: chunk size of rewritten files, bytes.
    :param compression: chunk compression of rewritten files: zstd, lz4 or none.
    :param keep_backup: keep each rewritten original as ``<file>.mcap.bak``.
    :returns: a :class:`RecoveryReport`.
    :raises BagError: if no MCAP file is found or a file is not MCAP at all.
    """
    path = Path(path)
    if path.is_dir():
        bag_dir = path
        files = sorted(path.glob('*.mcap'))
    elif path.is_file():
        bag_dir = path.parent
        files = [path]
    else:
        raise BagError(f'bag {str(path)!r} does not exist')
    if not files:
        raise BagError(f'no .mcap file in {str(path)!r}')
    results: List[FileRecovery] = []
    for mcap_path in files:
        contents = read_contents(mcap_path)
        if contents.complete:
            results.append(FileRecovery(mcap_path, False, contents.message_count))
            continue
        if keep_backup:
            shutil.copy2(mcap_path, mcap_path.with_name(mcap_path.name + '.bak'))
        results.append(_rewrite(mcap_path, chunk_size, compression))
    final = [read_contents(f) for f in files]
    meta = metadata_from_contents(final, bag_size=sum(f.stat().st_size for f in files))
    meta.relative_file_paths = [f.name for f in files]
    metadata_path = write_metadata_file(bag_dir, meta)
    return RecoveryReport(bag_dir=bag_dir, metadata_path=metadata_path, metadata=meta,
                          files=results)
