"""CDR deserialisation of the rail stack's message types, without ROS.

Plain CDR (XCDR1) as Fast DDS writes it for ROS 2: a 4-byte encapsulation header
(``00 01`` little endian, ``00 00`` big endian, then two option bytes), every primitive
aligned to its size (at most 8) counted from the end of that header, strings as a uint32
length (including the NUL) and the bytes, sequences as a uint32 count and the elements.

- :class:`CdrReader` reads those primitives from one serialized message and records the
  bytes it passed over that change from one message of a stream to the next: alignment
  padding (rclpy leaves it uninitialised), stamps and float64 runs.
- :func:`read_joint_state` is the reader of a serialized ``sensor_msgs/msg/JointState``:
  stamp, frame id, names, where the three float64 arrays sit and where the message ends.
  The bag reader decodes with it, and so does the raw-subscription parser of the nodes
  (:class:`rail_msgs_py.convert.JointStateParser`), which passes the name block of the
  previous message so that a stream's names are compared, not decoded again.
- :func:`decode_message` turns one message of :data:`DECODABLE_TYPES` into a dict.
- :class:`FixedLayout` is the byte layout of a message whose stream differs only in
  stamps and values: it checks and reads many messages at once (the bag's bulk path).
"""
from __future__ import annotations

import struct
from typing import Callable, Dict, List, NamedTuple, Optional, Tuple

import numpy as np

from rail_core.bag.errors import BagError
from rail_core.signals import CLOCK_TYPE, DIAGNOSTIC_ARRAY, FLOAT64_MULTI_ARRAY, JOINT_STATE

__all__ = [
    'CdrError', 'CdrReader', 'NameBlock', 'JointStateCdr', 'read_joint_state',
    'decode_message', 'normalise_type', 'FixedLayout', 'JOINT_STATE_ARRAYS',
    'FIXED_LAYOUT_TYPES', 'DECODABLE_TYPES', 'HEADER', 'NS',
]

NS = 1_000_000_000
#: Bytes of the encapsulation header; alignment counts from its end.
HEADER = 4
#: The float64 sequences of a JointState, in wire order.
JOINT_STATE_ARRAYS = ('position', 'velocity', 'effort')
#: Types decoded in bulk (fixed layout for fixed names/lengths).
FIXED_LAYOUT_TYPES = (JOINT_STATE, FLOAT64_MULTI_ARRAY, CLOCK_TYPE)
#: Types this module decodes at all (the bag reader counts the others, unread).
DECODABLE_TYPES = FIXED_LAYOUT_TYPES + (DIAGNOSTIC_ARRAY,)

_U32 = {o: struct.Struct(o + 'I').unpack_from for o in '<>'}
_I32 = {o: struct.Struct(o + 'i').unpack_from for o in '<>'}
_TIME = {o: struct.Struct(o + 'iI').unpack_from for o in '<>'}    # builtin_interfaces/Time


class CdrError(BagError):
    """The bytes are not a serialized message of the type: shorter than a field says, an
    unsupported encapsulation, a string that is not NUL-terminated UTF-8."""


def normalise_type(name: str) -> str:
    """``pkg/msg/Type`` from ``pkg/msg/Type`` or ``pkg/Type``."""
    parts = name.split('/')
    return f'{parts[0]}/msg/{parts[-1]}' if len(parts) == 2 else name


