"""Where a serialized ROS 2 message ends, and which of its bytes are alignment padding.

rclpy's ``serialize_message`` leaves two kinds of bytes that are not the message: 4-8
*trailing* bytes after the last field (its buffer is rounded up; the strict ``rosbags``
reader refuses them in a bag) and the *alignment padding* CDR skips before a field
(uninitialised memory: it differs from one call to the next). The writers that patch a
template (:class:`~rail_msgs_py.convert.JointStateWriter`,
:class:`~rail_msgs_py.convert.CommandWriter`) cut the first and zero the second, so that
equal samples give equal bytes whatever was in memory.

:func:`cdr_extent` walks the bytes by the message type's own field description
(``SLOT_TYPES``, from ``rosidl_parser``), so it serves any message without a layout
written out by hand. Plain CDR (XCDR1) as Fast DDS writes it for ROS 2: a 4-byte
encapsulation header, then every primitive aligned to its size (at most 8) counted from
the end of that header; strings as a uint32 length (including the NUL) and the bytes;
sequences as a uint32 count and the elements; fixed arrays as the elements alone. Wide
strings are not supported (none of our messages has one). Not on the hot path: the
writers call it once, for their template.
"""
from __future__ import annotations

import importlib
import struct
from typing import List, NamedTuple, Tuple

__all__ = ['CdrExtent', 'cdr_extent', 'CdrError']

_HEADER = 4                     # encapsulation header: b'\x00\x01\x00\x00' (plain CDR, LE)
_U32 = struct.Struct('<I')
_SIZES = {
    'boolean': 1, 'octet': 1, 'char': 1, 'uint8': 1, 'int8': 1,
    'int16': 2, 'uint16': 2, 'short': 2, 'unsigned short': 2,
    'int32': 4, 'uint32': 4, 'long': 4, 'unsigned long': 4, 'float': 4,
    'int64': 8, 'uint64': 8, 'long long': 8, 'unsigned long long': 8, 'double': 8,
}


class CdrError(ValueError):
    """The bytes are not a serialized message of the type (too short, a count past the
    end, an unsupported field type)."""


class CdrExtent(NamedTuple):
    """``end``: bytes of the message up to the end of its last field (header included);
    ``padding``: the alignment gaps as ``(start, stop)`` byte ranges, in order."""
    end: int
    padding: Tuple[Tuple[int, int], ...]


def cdr_extent(data, msg_type) -> CdrExtent:
    """The :class:`CdrExtent` of the serialized ``msg_type`` message in ``data`` (bytes
    from ``serialize_message`` or off the wire). Raises :class:`CdrError` if ``data``
    cannot be that message."""
    if len(data) < _HEADER or bytes(data[:2]) != b'\x00\x01':
        raise CdrError(f'{msg_type.__name__}: not little-endian plain CDR '
                       f'(encapsulation {bytes(data[:4])!r})')
    walk = _Walk(memoryview(data).cast('B'), msg_type.__name__)
    walk.message(msg_type)
    return CdrExtent(walk.o, tuple(walk.pads))


class _Walk:
    __slots__ = ('data', 'o', 'pads', 'what')

    def __init__(self, data: memoryview, what: str):
        self.data, self.o, self.what = data, _HEADER, what
        self.pads: List[Tuple[int, int]] = []

    def align(self, k: int) -> None:
        pad = -(self.o - _HEADER) % k
        if pad:
            self.pads.append((self.o, self.o + pad))
            self.take(pad)

    def take(self, n: int) -> None:
        if self.o + n > len(self.data):
            raise CdrError(f'{self.what}: {len(self.data)} bytes end inside a field '
                           f'(at byte {self.o}, {n} more needed)')
        self.o += n

    def count(self) -> int:
        self.align(4)
        self.take(4)
        return _U32.unpack_from(self.data, self.o - 4)[0]

    def message(self, msg_type) -> None:
        for slot in msg_type.SLOT_TYPES:
            self.field(slot)

    def field(self, t) -> None:
        kind = type(t).__name__
        if kind == 'BasicType':
            size = _SIZES.get(t.typename)
            if size is None:
                raise CdrError(f'{self.what}: field type {t.typename!r} not supported')
            self.align(size)
            self.take(size)
        elif kind in ('UnboundedString', 'BoundedString'):
            self.take(self.count())
        elif kind in ('UnboundedSequence', 'BoundedSequence'):
            self.elements(t.value_type, self.count())
        elif kind == 'Array':
            self.elements(t.value_type, t.size)
        elif kind == 'NamespacedType':
            self.message(_message_class(t))
        else:
            raise CdrError(f'{self.what}: field type {kind} not supported')

    def elements(self, t, n: int) -> None:
        size = _SIZES.get(t.typename) if type(t).__name__ == 'BasicType' else None
        if size is None:
            for _ in range(n):
                self.field(t)
        elif n:                         # a primitive run: one alignment, then n elements
            self.align(size)
            self.take(size * n)


def _message_class(t):
    module = importlib.import_module('.'.join(t.namespaces))
    return getattr(module, t.name)
