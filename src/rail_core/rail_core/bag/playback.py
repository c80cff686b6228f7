"""The ROS-free half of ``rail bag play``: its command line, the channels of a bag to
publish, the schedule and the statistics.

The publishing itself needs rclpy and is :mod:`rail_recorder.player`; ``rail bag play``
(:mod:`rail_core.cli.cmd_bag`) checks the arguments with :func:`check` and hands them
over with :func:`player_argv`, and the player parses them with :func:`add_arguments`, so
the flags are defined once, here.  This module imports neither ROS nor the analysis (the
player starts without them).

Schedule: message ``i`` is due at ``t_start + (log_time_i - first log time) / rate``
(:func:`due`); the statistics give, per message, the lateness (actual publish time
minus that deadline) as median, 99th percentile and maximum.
"""
from __future__ import annotations

import argparse
import math
import re
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
from mcap.reader import make_reader

from rail_core.bag.reader import BagReader, ChannelInfo, normalise_type, parse_topic_map
from rail_core.report import format_table

__all__ = ['PlayError', 'add_arguments', 'check', 'check_bag', 'player_argv', 'channels_of',
           'select_topics', 'due', 'statistics', 'summary', 'MAX_SLEEP_S']

#: The longest single sleep of the player (s): a signal is acted on within this time
#: whatever the rate, also when it reaches another thread than the sleeping one.
MAX_SLEEP_S = 0.05
#: A ROS 2 message type name, ``pkg/msg/Type``.
_ROS_TYPE = re.compile(r'^[A-Za-z][A-Za-z0-9_]*/msg/[A-Za-z][A-Za-z0-9_]*$')


