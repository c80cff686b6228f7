"""Benchmark: a ``rail evaluate`` sweep serially and on a local Dask cluster, cold and warm
cache.

The sweep: a shipped controller (best-parallel) at four speeds (80, 120, 160, 200 km/h),
2 km of ERRI-high track each, on the full model with the actuator model and sensor noise
(its linear run exceeds the limits at every speed: each run is repeated step by step with
the limits applied, as ``rail evaluate`` does).  In one process, in this order:

1. serial, cold cache (an empty cache directory, the in-memory caches emptied): the
   baseline, what ``rail evaluate --speed 80,120,160,200`` costs the first time;
2. serial, warm cache (the same directory: passive references, track inputs and
   discretised plants read back);
3. a local cluster of ``--workers`` processes started (timed: processes, imports, the
   compiled kernels loaded in every worker);
4. that cluster, cold cache (a second empty directory);
5. that cluster, warm cache;
6. that cluster again, warm cache (what a second sweep on a running cluster, or a long
   sweep, costs per run).

Then, as a user runs it: ``rail evaluate --speed ...`` as a new process (process start,
imports and the compiled kernels' load included), once on an empty cache directory and
``--repeats`` times on the warm one; the figure of the target is the warm median.

Before each sweep the in-memory caches are emptied, in this process and in the workers,
so that "warm" means the disk cache only.  A warm-up run (300 m) first loads the compiled
kernels in this process, so that the serial baseline does not pay it; the workers pay it
in the cluster start (a ``--workers`` command pays both).  Prints each wall time, the real-time factor (simulated seconds
of active and passive runs per wall second) and the ratios; checks that every sweep gives
the same numbers (to rounding: :data:`RTOL`).  On a loaded host the wall times mostly
measure the load: the CPU time of the busiest process (each run's thread time, summed per
process) gives the ratio the sweep would reach on free cores.  No timing assertions.

Run:  .venv/bin/python benchmarks/bench_sweep.py [--length 2000] [--speeds 80,120,160,200]
      [--workers 2]
"""
from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')     # one BLAS thread, as a Dask worker

import numpy as np

from rail_core.control import evaluation as ev
from rail_core.control.controller_file import load_controller
from rail_core.control.sweep import Call, Executor
from rail_core.report import to_jsonable
from rail_core.sim.cache import DiskCache
from rail_core.track import inputs

#: Agreement asked of the sweeps (relative): the same code on the same inputs in another
#: process agrees to rounding only -- the summation order of a BLAS product depends on the
#: memory alignment of its operands, which depends on what the process ran before (here
#: about 100 eps at most); the limit of tests/test_sweep.py.
RTOL = 4096 * np.finfo(float).eps
CONTROLLER = Path(__file__).resolve().parents[1] / 'ros2_ws' / 'controllers' / 'best-parallel.json'


def _forget_in_memory() -> None:
    """Empty this process's in-memory caches (what a new ``rail`` process starts with)."""
    inputs.run_inputs.cache_clear()
    ev._passive_cached.cache_clear()
    ev._passive_statistics.cache_clear()
    ev._vehicle_in.cache_clear()


def _warm_up() -> None:
    """What a process pays before its first run: imports, compiled kernels loaded."""
    ev.evaluate(load_controller(CONTROLLER), ev.EvalSpec(length_m=300.0))


def _timed_evaluate(ctrl, spec, cache):
    """``(result, cpu_s, pid)``: :func:`evaluate` and the CPU time of the thread that ran
    it (what the run cost, whatever else the host runs)."""
    t0 = time.thread_time()
    r = ev.evaluate(ctrl, spec, cache=cache)
    return r, time.thread_time() - t0, os.getpid()


def _sweep(executor, ctrl, specs, cache) -> tuple[float, list]:
    calls = [Call(_timed_evaluate, (ctrl, s), dict(cache=cache), f'{s.speed_kmh:g} km/h')
             for s in specs]
    _forget_in_memory()
    if executor.client is not None:               # the workers' memory too: a fair warm
        executor.client.run(_forget_in_memory)
    t0 = time.perf_counter()
    out = executor.map(calls)
    wall = time.perf_counter() - t0
    per_process: dict[int, float] = {}
    for _, cpu, pid in out:
        per_process[pid] = per_process.get(pid, 0.0) + cpu
    return wall, [r for r, _, _ in out], max(per_process.values())


def _process_sweeps(speeds: str, length: float, cache_dir: Path, repeats: int) -> list:
    """``[(wall_s, cpu_s), ...]``: ``rail evaluate`` of the sweep as a new process, first on
    the empty ``cache_dir``, then ``repeats`` times on it warm (CPU: the child's user +
    system time)."""
    cmd = [sys.executable, '-m', 'rail_core.cli', 'evaluate', '--controller', str(CONTROLLER),
           '--speed', speeds, '--length', f'{length:g}', '--json']
    env = dict(os.environ, RAIL_CACHE_DIR=str(cache_dir))
    out = []
    for _ in range(1 + repeats):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        out.append((wall, after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime))
    return out


