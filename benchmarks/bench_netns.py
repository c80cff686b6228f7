"""Round-trip latency across the veth of ``--netns`` against loopback (real rclpy/DDS).

The online loop's round trip (``bench_executor.py``'s paced ping-pong: a 1 kHz timer
publishes a Float64MultiArray(8), the other process answers at once, raw subscriptions)
between two processes, in three set-ups measured alternately in the same run:

- ``loopback``: both in the host's namespace as the launcher runs them by default
  (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``: Fast DDS's shared memory between them);
- ``loopback UDP``: both in one fresh namespace with the ``--netns`` profile made for
  127.0.0.1 (UDPv4 only): what leaving shared memory costs by itself;
- ``veth``: one in the plant namespace, one in the controller namespace, over the veth
  pair (:mod:`rail_bringup.netns`), as ``launch.sh --netns`` runs simulator and controller.

Reported per set-up: round-trip p50 / p99 / max (us) and the periods a late answer made
the timer skip; then ``RATIO veth / loopback`` of the p50s and p99s. Needs root and ``ip``
for the two namespace set-ups (without them only ``loopback`` is measured and the ratio
reads ``n/a``).

    .venv/bin/python benchmarks/bench_netns.py [--seconds 5] [--rounds 2]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from bench_executor import CHILD, run_child

from rail_bringup import netns


def _pair(ping_prefix, pong_prefix, ping_env, pong_env, seconds: float) -> dict:
    pong = subprocess.Popen([*pong_prefix, sys.executable, '-c', CHILD, 'pong', 'events',
                             str(seconds + 60)], env=pong_env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        if ping_prefix:
            return _run_prefixed(ping_prefix, ping_env, seconds)
        return run_child('ping_paced', 'events', seconds, ping_env, seconds + 120)
    finally:
        pong.terminate()
        pong.wait()


def _run_prefixed(prefix, env, seconds: float) -> dict:
    import json
    p = subprocess.run([*prefix, sys.executable, '-c', CHILD, 'ping_paced', 'events',
                        str(seconds)], env=env, capture_output=True, text=True,
                       timeout=seconds + 120)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith('{')]
    if p.returncode or not lines:
        raise RuntimeError(f'ping failed: {p.stderr[-500:]}')
    return json.loads(lines[-1])


def _udp_loopback(link: netns.Link, env: dict, directory: Path) -> dict:
    """``env`` with the --netns profile made for 127.0.0.1 (UDPv4 only)."""
    path = directory / 'fastdds_loopback.xml'
    path.write_text(netns.profile_xml('127.0.0.1', ['127.0.0.1']))
    out = link.env('plant', env, directory)
    out['FASTRTPS_DEFAULT_PROFILES_FILE'] = out['FASTDDS_DEFAULT_PROFILES_FILE'] = str(path)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--seconds', type=float, default=5.0, help='per set-up and round')
    ap.add_argument('--rounds', type=int, default=2)
    args = ap.parse_args(argv)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=os.environ.get('ROS_DOMAIN_ID', str(100 + os.getpid() % 100)))
    why = netns.unavailable_reason()
    link = None if why else netns.Link(f'{os.getpid()}x1')
    results: dict[str, list[dict]] = {}
    with tempfile.TemporaryDirectory(prefix='bench_netns_') as tmp:
        try:
            if link:
                link.create()
                udp = _udp_loopback(link, env, Path(tmp))
                pe, ce = link.env('plant', env, Path(tmp)), link.env('controller', env, Path(tmp))
                plant, ctl = link.command('plant', []), link.command('controller', [])
            for _ in range(args.rounds):
                results.setdefault('loopback', []).append(
                    _pair([], [], env, env, args.seconds))
                if link:
                    results.setdefault('loopback UDP', []).append(
                        _pair(plant, plant, udp, udp, args.seconds))
                    results.setdefault('veth', []).append(
                        _pair(plant, ctl, pe, ce, args.seconds))
        finally:
            if link:
                link.remove()
    print(f'{"set-up":14s} {"p50 us":>9s} {"p99 us":>9s} {"max us":>9s} {"late":>6s} '
          f'{"trips":>7s}')
    best = {}
    for name, rs in results.items():
        r = min(rs, key=lambda r: r['paced_rtt_p50_us'] or float('inf'))
        best[name] = r
        print(f'{name:14s} {r["paced_rtt_p50_us"]:9.1f} {r["paced_rtt_p99_us"]:9.1f} '
              f'{r["paced_rtt_max_us"]:9.1f} {r["paced_late_periods"]:6d} '
              f'{r["paced_round_trips"]:7d}')
    if 'veth' in best:
        v, lo = best['veth'], best['loopback']
        print(f'RATIO veth / loopback: p50 {v["paced_rtt_p50_us"] / lo["paced_rtt_p50_us"]:.2f}x '
              f'p99 {v["paced_rtt_p99_us"] / lo["paced_rtt_p99_us"]:.2f}x (the round of '
              f'lower p50 of {args.rounds} per set-up; loopback UDP / loopback: p50 '
              f'{best["loopback UDP"]["paced_rtt_p50_us"] / lo["paced_rtt_p50_us"]:.2f}x)')
    else:
        print(f'RATIO veth / loopback: n/a ({why})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
