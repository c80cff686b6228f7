"""ROS-free bulk reading of rosbag2 MCAP bags: streaming, vectorised CDR decoding.

What it reads
-------------
Any MCAP file of the ``ros2`` profile (our recorder's bags, ``ros2 bag record -s mcap``):
Schema and Channel records (also inside chunks), chunks compressed with zstd, lz4 or
none, the MessageIndex records that follow each chunk, and un-chunked Message records.
The record framing is :mod:`rail_core.bag.records`, the message bytes
:mod:`rail_core.bag.cdr`; this module keeps the channels and turns chunks into series.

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
3. the first message is decoded by the generic decoder, which also gives the bytes that
   are *constant* (lengths, counts, strings) and where stamp and values sit
   (:class:`~rail_core.bag.cdr.FixedLayout`); every row is checked against that template
   in 32-bit words (masked XOR, vectorised);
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

from dataclasses import dataclass, field
from typing import Dict, Iterable, Iterator, List, Mapping, Optional, Sequence, Tuple

import numpy as np
from mcap.records import Channel, Metadata, Schema

from rail_core.bag import records
from rail_core.bag.cdr import (DECODABLE_TYPES, FIXED_LAYOUT_TYPES, JOINT_STATE_ARRAYS,
                               FixedLayout, decode_message, normalise_type)
from rail_core.bag.errors import BagError
from rail_core.bag.records import MAGIC, MSG_HEAD
from rail_core.signals import CLOCK_TYPE, DIAGNOSTIC_ARRAY, FLOAT64_MULTI_ARRAY, JOINT_STATE

__all__ = [
    'BagError', 'JOINT_STATE', 'FLOAT64_MULTI_ARRAY', 'CLOCK_TYPE', 'DIAGNOSTIC_ARRAY',
    'FIXED_LAYOUT_TYPES', 'DECODABLE_TYPES', 'decode_message', 'normalise_type',
    'TopicSeries', 'Segment', 'ChannelInfo', 'BagReader', 'read_topics',
    'iter_raw_messages', 'parse_topic_map', 'MAGIC',
]

#: Un-chunked Message records are decoded in groups of this many.
LOOSE_BATCH = 4096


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


def _signature(msg_type: str, m: dict) -> tuple:
    """(names, ((field, length), ...)) of a decoded message: equal for equal layouts."""
    if msg_type == JOINT_STATE:
        return tuple(m['name']), tuple((f, len(m[f])) for f in JOINT_STATE_ARRAYS if len(m[f]))
    if msg_type == FLOAT64_MULTI_ARRAY:
        return None, (('data', len(m['data'])),) if len(m['data']) else ()
    return None, ()


def _segment(msg_type: str, sig: tuple, rows: List[Tuple[int, dict]]) -> Segment:
    """The Segment of decoded messages ``rows`` ((log time, message)) of one layout."""
    lt = np.array([r[0] for r in rows], dtype=np.int64)
    msgs = [r[1] for r in rows]
    if msg_type == DIAGNOSTIC_ARRAY:
        return Segment(None, np.array([m['stamp_ns'] for m in msgs], np.int64), lt, {}, msgs)
    names, flds = sig
    stamps = (np.array([m['stamp_ns'] for m in msgs], np.int64)
              if 'stamp_ns' in msgs[0] else lt)
    vals = {f: np.array([m[f] for m in msgs], dtype=np.float64).reshape(len(msgs), k)
            for f, k in flds}
    return Segment(names, stamps, lt, vals)


@dataclass
class ChannelInfo:
    """One channel (topic) of a bag."""

    id: int
    topic: str
    msg_type: str
    encoding: str
    metadata: Dict[str, str] = field(default_factory=dict)


# ====================================================================== the reader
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
        records.check_magic(self.path)
        self.channels: Dict[int, ChannelInfo] = {}
        self.schemas: Dict[int, Schema] = {}
        self.metadata: List[Metadata] = []
        self.warnings: List[str] = []
        self.complete = False
        self.bytes_read = 0
        self._layouts: Dict[int, FixedLayout] = {}
        self.stats = {'bulk': 0, 'generic': 0, 'walked_chunks': 0, 'chunks': 0}

    def _error(self, exc: BagError, where: str = '') -> BagError:
        """``exc`` (from records or cdr) with this bag's path, and ``where`` after it."""
        return BagError(f'{self.path}: {exc}' + (f' ({where})' if where else ''))

    # ------------------------------------------------------------------ records
    def _define(self, rec) -> None:
        """Take a Schema, Channel or Metadata record."""
        if isinstance(rec, Schema):
            self.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            schema = self.schemas.get(rec.schema_id)
            msg_type = normalise_type(schema.name) if schema is not None else ''
            topic = self.topic_map.get(rec.topic, rec.topic)
            self.channels[rec.id] = ChannelInfo(rec.id, topic, msg_type,
                                                rec.message_encoding, dict(rec.metadata))
        else:
            self.metadata.append(rec)

    def _records(self) -> Iterator[Tuple[int, bytes]]:
        """(opcode, content) of the top-level records; stops at a truncation."""
        for op, body, end in records.iter_records(self.path):
            self.bytes_read = end
            yield op, body
        self.complete = True

    # ------------------------------------------------------------------ chunks
    def iter_raw_chunks(self) -> Iterator[Tuple[Optional[np.ndarray], Dict[int, np.ndarray]]]:
        """Yield ``(records buffer as uint8, {channel id: record offsets})`` per chunk.

        Un-chunked Message records are yielded in groups as a synthetic buffer.  The
        offsets are sorted by position (= file order).  Sets :attr:`complete` and
        :attr:`warnings` on the way.
        """
        pending: Optional[Tuple[np.ndarray, Dict[int, np.ndarray]]] = None
        loose: List[bytes] = []
        try:
            for op, body in self._records():
                if op == records.OP_MESSAGE_INDEX and pending is not None:
                    try:
                        cid, off = records.message_index(body)
                    except BagError as exc:
                        raise self._error(exc) from None
                    pending[1][cid] = off
                    continue
                if pending is not None:
                    yield self._finish_chunk(*pending)
                    pending = None
                if op != records.OP_MESSAGE and loose:
                    yield self._loose(loose)
                if op == records.OP_CHUNK:
                    pending = (self._open_chunk(body), {})
                elif op == records.OP_MESSAGE:
                    loose.append(records.message_record(body))
                    if len(loose) >= LOOSE_BATCH:
                        yield self._loose(loose)
                elif op in (records.OP_SCHEMA, records.OP_CHANNEL, records.OP_METADATA):
                    self._define(records.parse_record(op, body))
        except records.Truncated as exc:
            self.warnings.append(
                f'{self.path}: truncated bag (no footer: {exc}); read up to the last '
                f'complete chunk ({self.bytes_read} bytes)')
            if pending is not None:         # its MessageIndex may be incomplete: walk it
                yield self._walk(pending[0])
                pending = None
        if pending is not None:
            yield self._finish_chunk(*pending)
        if loose:
            yield self._loose(loose)

    def _loose(self, loose: List[bytes]):
        """The un-chunked Message records collected so far, as one walked buffer."""
        buf = b''.join(loose)
        loose.clear()
        return self._walk(np.frombuffer(buf, dtype=np.uint8))

    def _open_chunk(self, body: bytes) -> np.ndarray:
        self.stats['chunks'] += 1
        try:
            return records.open_chunk(body, self.validate_crc)
        except BagError as exc:
            raise self._error(exc) from None

    def _finish_chunk(self, buf: np.ndarray, index: Dict[int, np.ndarray]):
        """The chunk's buffer and message offsets by channel, from its MessageIndex.

        A channel may be defined in a chunk that holds none of its messages (registered
        just before the chunk was closed), so every chunk's other records are read: they
        sit in the few byte ranges the message index does not cover.
        """
        if not index:
            return self._walk(buf)          # no MessageIndex: walk every record
        index = {cid: np.sort(off.astype(np.int64)) for cid, off in index.items()}
        try:
            ranges = records.gaps(buf, np.sort(np.concatenate(list(index.values()))))
        except BagError as exc:
            raise self._error(exc) from None
        for a, b in ranges:
            self._walk(buf[a:b])
        if any(cid not in self.channels for cid in index):
            return self._walk(buf)
        return buf, index

    def _walk(self, buf: np.ndarray):
        """Record-by-record walk of a chunk: its definitions, and its message offsets."""
        self.stats['walked_chunks'] += 1
        found = records.scan(buf)
        for rec in found.definitions:
            self._define(rec)
        if found.cut_at is not None:
            self.warnings.append(f'{self.path}: a record inside a chunk is cut off at '
                                 f'byte {found.cut_at} of {len(buf)}; the rest of the '
                                 'chunk is skipped')
        return buf, found.offsets

    # ------------------------------------------------------------------ decoding
    def _decode_channel(self, ch: ChannelInfo, buf: np.ndarray,
                        off: np.ndarray) -> List[Segment]:
        if off.size == 0:
            return []
        try:
            heads = records.message_heads(buf, off)
        except BagError as exc:
            raise self._error(exc, ch.topic) from None
        if (heads.opcode != records.OP_MESSAGE).any() or (heads.channel != ch.id).any() or \
                (off + 9 + heads.length > buf.size).any():
            raise BagError(f'{self.path}: message index of {ch.topic} does not match the '
                           'chunk records (corrupt file)')
        plen = heads.length - (MSG_HEAD - 9)
        seg = self._bulk(ch, buf, off, plen, heads.log_time)
        segs = [seg] if seg is not None else self._generic(ch, buf, off, plen, heads.log_time)
        for s in segs:
            self._check_widths(ch, s)
        return segs

    def _check_widths(self, ch: ChannelInfo, seg: Segment) -> None:
        """A JointState whose names and value arrays differ in length is malformed (which
        value belongs to which channel is unknown): BagError naming the topic, the counts
        and the first such message's log time, instead of columns read under wrong names."""
        if not seg.names:
            return
        for fld, v in seg.fields.items():
            if v.shape[1] != len(seg.names):
                raise BagError(
                    f'{self.path}: {ch.topic}: malformed {ch.msg_type}: {len(seg.names)} '
                    f'names but {v.shape[1]} {fld} values (from log time '
                    f'{int(seg.log_time_ns[0]) / 1e9:.6f} s); which value is which channel '
                    'is unknown')

    def _layout(self, ch: ChannelInfo, payload: bytes) -> Optional[FixedLayout]:
        """The channel's fixed layout for payloads like ``payload`` (None: it has none)."""
        lay = self._layouts.get(ch.id)
        if lay is not None and lay.length == len(payload):
            return lay
        try:
            lay = FixedLayout(ch.msg_type, payload)
        except BagError:
            return None
        self._layouts[ch.id] = lay
        return lay

    def _bulk(self, ch: ChannelInfo, buf: np.ndarray, off: np.ndarray, plen: np.ndarray,
              logt: np.ndarray) -> Optional[Segment]:
        """The channel's messages of this chunk read in one pass through its fixed layout,
        or None when they do not all have it (then the generic decoder reads them)."""
        if ch.msg_type not in FIXED_LAYOUT_TYPES or ch.encoding != 'cdr' or \
                not (plen == plen[0]).all() or plen[0] < 4:
            return None
        length, n = int(plen[0]), off.size
        first = int(off[0]) + MSG_HEAD
        lay = self._layout(ch, buf[first:first + length].tobytes())
        if lay is None:
            return None
        src, start, stride = records.payload_rows(buf, off, length)
        if not lay.check(src, start, stride, n):
            return None
        stamps, vals = lay.decode(src, start, stride, n)
        self.stats['bulk'] += n
        return Segment(lay.names, logt if stamps is None else stamps, logt, vals)

    def _generic(self, ch, buf, off, plen, logt) -> List[Segment]:
        """Per-message decoding, grouped into segments of equal layout."""
        self.stats['generic'] += off.size
        segs: List[Segment] = []
        cur_sig, rows = None, []
        for o, length, t in zip(off.tolist(), plen.tolist(), logt.tolist()):
            data = buf[o + MSG_HEAD:o + MSG_HEAD + length].tobytes()
            try:
                m = decode_message(ch.msg_type, data)
            except BagError as exc:
                raise BagError(f'{self.path}: {ch.topic} ({ch.msg_type}): {exc}') from None
            sig = _signature(ch.msg_type, m)
            if sig != cur_sig:
                if rows:
                    segs.append(_segment(ch.msg_type, cur_sig, rows))
                cur_sig, rows = sig, []
            rows.append((t, m))
        if rows:
            segs.append(_segment(ch.msg_type, cur_sig, rows))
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


