"""ROS-free bulk reading of rosbag2 MCAP bags (no rclpy): streaming, vectorised CDR decoding.

What it reads
-------------
Any MCAP file of the ``ros2`` profile (our recorder's bags, ``ros2 bag record -s mcap``):
Schema and Channel records (also inside chunks), chunks compressed with zstd, lz4 or
none, the MessageIndex records that follow each chunk, and un-chunked Message records.
Only the record framing is parsed here; Schema, Channel, Chunk, Metadata records are read
with ``mcap.records`` and chunks decompressed with the codecs ``mcap`` uses.

How it is fast
--------------
The stamped signal vectors of the rail stack (``sensor_msgs/msg/JointState``, and
``std_msgs/msg/Float64MultiArray``, ``rosgraph_msgs/msg/Clock``) have a *fixed byte
layout* for a fixed channel-name list: every message of a topic has the same length and
the same bytes apart from the stamp, the float64 values, CDR alignment padding (which
Fast-CDR leaves uninitialised) and trailing bytes.  So, per chunk and channel:

1. the MessageIndex gives the offsets of the channel's Message records in the
   decompressed chunk (one ``np.frombuffer``); the record lengths, channel ids, opcodes
   and log times are read at those offsets in one vectorised gather;
2. if all payloads have the same length, the rows are viewed as a 2-D array (a strided
   view straight into the chunk when the records are evenly spaced, else one row copy
   through a sliding-window view);
3. the first message is parsed by the generic decoder, which also records which bytes
   are *constant* (lengths, counts, strings) and where stamp and values sit; every row is
   checked against that template in 32-bit words (masked XOR, vectorised);
4. stamps and values are read as strided ``int32/uint32/float64`` views and copied.

Any difference (another length, other names, a reordered channel list, big-endian CDR,
a record whose channel id or opcode does not match the index) sends that channel's rows
of that chunk to the generic per-message decoder (:func:`decode_message`), which gives
the same result, only slower.  A chunk whose MessageIndex records are missing (the last
chunk of a killed run, writers without indexes) or that defines channels is walked
record by record.

Memory is bounded by one chunk plus the decoded arrays of the topics asked for
(:meth:`BagReader.iter_batches` yields per chunk and keeps nothing).

Robustness: a file without the MCAP magic raises :class:`BagError`; a truncated file
(killed recorder, no footer) is read up to its last complete chunk and
:attr:`BagReader.warnings` says so and where it stopped (the same streaming idea as
:func:`rail_recorder.recover.scan`, done chunk by chunk so the memory stays bounded).
"""
from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass, field
from typing import Dict, Iterable, Iterator, List, Mapping, Optional, Sequence, Tuple

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.records import Channel, Chunk, Metadata, Schema

from rail_core.signals import CLOCK_TYPE, DIAGNOSTIC_ARRAY, FLOAT64_MULTI_ARRAY, JOINT_STATE

try:                                    # the codecs mcap itself uses
    import zstandard as _zstd
except ImportError:                     # pragma: no cover
    _zstd = None
try:
    import lz4.frame as _lz4
except ImportError:                     # pragma: no cover
    _lz4 = None

__all__ = [
    'BagError', 'JOINT_STATE', 'FLOAT64_MULTI_ARRAY', 'CLOCK_TYPE', 'DIAGNOSTIC_ARRAY',
    'FIXED_LAYOUT_TYPES', 'decode_message', 'TopicSeries', 'Segment', 'ChannelInfo',
    'BagReader', 'read_topics', 'bag_info', 'iter_raw_messages', 'MAGIC',
]

MAGIC = b'\x89MCAP0\r\n'
#: Types decoded in bulk (fixed layout for fixed names/lengths).
FIXED_LAYOUT_TYPES = (JOINT_STATE, FLOAT64_MULTI_ARRAY, CLOCK_TYPE)
#: Types this module decodes at all (the others are counted, not decoded).
DECODABLE_TYPES = FIXED_LAYOUT_TYPES + (DIAGNOSTIC_ARRAY,)

_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_MESSAGE_INDEX, _OP_METADATA, _OP_DATA_END = 7, 12, 15
_MSG_HEAD = 1 + 8 + 2 + 4 + 8 + 8          # opcode, length, channel, sequence, log, publish
_NS = 1_000_000_000
_RECORD_LIMIT = 1 << 32


class BagError(ValueError):
    """The file is not a readable MCAP bag, or lacks what is needed (named in the text)."""


def normalise_type(name: str) -> str:
    """``pkg/msg/Type`` from ``pkg/msg/Type`` or ``pkg/Type``."""
    parts = name.split('/')
    return f'{parts[0]}/msg/{parts[-1]}' if len(parts) == 2 else name


