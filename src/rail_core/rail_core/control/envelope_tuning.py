"""Robust tuning over the operating envelope by CMA-ES, for both controller families.

Two families (:data:`FAMILIES`):

- ``skyhook``: the modal skyhook with track following.  The speed of a train is known on
  board, so the design is a schedule
  (:func:`rail_core.control.controller_file.scheduled_controller`): one design per speed of
  the envelope (:data:`rail_core.control.envelope.ENVELOPE`), each tuned on the conditions
  run at that speed (track, payload, curve, model fidelity).  Every condition lies on a
  schedule point, so the points are tuned independently.  The designs share their
  structure (the states are filtered measurements), so they interpolate.
- ``h2``: the thesis's approach, observer + H2/LQ on the comfort criterion
  (:func:`rail_core.control.h2.design_h2`), its weights tuned on the whole envelope at
  once: one design (an observer's states are coordinates of a design model reduced at one
  speed, which do not interpolate between designs of other speeds).

Designs see the design seeds (:data:`~rail_core.control.envelope.DESIGN_SEEDS`) only; the
acceptance check (``rail evaluate --envelope``) uses the report seeds, which none saw.

The search is CMA-ES (the ``cma`` package: Hansen's reference implementation), an
evolutionary optimiser for rugged, noisy objectives like this one (a max over runs of
extreme-value statistics).  The objective of a candidate is its worst margin over the
point's conditions x seeds and the criteria (:data:`ENVELOPE_TARGETS`), plus a tenth of the
margins (each counted down to -0.02 only, so no trade hides a violated target); a candidate
left in a limit cycle by the kicks ranks below every one that comes to rest; the kicks of
a tuning run ask for more margin than the acceptance check (:data:`TUNE_KICK_GAINS`).
A generation's candidates x runs go to the :class:`~rail_core.control.sweep.Executor`
together (a local or a running Dask cluster); the search is seeded, so the result is the
same serially and in parallel.

Every candidate evaluated is kept with its worst comfort and deflection figures, so the
trade-off the search saw can be shown: :func:`pareto_front` gives, per point and over the
whole envelope, the non-dominated pairs (worst comfort ratio to its target, worst
deflection ratio).
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Callable, Sequence

import numpy as np

from rail_core.control.controller_file import Controller, scheduled_controller
from rail_core.control.envelope import (CRITERIA, DESIGN_SEEDS, ENVELOPE, ENVELOPE_TARGETS,
                                        FAILED_MARGIN, ROUNDING, Condition, evaluate_envelope)
from rail_core.control.h2 import H2_DEFAULTS, design_h2
from rail_core.control.skyhook import SkyhookGains, design_skyhook
from rail_core.control.sweep import Executor, Progress
from rail_core.control.tuning import (CYCLE_PENALTY, TUNE_KICK_GAINS, Parameterisation,
                                      default_skyhook_start)
from rail_core.plotting import Curve, Panel, figure

__all__ = ['condition_speed', 'schedule_speeds', 'conditions_at', 'PointResult',
           'EnvelopeTuneResult', 'tune_point', 'tune_envelope', 'pareto_front',
           'comfort_score', 'non_dominated', 'following_skyhook_parameterisation',
           'h2_parameterisation',
           'objective', 'FAMILIES', 'plot_pareto', 'start_gains']

#: the controller families :func:`tune_envelope` tunes, and whether each is scheduled
FAMILIES = {'skyhook': True, 'h2': False}


def condition_speed(cond: Condition) -> float:
    """The running speed of a condition (km/h)."""
    return float(cond.spec().speed_kmh)


def schedule_speeds(conditions: Sequence[Condition] = ENVELOPE) -> list[float]:
    """The distinct speeds of ``conditions``, increasing: the schedule's points."""
    return sorted({condition_speed(c) for c in conditions})


def conditions_at(speed_kmh: float, conditions: Sequence[Condition] = ENVELOPE
                  ) -> list[Condition]:
    """The conditions run at ``speed_kmh``."""
    return [c for c in conditions if math.isclose(condition_speed(c), speed_kmh)]


