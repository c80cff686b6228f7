"""Benchmark: the closed loop with force and rate limits (rail_core.sim.limited).

The run ``rail evaluate`` repeats sample by sample when a linear run would exceed the
actuator's limits: the full vehicle model with the actuator model (the truth plant) in
closed loop with a shipped controller file, on a generated track, with a force limit low
enough that the limits act. Timed in the same process, alternated, best of ``--rounds``:

- numpy: the kernel's numpy twin on the dense plant (the per-sample numpy loop, the
  baseline);
- compiled dense: the compiled ``limited_loop`` kernel on the dense plant;
- compiled modal: the same on the plant in real modal form (O(n) per sample), what
  ``rail evaluate`` runs when the form is well conditioned, with its set-up (the modal
  form computed afresh: the cache of forms emptied before each run);
- compiled modal, form cached: the same run again on the same plant, the form taken from
  the cache (what a tuning run or a sweep over seeds or controllers repeats);
- modal, anti-windup: that run with the controller's anti-windup ``Ec`` nonzero (1e-12 in
  every entry: the work of a real one where a limit acts, the run all but unchanged).

Each includes the check of the modal path against the dense one and the chunked products
(disturbance share, outputs). Prints the real-time factor of each (simulated seconds per
wall second) and the ratios to the baseline; checks that all give the same forces. No
timing assertions.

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
from rail_core.sim import limited
from rail_core.sim.limited import simulate_limited
from rail_core.sim.simulation import discretize
from rail_core.track.inputs import run_inputs

CONTROLLER = Path(__file__).resolve().parents[1] / 'ros2_ws' / 'controllers' / 'best-parallel.json'


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seconds', type=float, default=20.0, help='simulated seconds per run')
    ap.add_argument('--rounds', type=int, default=5, help='alternated rounds (best taken)')
    ap.add_argument('--force-limit', type=float, default=3000.0,
                    help='force limit (N): low, so that the limits act')
    args = ap.parse_args(argv)
    ctrl = load_controller(CONTROLLER)
    spec = ev.EvalSpec(length_m=args.seconds * 200.0 / 3.6 + 1.0, noise=None)
    plant = discretize(ev.active_plant(spec, ctrl), ctrl.dt)
    _, W, names = run_inputs(spec.spectrum, spec.seed, spec.length_m, 1.0, None,
                             spec.speed_kmh, None, 0.0, tuple(plant.meta['axle_x_m']),
                             ctrl.rate_hz)
    W = np.ascontiguousarray(W[:, [list(names).index(n) for n in plant.disturbance_names]])
    W = W[:int(args.seconds * ctrl.rate_hz)]
    dctrl = ctrl.as_statespace()
    measured, outs = list(ctrl.input_names), list(ctrl.input_names)
    print(f'plant {plant.n_states} states, controller {dctrl.n_states} states, '
          f'{len(W)} samples ({len(W) / ctrl.rate_hz:g} s), force limit {args.force_limit:g} N, '
          f'kernels {compiled.status()}')
    variants = {'numpy': dict(use_compiled=False, modal=False),
                'compiled dense': dict(modal=False), 'compiled modal': dict(modal=True),
                'modal, cached': dict(modal=True), 'modal, anti-windup': dict(modal=True)}
    with_aw = dctrl.with_(meta=dict(dctrl.meta, anti_windup=np.full(
        (dctrl.n_states, dctrl.n_outputs), 1e-12)))
    ctrl_of = {name: with_aw if name == 'modal, anti-windup' else dctrl for name in variants}
    for name, kw in variants.items():                              # compile once
        simulate_limited(plant, ctrl_of[name], measured, W[:10], args.force_limit, 2e6, outs,
                         **kw)
    best = {name: np.inf for name in variants}
    results = {}
    for _ in range(max(args.rounds, 1)):
        for name, kw in variants.items():
            if name not in ('modal, cached', 'modal, anti-windup'):
                limited._MODAL_CACHE.clear()
            t0 = time.perf_counter()
            _, U, n_sat = simulate_limited(plant, ctrl_of[name], measured, W, args.force_limit,
                                           2e6, outs, **kw)
            best[name] = min(best[name], time.perf_counter() - t0)
            results[name] = (U, n_sat)
    sim_s = len(W) / ctrl.rate_hz
    base = results['numpy'][0]
    for name in best:
        dU = np.abs(results[name][0] - base).max()
        print(f'{name:15s} {best[name]:8.3f} s   real-time factor {sim_s / best[name]:8.1f}x'
              f'   numpy / this {best["numpy"] / best[name]:6.2f}x   max |dU| {dU:.2g} N')
    print(f'saturated samples {results["numpy"][1]} of {len(W)}')
    print(f'RATIO numpy / compiled modal: {best["numpy"] / best["compiled modal"]:.2f}x; '
          f'real-time factor {sim_s / best["compiled modal"]:.1f}x; form cached '
          f'{sim_s / best["modal, cached"]:.1f}x')
    print(f'RATIO anti-windup / without (both modal, form cached): '
          f'{best["modal, anti-windup"] / best["modal, cached"]:.2f}x')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
