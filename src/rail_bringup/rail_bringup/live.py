"""Live view: a run served to Foxglove over its WebSocket protocol while it runs.

Usage (``ros2_ws/launch.sh --live`` starts it beside the other nodes)::

    python -m rail_bringup.live [--host 127.0.0.1] [--port 8765] [--rate-hz 1000]
        [--window-s 10] [--wz-hz 1] [--forward-hz 250] [--nice 10] [--netns NAME]
    python -m rail_bringup.live --write-layout ros2_ws/foxglove_layout.json

An rclpy node of its own, in a process of its own, subscribes to the run's topics and
serves them with the ``foxglove-sdk`` WebSocket server (``foxglove.start_server``; the
address it listens on is printed as ``[live] Foxglove WebSocket: ws://HOST:PORT``, port 0
takes a free one). Foxglove's "Open connection" -> "Foxglove WebSocket" connects to it; the
layout :func:`layout` (shipped as ``ros2_ws/foxglove_layout.json``) plots every channel.
``--netns NAME`` (the launcher's ``--live --netns``): the server listens in the namespace
the process starts in, then the process enters the network namespace NAME (the plant's)
and makes its DDS participant there (:func:`rail_bringup.netns.enter_namespace`).

Channels (JSON; every message carries ``stamp`` {sec, nsec} and ``t_s``, the sample's
simulation time, which is also the message's log time)
    ``/rail/measurements``: the 8 measured values by channel name
    (:data:`rail_msgs_py.channels.MEASUREMENT_CHANNELS`: 4 accelerations m/s^2, 4
    deflections m). ``/rail/actuator_forces_stamped`` (commanded) and
    ``/rail/plant_forces`` (applied by the actuator model): the 4 forces (N) by
    :data:`~rail_msgs_py.channels.ACTUATOR_CHANNELS` name. Every ``forward_every``-th
    sample of the run's grid is forwarded (the same samples on the three channels),
    unaltered.
    ``/rail/live/wz`` (:data:`LIVE_WZ`): the ride index Wz (thesis eq. 2.1, the comfort
    filter H_C,z of :func:`rail_core.comfort.ride_index_wz`) of each car-body acceleration
    over the last ``window_s`` of simulated time, by position
    (:data:`~rail_msgs_py.channels.POSITIONS`), about ``wz_hz`` times a second once
    2.5 s (one period of the 0.4 Hz band limit) are in; with the window's first and last
    stamp, its sample count and how many of them were lost and held (``held``).
    ``/rail/live/health`` (:data:`LIVE_HEALTH`): the simulator's and the controller's
    latest ``/diagnostics`` status (``simulator``, ``controller``: level, level name,
    message and every value, numbers as numbers), published as each arrives.
    The server has the Time capability: it broadcasts the newest measurement stamp (10 Hz),
    so the app's clock is the simulation's.

Not disturbing the loop. Every data topic is read best effort, keep last
:data:`DEPTH` (:func:`live_qos`), in both clock modes: a best-effort reader matches the
reliable writers of lock-step (:func:`rail_msgs_py.qos.qos_for` gives
:data:`~rail_msgs_py.qos.LOCKSTEP_QOS` there) and realtime's reliable command writer,
sends no acknowledgements and is never waited for, and the process talks UDP only
(:func:`rail_bringup.dds_profile.local_udp_env`, set by the launcher: no shared memory,
whose writers wait on a reader that stopped), so
a live view that falls behind, is stopped or dies loses samples of its own and nothing
else: a reliable keep-all reader
would pace the lock-step loop on itself (``publish_waiting``) and hold the simulator at
the end of the run. ``/diagnostics`` (2 Hz) is read with its own reliable keep-last
profile, which never blocks a writer. The process lowers its priority (``--nice``), reads
the signal subscriptions in batches, every :data:`TAKE_PERIOD_S`, as the recorder does
(``take_message`` in a timer: a fraction of an executor callback per message), and a
channel nobody subscribes to costs no encoding. The rolling Wz is recomputed from a
ring buffer of the last ``window_s`` (4 filter runs, about 30 ms a second at 1 kHz and
10 s), not per sample, and only while a client subscribes to it and new samples came. ``benchmarks/bench_live.py`` measures the loop's latency with
and without a live view that a client drains.
"""
from __future__ import annotations