def comfort_score(worst: dict, targets=ENVELOPE_TARGETS) -> float:
    """The worst comfort figure as a share of its target: the larger of the worst Wz ratio
    at the positions over its target and at the comfort points over its (<= 1: met)."""
    return max(worst['wz_positions'] / targets['wz_positions'],
               worst['wz_comfort_points'] / targets['wz_comfort_points'])


def objective(worst: dict) -> float:
    """What the search minimises (<= 0: every target met on every run): the worst margin
    + 0.1 x the margins counted down to -0.02.  A candidate with failed runs (an unstable
    loop on some condition) ranks below every evaluable one, :data:`FAILED_MARGIN` + the
    number of its failed runs + a tenth of its runs' objective (clipped to -1..5), so that
    the search still sees which failing candidate is nearer to working.  A limit cycle
    after the kicks is no trade: a candidate with one (any share of a rest at a limit)
    gets :data:`CYCLE_PENALTY` more, so that it ranks below every candidate that comes to
    rest whatever their comfort and deflection (and less than a failed run's
    :data:`~rail_core.control.envelope.FAILED_MARGIN`)."""
    failed = len(worst.get('failed_runs') or ())
    margins = worst.get('margins') or {}
    if any(margins.get(k) is None for k in CRITERIA):
        base = 5.0
    else:
        m = np.array([margins[k] for k in CRITERIA])
        base = float(m.max() + 0.1 * np.maximum(m, -0.02).sum())
        if margins['limit_cycle'] > ROUNDING:
            base += CYCLE_PENALTY
    if failed or worst['worst_margin'] >= FAILED_MARGIN:
        return FAILED_MARGIN + max(failed, 1) + 0.1 * min(max(base, -1.0), 5.0)
    return base


@dataclass
class PointResult:
    """The tuned design at one schedule speed: the best vector, its controller, objective
    and worst figures (over the point's conditions x design seeds), and every candidate
    evaluated as ``(objective, comfort score, deflection ratio)`` (None when it failed or
    was left in a limit cycle by the kick: no point of the trade-off)."""
    speed_kmh: float | None        # None: one design for every speed
    conditions: list[str]
    x: np.ndarray
    controller: Controller
    objective: float
    worst: dict
    evaluations: int
    seconds: float
    history: list = field(default_factory=list)


@dataclass
class EnvelopeTuneResult:
    """A tuned schedule: the scheduled controller and each point's result."""
    controller: Controller
    points: list[PointResult]
    seconds: float

    @property
    def objective(self) -> float:
        """The worst point's objective (<= 0: every target met on the design seeds)."""
        return max(p.objective for p in self.points)


def following_skyhook_parameterisation(start: SkyhookGains | None = None,
                                       rate_hz: float = 1000.0, scenario: str = 'parallel',
                                       speed_kmh: float | None = None) -> Parameterisation:
    """The modal skyhook with track following (:class:`SkyhookGains` ``follow``), as a
    vector for the search: log-scaled skyhook/flex gains and corner frequencies, linear
    relative and high-frequency terms, ``follow`` through a logistic map (0..1)."""
    g0 = start or default_skyhook_start(scenario)
    rel, hf, k = 4e4, 4e4, 1e6     # scales of the linear parameters
    modes = ('bounce', 'pitch', 'roll', 'warp')
    names = ([f'log_c_sky_{m}' for m in modes] + [f'c_rel_{m}' for m in modes] +
             [f'c_hf_{m}' for m in modes] + [f'k_rel_{m}' for m in modes] +
             ['log_hp_hz', 'log_c_flex', 'log_hf_hz', 'log_flex_hz', 'log_flex_q'] +
             [f'k_hf_{m}' for m in modes] + ['logit_follow'])

    def gains(x):
        return SkyhookGains(c_sky=tuple(np.exp(x[0:4])), c_rel=tuple(x[4:8] * rel),
                            c_hf=tuple(x[8:12] * hf), k_rel=tuple(x[12:16] * k),
                            hp_hz=float(np.exp(x[16])), c_flex=float(np.exp(x[17])),
                            hf_hz=float(np.exp(x[18])), flex_hz=float(np.exp(x[19])),
                            flex_q=float(np.exp(x[20])), k_hf=tuple(x[21:25] * k),
                            follow=float(1.0 / (1.0 + np.exp(-x[25]))))

    f0 = min(max(g0.follow, 0.02), 0.98) if g0.follow else 0.5
    x0 = np.concatenate([np.log(np.maximum(g0.c_sky, 1.0)), np.array(g0.c_rel) / rel,
                         np.array(g0.c_hf) / hf, np.array(g0.k_rel) / k,
                         [np.log(g0.hp_hz), np.log(max(g0.c_flex, 1.0)), np.log(g0.hf_hz),
                          np.log(g0.flex_hz), np.log(g0.flex_q)], np.array(g0.k_hf) / k,
                         [math.log(f0 / (1.0 - f0))]])
    step = np.concatenate([[0.4] * 4, [0.3] * 4, [0.3] * 4, [0.2] * 4,
                           [0.3, 0.5, 0.3, 0.1, 0.3], [0.1] * 4, [1.0]])
    extra = {} if speed_kmh is None else dict(designed_for_kmh=float(speed_kmh))

    def build(x):
        return design_skyhook(gains(x), rate_hz=rate_hz, tuned_for_scenario=scenario, **extra)

    def describe(x):
        return asdict(gains(x))

    return Parameterisation(names, x0, step, build, describe)


