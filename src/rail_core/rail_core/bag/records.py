"""MCAP record framing: magic, opcodes, the top-level records of a file, chunks, message
indexes and the headers of Message records (https://mcap.dev/spec).

A record is an opcode byte, a uint64 content length and the content.  Schema, Channel,
Chunk and Metadata contents are parsed with ``mcap.records``; chunks are decompressed
with the codecs ``mcap`` uses (zstd, lz4, or none).  Message records are not parsed one
by one: their headers (opcode, length, channel id, sequence, log and publish time) are
gathered for all offsets of a chunk in one vectorised read (:func:`message_heads`).

Nothing here knows what a message holds (that is :mod:`rail_core.bag.cdr`) or what a
channel is used for (:mod:`rail_core.bag.reader`).  A file that ends before its footer
raises :class:`Truncated` at the first record that is incomplete, so a reader can keep
what it read before.
"""
from __future__ import annotations

import io
import struct
import zlib
from typing import Dict, Iterator, List, NamedTuple, Optional, Tuple, Union

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.records import Channel, Chunk, Metadata, Schema

from rail_core.bag.errors import BagError

try:                                    # the codecs mcap itself uses
    import zstandard as _zstd
except ImportError:                     # pragma: no cover
    _zstd = None
try:
    import lz4.frame as _lz4
except ImportError:                     # pragma: no cover
    _lz4 = None

__all__ = [
    'MAGIC', 'OP_HEADER', 'OP_FOOTER', 'OP_SCHEMA', 'OP_CHANNEL', 'OP_MESSAGE', 'OP_CHUNK',
    'OP_MESSAGE_INDEX', 'OP_METADATA', 'OP_DATA_END', 'MSG_HEAD', 'RECORD_LIMIT',
    'Truncated', 'check_magic', 'iter_records', 'parse_record', 'message_index',
    'message_record', 'open_chunk', 'decompress', 'ChunkScan', 'scan', 'MessageHeads',
    'message_heads', 'gaps', 'payload_rows',
]

MAGIC = b'\x89MCAP0\r\n'
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX, OP_METADATA, OP_DATA_END = 7, 12, 15
#: Bytes of a Message record before its payload: opcode, length, channel, sequence, log
#: time, publish time.
MSG_HEAD = 1 + 8 + 2 + 4 + 8 + 8
#: A record claiming more content than this is taken as corrupt.
RECORD_LIMIT = 1 << 32
_RECORD_CLASSES = {OP_SCHEMA: Schema, OP_CHANNEL: Channel, OP_METADATA: Metadata}


class Truncated(Exception):
    """The file stops before its footer; the text says where and why."""


def check_magic(path: str) -> None:
    """Raise :class:`BagError` unless ``path`` opens and starts with the MCAP magic."""
    try:
        with open(path, 'rb') as f:
            head = f.read(8)
    except OSError as exc:
        raise BagError(f'{path}: cannot open ({exc.strerror or exc})') from None
    if head != MAGIC:
        raise BagError(f'{path}: not an MCAP file (the first bytes are {head[:8]!r}, '
                       f'expected the MCAP magic {MAGIC!r})')


def iter_records(path: str) -> Iterator[Tuple[int, bytes, int]]:
    """``(opcode, content, end offset)`` of every top-level record after the magic.

    Returns after the footer and the closing magic; raises :class:`Truncated` where the
    file stops before them (end of file, a cut-off record, an absurd length).
    """
    with open(path, 'rb') as f:
        f.seek(8)
        pos = 8
        while True:
            head = f.read(9)
            if len(head) == 0:
                raise Truncated(f'end of file at byte {pos} without a footer')
            if len(head) < 9:
                raise Truncated(f'incomplete record header at byte {pos}')
            op, length = head[0], struct.unpack_from('<Q', head, 1)[0]
            if length > RECORD_LIMIT:
                raise Truncated(f'record at byte {pos} claims {length} bytes (corrupt)')
            body = f.read(length)
            if len(body) < length:
                raise Truncated(f'record (opcode 0x{op:02x}) at byte {pos} is cut off '
                                f'after {len(body)} of {length} bytes')
            pos += 9 + length
            yield op, body, pos
            if op == OP_FOOTER:
                if f.read(8) != MAGIC:
                    raise Truncated('footer without the closing magic')
                return


def parse_record(op: int, body) -> Union[Schema, Channel, Metadata]:
    """The Schema, Channel or Metadata record of opcode ``op`` with content ``body``."""
    return _RECORD_CLASSES[op].read(ReadDataStream(io.BytesIO(bytes(body))))


