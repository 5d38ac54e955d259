"""
``lie-regulator bag-info BAG``: a bag's summary as a dict and as ``ros2 bag info`` text.

The text layout follows rosbag2_py's ``format_bag_meta_data`` (Jazzy): 19-column labels,
sizes in B/KiB/MiB/GiB with one decimal, times as local date and ``sec.nanosec``; after it,
how the file keeps log-time order (:func:`~lie_regulator_ros.bag.reader.log_time_order`,
read from every chunk: backward steps between neighbouring messages, chunks overlapping
earlier ones), which a recording out of order makes every time-ordered reader merge.
ROS-free.
"""

import dataclasses
import datetime
import os
from typing import Any, Dict, Union

from lie_regulator_ros.bag.reader import BagReader
from lie_regulator_ros.bag.reader import log_time_order
from lie_regulator_ros.bag.reader import LogTimeOrder

PathLike = Union[str, os.PathLike]
_INDENT = ' ' * 19


def bag_info(path: PathLike, order: bool = True) -> Dict[str, Any]:
    """
    Summarise a bag (directory or bare ``.mcap``).

    :param path: bag directory or ``.mcap`` file.
    :param order: also read every chunk for ``log_time_order`` (else it is None).
    :returns: ``{path, files, bag_size (bytes), storage_identifier, ros_distro,
        duration_ns, start_ns, end_ns, message_count, topics: [{name, type, message_count,
        serialization_format, offered_qos_profiles, type_description_hash}],
        metadata_source ('metadata.yaml' or 'mcap'), complete (all files closed),
        log_time_order: {messages, backward_steps, worst_step_back_ns, chunks,
        overlapping_chunks} (all files)}``.
    :raises lie_regulator_ros.bag.reader.BagError: if the path is not a readable bag.
    """
    reader = BagReader(path)
    meta = reader.metadata
    total = None
    if order:
        total = LogTimeOrder()
        for file in reader.files:
            total.add(log_time_order(file))
    return {
        'path': str(reader.path),
        'files': list(meta.relative_file_paths),
        'bag_size': int(meta.bag_size),
        'storage_identifier': meta.storage_identifier,
        'ros_distro': meta.ros_distro,
        'duration_ns': int(meta.duration),
        'start_ns': int(meta.starting_time) if meta.message_count else 0,
        'end_ns': int(meta.end_time) if meta.message_count else 0,
        'message_count': int(meta.message_count),
        'topics': [{
            'name': t.name,
            'type': t.type,
            'message_count': int(t.message_count),
            'serialization_format': t.serialization_format,
            'offered_qos_profiles': t.offered_qos_profiles,
            'type_description_hash': t.type_description_hash,
        } for t in meta.topics],
        'metadata_source': reader.metadata_source,
        'complete': reader.complete,
        'log_time_order': dataclasses.asdict(total) if total is not None else None,
    }


def format_size(size: int) -> str:
    """Format a byte count as rosbag2 does (``512 B``, ``1.5 KiB``, ``3.2 MiB``...)."""
    value = float(size)
    units = ['B', 'KiB', 'MiB', 'GiB', 'TiB']
    index = 0
    while value >= 1024 and index < 4:
        value /= 1024
        index += 1
    return f'{value:.0f} {units[index]}' if index == 0 else f'{value:.1f} {units[index]}'


def format_seconds(nanoseconds: int) -> str:
    """Format ns as ``<seconds>.<9-digit nanoseconds>``."""
    seconds, frac = divmod(int(nanoseconds), 1_000_000_000)
    return f'{seconds}.{frac:09d}'


def format_time_point(nanoseconds: int) -> str:
    """Format ns since the epoch as ``Mon dd YYYY HH:MM:SS.nnnnnnnnn (sec.nsec)``, local time."""
    seconds, frac = divmod(int(nanoseconds), 1_000_000_000)
    try:
        local = datetime.datetime.fromtimestamp(seconds)
        date = f'{local:%b} {local.day:2d} {local:%Y}'
        clock = f'{local:%H:%M:%S}.{frac:09d}'
    except (OverflowError, OSError, ValueError):
        date, clock = 'invalid date', f'{frac:09d}'
    return f'{date} {clock} ({format_seconds(nanoseconds)})'


def format_bag_info(info: Dict[str, Any]) -> str:
    """Render :func:`bag_info`'s dict as ``ros2 bag info`` prints it."""
    lines = ['']
    files = info['files'] or ['']
    lines.append('Files:             ' + files[0])
    lines.extend(_INDENT + f for f in files[1:])
    lines.append('Bag size:          ' + format_size(info['bag_size']))
    lines.append('Storage id:        ' + info['storage_identifier'])
    lines.append('ROS Distro:        ' + (info['ros_distro'] or 'unknown'))
    lines.append('Duration:          ' + format_seconds(info['duration_ns']) + 's')
    lines.append('Start:             ' + format_time_point(info['start_ns']))
    lines.append('End:               ' + format_time_point(info['end_ns']))
    lines.append('Messages:          ' + str(info['message_count']))
    topics = [f"Topic: {t['name']} | Type: {t['type']} | Count: {t['message_count']} | "
              f"Serialization Format: {t['serialization_format']}" for t in info['topics']]
    lines.append('Topic information: ' + (topics[0] if topics else ''))
    lines.extend(_INDENT + t for t in topics[1:])
    lines.append('Service:           0')
    lines.append('Service information: ')
    order = info.get('log_time_order')
    if order is not None:
        lines.append(f"Log-time order:    {order['backward_steps']} messages written after a "
                     f"later one (worst {order['worst_step_back_ns'] / 1e6:.3f} ms back); "
                     f"{order['overlapping_chunks']} of {order['chunks']} chunks overlap "
                     'an earlier one')
    if not info['complete']:
        lines.append('Warning: a storage file has no summary (unclosed recording); '
                     'run `lie-regulator bag-recover` on it.')
    return '\n'.join(lines) + '\n'