# ====================================================================== primitives
class CdrReader:
    """Reads the primitives of one serialized message, front to back.

    Parameters
    ----------
    buf : bytes, bytearray or memoryview (of bytes)
        The message with its encapsulation header; bytes after the last field are never
        read (rclpy's buffers carry a few).
    what : str
        How error texts name the message.

    Attributes
    ----------
    pos : int
        Where the next field starts (after the last one read: the message's extent).
    order : str
        ``'<'`` or ``'>'`` (the encapsulation's byte order).
    padding : list of (start, stop)
        The alignment gaps passed over, in order.
    floats : list of (offset, count)
        The non-empty float64 runs read by :meth:`f64_seq`, in order.
    stamps : list of int
        Offsets of the ``builtin_interfaces/Time`` stamps read (8 bytes each).
    """

    __slots__ = ('buf', 'pos', 'end', 'order', 'what', 'padding', 'floats', 'stamps',
                 '_u32')

    def __init__(self, buf, what: str = 'CDR message'):
        n = len(buf)
        if n < HEADER:
            raise CdrError(f'{what} of {n} bytes: shorter than its 4-byte header')
        if buf[0] != 0 or buf[1] not in (0, 1):
            raise CdrError(f'{what}: unsupported encapsulation {bytes(buf[:2]).hex()} '
                           '(expected 0001 little endian or 0000 big endian)')
        self.buf, self.pos, self.end, self.what = buf, HEADER, n, what
        self.order = '<' if buf[1] == 1 else '>'
        self._u32 = _U32[self.order]
        self.padding: List[Tuple[int, int]] = []
        self.floats: List[Tuple[int, int]] = []
        self.stamps: List[int] = []

    def truncated(self, field: str, at: int, n: int) -> CdrError:
        """The error of a field of ``n`` bytes at ``at`` that the message does not hold."""
        return CdrError(f'{self.what} truncated: its {self.end} bytes end inside a field '
                        f'({field}: {n} bytes at byte {at})')

    def align(self, k: int) -> None:
        """Skip the padding that aligns the next field to ``k`` bytes."""
        p = self.pos
        pad = -(p - HEADER) % k
        if pad:
            if p + pad > self.end:
                raise self.truncated('padding', p, pad)
            self.padding.append((p, p + pad))
            self.pos = p + pad

    def skip(self, n: int, field: str) -> int:
        """Pass over ``n`` bytes (no alignment); returns where they start."""
        p = self.pos
        if p + n > self.end:
            raise self.truncated(field, p, n)
        self.pos = p + n
        return p

    def u32(self, field: str = 'uint32') -> int:
        self.align(4)
        return self._u32(self.buf, self.skip(4, field))[0]

    def i32(self, field: str = 'int32') -> int:
        self.align(4)
        return _I32[self.order](self.buf, self.skip(4, field))[0]

    def u8(self, field: str = 'uint8') -> int:
        return self.buf[self.skip(1, field)]

    def stamp(self, field: str = 'stamp') -> Tuple[int, int]:
        """``(sec, nanosec)`` of a ``builtin_interfaces/Time`` (nanosec unchecked)."""
        self.align(4)
        p = self.skip(8, field)
        self.stamps.append(p)
        return _TIME[self.order](self.buf, p)

    def string(self, field: str = 'string') -> str:
        n = self.u32(field)
        p = self.skip(n, field)
        if n == 0:
            return ''
        if self.buf[p + n - 1] != 0:
            raise CdrError(f'{self.what}: {field} is not NUL-terminated')
        try:
            return bytes(self.buf[p:p + n - 1]).decode('utf-8')
        except UnicodeDecodeError:
            raise CdrError(f'{self.what}: {field} is not UTF-8') from None

    def f64_seq(self, field: str) -> Tuple[int, int]:
        """``(offset, count)`` of a float64 sequence (offset: where it would start if
        empty)."""
        n = self.u32(field)
        if n == 0:
            return self.pos, 0
        self.align(8)
        p = self.skip(8 * n, field)
        self.floats.append((p, n))
        return p, n

    def f64_array(self, offset: int, n: int) -> np.ndarray:
        """A native float64 copy of the ``n`` values at ``offset``."""
        if n == 0:
            return np.zeros(0)
        return np.frombuffer(self.buf, dtype=self.order + 'f8', count=n,
                             offset=offset).astype(np.float64)


# ====================================================================== JointState
class NameBlock(NamedTuple):
    """The ``name`` sequence of a JointState as it sits in the bytes: count and strings
    (``raw``), the names, and the alignment padding inside it (offsets from its start;
    the block starts 4-aligned and aligns only to 4, so they do not depend on where)."""

    raw: bytes
    names: Tuple[str, ...]
    padding: Tuple[Tuple[int, int], ...]


class JointStateCdr(NamedTuple):
    """Where the fields of one serialized ``sensor_msgs/msg/JointState`` are."""

    sec: int
    nanosec: int
    frame_id: str
    names: NameBlock
    arrays: Tuple[Tuple[int, int], ...]   #: (offset, count) of position, velocity, effort
    end: int                              #: bytes up to the end of the last field


