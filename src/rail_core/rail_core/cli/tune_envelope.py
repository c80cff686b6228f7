"""``rail tune --envelope``: robust tuning over the operating envelope, both families.

The flags (``--envelope``, ``--length``, ``--pareto``, ``--compare``), their checks and the
report of ``rail tune`` (:mod:`rail_core.cli.cmd_control`); the search is
:func:`rail_core.control.envelope_tuning.tune_envelope`.  Besides the controller file it
writes ``<out>.pareto.json`` (what the search saw: the non-dominated worst comfort and
deflection figures per point and over the envelope), which ``--compare`` of another run
draws beside its own, and ``rail pareto`` lists and draws.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rail_core.cli import CliError, checks
from rail_core.cli.envelope import parse_seeds
from rail_core.control.controller_file import ControllerFileError, load_controller, save_controller
from rail_core.control.envelope import (CRITERIA, ENVELOPE, ENVELOPE_TARGETS, REPORT_SEEDS,
                                        condition_by_name)
from rail_core.control.envelope_tuning import (FAMILIES, conditions_at, pareto_front,
                                               plot_pareto, schedule_speeds, tune_envelope)
from rail_core.control.sweep import Progress, SweepError
from rail_core.report import format_table, print_json

__all__ = ['add_flags', 'check_args', 'load_front', 'pareto_path', 'run', 'show_fronts']


def add_flags(p) -> None:
    """The envelope flags of ``rail tune``."""
    p.add_argument('--envelope', action='store_true',
                   help='tune over the operating envelope (rail evaluate --envelope) on the '
                        'design seeds by CMA-ES: skyhook as a speed schedule (one search of '
                        '--evaluations per envelope speed), h2 as one design; writes '
                        '<out>.pareto.json beside --out')
    p.add_argument('--length', type=float, default=2000.0, metavar='M',
                   help='length of every run (default 2000 m)')
    p.add_argument('--conditions', default=None, metavar='LIST',
                   help='--envelope: tune on these conditions of the envelope only (names '
                        "separated by commas, e.g. 'erri-high 120,case 2'; default: all)")
    p.add_argument('--pareto', metavar='FILE.png',
                   help='--envelope: draw the Pareto front of the search (and of --compare)')
    p.add_argument('--compare', action='append', default=[], metavar='FILE.pareto.json',
                   help="--pareto: another run's front drawn beside this one (repeatable)")


def pareto_path(out) -> Path:
    """Where the front of a tuning run writing ``out`` goes: ``<out stem>.pareto.json``."""
    out = Path(out)
    return out.with_name(out.stem + '.pareto.json')


def _pairs(value, where: str) -> list:
    """``value`` as a list of finite (comfort score, deflection ratio) pairs, or ValueError."""
    a = np.asarray(value, dtype=float)
    if a.size == 0:
        return []
    if a.ndim != 2 or a.shape[1] != 2 or not np.isfinite(a).all():
        raise ValueError(f'{where} must be a list of finite [comfort, deflection] pairs')
    return a.tolist()


def load_front(path: str, flag: str = '--compare') -> tuple[str, dict, dict]:
    """``(label, front, file)`` of a ``<out>.pareto.json`` of ``rail tune --envelope``,
    its pairs checked; a missing or malformed file is a :class:`CliError` naming ``flag``."""
    p = checks.input_file(path, flag)
    try:
        d = json.loads(p.read_text())
        front = d['front']
        front = dict(points={str(k): _pairs(v, f'front.points[{k!r}]')
                             for k, v in front['points'].items()},
                     envelope=_pairs(front['envelope'], 'front.envelope'))
        label = d.get('label') or p.stem
        if not isinstance(label, str):
            raise TypeError('label must be text')
        return label, front, d
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise CliError(f'{flag} {path}: not a pareto file of rail tune --envelope '
                       f'({type(exc).__name__}: {exc})') from None


def _load_front(path: str) -> tuple[str, dict]:
    label, front, _ = load_front(path, '--compare')
    return label, front


def _unique(label: str, taken) -> str:
    """``label``, or ``label #2``, ``#3`` ... where it is taken: two runs stay two curves."""
    name, n = label, 2
    while name in taken:
        name, n = f'{label} #{n}', n + 1
    return name


