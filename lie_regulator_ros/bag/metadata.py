"""
rosbag2 Jazzy bag metadata (``metadata.yaml``, version 9) as plain dicts.

Key order and value formats follow ``rosbag2_storage/yaml.hpp`` (Jazzy):
``version, storage_identifier, duration{nanoseconds}, starting_time{nanoseconds_since_epoch},
message_count, topics_with_message_count[{topic_metadata{name, type, serialization_format,
offered_qos_profiles (a YAML list since v9), type_description_hash}, message_count}],
compression_format, compression_mode, relative_file_paths, files[{path, starting_time,
duration, message_count}], custom_data, ros_distro``; ``bag_size`` is not serialised.
``metadata.yaml`` wraps it in a root key ``rosbag2_bagfile_information``
(``MetadataIo::write_metadata``); the MCAP ``rosbag2`` metadata record stores the same mapping
without the root key under ``serialized_metadata`` (``MCAPStorage::update_metadata``).
Times are integer nanoseconds (since the Unix epoch for starting times). ROS-free.
"""

from dataclasses import dataclass, field
import os
from pathlib import Path
from typing import Any, Dict, List, Mapping

from lie_regulator_ros.bag import qos as qos_mod
from lie_regulator_ros.bag import yamlfmt

METADATA_VERSION = 9
METADATA_FILENAME = 'metadata.yaml'
ROOT_KEY = 'rosbag2_bagfile_information'
STORAGE_ID = 'mcap'
MAX_TIME_NS = 2 ** 63 - 1  # std::chrono::nanoseconds::max(): "no message yet" in rosbag2


@dataclass
class TopicInfo:
    """
    One recorded topic (``TopicInformation``).

    :ivar name: topic name, e.g. ``/lie_regulator/attitude``.
    :ivar type: ROS type, ``pkg/msg/Type``.
    :ivar serialization_format: ``cdr``.
    :ivar offered_qos_profiles: the publishers' offered profiles (see :mod:`.qos`).
    :ivar type_description_hash: ``RIHS01_<64 hex>`` or ``''`` if unknown.
    :ivar message_count: messages recorded on the topic.
    """

    name: str
    type: str
    serialization_format: str = 'cdr'
    offered_qos_profiles: List[Dict[str, Any]] = field(default_factory=list)
    type_description_hash: str = ''
    message_count: int = 0

    def to_dict(self) -> Dict[str, Any]:
        """Return the ``TopicInformation`` mapping in rosbag2 key order."""
        return {
            'topic_metadata': {
                'name': self.name,
                'type': self.type,
                'serialization_format': self.serialization_format,
                'offered_qos_profiles': [dict(p) for p in self.offered_qos_profiles],
                'type_description_hash': self.type_description_hash,
            },
            'message_count': int(self.message_count),
        }


@dataclass
class FileInfo:
    """One storage file (``FileInformation``); times in ns."""

    path: str
    starting_time: int = MAX_TIME_NS
    duration: int = 0
    message_count: int = 0

    def to_dict(self) -> Dict[str, Any]:
        """Return the ``FileInformation`` mapping in rosbag2 key order."""
        return {
            'path': self.path,
            'starting_time': {'nanoseconds_since_epoch': int(self.starting_time)},
            'duration': {'nanoseconds': int(self.duration)},
            'message_count': int(self.message_count),
        }


