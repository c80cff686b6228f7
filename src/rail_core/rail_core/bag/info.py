"""``rail bag info``: topics, types, counts, duration, rates, gaps and lost messages of a
bag, from the record headers alone (no message is decoded).

The log times come from the Message record headers (one vectorised gather per chunk and
channel); the header stamps of JointState and Clock messages are read where CDR puts
them (the first field, little endian), so ``stamped_rate_hz`` is the rate in simulation
time.  A gap is an interval between consecutive log times longer than 1.5 median
periods.  Our recorder writes, per topic, the messages it lost before taking them into a
Metadata record (:data:`LOST_METADATA`).
"""
from __future__ import annotations

from typing import Dict, List, Mapping, Optional, Tuple

import numpy as np

from rail_core.bag import records
from rail_core.bag.cdr import HEADER, NS
from rail_core.bag.errors import BagError
from rail_core.bag.reader import BagReader
from rail_core.bag.records import MSG_HEAD
from rail_core.signals import CLOCK_TYPE, JOINT_STATE

__all__ = ['bag_info', 'LOST_METADATA']

#: Metadata record in which our recorder writes, per topic, the messages lost before it
#: took them (``rail_recorder.mcap_bag.LOST_METADATA``, the same name).
LOST_METADATA = 'rail_recorder_lost'
_STAMPED = (JOINT_STATE, CLOCK_TYPE)        # types whose first field is the stamp


def _gaps(t_ns: np.ndarray) -> dict:
    """Intervals between sorted log times longer than 1.5 median periods."""
    none = {'count': 0, 'longest_s': None, 'at_s': None, 'threshold_s': None}
    if t_ns.size < 3:
        return none
    d = np.diff(np.sort(t_ns))
    med = float(np.median(d))
    if med <= 0:
        return none
    thr = 1.5 * med
    big = np.flatnonzero(d > thr)
    i = int(np.argmax(d))
    return {'count': int(big.size), 'longest_s': float(d[i]) / NS if big.size else None,
            'at_s': float(np.sort(t_ns)[i] - t_ns.min()) / NS if big.size else None,
            'threshold_s': thr / NS}


def _header_stamps(buf: np.ndarray, off: np.ndarray) -> np.ndarray:
    """Stamps (ns) of the little-endian messages at ``off`` whose first field is a Time."""
    st = np.lib.stride_tricks.sliding_window_view(buf, 8)[off + MSG_HEAD + HEADER].copy()
    return (st[:, :4].copy().view('<i4')[:, 0].astype(np.int64) * NS
            + st[:, 4:].copy().view('<u4')[:, 0])


def _times(reader: BagReader) -> Tuple[Dict[int, np.ndarray], Dict[int, np.ndarray]]:
    """Log times and (for stamped types) header stamps of every channel, by channel id."""
    times: Dict[int, List[np.ndarray]] = {}
    stamps: Dict[int, List[np.ndarray]] = {}
    for buf, offsets in reader.iter_raw_chunks():
        for cid, off in offsets.items():
            if off.size == 0:
                continue
            try:
                times.setdefault(cid, []).append(records.message_heads(buf, off).log_time)
            except BagError as exc:
                raise BagError(f'{reader.path}: {exc}') from None
            ch = reader.channels.get(cid)
            if ch is not None and ch.msg_type in _STAMPED and \
                    off[-1] + MSG_HEAD + HEADER + 8 <= buf.size:
                stamps.setdefault(cid, []).append(_header_stamps(buf, off))
    return ({c: np.concatenate(t) for c, t in times.items()},
            {c: np.concatenate(s) for c, s in stamps.items()})


def _lost(reader: BagReader, topic_map: Optional[Mapping[str, str]]) -> Dict[str, object]:
    """Messages lost by the recorder, by (mapped) topic: int or 'unknown'."""
    lost: Dict[str, object] = {}
    for rec in reader.metadata:
        if rec.name == LOST_METADATA:
            for topic, v in rec.metadata.items():
                lost[(topic_map or {}).get(topic, topic)] = int(v) if v.isdigit() else v
    return lost


def _rate(t: np.ndarray) -> Optional[float]:
    """(count - 1) over the first-to-last time, or None when that is not defined."""
    dur = float(t.max() - t.min()) / NS if t.size else 0.0
    return (t.size - 1) / dur if t.size > 1 and dur > 0 else None


def _topic_entry(ch, t: np.ndarray, stamps: Optional[np.ndarray], lost) -> dict:
    d = np.diff(np.sort(t))
    return {'topic': ch.topic, 'type': ch.msg_type, 'count': int(t.size),
            'duration_s': float(t.max() - t.min()) / NS if t.size else 0.0,
            'rate_hz': _rate(t),
            'period_median_s': float(np.median(d)) / NS if d.size else None,
            'gaps': _gaps(t), 'stamped_rate_hz': None if stamps is None else _rate(stamps),
            'lost': lost}


def bag_info(path, topic_map: Optional[Mapping[str, str]] = None) -> dict:
    """Topics, types, counts, duration, rate and gaps of a bag (from the log times).

    Returns
    -------
    dict
        ``path, complete, warnings, message_count, start_ns, end_ns, duration_s, topics``
        with, per topic: ``topic, type, count, duration_s, rate_hz`` (count - 1 over the
        first-to-last log time), ``period_median_s``, ``gaps`` (``count`` of intervals
        longer than 1.5 median periods, ``longest_s``, ``at_s`` from the bag start,
        ``threshold_s``), ``stamped_rate_hz`` (from header stamps, JointState and Clock
        only), ``lost`` (messages the recorder lost before it took them: an int,
        'unknown', or None when the bag does not say: another recorder, or ours killed).
    """
    reader = BagReader(path, topic_map)
    times, stamps = _times(reader)
    lost = _lost(reader, topic_map)
    empty = np.zeros(0, np.int64)
    topics = [_topic_entry(ch, times.get(cid, empty), stamps.get(cid), lost.get(ch.topic))
              for cid, ch in sorted(reader.channels.items())]
    allt = np.concatenate([times.get(cid, empty) for cid in sorted(reader.channels)]
                          or [empty])
    warnings = list(reader.warnings) + [
        f"{e['topic']}: {e['lost']} message(s) lost by the recorder before it took them"
        for e in topics if isinstance(e['lost'], int) and e['lost'] > 0]
    return {'path': str(path), 'complete': reader.complete, 'warnings': warnings,
            'message_count': int(allt.size),
            'start_ns': int(allt.min()) if allt.size else None,
            'end_ns': int(allt.max()) if allt.size else None,
            'duration_s': float(allt.max() - allt.min()) / NS if allt.size else 0.0,
            'topics': topics}
