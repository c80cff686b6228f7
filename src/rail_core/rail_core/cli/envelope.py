"""``rail evaluate --envelope``: controllers side by side over the operating envelope.

The flags (``--envelope``, ``--seeds``, ``--fidelity``), their checks and the envelope
table of ``rail evaluate`` (:mod:`rail_core.cli.cmd_control`); the numbers come from
:func:`rail_core.control.envelope.evaluate_envelope`.
"""
from __future__ import annotations

import json
from pathlib import Path

from rail_core.cli import CliError, checks
from rail_core.control.controller_file import ControllerFileError, load_controller
from rail_core.control.envelope import (CRITERIA, DESIGN_SEEDS, ENVELOPE, ENVELOPE_TARGETS,
                                        REPORT_SEEDS, WZ_COMFORT_POINTS, evaluate_envelope)
from rail_core.control.envelope_tuning import comfort_score, non_dominated
from rail_core.control.evaluation import KICK_GAINS
from rail_core.control.sweep import Progress, SweepError
from rail_core.report import format_table, print_json
from rail_core.track.irregularities import TrackFileError

__all__ = ['add_flags', 'check_args', 'controller_paths', 'parse_seeds', 'run']

SEED_SETS = {'report': REPORT_SEEDS, 'design': DESIGN_SEEDS}
#: The most seeds one command takes: 1000 seeds are 15 000 runs of 2 km, about 8 hours on
#: two workers here; a slip of a range's digits should not start weeks of work.
MAX_SEEDS = 1000
#: Options of a single run that the envelope's conditions set: refused with --envelope.
OVERRIDDEN = (('case', '--case'), ('track', '--track'), ('speed', '--speed'),
              ('spectrum', '--spectrum'), ('payload', '--payload'),
              ('fidelity', '--fidelity'), ('seed', '--seed'))
CRITERION_LABELS = dict(wz_positions='Wz positions', wz_comfort_points='Wz comfort points',
                        deflection='deflection', force='force', limit_cycle='limit cycle',
                        run='run failed')


def add_flags(p) -> None:
    """The envelope and fidelity flags of ``rail evaluate``."""
    p.add_argument('--fidelity', choices=('default', 'high'), default=None,
                   help='vehicle model of a single run (default: default; high: more car-body '
                        'and bogie-frame modes, seated passengers)')
    p.add_argument('--envelope', action='store_true',
                   help=f'run every controller over the operating envelope ({len(ENVELOPE)} '
                        f'conditions: thesis cases 1-5, ERRI high 80-250 km/h, full payload, '
                        f'FRA class 4, high-fidelity model) on --seeds and give the worst per '
                        f'condition and over all')
    p.add_argument('--seeds', default=None, metavar='LIST',
                   help=f"track seeds of --envelope: 'report' (default: "
                        f"{','.join(map(str, REPORT_SEEDS))}, never used in design), 'design' "
                        f"({','.join(map(str, DESIGN_SEEDS))}) or a comma-separated list of "
                        f"seeds and ranges (21-40); with more than 3 seeds the table adds the "
                        f"share of runs meeting each target")
    p.add_argument('--front', default=None, metavar='FILE.pareto.json',
                   help='--envelope: write the controllers\' Pareto front (worst comfort over '
                        'its target against worst deflection ratio, each controller one '
                        'point; one that failed a run or cycled after the kicks left out) '
                        'as a pareto file that rail pareto draws beside the searches\' fronts')
    p.add_argument('--front-label', default=None, metavar='TEXT',
                   help='--front: the front\'s name in rail pareto (default: the file\'s)')


def parse_seeds(text: str) -> tuple[list[int], str | None]:
    """``(seeds, set name or None)`` of a ``--seeds`` value."""
    if text in SEED_SETS:
        return list(SEED_SETS[text]), text
    usage = ("--seeds takes 'report', 'design' or track seeds >= 0 and ranges FIRST-LAST "
             f"separated by commas (e.g. {','.join(map(str, REPORT_SEEDS))} or 21-40)")
    seeds = []
    for item in text.split(','):
        first, dash, last = item.strip().partition('-')
        try:
            lo = int(first)
            hi = int(last) if dash else lo
        except ValueError:
            raise CliError(f'{usage}, got {text!r}') from None
        if lo < 0 or hi < lo:
            raise CliError(f'{usage}, got {text!r}')
        seeds += range(lo, hi + 1)
    if len(set(seeds)) != len(seeds):
        raise CliError(f'--seeds: a seed repeats in {text!r}')
    if len(seeds) > MAX_SEEDS:
        raise CliError(f'--seeds: {len(seeds)} seeds, at most {MAX_SEEDS} (each runs every '
                       f'condition of the envelope)')
    name = next((k for k, v in SEED_SETS.items() if tuple(seeds) == v), None)
    return seeds, name


