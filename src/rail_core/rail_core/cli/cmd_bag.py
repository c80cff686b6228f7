"""``rail bag``: recorded runs (MCAP): analysis, information, playback, command comparison.

- ``rail bag analyze RUN.mcap [--baseline OTHER.mcap] [--topic-map old=new,...] [--json]
  [--report DIR]``: Wz (eq. 2.1) and crest factor at every recorded acceleration,
  EN 12299 N_MV, ISO 2631 a_w, max deflection, force and power, loop health, and with a
  baseline the active/passive quotients in the thesis Table 9.2 layout; ``--report``
  writes report.md, report.html, PNG figures and analysis.json.
- ``rail bag info RUN.mcap [--json]``: topics, types, counts, duration, rate, gaps.
- ``rail bag play RUN.mcap [--rate R] [--topics T ...] [--loop]``: republish the recorded
  messages (serialized, as recorded) with their original timing (log times) using rclpy.
- ``rail bag compare RUN.mcap OTHER.mcap [--tol N]``: commands of a replayed controller
  against the recorded ones (max / r.m.s. difference, aligned by stamp).

``--topic-map old=new`` renames the bag's topic ``old`` to the rail topic ``new`` (as
``ros2 bag play --remap old:=new``), for bags recorded under other names.
Only ``play`` needs ROS; rclpy is imported inside it.
"""
from __future__ import annotations

import math
import sys
import time

import numpy as np

from rail_core.cli import CliError
from rail_core.report import format_table, print_json


def register(subparsers) -> None:
    p = subparsers.add_parser('bag', help='recorded runs (MCAP): analyze, info, play, '
                                          'compare', description=__doc__)
    sub = p.add_subparsers(dest='bag_command', metavar='SUBCOMMAND')
    sub.required = True

    a = sub.add_parser('analyze', help='comfort, deflection, force, power, loop health of a '
                                       'run; ratios against a baseline')
    a.add_argument('bag', metavar='RUN.mcap')
    a.add_argument('--baseline', metavar='OTHER.mcap',
                   help='baseline (passive) run for the active/passive quotients')
    a.add_argument('--topic-map', metavar='old=new,...', default='',
                   help='rename topics of the bag(s): bag name = rail name')
    a.add_argument('--report', metavar='DIR', help='write report.md/.html, figures, JSON')
    a.add_argument('--no-html', action='store_true', help='with --report: Markdown only')
    a.add_argument('--json', action='store_true', help='print JSON')
    a.set_defaults(func=_cmd_analyze)

    i = sub.add_parser('info', help='topics, types, counts, duration, rate, gaps')
    i.add_argument('bag', metavar='RUN.mcap')
    i.add_argument('--topic-map', metavar='old=new,...', default='')
    i.add_argument('--json', action='store_true', help='print JSON')
    i.set_defaults(func=_cmd_info)

    pl = sub.add_parser('play', help='republish recorded topics with their original timing')
    pl.add_argument('bag', metavar='RUN.mcap')
    pl.add_argument('--rate', type=float, default=1.0, help='speed factor (default 1)')
    pl.add_argument('--topics', nargs='+', metavar='TOPIC', help='only these topics')
    pl.add_argument('--topic-map', metavar='old=new,...', default='',
                    help='publish the bag topic old under the name new')
    pl.add_argument('--loop', action='store_true', help='repeat until interrupted')
    pl.add_argument('--loops', type=int, default=None, help=argparse_suppress())
    pl.add_argument('--delay', type=float, default=0.0, metavar='S',
                    help='wait S seconds after creating the publishers')
    pl.add_argument('--wait-subscribers', type=int, default=0, metavar='N',
                    help='wait (up to 30 s) until every publisher has N subscribers')
    pl.add_argument('--json', action='store_true', help='print the playback statistics '
                                                        'as JSON')
    pl.set_defaults(func=_cmd_play)

    c = sub.add_parser('compare', help="a controller's commands against recorded ones")
    c.add_argument('bag', metavar='RUN.mcap', help='run with the replayed controller')
    c.add_argument('other', metavar='OTHER.mcap', help='run with the recorded commands')
    c.add_argument('--topic', help='command topic (default: the stamped one, else the '
                                   'plain one)')
    c.add_argument('--topic-map', metavar='old=new,...', default='')
    c.add_argument('--tol', type=float, metavar='N',
                   help='exit 1 if the max |difference| exceeds N newton')
    c.add_argument('--json', action='store_true', help='print JSON')
    c.set_defaults(func=_cmd_compare)


def argparse_suppress():
    import argparse
    return argparse.SUPPRESS


