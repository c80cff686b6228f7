"""Does the live view disturb the loop? Realtime runs with and without it, one process.

Each round runs the realtime loop (simulator + controller at ``--rate``, a static gain
controller unless ``--controller``) twice for ``--duration`` s: once alone, once with the
live view (``python -m rail_bringup.live``) serving the run and a Foxglove WebSocket client
(``rail_bringup.live_client``) subscribed to every channel and draining it, as the
Foxglove app would. The order alternates between rounds (alone first, then live first...)
so a drift of the shared host's load falls on both. Reported, over all rounds: the
measurement-to-command latency (the simulator's timing log: publish of sample k -> the
command answering k back at the simulator) p50/p99 of both and their ratio, the
simulator's real-time factor and late steps, the live view's CPU share and the messages
the client received per channel.

With the live view the simulator also publishes ``/rail/plant_forces`` (it skips a topic
nobody subscribes to, and the live view shows the applied forces); a recorded run
publishes it anyway.

    .venv/bin/python benchmarks/bench_live.py [--duration 30] [--rounds 2]
"""
from __future__ import annotations

import argparse
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from bench_realtime import _controller_file, _cpu_s, _env, _pct, _require_logs, _stop

from rail_bringup.dds_profile import local_udp_env
from rail_bringup.live import CHANNELS
from rail_bringup.live_client import FoxgloveClient

PY = sys.executable


class Drain(threading.Thread):
    """A WebSocket client subscribed to every channel, counting what it receives."""

    def __init__(self, port: int):
        super().__init__(daemon=True)
        self.client = FoxgloveClient('127.0.0.1', port, timeout_s=0.5)
        self.counts: dict = {}
        self.topics: dict = {}
        self.halt = threading.Event()

    def run(self) -> None:
        c = self.client
        try:
            while not self.halt.is_set():
                try:
                    kind, msg = c.recv()
                except socket.timeout:
                    continue
                if kind == 'json' and msg.get('op') == 'advertise':
                    for sub, cid in c.subscribe(x['id'] for x in msg['channels']).items():
                        self.topics[sub] = c.channels[cid]['topic']
                elif kind == 'message':
                    topic = self.topics.get(msg[0])
                    self.counts[topic] = self.counts.get(topic, 0) + 1
        except (ConnectionError, OSError):
            pass

    def stop(self) -> None:
        self.halt.set()
        self.join(5)
        self.client.close()


def _start_live(env, out, forward_hz: float, rate: float, tmp: Path):
    """The live view (in the launcher's environment for it), once it listens, and a
    draining client subscribed to everything."""
    p = subprocess.Popen([PY, '-m', 'rail_bringup.live', '--port', '0', '--rate-hz',
                          str(rate), '--forward-hz', str(forward_hz)],
                         env=local_udp_env(env, tmp),
                         stdout=subprocess.PIPE, stderr=out, text=True)
    port = None
    t_end = time.monotonic() + 120
    while port is None and time.monotonic() < t_end:
        line = p.stdout.readline()
        if not line:
            break
        m = re.search(r'ws://127\.0\.0\.1:(\d+)', line)
        port = int(m.group(1)) if m else None
    if port is None:
        _stop(p)
        raise RuntimeError('the live view did not start (no address printed)')
    threading.Thread(target=lambda: [out.write(ln) for ln in p.stdout], daemon=True).start()
    drain = Drain(port)
    drain.start()
    t_end = time.monotonic() + 30
    while len(drain.topics) < len(CHANNELS) and time.monotonic() < t_end:
        time.sleep(0.05)
    return p, drain