import argparse
import json
import math
import socket
import sys
from pathlib import Path
from typing import Dict, Optional, Sequence

import numpy as np
import foxglove
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState

from rail_bringup.netns import NetnsError, enter_namespace
from rail_core.comfort import check_sample_rate, ride_index_wz
from rail_msgs_py import channels as ch
from rail_msgs_py import topics as tp
from rail_msgs_py.convert import JointStateParser, MessageError
from rail_msgs_py.executor import (StopRequests, detach_from_executors, freeze_heap,
                                   make_executor, set_niceness, spin_until)
from rail_msgs_py.qos import qos_for

__all__ = ['LIVE_WZ', 'LIVE_HEALTH', 'SIGNAL_TOPICS', 'CHANNELS', 'DEFAULT_PORT', 'DEPTH',
           'MIN_WZ_S', 'NODE_NAME', 'live_qos', 'RollingWz', 'health_entry', 'LiveNode',
           'layout', 'layout_json', 'check_port', 'add_arguments', 'check_arguments',
           'command', 'lockstep_readers', 'main']

#: Foxglove channels the live view derives (not ROS topics).
LIVE_WZ = '/rail/live/wz'
LIVE_HEALTH = '/rail/live/health'
#: The ROS signal topics forwarded, each to the Foxglove channel of the same name.
SIGNAL_TOPICS = (tp.MEASUREMENTS, tp.ACTUATOR_FORCES_STAMPED, tp.PLANT_FORCES)
#: Every channel the live view advertises.
CHANNELS = SIGNAL_TOPICS + (LIVE_WZ, LIVE_HEALTH)
DEFAULT_PORT = 8765
#: reader history of a data topic: 1 s at 1 kHz of slack for a callback running late
DEPTH = 1000
#: how often the signal subscriptions are read (they hold DEPTH samples meanwhile)
TAKE_PERIOD_S = 0.02
#: the shortest window a rolling Wz is given for: one period of the 0.4 Hz band limit
MIN_WZ_S = 2.5
#: the JSON schema name of each channel
SCHEMA_NAMES = {tp.MEASUREMENTS: 'rail.Measurements',
                tp.ACTUATOR_FORCES_STAMPED: 'rail.CommandedForces',
                tp.PLANT_FORCES: 'rail.AppliedForces', LIVE_WZ: 'rail.RollingWz',
                LIVE_HEALTH: 'rail.LoopHealth'}
LEVEL_NAMES = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
#: /diagnostics status name suffix -> role in the health channel
ROLES = {': plant': 'simulator', ': loop': 'controller'}
_NS = 1_000_000_000