def parse_topic_map(text: str) -> dict:
    """``'old=new,old2=new2'`` -> ``{old: new, ...}`` (CliError on a malformed item)."""
    out = {}
    for item in (text or '').split(','):
        item = item.strip()
        if not item:
            continue
        old, sep, new = item.partition('=')
        old, new = old.strip(), new.strip()
        if not sep or not old.startswith('/') or not new.startswith('/'):
            raise CliError(f'--topic-map: {item!r} is not of the form /old/topic=/new/topic')
        out[old] = new
    return out


def _bag_errors():
    from rail_core.bag.reader import BagError
    return (BagError, OSError)


# ---------------------------------------------------------------------------- analyze
def _cmd_analyze(args) -> int:
    from rail_core.bag import analysis as bag_analysis
    tmap = parse_topic_map(args.topic_map)
    try:
        result, run, base = bag_analysis.analyze(args.bag, args.baseline, tmap)
    except _bag_errors() as exc:
        raise CliError(str(exc)) from None
    for w in result['run']['warnings'] + (result['baseline']['warnings']
                                          if result['baseline'] else []):
        print(f'rail: warning: {w}', file=sys.stderr)
    if args.report:
        paths = bag_analysis.write_report(result, run, base, args.report,
                                          html=not args.no_html)
        result['report_files'] = [str(p) for p in paths]
    if args.json:
        print_json(result)
        return 0
    r = result['run']
    print(f"{r['path']}: {r['duration_s']:.3f} s, {r['samples']} samples at "
          f"{r['fs_hz']:.6g} Hz" + ('' if r['complete'] else ' (truncated)'))
    for n in r['notes']:
        print(f'note: {n}')
    for title, headers, rows in bag_analysis.report_tables(result):
        print()
        print(format_table(headers, rows, title=title))
    if args.report:
        print(f"\nreport: {result['report_files'][0]}")
    return 0


# ---------------------------------------------------------------------------- info
def _cmd_info(args) -> int:
    from rail_core.bag.reader import bag_info
    try:
        info = bag_info(args.bag, parse_topic_map(args.topic_map))
    except _bag_errors() as exc:
        raise CliError(str(exc)) from None
    for w in info['warnings']:
        print(f'rail: warning: {w}', file=sys.stderr)
    if args.json:
        print_json(info)
        return 0
    rows = [[t['topic'], t['type'], t['count'], t['duration_s'], t['rate_hz'],
             t['gaps']['count'], t['gaps']['longest_s'],
             '-' if t['lost'] is None else t['lost']] for t in info['topics']]
    state = 'complete' if info['complete'] else 'TRUNCATED'
    print(format_table(['topic', 'type', 'count', 'duration s', 'rate Hz', 'gaps',
                        'longest gap s', 'lost'], rows,
                       title=f"{info['path']}: {state}, {info['message_count']} messages, "
                             f"{info['duration_s']:.3f} s"))
    return 0


# ---------------------------------------------------------------------------- compare
def _cmd_compare(args) -> int:
    from rail_core.bag.analysis import compare_commands
    try:
        res = compare_commands(args.bag, args.other, parse_topic_map(args.topic_map),
                               args.topic)
    except _bag_errors() as exc:
        raise CliError(str(exc)) from None
    res['tol_n'] = args.tol
    res['within_tol'] = None if args.tol is None else bool(res['max_abs_diff_n'] <= args.tol)
    if args.json:
        print_json(res)
    else:
        rows = [[a['channel'], a['max_abs_diff_n'], a['rms_diff_n'], a['rms_other_n'],
                 a['rel_rms_diff']] for a in res['actuators']]
        print(format_table(['actuator', 'max abs diff N', 'rms diff N', 'rms other N',
                            'rel rms diff'], rows,
                           title=f"{res['topic']}: {res['matched']} samples aligned by "
                                 f"{res['aligned_by']} (only in run {res['only_in_run']}, "
                                 f"only in other {res['only_in_other']})"))
        if args.tol is not None:
            print(f"max |diff| {res['max_abs_diff_n']:.6g} N "
                  f"{'<=' if res['within_tol'] else '>'} tol {args.tol:g} N")
    return 0 if res['within_tol'] in (None, True) else 1


