"""
The DDS padding at the end of a received CDR payload, and its removal (ROS-free).

Fast DDS sends a serialised payload padded with zero bytes to a multiple of 4 (encapsulation
header included) when the message comes from another process, so a raw subscription can
hand the recorder up to 3 bytes more than ``rclpy.serialization.serialize_message`` (and a
publisher tap) gives for the same message.  The RTPS/XTypes encapsulation header (bytes
0-1 the representation, 2-3 the options) has a field for it: the two least significant bits
of the options count the padding bytes at the end (XTypes 1.3, 7.6.3.1.2; OpenDDS's
``EncapsulationHeader::set_encapsulation_options`` writes them, Fast CDR 2.3's
``Cdr::set_dds_cdr_options`` computes them).  The Fast DDS of ROS 2 Jazzy pads but leaves the
options 0, so the padding can only be told from data by the message's own length, which
needs its type.

:func:`strip_padding` therefore uses both: padding bits in the options (removed, the bits
cleared), else, for a payload that could be padded at all (plain CDR, a multiple of 4 bytes
long, ending with a zero byte), the serialised length that :class:`CdrLayout` reads off
the payload from the type's definition (the ``ros2msg`` text the bag stores as the schema),
and it removes the zero bytes beyond it.  Anything it cannot decide (an unknown type, a
``wstring``, an encapsulation other than plain CDR, a payload shorter than its layout, a
non-zero tail) is returned unchanged: the recorder never drops or alters data it does not
understand.
"""

import re
import struct
from typing import Callable, Dict, List, Optional, Tuple

#: The plain CDR (XCDR1) representation identifiers: big-endian, little-endian.
CDR_BE, CDR_LE = b'\x00\x00', b'\x00\x01'
PADDING_BITS = 0x03             # of the options' second byte (the two LSBs of the uint16)
_DELIMITER = '\n' + '=' * 80 + '\n'
_PRIMITIVES = {
    'bool': 1, 'byte': 1, 'char': 1, 'int8': 1, 'uint8': 1, 'int16': 2, 'uint16': 2,
    'int32': 4, 'uint32': 4, 'float32': 4, 'int64': 8, 'uint64': 8, 'float64': 8}
_FIELD = re.compile(r'^([A-Za-z0-9_/]+)(<=\d+)?(\[(?:<=)?(\d*)\])?$')
_NAME = re.compile(r'([A-Za-z][A-Za-z0-9_]*)\s*(=)?')
_UINT32 = {CDR_LE: struct.Struct('<I').unpack_from, CDR_BE: struct.Struct('>I').unpack_from}

# A layout is a tuple of operations, run from the first byte after the encapsulation:
#   ('p', align, size)   a block of primitives: align, then skip size bytes
#   ('s',)               a string: uint32 length (NUL included), then the bytes
#   ('q', align, size)   a sequence of primitives: uint32 count, then (if not empty) align
#                        and count * size bytes
#   ('Q', ops)           a sequence of anything else: uint32 count, then count times ops
#   ('A', n, ops)        an array of n non-primitive elements
Ops = Tuple[tuple, ...]


class LayoutError(ValueError):
    """A message definition cannot be turned into a CDR layout (the field is named)."""


def _split_definition(type_name: str, text: str) -> Dict[str, str]:
    """Return ``pkg/Type`` -> its ``.msg`` text, from a complete ros2msg definition."""
    sections = text.split(_DELIMITER)
    out = {_short(type_name): sections[0]}
    for section in sections[1:]:
        head, _, body = section.partition('\n')
        if not head.startswith('MSG: '):
            raise LayoutError(f'{type_name}: definition section {head!r} is not "MSG: <type>"')
        out[_short(head[5:].strip())] = body
    return out


def _short(type_name: str) -> str:
    """Return ``pkg/Type`` for ``pkg/msg/Type`` or ``pkg/Type``."""
    parts = type_name.split('/')
    return f'{parts[0]}/{parts[-1]}' if len(parts) > 1 else type_name


def _fields(text: str) -> List[Tuple[str, str]]:
    """Return (type, name) of the fields of one ``.msg`` text (constants left out)."""
    fields = []
    for raw in text.split('\n'):
        line = raw.strip()
        if not line or line.startswith('#'):
            continue
        parts = line.split(None, 1)
        if len(parts) < 2:
            raise LayoutError(f'line {line!r} has no field name')
        match = _NAME.match(parts[1])
        if match is None:
            raise LayoutError(f'line {line!r} has no valid field name')
        if match.group(2) is None:
            fields.append((parts[0], match.group(1)))
    return fields


def _merge(ops: List[tuple]) -> Ops:
    """Join neighbouring primitive blocks that need no padding between them."""
    out: List[tuple] = []
    for op in ops:
        if out and op[0] == 'p' and out[-1][0] == 'p':
            _, align, size = out[-1]
            if op[1] <= align and size % op[1] == 0:
                out[-1] = ('p', align, size + op[2])
                continue
        out.append(op)
    return tuple(out)