def live_qos(topic: str) -> QoSProfile:
    """The live view's reader QoS of ``topic``: best effort, keep last :data:`DEPTH`,
    volatile for the data topics in either clock mode (module docstring);
    ``/diagnostics`` keeps :func:`~rail_msgs_py.qos.qos_for`'s profile."""
    if topic == tp.DIAGNOSTICS:
        return qos_for(topic)
    qos_for(topic)                      # a rail topic, or ValueError
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEPTH,
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def _stamp(t_ns: int) -> dict:
    return {'sec': t_ns // _NS, 'nsec': t_ns % _NS}


def _stamp_schema() -> dict:
    return {'type': 'object', 'properties': {'sec': {'type': 'integer'},
                                             'nsec': {'type': 'integer'}}}


def signal_schema(names: Sequence[str], description: str) -> dict:
    """JSON schema of a forwarded signal message: stamp, t_s and one number per name."""
    props = {'stamp': _stamp_schema(), 't_s': {'type': 'number'}}
    props.update({n: {'type': 'number', 'description': ch.unit_of(n)} for n in names})
    return {'type': 'object', 'description': description, 'properties': props}


def wz_schema() -> dict:
    props = {'stamp': _stamp_schema(), 't_s': {'type': 'number'},
             'window_s': {'type': 'number'}, 'samples': {'type': 'integer'},
             'held': {'type': 'integer'}, 'first_stamp_ns': {'type': 'integer'},
             'last_stamp_ns': {'type': 'integer'}}
    props.update({p: {'type': 'number', 'description': f'Wz of acc_{p} (thesis eq. 2.1)'}
                  for p in ch.POSITIONS})
    return {'type': 'object', 'description': 'rolling ride index Wz per position',
            'properties': props}


def health_schema() -> dict:
    entry = {'type': 'object', 'properties': {
        'level': {'type': 'integer'}, 'level_name': {'type': 'string'},
        'message': {'type': 'string'}, 'name': {'type': 'string'},
        'values': {'type': 'object'}}}
    return {'type': 'object', 'description': 'latest /diagnostics status of each node',
            'properties': {'stamp': _stamp_schema(), 't_s': {'type': 'number'},
                           'simulator': entry, 'controller': entry}}


class RollingWz:
    """Wz (thesis eq. 2.1) of each of ``n`` channels over the last ``window_s`` of a
    sampled stream, from a ring buffer of the samples by their index on the run's grid.

    :meth:`push` takes sample ``k`` (its index, stamp / dt): a later one than the last
    holds the last values over the samples lost in between (counted as held), an earlier
    or repeated one is ignored, one more than a second before the last starts afresh (a
    new run). :meth:`wz` runs :func:`rail_core.comfort.ride_index_wz`
    (comfort filter H_C,z, ends mirrored) over the buffer in time order: the Wz offline
    analysis gives the same samples.
    """

    def __init__(self, fs: float, window_s: float, n: int = len(ch.ACC_CHANNELS)):
        check_sample_rate('thesis-z', fs)
        if not (math.isfinite(window_s) and window_s >= MIN_WZ_S):
            raise ValueError(f'window_s must be at least {MIN_WZ_S} s, got {window_s!r}')
        self.fs = float(fs)
        self.size = int(round(window_s * fs))
        self.buf = np.zeros((self.size, n))
        self.held = np.zeros(self.size, dtype=bool)
        self.count = 0              # samples in the buffer
        self.last_k: Optional[int] = None
        self.ignored = 0

    def push(self, k: int, values) -> None:
        last = self.last_k
        if last is not None and k < last - self.fs:
            self.reset()                # more than a second back: another run
            last = None
        if last is not None and k <= last:
            self.ignored += 1
            return
        if last is not None and k > last + 1:
            gap = min(k - last - 1, self.size)
            rows = np.arange(k - gap, k) % self.size
            self.buf[rows] = self.buf[last % self.size]
            self.held[rows] = True
            self.count = min(self.count + gap, self.size)
        i = k % self.size
        self.buf[i] = values
        self.held[i] = False
        self.count = min(self.count + 1, self.size)
        self.last_k = k

    def reset(self) -> None:
        self.count = 0
        self.last_k = None
        self.held[:] = False

    def ordered(self) -> np.ndarray:
        """The buffered samples, oldest first (``count`` rows)."""
        end = self.last_k + 1
        return self.buf[np.arange(end - self.count, end) % self.size]

    def wz(self) -> Optional[dict]:
        """``{'wz': [n values], 'first_k', 'last_k', 'samples', 'held'}``, or None before
        :data:`MIN_WZ_S` of samples are in."""
        if self.last_k is None or self.count < MIN_WZ_S * self.fs:
            return None
        x = self.ordered()
        end = self.last_k + 1
        held = int(self.held[np.arange(end - self.count, end) % self.size].sum())
        return {'wz': [ride_index_wz(x[:, j], self.fs) for j in range(x.shape[1])],
                'first_k': end - self.count, 'last_k': self.last_k,
                'samples': self.count, 'held': held}


def _number(text: str):
    try:
        v = float(text)
    except ValueError:
        return text
    return v if math.isfinite(v) else None       # JSON has no NaN: null


def health_entry(status) -> dict:
    """One ``diagnostic_msgs/DiagnosticStatus`` as a JSON object: level (int), its name,
    message, status name and the values (a number where the text is one)."""
    level = status.level[0] if isinstance(status.level, (bytes, bytearray)) else \
        int(status.level)
    return {'level': int(level), 'level_name': LEVEL_NAMES.get(int(level), str(level)),
            'message': status.message, 'name': status.name,
            'values': {kv.key: _number(kv.value) for kv in status.values}}


def role_of(status) -> Optional[str]:
    """'simulator' / 'controller' for the rail nodes' statuses, else None."""
    for suffix, role in ROLES.items():
        if status.name.endswith(suffix):
            return role
    return None


class LiveNode:
    """The live view's rclpy node and Foxglove channels (module docstring)."""

    def __init__(self, context, rate_hz: float = 1000.0, window_s: float = 10.0,
                 wz_hz: float = 1.0, forward_every: int = 4):
        if not (math.isfinite(wz_hz) and wz_hz > 0):
            raise ValueError(f'wz_hz must be positive, got {wz_hz!r}')
        if forward_every < 1:
            raise ValueError(f'forward_every must be >= 1, got {forward_every!r}')
        self.rate_hz = float(rate_hz)
        self.wz_rolling = RollingWz(rate_hz, window_s)
        self.forward_every = int(forward_every)
        self.node = rclpy.create_node(NODE_NAME[1:], context=context)
        self.channels = self._make_channels()
        self.health: Dict[str, dict] = {}
        self.last_ns = 0
        self._wz_k: Optional[int] = None     # the last sample of the last Wz computed
        self.counts = {t: 0 for t in SIGNAL_TOPICS}
        self.rejected = 0
        acc = [ch.MEASUREMENT_CHANNELS.index(n) for n in ch.ACC_CHANNELS]
        self._acc = np.asarray(acc)
        self._readers = []
        for topic in SIGNAL_TOPICS:
            read = self._signal_reader(topic, tp.topic_spec(topic))   # every one a JointState
            sub = self.node.create_subscription(JointState, topic, read, live_qos(topic),
                                                raw=True)
            self._readers.append((detach_from_executors(self.node, sub), read))
        self.node.create_timer(TAKE_PERIOD_S, self._take)
        self.node.create_subscription(DiagnosticArray, tp.DIAGNOSTICS, self._on_diagnostics,
                                      live_qos(tp.DIAGNOSTICS))
        self.node.create_timer(1.0 / wz_hz, self._publish_wz)

    def _make_channels(self) -> Dict[str, foxglove.Channel]:
        descr = {tp.MEASUREMENTS: 'measured y1..y8 (4 acc m/s^2, 4 defl m)',
                 tp.ACTUATOR_FORCES_STAMPED: 'commanded actuator forces (N)',
                 tp.PLANT_FORCES: 'forces the actuator model applies (N)'}
        schemas = {t: signal_schema(tp.topic_spec(t).channels, descr[t]) for t in SIGNAL_TOPICS}
        schemas.update({LIVE_WZ: wz_schema(), LIVE_HEALTH: health_schema()})
        return {t: foxglove.Channel(t, message_encoding='json', schema=foxglove.Schema(
            name=SCHEMA_NAMES[t], encoding='jsonschema', data=json.dumps(s).encode()))
            for t, s in schemas.items()}

    def _take(self) -> None:
        """Read everything the signal subscriptions hold (module docstring)."""
        for sub, read in self._readers:
            handle, msg_type = sub.handle, sub.msg_type
            with handle:
                while (got := handle.take_message(msg_type, True)) is not None:
                    read(got[0])

    def _signal_reader(self, topic: str, spec):
        parse = JointStateParser()
        names = spec.channels
        channel = self.channels[topic]
        is_y = topic == tp.MEASUREMENTS
        dt_s = 1.0 / self.rate_hz

        def read(data: bytes) -> None:
            try:
                v = parse(data)
            except MessageError:
                self.rejected += 1
                return
            values = getattr(v, spec.field)
            if v.name != names or len(values) != len(names) or \
                    not np.isfinite(values).all():
                self.rejected += 1
                return
            self.counts[topic] += 1
            k = int(round(v.stamp_ns * 1e-9 / dt_s))
            if is_y:
                self.wz_rolling.push(k, values[self._acc])
                if v.stamp_ns > self.last_ns:
                    self.last_ns = v.stamp_ns
            if k % self.forward_every or not channel.has_sinks():
                return
            msg = {'stamp': _stamp(v.stamp_ns), 't_s': v.stamp_ns * 1e-9}
            msg.update(zip(names, values.tolist()))
            channel.log(msg, log_time=v.stamp_ns)
        return read

    def _on_diagnostics(self, arr: DiagnosticArray) -> None:
        changed = False
        for st in arr.status:
            role = role_of(st)
            if role is not None:
                self.health[role] = health_entry(st)
                changed = True
        if changed and self.channels[LIVE_HEALTH].has_sinks():
            msg = {'stamp': _stamp(self.last_ns), 't_s': self.last_ns * 1e-9, **self.health}
            self.channels[LIVE_HEALTH].log(msg, log_time=self.last_ns)

    def _publish_wz(self) -> None:
        # nobody watching, or no new sample since the last: the filter runs are spared
        if not self.channels[LIVE_WZ].has_sinks() or self.wz_rolling.last_k == self._wz_k:
            return
        self._wz_k = self.wz_rolling.last_k
        r = self.wz_rolling.wz()
        if r is None or not all(math.isfinite(w) for w in r['wz']):
            return
        dt_ns = _NS / self.rate_hz
        last_ns = int(round(r['last_k'] * dt_ns))
        msg = {'stamp': _stamp(last_ns), 't_s': last_ns * 1e-9,
               'window_s': r['samples'] / self.rate_hz, 'samples': r['samples'],
               'held': r['held'], 'first_stamp_ns': int(round(r['first_k'] * dt_ns)),
               'last_stamp_ns': last_ns}
        msg.update(zip(ch.POSITIONS, r['wz']))
        self.channels[LIVE_WZ].log(msg, log_time=last_ns)

    def broadcast_time(self, server, period_s: float = 0.1) -> None:
        """Tell the clients the run's time (the newest measurement stamp) every
        ``period_s``: the server's Time capability, so the app's clock is the simulation's,
        the clock every message's log time is on."""
        sent = [-1]

        def tick() -> None:
            if self.last_ns != sent[0]:
                server.broadcast_time(self.last_ns)
                sent[0] = self.last_ns
        self.node.create_timer(period_s, tick)

    def destroy(self) -> None:
        for c in self.channels.values():
            c.close()
        for sub, _ in self._readers:
            sub.destroy()
        self._readers = []
        self.node.destroy_node()


# ---------------------------------------------------------------------------- layout
# foxglove.layouts is imported where a layout is made: its import is a sizeable part of
# the launcher's (which imports this module for its options) and a run needs none


def _plot(title: str, topic: str, fields: Sequence[str], labels: Sequence[str] = ()):
    import foxglove.layouts as fl
    labels = list(labels) or list(fields)
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f'{topic}.{f}', label=lbl, enabled=True,
                             timestamp_method='receiveTime')
               for f, lbl in zip(fields, labels)],
        show_legend=True, legend_display='top', following_view_width=10.0))


