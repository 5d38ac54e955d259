"""
Complete message definitions (``ros2msg`` / ``ros2idl``) from installed interface files.

This mirrors rosbag2 Jazzy's ``rosbag2_cpp::LocalMessageDefinitionSource``:

* the root type's ``.msg`` text comes first, unchanged (comments included);
* then every dependency, once, depth-first: the dependencies of one definition are visited
  in sorted order (rosbag2 collects them in a ``std::set``), each preceded by a newline, a line
  of 80 ``=`` and a line ``MSG: <name>`` where ``<name>`` is the dependency as written in the
  field type (``pkg/Type``; a bare ``Type`` is qualified with the package of the definition
  that uses it);
* if some ``.msg`` is missing, the whole definition falls back to ``.idl`` files
  (encoding ``ros2idl``, every definition, the root included, preceded by the delimiter and
  ``IDL: pkg/msg/Type``);
* a type name that is not ``pkg/Type`` or ``pkg/msg/Type`` gives encoding ``unknown`` and an
  empty text; a type whose files are not found gives encoding ``''`` and an empty text
  (rosbag2's ``MessageDefinition::empty_message_definition_for``).

Interface files are looked up through the ament resource index (``share/ament_index/
resource_index/packages/<pkg>``) of every prefix in ``AMENT_PREFIX_PATH`` and of the running
interpreter's prefix (``sys.prefix``; the project venv is an ament prefix). ROS-free.
"""

from dataclasses import dataclass
import functools
import os
from pathlib import Path
import re
import sys
from typing import Dict, List, Optional, Set, Tuple

DELIMITER = '=' * 80 + '\n'
MAX_RECURSION_DEPTH = 50

# Same patterns as rosbag2_cpp/src/rosbag2_cpp/message_definitions/
# local_message_definition_source.cpp (ECMAScript regex; Python's `re` behaves the same here).
PACKAGE_TYPENAME_REGEX = re.compile(r'^([a-zA-Z0-9_]+)/(?:msg/|srv/)?([a-zA-Z0-9_]+)$')
MSG_FIELD_TYPE_REGEX = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
IDL_FIELD_TYPE_REGEX = re.compile(r'(?:^|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)')
PRIMITIVE_TYPES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string'})


@dataclass(frozen=True)
class MessageDefinition:
    """
    A complete message definition, as stored in an MCAP schema record.

    :ivar type_name: ROS type name, ``pkg/msg/Type``.
    :ivar encoding: ``ros2msg``, ``ros2idl``, ``unknown`` or ``''`` (nothing found).
    :ivar text: the concatenated definition text (UTF-8 when encoded), ``''`` if none.
    """

    type_name: str
    encoding: str
    text: str

    @property
    def data(self) -> bytes:
        """Return the definition text as UTF-8 bytes (the MCAP schema ``data``)."""
        return self.text.encode('utf-8')


class DefinitionNotFoundError(LookupError):
    """No interface file was found for a type."""


class TypenameNotUnderstoodError(ValueError):
    """A type name is not of the form ``pkg/Type`` or ``pkg/msg/Type``."""


def ament_prefixes() -> List[Path]:
    """
    Return the ament prefixes searched for interface files, in search order.

    :returns: the entries of ``AMENT_PREFIX_PATH`` followed by ``sys.prefix`` when it holds an
        ament resource index, without duplicates.
    """
    prefixes: List[Path] = []
    for entry in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if entry:
            prefixes.append(Path(entry))
    own = Path(sys.prefix)
    if (own / 'share' / 'ament_index').is_dir():
        prefixes.append(own)
    unique: List[Path] = []
    for prefix in prefixes:
        if prefix not in unique:
            unique.append(prefix)
    return unique


@functools.lru_cache(maxsize=None)
def _package_share(package: str, prefixes: Tuple[Path, ...]) -> Optional[Path]:
    for prefix in prefixes:
        marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / package
        if marker.is_file():
            return prefix / 'share' / package
    return None


def package_share_directory(package: str) -> Optional[Path]:
    """
    Return ``<prefix>/share/<package>`` of the first prefix that registers ``package``.

    :param package: ROS package name, e.g. ``geometry_msgs``.
    :returns: the share directory, or None if no prefix's resource index lists the package.
    """
    return _package_share(package, tuple(ament_prefixes()))


def split_type_name(type_name: str) -> Tuple[str, str]:
    """
    Split ``pkg/Type`` or ``pkg/msg/Type`` into ``(pkg, Type)``.

    :raises TypenameNotUnderstoodError: for any other form.
    """
    match = PACKAGE_TYPENAME_REGEX.match(type_name)
    if match is None:
        raise TypenameNotUnderstoodError(type_name)
    return match.group(1), match.group(2)