#: the H2 weights the search tunes (log-scaled), of :data:`rail_core.control.h2.H2_DEFAULTS`
H2_TUNED = ('w_acc', 'w_cp', 'w_defl', 'w_force', 'w_front', 'w_rear', 'process_noise_scale',
            'measurement_noise_scale')


def h2_parameterisation(start: dict | None = None, rate_hz: float = 1000.0,
                        scenario: str = 'parallel', speed_kmh: float = 200.0
                        ) -> Parameterisation:
    """Observer + H2 on the comfort criterion (:func:`rail_core.control.h2.design_h2`) on
    the design model at ``speed_kmh``: the log of each weight of :data:`H2_TUNED`."""
    w0 = dict(H2_DEFAULTS, **(start or {}))
    x0 = np.log(np.array([max(float(w0[k]), 1e-6) for k in H2_TUNED]))
    step = np.full(len(H2_TUNED), 0.7)
    fixed = dict(scenario='1' if scenario in ('1', 'scenario1') else 'parallel',
                 speed_kmh=float(speed_kmh))

    def weights(x):
        return {k: float(np.exp(v)) for k, v in zip(H2_TUNED, x)}

    def build(x):
        c = design_h2(dict(weights(x), **fixed), rate_hz)
        c.provenance['tuned_for_scenario'] = scenario
        return c

    return Parameterisation([f'log_{k}' for k in H2_TUNED], x0, step, build, weights)


def start_gains(start: Controller | None, speed_kmh: float) -> SkyhookGains | None:
    """The skyhook gains of ``start`` at ``speed_kmh``: a schedule's nearest design's, or
    the file's own."""
    if start is None:
        return None
    prov = start.provenance
    if prov.get('schedule_designs'):
        speeds = prov['schedule_speeds_kmh']
        i = int(np.argmin([abs(v - speed_kmh) for v in speeds]))
        g = prov['schedule_designs'][i].get('gains')
    else:
        g = prov.get('gains')
    if not g:
        raise ValueError('the starting controller is not a skyhook file (no gains in its '
                         'provenance)')
    return SkyhookGains.from_dict(g)