def _indicator(title: str, path: str):
    import foxglove.layouts as fl
    rules = [fl.IndicatorRule(operator='=', raw_value=str(lvl), color=color, label=name)
             for lvl, name, color in ((0, 'OK', '#2e7d32'), (1, 'WARN', '#f9a825'),
                                      (2, 'ERROR', '#c62828'))]
    return fl.IndicatorPanel(title=title, config=fl.IndicatorConfig(
        path=path, style='background', rules=rules, fallback_color='#757575',
        fallback_label='no status'))


def _split(direction: str, *contents, proportions: Sequence[float] = ()):
    import foxglove.layouts as fl
    props = list(proportions) or [1.0] * len(contents)
    return fl.SplitContainer(direction=direction, items=[
        fl.SplitItem(proportion=p, content=c) for p, c in zip(props, contents)])


def layout():
    """The Foxglove layout (``foxglove.layouts.Layout``) of a live view: accelerations,
    deflections, commanded and applied forces, the rolling Wz, loop health (indicators,
    latency, a table)."""
    import foxglove.layouts as fl
    y, f_cmd, f_app = SIGNAL_TOPICS
    signals = _split(
        'column',
        _plot('car-body accelerations (m/s^2)', y, ch.ACC_CHANNELS),
        _plot('suspension deflections (m)', y, ch.DEFL_CHANNELS),
        _plot('commanded forces (N)', f_cmd, ch.ACTUATOR_CHANNELS),
        _plot('applied forces (N)', f_app, ch.ACTUATOR_CHANNELS))
    health = _split(
        'column',
        _split('row', _indicator('simulator', f'{LIVE_HEALTH}.simulator.level'),
               _indicator('controller', f'{LIVE_HEALTH}.controller.level')),
        _plot(f'rolling Wz (eq. 2.1, last window)', LIVE_WZ, ch.POSITIONS),
        _plot('measurement -> command latency (us)', f'{LIVE_HEALTH}.simulator.values',
              ('latency_p50_us', 'latency_p99_us'), ('p50', 'p99')),
        _plot('passive / late steps', f'{LIVE_HEALTH}.simulator.values',
              ('passive_steps', 'late_steps')),
        fl.TablePanel(title='loop health', config=fl.TableConfig(topic_path=LIVE_HEALTH)),
        proportions=(0.5, 1, 1, 1, 1.5))
    return fl.Layout(content=_split('row', signals, health, proportions=(3, 2)))


