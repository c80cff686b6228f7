"""Cost of reading one JointState from its CDR bytes, back-to-back and paced at 1 kHz.

What the nodes do with every message of their hot subscription: the controller parses a
measurement (8 positions) and validates it (:func:`read_joint_state`); the simulator parses
a stamped command (4 efforts) and validates it (:func:`stamped_to_forces`). Beside them, in
the same process: rclpy's ``deserialize_message`` of the same bytes (what a typed
subscription costs before the callback runs), and the parser made to take its general path
every time (a new layout each message: what the cached-layout fast path saves). Paced runs
sleep ~1 ms between calls, as in the loop, where the same Python code runs several times
slower than back-to-back (cold caches after the sleep).

    .venv/bin/python benchmarks/bench_cdr_read.py [--n 3000]
"""
from __future__ import annotations

import argparse
import sys

import numpy as np
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

from bench_controller_step import timed_median_us
from rail_msgs_py import channels as ch
from rail_msgs_py.convert import (JointStateParser, JointStateWriter, read_joint_state,
                                  stamped_to_forces)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--n', type=int, default=3000)
    args = ap.parse_args(argv)
    cases = {
        'measurement (8 position)': (ch.MEASUREMENT_CHANNELS, 'position',
                                     lambda v: read_joint_state(v, ch.MEASUREMENT_CHANNELS,
                                                                copy=False)),
        'command (4 effort)': (ch.ACTUATOR_CHANNELS, 'effort', stamped_to_forces),
    }
    pace = 0.0008
    print(f'JointState read from CDR bytes, median of {args.n} (us)')
    print(f"{'':26s}{'':14s}{'rclpy deser.':>13s}{'general':>9s}{'parse':>8s}"
          f"{'parse+check':>13s}{'parse/rclpy':>13s}{'parse/general':>15s}")
    for label, (names, field, check) in cases.items():
        w = JointStateWriter(names, field)
        data = [w.fill_serialized(np.full(len(names), 1e-3 * k), k * 1_000_000)
                for k in range(64)]
        np.testing.assert_array_equal(getattr(deserialize_message(data[1], JointState), field),
                                      np.full(len(names), 1e-3))
        parser = JointStateParser()

        def general(k, p=JointStateParser):
            return p()(data[k % 64])          # a fresh parser: no cached layout

        fns = {'rclpy': lambda k: deserialize_message(data[k % 64], JointState),
               'general': general,
               'parse': lambda k: parser(data[k % 64]),
               'parse+check': lambda k: check(parser(data[k % 64]))}
        for mode, p in (('back-to-back', 0.0), ('paced 1 kHz', pace)):
            r = {k: timed_median_us(f, args.n, p) for k, f in fns.items()}
            print(f"{label:26s}{mode:14s}{r['rclpy']:13.1f}{r['general']:9.1f}"
                  f"{r['parse']:8.1f}{r['parse+check']:13.1f}{r['parse'] / r['rclpy']:13.2f}"
                  f"{r['parse'] / r['general']:15.2f}")
    return 0


if __name__ == '__main__':
    sys.exit(main())