def tune_point(param: Parameterisation, conditions: Sequence[Condition], *,
               seeds: Sequence[int] = DESIGN_SEEDS, evaluations: int = 200,
               popsize: int | None = None, sigma0: float = 0.5, search_seed: int = 1,
               executor: Executor | None = None, bar: Progress | None = None,
               note: Callable[[str], None] | None = None, cache=None, speed_kmh=None,
               label: str | None = None, **common) -> PointResult:
    """CMA-ES over ``param`` on ``conditions`` x ``seeds`` (module docstring).

    ``evaluations``: the budget of candidates (the starting point counts); ``popsize``:
    candidates per generation (default CMA-ES's 4 + 3 ln n); ``sigma0``: the initial step
    in units of ``param.step``; ``search_seed``: the optimiser's random seed (the same
    seed gives the same search, serially or in parallel).  ``common``: EvalSpec fields of
    every run (``length_m``, ``run_in_s`` ...).
    """
    import cma
    t0 = time.monotonic()
    say = note or (lambda s: None)
    executor = executor or Executor()
    names = [c.name for c in conditions]
    label = label or (f'{speed_kmh:g} km/h' if speed_kmh is not None else 'envelope')
    history: list = []
    best: dict = {'j': math.inf}

    def score(xs) -> list[float]:
        built = []
        for x in xs:
            try:
                built.append(param.build(x))
            except (ValueError, np.linalg.LinAlgError):
                built.append(None)
        labelled = [(f'candidate {len(history) + i + 1}', c)
                    for i, c in enumerate(built) if c is not None]
        results = iter(evaluate_envelope(labelled, seeds, conditions=conditions,
                                         executor=executor, progress=None, cache=cache,
                                         **common)) if labelled else iter(())
        out = []
        for x, c in zip(xs, built):
            if c is None:                  # no controller from this vector
                history.append(None)
                out.append(FAILED_MARGIN + 1.0)
                if bar is not None:
                    bar.advance(label, postfix=f"best {best['j']:+.3f}")
                continue
            worst = next(results)['worst']
            j = objective(worst)
            failed = j >= FAILED_MARGIN
            # a candidate left in a limit cycle by the kick is no point of the trade-off
            cycling = not failed and worst['limit_cycle'] > ENVELOPE_TARGETS['limit_cycle']
            history.append(None if failed or cycling else
                           (j, comfort_score(worst), worst['deflection']))
            if j < best['j']:
                best.update(j=j, x=np.array(x), ctrl=c, worst=worst)
                if not failed:
                    say(f'{label}: candidate {len(history)}: objective {j:+.4f}  '
                        f'Wz ratio positions {worst["wz_positions"]:.3f}, comfort points '
                        f'{worst["wz_comfort_points"]:.3f}, deflection '
                        f'{worst["deflection"]:.3f}, force {worst["force"]:.2f}'
                        + (f', LIMIT CYCLE ({worst["limit_cycle"]:.2f})' if cycling else ''))
            out.append(j)
            if bar is not None:
                bar.advance(label, postfix=f"best {best['j']:+.3f}")
        return out

    x0 = np.asarray(param.x0, float)
    score([x0])
    opts = dict(seed=int(search_seed), verbose=-9, CMA_stds=list(param.step),
                maxfevals=max(0, int(evaluations) - 1), tolfun=1e-5, tolx=1e-5)
    if popsize:
        opts['popsize'] = int(popsize)
    es = cma.CMAEvolutionStrategy(list(x0), float(sigma0), opts)
    while not es.stop() and len(history) < evaluations:
        xs = es.ask()
        xs = xs[:max(1, evaluations - len(history))] if len(xs) > evaluations - len(history) \
            else xs
        js = score(xs)
        if len(xs) == es.popsize:
            es.tell(xs, js)
        else:
            break                          # budget ends inside a generation
    if 'x' not in best or best['j'] >= FAILED_MARGIN:
        why = '; '.join(sorted({f['reason'][:160] for f in best.get('worst', {}).get(
            'failed_runs', [])}))
        raise ValueError(f'no design of the {len(history)} candidates ({label}) could be '
                         f'evaluated on every condition' + (f': {why}' if why else ''))
    return PointResult(None if speed_kmh is None else float(speed_kmh), names,
                       best['x'], best['ctrl'], best['j'], best['worst'], len(history),
                       time.monotonic() - t0, history)


def _h2_start(start: Controller | None) -> dict | None:
    if start is None:
        return None
    opts = start.provenance.get('options')
    if start.provenance.get('method') != 'h2' or not isinstance(opts, dict):
        raise ValueError('the starting controller is not an h2 file (no h2 options in its '
                         'provenance)')
    return {k: opts[k] for k in H2_TUNED if k in opts}


