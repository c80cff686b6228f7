"""Cost of a sweep's shared argument on a cluster: the controller sent with every call (the
baseline, ``client.submit`` of each call as it is) against sent once to every worker
(``sweep._dask_map``, which scatters what several calls share), in the same process on the
same local cluster of two workers.

The calls do almost nothing (the controller's state count), so what is timed is the
transfer: for a 300-400-state schedule (``best-scenario1.json``, ~10 MB pickled) it is what an
envelope sweep of 45 runs per controller paid before any run started.

    .venv/bin/python benchmarks/bench_shared_args.py [--controller FILE] [--calls 45]
        [--rounds 3]
"""
from __future__ import annotations

import argparse
import pickle
import statistics
import time
from pathlib import Path

CONTROLLERS = Path(__file__).resolve().parents[1] / 'ros2_ws' / 'controllers'


def _states(controller, i: int) -> int:
    return controller.n_states + i


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--controller', default=str(CONTROLLERS / 'best-scenario1.json'))
    ap.add_argument('--calls', type=int, default=45)
    ap.add_argument('--rounds', type=int, default=3)
    args = ap.parse_args(argv)
    from rail_core.control.controller_file import load_controller
    from rail_core.control.sweep import Call, Executor, _dask_map, _run_call
    ctrl = load_controller(args.controller)
    size_mb = len(pickle.dumps(ctrl)) / 1e6
    calls = [Call(_states, (ctrl, i)) for i in range(args.calls)]
    want = [ctrl.n_states + i for i in range(args.calls)]

    def each_call(client):
        futures = [client.submit(_run_call, c, pure=False) for c in calls]
        return client.gather(futures)

    def scattered(client):
        return _dask_map(client, calls, None, None, watch_workers=False)

    times = {'with every call (baseline)': [], 'scattered once': []}
    with Executor(workers=2) as ex:
        ex.map([Call(_states, (ctrl, 0))])           # the cluster up and the workers warm
        for _ in range(args.rounds):
            for name, fn in (('with every call (baseline)', each_call),
                             ('scattered once', scattered)):
                t0 = time.perf_counter()
                got = fn(ex.client)
                times[name].append(time.perf_counter() - t0)
                assert got == want, name
    med = {k: statistics.median(v) for k, v in times.items()}
    for name, t in med.items():
        print(f'{name:28s} {t * 1e3:9.1f} ms for {args.calls} calls')
    print(f'RATIO with every call / scattered once: '
          f'{med["with every call (baseline)"] / med["scattered once"]:.2f}x '
          f'({args.calls} calls, a {size_mb:.2f} MB argument, median of {args.rounds})')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