@dataclass
class BagMetadata:
    """
    ``rosbag2_storage::BagMetadata`` (version 9); times in ns.

    :ivar bag_size: bytes of all files of the bag (not serialised, as in rosbag2).
    """

    storage_identifier: str = STORAGE_ID
    duration: int = 0
    starting_time: int = MAX_TIME_NS
    message_count: int = 0
    topics: List[TopicInfo] = field(default_factory=list)
    compression_format: str = ''
    compression_mode: str = ''
    relative_file_paths: List[str] = field(default_factory=list)
    files: List[FileInfo] = field(default_factory=list)
    custom_data: Dict[str, str] = field(default_factory=dict)
    ros_distro: str = ''
    version: int = METADATA_VERSION
    bag_size: int = 0

    def to_dict(self) -> Dict[str, Any]:
        """Return the ``BagMetadata`` mapping in yaml.hpp's key order (no root key)."""
        return {
            'version': int(self.version),
            'storage_identifier': self.storage_identifier,
            'duration': {'nanoseconds': int(self.duration)},
            'starting_time': {'nanoseconds_since_epoch': int(self.starting_time)},
            'message_count': int(self.message_count),
            'topics_with_message_count': [t.to_dict() for t in self.topics],
            'compression_format': self.compression_format,
            'compression_mode': self.compression_mode,
            'relative_file_paths': list(self.relative_file_paths),
            'files': [f.to_dict() for f in self.files],
            'custom_data': dict(self.custom_data) or None,
            'ros_distro': self.ros_distro,
        }

    def serialize(self) -> str:
        """Return ``MetadataIo::serialize_metadata`` text (the MCAP record value)."""
        return yamlfmt.dump(self.to_dict())

    def to_yaml(self) -> str:
        """Return the ``metadata.yaml`` text (with the ``rosbag2_bagfile_information`` root)."""
        return yamlfmt.dump({ROOT_KEY: self.to_dict()})

    @property
    def end_time(self) -> int:
        """Return the log time of the last message (ns), ``starting_time + duration``."""
        return self.starting_time + self.duration if self.message_count else self.starting_time

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> 'BagMetadata':
        """
        Build from a parsed mapping (with or without the root key); tolerant of versions 4-9.

        :raises ValueError: if a required key is missing or malformed.
        """
        if ROOT_KEY in data:
            data = data[ROOT_KEY]
        try:
            version = int(data['version'])
            topics = []
            for entry in data.get('topics_with_message_count') or []:
                meta = entry['topic_metadata']
                topics.append(TopicInfo(
                    name=meta['name'], type=meta['type'],
                    serialization_format=meta.get('serialization_format', 'cdr'),
                    offered_qos_profiles=qos_mod.parse_profiles(
                        meta.get('offered_qos_profiles')),
                    type_description_hash=meta.get('type_description_hash') or '',
                    message_count=int(entry.get('message_count', 0))))
            files = [FileInfo(path=f['path'],
                              starting_time=int(f['starting_time']['nanoseconds_since_epoch']),
                              duration=int(f['duration']['nanoseconds']),
                              message_count=int(f['message_count']))
                     for f in data.get('files') or []]
            return cls(
                version=version,
                storage_identifier=data.get('storage_identifier', STORAGE_ID),
                duration=int(data['duration']['nanoseconds']),
                starting_time=int(data['starting_time']['nanoseconds_since_epoch']),
                message_count=int(data['message_count']),
                topics=topics,
                compression_format=data.get('compression_format') or '',
                compression_mode=data.get('compression_mode') or '',
                relative_file_paths=[str(p) for p in data.get('relative_file_paths') or []],
                files=files,
                custom_data={str(k): str(v) for k, v in (data.get('custom_data') or {}).items()},
                ros_distro=data.get('ros_distro') or '')
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f'malformed rosbag2 metadata: {err!r}') from err

    @classmethod
    def from_yaml(cls, text: str) -> 'BagMetadata':
        """
        Parse ``metadata.yaml`` or ``serialized_metadata`` text.

        :raises ValueError: if the text is not valid rosbag2 metadata.
        """
        data = yamlfmt.load(text)
        if not isinstance(data, Mapping):
            raise ValueError('rosbag2 metadata is not a YAML mapping')
        return cls.from_dict(data)


def read_metadata_file(bag_dir: Path) -> BagMetadata:
    """
    Read ``<bag_dir>/metadata.yaml`` and set ``bag_size`` to the directory's size.

    :raises FileNotFoundError: if there is no metadata.yaml.
    :raises ValueError: if it is not valid rosbag2 metadata.
    """
    path = Path(bag_dir) / METADATA_FILENAME
    meta = BagMetadata.from_yaml(path.read_text(encoding='utf-8'))
    meta.bag_size = directory_size(Path(bag_dir))
    return meta


def write_metadata_file(bag_dir: Path, meta: BagMetadata) -> Path:
    """Write ``<bag_dir>/metadata.yaml`` atomically (temp file + rename); returns its path."""
    path = Path(bag_dir) / METADATA_FILENAME
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(meta.to_yaml(), encoding='utf-8')
    os.replace(tmp, path)
    return path


def directory_size(path: Path) -> int:
    """Return the total size in bytes of the regular files under ``path`` (recursive)."""
    total = 0
    for root, _dirs, names in os.walk(path):
        for name in names:
            try:
                total += os.path.getsize(os.path.join(root, name))
            except OSError:
                pass
    return total


def ros_distro_from_env(default: str = 'jazzy') -> str:
    """Return ``$ROS_DISTRO`` or ``default`` when unset (the pip-installed ROS sets none)."""
    return os.environ.get('ROS_DISTRO') or default