def tune_envelope(*, family: str = 'skyhook', scenario: str = 'parallel',
                  speeds: Sequence[float] | None = None,
                  conditions: Sequence[Condition] = ENVELOPE,
                  seeds: Sequence[int] = DESIGN_SEEDS, evaluations: int = 200,
                  start: Controller | None = None, rate_hz: float = 1000.0,
                  design_speed_kmh: float = 200.0, popsize: int | None = None,
                  search_seed: int = 1, executor: Executor | None = None,
                  bar: Progress | None = None, note: Callable[[str], None] | None = None,
                  cache=None, **common) -> EnvelopeTuneResult:
    """Tune ``family`` over ``conditions`` (module docstring).

    ``skyhook``: one CMA-ES search of ``evaluations`` candidates per schedule speed
    (default: every speed of ``conditions``), each on that speed's conditions x ``seeds``,
    combined into a scheduled controller; ``start``: a skyhook file (scheduled or not)
    whose gains start the searches.  ``h2``: one search of ``evaluations`` candidates on
    every condition x seed, the design model at ``design_speed_kmh``; ``start``: an h2
    file whose weights start it.  ``common``: further :class:`EvalSpec` fields of every run;
    ``kick_gains`` defaults to :data:`TUNE_KICK_GAINS` (recorded in the tuned provenance).
    """
    if family not in FAMILIES:
        raise ValueError(f'family must be one of {sorted(FAMILIES)}, got {family!r}')
    t0 = time.monotonic()
    common.setdefault('kick_gains', TUNE_KICK_GAINS)
    kw = dict(seeds=seeds, evaluations=evaluations, popsize=popsize, search_seed=search_seed,
              executor=executor, bar=bar, note=note, cache=cache, **common)
    gains = [float(g) for g in common['kick_gains']]
    if family == 'h2':
        if speeds:
            raise ValueError('the h2 family is one design for every speed: no speeds')
        param = h2_parameterisation(_h2_start(start), rate_hz, scenario, design_speed_kmh)
        p = tune_point(param, list(conditions), label='all speeds', **kw)
        p.controller.provenance.update(tuned=dict(
            search='CMA-ES (cma)', seeds=list(seeds), evaluations=p.evaluations,
            kick_gains=gains, objective=p.objective, conditions=p.conditions,
            worst={k: p.worst[k] for k in CRITERIA}))
        return EnvelopeTuneResult(p.controller, [p], time.monotonic() - t0)
    speeds = sorted(float(v) for v in (speeds or schedule_speeds(conditions)))
    if len(speeds) < 2:
        raise ValueError(f'a schedule needs two or more speeds, got {speeds}')
    plan = []
    for v in speeds:
        conds = conditions_at(v, conditions)
        if not conds:
            raise ValueError(f'no condition of the envelope runs at {v:g} km/h; its speeds '
                             f'are {", ".join(f"{s:g}" for s in schedule_speeds(conditions))}')
        plan.append((v, conds))
    points = []
    for v, conds in plan:
        param = following_skyhook_parameterisation(start_gains(start, v), rate_hz, scenario,
                                                   speed_kmh=v)
        points.append(tune_point(param, conds, speed_kmh=v, label=f'{v:g} km/h', **kw))
    ctrl = scheduled_controller(
        {p.speed_kmh: p.controller for p in points}, default_kmh=max(speeds),
        method='skyhook', tuned_for_scenario=scenario,
        tuned=dict(search='CMA-ES (cma)', seeds=list(seeds), evaluations_per_point=evaluations,
                   kick_gains=gains,
                   points=[dict(speed_kmh=p.speed_kmh, conditions=p.conditions,
                                objective=p.objective, evaluations=p.evaluations,
                                worst={k: p.worst[k] for k in CRITERIA})
                           for p in points]))
    return EnvelopeTuneResult(ctrl, points, time.monotonic() - t0)