def run_phase(tmp: Path, duration: float, ctl: str, rate: float, with_live: bool,
              forward_hz: float, tag: str) -> dict:
    env = _env()
    log = tmp / f'sim_{tag}.npz'
    out = open(tmp / f'phase_{tag}.log', 'w')
    live = drain = None
    if with_live:
        live, drain = _start_live(env, out, forward_hz, rate, tmp)
    ps = [subprocess.Popen([PY, '-m', 'rail_controller_node.controller_node', '--ros-args',
                            '-p', f'controller_file:={ctl}', '-p', 'mode:=realtime'],
                           env=env, stdout=out, stderr=subprocess.STDOUT),
          subprocess.Popen([PY, '-m', 'rail_sim_node.sim_node', '--ros-args',
                            '-p', 'mode:=realtime', '-p', f'rate_hz:={float(rate)}',
                            '-p', f'duration_s:={duration + 2.0}', '-p', 'run_in_s:=0.0',
                            '-p', f'timing_log:={log}'], env=env, stdout=out,
                           stderr=subprocess.STDOUT)]
    cpu0, t0 = (_cpu_s(live.pid), time.monotonic()) if live else (0.0, 0.0)
    try:
        ps[1].wait(duration * 3 + 90)
    except subprocess.TimeoutExpired:
        pass
    live_cpu = (_cpu_s(live.pid) - cpu0) / (time.monotonic() - t0) if live else None
    for p in ps:
        _stop(p)
    if live:
        drain.stop()
        _stop(live)
    out.close()
    _require_logs({'sim': log}, Path(out.name))
    d = np.load(log)
    return {'latency_s': d['latency_s'][1000:], 'late_steps': int(d['late_steps']),
            'realtime_factor': float(d['steps'] / rate / d['wall_s']),
            'live_cpu_share': live_cpu, 'client_messages': drain.counts if drain else None}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--duration', type=float, default=30.0, help='each run (s)')
    ap.add_argument('--rounds', type=int, default=2, help='pairs of runs')
    ap.add_argument('--rate', type=float, default=1000.0)
    ap.add_argument('--forward-hz', type=float, default=250.0,
                    help="the live view's --forward-hz")
    ap.add_argument('--controller', help='controller file (default: a static gain)')
    ap.add_argument('--json', action='store_true')
    args = ap.parse_args(argv)
    runs = {'without': [], 'with': []}
    with tempfile.TemporaryDirectory(prefix='rail_bench_live_') as td:
        tmp = Path(td)
        ctl = _controller_file(tmp, args.controller)
        for r in range(args.rounds):
            order = (False, True) if r % 2 == 0 else (True, False)
            for with_live in order:
                key = 'with' if with_live else 'without'
                runs[key].append(run_phase(tmp, args.duration, ctl, args.rate, with_live,
                                           args.forward_hz, f'{r}_{key}'))
    res = {}
    for key, rs in runs.items():
        lat = np.concatenate([x['latency_s'] for x in rs])
        res[key] = {'latency': _pct(lat), 'samples': int(lat.size),
                    'late_steps': sum(x['late_steps'] for x in rs),
                    'realtime_factor': float(np.mean([x['realtime_factor'] for x in rs]))}
    res['with']['live_cpu_share'] = float(np.mean([x['live_cpu_share'] for x in runs['with']]))
    res['with']['client_messages'] = runs['with'][-1]['client_messages']
    a, b = res['without']['latency'], res['with']['latency']
    res['ratio_p50'], res['ratio_p99'] = b['p50_us'] / a['p50_us'], b['p99_us'] / a['p99_us']
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    print(f'live view and the loop ({os.cpu_count()} cores, shared); rate {args.rate:g} Hz; '
          f'{args.rounds} round(s) of 2 x {args.duration:g} s realtime runs, order '
          f'alternating; live view forwarding {args.forward_hz:g} Hz, a client draining '
          'every channel')
    print(f"{'meas -> command latency':28s}{'p50 us':>10s}{'p99 us':>10s}{'max us':>10s}"
          f"{'samples':>9s}{'late':>7s}{'RTF':>7s}")
    for key, lbl in (('without', 'without the live view'), ('with', 'with the live view')):
        s = res[key]
        lt = s['latency']
        print(f"{lbl:28s}{lt['p50_us']:10.1f}{lt['p99_us']:10.1f}{lt['max_us']:10.1f}"
              f"{s['samples']:9d}{s['late_steps']:7d}{s['realtime_factor']:7.3f}")
    w = res['with']
    print(f"live view CPU {100 * w['live_cpu_share']:.1f} % of a core; client received "
          + ', '.join(f'{t} {n}' for t, n in sorted((w['client_messages'] or {}).items())))
    print(f"RATIO with / without the live view: latency p50 {res['ratio_p50']:.3f}x, "
          f"p99 {res['ratio_p99']:.3f}x")
    return 0


if __name__ == '__main__':
    sys.exit(main())