def controller_paths(args) -> list[str]:
    """The controller files of ``--controller`` (repeated, or comma-separated)."""
    paths = [p for value in args.controller for p in value.split(',') if p.strip()]
    if not paths:
        raise CliError('--controller: no file given')
    return paths


def check_args(args) -> bool:
    """Check the envelope flags; True when this is an ``--envelope`` run.  A single run
    gets its defaults for the flags the envelope refuses (``--seed`` 1, ``--fidelity``
    default)."""
    if not args.envelope:
        if args.seeds is not None:
            raise CliError('--seeds goes with --envelope; a single run takes --seed')
        if args.front is not None or args.front_label is not None:
            raise CliError('--front and --front-label go with --envelope')
        args.seed = 1 if args.seed is None else args.seed
        args.fidelity = args.fidelity or 'default'
        return False
    given = [flag for attr, flag in OVERRIDDEN if getattr(args, attr) is not None]
    if given:
        raise CliError(f'--envelope sets the speed, track, payload, fidelity and seeds of '
                       f'every condition; drop {", ".join(given)} (--seeds LIST picks the '
                       f'track seeds)')
    args.seeds, args.seed_set = parse_seeds('report' if args.seeds is None else args.seeds)
    if args.front_label is not None and args.front is None:
        raise CliError('--front-label names the front of --front FILE.pareto.json')
    if args.front is not None:
        if not args.front.endswith('.pareto.json'):
            raise CliError(f'--front must end in .pareto.json, got {Path(args.front).name!r}')
        checks.output_file(args.front, '--front', ('.json',))
    return True


def _labels(paths: list[str]) -> list[str]:
    stems = [Path(p).stem for p in paths]
    return [s if stems.count(s) == 1 else p for s, p in zip(stems, paths)]


def run(args, executor) -> int:
    """``rail evaluate --envelope``: the table (or ``--json``) for every controller."""
    checks.positive(args.length, '--length', 'm')
    paths = controller_paths(args)
    controllers = []
    for path, label in zip(paths, _labels(paths)):
        try:
            ctrl = load_controller(path)
        except ControllerFileError as exc:
            raise CliError(str(exc))
        if ctrl.provenance.get('bound'):
            label += ' [BOUND]'
        controllers.append((label, ctrl))
    common = dict(length_m=args.length)
    if args.no_noise:
        common['noise'] = None
    if getattr(args, 'run_in', None) is not None:
        common['run_in_s'] = args.run_in
    try:
        with executor, Progress.auto(0, 'rail evaluate --envelope', quiet=args.json) as bar:
            results = evaluate_envelope(controllers, args.seeds, executor=executor,
                                        progress=bar, cache=not args.no_cache,
                                        scenario=args.scenario, **common)
    except (ValueError, TrackFileError, SweepError) as exc:
        raise CliError(str(exc)) from None
    for r, path in zip(results, paths):
        r['controller_file'] = path
    if args.front:
        write_front(args.front, results, args.seeds, args.length, args.front_label)
    if args.json:
        print_json(dict(conditions=[c.name for c in ENVELOPE], seeds=args.seeds,
                        seed_set=args.seed_set, length_m=args.length,
                        targets=dict(ENVELOPE_TARGETS), controllers=results))
        return 0
    print_table(results, args.seeds, args.seed_set, args.length)
    return 0


def write_front(path, results: list[dict], seeds, length_m: float,
                label: str | None = None) -> dict:
    """Write the Pareto front of envelope results (``results``: one per controller, as
    :func:`~rail_core.control.envelope.evaluate_envelope` returns them) to ``path``, in the
    format of ``rail tune --envelope``'s ``.pareto.json``: each controller one point
    (:func:`~rail_core.control.envelope_tuning.comfort_score` of its worst, worst
    deflection ratio), the non-dominated ones as the envelope's front.  A controller
    with a failed run or a limit cycle after the kicks is listed with the reason and left
    out of the front, as a search leaves such candidates out of its own."""
    members = []
    for r in results:
        w = r['worst']
        out = ('a run failed' if w['failed_runs'] else
               'a limit cycle after the kicks' if (w['limit_cycle'] or 0) > 0 else None)
        members.append(dict(controller=r.get('controller_file', r['label']), label=r['label'],
                            comfort=None if w['failed_runs'] else comfort_score(w),
                            deflection=w['deflection'], left_out=out))
    front = non_dominated([(m['comfort'], m['deflection']) for m in members
                           if m['left_out'] is None])
    d = dict(label=label or Path(path).name.removesuffix('.pareto.json'),
             controller=[m['controller'] for m in members],
             seeds=list(seeds), length_m=length_m, members=members,
             front=dict(points={}, envelope=[list(p) for p in front]))
    tmp = Path(str(path) + '.tmp')
    tmp.parent.mkdir(parents=True, exist_ok=True)
    tmp.write_text(json.dumps(d, indent=1))
    tmp.replace(path)
    return d


