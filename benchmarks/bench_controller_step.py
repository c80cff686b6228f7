"""Cost of one controller step (validation + control law + limits), back-to-back and paced.

The controller node's compute time per step is measured in the loop, where the process
sleeps ~1 ms between samples. On a shared VM the same Python code then runs several times
slower than back-to-back (cold caches and predictors after the sleep). This benchmark shows
that in one process: the step of ``ControllerRuntime`` (accept + tick + update) with the
compiled kernel (rail_core.compiled, the default; ``fused``: ``ControllerRuntime.step``,
checks and law in one compiled call, as the measurement-triggered node runs it) and with
its numpy twin, and, as the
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
    from rail_core.controller_file import load_controller
    from rail_controller_node.runtime import ControllerRuntime
    c = load_controller(args.controller)
    y = np.full(c.Bc.shape[1], 1e-3)

    def make_step(compiled_kernels, fused=False):
        rt = ControllerRuntime(c, compiled_kernels=compiled_kernels)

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
        return step_fused if fused else step
    # 'fused': ControllerRuntime.step, the checks and the law in one compiled call (the
    # controller node's measurement-triggered path); 'compiled': accept + update_once,
    # two compiled calls; 'numpy': the same with the numpy twins
    steps = {'fused': make_step(True, fused=True), 'compiled': make_step(True),
             'numpy': make_step(False)}

    a, b = np.ones(4), np.zeros(4)

    def baseline(k):
        for _ in range(4):
            np.maximum(a, b)
            np.minimum(a, b)

    pace = 0.0008
    res = {}
    for label, p in (('back-to-back', 0.0), ('paced 1 kHz', pace)):
        res[label] = {k: timed_median_us(f, args.n, p) for k, f in steps.items()}
        res[label]['baseline'] = timed_median_us(baseline, args.n, p)
    print(f'controller step ({c.n_states} states, {c.Bc.shape[1]} in, {c.Cc.shape[0]} out), '
          f'median of {args.n}')
    print(f"{'':16s}{'fused us':>9s}{'compiled us':>12s}{'numpy us':>10s}{'baseline us':>13s}"
          f"{'compiled/base':>15s}{'numpy/base':>12s}{'compiled/numpy':>16s}"
          f"{'fused/compiled':>16s}")
    for label, r in res.items():
        fu, cm, npy, b0 = r['fused'], r['compiled'], r['numpy'], r['baseline']
        print(f'{label:16s}{fu:9.1f}{cm:12.1f}{npy:10.1f}{b0:13.1f}{cm / b0:15.2f}'
              f'{npy / b0:12.2f}{cm / npy:16.2f}{fu / cm:16.2f}')
    hot, cold = res['back-to-back'], res['paced 1 kHz']
    print('paced / back-to-back: ' + ', '.join(f'{k} {cold[k] / hot[k]:.2f}' for k in cold))
    return 0


if __name__ == '__main__':
    sys.exit(main())
