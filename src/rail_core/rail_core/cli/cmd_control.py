"""``rail design``, ``rail evaluate`` and ``rail tune``: controllers judged on the full model."""
from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

from rail_core.cli import CliError, checks
from rail_core.cli import envelope as envelope_cli
from rail_core.cli import tune_envelope as tune_envelope_cli
from rail_core.control.controller_file import ControllerFileError, load_controller, save_controller
from rail_core.control.envelope_tuning import start_gains
from rail_core.control.evaluation import (KICK_OVERDRIVE, KICK_S, REST_S, RUN_IN_S,
                                         SETTLE_S, EvalSpec, evaluate)
from rail_core.control.registry import check_options, get_method, method_names, options_help
from rail_core.control.schedule_design import (design_schedule, is_schedule_recipe,
                                               schedule_recipe)
from rail_core.control.sweep import Call, Executor, Progress, SweepError
from rail_core.control.target_lqg import deflection_floor
from rail_core.control.tuning import skyhook_parameterisation, tune
from rail_core.report import format_table, print_json
from rail_core.track.irregularities import TrackFileError, spectrum_names

#: ``rail design --help``: the ``--weights`` file, per method.
WEIGHTS_HELP = """\
--weights FILE.json holds one JSON object: the options of the --method, by key.  Keys the
method does not take are refused; a list of 4 is per position (FR, FL, RR, RL) for the LQ
weights and per mode (bounce, pitch, roll, warp) for skyhook, where one number stands
for all four.  Keys not given keep their defaults.

examples:
  rail design --method skyhook --weights sky.json --out sky-ctrl.json
      sky.json: {"c_sky": [3e5, 3e5, 1e5, 1e5], "hp_hz": 0.3, "c_flex": 2e4}
  rail design --method h2 --weights h2.json --out h2-ctrl.json
      h2.json: {"w_acc": 1.0, "w_defl": 2.0, "w_force": 10.0, "speed_kmh": 160}
  rail design --method lq-kalman --weights lq.json --out lq-ctrl.json
      lq.json: {"deflection": [300, 300, 300, 300], "acceleration": [1, 1, 1, 1]}

A speed schedule: the object holds "schedule", speed points (km/h) and each point's own
options over the shared ones, and optionally "default_kmh" (the design run while no speed
is known; default the highest).  A method that designs at a speed (speed_kmh) designs each
point at its own.  The points are independent designs: --workers N / --scheduler run them
in parallel.
  rail design --method target-lqg --weights s1.json --workers 2 --out s1-schedule.json
      s1.json: {"scenario": "1", "schedule": {"80": {"state_noise": 0.001}, "200": {}}}

keys per method (meaning, default):
"""


