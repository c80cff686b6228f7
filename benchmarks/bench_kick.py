"""Benchmark: what the limit-cycle kick adds to one ``rail evaluate`` run.

Every :func:`rail_core.control.evaluation.evaluate` run ends with the kick of
:func:`~rail_core.control.evaluation.limit_cycle_check` (stretches of the run's track, each
run unlimited to find its scale, then limited with a rest after each kick). Timed in the same
process, alternated, best of ``--rounds``, on a warm cache (the passive reference, the
track inputs and the plant taken from it, as in a sweep or a tuning run):

- without the kick (the baseline): ``evaluate`` with the check replaced by one that
  returns at once;
- with the kick: ``evaluate`` as it is (the kicks at every gain of ``KICK_GAINS``);
- with the kicks at one gain (the controller as designed only), for what the margin costs.

Prints both times, the ratio and the kick's share of a run; checks that the two give the
same figures but for the kick's. No timing assertions.

Run:  .venv/bin/python benchmarks/bench_kick.py [--length 2000] [--speed 200] [--rounds 5]
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

from rail_core.control import evaluation as ev
from rail_core.control.controller_file import load_controller

CONTROLLER = Path(__file__).resolve().parents[1] / 'ros2_ws' / 'controllers' / 'best-parallel.json'


def _no_kick(*args, **kw):
    return dict(limit_cycle=0.0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--length', type=float, default=2000.0, help='run length (m)')
    ap.add_argument('--speed', type=float, default=200.0, help='km/h')
    ap.add_argument('--rounds', type=int, default=5, help='alternated rounds (best taken)')
    args = ap.parse_args(argv)
    ctrl = load_controller(CONTROLLER)
    spec = ev.EvalSpec(speed_kmh=args.speed, length_m=args.length)
    real = ev.limit_cycle_check
    with tempfile.TemporaryDirectory() as d:
        cache = Path(d)
        ev.evaluate(ctrl, spec, cache=cache)            # fill the cache, compile the kernels
        variants = {'without': (_no_kick, spec), 'with': (real, spec),
                    'one gain': (real, dataclasses.replace(spec, kick_gains=(1.0,)))}
        best = {name: float('inf') for name in variants}
        out = {}
        for _ in range(args.rounds):
            for name, (check, run) in variants.items():
                ev.limit_cycle_check = check
                try:
                    t0 = time.perf_counter()
                    out[name] = ev.evaluate(ctrl, run, cache=cache)
                    best[name] = min(best[name], time.perf_counter() - t0)
                finally:
                    ev.limit_cycle_check = real
    a, b = out['without'], out['with']
    same = all(a['positions'][p]['wz_ratio'] == b['positions'][p]['wz_ratio']
               for p in a['positions'])
    sim_s = b['duration_s']
    print(f'evaluate, {args.length:g} m at {args.speed:g} km/h ({sim_s:.1f} s evaluated), warm '
          f'cache, best of {args.rounds}:')
    print(f'  without the kick {best["without"] * 1e3:8.1f} ms')
    print(f'  with the kick    {best["with"] * 1e3:8.1f} ms   (limit_cycle '
          f'{b["limit_cycle"]:.2f}; same figures otherwise: {same}; '
          f'{b["kick"]["kicks"]} kicks at force x {", ".join(f"{g:g}" for g in ev.KICK_GAINS)})')
    print(f'  at one gain      {best["one gain"] * 1e3:8.1f} ms   (the controller as designed '
          f'only: {out["one gain"]["kick"]["kicks"]} kicks)')
    ratio = best['with'] / best['without']
    print(f'RATIO with / without the kick: {ratio:.2f}x; the kick {100 * (1 - 1 / ratio):.0f} '
          f'% of a run')
    print(f'RATIO every gain / one gain: {best["with"] / best["one gain"]:.2f}x')
    return 0 if same else 1


if __name__ == '__main__':
    raise SystemExit(main())