def _flat(obj, path='') -> dict:
    if isinstance(obj, dict):
        return {p: v for k, x in obj.items() for p, v in _flat(x, f'{path}/{k}').items()}
    if isinstance(obj, list):
        return {p: v for i, x in enumerate(obj) for p, v in _flat(x, f'{path}/{i}').items()}
    return {path: obj}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--length', type=float, default=2000.0, help='track length per run (m)')
    ap.add_argument('--speeds', default='80,120,160,200', help='speeds (km/h)')
    ap.add_argument('--workers', type=int, default=2, help='worker processes')
    ap.add_argument('--repeats', type=int, default=5,
                    help='warm runs of the sweep as a new process')
    args = ap.parse_args(argv)
    ctrl = load_controller(CONTROLLER)
    specs = [ev.EvalSpec(speed_kmh=float(v), length_m=args.length)
             for v in args.speeds.split(',')]
    _warm_up()                                                 # kernels loaded here
    times, results, busiest = {}, {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        serial_cache = DiskCache(Path(tmp) / 'serial')
        cluster_cache = DiskCache(Path(tmp) / 'cluster')
        serial = Executor()
        for name in ('serial cold', 'serial warm'):
            times[name], results[name], busiest[name] = _sweep(serial, ctrl, specs,
                                                               serial_cache)
        t0 = time.perf_counter()
        with Executor(workers=args.workers) as ex:
            ex.client.run(_warm_up)
            times['cluster start'] = time.perf_counter() - t0
            for name, cache in (('cluster cold', cluster_cache), ('cluster warm', cluster_cache),
                                ('cluster warm again', cluster_cache)):
                times[name], results[name], busiest[name] = _sweep(ex, ctrl, specs, cache)
        process = _process_sweeps(args.speeds, args.length, Path(tmp) / 'process',
                                  args.repeats)
    base = _flat(to_jsonable(results['serial cold']))
    worst = 0.0
    for r in results.values():
        flat = _flat(to_jsonable(r))
        assert flat.keys() == base.keys()
        for p, v in flat.items():
            if isinstance(v, float) and isinstance(base[p], float):
                worst = max(worst, abs(v - base[p]) / max(abs(base[p]), 1e-300))
            elif v != base[p]:
                worst = float('inf')
    same = worst <= RTOL
    sim_s = 2 * sum(r['duration_s'] for r in results['serial cold'])   # active + passive
    limited = sum(r['limits_applied'] for r in results['serial cold'])
    print(f'{len(specs)} runs of {args.length:g} m at {args.speeds} km/h '
          f'({sim_s / 2:.0f} s simulated each of active and passive; limits applied in '
          f'{limited} of {len(specs)}); {args.workers} workers; cores {os.cpu_count()}, '
          f'load average {os.getloadavg()[0]:.1f}')
    for name, t in times.items():
        rtf = '' if name == 'cluster start' else (
            f'   real-time factor {sim_s / t:7.1f}x   CPU of the busiest process '
            f'{busiest[name]:6.2f} s')
        print(f'{name:20s} {t:8.2f} s{rtf}')
    warm_wall = statistics.median(w for w, _ in process[1:])
    warm_cpu = statistics.median(c for _, c in process[1:])
    print(f'rail evaluate as a new process: cold {process[0][0]:.2f} s (CPU {process[0][1]:.2f} '
          f's), warm median of {len(process) - 1} {warm_wall:.2f} s (CPU {warm_cpu:.2f} s)')
    print(f'RATIO real-time factor of rail evaluate, process start included: '
          f'{sim_s / warm_wall:.1f}x warm ({sim_s / warm_cpu:.1f}x by its CPU time), '
          f'{sim_s / process[0][0]:.1f}x cold')
    print(f'same numbers in every sweep: {same} (largest relative difference to serial '
          f'cold {worst:.1e}, {worst / np.finfo(float).eps:.0f} eps; allowed {RTOL:.1e})')
    w = args.workers
    print(f'RATIO serial / {w} workers: {times["serial cold"] / times["cluster cold"]:.2f}x '
          f'cold, {times["serial cold"] / (times["cluster start"] + times["cluster cold"]):.2f}x'
          f' with the cluster start, {times["serial warm"] / times["cluster warm again"]:.2f}x '
          f'warm on warmed workers; cold / warm cache: '
          f'{times["serial cold"] / times["serial warm"]:.2f}x serial, '
          f'{times["cluster cold"] / times["cluster warm"]:.2f}x {w} workers; '
          f'real-time factor {sim_s / times["serial cold"]:.1f}x serial cold, '
          f'{sim_s / times["cluster warm again"]:.1f}x {w} workers warm')
    print(f'RATIO by CPU time of the busiest process (what the wall time would be on {w} '
          f'free cores): serial / {w} workers {busiest["serial cold"] / busiest["cluster cold"]:.2f}x '
          f'cold, {busiest["serial warm"] / busiest["cluster warm again"]:.2f}x warm')
    return 0 if same else 1


if __name__ == '__main__':
    raise SystemExit(main())