def message_index(body: bytes) -> Tuple[int, np.ndarray]:
    """``(channel id, record offsets in the chunk)`` of a MessageIndex record."""
    cid = struct.unpack_from('<H', body, 0)[0]
    nbytes = struct.unpack_from('<I', body, 2)[0]
    if nbytes % 16 or 6 + nbytes > len(body):
        raise BagError('corrupt MessageIndex record')
    entries = np.frombuffer(body, dtype='<u8', count=nbytes // 8, offset=6)
    return cid, entries[1::2]                   # (log time, offset) pairs


def message_record(body: bytes) -> bytes:
    """A whole Message record (opcode, length, content) from its content."""
    return bytes([OP_MESSAGE]) + struct.pack('<Q', len(body)) + body


def decompress(compression: str, data: bytes, size: int) -> bytes:
    """The records of a chunk from its compressed ``data`` (``size``: uncompressed)."""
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


def open_chunk(body: bytes, validate_crc: bool = True) -> np.ndarray:
    """The decompressed records of a Chunk record, as uint8 (its CRC checked when the
    writer stored one and ``validate_crc``)."""
    try:
        chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
    except Exception as exc:
        raise BagError(f'corrupt chunk record ({exc})') from None
    try:
        data = decompress(chunk.compression, chunk.data, chunk.uncompressed_size)
    except BagError:
        raise
    except Exception as exc:
        raise BagError(f'chunk does not decompress ({chunk.compression}: {exc})') from None
    if len(data) != chunk.uncompressed_size:
        raise BagError(f'chunk decompresses to {len(data)} bytes, header says '
                       f'{chunk.uncompressed_size}')
    if validate_crc and chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise BagError('chunk CRC mismatch (corrupt file)')
    return np.frombuffer(data, dtype=np.uint8)


class ChunkScan(NamedTuple):
    """What a record-by-record walk of a chunk found."""

    offsets: Dict[int, np.ndarray]              #: channel id -> Message record offsets
    definitions: List[Union[Schema, Channel]]   #: in the order of the records
    cut_at: Optional[int]                       #: where a cut-off record starts, or None


def scan(buf: np.ndarray) -> ChunkScan:
    """Walk the records of ``buf`` one by one: Message offsets, Schema and Channel records.

    A record that runs past the end stops the walk (``cut_at``); the rest is skipped.
    """
    offsets: Dict[int, list] = {}
    definitions: List[Union[Schema, Channel]] = []
    pos, end, cut_at = 0, len(buf), None
    unpack = struct.unpack_from
    while pos + 9 <= end:
        op, length = unpack('<BQ', buf, pos)
        if pos + 9 + length > end:
            cut_at = pos
            break
        if op == OP_MESSAGE:
            offsets.setdefault(unpack('<H', buf, pos + 9)[0], []).append(pos)
        elif op in (OP_SCHEMA, OP_CHANNEL):
            definitions.append(parse_record(op, buf[pos + 9:pos + 9 + length]))
        pos += 9 + length
    return ChunkScan({cid: np.asarray(o, dtype=np.int64) for cid, o in offsets.items()},
                     definitions, cut_at)


class MessageHeads(NamedTuple):
    """The headers of n Message records, as int64 arrays (opcode as uint8)."""

    opcode: np.ndarray
    length: np.ndarray
    channel: np.ndarray
    log_time: np.ndarray
    publish_time: np.ndarray


def message_heads(buf: np.ndarray, off: np.ndarray) -> MessageHeads:
    """The record headers at the sorted offsets ``off`` of ``buf``, in one gather."""
    if off.size and (off[-1] + MSG_HEAD > buf.size or off[0] < 0):
        raise BagError('message index points outside its chunk')
    head = np.lib.stride_tricks.sliding_window_view(buf, MSG_HEAD)[off]     # (n, 31)
    return MessageHeads(head[:, 0],
                        head[:, 1:9].copy().view('<u8')[:, 0].astype(np.int64),
                        head[:, 9:11].copy().view('<u2')[:, 0].astype(np.int64),
                        head[:, 15:23].copy().view('<u8')[:, 0].astype(np.int64),
                        head[:, 23:31].copy().view('<u8')[:, 0].astype(np.int64))


def gaps(buf: np.ndarray, off: np.ndarray) -> List[Tuple[int, int]]:
    """The byte ranges of ``buf`` that the Message records at the sorted offsets ``off``
    leave uncovered (where the chunk's other records sit)."""
    if off.size == 0:
        return []
    if off[-1] + 9 > buf.size or off[0] < 0:
        raise BagError('message index points outside its chunk')
    head = np.lib.stride_tricks.sliding_window_view(buf, 9)[off]
    ends = off + 9 + head[:, 1:9].copy().view('<u8')[:, 0].astype(np.int64)
    starts = np.concatenate([[0], ends])
    stops = np.concatenate([off, [buf.size]])
    keep = starts < stops
    return list(zip(starts[keep].tolist(), stops[keep].tolist()))


def payload_rows(buf: np.ndarray, off: np.ndarray, length: int
                 ) -> Tuple[np.ndarray, int, int]:
    """``(buffer, start, stride)`` such that payload i of the Message records at ``off``
    (all ``length`` bytes long) is ``buffer[start + i*stride:][:length]``: a strided view
    into the chunk when the records are evenly spaced, else a copy of the records."""
    n = off.size
    d = np.diff(off)
    if n == 1 or (d == d[0]).all():
        return buf, int(off[0]) + MSG_HEAD, int(d[0]) if n > 1 else MSG_HEAD + length
    rows = np.lib.stride_tricks.sliding_window_view(buf, MSG_HEAD + length)[off]
    return np.ascontiguousarray(rows).reshape(-1), MSG_HEAD, MSG_HEAD + length