def _failing_text(row: dict) -> str:
    if row['passed']:
        return ''
    parts = []
    for k in row['failing']:
        if k == 'run':
            seeds = sorted({f['where'].rsplit(' seed ', 1)[-1] for f in row['failed_runs']})
            parts.append(f'run failed (seed {",".join(seeds)})')
        else:
            parts.append(CRITERION_LABELS[k])
    return ', '.join(parts)


def _row(name: str, label: str, row: dict) -> tuple:
    return (name, label, *(row[k] for k in CRITERIA), 'PASS' if row['passed'] else 'FAIL',
            f"{row['runs_passed']}/{row['runs_total']}", _failing_text(row))


def _verdict(r: dict) -> str:
    w = r['worst']
    if r['passed']:
        return f"{r['label']} PASS (worst margin {w['worst_margin']:+.3f})"
    if 'run' in w['failing']:
        return f"{r['label']} FAIL ({len(w['failed_runs'])} of {r['runs']} runs failed)"
    k = max((k for k in CRITERIA if w['margins'][k] is not None), key=lambda k: w['margins'][k])
    return (f"{r['label']} FAIL (worst margin {w['worst_margin']:+.3f}: "
            f"{CRITERION_LABELS[k]} at {w['where'][k]})")


def print_table(results: list[dict], seeds, seed_set, length_m) -> None:
    """The envelope table: a row per condition and controller, the worst of all per
    controller, the reasons of failed runs, and a last line with PASS/FAIL per controller."""
    t = ENVELOPE_TARGETS
    print(f"Operating envelope on the full model: {len(results[0]['conditions'])} conditions x "
          f"seeds {','.join(map(str, seeds))}"
          f"{f' ({seed_set} seeds)' if seed_set else ''}, {length_m:g} m each; worst over "
          f"the seeds.  Targets: Wz ratio <= {t['wz_positions']:.2f} at the actuator positions, "
          f"<= {t['wz_comfort_points']:.2f} at {', '.join(WZ_COMFORT_POINTS)}; max-deflection "
          f"ratio <= {t['deflection']:.2f} at every point; max force <= the force limit; "
          f"no limit cycle (the share of a rest after a hard kick spent at a limit is 0, with the "
          f"controller's force x {' and x '.join(f'{g:g}' for g in KICK_GAINS)}).")
    rows = []
    for i, cond in enumerate(results[0]['conditions']):
        for r in results:
            rows.append(_row(cond['name'], r['label'], r['conditions'][i]))
    for r in results:
        rows.append(_row('WORST OF ALL', r['label'], r['worst']))
    print(format_table(['condition', 'controller', 'Wz ratio positions',
                        'Wz ratio comfort pts', 'defl ratio', 'force / limit',
                        'limit cycle', 'result',
                        'seeds passing', 'failing'], rows, floatfmt='.3f'))
    for r in results:
        for f in r['worst']['failed_runs']:
            print(f"- {r['label']}, {f['where']}: {f['reason']}")
        if r['worst']['limits_applied']:
            print(f"- {r['label']}: force or rate limits reached in some runs (simulated "
                  f"step by step with the limits applied)")
    if len(seeds) > 3:
        print(_shares(results))
    print('envelope: ' + '; '.join(_verdict(r) for r in results))


def _shares(results: list[dict]) -> str:
    """Per controller, the share of all runs meeting each target (on many seeds the
    spread says more than the worst seed)."""
    lines = ['Share of runs meeting each target (all conditions x seeds):']
    for r in results:
        w = r['worst']
        parts = [f"{CRITERION_LABELS[k]} {100 * w['met_share'][k]:.0f} %" for k in CRITERIA]
        lines.append(f"- {r['label']}: {', '.join(parts)}; every target "
                     f"{w['runs_passed']}/{w['runs_total']} runs")
    return '\n'.join(lines)
