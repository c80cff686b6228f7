"""``rail reduce``: model reduction (thesis Chapter 8).

::

    rail reduce [--model FILE] --method tailored-a|tailored-b|bt|fwbt
                (--order N | --f-max HZ --obs-limit X --ctrb-limit X) --out FILE.mat [--json]
    rail reduce [--model FILE] --compare [--orders 9,15,21] --out-dir DIR [--json]
    rail reduce --controller FILE.json --order N --out FILE.json [--json]

``--model`` is read with ``NamedStateSpace.load`` (our export, or any ``.mat``/``.npz``
with ``A``, ``B``, ``C``; ``C = B'`` when missing); without it the vehicle model of
``rail_core.model.vehicle.build_vehicle_model()`` is used.  ``--controller`` reduces a
controller file instead (``rail_core.control.controller_reduction``: balanced truncation of
its map from the measurements and the anti-windup's cut to the forces; a schedule with one
basis for all its designs).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from rail_core import reduction as red
from rail_core.cli import CliError, checks
from rail_core.cli.cmd_control import add_cluster_flags, executor_from_args
from rail_core.control.controller_file import (ControllerFileError, load_controller,
                                               save_controller)
from rail_core.control.controller_reduction import reduce_controller
from rail_core.control.sweep import Call, Progress, SweepError
from rail_core.model import vehicle
from rail_core.report import format_table, print_json, to_jsonable
from rail_core.signals import MEASUREMENT_CHANNELS
from rail_core.statespace import ModelFileError, NamedStateSpace

METHODS = ('tailored-a', 'tailored-b', 'bt', 'fwbt')
#: The measured outputs y1..y8 (thesis Section 4.1.3) the reduction is made for.
MEASURED = MEASUREMENT_CHANNELS


def register(subparsers) -> None:
    p = subparsers.add_parser(
        'reduce', help='reduce a state-space model (tailored, BT, frequency-weighted BT)',
        description='Model reduction after thesis Chapter 8: the tailored modal algorithm '
                    '(Section 8.3.2, versions a and b), balanced truncation and '
                    'frequency-weighted balanced truncation (Enns, thesis weights of '
                    'Section 8.3.3); or --compare all of them at several orders.')
    p.add_argument('--model', type=Path, help='model file (.mat/.npz); default: the '
                   'vehicle model of rail_core.model.vehicle')
    p.add_argument('--controller', type=Path, help='reduce this controller file (JSON) by '
                   'balanced truncation to --order states, written to --out FILE.json')
    p.add_argument('--method', choices=METHODS, help='reduction method')
    p.add_argument('--order', type=int, help='target order (tailored: at most this order)')
    p.add_argument('--f-max', type=float, default=40.0, dest='f_max',
                   help='tailored: drop modes above this frequency in Hz (default 40)')
    p.add_argument('--obs-limit', type=float, default=0.01, dest='obs_limit',
                   help='tailored: observability limit (default 0.01)')
    p.add_argument('--ctrb-limit', type=float, default=None, dest='ctrb_limit',
                   help='tailored: controllability limit (default 0.1; not with --order)')
    p.add_argument('--unstable', choices=('default', 'criteria', 'keep', 'drop'),
                   default='default', help='slow/unstable modes: tailored default '
                   "'criteria', BT/FWBT default 'keep'")
    p.add_argument('--dc-match', action='store_true', dest='dc_match',
                   help='tailored: add the static gain of the dropped modes to D, M')
    p.add_argument('--outputs', default='measured',
                   help="outputs kept: 'measured' (y1..y8 when the model has them, "
                        "default), 'all', or comma-separated names")
    p.add_argument('--out', type=Path, help='reduced model file (.mat or .npz)')
    p.add_argument('--compare', action='store_true',
                   help='compare all methods at --orders and write table and figures')
    p.add_argument('--orders', default='9,15,21', help='orders for --compare (default 9,15,21)')
    p.add_argument('--methods', default=','.join(METHODS),
                   help='methods for --compare (comma separated)')
    p.add_argument('--out-dir', type=Path, dest='out_dir', help='output directory (--compare)')
    p.add_argument('--no-figures', action='store_true', dest='no_figures',
                   help='--compare: skip the Bode figures')
    p.add_argument('--json', action='store_true', help='machine-readable output')
    add_cluster_flags(p)
    p.set_defaults(func=run)


def _progress(msg: str) -> None:
    print(f'rail reduce: {msg}', file=sys.stderr, flush=True)


def _select_outputs(model, spec: str):
    if spec == 'all':
        return model
    if spec == 'measured':
        if all(n in model.output_names for n in MEASURED) and model.n_outputs > 8:
            _progress(f'using the 8 measured outputs of {model.n_outputs}')
            return model.select(outputs=list(MEASURED))
        return model
    names = [s.strip() for s in spec.split(',') if s.strip()]
    try:
        return model.select(outputs=names)
    except KeyError as exc:
        raise CliError(f'--outputs: {exc.args[0]}') from None


def _load_model(path: Path | None, outputs: str = 'all'):
    return _select_outputs(_load_model_raw(path), outputs)


def _load_model_raw(path: Path | None):
    if path is None:
        _progress('building the vehicle model (rail_core.model.vehicle.build_vehicle_model)')
        try:
            return vehicle.build_vehicle_model()
        except Exception as exc:  # a broken default model is a user-facing problem
            raise CliError(f'building the vehicle model failed: {exc}') from exc
    try:
        model = NamedStateSpace.load(path)
    except ModelFileError as exc:
        raise CliError(str(exc)) from exc
    if model.is_discrete:
        raise CliError(f'{path}: model is discrete-time (dt={model.dt}); reduction needs a '
                       'continuous-time model')
    return model


def _reduce_one(model, method: str, order, args, progress=None):
    unstable = None if args.unstable == 'default' else args.unstable
    if progress:
        progress(f'{method} order {order if order is not None else "(limits)"}')
    if method.startswith('tailored'):
        kw = dict(version=method[-1], f_max_hz=args.f_max, obs_limit=args.obs_limit,
                  order=order, dc_match=args.dc_match,
                  unstable=unstable or 'criteria')
        if args.ctrb_limit is not None:
            kw['ctrb_limit'] = args.ctrb_limit
        return red.reduce_tailored(model, **kw)
    if unstable == 'criteria':
        raise CliError("--unstable criteria applies to the tailored methods only")
    if order is None:
        raise CliError(f'--method {method} needs --order N')
    if method == 'bt':
        return red.reduce_bt(model, order, unstable=unstable or 'keep')
    wi, wo = red.thesis_weights(model, inputs='uw')
    return red.reduce_fwbt(model, order, wi, wo, inputs='uw', unstable=unstable or 'keep')


def _check_common(args) -> None:
    for name in ('f_max', 'obs_limit', 'ctrb_limit'):
        v = getattr(args, name)
        if v is not None and not (v >= 0 and v < float('inf')):
            raise CliError(f'--{name.replace("_", "-")} must be a finite non-negative number, '
                           f'got {v}')
    if args.f_max <= 0:
        raise CliError(f'--f-max must be positive, got {args.f_max}')
    if args.order is not None and args.order < 0:
        raise CliError(f'--order must be >= 0, got {args.order}')
    if args.model is not None:
        checks.input_file(args.model, '--model')


def _run_controller(args) -> int:
    """``rail reduce --controller``: a controller file balanced and truncated."""
    clash = [f for f, on in (('--model', args.model is not None), ('--method', args.method),
                             ('--compare', args.compare)) if on]
    if clash:
        raise CliError(f'--controller reduces a controller file: {", ".join(clash)} is for '
                       f'models')
    if args.order is None or args.order < 1:
        raise CliError('--controller needs --order N (N >= 1 states)')
    if args.out is None:
        raise CliError('give --out FILE.json for the reduced controller')
    checks.output_file(args.out, '--out', ('.json',))
    try:
        c = load_controller(checks.input_file(args.controller, '--controller'))
        red_c, report = reduce_controller(c, int(args.order))
    except (ControllerFileError, ValueError) as exc:
        raise CliError(str(exc)) from exc
    save_controller(red_c, args.out)
    hsv = report['hsv']
    info = dict(out=str(args.out), full_order=report['full_order'], order=report['order'],
                relative_bound=report['relative_bound'], error_bound=report['error_bound'],
                scheduled=c.scheduled, anti_windup=red_c.has_anti_windup,
                hsv_relative=[h / hsv[0] for h in hsv] if hsv else [])
    if args.json:
        print_json(info)
        return 0
    r = report['order']
    print(f"wrote {args.out}: {report['full_order']} -> {r} states"
          + (' (one basis for every design of the schedule)' if c.scheduled else '')
          + (', anti-windup kept' if red_c.has_anti_windup else ''))
    if r < len(hsv):
        print(f'first Hankel singular value left out: {hsv[r] / hsv[0]:.3g} of the largest; '
              f'2 x the sum left out: {report["relative_bound"]:.3g} of it'
              + (' (Glover\'s bound on the run-scaled map)' if not c.scheduled else ''))
    return 0


def run(args: argparse.Namespace) -> int:
    if args.controller is not None:
        return _run_controller(args)
    _check_common(args)
    if args.compare:
        return _run_compare(args)
    if args.method is None:
        raise CliError('give --method (tailored-a, tailored-b, bt, fwbt) or --compare')
    if args.out is None:
        raise CliError('give --out FILE.mat (or .npz) for the reduced model')
    checks.output_file(args.out, '--out', ('.mat', '.npz'))
    if args.order is not None and args.ctrb_limit is not None:
        raise CliError('--order and --ctrb-limit exclude each other (with --order the '
                       'controllability limit is searched)')
    model = _load_model(args.model, args.outputs)
    if args.order is not None and args.order > model.n_states:
        raise CliError(f'--order {args.order} exceeds the model order {model.n_states}')
    try:
        reduced, report = _reduce_one(model, args.method, args.order, args, _progress)
    except (ValueError, TypeError) as exc:
        raise CliError(str(exc)) from exc
    args.out.parent.mkdir(parents=True, exist_ok=True)
    reduced.save(args.out)
    if args.json:
        d = report.to_dict()
        d['out'] = str(args.out)
        d['state_names'] = list(reduced.state_names)
        print_json(d)
        return 0
    rows = [('method', report.method), ('original order', report.original_order),
            ('reduced order', report.reduced_order), ('stable', report.stable),
            ('slow/unstable modes', f"{report.slow_modes.get('count', 0)} "
                                    f"({report.slow_modes.get('policy')}, kept "
                                    f"{report.slow_modes.get('kept', 0)})"),
            ('runtime [s]', report.runtime_s), ('written', str(args.out))]
    rows += [(k, v) for k, v in report.parameters.items()
             if k in ('f_max_hz', 'obs_limit', 'ctrb_limit', 'dist_limit', 'ctrb_limit_b',
                      'inputs')]
    if report.error_bound:
        rows += [(f'error bound {k}', v) for k, v in report.error_bound.items()]
    print(format_table(['quantity', 'value'], rows, title=f'rail reduce: {report.method}'))
    if report.kept_modes:
        print()
        print(format_table(['kept mode', 'states', 'f [Hz]', 'zeta', 'obs', 'ctrb', 'dist'],
                           [(m['name'], m['n_states'], m['freq_hz'], m['zeta'], m['obs'],
                             m['ctrb'], m['dist']) for m in report.kept_modes]))
    if report.hsv:
        print()
        print('Hankel singular values (first 25): '
              + ', '.join(f'{h:.4g}' for h in report.hsv[:25]))
    for n in report.notes:
        print(f'note: {n}')
    return 0


#: The options of ``rail reduce`` a reduction reads (what a worker is sent of ``args``).
_REDUCE_OPTIONS = ('unstable', 'f_max', 'obs_limit', 'ctrb_limit', 'dc_match')


def reduce_or_reason(model, method: str, order, options: dict):
    """``((reduced, report), None)`` of one reduction of ``--compare``, or ``(None, reason)``
    when the method fails at that order (a row of the failures list, not an abort)."""
    try:
        return _reduce_one(model, method, order, argparse.Namespace(**options)), None
    except (ValueError, CliError, np.linalg.LinAlgError) as exc:
        return None, str(exc)


def _compare_orders(args) -> tuple[list[int], list[str]]:
    try:
        orders = [int(s) for s in args.orders.split(',') if s.strip()]
    except ValueError:
        raise CliError(f'--orders must be comma-separated integers, got {args.orders!r}')
    if not orders or any(o < 0 for o in orders):
        raise CliError(f'--orders must be non-negative integers, got {args.orders!r}')
    methods = [s.strip() for s in args.methods.split(',') if s.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise CliError(f'unknown --methods {bad}; choose from {list(METHODS)}')
    return orders, methods


def _reduce_and_compare(args, model, orders, methods):
    """``(results, failures, table)``: every method at every order, compared with the
    full model; on the cluster of ``--workers`` / ``--scheduler`` when given."""
    executor = executor_from_args(args)
    options = {k: getattr(args, k) for k in _REDUCE_OPTIONS}
    pairs = [(m, o) for m in methods for o in orders]
    calls = [Call(reduce_or_reason, (model, m, o, options), {}, f'{m} order {o}')
             for m, o in pairs]
    results, failures = {}, []
    try:
        with executor, Progress.auto(2 * len(calls), 'rail reduce', quiet=args.json) as bar:
            for (method, order), (value, reason) in zip(pairs, executor.map(calls, bar)):
                if reason is None:
                    results[f'{method}/{order}'] = value
                else:
                    failures.append({'method': method, 'order': order, 'error': reason})
                    bar.note(f'{method} order {order} failed: {reason}')
            bar.set_total(len(calls) + len(results))

            def mapper(fn, jobs, labels):
                return executor.map([Call(fn, a, {}, lb) for a, lb in zip(jobs, labels)], bar)
            table = red.compare_reductions(model, results, mapper=mapper)
    except SweepError as exc:
        raise CliError(str(exc)) from None
    return results, failures, table


def _run_compare(args) -> int:
    if args.out_dir is None:
        raise CliError('--compare needs --out-dir DIR')
    checks.output_dir(args.out_dir, '--out-dir')
    orders, methods = _compare_orders(args)
    model = _load_model(args.model, args.outputs)
    too_big = [o for o in orders if o > model.n_states]
    if too_big:
        raise CliError(f'--orders {too_big} exceed the model order {model.n_states}')
    results, failures, table = _reduce_and_compare(args, model, orders, methods)
    out = args.out_dir
    out.mkdir(parents=True, exist_ok=True)
    (out / 'reduction_comparison.md').write_text(table.to_markdown())
    (out / 'reduction_comparison.csv').write_text(table.to_csv())
    summary = table.to_dict()
    summary['failures'] = failures
    summary['model'] = {'n_states': model.n_states, 'n_inputs': model.n_inputs,
                        'n_disturbances': model.n_disturbances,
                        'n_outputs': model.n_outputs,
                        'source': str(args.model) if args.model else 'rail_core.model.vehicle'}
    figures = []
    if not args.no_figures and results:
        _progress('plotting Bode overlays')
        for order in orders:
            sel = {k: v for k, v in results.items() if k.endswith(f'/{order}')}
            if sel:
                figures += [str(p) for p in red.plot_bode_overlays(
                    model, sel, out, prefix=f'bode_order{order}')]
        for method in [m for m in methods if m == 'tailored-a'][:1]:
            # Figures 8.12-8.15: one method at different orders
            sel = {k: v for k, v in results.items() if k.startswith(f'{method}/')}
            if len(sel) > 1:
                figures += [str(p) for p in red.plot_bode_overlays(
                    model, sel, out, prefix=f'bode_{method}')]
    summary['figures'] = figures
    (out / 'reduction_comparison.json').write_text(
        json.dumps(to_jsonable(summary), indent=2, allow_nan=False) + '\n')
    if args.json:
        print_json(summary)
        return 0
    print(format_table(table.headers, table.as_lists(),
                       title=f'rail reduce --compare ({model.n_states} states)'))
    for k, v in table.definitions.items():
        print(f'- {k}: {v}')
    for n in table.notes:
        print(f'note: {n}')
    for f in failures:
        print(f"failed: {f['method']} order {f['order']}: {f['error']}")
    print(f'written: {out}/reduction_comparison.(md|csv|json), {len(figures)} figures')
    return 0