def layout_json() -> str:
    """:func:`layout` as the JSON text of ``ros2_ws/foxglove_layout.json``."""
    return json.dumps(json.loads(layout().to_json()), indent=1) + '\n'


# ---------------------------------------------------------------------------- launcher
def add_arguments(ap: argparse.ArgumentParser) -> None:
    """The launcher's options of the live view: ``--live``, ``--live-port``."""
    ap.add_argument('--live', action='store_true',
                    help='serve the run live to Foxglove over its WebSocket protocol '
                    '(rail_bringup.live, on 127.0.0.1; the address is printed; layout: '
                    'ros2_ws/foxglove_layout.json)')
    ap.add_argument('--live-port', type=int, default=DEFAULT_PORT, metavar='PORT',
                    help=f'with --live: the port (default {DEFAULT_PORT}; 0 = a free one)')


def check_arguments(ap: argparse.ArgumentParser, args) -> None:
    """``ap.error`` (one line, exit 2) for a live view that cannot run as asked."""
    if not args.live:
        return
    try:
        check_port('127.0.0.1', args.live_port)
    except ValueError as exc:
        ap.error(f'--live-port: {exc}')


def command(args, rate_hz: float) -> Optional[list]:
    """The live view's command line for the launcher (None without ``--live``)."""
    if not getattr(args, 'live', False):
        return None
    return [sys.executable, '-m', 'rail_bringup.live', '--port', str(args.live_port),
            '--rate-hz', repr(float(rate_hz))]


