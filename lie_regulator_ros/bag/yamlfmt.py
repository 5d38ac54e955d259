"""
A tiny YAML emitter that reproduces yaml-cpp's block output, as rosbag2 writes it.

rosbag2 serialises ``metadata.yaml``, the ``serialized_metadata`` of the MCAP ``rosbag2``
metadata record and the ``offered_qos_profiles`` channel metadata with yaml-cpp
(``YAML::Dump`` / ``operator<<``). Its block style is: two-space indentation, a sequence
under a map key indented by two more spaces than the key, the first key of a map inside a
sequence item on the ``- `` line, ``~`` for a null node (an empty ``custom_data`` map),
``[]`` for an empty sequence, ``""`` for an empty string, ``true``/``false`` for booleans and
no trailing newline. Reading is left to ``yaml.safe_load``. ROS-free.
"""

import json
from typing import Any, List, Mapping, Sequence

import yaml

_RESERVED = frozenset({
    '~', 'null', 'true', 'false', 'yes', 'no', 'on', 'off', 'y', 'n'})


def scalar(value: Any) -> str:
    """
    Format one scalar as yaml-cpp would (strings plain when unambiguous, else quoted).

    :param value: None, bool, int, float or str.
    :returns: the YAML text of the scalar.
    :raises TypeError: for any other type.
    """
    if value is None:
        return '~'
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if not isinstance(value, str):
        raise TypeError(f'cannot emit {type(value).__name__} as a YAML scalar')
    if _plain_ok(value):
        return value
    return json.dumps(value, ensure_ascii=False)


def _plain_ok(text: str) -> bool:
    if not text or text.lower() in _RESERVED or text != text.strip():
        return False
    if text[0] in '-?:,[]{}#&*!|>\'"%@`' or ': ' in text or ' #' in text:
        return False
    if text.endswith(':') or any(ord(c) < 0x20 for c in text):
        return False
    try:
        return yaml.safe_load(text) == text
    except yaml.YAMLError:
        return False


def _is_collection(value: Any) -> bool:
    return isinstance(value, (Mapping, list, tuple)) and len(value) > 0


def _inline(value: Any) -> str:
    if isinstance(value, Mapping):
        return '~'  # an empty map: yaml-cpp emits the (null) node rosbag2 builds for it
    if isinstance(value, (list, tuple)):
        return '[]'
    return scalar(value)


def _emit_map(mapping: Mapping, indent: int, first_prefix: str, lines: List[str]) -> None:
    for index, (key, value) in enumerate(mapping.items()):
        prefix = first_prefix if index == 0 else ' ' * indent
        head = prefix + scalar(str(key)) + ':'
        if _is_collection(value):
            lines.append(head)
            _emit_value(value, indent + 2, lines)
        else:
            lines.append(head + ' ' + _inline(value))


def _emit_seq(items: Sequence, indent: int, lines: List[str]) -> None:
    for item in items:
        prefix = ' ' * indent + '- '
        if isinstance(item, Mapping) and item:
            _emit_map(item, indent + 2, prefix, lines)
        elif isinstance(item, (list, tuple)) and item:
            lines.append(prefix.rstrip())
            _emit_seq(item, indent + 2, lines)
        else:
            lines.append(prefix + _inline(item))


def _emit_value(value: Any, indent: int, lines: List[str]) -> None:
    if isinstance(value, Mapping):
        _emit_map(value, indent, ' ' * indent, lines)
    else:
        _emit_seq(value, indent, lines)


def dump(value: Any) -> str:
    """
    Emit ``value`` (nested dicts/lists of scalars) in yaml-cpp block style.

    :param value: a mapping, a sequence or a scalar; dict order is kept.
    :returns: YAML text without a trailing newline, as ``YAML::Dump`` returns it.
    """
    if not _is_collection(value):
        return _inline(value)
    lines: List[str] = []
    _emit_value(value, 0, lines)
    return '\n'.join(lines)


def load(text: str) -> Any:
    """Parse YAML text (``yaml.safe_load``); an empty text gives None."""
    return yaml.safe_load(text) if text else None
