"""Benchmark: fast discrete simulation (rail_core.sim.simulation) against the plain numpy loop.

Builds a random stable 300-state model with vehicle-like structure (lightly damped modes
0.5-60 Hz, 37 disturbance inputs, 4 control inputs, 60 outputs), discretises it at 1 kHz
(exact ZOH), simulates 60 s (and 600 s when that is quick) with ``simulate`` and compares
with the bare loop ``x = Ad x + Bd u + Nd w; y = C x + D u + M w`` run in the same process
(a shorter stretch, scaled). If ``rail_core.model.vehicle.build_vehicle_model()`` exists, its
default model (100 states) and its high-fidelity model (300 states, Appendix-B form) are
benchmarked too, each with the time its matrix products alone take (the floor of what
``simulate`` can reach with these outputs). Prints figures only; no timing assertions.

The compiled modal scan is loaded before the runs (its one-time cost printed apart).

Run:  .venv/bin/python benchmarks/bench_simulation.py [--seconds 60] [--states 300]
"""
from __future__ import annotations

import argparse
import os
import time

# Multi-threaded OpenBLAS on a small shared machine is slower for these skinny
# products (measured 2-4x); use one thread unless the caller chose otherwise.
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np

from rail_core import compiled
from rail_core.sim.simulation import discretize, simulate, step_loop_reference
from rail_core.statespace import NamedStateSpace

FS_HZ = 1000.0


def random_vehicle_like(n: int = 300, n_w: int = 37, n_u: int = 4, p: int = 60,
                        seed: int = 0) -> NamedStateSpace:
    """Random mechanical model ``M q'' + C q' + K q = F``, states ``[q; q']`` (n/2 dof).

    Undamped modes log-spread over 0.5-60 Hz, modal damping 2-30 %, dense random mode
    shapes (so M, K, C are full), forces from u and w on the velocity equations,
    outputs mixing positions, velocities and accelerations (with feed-through).
    """
    rng = np.random.default_rng(seed)
    nd = n // 2
    f = np.exp(rng.uniform(np.log(0.5), np.log(60.0), nd))
    zeta = rng.uniform(0.02, 0.3, nd)
    wn = 2 * np.pi * f
    Phi = np.eye(nd) + 0.3 * rng.standard_normal((nd, nd)) / np.sqrt(nd)  # mode shapes
    Pinv = np.linalg.inv(Phi)
    mass = 1e3
    K = mass * Pinv.T @ np.diag(wn ** 2) @ Pinv
    Cd = mass * Pinv.T @ np.diag(2 * zeta * wn) @ Pinv
    Mm = mass * Pinv.T @ Pinv
    Mi = np.linalg.inv(Mm)
    A = np.block([[np.zeros((nd, nd)), np.eye(nd)], [-Mi @ K, -Mi @ Cd]])
    Fu = rng.standard_normal((nd, n_u))
    Fw = rng.standard_normal((nd, n_w)) * 1e4
    B = np.vstack([np.zeros((nd, n_u)), Mi @ Fu])
    N = np.vstack([np.zeros((nd, n_w)), Mi @ Fw])
    Sel = rng.standard_normal((p, nd)) / np.sqrt(nd)
    kinds = rng.integers(0, 3, p)                     # 0 position, 1 velocity, 2 accel.
    C = np.zeros((p, n))
    D = np.zeros((p, n_u))
    Mo = np.zeros((p, n_w))
    for i, kd in enumerate(kinds):
        if kd == 0:
            C[i, :nd] = Sel[i]
        elif kd == 1:
            C[i, nd:] = Sel[i]
        else:
            C[i] = Sel[i] @ A[nd:]
            D[i] = Sel[i] @ B[nd:]
            Mo[i] = Sel[i] @ N[nd:]
    return NamedStateSpace.build(A, B, N, C, D, Mo, meta={'source': 'random mechanical'})


def bare_loop_seconds(d: NamedStateSpace, w, u, n_steps: int) -> float:
    """Wall time of the bare numpy loop over n_steps samples."""
    A, B, N, C, D, M = d.A, d.B, d.N, d.C, d.D, d.M
    x = np.zeros(d.n_states)
    Y = np.empty((n_steps, d.n_outputs))
    t0 = time.perf_counter()
    for k in range(n_steps):
        Y[k] = C @ x + D @ u[k] + M @ w[k]
        x = A @ x + B @ u[k] + N @ w[k]
    return time.perf_counter() - t0