def _compile(name: str, texts: Dict[str, str], depth: int = 0) -> List[tuple]:
    if depth > 50:
        raise LayoutError(f'{name}: nested more than 50 levels')
    if name not in texts:
        raise LayoutError(f'{name}: no definition in the schema')
    package = name.split('/')[0]
    fields = _fields(texts[name])
    if not fields:           # rosidl adds one uint8 to an empty message
        return [('p', 1, 1)]
    ops: List[tuple] = []
    for field_type, field_name in fields:
        match = _FIELD.match(field_type)
        if match is None:
            raise LayoutError(f'{name}.{field_name}: type {field_type!r} not understood')
        base, array, count = match.group(1), match.group(3), match.group(4)
        fixed = array is not None and '<=' not in array and count != ''
        if base in _PRIMITIVES:
            size = _PRIMITIVES[base]
            if array is None:
                ops.append(('p', size, size))
            elif fixed:
                ops.append(('p', size, size * int(count)))
            else:
                ops.append(('q', size, size))
            continue
        if base == 'string':
            element: List[tuple] = [('s',)]
        elif base in ('wstring', 'wchar'):
            raise LayoutError(f'{name}.{field_name}: {base} is not supported')
        else:
            element = _compile(_short(base if '/' in base else f'{package}/{base}'), texts,
                               depth + 1)
        if array is None:
            ops.extend(element)
        elif fixed:
            ops.append(('A', int(count), _merge(element)))
        else:
            ops.append(('Q', _merge(element)))
    return ops


def _run(ops: Ops, data: bytes, pos: int, size: int, uint32: Callable) -> int:
    """Return the offset after `ops` from `pos` (origin: byte 4); raise IndexError past end."""
    for op in ops:
        kind = op[0]
        if kind == 'p':
            align = op[1]
            pos = ((pos - 4 + align - 1) & -align) + 4 + op[2]
        elif kind == 's':
            pos = ((pos - 4 + 3) & -4) + 4
            pos += 4 + uint32(data, pos)[0]
        elif kind == 'q':
            pos = ((pos - 4 + 3) & -4) + 4
            count = uint32(data, pos)[0]
            pos += 4
            if count:
                align = op[1]
                pos = ((pos - 4 + align - 1) & -align) + 4 + count * op[2]
        else:
            if kind == 'Q':
                pos = ((pos - 4 + 3) & -4) + 4
                count = uint32(data, pos)[0]
                pos += 4
                inner = op[1]
            else:
                count, inner = op[1], op[2]
            if count > size:
                raise IndexError('element count beyond the payload')
            for _ in range(count):
                pos = _run(inner, data, pos, size, uint32)
        if pos > size:
            raise IndexError('field beyond the payload')
    return pos


class CdrLayout:
    """
    Where a plain-CDR payload of one message type ends, read from the payload itself.

    Built from the type's complete ``ros2msg`` definition (:mod:`.msgdefs`, the MCAP
    schema text): fields in order, nested types inline, primitives aligned to their size
    (8 for 64-bit ones, XCDR1 as ROS 2 serialises), strings and sequences with their uint32
    length.  A type with only fixed-size fields has a constant length.
    """

    def __init__(self, type_name: str, definition: str) -> None:
        """Compile `definition` of `type_name`; raise LayoutError if it cannot."""
        self.type_name = type_name
        self.ops = _merge(_compile(_short(type_name), _split_definition(type_name, definition)))
        self.fixed: Optional[int] = None
        if all(op[0] == 'p' for op in self.ops):
            self.fixed = _run(self.ops, b'', 4, 1 << 62, _UINT32[CDR_LE])

    def end(self, data: bytes) -> Optional[int]:
        """Return the serialised length of `data` (header included), None if not CDR of it."""
        if self.fixed is not None:
            return self.fixed if len(data) >= self.fixed else None
        uint32 = _UINT32.get(data[:2])
        if uint32 is None:
            return None
        try:
            return _run(self.ops, data, 4, len(data), uint32)
        except (IndexError, struct.error):
            return None


def layout_for(type_name: str, definition: str) -> Optional[CdrLayout]:
    """Return the :class:`CdrLayout` of a type, or None if its definition has none."""
    if not definition:
        return None
    try:
        return CdrLayout(type_name, definition)
    except LayoutError:
        return None


def strip_padding(data: bytes, layout: Optional[CdrLayout] = None) -> bytes:
    """
    Return `data` without the DDS padding at its end (the same object if there is none).

    Padding counted in the options' two least significant bits is removed and the bits
    cleared; otherwise, a plain-CDR payload that is a multiple of 4 bytes long and ends
    with a zero byte loses the zero bytes (at most 3) beyond the length `layout` reads off
    it.  Everything else is returned unchanged.
    """
    size = len(data)
    if size < 4:
        return data
    pad = data[3] & PADDING_BITS
    if pad:
        if size - 4 >= pad and not any(data[size - pad:]):
            return data[:3] + bytes((data[3] & ~PADDING_BITS,)) + data[4:size - pad]
        return data
    if size & 3 or data[-1] or layout is None or data[:2] not in _UINT32:
        return data
    end = layout.end(data)
    if end is None or not size - 3 <= end < size or any(data[end:]):
        return data
    return data[:end]
