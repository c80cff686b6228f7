"""Events executor against the classic SingleThreadedExecutor, both driven by spin_once().

Three measurements per executor, in the same run (ratios events / single are what to read):

- a 1 kHz timer with an empty callback for ``--seconds`` s in one process: CPU share of a
  core and the period p99;
- a two-process ping-pong of a Float64MultiArray(8) over real DDS on loopback:
  round trips per second over ``--round-trips``;
- the same round trip paced by a 1 kHz timer for ``--seconds`` s, as the online loop runs
  it (the simulator's timer publishes a sample, the controller answers at once, the
  simulator takes the answer), with pre-serialized bytes and raw subscriptions as our
  nodes use: the round-trip time p50 / p99, i.e. the floor under the loop's
  measurement -> command latency that no controller code can go below on this host.

    .venv/bin/python benchmarks/bench_executor.py [--seconds 5] [--round-trips 5000]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

CHILD = r'''
import json, sys, time, numpy as np, rclpy
from std_msgs.msg import Float64MultiArray
from rail_msgs_py.executor import make_executor, set_cpu_affinity, set_realtime_priority
role, kind, arg = sys.argv[1], sys.argv[2], float(sys.argv[3])
rt_priority = int(sys.argv[4]) if len(sys.argv) > 4 else 0     # SCHED_FIFO (0: off)
cpus = sys.argv[5] if len(sys.argv) > 5 else ''                  # pinned to ('' = not)
rclpy.init()
node = rclpy.create_node(f'bench_{role}')
ex = make_executor(kind)
set_realtime_priority(rt_priority, node.get_logger())
set_cpu_affinity(cpus, node.get_logger())
out = {}
if role == 'timer':
    ticks = []
    node.create_timer(0.001, lambda: ticks.append(time.monotonic()))
    ex.add_node(node)
    t_end = time.monotonic() + arg
    c0 = time.process_time()
    while time.monotonic() < t_end:
        ex.spin_once(timeout_sec=0.05)
    p = np.diff(ticks[min(200, len(ticks) // 5):]) * 1e6   # warm-up dropped
    out = {'cpu_share': (time.process_time() - c0) / arg, 'ticks': len(ticks),
           'period_p99_us': float(np.percentile(p, 99)) if p.size else None}
elif role in ('pong', 'pong_raw'):
    raw = role == 'pong_raw'
    pub = node.create_publisher(Float64MultiArray, '/bench_pong', 10)
    node.create_subscription(Float64MultiArray, '/bench_ping', lambda m: pub.publish(m), 10,
                             raw=raw)
    ex.add_node(node)
    t_end = time.monotonic() + arg
    while time.monotonic() < t_end:
        ex.spin_once(timeout_sec=0.05)
elif role == 'ping_paced':
    from rclpy.serialization import serialize_message
    pub = node.create_publisher(Float64MultiArray, '/bench_ping', 10)
    data = serialize_message(Float64MultiArray(data=[0.0] * 8))
    st = {'sent': None, 'rtt': [], 'skipped': 0, 'on': False}
    def tick():
        if not st['on']:
            return
        if st['sent'] is not None:       # the last answer not back: a lost period
            st['skipped'] += 1
            return
        st['sent'] = time.perf_counter()
        pub.publish(data)
    def back(m):
        if st['sent'] is not None:
            st['rtt'].append(time.perf_counter() - st['sent'])
            st['sent'] = None
    node.create_subscription(Float64MultiArray, '/bench_pong', back, 10, raw=True)
    node.create_timer(0.001, tick)
    ex.add_node(node)
    t_wait = time.monotonic() + 30
    while time.monotonic() < t_wait and not (node.count_subscribers('/bench_ping')
                                             and node.count_publishers('/bench_pong')):
        ex.spin_once(timeout_sec=0.01)
    st['on'] = True
    t_end = time.monotonic() + arg
    while time.monotonic() < t_end:
        ex.spin_once(timeout_sec=0.05)
    r = np.asarray(st['rtt'][min(200, len(st['rtt']) // 5):]) * 1e6   # warm-up dropped
    out = {'paced_rtt_p50_us': float(np.percentile(r, 50)) if r.size else None,
           'paced_rtt_p99_us': float(np.percentile(r, 99)) if r.size else None,
           'paced_rtt_max_us': float(r.max()) if r.size else None,
           'paced_round_trips': int(r.size), 'paced_late_periods': st['skipped']}
else:
    n_target = int(arg)
    pub = node.create_publisher(Float64MultiArray, '/bench_ping', 10)
    msg = Float64MultiArray(data=[0.0] * 8)
    st = {'n': 0, 't0': None, 't1': None}
    def cb(m):
        st['n'] += 1
        if st['n'] == 1:
            st['t0'] = time.perf_counter()
        if st['n'] > n_target:
            st['t1'] = time.perf_counter()
            return
        pub.publish(msg)
    node.create_subscription(Float64MultiArray, '/bench_pong', cb, 10)
    ex.add_node(node)
    t_end = time.monotonic() + 60
    while st['t1'] is None and time.monotonic() < t_end:
        if st['n'] == 0 and node.count_subscribers('/bench_ping') and \
                node.count_publishers('/bench_pong'):
            pub.publish(msg)
        ex.spin_once(timeout_sec=0.01 if st['n'] == 0 else 0.5)
    out = {'round_trips_per_s': n_target / (st['t1'] - st['t0']) if st['t1'] else None}
print(json.dumps(out), flush=True)
node.destroy_node(); rclpy.try_shutdown()
'''


def run_child(role, kind, arg, env, timeout, rt_priority=0, cpus=''):
    """Run :data:`CHILD` in ``role`` to its end and return what it measured (a dict);
    ``rt_priority`` (SCHED_FIFO, 0 = off) and ``cpus`` (pinned to, '' = not) as the
    loop's nodes take them (``bench_realtime.py`` runs its latency floor through here)."""
    p = subprocess.run([sys.executable, '-c', CHILD, role, kind, str(arg), str(rt_priority),
                        cpus], env=env, capture_output=True, text=True, timeout=timeout)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith('{')]
    if p.returncode != 0 or not lines:
        raise RuntimeError(f'{role}/{kind} failed: {p.stderr[-500:]}')
    return json.loads(lines[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--seconds', type=float, default=5.0)
    ap.add_argument('--round-trips', type=int, default=5000)
    args = ap.parse_args(argv)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=os.environ.get('ROS_DOMAIN_ID', str(120 + os.getpid() % 50)))
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    res = {}
    for kind in ('single', 'events'):
        t = run_child('timer', kind, args.seconds, env, args.seconds + 60)
        pong = subprocess.Popen([sys.executable, '-c', CHILD, 'pong', kind, '90'], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            pp = run_child('ping', kind, args.round_trips, env, 120)
        finally:
            pong.kill()
            pong.wait()
        pong = subprocess.Popen([sys.executable, '-c', CHILD, 'pong_raw', kind,
                                 str(args.seconds + 60)], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            paced = run_child('ping_paced', kind, args.seconds, env, args.seconds + 90)
        finally:
            pong.kill()
            pong.wait()
        res[kind] = {**t, **pp, **paced}
    s, e = res['single'], res['events']
    print(f"{'':34s}{'single':>12s}{'events':>12s}{'events/single':>15s}")
    for key, lbl, fmt in (('cpu_share', '1 kHz empty timer: CPU share', '{:12.3f}'),
                          ('period_p99_us', '1 kHz empty timer: period p99 us', '{:12.0f}'),
                          ('round_trips_per_s', 'ping-pong round trips / s', '{:12.0f}'),
                          ('paced_rtt_p50_us', '1 kHz paced round trip p50 us', '{:12.0f}'),
                          ('paced_rtt_p99_us', '1 kHz paced round trip p99 us', '{:12.0f}'),
                          ('paced_rtt_max_us', '1 kHz paced round trip max us', '{:12.0f}'),
                          ('paced_late_periods', '  periods still waiting (lost)', '{:12.0f}')):
        a, b = s.get(key), e.get(key)
        ratio = f'{b / a:15.2f}' if a and b else f"{'-':>15s}"
        print(f'{lbl:34s}' + fmt.format(a or float('nan')) + fmt.format(b or float('nan'))
              + ratio)
    return 0


if __name__ == '__main__':
    sys.exit(main())