def parse_msg_dependencies(text: str, package_context: str) -> Set[str]:
    """
    Return the non-primitive field types of a ``.msg`` text, as rosbag2 does.

    :param text: ``.msg`` file contents.
    :param package_context: package of the definition, used to qualify bare type names.
    :returns: set of ``pkg/Type`` names (as written, or qualified with ``package_context``).
    """
    deps: Set[str] = set()
    for match in MSG_FIELD_TYPE_REGEX.finditer(text):
        field_type = match.group(1)
        if field_type in PRIMITIVE_TYPES:
            continue
        if '/' not in field_type:
            deps.add(package_context + '/' + field_type)
        else:
            deps.add(field_type)
    return deps


def parse_idl_dependencies(text: str) -> Set[str]:
    """Return the ``#include``-d types of an ``.idl`` text (``pkg/msg/Type``)."""
    return {m.group(1) for m in IDL_FIELD_TYPE_REGEX.finditer(text)}


class MessageDefinitionSource:
    """Resolve and cache complete message definitions from the installed interface files."""

    def __init__(self, prefixes: Optional[List[Path]] = None) -> None:
        """Create a source searching ``prefixes`` (default: :func:`ament_prefixes`)."""
        self._prefixes = tuple(prefixes) if prefixes is not None else None
        self._specs: Dict[Tuple[str, str], Tuple[str, List[str]]] = {}
        self._cache: Dict[str, MessageDefinition] = {}

    def _share(self, package: str) -> Optional[Path]:
        prefixes = self._prefixes if self._prefixes is not None else tuple(ament_prefixes())
        return _package_share(package, prefixes)

    def _load(self, type_name: str, fmt: str) -> Tuple[str, List[str]]:
        key = (type_name, fmt)
        if key in self._specs:
            return self._specs[key]
        package, name = split_type_name(type_name)
        share = self._share(package)
        if share is None:
            raise DefinitionNotFoundError(type_name)
        path = share / 'msg' / (name + '.' + fmt)
        try:
            text = path.read_text(encoding='utf-8')
        except OSError:
            raise DefinitionNotFoundError(type_name) from None
        if fmt == 'msg':
            deps = parse_msg_dependencies(text, package)
        else:
            deps = parse_idl_dependencies(text)
        spec = (text, sorted(deps))
        self._specs[key] = spec
        return spec

    def _full_text(self, root: str, fmt: str) -> str:
        seen: Set[str] = set()
        tag = 'MSG: ' if fmt == 'msg' else 'IDL: '

        def append(type_name: str, depth: int) -> str:
            if depth <= 0:
                raise RecursionError('Reached max recursion depth resolving ' + root)
            text, deps = self._load(type_name, fmt)
            parts = [text]
            for dep in deps:
                if dep not in seen:
                    seen.add(dep)
                    parts.append('\n' + DELIMITER + tag + dep + '\n')
                    parts.append(append(dep, depth - 1))
            return ''.join(parts)

        if fmt == 'msg':
            return append(root, MAX_RECURSION_DEPTH)
        return DELIMITER + tag + root + '\n' + append(root, MAX_RECURSION_DEPTH)

    def get(self, type_name: str) -> MessageDefinition:
        """
        Return the complete definition of ``type_name`` (``pkg/msg/Type``); never raises.

        :param type_name: ROS message type name.
        :returns: a :class:`MessageDefinition`; see the module docstring for the encodings.
        """
        cached = self._cache.get(type_name)
        if cached is not None:
            return cached
        try:
            try:
                result = MessageDefinition(type_name, 'ros2msg', self._full_text(type_name, 'msg'))
            except DefinitionNotFoundError:
                result = MessageDefinition(type_name, 'ros2idl', self._full_text(type_name, 'idl'))
        except TypenameNotUnderstoodError:
            result = MessageDefinition(type_name, 'unknown', '')
        except (DefinitionNotFoundError, RecursionError, UnicodeDecodeError):
            result = MessageDefinition(type_name, '', '')
        self._cache[type_name] = result
        return result


_DEFAULT_SOURCE = MessageDefinitionSource()


def get_message_definition(type_name: str) -> MessageDefinition:
    """
    Return the complete message definition of ``type_name`` from the installed files.

    :param type_name: e.g. ``geometry_msgs/msg/WrenchStamped``.
    :returns: a :class:`MessageDefinition` (empty text and encoding ``''`` or ``unknown`` when
        no definition can be found; never raises).
    """
    return _DEFAULT_SOURCE.get(type_name)
