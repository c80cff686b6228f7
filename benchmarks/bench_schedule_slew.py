"""Cost of one step of a speed slew in the controller runtime: the design moved to the next
speed (``ControllerRuntime._schedule_to``, in place on the fused matrices) against the
baseline, the same interpolation through ``Controller.matrices_at`` / ``anti_windup_at``
with the result copied into the fused matrix, in the same process.

The schedule is synthetic (random stable designs of ``--states`` states at five speeds): a
slew moves 0.01 km/h per 1 ms sample, so every sample of a slew pays this cost on top of
the update itself.

    .venv/bin/python benchmarks/bench_schedule_slew.py [--states 314] [--n 2000]
"""
from __future__ import annotations

import argparse
import time

import numpy as np


def _designs(n: int, rng):
    from rail_core.control.controller_file import Controller
    out = {}
    for v in (80.0, 120.0, 160.0, 200.0, 250.0):
        A = rng.normal(size=(n, n))
        A *= 0.9 / np.max(np.abs(np.linalg.eigvals(A)))
        out[v] = Controller(A, rng.normal(size=(n, 8)), rng.normal(size=(4, n)),
                            rng.normal(size=(4, 8)), 1000.0, Ec=rng.normal(size=(n, 4)))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--states', type=int, default=314)
    ap.add_argument('--n', type=int, default=2000)
    args = ap.parse_args(argv)
    from rail_core.control.controller_file import scheduled_controller
    from rail_controller_node.runtime import ControllerRuntime
    c = scheduled_controller(_designs(args.states, np.random.default_rng(1)), 200.0)
    rt = ControllerRuntime(c)
    nu, nx = rt.n_out, rt._nx
    speeds = 140.0 + 0.01 * np.arange(args.n)

    def before(v):
        A, B, C, D = c.matrices_at(v)
        rt._M[:nu, :nx] = C
        rt._M[:nu, nx:] = D
        rt._M[nu:, :nx] = A
        rt._M[nu:, nx:] = B
        rt._E[:] = c.anti_windup_at(v)

    times = {}
    for name, fn in (('matrices_at + copy (baseline)', before),
                     ('in place', rt._schedule_to)):
        ts = np.empty(args.n)
        for k, v in enumerate(speeds):
            t0 = time.perf_counter()
            fn(float(v))
            ts[k] = time.perf_counter() - t0
        times[name] = float(np.median(ts[args.n // 10:])) * 1e6
        print(f'{name:32s} {times[name]:10.1f} us per slew step')
    base, new = times['matrices_at + copy (baseline)'], times['in place']
    print(f'{args.states} states, {len(c.schedule)} speed points: RATIO baseline / in place: '
          f'{base / new:.2f}x')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