def show_fronts(args) -> int:
    """``rail pareto``: list the envelope fronts of tuning runs and draw them."""
    if args.out:
        checks.output_file(args.out, '--out', ('.png',))
    fronts, listed = {}, []
    for path in args.fronts:
        label, front, d = load_front(path, 'rail pareto')
        label = _unique(label, fronts)
        fronts[label] = front
        env = front['envelope']
        # the point nearest the targets (1, 1): the smallest of its larger coordinate
        near = min(env, key=lambda cd: (max(cd), cd[0])) if env else None
        seeds = d.get('seeds')
        listed.append(dict(label=label, path=str(path), controller=d.get('controller'),
                           seeds=seeds if isinstance(seeds, list) else None,
                           envelope=env, nearest=near,
                           meets_targets=bool(near is not None and max(near) <= 1.0)))
    if args.json:
        print_json(dict(fronts=listed, out=args.out))
    else:
        rows = [[f['label'], ','.join(map(str, f['seeds'])) if f['seeds'] else 'design',
                 len(f['envelope'])] +
                (list(f['nearest']) if f['nearest'] else ['-', '-']) +
                [min((c for c, _ in f['envelope']), default='-'),
                 min((dd for _, dd in f['envelope']), default='-'),
                 'yes' if f['meets_targets'] else 'no'] for f in listed]
        print(format_table(['front', 'seeds', 'points', 'nearest: comfort / target',
                            'nearest: deflection ratio', 'best comfort / target',
                            'best deflection ratio', 'every target met'], rows,
                           floatfmt='.3f',
                           title='Pareto fronts over the envelope (worst comfort ratio / its '
                                 'target, worst max-deflection ratio; <= 1 meets)'))
        print('nearest: the point of a front whose larger coordinate is smallest. seeds: '
              "'design' is what a search (rail tune --envelope) saw on its design seeds; a "
              'front of rail evaluate --envelope --front names its seeds. Our own vehicle '
              "model and generated tracks, not the thesis's.")
    if args.out:
        plot_pareto(args.out, fronts)
        if not args.json:
            print(f'wrote {args.out}')
    return 0


def check_args(args) -> dict:
    """Check every flag before any work; the settings of the search."""
    if not args.envelope:
        for flag, v in (('--pareto', args.pareto), ('--compare', args.compare),
                        ('--conditions', args.conditions)):
            if v:
                raise CliError(f'{flag} goes with --envelope')
        if args.method == 'h2':
            raise CliError('--method h2 is tuned with --envelope only (one design over '
                           'every condition); without it rail tune takes skyhook')
        return {}
    checks.output_file(args.out, '--out', ('.json',))
    checks.output_file(pareto_path(args.out), '--out (its .pareto.json)')
    if args.pareto:
        checks.output_file(args.pareto, '--pareto', ('.png',))
    compare = [_load_front(c) for c in args.compare]
    if args.compare and not args.pareto:
        raise CliError('--compare goes with --pareto (it adds fronts to the picture)')
    checks.int_at_least(args.evaluations, '--evaluations', 1)
    checks.positive(args.rate, '--rate', 'Hz')
    checks.positive(args.length, '--length', 'm')
    seeds, _ = parse_seeds(args.seeds or 'design')
    seen = sorted(set(seeds) & set(REPORT_SEEDS))
    if seen:
        raise CliError(f'--seeds: {", ".join(map(str, seen))} are report seeds (the '
                       f'acceptance check, {",".join(map(str, REPORT_SEEDS))}): a design '
                       f'never sees them; tune on the design seeds or others')
    conditions = list(ENVELOPE)
    if args.conditions is not None:
        try:
            conditions = [condition_by_name(n.strip()) for n in args.conditions.split(',')
                          if n.strip()]
        except KeyError as exc:
            raise CliError(f'--conditions: {exc.args[0]}') from None
        if not conditions:
            raise CliError('--conditions: no condition given')
    speeds = None
    if args.speeds is not None:
        if args.method == 'h2':
            raise CliError('--speeds: the h2 family is one design for every speed')
        try:
            speeds = sorted({float(v) for v in args.speeds.split(',')})
        except ValueError:
            raise CliError(f'--speeds takes km/h separated by commas, got {args.speeds!r}') \
                from None
        known = schedule_speeds(conditions)
        off = [v for v in speeds if not conditions_at(v, conditions)]
        if off or len(speeds) < 2:
            raise CliError(f'--speeds: a schedule takes two or more of the envelope\'s speeds '
                           f'({", ".join(f"{v:g}" for v in known)}), got {args.speeds!r}')
    start = None
    if args.start:
        try:
            start = load_controller(args.start)
        except ControllerFileError as exc:
            raise CliError(str(exc)) from None
    family = args.method
    n_points = 1 if not FAMILIES[family] else len(speeds or schedule_speeds(conditions))
    if FAMILIES[family] and n_points < 2:
        raise CliError(f'--conditions: a schedule needs conditions at two or more speeds, '
                       f'got {", ".join(c.name for c in conditions)}')
    return dict(family=family, seeds=seeds, speeds=speeds, start=start, compare=compare,
                conditions=conditions, total=args.evaluations * n_points)