# ====================================================================== generic CDR decoding
class _Cdr:
    """Minimal XCDR1 reader that also records the constant-byte ranges of the layout."""

    __slots__ = ('buf', 'pos', 'end', 'e', 'const', 'floats')

    def __init__(self, buf: bytes):
        if len(buf) < 4:
            raise BagError(f'CDR message of {len(buf)} bytes: shorter than its 4-byte header')
        if buf[0] != 0 or buf[1] not in (0, 1):
            raise BagError(f'CDR message: unsupported encapsulation {buf[:2].hex()} '
                           '(expected 0001 little endian or 0000 big endian)')
        self.buf, self.pos, self.end = buf, 4, len(buf)
        self.e = '<' if buf[1] == 1 else '>'
        self.const: List[Tuple[int, int]] = [(0, 4)]
        self.floats: List[Tuple[int, int]] = []      # (byte offset, count) of float64 arrays

    def _align(self, n: int) -> None:
        self.pos += (-(self.pos - 4)) % n

    def _need(self, n: int, what: str) -> None:
        if self.pos + n > self.end:
            raise BagError(f'CDR message truncated reading {what} at byte {self.pos} '
                           f'(message has {self.end} bytes)')

    def u32(self, what: str = 'uint32', const: bool = True) -> int:
        self._align(4)
        self._need(4, what)
        v = struct.unpack_from(self.e + 'I', self.buf, self.pos)[0]
        if const:
            self.const.append((self.pos, self.pos + 4))
        self.pos += 4
        return v

    def i32(self, what: str = 'int32', const: bool = True) -> int:
        self._align(4)
        self._need(4, what)
        v = struct.unpack_from(self.e + 'i', self.buf, self.pos)[0]
        if const:
            self.const.append((self.pos, self.pos + 4))
        self.pos += 4
        return v

    def u8(self, what: str = 'uint8') -> int:
        self._need(1, what)
        v = self.buf[self.pos]
        self.pos += 1
        return v

    def string(self, what: str = 'string') -> str:
        n = self.u32(f'{what} length')
        self._need(n, what)
        raw = bytes(self.buf[self.pos:self.pos + n])
        self.const.append((self.pos, self.pos + n))
        self.pos += n
        if n == 0:
            return ''
        if raw[-1] != 0:
            raise BagError(f'CDR message: {what} is not NUL-terminated')
        try:
            return raw[:-1].decode('utf-8')
        except UnicodeDecodeError:
            raise BagError(f'CDR message: {what} is not UTF-8') from None

    def f64_seq(self, what: str) -> np.ndarray:
        n = self.u32(f'{what} length')
        if n == 0:
            return np.zeros(0)
        self._align(8)
        self._need(8 * n, what)
        self.floats.append((self.pos, n))
        out = np.frombuffer(self.buf, dtype=self.e + 'f8', count=n, offset=self.pos)
        self.pos += 8 * n
        return out.astype(np.float64)

    def stamp(self) -> int:
        sec = self.i32('stamp.sec', const=False)
        nsec = self.u32('stamp.nanosec', const=False)
        return sec * _NS + nsec


def _joint_state(c: _Cdr) -> dict:
    stamp = c.stamp()
    frame_id = c.string('header.frame_id')
    names = [c.string(f'name[{i}]') for i in range(c.u32('name length'))]
    out = {'stamp_ns': stamp, 'frame_id': frame_id, 'name': names}
    for fld in ('position', 'velocity', 'effort'):
        out[fld] = c.f64_seq(fld)
    return out


def _float64_multi_array(c: _Cdr) -> dict:
    dims = []
    for i in range(c.u32('layout.dim length')):
        label = c.string(f'layout.dim[{i}].label')
        dims.append({'label': label, 'size': c.u32(f'layout.dim[{i}].size'),
                     'stride': c.u32(f'layout.dim[{i}].stride')})
    offset = c.u32('layout.data_offset')
    return {'layout': {'dim': dims, 'data_offset': offset}, 'data': c.f64_seq('data')}


def _clock(c: _Cdr) -> dict:
    return {'stamp_ns': c.stamp()}


def _diagnostic_array(c: _Cdr) -> dict:
    stamp = c.stamp()
    frame_id = c.string('header.frame_id')
    status = []
    for i in range(c.u32('status length')):
        level = c.u8(f'status[{i}].level')
        st = {'level': level, 'name': c.string(f'status[{i}].name'),
              'message': c.string(f'status[{i}].message'),
              'hardware_id': c.string(f'status[{i}].hardware_id')}
        values = {}
        for j in range(c.u32(f'status[{i}].values length')):
            key = c.string(f'status[{i}].values[{j}].key')
            values[key] = c.string(f'status[{i}].values[{j}].value')
        st['values'] = values
        status.append(st)
    return {'stamp_ns': stamp, 'frame_id': frame_id, 'status': status}


_DECODERS = {JOINT_STATE: _joint_state, FLOAT64_MULTI_ARRAY: _float64_multi_array,
             CLOCK_TYPE: _clock, DIAGNOSTIC_ARRAY: _diagnostic_array}