def read_joint_state(r: CdrReader, known: Optional[NameBlock] = None) -> JointStateCdr:
    """Read a JointState from ``r`` (at its first field).

    ``known``: the name block of an earlier message; when the bytes repeat it, its names
    are taken as they are (the same tuple) instead of being decoded.  The padding inside
    the block is recorded in ``r.padding`` either way.
    """
    sec, nanosec = r.stamp('header.stamp')
    frame_id = r.string('header.frame_id')
    r.align(4)
    start = r.pos
    if known is not None and r.buf[start:start + len(known.raw)] == known.raw:
        r.pos = start + len(known.raw)
        r.padding.extend((start + a, start + b) for a, b in known.padding)
        block = known
    else:
        first = len(r.padding)
        count = r.u32('name length')
        names = tuple([r.string('name') for _ in range(count)])
        block = NameBlock(bytes(r.buf[start:r.pos]), names,
                          tuple((a - start, b - start) for a, b in r.padding[first:]))
    arrays = (r.f64_seq('position'), r.f64_seq('velocity'), r.f64_seq('effort'))
    return JointStateCdr(sec, nanosec, frame_id, block, arrays, r.pos)


# ====================================================================== whole messages
def _joint_state(r: CdrReader) -> dict:
    js = read_joint_state(r)
    out = {'stamp_ns': js.sec * NS + js.nanosec, 'frame_id': js.frame_id,
           'name': list(js.names.names)}
    for fld, (offset, n) in zip(JOINT_STATE_ARRAYS, js.arrays):
        out[fld] = r.f64_array(offset, n)
    return out


def _float64_multi_array(r: CdrReader) -> dict:
    dims = []
    for _ in range(r.u32('layout.dim length')):
        label = r.string('layout.dim.label')
        dims.append({'label': label, 'size': r.u32('layout.dim.size'),
                     'stride': r.u32('layout.dim.stride')})
    offset = r.u32('layout.data_offset')
    data = r.f64_array(*r.f64_seq('data'))
    return {'layout': {'dim': dims, 'data_offset': offset}, 'data': data}


def _clock(r: CdrReader) -> dict:
    sec, nanosec = r.stamp('clock')
    return {'stamp_ns': sec * NS + nanosec}


def _diagnostic_status(r: CdrReader) -> dict:
    level = r.u8('status.level')
    st = {'level': level, 'name': r.string('status.name'),
          'message': r.string('status.message'),
          'hardware_id': r.string('status.hardware_id')}
    values = {}
    for _ in range(r.u32('status.values length')):
        key = r.string('status.values.key')
        values[key] = r.string('status.values.value')
    st['values'] = values
    return st


def _diagnostic_array(r: CdrReader) -> dict:
    sec, nanosec = r.stamp('header.stamp')
    frame_id = r.string('header.frame_id')
    status = [_diagnostic_status(r) for _ in range(r.u32('status length'))]
    return {'stamp_ns': sec * NS + nanosec, 'frame_id': frame_id, 'status': status}


_DECODERS: Dict[str, Callable[[CdrReader], dict]] = {
    JOINT_STATE: _joint_state, FLOAT64_MULTI_ARRAY: _float64_multi_array,
    CLOCK_TYPE: _clock, DIAGNOSTIC_ARRAY: _diagnostic_array}


def decode_message(msg_type: str, data) -> dict:
    """Generic (per-message) CDR decoding of one of :data:`DECODABLE_TYPES`.

    Parameters
    ----------
    msg_type : str
        ``pkg/msg/Type`` (or ``pkg/Type``).
    data : bytes
        The CDR payload (with its 4-byte encapsulation header); trailing bytes after the
        last field are ignored (Fast-CDR pads serialised buffers).

    Returns
    -------
    dict
        JointState: ``stamp_ns, frame_id, name, position, velocity, effort`` (arrays);
        Float64MultiArray: ``layout {dim [{label, size, stride}], data_offset}, data``;
        Clock: ``stamp_ns``; DiagnosticArray: ``stamp_ns, frame_id, status [{level, name,
        message, hardware_id, values {key: value}}]``.
    """
    dec = _DECODERS.get(normalise_type(msg_type))
    if dec is None:
        raise CdrError(f'type {msg_type!r}: no decoder (decodable: {list(DECODABLE_TYPES)})')
    return dec(CdrReader(data))