def non_dominated(pairs) -> list[tuple[float, float]]:
    """The non-dominated (comfort, deflection) pairs, by increasing deflection."""
    front, best_c = [], math.inf
    for c, d in sorted(pairs, key=lambda p: (p[1], p[0])):
        if c < best_c:
            front.append((c, d))
            best_c = c
    return front


def pareto_front(points: Sequence[PointResult]) -> dict:
    """The trade-off the searches saw: per point the non-dominated (worst comfort score,
    worst deflection ratio) of its candidates, and over the envelope: for each deflection
    bound, the schedule of each point's most comfortable candidate within it (the
    envelope's worst is the worst point's), non-dominated.  JSON-able."""
    per = {}
    bounds = set()
    for p in points:
        pairs = [(h[1], h[2]) for h in p.history if h is not None]
        per[p.speed_kmh] = non_dominated(pairs)
        bounds.update(d for _, d in per[p.speed_kmh])
    env = []
    for b in sorted(bounds):
        worst_c, worst_d = 0.0, 0.0
        for v, fr in per.items():
            ok = [(c, d) for c, d in fr if d <= b]
            if not ok:
                break
            c, d = min(ok)
            worst_c, worst_d = max(worst_c, c), max(worst_d, d)
        else:
            env.append((worst_c, worst_d))
    return dict(points={('all' if v is None else f'{v:g}'): fr for v, fr in per.items()},
                envelope=non_dominated(env))


def plot_pareto(path, fronts: dict, title: str | None = None):
    """Draw the Pareto fronts of tuning runs (``{label: pareto_front(...)}``, e.g. one
    per family) to the PNG ``path``: the envelope's fronts in one panel, each point's in
    another, worst deflection ratio against worst comfort score, the targets (1, 1)
    marked; the points of the first run only.  Returns ``path``."""
    env, per = [], []
    for i, (label, fr) in enumerate(fronts.items()):
        e = np.array(fr['envelope'], dtype=float).reshape(-1, 2)
        if e.size:
            env.append(Curve(e[:, 1], e[:, 0], label,
                             dict(marker='o', ms=3)))
        for point, pts in fr['points'].items():
            if i and point != 'all':
                continue             # the points of the first run; of the others the envelope
            a = np.array(pts, dtype=float).reshape(-1, 2)
            if a.size:
                # the panel's title names the run: its points need only their speed
                name = label if point == 'all' else f'{point} km/h'
                per.append(Curve(a[:, 1], a[:, 0], name, dict(marker='.', ms=3, lw=0.8)))
    xs = np.concatenate([[1.0]] + [c.x for c in env + per])
    ys = np.concatenate([[1.0]] + [c.y for c in env + per])
    lo_x, hi_x = xs.min() - 0.05, xs.max() + 0.05
    lo_y, hi_y = ys.min() - 0.05, ys.max() + 0.05
    style = dict(color='0.5', ls=':', lw=1)
    # room above the curves for the legends (upper right), so they hide no point
    top = hi_y + 0.6 * (hi_y - lo_y)
    target = [Curve(np.array([1.0, 1.0]), np.array([lo_y, top]), None, style),
              Curve(np.array([lo_x, hi_x]), np.array([1.0, 1.0]), 'target (1, 1)', style)]
    labels = dict(xlabel='worst max-deflection ratio (active / passive)',
                  ylabel='worst Wz ratio / its target', xscale='linear', yscale='linear',
                  xlim=(lo_x, hi_x), ylim=(lo_y, top))
    panels = [Panel(curves=target + env, title='over the envelope (worst point of a schedule)',
                    legend=dict(loc='upper right'), **labels),
              Panel(curves=target + per, title=f'per schedule point of {next(iter(fronts))}'
                                               if len(fronts) > 1 else
                                               'per schedule point (or the one design)',
                    legend=dict(ncol=2, loc='upper right'), **labels)]
    return figure(path, panels, ncols=2, title=title or 'Pareto fronts (a search\'s on its '
                  'design seeds, a front of rail evaluate --envelope on its own; below and '
                  'left of (1, 1): every target met)',
                  footnote='Our own vehicle model (MBV1 extended) and generated tracks, not '
                           "the thesis's coach and measured track.")