def decode_message(msg_type: str, data) -> dict:
    """Generic (per-message) CDR decoding of one of :data:`DECODABLE_TYPES`.

    Parameters
    ----------
    msg_type : str
        ``pkg/msg/Type``.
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
        raise BagError(f'type {msg_type!r}: no decoder (decodable: {list(DECODABLE_TYPES)})')
    return dec(_Cdr(data))


# ====================================================================== layouts
class _Layout:
    """Fixed byte layout of one message, learnt from its generic decoding."""

    __slots__ = ('length', 'end', 'e', 'stamp_pos', 'floats', 'fields', 'names',
                 'w0', 'w1', 'tmpl', 'mask', 'tail')

    def __init__(self, msg_type: str, data: bytes):
        c = _Cdr(data)
        msg = _DECODERS[msg_type](c)
        self.length, self.end, self.e = len(data), c.pos, c.e
        self.stamp_pos = 4 if msg_type in (JOINT_STATE, CLOCK_TYPE) else None
        if msg_type == JOINT_STATE:
            self.names = tuple(msg['name'])
            fields = [f for f in ('position', 'velocity', 'effort') if len(msg[f])]
        elif msg_type == FLOAT64_MULTI_ARRAY:
            self.names = None
            fields = ['data'] if len(msg['data']) else []
        else:
            self.names, fields = None, []
        self.fields = dict(zip(fields, c.floats))     # field -> (offset, count)
        self.floats = c.floats
        mask = np.zeros(self.end, dtype=np.uint8)
        for a, b in c.const:
            mask[a:b] = 0xFF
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
        e = self.e
        stamps = None
        if self.stamp_pos is not None:
            sec = np.ndarray((n,), dtype=e + 'i4', buffer=buf, offset=start + 4,
                             strides=(stride,))
            nsec = np.ndarray((n,), dtype=e + 'u4', buffer=buf, offset=start + 8,
                              strides=(stride,))
            stamps = sec.astype(np.int64) * _NS + nsec
        vals = {}
        for fld, (off, k) in self.fields.items():
            v = np.ndarray((n, k), dtype=e + 'f8', buffer=buf, offset=start + off,
                           strides=(stride, 8))
            vals[fld] = v.astype(np.float64)       # a contiguous, aligned copy
        return stamps, vals


# ====================================================================== decoded data
@dataclass
class Segment:
    """Consecutive messages of one topic with the same layout (names and field sizes)."""

    names: Optional[Tuple[str, ...]]
    stamp_ns: np.ndarray                  #: header stamp (ns), or log time if unstamped
    log_time_ns: np.ndarray
    fields: Dict[str, np.ndarray]         #: field -> (n, k) float64
    messages: Optional[list] = None       #: decoded dicts (DiagnosticArray only)

    @property
    def n(self) -> int:
        return int(self.log_time_ns.size)

    def signature(self):
        return (self.names, tuple((f, v.shape[1]) for f, v in self.fields.items()),
                self.messages is not None)


@dataclass
class TopicSeries:
    """All decoded messages of one topic, in file order.

    ``stamp_ns`` is the header stamp for stamped types (JointState, Clock,
    DiagnosticArray) and the MCAP log time otherwise (Float64MultiArray has no stamp).
    ``fields`` maps the non-empty float64 arrays (``position``, ``velocity``, ``effort``,
    ``data``) to ``(n, k)`` arrays whose columns are ``names`` (None: no names on the wire).
    """

    topic: str
    msg_type: str
    names: Optional[Tuple[str, ...]]
    stamp_ns: np.ndarray
    log_time_ns: np.ndarray
    fields: Dict[str, np.ndarray]
    messages: Optional[list] = None
    stamped: bool = True

    @property
    def n(self) -> int:
        return int(self.log_time_ns.size)

    def values(self, fld: str) -> np.ndarray:
        """``(n, k)`` values of ``fld`` (BagError naming what is there if absent)."""
        if fld not in self.fields:
            raise BagError(f'{self.topic}: no {fld!r} values (has {sorted(self.fields)})')
        return self.fields[fld]

    def column(self, name: str, fld: str) -> np.ndarray:
        """Values of channel ``name`` of ``fld``."""
        if self.names is None or name not in self.names:
            raise BagError(f'{self.topic}: no channel {name!r} (channels: {self.names})')
        return self.values(fld)[:, self.names.index(name)]


def _concat(topic: str, msg_type: str, segs: List[Segment]) -> TopicSeries:
    segs = [s for s in segs if s.n]
    stamped = msg_type != FLOAT64_MULTI_ARRAY
    if not segs:
        return TopicSeries(topic, msg_type, None, np.zeros(0, np.int64), np.zeros(0, np.int64),
                           {}, [] if msg_type == DIAGNOSTIC_ARRAY else None, stamped)
    sig = segs[0].signature()
    for s in segs[1:]:
        if s.signature() != sig:
            before = sum(x.n for x in segs[:segs.index(s)])
            raise BagError(f'{topic}: the message layout changes at message {before} '
                           f'(channels {segs[0].names} with fields '
                           f'{ {f: v.shape[1] for f, v in segs[0].fields.items()} } -> '
                           f'{s.names} with { {f: v.shape[1] for f, v in s.fields.items()} })')
    fields = {f: np.concatenate([s.fields[f] for s in segs]) for f in segs[0].fields}
    msgs = None
    if segs[0].messages is not None:
        msgs = [m for s in segs for m in s.messages]
    return TopicSeries(topic, msg_type, segs[0].names,
                       np.concatenate([s.stamp_ns for s in segs]),
                       np.concatenate([s.log_time_ns for s in segs]), fields, msgs, stamped)


@dataclass
class ChannelInfo:
    """One channel (topic) of a bag."""

    id: int
    topic: str
    msg_type: str
    encoding: str
    metadata: Dict[str, str] = field(default_factory=dict)


# ====================================================================== the reader
def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression in ('', 'none'):
        return data
    if compression == 'zstd':
        if _zstd is None:                               # pragma: no cover
            raise BagError('chunk compressed with zstd but zstandard is not installed')
        return _zstd.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == 'lz4':
        if _lz4 is None:                                # pragma: no cover
            raise BagError('chunk compressed with lz4 but lz4 is not installed')
        return _lz4.decompress(data)
    raise BagError(f'chunk compression {compression!r} is not supported (zstd, lz4, none)')


class _Truncated(Exception):
    pass


class BagReader:
    """Streaming reader of one MCAP bag.

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` file.
    topic_map : mapping, optional
        ``{name in the bag: name to use}`` (e.g. a bag recorded under other topic names).
    validate_crc : bool
        Check each chunk's CRC-32 when the writer stored one (costs about as much as the
        decompression; a corrupt chunk then raises instead of giving wrong numbers).
        The record framing, the MessageIndex and every message's layout are checked
        regardless.

    Attributes
    ----------
    channels : dict
        Channel id -> :class:`ChannelInfo` of the channels seen so far.
    complete : bool
        The footer was read (False for a truncated bag, once read to the end).
    warnings : list of str
        What went wrong but was survived (truncation: where and why reading stopped).
    metadata : list of mcap.records.Metadata
    """

    def __init__(self, path, topic_map: Optional[Mapping[str, str]] = None,
                 validate_crc: bool = True):
        self.path = str(path)
        self.validate_crc = bool(validate_crc)
        self.topic_map = dict(topic_map or {})
        try:
            with open(self.path, 'rb') as f:
                head = f.read(8)
        except OSError as exc:
            raise BagError(f'{self.path}: cannot open ({exc.strerror or exc})') from None
        if head != MAGIC:
            raise BagError(f'{self.path}: not an MCAP file (the first bytes are '
                           f'{head[:8]!r}, expected the MCAP magic {MAGIC!r})')
        self.channels: Dict[int, ChannelInfo] = {}
        self.schemas: Dict[int, Schema] = {}
        self.metadata: List[Metadata] = []
        self.warnings: List[str] = []
        self.complete = False
        self.bytes_read = 0
        self._layouts: Dict[int, _Layout] = {}
        self.stats = {'bulk': 0, 'generic': 0, 'walked_chunks': 0, 'chunks': 0}

    # ------------------------------------------------------------------ records
    def _add_schema(self, rec: Schema) -> None:
        self.schemas[rec.id] = rec

    def _add_channel(self, rec: Channel) -> None:
        schema = self.schemas.get(rec.schema_id)
        msg_type = normalise_type(schema.name) if schema is not None else ''
        topic = self.topic_map.get(rec.topic, rec.topic)
        self.channels[rec.id] = ChannelInfo(rec.id, topic, msg_type, rec.message_encoding,
                                            dict(rec.metadata))

    def _records(self) -> Iterator[Tuple[int, bytes]]:
        """(opcode, content) of the top-level records; stops at a truncation."""
        with open(self.path, 'rb') as f:
            f.seek(8)
            pos = 8
            while True:
                head = f.read(9)
                if len(head) == 0:
                    raise _Truncated(f'end of file at byte {pos} without a footer')
                if len(head) < 9:
                    raise _Truncated(f'incomplete record header at byte {pos}')
                op, length = head[0], struct.unpack_from('<Q', head, 1)[0]
                if length > _RECORD_LIMIT:
                    raise _Truncated(f'record at byte {pos} claims {length} bytes (corrupt)')
                body = f.read(length)
                if len(body) < length:
                    raise _Truncated(f'record (opcode 0x{op:02x}) at byte {pos} is cut off '
                                     f'after {len(body)} of {length} bytes')
                pos += 9 + length
                self.bytes_read = pos
                yield op, body
                if op == _OP_FOOTER:
                    tail = f.read(8)
                    if tail != MAGIC:
                        raise _Truncated('footer without the closing magic')
                    self.complete = True
                    return

    @staticmethod
    def _stream(body: bytes) -> ReadDataStream:
        return ReadDataStream(io.BytesIO(body))

    # ------------------------------------------------------------------ chunk decoding
    def iter_raw_chunks(self) -> Iterator[Tuple[Optional[np.ndarray], Dict[int, np.ndarray]]]:
        """Yield ``(records buffer as uint8, {channel id: record offsets})`` per chunk.

        Un-chunked Message records are yielded in groups as a synthetic buffer.  The
        offsets are sorted by position (= file order).  Sets :attr:`complete` and
        :attr:`warnings` on the way.
        """
        pending: Optional[Tuple[np.ndarray, Dict[int, List[np.ndarray]]]] = None
        loose: List[bytes] = []

        def flush_loose():
            buf = b''.join(loose)
            loose.clear()
            return self._walk(np.frombuffer(buf, dtype=np.uint8))

        try:
            for op, body in self._records():
                if op == _OP_MESSAGE_INDEX and pending is not None:
                    cid = struct.unpack_from('<H', body, 0)[0]
                    nbytes = struct.unpack_from('<I', body, 2)[0]
                    if nbytes % 16 or 6 + nbytes > len(body):
                        raise BagError(f'{self.path}: corrupt MessageIndex record')
                    entries = np.frombuffer(body, dtype='<u8', count=nbytes // 8, offset=6)
                    pending[1][cid] = entries[1::2]
                    continue
                if pending is not None:
                    yield self._finish_chunk(*pending)
                    pending = None
                if op != _OP_MESSAGE and loose:
                    yield flush_loose()
                if op == _OP_CHUNK:
                    pending = (self._open_chunk(body), {})
                elif op == _OP_MESSAGE:
                    loose.append(bytes([_OP_MESSAGE]) + struct.pack('<Q', len(body)) + body)
                    if len(loose) >= 4096:
                        yield flush_loose()
                elif op == _OP_SCHEMA:
                    self._add_schema(Schema.read(self._stream(body)))
                elif op == _OP_CHANNEL:
                    self._add_channel(Channel.read(self._stream(body)))
                elif op == _OP_METADATA:
                    self.metadata.append(Metadata.read(self._stream(body)))
        except _Truncated as exc:
            self.warnings.append(
                f'{self.path}: truncated bag (no footer: {exc}); read up to the last '
                f'complete chunk ({self.bytes_read} bytes)')
            if pending is not None:         # its MessageIndex may be incomplete: walk it
                yield self._walk(pending[0])
                pending = None
        if pending is not None:
            yield self._finish_chunk(*pending)
        if loose:
            yield flush_loose()

    def _open_chunk(self, body: bytes) -> np.ndarray:
        self.stats['chunks'] += 1
        try:
            chunk = Chunk.read(self._stream(body))
        except Exception as exc:
            raise BagError(f'{self.path}: corrupt chunk record ({exc})') from None
        try:
            data = _decompress(chunk.compression, chunk.data, chunk.uncompressed_size)
        except BagError:
            raise
        except Exception as exc:
            raise BagError(f'{self.path}: chunk does not decompress ({chunk.compression}: '
                           f'{exc})') from None
        if len(data) != chunk.uncompressed_size:
            raise BagError(f'{self.path}: chunk decompresses to {len(data)} bytes, header '
                           f'says {chunk.uncompressed_size}')
        if self.validate_crc and chunk.uncompressed_crc and \
                zlib.crc32(data) != chunk.uncompressed_crc:
            raise BagError(f'{self.path}: chunk CRC mismatch (corrupt file)')
        return np.frombuffer(data, dtype=np.uint8)

    def _finish_chunk(self, buf: np.ndarray, index: Dict[int, np.ndarray]):
        if not index:
            return self._walk(buf)          # no MessageIndex: walk every record
        index = {cid: np.sort(off.astype(np.int64)) for cid, off in index.items()}
        self._read_non_message_records(buf, index)
        if any(cid not in self.channels for cid in index):
            return self._walk(buf)
        return buf, index

    def _read_non_message_records(self, buf: np.ndarray, index: Dict[int, np.ndarray]):
        """Read the Schema/Channel records of a chunk: the gaps between indexed messages.

        A channel may be defined in a chunk that holds none of its messages (registered
        just before the chunk was closed), so every chunk's non-message records are read;
        they sit in the few byte ranges the message index does not cover.
        """
        off = np.sort(np.concatenate(list(index.values())))
        if off.size == 0:
            return
        if off[-1] + 9 > buf.size or off[0] < 0:
            raise BagError(f'{self.path}: message index points outside its chunk')
        head = np.lib.stride_tricks.sliding_window_view(buf, 9)[off]
        ends = off + 9 + head[:, 1:9].copy().view('<u8')[:, 0].astype(np.int64)
        starts = np.concatenate([[0], ends])
        stops = np.concatenate([off, [buf.size]])
        for a, b in zip(starts[starts < stops].tolist(), stops[starts < stops].tolist()):
            self._walk(buf[a:b])

    def _walk(self, buf: np.ndarray, until_known: Optional[set] = None):
        """Record-by-record walk of a chunk (Schema/Channel records, message offsets).

        With ``until_known``, stop as soon as those channel ids are all defined.
        """
        self.stats['walked_chunks'] += 1
        raw = buf
        offsets: Dict[int, list] = {}
        pos, end = 0, len(raw)
        unpack = struct.unpack_from
        while pos + 9 <= end:
            if until_known is not None and until_known.issubset(self.channels):
                break
            op, length = unpack('<BQ', raw, pos)
            if pos + 9 + length > end:
                self.warnings.append(f'{self.path}: a record inside a chunk is cut off at '
                                     f'byte {pos} of {end}; the rest of the chunk is skipped')
                break
            if op == _OP_MESSAGE:
                offsets.setdefault(unpack('<H', raw, pos + 9)[0], []).append(pos)
            elif op == _OP_SCHEMA:
                self._add_schema(Schema.read(self._stream(
                    raw[pos + 9:pos + 9 + length].tobytes())))
            elif op == _OP_CHANNEL:
                self._add_channel(Channel.read(self._stream(
                    raw[pos + 9:pos + 9 + length].tobytes())))
            pos += 9 + length
        return buf, {cid: np.asarray(o, dtype=np.int64) for cid, o in offsets.items()}

    def _decode_channel(self, ch: ChannelInfo, buf: np.ndarray,
                        off: np.ndarray) -> List[Segment]:
        n = off.size
        if n == 0:
            return []
        if off[-1] + _MSG_HEAD > buf.size or off[0] < 0:
            raise BagError(f'{self.path}: message index points outside its chunk '
                           f'({ch.topic})')
        head = np.lib.stride_tricks.sliding_window_view(buf, _MSG_HEAD)[off]   # (n, 31)
        ops = head[:, 0]
        lens = head[:, 1:9].copy().view('<u8')[:, 0]
        cids = head[:, 9:11].copy().view('<u2')[:, 0]
        logt = head[:, 15:23].copy().view('<u8')[:, 0].astype(np.int64)
        if (ops != _OP_MESSAGE).any() or (cids != ch.id).any() or \
                (off + 9 + lens.astype(np.int64) > buf.size).any():
            raise BagError(f'{self.path}: message index of {ch.topic} does not match the '
                           'chunk records (corrupt file)')
        plen = lens.astype(np.int64) - (_MSG_HEAD - 9)
        fixed = ch.msg_type in FIXED_LAYOUT_TYPES and ch.encoding == 'cdr'
        if fixed and (plen == plen[0]).all() and plen[0] >= 4:
            L = int(plen[0])
            lay = self._layouts.get(ch.id)
            if lay is None or lay.length != L:
                lay = None
                try:
                    lay = _Layout(ch.msg_type, buf[off[0] + _MSG_HEAD:off[0] + _MSG_HEAD + L]
                                  .tobytes())
                    self._layouts[ch.id] = lay
                except BagError:
                    lay = None
            if lay is not None:
                d = np.diff(off)
                if n == 1 or (d == d[0]).all():
                    src, start, stride = buf, int(off[0]) + _MSG_HEAD, int(d[0]) if n > 1 \
                        else _MSG_HEAD + L
                else:
                    src = np.lib.stride_tricks.sliding_window_view(
                        buf, _MSG_HEAD + L)[off]
                    src, start, stride = np.ascontiguousarray(src).reshape(-1), _MSG_HEAD, \
                        _MSG_HEAD + L
                if lay.check(src, start, stride, n):
                    stamps, vals = lay.decode(src, start, stride, n)
                    self.stats['bulk'] += n
                    return [Segment(lay.names, logt if stamps is None else stamps, logt,
                                    vals)]
        return self._generic(ch, buf, off, plen, logt)

    def _generic(self, ch, buf, off, plen, logt) -> List[Segment]:
        """Per-message decoding, grouped into segments of equal layout."""
        self.stats['generic'] += off.size
        segs: List[Segment] = []
        cur_sig, rows = None, []

        def close():
            if not rows:
                return
            lt = np.array([r[0] for r in rows], dtype=np.int64)
            msgs = [r[1] for r in rows]
            if ch.msg_type == DIAGNOSTIC_ARRAY:
                segs.append(Segment(None, np.array([m['stamp_ns'] for m in msgs], np.int64),
                                    lt, {}, msgs))
                return
            names, flds = cur_sig[0], cur_sig[1]
            stamps = (np.array([m['stamp_ns'] for m in msgs], np.int64)
                      if 'stamp_ns' in msgs[0] else lt)
            vals = {f: np.array([m[f] for m in msgs], dtype=np.float64).reshape(len(msgs), k)
                    for f, k in flds}
            segs.append(Segment(names, stamps, lt, vals))

        for o, L, t in zip(off.tolist(), plen.tolist(), logt.tolist()):
            data = buf[o + _MSG_HEAD:o + _MSG_HEAD + L].tobytes()
            try:
                m = decode_message(ch.msg_type, data)
            except BagError as exc:
                raise BagError(f'{self.path}: {ch.topic} ({ch.msg_type}): {exc}') from None
            if ch.msg_type == JOINT_STATE:
                sig = (tuple(m['name']), tuple((f, len(m[f])) for f in
                                               ('position', 'velocity', 'effort') if len(m[f])))
            elif ch.msg_type == FLOAT64_MULTI_ARRAY:
                sig = (None, (('data', len(m['data'])),) if len(m['data']) else ())
            else:
                sig = (None, ())
            if sig != cur_sig:
                close()
                cur_sig, rows = sig, []
            rows.append((t, m))
        close()
        return segs

    # ------------------------------------------------------------------ public
    def iter_batches(self, topics: Optional[Iterable[str]] = None
                     ) -> Iterator[Dict[str, List[Segment]]]:
        """Decode chunk by chunk: yields ``{topic: [Segment, ...]}`` per chunk.

        Parameters
        ----------
        topics : iterable of str, optional
            Topics (after ``topic_map``) to decode; default every decodable one.
        """
        want = None if topics is None else set(topics)
        for buf, offsets in self.iter_raw_chunks():
            out: Dict[str, List[Segment]] = {}
            for cid, off in offsets.items():
                ch = self.channels.get(cid)
                if ch is None:
                    raise BagError(f'{self.path}: message on channel {cid}, which no Channel '
                                   'record defines (corrupt file)')
                if (want is not None and ch.topic not in want) or \
                        ch.msg_type not in DECODABLE_TYPES:
                    continue
                out.setdefault(ch.topic, []).extend(self._decode_channel(ch, buf, off))
            yield out

    def read(self, topics: Optional[Iterable[str]] = None,
             types: Optional[Mapping[str, str]] = None,
             required: Iterable[str] = ()) -> Dict[str, TopicSeries]:
        """Decode whole topics.

        Parameters
        ----------
        topics : iterable of str, optional
            Topics to read (default: every decodable topic).
        types : mapping, optional
            ``{topic: expected type}``; a topic of another type raises :class:`BagError`.
        required : iterable of str
            Topics that must be present (BagError naming the missing ones and what the bag
            has).
        """
        topics = None if topics is None else list(topics)
        segs: Dict[str, List[Segment]] = {}
        for batch in self.iter_batches(topics):
            for t, s in batch.items():
                segs.setdefault(t, []).extend(s)
        by_topic = {c.topic: c for c in self.channels.values()}
        missing = [t for t in required if t not in by_topic]
        if missing:
            have = ', '.join(f'{c.topic} ({c.msg_type})' for c in by_topic.values()) or 'none'
            raise BagError(f'{self.path}: missing topic(s) {", ".join(missing)}; the bag has: '
                           f'{have}')
        for t, want in (types or {}).items():
            if t in by_topic and by_topic[t].msg_type != normalise_type(want):
                raise BagError(f'{self.path}: topic {t} has type {by_topic[t].msg_type!r}, '
                               f'expected {normalise_type(want)!r}')
        out = {}
        for t, c in by_topic.items():
            if (topics is None or t in topics) and c.msg_type in DECODABLE_TYPES:
                out[t] = _concat(t, c.msg_type, segs.get(t, []))
        return out


def read_topics(path, topics: Optional[Sequence[str]] = None,
                types: Optional[Mapping[str, str]] = None, required: Iterable[str] = (),
                topic_map: Optional[Mapping[str, str]] = None
                ) -> Tuple[Dict[str, TopicSeries], BagReader]:
    """Read topics of a bag in bulk; returns ``(series by topic, reader)``.

    The reader carries :attr:`BagReader.warnings` (truncation) and the channel list.
    See :meth:`BagReader.read` for the arguments.
    """
    reader = BagReader(path, topic_map)
    return reader.read(topics, types, required), reader


def iter_raw_messages(path, topics: Optional[Iterable[str]] = None,
                      topic_map: Optional[Mapping[str, str]] = None, reader_out=None
                      ) -> Iterator[Tuple[ChannelInfo, int, int, bytes]]:
    """``(channel, log_time_ns, publish_time_ns, payload)`` of every message in file order
    (within a chunk sorted by log time), streaming; for playback and tests."""
    reader = BagReader(path, topic_map)
    if reader_out is not None:
        reader_out.append(reader)
    want = None if topics is None else set(topics)
    for buf, offsets in reader.iter_raw_chunks():
        rows = []
        for cid, off in offsets.items():
            ch = reader.channels.get(cid)
            if ch is None or (want is not None and ch.topic not in want):
                continue
            for o in off.tolist():
                length, _, _, logt, pubt = struct.unpack_from('<QHIQQ', buf, o + 1)
                rows.append((logt, o, ch, pubt, length))
        rows.sort(key=lambda r: (r[0], r[1]))
        for logt, o, ch, pubt, length in rows:
            yield ch, logt, pubt, buf[o + _MSG_HEAD:o + 9 + length].tobytes()


def _gaps(t_ns: np.ndarray) -> dict:
    if t_ns.size < 3:
        return {'count': 0, 'longest_s': None, 'at_s': None, 'threshold_s': None}
    d = np.diff(np.sort(t_ns))
    med = float(np.median(d))
    thr = 1.5 * med if med > 0 else None
    if thr is None:
        return {'count': 0, 'longest_s': None, 'at_s': None, 'threshold_s': None}
    big = np.flatnonzero(d > thr)
    i = int(np.argmax(d))
    return {'count': int(big.size), 'longest_s': float(d[i]) / _NS if big.size else None,
            'at_s': float(np.sort(t_ns)[i] - t_ns.min()) / _NS if big.size else None,
            'threshold_s': thr / _NS}


#: Metadata record in which our recorder writes, per topic, the messages lost before it
#: took them (``rail_recorder.mcap_bag.LOST_METADATA``, the same name).
LOST_METADATA = 'rail_recorder_lost'


def bag_info(path, topic_map: Optional[Mapping[str, str]] = None) -> dict:
    """Topics, types, counts, duration, rate and gaps of a bag (from the log times).

    Returns
    -------
    dict
        ``path, complete, warnings, message_count, start_ns, end_ns, duration_s, topics``
        with, per topic: ``topic, type, count, duration_s, rate_hz`` (count - 1 over the
        first-to-last log time), ``period_median_s``, ``gaps`` (``count`` of intervals
        longer than 1.5 median periods, ``longest_s``, ``at_s`` from the bag start,
        ``threshold_s``), ``stamped_rate_hz`` (from header stamps, JointState only),
        ``lost`` (messages the recorder lost before it took them: an int, 'unknown', or
        None when the bag does not say: another recorder, or ours killed).
    """
    reader = BagReader(path, topic_map)
    times: Dict[int, List[np.ndarray]] = {}
    stamps: Dict[int, List[np.ndarray]] = {}
    for buf, offsets in reader.iter_raw_chunks():
        for cid, off in offsets.items():
            if off.size == 0:
                continue
            head = np.lib.stride_tricks.sliding_window_view(buf, _MSG_HEAD)[off]
            times.setdefault(cid, []).append(
                head[:, 15:23].copy().view('<u8')[:, 0].astype(np.int64))
            ch = reader.channels.get(cid)
            if ch is not None and ch.msg_type in (JOINT_STATE, CLOCK_TYPE) and \
                    off[-1] + _MSG_HEAD + 12 <= buf.size:
                st = np.lib.stride_tricks.sliding_window_view(buf, 8)[off + _MSG_HEAD + 4]
                st = st.copy()
                stamps.setdefault(cid, []).append(
                    st[:, :4].copy().view('<i4')[:, 0].astype(np.int64) * _NS
                    + st[:, 4:].copy().view('<u4')[:, 0])
    lost: Dict[str, object] = {}
    for rec in reader.metadata:
        if rec.name == LOST_METADATA:
            for topic, v in rec.metadata.items():
                lost[(topic_map or {}).get(topic, topic)] = int(v) if v.isdigit() else v
    topics = []
    t_all = []
    for cid, ch in sorted(reader.channels.items()):
        t = np.concatenate(times[cid]) if cid in times else np.zeros(0, np.int64)
        t_all.append(t)
        dur = float(t.max() - t.min()) / _NS if t.size else 0.0
        d = np.diff(np.sort(t))
        entry = {'topic': ch.topic, 'type': ch.msg_type, 'count': int(t.size),
                 'duration_s': dur,
                 'rate_hz': (t.size - 1) / dur if t.size > 1 and dur > 0 else None,
                 'period_median_s': float(np.median(d)) / _NS if d.size else None,
                 'gaps': _gaps(t), 'stamped_rate_hz': None, 'lost': lost.get(ch.topic)}
        if cid in stamps:
            s = np.concatenate(stamps[cid])
            sd = float(s.max() - s.min()) / _NS if s.size else 0.0
            entry['stamped_rate_hz'] = (s.size - 1) / sd if s.size > 1 and sd > 0 else None
        topics.append(entry)
    allt = np.concatenate(t_all) if t_all else np.zeros(0, np.int64)
    warnings = list(reader.warnings) + [
        f"{e['topic']}: {e['lost']} message(s) lost by the recorder before it took them"
        for e in topics if isinstance(e['lost'], int) and e['lost'] > 0]
    return {'path': str(path), 'complete': reader.complete, 'warnings': warnings,
            'message_count': int(allt.size),
            'start_ns': int(allt.min()) if allt.size else None,
            'end_ns': int(allt.max()) if allt.size else None,
            'duration_s': float(allt.max() - allt.min()) / _NS if allt.size else 0.0,
            'topics': topics}
