"""The recorder's batched take against one executor callback per message.

A publisher process sends ``--topics`` JointState topics at 1 kHz each (pre-serialized,
reliable, the lock-step QoS), as the simulator and controller do while a recorder
listens. This process records them into an MCAP bag, alternating two ways for
``--rounds`` rounds of ``--seconds`` s each:

- ``callback`` (baseline, the recorder before batching): raw subscriptions in the
  events executor, each message a callback that writes it;
- ``take``: :class:`rail_recorder.recorder_node.RecorderNode` as the recorder runs it
  (subscriptions kept out of the executor, a 10 ms timer takes what has arrived).

Read: the CPU time of this whole process (every thread: DDS reception, executor, Python)
per recorded message, and the ratio take / callback, per round and the median. In
lock-step that CPU is spent in every step, on the same two cores as the loop.

    .venv/bin/python benchmarks/bench_recorder_take.py [--seconds 5] [--rounds 3] [--topics 4]
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PUBLISHER = r'''
import sys, time, numpy as np, rclpy
from sensor_msgs.msg import JointState
from rail_msgs_py.convert import JointStateWriter
from rail_msgs_py.channels import MEASUREMENT_CHANNELS
from rail_msgs_py.executor import make_executor
from rail_msgs_py.qos import LOCKSTEP_QOS
n_topics, seconds = int(sys.argv[1]), float(sys.argv[2])
rclpy.init()
node = rclpy.create_node('bench_recorder_publisher')
pubs = [node.create_publisher(JointState, f'/bench_rec/t{i}', LOCKSTEP_QOS)
        for i in range(n_topics)]
w = JointStateWriter(MEASUREMENT_CHANNELS)
k = [0]
def tick():
    k[0] += 1
    data = w.fill_serialized(np.full(8, float(k[0])), k[0] * 1_000_000)
    for p in pubs:
        p.publish(data)
node.create_timer(0.001, tick)
ex = make_executor()
ex.add_node(node)
t_end = time.monotonic() + seconds
while time.monotonic() < t_end:
    ex.spin_once(timeout_sec=0.05)
'''


def _window(executor, count, seconds: float):
    """Spin for ``seconds``; (process CPU s, messages counted) over that window."""
    n0, c0 = count(), time.process_time()
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        executor.spin_once(timeout_sec=0.05)
    return time.process_time() - c0, count() - n0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--seconds', type=float, default=5.0, help='per round and way')
    ap.add_argument('--rounds', type=int, default=3)
    ap.add_argument('--topics', type=int, default=4, help='topics at 1 kHz each')
    args = ap.parse_args(argv)
    if args.seconds <= 0 or args.rounds < 1 or args.topics < 1:
        ap.error('--seconds > 0, --rounds >= 1 and --topics >= 1 are needed')
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(170 + os.getpid() % 30))
    os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')

    import rclpy
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from rail_msgs_py.executor import make_executor
    from rail_msgs_py.qos import LOCKSTEP_QOS
    from rail_recorder.mcap_bag import Ros2McapWriter
    from rail_recorder.recorder_node import RecorderNode

    topics = [f'/bench_rec/t{i}' for i in range(args.topics)]
    total_s = 2 * args.rounds * (args.seconds + 3) + 30
    pub = subprocess.Popen([sys.executable, '-c', PUBLISHER, str(args.topics), str(total_s)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    rclpy.init(args=['--ros-args', '--log-level', 'warn'])   # not the recorders' info lines
    results = {'callback': [], 'take': []}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for r in range(args.rounds):
                for way in ('callback', 'take'):
                    bag = Path(tmp) / f'{way}_{r}.mcap'
                    ex = make_executor()
                    if way == 'callback':
                        node = rclpy.create_node(f'bench_rec_callback_{r}')
                        writer = Ros2McapWriter(bag)
                        for t in topics:
                            writer.add_topic(t, 'sensor_msgs/msg/JointState')
                            node.create_subscription(
                                JointState, t,
                                lambda data, _t=t: writer.write(_t, data, time.time_ns()),
                                LOCKSTEP_QOS, raw=True)
                        count = lambda: writer.message_count   # noqa: E731
                    else:
                        node = RecorderNode(f'bench_rec_take_{r}', parameter_overrides=[
                            Parameter('output', value=str(bag)),
                            Parameter('topics', value=topics),
                            Parameter('nice', value=0)])
                        count = lambda: sum(node.counts().values())   # noqa: E731
                    ex.add_node(node)
                    t0 = time.monotonic()
                    while count() < 100 * args.topics:       # subscribed and receiving
                        if pub.poll() is not None:
                            raise RuntimeError('publisher ended: '
                                               + pub.stderr.read().decode()[-500:])
                        if time.monotonic() - t0 > 30:
                            raise RuntimeError(f'{way}: no messages within 30 s')
                        ex.spin_once(timeout_sec=0.05)
                    cpu, n = _window(ex, count, args.seconds)
                    results[way].append((cpu, n))
                    ex.remove_node(node)
                    # the executor goes before the context: one left to the collector at
                    # exit, after rclpy's shutdown, can crash the interpreter there
                    ex.shutdown()
                    if way == 'callback':
                        writer.close()
                    node.destroy_node()
                    per = cpu / max(n, 1) * 1e6
                    print(f'round {r + 1} {way:8s}: {n:6d} messages, {per:6.1f} us CPU '
                          f'per message, {100 * cpu / args.seconds:5.1f} % of a core',
                          flush=True)
    finally:
        pub.kill()
        pub.wait()
        rclpy.try_shutdown()

    per = {w: [c / max(n, 1) * 1e6 for c, n in v] for w, v in results.items()}
    ratios = [t / c for t, c in zip(per['take'], per['callback'])]
    print(f"\nCPU per message (us), median of {args.rounds}: callback "
          f"{statistics.median(per['callback']):.1f}, take {statistics.median(per['take']):.1f}")
    print('take / callback per round: ' + ', '.join(f'{x:.2f}' for x in ratios)
          + f'; median {statistics.median(ratios):.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