#: The live view's node (fully qualified).
NODE_NAME = '/rail_live_view'


def lockstep_readers(args) -> list:
    """The measurement readers the live view adds (the lock-step simulator waits for its
    ``lockstep_readers`` before the first sample)."""
    return [NODE_NAME] if getattr(args, 'live', False) else []


# ---------------------------------------------------------------------------- main
def check_port(host: str, port: int) -> None:
    """ValueError with the reason when a server cannot listen on ``host:port`` (0: any
    free port)."""
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ValueError(f'port must be 0..65535, got {port!r}')
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host, port))
    except OSError as exc:
        raise ValueError(f'cannot listen on {host}:{port}: {exc.strerror or exc}') from None


def _parse_args(argv):
    ap = argparse.ArgumentParser(prog='rail_bringup.live', description=__doc__.split('\n')[0])
    ap.add_argument('--host', default='127.0.0.1', help='address to listen on (default '
                    'loopback 127.0.0.1)')
    ap.add_argument('--port', type=int, default=DEFAULT_PORT,
                    help=f'port (default {DEFAULT_PORT}; 0 = a free one, printed)')
    ap.add_argument('--rate-hz', type=float, default=1000.0,
                    help="the simulator's rate_hz (the stamps' grid), default 1000")
    ap.add_argument('--window-s', type=float, default=10.0,
                    help=f'rolling Wz window, simulated s (>= {MIN_WZ_S}, default 10)')
    ap.add_argument('--wz-hz', type=float, default=1.0, help='rolling Wz updates per s')
    ap.add_argument('--forward-hz', type=float, default=250.0,
                    help='signal samples forwarded per simulated s (default 250; 0 = every '
                    'sample)')
    ap.add_argument('--nice', type=int, default=10, help='niceness of the process '
                    '(default 10: below the loop)')
    ap.add_argument('--netns', metavar='NAME',
                    help='listen in the namespace the process starts in, then read the '
                    "run's DDS traffic in the network namespace NAME (a --netns run's plant "
                    'side; needs root)')
    ap.add_argument('--write-layout', metavar='PATH',
                    help='write the Foxglove layout (JSON) to PATH and exit')
    args = ap.parse_args(argv)
    try:
        if not (math.isfinite(args.rate_hz) and args.rate_hz > 0):
            raise ValueError(f'--rate-hz must be positive, got {args.rate_hz!r}')
        if not (math.isfinite(args.forward_hz) and args.forward_hz >= 0):
            raise ValueError(f'--forward-hz must be >= 0, got {args.forward_hz!r}')
        if args.write_layout is None:
            RollingWz(args.rate_hz, args.window_s)
            if not (math.isfinite(args.wz_hz) and args.wz_hz > 0):
                raise ValueError(f'--wz-hz must be positive, got {args.wz_hz!r}')
            check_port(args.host, args.port)
    except ValueError as exc:
        ap.error(str(exc))
    return args


