"""
Helpers shared by the recorder and the player: message classes by name, type hashes, times.

Importing this module does not import rclpy; the message modules are imported on demand.
"""

import importlib
import re
from typing import Any, Optional, Type

_TYPE_RE = re.compile(r'^([A-Za-z][A-Za-z0-9_]*)/(msg|srv|action)/([A-Za-z][A-Za-z0-9_]*)$')


def import_message_type(type_name: str) -> Optional[Type[Any]]:
    """
    Return the Python class of a ROS message type, or None if it cannot be imported.

    :param type_name: ``pkg/msg/Type`` (as reported by the ROS graph).
    :returns: the generated message class (which carries the type support), or None for a
        malformed name or a package whose Python bindings are not installed.
    """
    match = _TYPE_RE.match(type_name)
    if match is None:
        return None
    package, kind, name = match.groups()
    try:
        module = importlib.import_module(f'{package}.{kind}')
    except (ImportError, ValueError):
        return None
    cls = getattr(module, name, None)
    if cls is None or not hasattr(cls, '_TYPE_SUPPORT'):
        return None
    return cls


def type_hash_string(type_hash: Any) -> str:
    """
    Return a ``TypeHash`` as rosbag2 stores it (``RIHS01_<hex>``), or ``''`` if it is unset.

    :param type_hash: an ``rclpy.type_hash.TypeHash`` (version <= 0 means unknown).
    """
    text = str(type_hash)
    return text if text.startswith('RIHS') else ''
