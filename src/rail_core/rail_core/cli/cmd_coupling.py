"""``rail coupling`` (thesis Chapter 7) and ``rail validity`` (thesis Chapter 6).

::

    rail coupling [--outputs acc|defl|both] [--freqs 0,1,5,10,40] [--crossover 10,40]
                  [--decouple-at HZ --method inverse|swap|W1G=P|GW2=P|modal [--real]]
                  [--comfort-weighted] [--out-dir DIR] [--no-plots] [--json]
    rail validity [--fmin HZ --fmax HZ --per-decade N] [--tol-db DB --tol-deg DEG]
                  [--out-dir DIR] [--no-plots] [--json]

Both take the vehicle options of ``rail model`` (``--scenario``, ``--payload`` ...).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from rail_core.cli import CliError, checks
from rail_core.cli.cmd_model import NOT_THESIS, add_vehicle_options, build_from_args
from rail_core.coupling import (DECOUPLING_METHODS, decoupling_study, format_complex,
                                pairing_analysis, plot_gains, rga_at)
from rail_core.model.validity import default_grid, plot_validity, validity_report
from rail_core.report import format_table, print_json

SHORT = {'front_right': 'FR', 'front_left': 'FL', 'rear_right': 'RR', 'rear_left': 'RL'}


def _short(name: str) -> str:
    for pos, s in SHORT.items():
        if name.endswith(pos):
            return f'{name[: -len(pos)].rstrip("_").replace("act", "u")} {s}'
    return name


def _floats(text: str, what: str, allow_zero: bool = True) -> list[float]:
    try:
        vals = [float(v) for v in text.split(',') if v.strip()]
    except ValueError:
        raise CliError(f'{what} must be comma-separated numbers, got {text!r}') from None
    if not vals:
        raise CliError(f'{what} is empty')
    for v in vals:
        if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
            raise CliError(f'{what}: {v!r} is not a valid frequency '
                           f'({">= 0" if allow_zero else "> 0"} Hz)')
    return vals


def register(sub) -> None:
    p = sub.add_parser('coupling', help='actuator-output coupling: RGA, pairing, decoupling '
                                        '(thesis Chapter 7)',
                       description='Relative gain arrays of the plant from the four actuator '
                                   'forces to the four accelerations or deflections, the '
                                   'pairing rules of Section 7.1.2, decoupling (Section 7.3) '
                                   'and Figures 7.1-7.6 style gain plots.')
    add_vehicle_options(p)
    p.add_argument('--outputs', choices=('acc', 'defl', 'both'), default='both',
                   help='plant outputs: accelerations, deflections or both (default)')
    p.add_argument('--freqs', default='0,1,5,10,40', help='RGA frequencies in Hz '
                   '(default 0,1,5,10,40)')
    p.add_argument('--crossover', default='10,40',
                   help='intended bandwidth(s) for pairing rule 1, Hz (default 10,40)')
    p.add_argument('--tol', type=float, default=0.5,
                   help='rule 1: accept max |lambda - 1| <= TOL (default 0.5)')
    p.add_argument('--decouple-at', type=float, default=None, dest='decouple_at',
                   metavar='HZ', help='decouple at this frequency (Section 7.3)')
    p.add_argument('--method', choices=DECOUPLING_METHODS, default='inverse',
                   help='decoupling weights (default inverse: W1 = G(jw0)^-1, W2 = I)')
    p.add_argument('--real', action='store_true',
                   help='real (ALIGN) approximation of the decoupling weights')
    p.add_argument('--eval-freqs', default=None, dest='eval_freqs',
                   help='frequencies to evaluate the decoupled RGA at (default f0-0.1, f0, '
                        'f0+0.1, 1, 5 Hz)')
    p.add_argument('--comfort-weighted', action='store_true', dest='comfort_weighted',
                   help='weight accelerations with H_C,z (gain plots; RGA is unchanged)')
    p.add_argument('--out-dir', type=Path, default=Path('out/coupling'), dest='out_dir',
                   help='figure directory (default out/coupling)')
    p.add_argument('--no-plots', action='store_true', dest='no_plots',
                   help='do not write figures')
    p.add_argument('--json', action='store_true', help='machine-readable output')
    p.set_defaults(func=_coupling)

    v = sub.add_parser('validity', help='frequency range of linear-model validity '
                                        '(thesis Chapter 6)',
                       description='Same transfer function from acceleration, velocity and '
                                   'position outputs (Section 6.1) and the physical '
                                   'low-frequency limits with all vertical track inputs in '
                                   'phase (Section 6.2); reports the self-consistent band.')
    add_vehicle_options(v)
    v.add_argument('--fmin', type=float, default=1e-6, help='lowest frequency, Hz (1e-6)')
    v.add_argument('--fmax', type=float, default=1e4, help='highest frequency, Hz (1e4)')
    v.add_argument('--per-decade', type=int, default=10, dest='per_decade',
                   help='grid points per decade (10)')
    v.add_argument('--tol-db', type=float, default=1.0, dest='tol_db',
                   help='agreement tolerance in dB (1)')
    v.add_argument('--tol-deg', type=float, default=5.0, dest='tol_deg',
                   help='agreement tolerance in degrees (5)')
    v.add_argument('--tol-limit-db', type=float, default=1.0, dest='tol_limit_db',
                   help='low-frequency limit tolerance in dB (1)')
    v.add_argument('--out-dir', type=Path, default=Path('out/validity'), dest='out_dir',
                   help='figure directory (default out/validity)')
    v.add_argument('--no-plots', action='store_true', dest='no_plots')
    v.add_argument('--json', action='store_true', help='machine-readable output')
    v.set_defaults(func=_validity)


# ------------------------------------------------------------------------------------
# rail coupling
# ------------------------------------------------------------------------------------


def _rga_table(pt) -> str:
    rows = [[_short(o)] + [format_complex(z) for z in row]
            for o, row in zip(pt.output_names, pt.rga)]
    title = f'RGA at {pt.freq_hz:g} Hz  (cond {pt.cond:.3g}; {pt.source})'
    return format_table(['out \\ in'] + [_short(i) for i in pt.input_names], rows, title=title)


def _pairing_json(pa: dict) -> dict:
    def entry(e):
        return dict(pairing=e['pairing'], pairs=e['pairs'], max_dev=e['max_dev'],
                    rga_number=e['rga_number'], dc_min=e['dc_min'], rule1=e['rule1'],
                    rule2=e['rule2'],
                    diag_at_crossover=[[complex(z).real, complex(z).imag]
                                       for z in e['diag_at_crossover']],
                    dc_diag=[complex(z).real for z in e['dc_diag']])
    return dict(crossover_hz=pa['crossover_hz'], tol=pa['tol'], verdict=pa['verdict'],
                n_pairings=pa['n_pairings'], n_accepted=len(pa['accepted']),
                best=entry(pa['best']), identity=entry(pa['identity']),
                accepted=[entry(e) for e in pa['accepted']],
                intermediate_max_dev={f'{f:g}': d for f, d in pa['intermediate'].items()})


def _coupling(args) -> int:
    if not args.no_plots:
        checks.output_dir(args.out_dir, '--out-dir')
    freqs = _floats(args.freqs, '--freqs')
    crossovers = _floats(args.crossover, '--crossover', allow_zero=False)
    if not (math.isfinite(args.tol) and args.tol > 0):
        raise CliError(f'--tol must be positive, got {args.tol!r}')
    if 0.0 not in freqs:
        freqs = [0.0] + freqs          # rule 2 needs the steady state
    for wc in crossovers:
        if not any(math.isclose(wc, f) for f in freqs):
            freqs.append(wc)
    if args.decouple_at is not None and not (math.isfinite(args.decouple_at)
                                             and args.decouple_at > 0):
        raise CliError(f'--decouple-at must be a positive frequency, got {args.decouple_at!r}')
    eval_freqs = (_floats(args.eval_freqs, '--eval-freqs', allow_zero=False)
                  if args.eval_freqs else None)
    model = build_from_args(args)
    families = ('acc', 'defl') if args.outputs == 'both' else (args.outputs,)
    result = dict(note=NOT_THESIS, config=model.meta.get('config'), freqs_hz=freqs,
                  families={})
    text = [NOT_THESIS, '']
    for fam in families:
        try:
            pts = rga_at(model, freqs, fam, comfort_weighted=args.comfort_weighted
                         and fam == 'acc')
        except (KeyError, ValueError) as exc:
            raise CliError(str(exc)) from exc
        pairings = [pairing_analysis(pts, wc, tol=args.tol) for wc in crossovers]
        fam_res = dict(outputs=list(pts[0].output_names), rga=[p.to_dict() for p in pts],
                       pairing=[_pairing_json(pa) for pa in pairings])
        text.append(f'== outputs: {fam} ({", ".join(pts[0].output_names)}) ==')
        for pt in pts:
            text.append(_rga_table(pt))
            if pt.note:
                text.append(f'note: {pt.note}')
            if pt.literal_rga is not None:
                text.append('literal RGA(G(0)) (round-off, not used): diag ' + ', '.join(
                    format_complex(z) for z in np.diag(pt.literal_rga)))
            text.append('')
        for pa in pairings:
            text.append(f"pairing, crossover {pa['crossover_hz']:g} Hz (tol {pa['tol']:g}): "
                        f"{pa['verdict']}")
        text.append('')
        if args.decouple_at is not None:
            try:
                st = decoupling_study(model, args.decouple_at, args.method, eval_freqs, fam,
                                      real=args.real)
            except ValueError as exc:
                raise CliError(str(exc)) from exc
            fam_res['decoupling'] = dict(
                decouple_at_hz=st['decouple_at_hz'], method=st['method'], real=st['real'],
                cond_at_w0=st['cond_at_w0'],
                W1_re=st['W1'].real, W1_im=st['W1'].imag, W2_re=st['W2'].real,
                W2_im=st['W2'].imag,
                at=[dict(freq_hz=r['freq_hz'], dist_from_identity=r['dist_from_identity'],
                         max_abs=r['max_abs'], min_diag_re=r['min_diag_re'], cond=r['cond'],
                         rga_re=r['rga'].real, rga_im=r['rga'].imag) for r in st['at']])
            text.append(format_table(
                ['f (Hz)', 'max|RGA - I|', 'max|RGA|', 'min Re diag', 'RGA diagonal'],
                [(r['freq_hz'], r['dist_from_identity'], r['max_abs'], r['min_diag_re'],
                  ', '.join(format_complex(z) for z in np.diag(r['rga']))) for r in st['at']],
                floatfmt='.3g',
                title=f"decoupled at {st['decouple_at_hz']:g} Hz, method {st['method']}"
                      f"{' (real ALIGN)' if st['real'] else ''}: RGA of W2 G W1"))
            text.append('')
        result['families'][fam] = fam_res
    figures = []
    if not args.no_plots:
        for fam in families:
            for out in (f'{fam}_front_right', f'{fam}_rear_right'):
                figures.append(str(plot_gains(
                    model, out, args.out_dir / f'gains_{out}.png',
                    comfort_weighted=args.comfort_weighted and fam == 'acc')))
        text.append('figures: ' + ', '.join(figures))
    result['figures'] = figures
    if args.json:
        print_json(result)
    else:
        print('\n'.join(text))
    return 0


# ------------------------------------------------------------------------------------
# rail validity
# ------------------------------------------------------------------------------------


def _fmt_band(b) -> str:
    return '-' if b is None else f'{b[0]:.3g} .. {b[1]:.3g} Hz'


def _validity(args) -> int:
    if not args.no_plots:
        checks.output_dir(args.out_dir, '--out-dir')
    try:
        grid = default_grid(args.fmin, args.fmax, args.per_decade)
        tol = dict(db=args.tol_db, deg=args.tol_deg, limit_db=args.tol_limit_db)
        model = build_from_args(args)
        rep = validity_report(model, grid, tol)
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    s = rep['summary']
    figures = [] if args.no_plots else [str(p) for p in plot_validity(rep, args.out_dir)]
    if args.json:
        out = {k: v for k, v in s.items() if k != 'checks'}
        out['checks'] = [c for c in s['checks']]
        out['figures'] = figures
        out['config'] = model.meta.get('config')
        print_json(out)
        return 0
    t = s['tol']
    print(NOT_THESIS)
    print(s['note'])
    print(f"grid {s['grid_hz'][0]:.3g} .. {s['grid_hz'][1]:.3g} Hz ({s['grid_hz'][2]} points); "
          f"tolerance {t['db']:g} dB / {t['deg']:g} deg, limits {t['limit_db']:g} dB")
    print()
    # Section 6.1: group the checks by (family, version)
    groups: dict = {}
    for c in s['checks']:
        key = (c['family'], c['version'])
        g = groups.setdefault(key, dict(n=0, db=0.0, deg=0.0, lo=0.0, hi=math.inf))
        g['n'] += 1
        g['db'] = max(g['db'], c['max_db'])
        g['deg'] = max(g['deg'], c['max_deg'])
        b = c['band_hz'] or [math.inf, -math.inf]
        g['lo'], g['hi'] = max(g['lo'], b[0]), min(g['hi'], b[1])
    print(format_table(
        ['Section 6.1 check', 'version', 'pairs', 'agree from (Hz)', 'agree up to (Hz)'],
        [(fam, ver, g['n'], g['lo'], g['hi']) for (fam, ver), g in groups.items()],
        floatfmt='.3g', title='same transfer function from acc / vel / disp outputs '
                              '(every actuator and wheelset vertical acceleration)'))
    print(f"worst disagreement in 1-40 Hz: {s['consistency_worst_db_1_40hz']:.2g} dB, "
          f"{s['consistency_worst_deg_1_40hz']:.2g} deg")
    print()
    print(format_table(
        ['Section 6.2 limit', 'version', 'limit', 'holds from (Hz)', 'within tol up to (Hz)',
         f"worst dB below {s['limits_check_below_hz']:g} Hz"],
        [(r['output'], r['version'], r['limit'].real, r['valid_from_hz'],
          r['within_tol_up_to_hz'], r['worst_err_db_in_region']) for r in s['limits']],
        floatfmt='.4g', title='all vertical track accelerations in phase: car-body acc -> 1, '
                              'deflection -> static deflection / g'))
    print()
    print(f"self-consistent band: {_fmt_band(s['self_consistent_band_hz'])}  "
          f"(consistency {_fmt_band(s['consistency_band_hz'])}, limits hold from "
          f"{s['limits_valid_from_hz']:.3g} Hz)" if s['limits_valid_from_hz'] is not None
          else f"self-consistent band: {_fmt_band(s['self_consistent_band_hz'])}")
    print(f"thesis: {s['thesis']['remark']}")
    if figures:
        print('figures: ' + ', '.join(figures))
    return 0
