"""Cost of one controller step (validation + control law + limits), back-to-back and paced.

The controller node's compute time per step is measured in the loop, where the process
sleeps ~1 ms between samples. On a shared VM the same Python code then runs several times
slower than back-to-back (cold caches and predictors after the sleep). This benchmark shows
that in one process: the step of ``ControllerRuntime`` from the message bytes as the
measurement-triggered node runs it (``frame``: ``step_frame``, read, checks and law in one
compiled call; ``read+fused``: the CDR parser, then ``step``), and without the read
(``fused``: ``step``; ``compiled``: accept + tick + update, two compiled calls; ``numpy``:
the same with the numpy twins), and, as the
baseline, a fixed small numpy workload (8 ufunc calls on 4-vectors, what any Python step
costs at least), each back-to-back and paced at 1 kHz with a sleep in between; it prints
the times and the ratios to the baseline and compiled / numpy, which stay comparable
across machines.

    .venv/bin/python benchmarks/bench_controller_step.py [--controller FILE] [--n 3000]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def timed_median_us(fn, n: int, pace_s: float) -> float:
    """Median time (us) of ``fn(k)`` over the last 90 % of ``n`` calls, ``pace_s`` sleep between."""
    ts = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter()
        fn(k)
        ts[k] = time.perf_counter() - t0
        if pace_s:
            time.sleep(pace_s)
    return float(np.median(ts[n // 10:])) * 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--controller', default=str(ROOT / 'ros2_ws/controllers/best-parallel.json'))
    ap.add_argument('--n', type=int, default=3000)
    args = ap.parse_args(argv)
    from rail_core.control.controller_file import load_controller
    from rail_controller_node.runtime import ControllerRuntime
    c = load_controller(args.controller)
    y = np.full(c.Bc.shape[1], 1e-3)

    from rail_msgs_py.channels import MEASUREMENT_CHANNELS
    from rail_msgs_py.convert import JointStateParser, JointStateWriter
    w = JointStateWriter(MEASUREMENT_CHANNELS)
    wire = [w.fill_serialized(y, k * 1_000_000) for k in range(args.n)]   # as published

    def make_step(kind):
        rt = ControllerRuntime(c, compiled_kernels=kind != 'numpy')
        parser = JointStateParser()

        def step(k):
            now = time.monotonic()
            rt.accept(y, k * 1_000_000, now)
            rt.tick(now)
            return rt.update_once()

        def step_fused(k):
            now = time.monotonic()
            u = rt.step(y, k * 1_000_000, now)
            rt.tick(now)
            return u

        def read_fused(k):
            now = time.monotonic()
            v = parser(wire[k])
            u = rt.step(v.position, v.stamp_ns, now)
            rt.tick(now)
            return u

        def frame(k):
            now = time.monotonic()
            fr = parser.frame
            u = rt.step_frame(wire[k], fr.template, fr.at, now) if fr is not None else None
            if u is None:
                v = parser(wire[k])
                u = rt.step(v.position, v.stamp_ns, now)
            rt.tick(now)
            return u
        fn = {'fused': step_fused, 'read+fused': read_fused, 'frame': frame}.get(kind, step)
        fn.rt = rt
        return fn

    def timed(kind, pace):
        fn = make_step(kind)
        us = timed_median_us(fn, args.n, pace)
        # what was timed is the update, not a rejection, and 'frame' took the one call
        assert not fn.rt.rejected and fn.rt.updates == args.n, (kind, fn.rt.rejected)
        assert kind != 'frame' or fn.rt.frame_steps == args.n - 1, fn.rt.frame_steps
        return us
    # with the read of the CDR bytes, as the measurement-triggered node runs: 'frame'
    # ControllerRuntime.step_frame (read, checks and law in one compiled call), 'read+fused'
    # the parser then ControllerRuntime.step; without the read: 'fused' step (checks and law
    # in one compiled call), 'compiled' accept + update_once (two compiled calls), 'numpy'
    # the same with the numpy twins
    kinds = ('frame', 'read+fused', 'fused', 'compiled', 'numpy')

    a, b = np.ones(4), np.zeros(4)

    def baseline(k):
        for _ in range(4):
            np.maximum(a, b)
            np.minimum(a, b)

    pace = 0.0008
    res = {}
    for label, p in (('back-to-back', 0.0), ('paced 1 kHz', pace)):
        # a fresh runtime per round: its stamps start again at 0 (a runtime of the last
        # round would reject them as out of order, and time the rejection)
        res[label] = {k: timed(k, p) for k in kinds}
        res[label]['baseline'] = timed_median_us(baseline, args.n, p)
    print(f'controller step ({c.n_states} states, {c.Bc.shape[1]} in, {c.Cc.shape[0]} out), '
          f'median of {args.n}')
    cols = (*kinds, 'baseline')
    print(f"{'us':16s}" + ''.join(f'{k:>12s}' for k in cols))
    for label, r in res.items():
        print(f'{label:16s}' + ''.join(f'{r[k]:12.1f}' for k in cols))
    print('ratios           frame/(read+fused)  fused/compiled  compiled/numpy  compiled/base')
    for label, r in res.items():
        print(f"{label:16s}{r['frame'] / r['read+fused']:19.2f}"
              f"{r['fused'] / r['compiled']:16.2f}{r['compiled'] / r['numpy']:16.2f}"
              f"{r['compiled'] / r['baseline']:15.2f}")
    hot, cold = res['back-to-back'], res['paced 1 kHz']
    print('paced / back-to-back: ' + ', '.join(f'{k} {cold[k] / hot[k]:.2f}' for k in cold))
    return 0


if __name__ == '__main__':
    sys.exit(main())