def _blas_floor(d: NamedStateSpace, T: int) -> tuple[float, str]:
    """Wall time of the per-chunk matrix products of the plan ``simulate`` chose (input
    projection and output map of each part), over ``T`` samples in chunks of 1024, on
    random data: what the run costs if the recursion and everything else were free."""
    from rail_core.sim.simulation import _get_plan
    plan = _get_plan(d, list(range(d.n_outputs)), 'auto')
    rng = np.random.default_rng(0)
    products = []
    for part in plan.parts:
        im = part.inputs
        products.append((im.G.shape[0], im.G))                   # [u, w P] [Gu; Q]
        if im.P is not None:
            products.append((im.P.shape[0], im.P))               # w P
        om = getattr(part, 'outputs', None)
        if om is not None and om.E is not None:
            products += [(om.E.shape[0], om.E), (om.F.shape[0], om.F)]
        else:
            products.append((part.Cout.shape[0], part.Cout))
    chunk = 1024
    bufs = [(rng.standard_normal((chunk, k)), m, np.empty((chunk, m.shape[1])))
            for k, m in products]
    t0 = time.perf_counter()
    for _ in range(-(-T // chunk)):
        for a, m, out in bufs:
            np.matmul(a, m, out=out)
    return time.perf_counter() - t0, ', '.join(f'{k}x{m.shape[1]}' for k, m in products)


def bench(label: str, model: NamedStateSpace, seconds: float, loop_seconds: float,
          rng) -> dict:
    t0 = time.perf_counter()
    d = discretize(model, 1.0 / FS_HZ)
    t_disc = time.perf_counter() - t0
    T = int(round(seconds * FS_HZ))
    w = rng.standard_normal((T, d.n_disturbances))
    u = rng.standard_normal((T, d.n_inputs)) * 100.0
    t0 = time.perf_counter()
    r = simulate(d, w, u, n_samples=min(T, 500))                 # plan + self-check
    t_plan = time.perf_counter() - t0
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        r = simulate(d, w, u)
        times.append(time.perf_counter() - t0)
    t_sim = min(times)
    n_loop = int(round(loop_seconds * FS_HZ))
    t_loop = bare_loop_seconds(d, w, u, n_loop) * (T / n_loop)
    ref = step_loop_reference(d, w[:n_loop], u[:n_loop])
    scale = np.maximum(np.max(np.abs(ref.y), axis=0), 1e-300)
    err = float(np.max(np.abs(r.y[:n_loop] - ref.y) / scale))
    t_blas, shapes = _blas_floor(d, T)
    out = dict(label=label, n=d.n_states, n_w=d.n_disturbances, n_u=d.n_inputs,
               p=d.n_outputs, sim_s=seconds, method=r.method, t_disc=t_disc,
               t_plan=t_plan, t_sim=t_sim, rtf=seconds / t_sim, t_loop=t_loop,
               speedup=t_loop / t_sim, err=err, cond=r.info.get('eigvec_cond'))
    print(f'{label}: n={out["n"]} n_w={out["n_w"]} n_u={out["n_u"]} p={out["p"]} '
          f'method={out["method"]} eigvec cond={out["cond"]}')
    print(f'  discretize {t_disc * 1e3:.1f} ms, plan+self-check {t_plan * 1e3:.1f} ms')
    print(f'  simulate {seconds:.0f} s at 1 kHz: {t_sim:.3f} s wall '
          f'({t_sim / seconds * 1e3:.2f} ms per simulated s), real-time factor '
          f'{out["rtf"]:.0f}x')
    print(f'  its matrix products alone ({shapes}, the same BLAS calls on random data): '
          f'{t_blas:.3f} s, so at most {seconds / t_blas:.0f}x real time for this model and '
          f'these outputs; simulate reaches {t_blas / t_sim:.0%} of that')
    print(f'  bare numpy loop (timed {loop_seconds:.0f} s, scaled): {t_loop:.3f} s -> '
          f'speed-up {out["speedup"]:.1f}x; max rel. deviation from loop {err:.1e}')
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seconds', type=float, default=60.0)
    ap.add_argument('--states', type=int, default=300)
    ap.add_argument('--loop-seconds', type=float, default=5.0)
    ap.add_argument('--quick', action='store_true',
                    help='leave out the 300-state vehicle model (its build takes seconds)')
    args = ap.parse_args()
    rng = np.random.default_rng(1)
    print(f'OPENBLAS_NUM_THREADS={os.environ.get("OPENBLAS_NUM_THREADS")}')
    # simulate uses the compiled modal scan once numba is loaded (a long run loads it):
    # load it here, once, and say what that costs
    t0 = time.perf_counter()
    if compiled.numba_enabled():
        compiled.get('modal_scan')(np.ones(1), np.ones(1), np.zeros(1), np.ones((2, 3)),
                                   np.zeros(3))
    print(f'kernels {compiled.status()}: loaded in {time.perf_counter() - t0:.2f} s '
          f'(once per process, not in the figures below)')
    results = [bench('random vehicle-like', random_vehicle_like(args.states),
                     args.seconds, args.loop_seconds, rng)]
    if results[0]['t_sim'] < 2.0:
        results.append(bench('random vehicle-like (long run)',
                             random_vehicle_like(args.states), 10 * args.seconds,
                             args.loop_seconds, rng))
    try:
        from rail_core.model.vehicle import build_vehicle_model  # written by another helper
    except ImportError:
        build_vehicle_model = None
        print('rail_core.model.vehicle.build_vehicle_model not available: skipped')
    if build_vehicle_model is not None:
        try:
            vm = build_vehicle_model()
        except Exception as exc:  # the other module is work in progress
            print(f'build_vehicle_model() failed: {exc!r}: skipped')
        else:
            results.append(bench('vehicle model (default)', vm, args.seconds,
                                 args.loop_seconds, rng))
            if not args.quick:
                results.append(bench('vehicle model (high fidelity, Appendix-B form)',
                                     build_vehicle_model(fidelity='high'), args.seconds,
                                     args.loop_seconds, rng))
    for r in results:
        print(f'SUMMARY {r["label"]}: n={r["n"]} {r["sim_s"]:.0f} s simulated in '
              f'{r["t_sim"]:.3f} s wall, real-time factor {r["rtf"]:.0f}x, '
              f'{r["speedup"]:.1f}x faster than the numpy loop, method {r["method"]}')


if __name__ == '__main__':
    main()
