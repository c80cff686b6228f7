"""Cost of one simulator sample (outputs + actuator limits + state update), compiled vs numpy.

What the simulator node does per sample outside ROS: ``Plant.measure`` (the 8
measurements and the comfort accelerations) and ``Plant.step`` (actuator limits, state
update of the full model), once with the compiled kernels of ``rail_core.compiled`` (the
default) and once with their numpy twins, back-to-back and paced at 1 kHz (a sleep in
between, as in the node). Printed: median microseconds and the ratio compiled / numpy,
measured in the same process (the machines are shared and noisy: read the ratios).

    .venv/bin/python benchmarks/bench_plant_step.py [--fidelity default|high] [--n 3000]
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from bench_controller_step import timed_median_us     # benchmarks/ is on sys.path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--fidelity', default='default', choices=['default', 'high'])
    ap.add_argument('--n', type=int, default=3000)
    args = ap.parse_args(argv)
    from rail_sim_node.params import build_model, build_plant, defaults, validate_all
    from rail_sim_node.plant import Plant
    prm = validate_all(dict(defaults(), fidelity=args.fidelity))
    model = build_model(prm)
    plant, feed = build_plant(prm, model=model)[:2]
    plants = {'compiled': plant,
              'numpy': Plant(model, plant.dt, plant.actuator, compiled_kernels=False)}
    u = np.full(4, 500.0)

    def make(p):
        def sample(k):
            w = feed.w(k)
            p.measure(w)
            p.step(u, w)
        return sample
    pace = 0.0008
    res = {}
    for label, pc in (('back-to-back', 0.0), ('paced 1 kHz', pace)):
        res[label] = {k: timed_median_us(make(p), args.n, pc) for k, p in plants.items()}
    print(f'simulator sample ({plant.dmodel.n_states} states, {plant.n_disturbances} '
          f'disturbances, fidelity {args.fidelity}), median of {args.n}')
    print(f"{'':16s}{'compiled us':>12s}{'numpy us':>10s}{'compiled/numpy':>16s}")
    for label, r in res.items():
        print(f"{label:16s}{r['compiled']:12.1f}{r['numpy']:10.1f}"
              f"{r['compiled'] / r['numpy']:16.2f}")
    return 0


if __name__ == '__main__':
    sys.exit(main())