# ====================================================================== fixed layouts
class FixedLayout:
    """The byte layout of one message of :data:`FIXED_LAYOUT_TYPES`, learnt by decoding it.

    Every byte up to the end of the last field is *constant* (header, counts, lengths,
    strings) except the stamp, the float64 values and the alignment padding (which
    Fast-CDR leaves uninitialised).  :meth:`check` compares many messages against the
    constant bytes at once (masked XOR in 32-bit words), :meth:`decode` reads their stamps
    and values as strided views.

    Attributes
    ----------
    length : int
        Bytes of the message (rows of another length do not have this layout).
    names : tuple of str or None
        The JointState's names (None for the other types).
    fields : dict
        Field -> ``(byte offset, count)`` of the non-empty float64 arrays.
    """

    __slots__ = ('length', 'end', 'order', 'stamp_at', 'fields', 'names',
                 'w0', 'w1', 'tmpl', 'mask', 'tail')

    def __init__(self, msg_type: str, data: bytes):
        r = CdrReader(data)
        msg = _DECODERS[msg_type](r)
        self.length, self.end, self.order = len(data), r.pos, r.order
        self.stamp_at = r.stamps[0] if r.stamps else None
        if msg_type == JOINT_STATE:
            self.names = tuple(msg['name'])
            fields = [f for f in JOINT_STATE_ARRAYS if len(msg[f])]
        elif msg_type == FLOAT64_MULTI_ARRAY:
            self.names = None
            fields = ['data'] if len(msg['data']) else []
        else:
            self.names, fields = None, []
        self.fields = dict(zip(fields, r.floats))
        mask = np.full(self.end, 0xFF, dtype=np.uint8)
        for at in r.stamps:
            mask[at:at + 8] = 0
        for a, b in r.padding:
            mask[a:b] = 0
        for at, n in r.floats:
            mask[at:at + 8 * n] = 0
        nw = self.end // 4
        nz = np.flatnonzero(mask[:4 * nw].reshape(nw, 4).any(axis=1)) if nw else []
        self.w0, self.w1 = (int(nz[0]), int(nz[-1]) + 1) if len(nz) else (0, 0)
        tw = np.frombuffer(data, dtype='<u4', count=nw) if nw else np.zeros(0, '<u4')
        mw = mask[:4 * nw].view('<u4')
        self.mask = mw[self.w0:self.w1].copy()
        self.tmpl = (tw[self.w0:self.w1] & self.mask).copy()
        self.tail = [(i, data[i]) for i in range(4 * nw, self.end) if mask[i]]

    def check(self, buf: np.ndarray, start: int, stride: int, n: int) -> bool:
        """Every one of the n rows (``buf[start + i*stride:]``) has this layout."""
        w = self.w1 - self.w0
        if w:
            v = np.ndarray((n, w), dtype='<u4', buffer=buf, offset=start + 4 * self.w0,
                           strides=(stride, 4))
            t = np.bitwise_xor(v, self.tmpl)
            np.bitwise_and(t, self.mask, out=t)
            if t.any():
                return False
        for i, byte in self.tail:
            col = np.ndarray((n,), dtype=np.uint8, buffer=buf, offset=start + i,
                             strides=(stride,))
            if (col != byte).any():
                return False
        return True

    def decode(self, buf: np.ndarray, start: int, stride: int, n: int):
        """Stamps (ns, or None) and ``{field: (n, k) float64}`` of n rows."""
        o = self.order
        stamps = None
        if self.stamp_at is not None:
            at = start + self.stamp_at
            sec = np.ndarray((n,), dtype=o + 'i4', buffer=buf, offset=at, strides=(stride,))
            nsec = np.ndarray((n,), dtype=o + 'u4', buffer=buf, offset=at + 4,
                              strides=(stride,))
            stamps = sec.astype(np.int64) * NS + nsec
        vals = {}
        for fld, (off, k) in self.fields.items():
            v = np.ndarray((n, k), dtype=o + 'f8', buffer=buf, offset=start + off,
                           strides=(stride, 8))
            vals[fld] = v.astype(np.float64)       # a contiguous, aligned copy
        return stamps, vals