def parse_topic_map(text: str) -> Dict[str, str]:
    """``'old=new,old2=new2'`` -> ``{old: new, ...}`` (the ``topic_map`` of the readers
    from its command-line form); ValueError naming a malformed item."""
    out = {}
    for item in (text or '').split(','):
        item = item.strip()
        if not item:
            continue
        old, sep, new = item.partition('=')
        old, new = old.strip(), new.strip()
        if not sep or not old.startswith('/') or not new.startswith('/'):
            raise ValueError(f'--topic-map: {item!r} is not of the form /old/topic=/new/topic')
        out[old] = new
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
    (within a chunk sorted by log time), streaming; for playback and tests.

    ``reader_out``: a list that gets the :class:`BagReader` (for its warnings).
    """
    reader = BagReader(path, topic_map)
    if reader_out is not None:
        reader_out.append(reader)
    want = None if topics is None else set(topics)
    for buf, offsets in reader.iter_raw_chunks():
        chans, offs, heads = [], [], []
        for cid, off in offsets.items():
            ch = reader.channels.get(cid)
            if ch is None or (want is not None and ch.topic not in want) or off.size == 0:
                continue
            try:
                heads.append(records.message_heads(buf, off))
            except BagError as exc:
                raise reader._error(exc, ch.topic) from None
            chans += [ch] * off.size
            offs.append(off)
        if not offs:
            continue
        off = np.concatenate(offs)
        logt = np.concatenate([h.log_time for h in heads])
        pubt = np.concatenate([h.publish_time for h in heads]).tolist()
        ends = (off + 9 + np.concatenate([h.length for h in heads])).tolist()
        order = np.lexsort((off, logt)).tolist()
        off, logt = off.tolist(), logt.tolist()
        for i in order:
            yield chans[i], logt[i], pubt[i], buf[off[i] + MSG_HEAD:ends[i]].tobytes()