def main(argv=None) -> int:
    stops = StopRequests.install(raise_on=2)
    args = _parse_args(argv)
    if args.write_layout:
        Path(args.write_layout).write_text(layout_json())
        return 0
    every = 1 if args.forward_hz == 0 else max(1, int(round(args.rate_hz / args.forward_hz)))
    foxglove.set_log_level('WARNING')
    context = rclpy.Context()
    server = live = None
    try:
        server = foxglove.start_server(name='rail live view', host=args.host, port=args.port,
                                       capabilities=[foxglove.Capability.Time])
        if args.netns:
            # the server's socket and threads stay in this namespace; rclpy's context and
            # DDS participant, made below, and their threads are the plant side's
            enter_namespace(args.netns)
        rclpy.init(args=[], context=context,
                   signal_handler_options=SignalHandlerOptions.NO)
        live = LiveNode(context, args.rate_hz, args.window_s, args.wz_hz, every)
        live.broadcast_time(server)
        set_niceness(args.nice, live.node.get_logger())
        print(f'[live] Foxglove WebSocket: ws://{args.host}:{server.port}', flush=True)
        executor = make_executor(context=context)
        executor.add_node(live.node)
        freeze_heap()
        spin_until(executor, lambda: bool(stops), context=context, freeze=False)
    except KeyboardInterrupt:
        pass
    except NetnsError as exc:
        print(f'rail_bringup.live: error: {exc}', file=sys.stderr, flush=True)
        return 2
    finally:
        stops.ignore_further()
        if live is not None:
            print(f'[live] received ' + ', '.join(f'{t} {n}' for t, n in live.counts.items())
                  + f'; rejected {live.rejected}', flush=True)
            live.destroy()
        if server is not None:
            server.stop()
        rclpy.try_shutdown(context=context)
    return 0


if __name__ == '__main__':
    sys.exit(main())