def run(args, executor) -> int:
    """``rail tune --envelope``: search, write the controller and its front, report."""
    cfg = check_args(args)
    try:
        with executor, Progress.auto(cfg['total'], 'rail tune --envelope',
                                     quiet=args.json) as bar:
            res = tune_envelope(family=cfg['family'], scenario=args.scenario,
                                speeds=cfg['speeds'], seeds=cfg['seeds'],
                                conditions=cfg['conditions'],
                                evaluations=args.evaluations, start=cfg['start'],
                                rate_hz=args.rate, executor=executor, bar=bar, note=bar.note,
                                cache=not args.no_cache, length_m=args.length)
    except SweepError as exc:
        raise CliError(f'tune: {exc}') from None
    except ValueError as exc:
        raise CliError(f'tune: {exc}') from None
    ctrl = res.controller
    ctrl.provenance['tuned'].update(seconds=res.seconds, length_m=args.length)
    save_controller(ctrl, args.out)
    front = pareto_front(res.points)
    label = f'{cfg["family"]} ({args.scenario}) {Path(args.out).stem}'
    pp = pareto_path(args.out)
    pp.write_text(json.dumps(dict(label=label, controller=str(args.out), front=front),
                             indent=1))
    if args.pareto:
        fronts = {label: front}
        for other, fr in cfg['compare']:
            fronts[_unique(other, fronts)] = fr
        plot_pareto(args.pareto, fronts)
    def names(p):
        if len(p.conditions) == len(ENVELOPE) and p.speed_kmh is None:
            return f'every condition of the envelope ({len(ENVELOPE)})'
        return ', '.join(p.conditions)
    rows = [[('all' if p.speed_kmh is None else f'{p.speed_kmh:g}'), names(p),
             p.evaluations, p.objective] + [p.worst[k] for k in CRITERIA] +
            ['yes' if p.objective <= 0 else 'no'] for p in res.points]
    out = dict(path=str(args.out), pareto=str(pp), family=cfg['family'],
               scenario=args.scenario, seeds=cfg['seeds'], seconds=res.seconds,
               objective=res.objective,
               points=[dict(speed_kmh=p.speed_kmh, conditions=p.conditions,
                            evaluations=p.evaluations, objective=p.objective,
                            worst={k: p.worst[k] for k in CRITERIA}) for p in res.points],
               front=front)
    if args.json:
        print_json(out)
        return 0
    print(format_table(['km/h', 'conditions', 'candidates', 'objective', 'Wz ratio positions',
                        'Wz ratio comfort pts', 'defl ratio', 'force / limit', 'limit cycle',
                        'all targets'],
                       rows, floatfmt='.3f',
                       title=f'rail tune --envelope {label}, design seeds '
                             f'{",".join(map(str, cfg["seeds"]))}, {args.length:g} m runs '
                             f'(targets '
                             f'{", ".join(f"{ENVELOPE_TARGETS[k]:.2f}" for k in CRITERIA)})'))
    print(f'wrote {args.out} and {pp} after {res.seconds:.0f} s; objective '
          f'{res.objective:+.4f} (<= 0: every target met on the design seeds). Check it on '
          f'the report seeds: rail evaluate --envelope --controller {args.out}')
    if args.pareto:
        print(f'wrote {args.pareto}')
    return 0
