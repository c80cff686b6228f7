"""Benchmark: the closed loop with force and rate limits (rail_core.control.evaluation).

The run ``rail evaluate`` repeats sample by sample when a linear run would exceed the
actuator's limits: the full vehicle model with the actuator model (the truth plant) in
closed loop with a shipped controller file, on a generated track, with a force limit low
enough that the limits act. Timed in the same process, alternated, best of ``--rounds``:

- compiled: ``_simulate_limited`` with the compiled ``limited_loop`` kernel;
- numpy: the same with the kernel's numpy twin (the per-sample numpy loop).

Prints the real-time factor of each (simulated seconds per wall second) and their ratio;
checks that both give the same forces. No timing assertions.

Run:  .venv/bin/python benchmarks/bench_closed_loop.py [--seconds 20] [--rounds 3]
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np

from rail_core import compiled
from rail_core.control import evaluation as ev
from rail_core.control.controller_file import load_controller
from rail_core.sim.simulation import discretize

CONTROLLER = Path(__file__).resolve().parents[1] / 'ros2_ws' / 'controllers' / 'best-parallel.json'


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seconds', type=float, default=20.0, help='simulated seconds per run')
    ap.add_argument('--rounds', type=int, default=3, help='alternated rounds (best taken)')
    ap.add_argument('--force-limit', type=float, default=3000.0,
                    help='force limit (N): low, so that the limits act')
    args = ap.parse_args(argv)
    ctrl = load_controller(CONTROLLER)
    spec = ev.EvalSpec(length_m=args.seconds * 200.0 / 3.6 + 1.0, noise=None)
    plant = discretize(ev.active_plant(spec, ctrl), ctrl.dt)
    _, W, names = ev.run_inputs(spec.spectrum, spec.seed, spec.length_m, 1.0, None,
                                spec.speed_kmh, None, 0.0, tuple(plant.meta['axle_x_m']),
                                ctrl.rate_hz)
    W = np.ascontiguousarray(W[:, [list(names).index(n) for n in plant.disturbance_names]])
    W = W[:int(args.seconds * ctrl.rate_hz)]
    dctrl = ctrl.as_statespace()
    measured, outs = list(ctrl.input_names), list(ctrl.input_names)
    print(f'plant {plant.n_states} states, controller {dctrl.n_states} states, '
          f'{len(W)} samples ({len(W) / ctrl.rate_hz:g} s), force limit {args.force_limit:g} N, '
          f'kernels {compiled.status()}')
    ev._simulate_limited(plant, dctrl, measured, W[:10], args.force_limit, 2e6, outs)  # compile
    best = {'compiled': np.inf, 'numpy': np.inf}
    results = {}
    for _ in range(max(args.rounds, 1)):
        for name in best:
            t0 = time.perf_counter()
            _, U, n_sat = ev._simulate_limited(plant, dctrl, measured, W, args.force_limit,
                                               2e6, outs, use_compiled=(name == 'compiled'))
            best[name] = min(best[name], time.perf_counter() - t0)
            results[name] = (U, n_sat)
    dU = np.abs(results['compiled'][0] - results['numpy'][0]).max()
    sim_s = len(W) / ctrl.rate_hz
    for name in best:
        print(f'{name:9s} {best[name]:8.3f} s   real-time factor {sim_s / best[name]:8.1f}x')
    print(f'saturated samples {results["numpy"][1]} of {len(W)}; '
          f'max |dU| compiled - numpy {dU:.3g} N')
    print(f'RATIO numpy / compiled: {best["numpy"] / best["compiled"]:.2f}x; '
          f'real-time factor {sim_s / best["compiled"]:.1f}x')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
