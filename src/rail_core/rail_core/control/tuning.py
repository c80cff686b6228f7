"""Tune a controller's weights against the real criteria, not against the LQ cost.

The criterion is the one a controller is judged by: every Wz ratio at the actuator
positions (target 0.80) and at the comfort points (0.85), every max-deflection ratio (1.0)
and the force limit (:data:`rail_core.control.evaluation.TARGETS`), evaluated in closed
loop on the FULL model (:func:`rail_core.control.evaluation.evaluate`),
averaged over the evaluation specs given (e.g. several seeds or speeds).  The search
minimises the worst margin (plus a small share of the others, so that improvements below
the worst still count) with Nelder-Mead from a starting design, with an initial simplex
scaled to each parameter.  The runs of a point, and the points of the initial simplex, can
go to a Dask cluster (:class:`rail_core.control.sweep.Executor`).
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import asdict, dataclass, field
from typing import Callable, Sequence

import numpy as np

from rail_core.control.controller_file import Controller
from rail_core.control.evaluation import EvalSpec, evaluate
from rail_core.control.skyhook import SkyhookGains, design_skyhook
from rail_core.control.sweep import Call, Executor, Progress

__all__ = ['Parameterisation', 'TuneResult', 'objective_from_results', 'tune',
           'skyhook_parameterisation', 'evaluate_or_reason', 'CYCLE_PENALTY',
           'TUNE_KICK_GAINS']


@dataclass
class Parameterisation:
    """Map from an unconstrained vector to a controller: ``build(x) -> Controller``."""
    names: list[str]
    x0: np.ndarray
    step: np.ndarray
    build: Callable[[np.ndarray], Controller]
    describe: Callable[[np.ndarray], dict]


@dataclass
class TuneResult:
    """The best point of a :func:`tune` search.

    ``x`` and ``controller`` are the best parameter vector and its controller,
    ``objective`` its :func:`objective_from_results`, ``results`` its evaluations (one per
    spec), ``evaluations`` the number of evaluated points, ``seconds`` the wall time and
    ``history`` the objective of every evaluated point in order.
    """
    x: np.ndarray
    controller: Controller
    objective: float
    results: list[dict]
    evaluations: int
    seconds: float
    history: list[float] = field(default_factory=list)


#: What a limit cycle after the kicks (:func:`rail_core.control.evaluation.limit_cycle_check`)
#: adds to a candidate's objective: more than any margin of comfort, deflection or force of
#: a candidate that comes to rest (ratios to the passive vehicle of a few at most), so that
#: no comfort buys one.
CYCLE_PENALTY = 5.0
#: The gains on the controller's force under which a tuner's runs kick the loop: more
#: margin than the acceptance check's (:data:`rail_core.control.evaluation.KICK_GAINS`).
#: A search ends at the edge of what it is checked on, and where a limit cycle begins
#: differs from track to track, so it is checked against more than it will be judged by.
TUNE_KICK_GAINS = (1.0, 1.25, 1.5)


def objective_from_results(results: Sequence[dict]) -> float:
    """Worst margin over specs and criteria (<= 0: all targets met) + 0.1 x the others,
    + :data:`CYCLE_PENALTY` when a run's loop was left in a limit cycle by the kicks.

    The others count only down to -0.02 each, so that no trade of one criterion against
    another can hide a violated target (the bonus is at most 0.008).
    """
    m = np.array([[r['criteria']['margins'][k] for k in ('wz_positions', 'wz_comfort_points',
                                                         'deflection', 'force')]
                  for r in results])
    worst = m.max(axis=0)
    cycling = any(r['criteria']['margins'].get('limit_cycle', 0.0) > 0 for r in results)
    return float(worst.max() + 0.1 * np.maximum(worst, -0.02).sum()
                 + (CYCLE_PENALTY if cycling else 0.0))


def evaluate_or_reason(controller: Controller, spec: EvalSpec, cache=None):
    """``(result, None)`` of :func:`evaluate`, or ``(None, reason)`` when the controller
    cannot be evaluated on ``spec`` (``ValueError``, ``LinAlgError``: e.g. an unstable
    closed loop) -- a score, not a failure, for a search."""
    try:
        return evaluate(controller, spec, cache=cache), None
    except (ValueError, np.linalg.LinAlgError) as exc:
        return None, f'{type(exc).__name__}: {exc}'


class _Points:
    """Evaluated points of a search, by the bytes of their vector: each point's controller
    on every spec, a batch of points at a time through an :class:`Executor`."""

    def __init__(self, param: Parameterisation, specs, executor, cache, bar):
        self.param, self.specs, self.cache, self.bar = param, list(specs), cache, bar
        self.executor = executor or Executor()
        self.memo: dict[bytes, tuple] = {}

    def evaluate(self, xs) -> None:
        todo, calls = [], []
        for x in xs:
            x = np.asarray(x, float)
            if x.tobytes() in self.memo or any(np.array_equal(x, t[0]) for t in todo):
                continue
            try:
                ctrl = self.param.build(x)
            except (ValueError, np.linalg.LinAlgError):
                self.memo[x.tobytes()] = (None, None)
                continue
            todo.append((x, ctrl))
            calls += [Call(evaluate_or_reason, (ctrl, s), dict(cache=self.cache),
                           f'point {len(self.memo) + len(todo)} at {s.speed_kmh:g} km/h '
                           f'seed {s.seed}') for s in self.specs]
        out = self.executor.map(calls, self.bar)
        k = len(self.specs)
        for n, (x, ctrl) in enumerate(todo):
            pairs = out[n * k:(n + 1) * k]
            ok = all(reason is None for _, reason in pairs)
            self.memo[x.tobytes()] = (ctrl, [r for r, _ in pairs] if ok else None)

    def __call__(self, x) -> tuple:
        """``(controller, results)`` of ``x``; ``results`` is None when not evaluable."""
        x = np.asarray(x, float)
        if x.tobytes() not in self.memo:
            self.evaluate([x])
        return self.memo[x.tobytes()]


def tune(param: Parameterisation, specs: Sequence[EvalSpec], max_evaluations: int = 300,
         progress: Callable[[str], None] | None = None, cache=None,
         executor: Executor | None = None, bar: Progress | None = None,
         kick_gains: Sequence[float] = TUNE_KICK_GAINS) -> TuneResult:
    """Search a parameterised design for the best :func:`objective_from_results`.

    Nelder-Mead (adaptive) from ``param.x0`` with an initial simplex of one step
    ``param.step[i]`` along each parameter.  A point whose controller cannot be built or
    evaluated (``ValueError``, ``LinAlgError``: e.g. an unstable closed loop) or gives a
    non-finite force scores 10 (a margin no usable controller has).  Every run kicks the
    loop at ``kick_gains``, whatever its spec says.  The runs of a point
    (one per spec) go to ``executor`` together, and so do the points of the initial
    simplex (the optimiser needs them all before its first step); the result is the same
    as a serial search.

    Parameters
    ----------
    param : Parameterisation
        The parameter vector and how it becomes a controller.
    specs : sequence of EvalSpec
        The runs every point is evaluated on (e.g. several seeds or speeds); the objective
        takes the worst over them.
    max_evaluations : int
        Budget of objective evaluations (Nelder-Mead ``maxfev``).
    progress : callable, optional
        Called with a line of text at every improvement.
    cache : bool, path or DiskCache, optional
        On-disk cache of the work shared by every point (:func:`evaluate`'s ``cache``).
    executor : Executor, optional
        Where the runs go (default: serially in this process).
    bar : Progress, optional
        Advanced at every finished run.
    kick_gains : sequence of float
        The gains on the force of the limit-cycle kicks (default :data:`TUNE_KICK_GAINS`,
        more margin than the acceptance check's).

    Returns
    -------
    TuneResult
        The best point seen (not necessarily the optimiser's last).

    Raises
    ------
    ValueError
        No evaluated point gave an evaluable controller.

    See Also
    --------
    skyhook_parameterisation : the parameterisation behind ``rail tune``.
    rail_core.control.evaluation.evaluate : one evaluation.

    Examples
    --------
    A two-evaluation search of the skyhook gains (slow: each evaluation simulates the
    full model)::

        res = tune(skyhook_parameterisation(), [EvalSpec(length_m=500.0)], 2)
        res.objective, res.controller.provenance['method']
    """
    say = progress or (lambda s: None)
    best = {'j': np.inf}
    history = []
    t0 = time.monotonic()
    specs = [dataclasses.replace(s, kick_gains=kick_gains) for s in specs]
    points = _Points(param, specs, executor, cache, bar)

    def J(x):
        ctrl, res = points(x)
        if res is None or any(not np.isfinite(r['max_force_n']) for r in res):
            return 10.0
        j = objective_from_results(res)
        history.append(j)
        if j < best['j']:
            best.update(j=j, x=np.array(x), res=res, ctrl=ctrl)
            w = {k: max(r['criteria'][k] for r in res) for k in (
                'max_wz_ratio_positions', 'max_wz_ratio_comfort_points',
                'max_deflection_ratio', 'force_utilisation')}
            say(f"eval {len(history):4d}: objective {j:+.4f}  worst over {len(res)} run(s): "
                f"Wz ratio positions {w['max_wz_ratio_positions']:.3f}, comfort points "
                f"{w['max_wz_ratio_comfort_points']:.3f}, deflection ratio "
                f"{w['max_deflection_ratio']:.3f}, force {w['force_utilisation']:.2f} of limit")
        return j

    from scipy.optimize import minimize     # here: loading it costs every rail command ~0.1 s
    x0 = np.asarray(param.x0, float)
    simplex = np.vstack([x0] + [x0 + np.eye(x0.size)[i] * param.step[i]
                                for i in range(x0.size)])
    points.evaluate(simplex[:max(1, min(len(simplex), int(max_evaluations)))])
    minimize(J, x0, method='Nelder-Mead',
             options=dict(maxfev=max_evaluations, initial_simplex=simplex, xatol=1e-4,
                          fatol=1e-5, adaptive=True))
    if 'x' not in best:
        raise ValueError('no stable, evaluable controller found from the starting point')
    return TuneResult(best['x'], best['ctrl'], best['j'], best['res'], len(history),
                      time.monotonic() - t0, history)


def skyhook_parameterisation(start=None, rate_hz: float = 1000.0,
                             scenario: str = 'parallel') -> Parameterisation:
    """Skyhook gains: log-scaled skyhook/flex gains, linear relative terms, log corners."""
    g0 = start or default_skyhook_start(scenario)
    names = ([f'log_c_sky_{m}' for m in ('bounce', 'pitch', 'roll', 'warp')] +
             [f'c_rel_{m}' for m in ('bounce', 'pitch', 'roll', 'warp')] +
             [f'c_hf_{m}' for m in ('bounce', 'pitch', 'roll', 'warp')] +
             [f'k_rel_{m}' for m in ('bounce', 'pitch', 'roll', 'warp')] +
             ['log_hp_hz', 'log_c_flex', 'log_hf_hz', 'log_flex_hz', 'log_flex_q'] +
             [f'k_hf_{m}' for m in ('bounce', 'pitch', 'roll', 'warp')])
    rel, hf, k = 4e4, 4e4, 1e6     # scales of the linear parameters

    def gains(x):
        return SkyhookGains(c_sky=tuple(np.exp(x[0:4])), c_rel=tuple(x[4:8] * rel),
                            c_hf=tuple(x[8:12] * hf), k_rel=tuple(x[12:16] * k),
                            hp_hz=float(np.exp(x[16])), c_flex=float(np.exp(x[17])),
                            hf_hz=float(np.exp(x[18])), flex_hz=float(np.exp(x[19])),
                            flex_q=float(np.exp(x[20])), k_hf=tuple(x[21:25] * k))

    x0 = np.concatenate([np.log(np.maximum(g0.c_sky, 1.0)), np.array(g0.c_rel) / rel,
                         np.array(g0.c_hf) / hf, np.array(g0.k_rel) / k,
                         [np.log(g0.hp_hz), np.log(max(g0.c_flex, 1.0)), np.log(g0.hf_hz),
                          np.log(g0.flex_hz), np.log(g0.flex_q)], np.array(g0.k_hf) / k])
    step = np.concatenate([[0.4] * 4, [0.3] * 4, [0.3] * 4, [0.2] * 4, [0.3, 0.5, 0.3, 0.1, 0.3],
                           [0.1] * 4])

    def build(x):
        return design_skyhook(gains(x), rate_hz=rate_hz, tuned_for_scenario=scenario)

    def describe(x):
        return asdict(gains(x))

    return Parameterisation(names, x0, step, build, describe)


def default_skyhook_start(scenario: str = 'parallel'):
    """Hand-tuned starting gains for ``scenario`` ('parallel' or '1')."""
    if scenario == 'parallel':
        return SkyhookGains(c_sky=(7.1e5, 5.0e5, 2.0e6, 4.1e6), hp_hz=0.19, c_flex=1e6,
                            c_hf=(-6e4, -6e4, 0.0, 0.0), hf_hz=3.0)
    # Scenario 1: anti-roll bar and vertical dampers are gone: relative damping and roll
    # stiffness come from the controller (4 x 20 kNs/m dampers, 2 x 2 MNm/rad bars)
    return SkyhookGains(c_sky=(7.1e5, 5.0e5, 2.0e6, 4.1e6), hp_hz=0.19, c_flex=1e6,
                        c_rel=(4e4, 4e4, 4e4, 4e4), c_hf=(-4e4, -4e4, 0.0, 0.0),
                        k_rel=(0.0, 0.0, 2.4e6, 0.0), hf_hz=3.0)