# ---------------------------------------------------------------------------- play
def _qos_from_metadata(meta: dict):
    """The recorded publishers' QoS (first profile of offered_qos_profiles) for rclpy."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    rel, dur, depth = ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE, 100
    text = meta.get('offered_qos_profiles', '')
    if text:
        try:
            import yaml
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


def _msg_class(msg_type: str):
    import importlib
    pkg, _, name = msg_type.split('/')
    try:
        return getattr(importlib.import_module(f'{pkg}.msg'), name)
    except (ImportError, AttributeError):
        raise CliError(f'play: message type {msg_type} is not installed') from None


def _channels_of(path, topic_map) -> dict:
    """Topic -> ChannelInfo, from the summary section (or a full pass if it has none)."""
    from rail_core.bag.reader import BagReader, ChannelInfo, normalise_type
    probe = BagReader(path, topic_map)          # checks the magic
    try:
        from mcap.reader import make_reader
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


def play(path, rate: float = 1.0, topics=None, topic_map=None, loops: int = 1,
         delay_s: float = 0.0, wait_subscribers: int = 0, node=None) -> dict:
    """Republish a bag with its original timing; returns playback statistics.

    Messages go out as recorded (serialized CDR, ``Publisher.publish(bytes)``) at
    ``t_wall = t_start + (log_time - first log_time) / rate``: a coarse ``time.sleep``
    to 0.5 ms before each deadline, then a busy wait.  ``loops=0`` repeats forever.
    The statistics give the lateness (actual publish time minus deadline).
    """
    import rclpy
    from rail_core.bag.reader import iter_raw_messages
    own = node is None
    if own:
        rclpy.init()
        node = rclpy.create_node('rail_bag_play')
    try:
        # discover channels first (topics, types, QoS)
        chans = _channels_of(path, topic_map)
        want = set(topics) if topics else set(chans)
        unknown = want - set(chans)
        if unknown:
            raise CliError(f'play: topic(s) {", ".join(sorted(unknown))} not in the bag '
                           f'(it has {", ".join(sorted(chans))})')
        pubs = {t: node.create_publisher(_msg_class(chans[t].msg_type), t,
                                         _qos_from_metadata(chans[t].metadata))
                for t in sorted(want)}
        if wait_subscribers > 0:
            deadline = time.monotonic() + 30.0
            while time.monotonic() < deadline and any(
                    p.get_subscription_count() < wait_subscribers for p in pubs.values()):
                time.sleep(0.02)
        if delay_s > 0:
            time.sleep(delay_s)
        late, counts, loop_i, warnings = [], {t: 0 for t in pubs}, 0, []
        t_begin = time.monotonic()
        while loops == 0 or loop_i < loops:
            loop_i += 1
            first, t0 = None, time.monotonic()
            readers = []
            for ch, logt, _, data in iter_raw_messages(path, want, topic_map, readers):
                if first is None:
                    first = logt
                target = t0 + (logt - first) / 1e9 / rate
                now = time.monotonic()
                if target - now > 0.0005:
                    time.sleep(target - now - 0.0005)
                while time.monotonic() < target:
                    pass
                pubs[ch.topic].publish(data)
                late.append(time.monotonic() - target)
                counts[ch.topic] += 1
            warnings = readers[0].warnings if readers else []
        lat = np.asarray(late) * 1e3
        return {'bag': str(path), 'rate': rate, 'loops': loop_i, 'published': counts,
                'wall_s': time.monotonic() - t_begin,
                'lateness_ms': {'median': float(np.median(lat)) if lat.size else None,
                                'p99': float(np.percentile(lat, 99)) if lat.size else None,
                                'max': float(lat.max()) if lat.size else None},
                'warnings': warnings}
    finally:
        if own:
            node.destroy_node()
            rclpy.try_shutdown()


def _cmd_play(args) -> int:
    if not (math.isfinite(args.rate) and args.rate > 0):
        raise CliError(f'--rate: must be a positive factor, got {args.rate}')
    loops = 0 if args.loop else (args.loops if args.loops is not None else 1)
    if loops < 0:
        raise CliError('--loops: must be >= 0')
    try:
        stats = play(args.bag, args.rate, args.topics, parse_topic_map(args.topic_map),
                     loops, args.delay, args.wait_subscribers)
    except _bag_errors() as exc:
        raise CliError(str(exc)) from None
    except KeyboardInterrupt:
        return 0
    for w in stats['warnings']:
        print(f'rail: warning: {w}', file=sys.stderr)
    if args.json:
        print_json(stats)
    else:
        lat = stats['lateness_ms']
        print(format_table(['topic', 'published'], sorted(stats['published'].items()),
                           title=f"{stats['bag']}: {stats['loops']} loop(s) at rate "
                                 f"{stats['rate']:g} in {stats['wall_s']:.3f} s; lateness "
                                 f"median {lat['median']} ms, p99 {lat['p99']} ms, "
                                 f"max {lat['max']} ms"))
    return 0
