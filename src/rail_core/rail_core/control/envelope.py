"""The operating envelope: a controller judged on every condition it must serve at once.

A controller tuned at one speed can fail at another; the envelope is the set of conditions
(:data:`ENVELOPE`) and targets (:data:`ENVELOPE_TARGETS`) that a controller must meet on
all of them together.  Each condition is data (:class:`Condition`: a name and the
:class:`~rail_core.control.evaluation.EvalSpec` fields it sets); each is run on several
track seeds, and a condition counts by its worst seed.

Two seed sets keep design and acceptance apart: :data:`DESIGN_SEEDS` are what a tuning
search may use; :data:`REPORT_SEEDS` are never used in design and are the acceptance check.

:func:`evaluate_envelope` runs controllers over conditions x seeds through a
:class:`~rail_core.control.sweep.Executor` (serial, a local Dask cluster or a running one)
and gives, per condition, the worst over its seeds of each criterion, pass/fail and
what fails, how many seeds meet every target (the worst of a few seeds is a statistic of
single events: over many seeds the share passing says more), and the worst over all
conditions, with a scalar :func:`worst_margin` usable
as a tuning objective.  A run that cannot be evaluated (an unstable closed loop, an error)
is a failed row with its reason, never a missing one.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from rail_core.control.controller_file import Controller
from rail_core.control.evaluation import EvalSpec, evaluate
from rail_core.control.sweep import Call, Executor, Progress
from rail_core.signals import POSITIONS

__all__ = ['Condition', 'ENVELOPE', 'DESIGN_SEEDS', 'REPORT_SEEDS', 'ENVELOPE_TARGETS',
           'CRITERIA', 'WZ_COMFORT_POINTS', 'FAILED_MARGIN', 'ROUNDING', 'run_figures',
           'evaluate_envelope', 'worst_margin', 'condition_by_name']

#: Track seeds a design or tuning search may use.
DESIGN_SEEDS: tuple[int, ...] = (1, 2)
#: Track seeds of the acceptance check: never used in design.
REPORT_SEEDS: tuple[int, ...] = (11, 12, 13)
#: The comfort points whose Wz ratio the envelope bounds (the floor above the bogie centres
#: and the car centre); the deflection bound applies at every point.
WZ_COMFORT_POINTS: tuple[str, ...] = ('B1_C', 'C_C', 'B2_C')
#: Criteria, in table order: worst Wz ratio at the four actuator positions, worst Wz ratio
#: at :data:`WZ_COMFORT_POINTS`, worst max-deflection ratio at every point, max force over
#: the force limit, and the share of a rest after a hard kick spent at a limit (a limit
#: cycle: :func:`rail_core.control.evaluation.limit_cycle_check`).
CRITERIA: tuple[str, ...] = ('wz_positions', 'wz_comfort_points', 'deflection', 'force',
                             'limit_cycle')
#: Upper bound of each criterion (a value equal to its target, to :data:`ROUNDING`, meets it).
ENVELOPE_TARGETS: dict[str, float] = dict(wz_positions=0.75, wz_comfort_points=0.85,
                                          deflection=1.00, force=1.00, limit_cycle=0.0)
#: A criterion is met when its value exceeds the target by no more than this: the rounding
#: of an active/passive ratio (the zero controller reproduces the passive ratios within
#: 2e-11), so that a tie with the passive vehicle meets a target of 1.
ROUNDING = 1e-9
#: The margin of a run that has no figures (as :func:`rail_core.control.tuning.tune`
#: scores a point it cannot evaluate): larger than any evaluable controller's.
FAILED_MARGIN = 10.0


@dataclass(frozen=True)
class Condition:
    """One operating condition: ``name`` and the :class:`EvalSpec` fields it sets
    (``fields``: ``(field, value)`` pairs); ``case`` starts from
    :meth:`EvalSpec.for_case` of that thesis case."""
    name: str
    fields: tuple[tuple[str, Any], ...] = ()
    case: int | None = None

    def __post_init__(self):
        known = {f.name for f in dataclasses.fields(EvalSpec)}
        bad = [k for k, _ in self.fields if k not in known]
        if bad:
            raise ValueError(f'condition {self.name!r}: {bad} are not EvalSpec fields')

    @property
    def settings(self) -> dict[str, Any]:
        """The fields this condition sets (a thesis case's fields included)."""
        out = {}
        if self.case is not None:
            spec = EvalSpec.for_case(self.case)
            out = {k: getattr(spec, k) for k in ('speed_kmh', 'irregularity_factor',
                                                   'payload', 'radius_m', 'cant_m')}
        out.update(self.fields)
        return out

    def spec(self, **common) -> EvalSpec:
        """The :class:`EvalSpec` of this condition with the ``common`` fields (seed, length,
        scenario, noise ...), which must not be fields the condition sets."""
        clash = sorted(set(common) & set(self.settings))
        if clash:
            raise ValueError(f'condition {self.name!r} sets {", ".join(clash)}')
        kw = dict(self.fields, **common)
        return EvalSpec.for_case(self.case, **kw) if self.case is not None else EvalSpec(**kw)


def _speeds(prefix: str, speeds, **fields) -> tuple[Condition, ...]:
    return tuple(Condition(f'{prefix} {v:g}', (('speed_kmh', float(v)),) +
                           tuple(fields.items())) for v in speeds)


#: The envelope: thesis cases 1-5 (Section 5.3.1), ERRI high from 80 to 250 km/h, full
#: payload, FRA class 4 track, and the high-fidelity vehicle model.  Cases 4 and 5 have the
#: same runs as ``erri-high 200`` and ``full-payload 200`` (the thesis's measured track is
#: not public: a generated ERRI high record stands in for it); such duplicates are run once.
ENVELOPE: tuple[Condition, ...] = (
    tuple(Condition(f'case {c}', case=c) for c in range(1, 6))
    + _speeds('erri-high', (80, 120, 160, 200, 250), spectrum='erri-high')
    + _speeds('full-payload', (120, 200), payload='full')
    + _speeds('fra-4', (160,), spectrum='fra-4')
    + _speeds('high-fidelity', (120, 200), fidelity='high'))


def condition_by_name(name: str, conditions: Sequence[Condition] = ENVELOPE) -> Condition:
    for c in conditions:
        if c.name == name:
            return c
    raise KeyError(f'no condition {name!r}; known: {", ".join(c.name for c in conditions)}')


def run_figures(controller: Controller, spec: EvalSpec, cache=None) -> dict:
    """The criteria of one :func:`evaluate` run, or the reason it has none.

    Returns ``{'failed': False, <criterion>: value ..., 'max_force_n', 'limits_applied'}``
    or ``{'failed': True, 'reason': text}`` when the run raises (an unstable closed loop,
    an unusable track, any error) or gives a non-finite figure.
    """
    try:
        r = evaluate(controller, spec, cache=cache)
    except Exception as exc:  # every failure is a row with its reason, never a hole
        return dict(failed=True, reason=f'{type(exc).__name__}: {exc}')
    pos = r['positions']
    fig = dict(wz_positions=max(pos[p]['wz_ratio'] for p in POSITIONS),
               wz_comfort_points=max(pos[c]['wz_ratio'] for c in WZ_COMFORT_POINTS),
               deflection=max(v['deflection_ratio'] for v in pos.values()),
               force=r['max_force_n'] / r['force_limit_n'], limit_cycle=r['limit_cycle'])
    bad = [k for k, v in fig.items() if not math.isfinite(v)]
    if bad:
        return dict(failed=True, reason=f'non-finite {", ".join(bad)}')
    return dict(failed=False, **fig, max_force_n=r['max_force_n'],
                limits_applied=bool(r['limits_applied']))


def _judge(runs: Sequence[dict], targets: Mapping[str, float]) -> dict:
    """Worst over ``runs`` (each with a ``where`` label) of every criterion, margins,
    pass/fail and what fails."""
    ok = [r for r in runs if not r['failed']]
    failed = [r for r in runs if r['failed']]
    out: dict[str, Any] = {}
    where: dict[str, str | None] = {}
    for k in CRITERIA:
        if ok:
            worst = max(ok, key=lambda r: r[k])
            out[k], where[k] = worst[k], worst['where']
        else:
            out[k], where[k] = None, None
    margins = {k: None if out[k] is None else out[k] - targets[k] for k in CRITERIA}
    failing = [k for k in CRITERIA if out[k] is not None and out[k] > targets[k] + ROUNDING]
    if failed:
        failing.insert(0, 'run')
        margin = FAILED_MARGIN
    else:
        margin = max(margins.values())
    # The spread over the runs, beside their worst: how many runs (seeds) meet every target,
    # and the share of runs meeting each criterion (a failed run meets none).
    meets = {k: [not r['failed'] and r[k] <= targets[k] + ROUNDING for r in runs]
             for k in CRITERIA}
    out.update(runs_passed=sum(all(m) for m in zip(*meets.values())), runs_total=len(runs),
               met_share={k: sum(v) / len(v) for k, v in meets.items()})
    out.update(margins=margins, worst_margin=margin, passed=not failing,
               failing=failing, where=where,
               failed_runs=[dict(where=r['where'], reason=r['reason']) for r in failed],
               limits_applied=any(r.get('limits_applied') for r in ok))
    return out


def worst_margin(result: Mapping) -> float:
    """The largest ``value - target`` over criteria and conditions of an
    :func:`evaluate_envelope` result (<= :data:`ROUNDING`: every target met everywhere;
    :data:`FAILED_MARGIN` when a run failed): a tuning objective to minimise."""
    return float(result['worst']['worst_margin'])


def _labelled(controllers) -> list[tuple[str, Controller]]:
    if isinstance(controllers, Controller):
        return [(controllers.provenance.get('method') or 'controller', controllers)]
    if isinstance(controllers, Mapping):
        return list(controllers.items())
    return [(c.provenance.get('method') or f'controller {i + 1}', c) if isinstance(c, Controller)
            else tuple(c) for i, c in enumerate(controllers)]


def evaluate_envelope(controllers, seeds: Sequence[int] = REPORT_SEEDS, *,
                      conditions: Sequence[Condition] = ENVELOPE,
                      targets: Mapping[str, float] = ENVELOPE_TARGETS,
                      executor: Executor | None = None, progress: Progress | None = None,
                      cache=None, scenario: str | None = None, **common) -> list[dict]:
    """Run ``controllers`` over ``conditions`` x ``seeds`` and judge them on ``targets``.

    Parameters
    ----------
    controllers : Controller, mapping label -> Controller, or sequence of either
        (a sequence of ``(label, Controller)`` pairs too).  All runs of all controllers go
        to ``executor`` together.
    seeds : track seeds (:data:`REPORT_SEEDS` by default; :data:`DESIGN_SEEDS` for tuning).
    conditions : the condition set (:data:`ENVELOPE` by default).
    executor : where the runs go (default: serially in this process).
    progress : advanced once per run.
    cache : the on-disk cache of :func:`evaluate`.
    scenario : the vehicle scenario of every run; default: each controller's own
        (:attr:`~rail_core.control.controller_file.Controller.scenario`).
    **common : further :class:`EvalSpec` fields for every run (``length_m``, ``noise`` ...);
        they must not be fields a condition sets.

    Returns
    -------
    list of dict, one per controller, JSON-able: ``label``, ``scenario``, ``seeds``,
    ``targets``; ``conditions``: per condition ``name``, ``settings``, ``runs`` (per seed:
    the criteria of :func:`run_figures` or its failure ``reason``) and the worst over its
    seeds (each criterion, ``margins``, ``worst_margin``, ``passed``, ``failing``: the
    criteria over target, ``'run'`` first when a run failed, ``failed_runs`` with reasons)
    and the spread over its seeds (``runs_passed`` of ``runs_total`` meet every target;
    ``met_share``: per criterion, the share of runs meeting it);
    ``worst``: the same over all conditions, ``where`` naming the condition and seed of each
    worst value; ``passed`` and ``worst_margin`` (:func:`worst_margin`).
    """
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError('at least one seed is needed')
    if len(set(seeds)) != len(seeds):
        raise ValueError(f'seeds repeat: {seeds}')
    if 'seed' in common:
        raise ValueError('give the track seeds as seeds, not seed')
    labelled = _labelled(controllers)
    executor = executor or Executor()
    calls: list[Call] = []
    plan = []   # per controller: scenario, per condition: [(seed, call index)]
    for label, ctrl in labelled:
        scen = scenario or ctrl.scenario
        unique: dict[EvalSpec, int] = {}
        rows = []
        for cond in conditions:
            row = []
            for s in seeds:
                spec = cond.spec(seed=s, scenario=scen, **common)
                if spec not in unique:
                    unique[spec] = len(calls)
                    calls.append(Call(run_figures, (ctrl, spec), dict(cache=cache),
                                      f'{label}: {cond.name} seed {s}'))
                row.append((s, unique[spec]))
            rows.append(row)
        plan.append((scen, rows))
    if progress is not None:
        progress.set_total(len(calls))
    figures = executor.map(calls, progress)
    out = []
    for (label, _), (scen, rows) in zip(labelled, plan):
        conds, every = [], []
        for cond, row in zip(conditions, rows):
            runs = [dict(figures[i], seed=s, where=f'{cond.name} seed {s}') for s, i in row]
            every += runs
            judged = _judge(runs, targets)
            conds.append(dict(name=cond.name, settings=cond.settings, runs=runs, **judged))
        worst = _judge(every, targets)
        out.append(dict(label=label, scenario=scen, seeds=seeds, targets=dict(targets),
                        conditions=conds, worst=worst, passed=worst['passed'],
                        worst_margin=worst['worst_margin'], runs=len(every),
                        distinct_runs=len({i for row in rows for _, i in row})))
    return out
