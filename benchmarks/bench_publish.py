"""Cost of publishing one measurement sample, three ways, back-to-back and paced at 1 kHz.

What the simulator does for every sample (8 measurements, JointState with names), over a
real publisher with one real subscriber in another process (so DDS delivers every message):

- ``new msg``: a new ``JointState`` built per sample (names, stamp, values), then
  ``publish(msg)`` (rclpy converts it to C and serializes it);
- ``prealloc``: one preallocated ``JointState`` refilled in place
  (:meth:`JointStateWriter.fill`), then ``publish(msg)``;
- ``bytes``: the pre-serialized CDR of :meth:`JointStateWriter.fill_serialized`, then
  ``publish(bytes)`` (what the nodes do: rclpy skips its conversion).

Read the ratios against ``new msg`` in the same run. Paced runs sleep ~1 ms between calls,
as in the loop.

    .venv/bin/python benchmarks/bench_publish.py [--n 3000]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import numpy as np

from bench_controller_step import timed_median_us

SUBSCRIBER = r'''
import sys, time, rclpy
from sensor_msgs.msg import JointState
from rail_msgs_py.executor import make_executor
rclpy.init()
node = rclpy.create_node('bench_publish_subscriber')
node.create_subscription(JointState, '/bench_publish', lambda data: None, 10, raw=True)
ex = make_executor()
ex.add_node(node)
t_end = time.monotonic() + float(sys.argv[1])
while time.monotonic() < t_end:
    ex.spin_once(timeout_sec=0.05)
'''


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--n', type=int, default=3000)
    args = ap.parse_args(argv)
    if args.n < 10:
        ap.error('--n must be >= 10')
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(140 + os.getpid() % 30))
    os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    import rclpy
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Header

    from rail_msgs_py import channels as ch
    from rail_msgs_py.convert import JointStateWriter

    sub = subprocess.Popen([sys.executable, '-c', SUBSCRIBER, str(6 * args.n * 2e-3 + 60)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rclpy.init()
    try:
        node = rclpy.create_node('bench_publish')
        pub = node.create_publisher(JointState, '/bench_publish', 10)
        t0 = time.monotonic()
        while pub.get_subscription_count() < 1:
            if time.monotonic() - t0 > 30:
                raise RuntimeError('the subscriber process did not match within 30 s')
            time.sleep(0.05)
        time.sleep(0.5)
        names = list(ch.MEASUREMENT_CHANNELS)
        values = [np.full(8, 1e-3 * k) for k in range(64)]
        w = JointStateWriter(ch.MEASUREMENT_CHANNELS)

        def new_msg(k):
            v = values[k % 64]
            pub.publish(JointState(header=Header(stamp=Time(sec=k // 1000,
                                                            nanosec=(k % 1000) * 1_000_000)),
                                   name=names, position=v.tolist()))

        fns = {'new msg': new_msg,
               'prealloc': lambda k: pub.publish(w.fill(values[k % 64], k * 1_000_000)),
               'bytes': lambda k: pub.publish(w.fill_serialized(values[k % 64],
                                                                k * 1_000_000))}
        print(f'publishing one JointState sample (8 positions), median of {args.n} (us)')
        print(f"{'':14s}{'new msg':>9s}{'prealloc':>10s}{'bytes':>8s}"
              f"{'prealloc/new':>14s}{'bytes/new':>11s}")
        for mode, pace in (('back-to-back', 0.0), ('paced 1 kHz', 0.0008)):
            r = {name: timed_median_us(f, args.n, pace) for name, f in fns.items()}
            print(f"{mode:14s}{r['new msg']:9.1f}{r['prealloc']:10.1f}{r['bytes']:8.1f}"
                  f"{r['prealloc'] / r['new msg']:14.2f}{r['bytes'] / r['new msg']:11.2f}")
        node.destroy_node()
    finally:
        sub.kill()
        sub.wait()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
