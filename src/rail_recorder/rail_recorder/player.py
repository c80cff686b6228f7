"""Bag playback: republish the recorded messages of an MCAP bag with their original timing.

This is ``rail bag play``: the core's command line checks the arguments and hands over
to this module in the same process (:mod:`rail_core.cli.cmd_bag`); the flags, the
channel list, the schedule and the statistics are the core's ROS-free
:mod:`rail_core.bag.playback`, the publishing is here:

    python -m rail_recorder.player RUN.mcap [--rate R] [--topics T ...] [--loop] [--json]

Messages go out as recorded (serialized CDR, ``Publisher.publish(bytes)``, no
deserialisation) on publishers of the recorded types, with the QoS the recorded
publishers offered (the channel's ``offered_qos_profiles`` metadata).  Each message is
published at its deadline (:func:`rail_core.bag.playback.due`): coarse sleeps (none
longer than :data:`rail_core.bag.playback.MAX_SLEEP_S`) to :data:`SPIN_S` before it, then
a busy wait.  SIGINT and SIGTERM end the play within one such sleep at any rate.

Exit codes as ``rail``: 0 (also when interrupted), 2 with ``rail: error: ...`` for bad
arguments, an unreadable bag, a topic not in it or a type that is not installed.
"""
from __future__ import annotations

import argparse
import importlib
import signal
import sys
import time
from typing import Optional

import rclpy
import yaml
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from rail_core.bag import playback
from rail_core.bag.errors import BagError
from rail_core.bag.reader import iter_raw_messages
from rail_core.report import print_json

__all__ = ['play', 'main', 'qos_from_metadata', 'message_class']

#: How long before a deadline the coarse sleep ends (the rest is a busy wait).
SPIN_S = 0.0005
#: The longest wait for subscribers (``--wait-subscribers``).
SUBSCRIBER_WAIT_S = 30.0


def qos_from_metadata(meta: dict) -> QoSProfile:
    """The recorded publishers' QoS (first profile of ``offered_qos_profiles``)."""
    rel, dur, depth = ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE, 100
    text = meta.get('offered_qos_profiles', '')
    if text:
        try:
            prof = (yaml.safe_load(text) or [{}])[0]
            if str(prof.get('reliability', '')).lower() == 'best_effort':
                rel = ReliabilityPolicy.BEST_EFFORT
            if str(prof.get('durability', '')).lower() == 'transient_local':
                dur = DurabilityPolicy.TRANSIENT_LOCAL
            depth = max(int(prof.get('depth', 100) or 100), 10)
        except Exception:       # unreadable metadata: defaults
            pass
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=rel,
                      durability=dur)


def message_class(msg_type: str):
    """The installed message class of ``pkg/msg/Type`` (PlayError if it is not)."""
    parts = msg_type.split('/')
    if len(parts) != 3 or parts[1] != 'msg':
        raise playback.PlayError(f'play: {msg_type!r} is not a ROS 2 message type '
                                 f'(pkg/msg/Type)')
    pkg, _, name = parts
    try:
        return getattr(importlib.import_module(f'{pkg}.msg'), name)
    except (ImportError, AttributeError):
        raise playback.PlayError(f'play: message type {msg_type} is not installed') from None


def _publishers(node, path, topics, topic_map) -> dict:
    """Topic -> publisher of every topic to play (all of the bag's by default)."""
    chans = playback.check_bag(path, topic_map, topics)
    return {t: node.create_publisher(message_class(c.msg_type), t, qos_from_metadata(c.metadata))
            for t, c in chans.items()}


def _sleep_until(deadline: float) -> None:
    """Sleep to ``deadline`` (monotonic clock) in slices of at most
    :data:`~rail_core.bag.playback.MAX_SLEEP_S`, so a stop request ends any wait promptly."""
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return
        time.sleep(min(left, playback.MAX_SLEEP_S))


def _wait_for_subscribers(pubs: dict, count: int) -> None:
    deadline = time.monotonic() + SUBSCRIBER_WAIT_S
    while time.monotonic() < deadline and any(
            p.get_subscription_count() < count for p in pubs.values()):
        time.sleep(0.02)


def _play_once(path, pubs: dict, topic_map, rate: float, late: list, counts: dict) -> list:
    """One pass through the bag on schedule; returns the reader's warnings."""
    first, t0 = None, time.monotonic()
    readers = []
    for ch, logt, _, data in iter_raw_messages(path, set(pubs), topic_map, readers):
        if first is None:
            first = logt
        target = playback.due(t0, logt, first, rate)
        _sleep_until(target - SPIN_S)
        while time.monotonic() < target:
            pass
        pubs[ch.topic].publish(data)
        late.append(time.monotonic() - target)
        counts[ch.topic] += 1
    return readers[0].warnings if readers else []


def play(path, rate: float = 1.0, topics=None, topic_map=None, loops: int = 1,
         delay_s: float = 0.0, wait_subscribers: int = 0, node=None) -> dict:
    """Republish a bag with its original timing; returns
    :func:`rail_core.bag.playback.statistics`.

    ``loops=0`` repeats until interrupted.  ``node``: publish from this node (default: a
    node of its own, in rclpy's default context, shut down at the end).
    """
    own = node is None
    if own:                 # signals are the caller's (main: SIGINT and SIGTERM end the play)
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node('rail_bag_play')
    try:
        pubs = _publishers(node, path, topics, topic_map)
        if wait_subscribers > 0:
            _wait_for_subscribers(pubs, wait_subscribers)
        if delay_s > 0:
            _sleep_until(time.monotonic() + delay_s)
        late, counts, loop_i, warnings = [], {t: 0 for t in pubs}, 0, []
        t_begin = time.monotonic()
        while loops == 0 or loop_i < loops:
            loop_i += 1
            warnings = _play_once(path, pubs, topic_map, rate, late, counts)
        return playback.statistics(path, rate, loop_i, counts, late,
                                   time.monotonic() - t_begin, warnings)
    finally:
        if own:
            node.destroy_node()
            rclpy.try_shutdown()


def _stop(signum, frame) -> None:
    """SIGTERM: end the play as Ctrl-C does (the sleeps are short, so at once)."""
    raise KeyboardInterrupt


def main(argv: Optional[list] = None) -> int:
    """``rail bag play`` (its flags, output and exit codes)."""
    parser = argparse.ArgumentParser(prog='rail bag play',
                                     description='Republish recorded topics with their '
                                                 'original timing.')
    playback.add_arguments(parser)
    args = parser.parse_args(argv)
    signal.signal(signal.SIGTERM, _stop)
    try:
        loops, topic_map = playback.check(args)
        stats = play(args.bag, args.rate, args.topics, topic_map, loops, args.delay,
                     args.wait_subscribers)
    except (playback.PlayError, BagError, OSError) as exc:
        print(f'rail: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0
    try:
        for w in stats['warnings']:
            print(f'rail: warning: {w}', file=sys.stderr)
        if args.json:
            print_json(stats)
        else:
            print(playback.summary(stats))
    except BrokenPipeError:
        pass
    return 0


if __name__ == '__main__':  # pragma: no cover
    sys.exit(main())
