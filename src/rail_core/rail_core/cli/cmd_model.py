"""``rail model info`` and ``rail model export``."""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from rail_core.cli import CliError, checks
from rail_core.model.modes import modal_analysis, static_equilibrium
from rail_core.model.parameters import ParameterError
from rail_core.model.vehicle import VehicleConfig, build_assembly, build_vehicle_model
from rail_core.report import format_table, print_json

NOT_THESIS = ("Vehicle: Manchester Benchmark Vehicle 1 extended with public/representative "
              "values (see the parameter file); NOT the thesis's Bombardier coach, whose model "
              "is not public.")


def add_vehicle_options(p: argparse.ArgumentParser) -> None:
    """Options that choose the vehicle configuration (shared by several commands)."""
    g = p.add_argument_group('vehicle')
    g.add_argument('--fidelity', choices=('default', 'high'), default='default',
                   help='default (~100 states) or high-fidelity (300+ states)')
    g.add_argument('--scenario', choices=('passive', 'scenario1', 'scenario3'), default='passive',
                   help='Section 5.2.1 configuration (default: passive reference)')
    g.add_argument('--payload', choices=('empty', 'full'), default='empty')
    g.add_argument('--passengers', choices=('rigid', 'iso5982'), default=None,
                   help='full payload as rigid mass or ISO 5982 2-DOF lumps (Appendix A)')
    g.add_argument('--wheelsets', choices=('contact', 'track'), default='contact',
                   help='wheelsets on a linearised contact stiffness, or following the track')
    g.add_argument('--speed', type=float, default=200.0, metavar='KMH',
                   help='vehicle speed (sets the wheelset delays), km/h')
    g.add_argument('--params', default=None, metavar='FILE.toml',
                   help='parameter file merged over the defaults')


def config_from_args(args):
    return VehicleConfig(fidelity=args.fidelity, scenario=args.scenario, payload=args.payload,
                         passengers=args.passengers, wheelsets=args.wheelsets,
                         speed_kmh=args.speed, parameter_file=args.params,
                         form=getattr(args, 'form', None))


def check_vehicle_args(args) -> None:
    """The vehicle options' values (CliError on a bad one), before the model is built."""
    checks.positive(args.speed, '--speed', 'km/h')
    if args.passengers is not None and args.payload != 'full':
        raise CliError('--passengers describes the full payload; give it with --payload full')


def build_from_args(args):
    check_vehicle_args(args)
    try:
        return build_vehicle_model(config_from_args(args))
    except (ParameterError, ValueError) as exc:
        raise CliError(str(exc)) from exc


def register(sub) -> None:
    p = sub.add_parser('model', help='the vehicle model: summary, modes, export')
    msub = p.add_subparsers(dest='model_command', metavar='SUBCOMMAND')
    msub.required = True

    info = msub.add_parser('info', help='sizes, modes (frequency, damping, dominant motion), '
                                        'static deflections')
    add_vehicle_options(info)
    info.add_argument('--max-freq', type=float, default=40.0, metavar='HZ',
                      help='list oscillatory modes up to this frequency (default 40 Hz)')
    info.add_argument('--json', action='store_true', help='machine-readable output')
    info.set_defaults(func=_info)

    exp = msub.add_parser('export', help='write A, B, N, C, D, M with names and units')
    add_vehicle_options(exp)
    exp.add_argument('--out', required=True, metavar='FILE.mat|FILE.npz')
    exp.add_argument('--form', choices=('eq43', 'appendix-b'), default=None,
                     help='disturbance form: eq. 4.3 (pos, vel, acc) or Appendix B (acc only)')
    exp.add_argument('--json', action='store_true')
    exp.set_defaults(func=_export)