def register(sub) -> None:
    d = sub.add_parser('design', help='design a controller and write a controller file',
                       description='Design a controller by --method and write its controller '
                                   'file.', epilog=WEIGHTS_HELP + options_help(),
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    d.add_argument('--method', required=True, help='design method: ' + ', '.join(method_names()))
    d.add_argument('--model', metavar='FILE', help='design model file (model-based methods)')
    d.add_argument('--rate', type=float, default=1000.0, metavar='HZ', help='controller rate')
    d.add_argument('--weights', metavar='FILE.json',
                   help='method options / weights (JSON object; keys per method below)')
    d.add_argument('--out', required=True, metavar='FILE.json')
    add_cluster_flags(d)
    d.add_argument('--json', action='store_true')
    d.set_defaults(func=_design)

    b = sub.add_parser('bound', help='how low the rms deflection ratio can go with the '
                                     'comfort targets: a proof, not a search',
                       description='Bisection on the rms deflection ratio target of the '
                                   'target-weighted LQG with the Kalman filter of the true '
                                   'noises: a target whose dual is positive is out of reach '
                                   'for ANY controller from the eight measurements on the '
                                   'model (weak duality); one whose design meets every '
                                   'criterion is reachable. Takes about 1.5 min per target.')
    b.add_argument('--speed', type=float, default=200.0, metavar='KMH')
    b.add_argument('--scenario', default='parallel', choices=['parallel', '1'])
    b.add_argument('--payload', default='empty', choices=['empty', 'full'])
    b.add_argument('--wz-positions', type=float, default=0.75, metavar='RATIO')
    b.add_argument('--wz-comfort-points', type=float, default=0.85, metavar='RATIO')
    b.add_argument('--low', type=float, default=0.5, metavar='RATIO',
                   help='lowest rms deflection ratio target tried')
    b.add_argument('--high', type=float, default=1.2, metavar='RATIO',
                   help='highest rms deflection ratio target tried')
    b.add_argument('--steps', type=int, default=4, help='bisection steps after the ends')
    b.add_argument('--iterations', type=int, default=40, help='dual ascent iterations each')
    b.add_argument('--json', action='store_true')
    b.set_defaults(func=_bound)

    e = sub.add_parser('evaluate', help='closed loop on the FULL model against the passive '
                                        'vehicle (thesis Table 9.2 layout)')
    e.add_argument('--controller', required=True, metavar='FILE.json', action='append',
                   help='controller file (repeated or comma-separated: side by side)')
    src = e.add_mutually_exclusive_group()
    src.add_argument('--case', type=int, choices=(1, 2, 3, 4, 5))
    src.add_argument('--track', metavar='FILE.csv')
    e.add_argument('--speed', default=None, metavar='KMH',
                   help='speed (default 200 km/h; comma-separated list for a sweep)')
    e.add_argument('--spectrum', default=None,
                   help='generated track (default erri-high; comma-separated list for a sweep)')
    e.add_argument('--seed', type=int, default=None, help='track seed (default 1)')
    e.add_argument('--length', type=float, default=2000.0, metavar='M')
    e.add_argument('--payload', choices=('empty', 'full'), default=None)
    e.add_argument('--scenario', choices=('parallel', '1'), default=None,
                   help="'parallel' (passive elements kept) or '1' (anti-roll bars and "
                        "vertical dampers removed); default: what the controller was made for")
    e.add_argument('--no-noise', action='store_true', help='switch sensor noise off')
    envelope_cli.add_flags(e)
    e.add_argument('--run-in', type=float, default=RUN_IN_S, metavar='SECONDS',
                   help=f'simulated before t = 0 and not evaluated (default {RUN_IN_S:g} s; '
                        '0: the figures include the start-up transient)')
    _add_cache_flag(e)
    add_cluster_flags(e)
    e.add_argument('--json', action='store_true')
    e.set_defaults(func=_evaluate)

    t = sub.add_parser('tune', help='search the weights of a method against the real criteria')
    t.add_argument('--method', default='skyhook', choices=('skyhook', 'h2'),
                   help='skyhook, or (with --envelope) h2: observer + H2 on the comfort '
                        'criterion, its weights tuned')
    t.add_argument('--scenario', choices=('parallel', '1'), default='parallel')
    t.add_argument('--start', metavar='FILE.json', help='starting controller file (its gains)')
    t.add_argument('--evaluations', type=int, default=300,
                   help='candidates evaluated (with --envelope: per schedule point)')
    t.add_argument('--seeds', default=None,
                   help="track seeds evaluated together (default 1; with --envelope "
                        "'design': 1,2; report seeds are refused)")
    t.add_argument('--speeds', default=None,
                   help='speeds in km/h evaluated together (default 200; with --envelope the '
                        "schedule's points, default every speed of the envelope)")
    tune_envelope_cli.add_flags(t)
    t.add_argument('--rate', type=float, default=1000.0)
    t.add_argument('--out', required=True, metavar='FILE.json')
    _add_cache_flag(t)
    add_cluster_flags(t)
    t.add_argument('--json', action='store_true')
    t.set_defaults(func=_tune)

    pa = sub.add_parser('pareto', help='list and draw the Pareto fronts of rail tune '
                                       '--envelope runs',
                        description='The fronts of <out>.pareto.json files of rail tune '
                                    '--envelope (e.g. ros2_ws/controllers/*.pareto.json: one '
                                    'per family and scenario), worst comfort ratio over its '
                                    'target against worst max-deflection ratio over the '
                                    'envelope, listed with the point nearest the targets and '
                                    'drawn side by side with --out.')
    pa.add_argument('fronts', nargs='+', metavar='FILE.pareto.json')
    pa.add_argument('--out', metavar='FILE.png', help='draw the fronts to this PNG')
    pa.add_argument('--json', action='store_true')
    pa.set_defaults(func=tune_envelope_cli.show_fronts)


def add_cluster_flags(p) -> None:
    """``--workers N`` / ``--scheduler ADDRESS``: where the runs of a sweep go."""
    g = p.add_mutually_exclusive_group()
    g.add_argument('--workers', type=int, metavar='N',
                   help='run on a local Dask cluster of N worker processes (default: serially '
                        'in this process)')
    g.add_argument('--scheduler', metavar='tcp://HOST:PORT',
                   help='run on an existing Dask cluster (dask scheduler / dask worker on '
                        'machines with the project installed)')


def executor_from_args(args) -> Executor:
    """The :class:`Executor` of ``--workers`` / ``--scheduler`` (checked)."""
    if args.workers is not None and args.workers < 1:
        raise CliError(f'--workers must be >= 1, got {args.workers}')
    if args.scheduler is not None and not re.fullmatch(r'[a-z][a-z0-9+]*://\S+',
                                                       args.scheduler):
        raise CliError(f'--scheduler takes a Dask scheduler address such as '
                       f'tcp://127.0.0.1:8786, got {args.scheduler!r}')
    return Executor(workers=args.workers, scheduler=args.scheduler)


def _add_cache_flag(p) -> None:
    p.add_argument('--no-cache', action='store_true',
                   help='neither read nor write the cache of passive references, track '
                        'inputs and discretised plants (default: use it, in $RAIL_CACHE_DIR '
                        'or $XDG_CACHE_HOME/rail or ~/.cache/rail)')


def _read_weights(path) -> dict:
    checks.input_file(path, '--weights')
    try:
        options = json.loads(Path(path).read_text())
    except (UnicodeDecodeError, OSError) as exc:
        raise CliError(f'--weights {path}: cannot read ({exc})') from None
    except json.JSONDecodeError as exc:
        raise CliError(f'--weights {path}: not valid JSON ({exc.msg}, line {exc.lineno})') \
            from None
    if not isinstance(options, dict):
        raise CliError(f'--weights {path}: must hold a JSON object of method options '
                       f'(rail design --help lists them)')
    return options


def _design(args) -> int:
    try:
        method = get_method(args.method)
    except KeyError:
        raise CliError(f'unknown --method {args.method!r}; known: {", ".join(method_names())}')
    checks.output_file(args.out, '--out')
    checks.positive(args.rate, '--rate', 'Hz')
    options = _read_weights(args.weights) if args.weights else {}
    if args.model:
        checks.input_file(args.model, '--model')
        options['model_file'] = args.model
    if is_schedule_recipe(options):
        return _design_schedule(args, options)
    if args.workers is not None or args.scheduler is not None:
        raise CliError('--workers / --scheduler run the points of a schedule recipe (--weights '
                       'with "schedule"); a single design runs in this process')
    try:
        check_options(method, options)
    except ValueError as exc:
        raise CliError(f'--weights: {exc}') from None
    try:
        if method.iterative:
            # a design that iterates (target-lqg's dual ascent) shows its progress
            with Progress.auto(1, args.method, quiet=args.json) as bar:
                def step(k, n, worst):
                    if bar.total != n:
                        bar.set_total(n)
                    bar.advance(f'iteration {k}', postfix=f'worst criterion {worst:.3f}')
                ctrl = method.design(options, args.rate, progress=step)
        else:
            ctrl = method.design(options, args.rate)
    except (TypeError, ValueError, ControllerFileError) as exc:
        raise CliError(f'{args.method}: {exc}')
    ctrl.provenance.setdefault('method', args.method)
    if method.bound:
        ctrl.provenance['bound'] = 'NOT REALISABLE: upper bound only'
    path = save_controller(ctrl, args.out)
    info = dict(path=str(path), method=args.method, states=ctrl.n_states, rate_hz=ctrl.rate_hz,
                inputs=list(ctrl.input_names), bound=method.bound,
                anti_windup=ctrl.has_anti_windup)
    pred = ctrl.provenance.get('predicted')
    if pred:
        info['predicted'] = pred
    if args.json:
        print_json(info)
        return 0
    print(f'wrote {path}: {args.method}, {ctrl.n_states} states at {ctrl.rate_hz:g} Hz'
          + (', with anti-windup' if ctrl.has_anti_windup else '')
          + ('  [UPPER BOUND, NOT REALISABLE]' if method.bound else ''))
    if pred:
        _print_predicted(pred)
    return 0


def _design_schedule(args, options: dict) -> int:
    """``rail design`` of a schedule recipe: its points as one sweep, one file."""
    try:
        recipe = schedule_recipe(args.method, options)
    except ValueError as exc:
        raise CliError(f'--weights: {exc}') from None
    speeds = ', '.join(f'{v:g}' for v in recipe.speeds_kmh)
    try:
        with executor_from_args(args) as ex, \
                Progress.auto(len(recipe.points), f'{args.method} schedule',
                              quiet=args.json) as bar:
            if not args.json:
                print(f'designing {len(recipe.points)} points ({speeds} km/h)'
                      + (' in parallel' if ex.parallel else ''), file=sys.stderr, flush=True)
            ctrl = design_schedule(recipe, args.rate, ex, bar)
    except (TypeError, ValueError, ControllerFileError, SweepError) as exc:
        raise CliError(f'{args.method} schedule: {exc}')
    path = save_controller(ctrl, args.out)
    designs = ctrl.provenance['schedule_designs']
    info = dict(path=str(path), method=args.method, states=ctrl.n_states,
                rate_hz=ctrl.rate_hz, schedule_speeds_kmh=list(ctrl.schedule_speeds_kmh),
                default_kmh=ctrl.provenance['schedule_default_kmh'],
                anti_windup=ctrl.has_anti_windup,
                predicted={f'{v:g}': d['predicted'] for v, d in
                           zip(ctrl.schedule_speeds_kmh, designs) if 'predicted' in d})
    if args.json:
        print_json(info)
        return 0
    print(f'wrote {path}: {args.method} schedule of {len(designs)} designs at {speeds} km/h '
          f'(default {info["default_kmh"]:g}), {ctrl.n_states} states at {ctrl.rate_hz:g} Hz'
          + (', with anti-windup' if ctrl.has_anti_windup else ''))
    for v, pred in info['predicted'].items():
        print(f'  {v} km/h: worst criterion over its target '
              f'{pred["worst_normalised"]:.3f} (predicted)')
    return 0


def _print_predicted(pred: dict) -> None:
    """The continuous-time prediction of a target-weighted design, and what its dual says."""
    wz = pred['wz_ratio']
    print('predicted on the design model (Gaussian track, continuous time):')
    print('  Wz ratio  ' + '  '.join(f'{k.replace("acc_z_", "").replace("acc_", "")} '
                                     f'{v:.3f}' for k, v in wz.items()))
    print(f'  rms deflection ratio, worst point {max(pred["rms_deflection_ratio"].values()):.3f}'
          f'; rms force {pred["force_rms_n"] / 1e3:.2f} kN, rms force rate '
          f'{pred["rate_rms_n_per_s"] / 1e6:.3f} MN/s')
    worst, dual = pred['worst_normalised'], pred['dual']
    print(f'  worst criterion over its target {worst:.3f} (<= 1: every target met in the mean '
          f'square)')
    if not pred.get('dual_is_bound'):
        print(f'  dual {dual:+.3f}: not a bound (the Kalman filter is detuned: input_noise_n, '
              f'measurement_noise_scale or state_noise); set input_noise_n and state_noise 0 '
              f'for the certificate')
    elif dual > 0:
        print(f'  dual {dual:+.3f} > 0: NO controller from the eight measurements meets these '
              f'targets together on this model (rms force <= '
              f'{pred["force_rms_target_n"] / 1e3:.3g} kN, rms rate <= '
              f'{pred["rate_rms_target_n_per_s"] / 1e6:.3g} MN/s)')
    else:
        print(f'  dual {dual:+.3f} <= 0: no proof that the targets are out of reach')


def _bound(args) -> int:
    checks.positive(args.speed, '--speed', 'km/h')
    for flag in ('wz_positions', 'wz_comfort_points', 'low', 'high'):
        checks.positive(getattr(args, flag), '--' + flag.replace('_', '-'))
    checks.int_at_least(args.steps, '--steps', 0)
    checks.int_at_least(args.iterations, '--iterations', 1)
    if not args.low < args.high:
        raise CliError(f'--low ({args.low:g}) must be below --high ({args.high:g})')
    options = dict(speed_kmh=args.speed, scenario=args.scenario, payload=args.payload,
                   wz_positions=args.wz_positions, wz_comfort_points=args.wz_comfort_points,
                   iterations=args.iterations)
    say = (lambda text: None) if args.json else \
        (lambda text: print(f'[rail bound] {text}', file=sys.stderr, flush=True))
    try:
        res = deflection_floor(options, args.low, args.high, args.steps, progress=say)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    if args.json:
        print_json(res)
        return 0
    rows = [[f'{r["deflection"]:.4g}', f'{r["dual"]:+.4f}', f'{r["worst"]:.4f}',
             'out of reach (dual > 0)' if r['dual'] > 0 else
             'met' if r['worst'] <= 1.0 else 'undecided'] for r in res['runs']]
    print(format_table(['rms deflection target', 'dual', 'worst criterion', 'verdict'], rows))
    where = (f'{args.speed:g} km/h, {args.scenario}, {args.payload}, Wz <= '
             f'{args.wz_positions:g} / {args.wz_comfort_points:g}')
    lo, hi = res['out_of_reach'], res['met']
    if lo is not None and hi is not None:
        print(f'rms deflection ratio floor ({where}): above {lo:.4g} (out of reach for any '
              f'controller from the eight measurements), at most {hi:.4g} (met)')
    elif hi is not None:
        print(f'every target tried is met ({where}): the floor is at most {hi:.4g}')
    elif lo is not None:
        print(f'every target tried is out of reach ({where}): the floor is above {lo:.4g}')
    else:
        print(f'no target decided ({where}): raise --iterations')
    if res['undecided'] is not None:
        print(f'the search stopped at {res["undecided"]:.4g}, decided neither way: raise '
              f'--iterations')
    print('On our vehicle model with the Gaussian ERRI track, the eight measured signals with '
          'their sensor noise, rms force <= the force limit and rms rate <= the rate limit.')
    return 0


def _numbers(text: str, flag: str, kind=float) -> list:
    try:
        vals = [kind(v) for v in str(text).split(',') if v.strip()]
    except ValueError:
        raise CliError(f'{flag} takes {"integers" if kind is int else "numbers"} separated '
                       f'by commas, got {text!r}') from None
    if not vals:
        raise CliError(f'{flag} is empty')
    return vals


def _speeds(text: str, flag: str) -> list[float]:
    vals = _numbers(text, flag)
    for v in vals:
        if not (math.isfinite(v) and v > 0):
            raise CliError(f'{flag}: {v:g} is not a positive speed in km/h')
    return vals


def _check_evaluate_args(args) -> None:
    if args.track:
        checks.input_file(args.track, '--track')
    checks.positive(args.length, '--length', 'm')
    checks.non_negative(args.run_in, '--run-in')
    if args.seed < 0:
        raise CliError(f'--seed must be >= 0, got {args.seed}')
    if args.case is not None and (args.speed is not None or args.spectrum is not None):
        raise CliError('--case sets the speed and track; --speed and --spectrum go with '
                       'a generated or --track run')
    if args.track and args.spectrum is not None:
        raise CliError('--track is the track; --spectrum goes with a generated one')
    args.speed = '200' if args.speed is None else args.speed
    args.spectrum = 'erri-high' if args.spectrum is None else args.spectrum
    if args.case is None:
        _speeds(args.speed, '--speed')
        bad = [s for s in args.spectrum.split(',') if s not in spectrum_names()]
        if bad:
            raise CliError(f'--spectrum: unknown {", ".join(bad)}; known: '
                           f'{", ".join(spectrum_names())}')


def _specs_from_args(args, ctrl):
    scenario = args.scenario or ctrl.scenario
    common = dict(seed=args.seed, length_m=args.length, scenario=scenario,
                  run_in_s=args.run_in, fidelity=args.fidelity)
    if args.payload:
        common['payload'] = args.payload
    if args.no_noise:
        common['noise'] = None
    try:
        if args.case:
            return [EvalSpec.for_case(args.case, **common)]
        speeds = _speeds(args.speed, '--speed')
        if args.track:
            return [EvalSpec(track_file=args.track, speed_kmh=v, **common) for v in speeds]
        return [EvalSpec(speed_kmh=v, spectrum=s, **common)
                for s in args.spectrum.split(',') for v in speeds]
    except ValueError as exc:
        raise CliError(str(exc)) from None


def table_rows(result: dict):
    rows = []
    for name, p in result['positions'].items():
        rows.append((name, p['wz_passive'], p['wz_active'], p['wz_ratio'],
                     p.get('wz_y_ratio'), p['defl_max_passive_m'] * 1e3,
                     p['defl_max_active_m'] * 1e3, p['deflection_ratio'],
                     p['stroke_share']))
    return rows


def print_result(result: dict) -> None:
    s = result['spec']
    c = result['controller']
    aw = ', anti-windup' if c.get('anti_windup') else ''
    print(f"{c['method']} controller ({c['states']} states, {c['rate_hz']:g} Hz{aw}) on the "
          f"full model ({result['plant_states']} states), scenario {s['scenario']}, "
          f"{s['speed_kmh']:g} km/h, {s['spectrum'] if not s['track_file'] else s['track_file']}"
          f" x {s['irregularity_factor']:g}, seed {s['seed']}, payload {s['payload']}, "
          f"noise {'on' if s['noise'] else 'off'}")
    print(format_table(['position', 'Wz passive', 'Wz active', 'Wz ratio', 'Wz_y ratio',
                        'defl passive mm', 'defl active mm', 'defl ratio', 'stroke share'],
                       table_rows(result), floatfmt='.3f'))
    cr = result['criteria']
    print(f"force: max {result['max_force_n'] / 1e3:.2f} kN (limit "
          f"{result['force_limit_n'] / 1e3:.0f} kN), rms {result['rms_force_n'] / 1e3:.2f} kN; "
          f"power: mean |P| {result['mean_power_w'] / 1e3:.3f} kW, max {result['max_power_w'] / 1e3:.2f}"
          f" kW{'; LIMITS APPLIED (' + str(result['saturated_samples']) + ' samples)' if result['limits_applied'] else ''}")
    k = result['kick']
    if 'kick_scale' in k:
        print(f"kicks ({k['kicks']}: {KICK_S:g} s stretches of the run's track driven "
              f"{', '.join(f'{v:g}' for v in KICK_OVERDRIVE)} times past the force limit, each "
              f"then {REST_S:g} s without input, with the controller's force "
              f"x {' and x '.join(f'{g:g}' for g in result['spec']['kick_gains'])}): " +
              (f"LIMIT CYCLE (force x {k['gain']:g}): at a limit in "
               f"{100 * k['limit_cycle']:.0f} % of the samples after {SETTLE_S:g} s of rest, "
               f"rms force {k['tail_rms_force_n'] / 1e3:.1f} kN" + _gain_margin_note(k)
               if k['limit_cycle'] > 0 else
               f"comes to rest every time (no limit active after {SETTLE_S:g} s of rest)"))
    print(f"targets (Wz ratio <= 0.80 positions, <= 0.85 comfort points, deflection ratio <= 1.0, "
          f"force <= limit, no limit cycle): {'ALL MET' if cr['all_met'] else 'NOT all met'}  "
          f"(worst: {cr['max_wz_ratio_positions']:.3f}, {cr['max_wz_ratio_comfort_points']:.3f}, "
          f"{cr['max_deflection_ratio']:.3f}, {cr['force_utilisation']:.2f}, "
          f"{cr['limit_cycle']:.2f})")
    for n in result['notes']:
        print(f'- {n}')


def _gain_margin_note(kick: dict) -> str:
    """Why the kicks cycled where the linear loop is itself unstable under that gain."""
    rho = kick.get('spectral_radius_by_gain', {}).get(kick['gain'])
    if rho is None or rho < 1.0:
        return ''
    return (f"; the LINEAR loop is unstable under force x {kick['gain']:g} (spectral radius "
            f"{rho:.5f}): a gain margin below {kick['gain']:g}, which the limits hold")


def summary_rows(results):
    rows = []
    for r in results:
        c, s = r['criteria'], r['spec']
        label = Path(r['controller_file']).stem if r.get('controller_file') else \
            r['controller']['method']
        rows.append((label + (' [BOUND]' if r.get('bound') else ''),
                     s['scenario'], s['speed_kmh'], s['spectrum'],
                     c['max_wz_ratio_positions'], c['max_wz_ratio_comfort_points'],
                     c['max_deflection_ratio'], r['max_force_n'] / 1e3,
                     'yes' if c['all_met'] else 'no'))
    return rows


def _evaluation_calls(args) -> tuple[list[Call], list]:
    """The runs of ``rail evaluate``: every controller file on every condition."""
    calls, ctrls = [], []
    for path in envelope_cli.controller_paths(args):
        try:
            ctrl = load_controller(path)
        except ControllerFileError as exc:
            raise CliError(str(exc))
        for spec in _specs_from_args(args, ctrl):
            label = (f'{Path(path).name} {spec.speed_kmh:g} km/h {spec.spectrum} '
                     f'scenario {spec.scenario}')
            calls.append(Call(evaluate, (ctrl, spec), dict(cache=not args.no_cache), label))
            ctrls.append((path, ctrl))
    return calls, ctrls


def _evaluate(args) -> int:
    if envelope_cli.check_args(args):
        return envelope_cli.run(args, executor_from_args(args))
    _check_evaluate_args(args)
    executor = executor_from_args(args)
    calls, ctrls = _evaluation_calls(args)
    try:
        with executor, Progress.auto(len(calls), 'rail evaluate', quiet=args.json) as bar:
            results = executor.map(calls, bar)
    except (ValueError, TrackFileError, SweepError) as exc:
        raise CliError(str(exc))
    for r, (path, ctrl) in zip(results, ctrls):
        r['controller_file'] = path
        if ctrl.provenance.get('bound'):
            r['bound'] = True
            r['notes'].insert(0, 'UPPER BOUND: this controller is not realisable.')
    if args.json:
        print_json(results[0] if len(results) == 1 else results)
        return 0
    if len(results) == 1:
        print_result(results[0])
        return 0
    print(format_table(['controller', 'scenario', 'km/h', 'track', 'max Wz ratio positions',
                        'max Wz ratio comfort pts', 'max defl ratio', 'max force kN',
                        'all targets'], summary_rows(results), floatfmt='.3f',
                       title='Active / passive on the full model (targets 0.80, 0.85, 1.0)'))
    return 0


def _check_tune_args(args) -> tuple[list[int], list[float]]:
    checks.output_file(args.out, '--out')
    checks.int_at_least(args.evaluations, '--evaluations', 1)
    checks.positive(args.rate, '--rate', 'Hz')
    seeds = _numbers(args.seeds, '--seeds', int)
    if any(s < 0 for s in seeds):
        raise CliError(f'--seeds must be >= 0, got {args.seeds!r}')
    return seeds, _speeds(args.speeds, '--speeds')


def _tune(args) -> int:
    if args.envelope:
        return tune_envelope_cli.run(args, executor_from_args(args))
    tune_envelope_cli.check_args(args)          # refuses the flags of --envelope alone
    args.seeds = '1' if args.seeds is None else args.seeds
    args.speeds = '200' if args.speeds is None else args.speeds
    seeds, speeds = _check_tune_args(args)
    start = None
    if args.start:
        try:
            c = load_controller(args.start)
        except ControllerFileError as exc:
            raise CliError(str(exc))
        try:      # a schedule starts the search from its design nearest to the first speed
            start = start_gains(c, speeds[0])
        except ValueError:
            raise CliError(f'{args.start}: not a skyhook controller file (no gains in '
                           f'provenance)') from None
    checks.positive(args.length, '--length', 'm')
    specs = [EvalSpec(seed=s, speed_kmh=v, scenario=args.scenario, length_m=args.length)
             for s in seeds for v in speeds]
    param = skyhook_parameterisation(start, rate_hz=args.rate, scenario=args.scenario)
    executor = executor_from_args(args)
    try:
        with executor, Progress.auto(args.evaluations * len(specs), 'rail tune',
                                     quiet=args.json) as bar:
            res = tune(param, specs, args.evaluations, progress=bar.note,
                       cache=not args.no_cache, executor=executor, bar=bar)
    except SweepError as exc:
        raise CliError(f'tune: {exc}') from None
    except ValueError as exc:
        raise CliError(f'tune: {exc}') from None
    res.controller.provenance.update(tuned=dict(evaluations=res.evaluations,
                                                objective=res.objective,
                                                seeds=seeds, speeds_kmh=speeds,
                                                seconds=res.seconds))
    save_controller(res.controller, args.out)
    out = dict(path=args.out, objective=res.objective, evaluations=res.evaluations,
               seconds=res.seconds, gains=param.describe(res.x),
               criteria=[r['criteria'] for r in res.results])
    if args.json:
        print_json(out)
    else:
        print(f'wrote {args.out} after {res.evaluations} evaluations ({res.seconds:.0f} s); '
              f'objective {res.objective:+.4f} (<= 0: every target met on every spec)')
        print_result(res.results[0])
    return 0