class PlayError(ValueError):
    """A playback request that cannot be met (an argument out of range, a topic that is
    not in the bag, a type that is not installed); the text says which."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``rail bag play``."""
    parser.add_argument('bag', metavar='RUN.mcap')
    parser.add_argument('--rate', type=float, default=1.0, help='speed factor (default 1)')
    parser.add_argument('--topics', nargs='+', metavar='TOPIC', help='only these topics')
    parser.add_argument('--topic-map', metavar='old=new,...', default='',
                        help='publish the bag topic old under the name new')
    parser.add_argument('--loop', action='store_true', help='repeat until interrupted')
    parser.add_argument('--loops', type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument('--delay', type=float, default=0.0, metavar='S',
                        help='wait S seconds after creating the publishers')
    parser.add_argument('--wait-subscribers', type=int, default=0, metavar='N',
                        help='wait (up to 30 s) until every publisher has N subscribers')
    parser.add_argument('--json', action='store_true', help='print the playback statistics '
                                                            'as JSON')


def check(args) -> Tuple[int, Dict[str, str]]:
    """``(loops, topic map)`` of parsed arguments (loops 0: until interrupted).

    Raises :class:`PlayError` for a rate that is not a positive factor, a negative loop
    count, delay or subscriber count, or a malformed ``--topic-map``.
    """
    if not (math.isfinite(args.rate) and args.rate > 0):
        raise PlayError(f'--rate: must be a positive factor, got {args.rate}')
    if not (math.isfinite(args.delay) and args.delay >= 0):
        raise PlayError(f'--delay: must be a finite number of seconds >= 0, got {args.delay}')
    if args.wait_subscribers < 0:
        raise PlayError(f'--wait-subscribers: must be >= 0, got {args.wait_subscribers}')
    loops = 0 if args.loop else (args.loops if args.loops is not None else 1)
    if loops < 0:
        raise PlayError('--loops: must be >= 0')
    try:
        return loops, parse_topic_map(args.topic_map)
    except ValueError as exc:
        raise PlayError(str(exc)) from None


def check_bag(path, topic_map: Optional[Dict[str, str]], topics: Optional[Sequence[str]]
              ) -> Dict[str, ChannelInfo]:
    """Topic -> channel of the topics to play, every one a ROS 2 message in CDR.

    Raises :class:`PlayError` for a topic not in the bag and for a channel that cannot be
    republished on ROS 2: another message encoding (JSON, protobuf ...) or a schema that
    is not a ROS 2 type name ``pkg/msg/Type``; ``BagError``/``OSError`` for a bag that
    cannot be read.
    """
    chans = channels_of(path, topic_map)
    chosen = {t: chans[t] for t in select_topics(chans, topics)}
    for t, c in chosen.items():
        if c.encoding != 'cdr' or not _ROS_TYPE.match(c.msg_type or ''):
            raise PlayError(f'play: topic {t} holds {c.encoding or "unknown"}-encoded '
                            f'messages of type {c.msg_type or "(no schema)"!r}; only ROS 2 '
                            f'messages (CDR, type pkg/msg/Type) can be republished '
                            f'(choose others with --topics)')
    return chosen


def player_argv(args) -> List[str]:
    """Command-line arguments that :func:`add_arguments` parses back to ``args``."""
    argv = [f'--rate={args.rate!r}', f'--topic-map={args.topic_map}',
            f'--delay={args.delay!r}', f'--wait-subscribers={args.wait_subscribers}']
    if args.topics:
        argv += ['--topics', *args.topics]
    if args.loop:
        argv.append('--loop')
    if args.loops is not None:
        argv.append(f'--loops={args.loops}')
    if args.json:
        argv.append('--json')
    return argv + ['--', args.bag]


def channels_of(path, topic_map: Optional[Dict[str, str]] = None) -> Dict[str, ChannelInfo]:
    """Topic -> ChannelInfo, from the summary section (or a full pass if it has none)."""
    probe = BagReader(path, topic_map)          # checks the magic
    try:
        with open(path, 'rb') as f:
            summary = make_reader(f).get_summary()
    except Exception:                           # truncated: no summary
        summary = None
    if summary is not None and summary.channels:
        out = {}
        for c in summary.channels.values():
            sch = summary.schemas.get(c.schema_id)
            topic = (topic_map or {}).get(c.topic, c.topic)
            out[topic] = ChannelInfo(c.id, topic, normalise_type(sch.name) if sch else '',
                                     c.message_encoding, dict(c.metadata))
        return out
    for _ in probe.iter_raw_chunks():
        pass
    return {c.topic: c for c in probe.channels.values()}


def select_topics(chans: Dict[str, ChannelInfo], topics: Optional[Sequence[str]]
                  ) -> List[str]:
    """The topics to play, sorted: ``topics`` (PlayError if one is not in the bag), or
    all of the bag's."""
    want = set(topics) if topics else set(chans)
    unknown = want - set(chans)
    if unknown:
        raise PlayError(f'play: topic(s) {", ".join(sorted(unknown))} not in the bag '
                        f'(it has {", ".join(sorted(chans))})')
    return sorted(want)


def due(t0: float, log_time_ns: int, first_ns: int, rate: float) -> float:
    """Wall time (s, on ``t0``'s clock) at which a message is to be published."""
    return t0 + (log_time_ns - first_ns) / 1e9 / rate


def statistics(path, rate: float, loops: int, counts: Dict[str, int], late_s: Sequence[float],
               wall_s: float, warnings: Sequence[str]) -> dict:
    """The playback statistics: ``bag, rate, loops, published {topic: count}, wall_s,
    lateness_ms {median, p99, max}, warnings``."""
    lat = np.asarray(late_s) * 1e3
    return {'bag': str(path), 'rate': rate, 'loops': loops, 'published': counts,
            'wall_s': wall_s,
            'lateness_ms': {'median': float(np.median(lat)) if lat.size else None,
                            'p99': float(np.percentile(lat, 99)) if lat.size else None,
                            'max': float(lat.max()) if lat.size else None},
            'warnings': list(warnings)}


def summary(stats: dict) -> str:
    """The statistics as the text table ``rail bag play`` prints."""
    lat = stats['lateness_ms']
    return format_table(['topic', 'published'], sorted(stats['published'].items()),
                        title=f"{stats['bag']}: {stats['loops']} loop(s) at rate "
                              f"{stats['rate']:g} in {stats['wall_s']:.3f} s; lateness "
                              f"median {lat['median']} ms, p99 {lat['p99']} ms, "
                              f"max {lat['max']} ms")