def model_summary(model, max_freq_hz: float = 40.0) -> dict:
    asm, _ = build_assembly(_config_of(model))
    mass_diag = np.diag(asm.assemble().M)
    modes = modal_analysis(model, mass_diag)
    static, x_static, static_notes = static_equilibrium(model)
    ev = model.poles()
    osc = [m for m in modes if m.kind == 'oscillatory' and m.freq_hz <= max_freq_hz]
    keys = [k for k in static if k.startswith(('defl_', 'roll_'))]
    prim = _primary_static(model, x_static)
    return dict(
        note=NOT_THESIS,
        config=model.meta.get('config'),
        states=model.n_states, inputs=model.n_inputs, disturbances=model.n_disturbances,
        outputs=model.n_outputs, coordinates=model.meta.get('n_coordinates'),
        series_states=model.meta.get('n_series_states'),
        max_real_eigenvalue=float(ev.real.max()),
        stable=bool(np.all(ev.real < 1e-9)),
        modes=[dict(freq_hz=m.freq_hz, damping_ratio=m.damping_ratio, body=m.body,
                    motion=m.motion, energy_share=m.share) for m in osc],
        static_deflection_m={k: static[k] for k in keys},
        primary_static_deflection_m=prim,
        static_deflection_notes=static_notes,
        wheelset_delays_s=model.meta.get('wheelset_delays_s'))


def _config_of(model):
    cfg = dict(model.meta['config'])
    return VehicleConfig(**cfg)


def _primary_static(model, x=None) -> float | None:
    """Static compression of the primary suspension (bogie minus wheelset at the axle box)
    from the equilibrium state ``x`` (computed when not given)."""
    if x is None:
        x = static_equilibrium(model)[1]
    names = list(model.state_names)
    try:
        zb = x[names.index('bogie1.z.pos')]
        zw = x[names.index('ws1.z.pos')]
    except ValueError:
        return None
    return float(zb - zw)


def _info(args) -> int:
    checks.positive(args.max_freq, '--max-freq', 'Hz')
    model = build_from_args(args)
    s = model_summary(model, args.max_freq)
    if args.json:
        print_json(s)
        return 0
    cfg = s['config']
    print(f"Vehicle model  ({cfg['fidelity']} fidelity, {cfg['scenario']}, payload {cfg['payload']}"
          f"{' (' + cfg['passengers'] + ')' if cfg['payload'] == 'full' else ''}, wheelsets on "
          f"{cfg['wheelsets']}, {cfg['speed_kmh']:g} km/h, form {cfg['form']})")
    print(s['note'])
    print(f"states {s['states']} ({s['coordinates']} coordinates x 2 + {s['series_states']} "
          f"series/reservoir states{' + integrators' if cfg['form'] == 'appendix-b' else ''}), "
          f"inputs {s['inputs']}, disturbances {s['disturbances']}, outputs {s['outputs']}; "
          f"max Re(eig) {s['max_real_eigenvalue']:.3g} -> "
          f"{'stable' if s['stable'] else 'NOT STABLE'}")
    print()
    print(format_table(['#', 'f (Hz)', 'zeta', 'body', 'motion', 'share'],
                       [(i + 1, m['freq_hz'], m['damping_ratio'], m['body'], m['motion'],
                         m['energy_share']) for i, m in enumerate(s['modes'])],
                       floatfmt='.3f', title=f'Oscillatory modes up to {args.max_freq:g} Hz'))
    print()
    rows = [(k, 'not fixed' if v is None else v * 1000.0)
            for k, v in s['static_deflection_m'].items()
            if k.startswith('defl_b') or k.startswith('defl_air') or k.startswith('roll')]
    if s['primary_static_deflection_m'] is not None:
        rows.append(('primary (bogie - wheelset, axle box)', s['primary_static_deflection_m'] * 1e3))
    print(format_table(['static deflection under gravity', 'mm (mrad)'], rows, floatfmt='.2f'))
    for n in s['static_deflection_notes']:
        print(f'note: {n}')
    print('(secondary: air springs are levelled in service; this is the linear model\'s '
          'equivalent static deflection, g / omega^2 of the suspension)')
    return 0


def _export(args) -> int:
    out = checks.output_file(args.out, '--out', ('.mat', '.npz'))
    model = build_from_args(args)
    out.parent.mkdir(parents=True, exist_ok=True)
    model.save(out)
    info = dict(path=str(out), states=model.n_states, inputs=model.n_inputs,
                disturbances=model.n_disturbances, outputs=model.n_outputs,
                form=model.meta.get('form'), hash=model.hash())
    if args.json:
        print_json(info)
    else:
        print(f"wrote {out}: {model.n_states} states, {model.n_inputs} inputs, "
              f"{model.n_disturbances} disturbances ({info['form']}), {model.n_outputs} outputs")
    return 0
