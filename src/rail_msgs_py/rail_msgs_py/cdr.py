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
written out by hand. The CDR itself (alignment counted from the end of the 4-byte
encapsulation header, uint32 counts and string lengths, the padding met on the way, the
error of a field past the end) is read by the core's
:class:`rail_core.bag.cdr.CdrReader`, the reader that also decodes our messages in bags
and the JointStates of the raw subscriptions; what is here is the ROS side: which fields
a type has, in which order, and their sizes. Plain CDR, little endian, as Fast DDS writes
it for ROS 2; wide strings are not supported (none of our messages has one). Not on the
hot path: the writers call it once, for their template.
"""
from __future__ import annotations

import importlib
from typing import NamedTuple, Tuple

from rail_core.bag.cdr import HEADER, CdrError, CdrReader

__all__ = ['CdrExtent', 'cdr_extent', 'CdrError']

#: Bytes of the rosidl primitive types.
_SIZES = {
    'boolean': 1, 'octet': 1, 'char': 1, 'uint8': 1, 'int8': 1,
    'int16': 2, 'uint16': 2, 'short': 2, 'unsigned short': 2,
    'int32': 4, 'uint32': 4, 'long': 4, 'unsigned long': 4, 'float': 4,
    'int64': 8, 'uint64': 8, 'long long': 8, 'unsigned long long': 8, 'double': 8,
}


class CdrExtent(NamedTuple):
    """``end``: bytes of the message up to the end of its last field (header included);
    ``padding``: the alignment gaps as ``(start, stop)`` byte ranges, in order."""
    end: int
    padding: Tuple[Tuple[int, int], ...]


def cdr_extent(data, msg_type) -> CdrExtent:
    """The :class:`CdrExtent` of the serialized ``msg_type`` message in ``data`` (bytes
    from ``serialize_message`` or off the wire). Raises :class:`CdrError` if ``data``
    cannot be that message."""
    if len(data) < HEADER or bytes(data[:2]) != b'\x00\x01':
        raise CdrError(f'{msg_type.__name__}: not little-endian plain CDR '
                       f'(encapsulation {bytes(data[:4])!r})')
    r = CdrReader(memoryview(data).cast('B'), msg_type.__name__)
    _message(r, msg_type)
    return CdrExtent(r.pos, tuple(r.padding))


def _message(r: CdrReader, msg_type) -> None:
    for slot in msg_type.SLOT_TYPES:
        _field(r, slot)


def _field(r: CdrReader, t) -> None:
    kind = type(t).__name__
    if kind == 'BasicType':
        size = _SIZES.get(t.typename)
        if size is None:
            raise CdrError(f'{r.what}: field type {t.typename!r} not supported')
        r.align(size)
        r.skip(size, t.typename)
    elif kind in ('UnboundedString', 'BoundedString'):
        r.skip(r.u32('string length'), 'string')
    elif kind in ('UnboundedSequence', 'BoundedSequence'):
        _elements(r, t.value_type, r.u32('sequence length'))
    elif kind == 'Array':
        _elements(r, t.value_type, t.size)
    elif kind == 'NamespacedType':
        _message(r, _message_class(t))
    else:
        raise CdrError(f'{r.what}: field type {kind} not supported')


def _elements(r: CdrReader, t, n: int) -> None:
    size = _SIZES.get(t.typename) if type(t).__name__ == 'BasicType' else None
    if size is None:
        for _ in range(n):
            _field(r, t)
    elif n:                             # a primitive run: one alignment, then n elements
        r.align(size)
        r.skip(size * n, f'{t.typename}[{n}]')


def _message_class(t):
    module = importlib.import_module('.'.join(t.namespaces))
    return getattr(module, t.name)
