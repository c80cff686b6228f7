"""``rail requirements``: actuator force requirements of thesis Chapter 5 (quasi-static)."""
from __future__ import annotations

import argparse

from rail_core.cli import CliError
from rail_core.model.parameters import ParameterError
from rail_core.model.vehicle import VehicleConfig
from rail_core.report import format_table, print_json
from rail_core.sim.requirements import THESIS_INPUTS, ActuatorRating, requirements_report


def register(sub) -> None:
    p = sub.add_parser(
        'requirements',
        help='actuator requirements (thesis Chapter 5): Scenarios 1-3 against a rating',
        description='Quasi-static force per actuator for the Section 5.2.1 scenarios: 1 '
                    '(roll: passive anti-roll bar moment from the linear model, and car body '
                    'kept parallel to the bogie, eq. 5.2-5.14), 2 (levelling, eq. 5.15), 3 '
                    '(both, Section 5.2.5), compared with an actuator rating (Section 5.1.2). '
                    'Default: our vehicle (MBV1 extended), full payload.')
    p.add_argument('--json', action='store_true', help='machine-readable output')
    p.add_argument('--thesis-inputs', action='store_true',
                   help="the thesis's inputs (read, inferred or fitted; see the sources "
                        'table): reproduces 13.2, 39.3, 32.3 (quoted) and ~46 kN')
    p.add_argument('--payload-mass', type=float, metavar='KG',
                   help='full payload (default 10776 kg, AW3)')
    p.add_argument('--car-body-mass', type=float, metavar='KG',
                   help='empty car-body mass')
    p.add_argument('--cog-height', type=float, metavar='M',
                   help='car-body centre of gravity above rail (m)')
    p.add_argument('--lateral-acc', type=float, metavar='MPS2',
                   help='track-plane lateral acceleration (default 0.98 m/s^2, Section 5.1.1)')
    p.add_argument('--actuator-semi-spacing', type=float, metavar='M',
                   help='lateral semi-spacing of the actuators (= secondary vertical dampers)')
    p.add_argument('--rated-force', type=float, default=13e3, metavar='N',
                   help='actuator rated (continuous) force (default 13000)')
    p.add_argument('--peak-force', type=float, default=37e3, metavar='N',
                   help='actuator peak force (default 37000)')
    p.add_argument('--rated-power', type=float, default=4.2e3, metavar='W',
                   help='actuator rated power (default 4200)')
    p.add_argument('--params', default=None, metavar='FILE.toml',
                   help='vehicle parameter file merged over the defaults')
    p.set_defaults(func=run)


def _overrides(args) -> dict:
    ov = dict(THESIS_INPUTS) if args.thesis_inputs else {}
    for opt, key in (('payload_mass', 'payload_mass_kg'), ('car_body_mass', 'car_body_mass_kg'),
                     ('cog_height', 'cog_height_m'), ('lateral_acc', 'lateral_acc_mps2'),
                     ('actuator_semi_spacing', 'actuator_semi_spacing_m')):
        v = getattr(args, opt)
        if v is not None:
            ov[key] = v
    return ov


def run(args: argparse.Namespace) -> int:
    try:
        rating = ActuatorRating(args.rated_force, args.peak_force, args.rated_power)
        rep = requirements_report(VehicleConfig(parameter_file=args.params), _overrides(args),
                                  rating)
    except (ParameterError, ValueError, RuntimeError) as exc:
        raise CliError(str(exc)) from exc
    if args.thesis_inputs and args.payload_mass is not None:
        rep['notes'].append('--payload-mass changes Scenario 2/3 but not the quoted Scenario 1 '
                            '(passive) value')
    if args.json:
        print_json(rep)
        return 0
    print(_text(rep))
    return 0


def _text(rep: dict) -> str:
    inp = rep['inputs']
    out = [f"Actuator requirements (thesis Chapter 5): {rep['vehicle']}", '']
    rows = [('car-body mass (empty)', inp['car_body_mass_kg'], 'kg'),
            ('payload (full)', inp['payload_mass_kg'], 'kg'),
            ('cog height above rail', inp['cog_height_m'], 'm'),
            ('secondary (actuator joint) height', inp['secondary_height_m'], 'm'),
            ('actuator semi-spacing e', inp['actuator_semi_spacing_m'], 'm'),
            ('air-spring semi-spacing d', inp['air_spring_semi_spacing_m'], 'm'),
            ('primary semi-spacing f', inp['primary_semi_spacing_m'], 'm'),
            ('primary stiffness per axle box', inp['primary_stiffness_per_box_npm'], 'N/m'),
            ('anti-roll bar link semi-spacing', inp['arb_link_semi_spacing_m'], 'm'),
            ('lateral acceleration a', inp['lateral_acc_mps2'], 'm/s^2'),
            ('g_z cases', ', '.join(f'{v:.4g}' for v in inp['g_z_cases_mps2'].values()), 'm/s^2'),
            ('actuators', inp['n_actuators'], '-')]
    out.append(format_table(('input', 'value', 'unit'), rows, floatfmt='.6g', title='Inputs'))
    if rep['vehicle'].startswith('thesis'):
        out += ['', format_table(('thesis input', 'source'),
                                 sorted(rep['thesis_input_sources'].items()),
                                 title='Sources of the thesis inputs')]
    th = rep['thesis']
    thesis_of = {'scenario1_passive': th['scenario1_passive_n'],
                 'scenario1_parallel': th['scenario1_parallel_n'],
                 'scenario2': th['scenario2_n'], 'scenario3': th['scenario3_n'],
                 'scenario3_parallel': None}
    label = {'scenario1_passive': '1 roll, passive ARB moment (5.2.2)',
             'scenario1_parallel': '1 roll, body parallel to bogie (5.2.3)',
             'scenario2': '2 levelling, eq. 5.15 (5.2.4)',
             'scenario3': '3 = 1 passive + 2 (5.2.5)',
             'scenario3_parallel': '3 with 1 parallel'}
    r = rep['rating']
    rows = []
    for f in rep['feasibility']:
        t = thesis_of[f['name']]
        rows.append((label[f['name']], f['value'] / 1e3, None if t is None else t / 1e3,
                     100 * f['utilisation'], f['margin'] / 1e3, f['verdict'],
                     'yes' if f['within_peak'] else 'no'))
    out += ['', format_table(
        ('scenario', 'kN/actuator', 'thesis kN', '% of rated', 'margin kN', 'within rated',
         'within peak'), rows, floatfmt='.3g',
        title=f"Quasi-static force per actuator vs {r['name']}: rated "
              f"{r['rated_force_n'] / 1e3:.3g} kN, peak {r['peak_force_n'] / 1e3:.3g} kN, "
              f"{r['rated_power_w'] / 1e3:.3g} kW")]
    s1 = rep['scenario1_passive']
    if s1.get('method') != 'quoted':
        rows = []
        for nm, c in s1['cases'].items():
            rows.append((nm, c['g_z_mps2'], c['arb_torque_nm']['b1'] / 1e3,
                         c['arb_link_force_n']['b1'] / 1e3,
                         c['arb_force_at_actuators_n']['b1'] / 1e3,
                         c['airspring_force_at_actuators_n']['b1'] / 1e3,
                         1e3 * c['roll_rad']['b1'], 1e3 * c['car_body_roll_rad'],
                         c['roll_moment_balance']['arb_share'] * 100
                         if c['roll_moment_balance'] else None))
        out += ['', format_table(
            ('g_z case', 'g_z', 'ARB T kNm', 'link kN', 'T/(2e) kN', 'air spr. kN', 'roll mrad',
             'body roll mrad', 'ARB share %'), rows, floatfmt='.4g',
            title='Scenario 1, passive model under skewed gravity (bogie 1; bogie 2 equal)')]
    s1c = rep['scenario1_parallel']
    rows = [(nm, c['inputs']['g_z_mps2'], 1e3 * c['theta0_rad'], 1e3 * c['alpha_rad'],
             1e3 * c['theta_rad'], c['F_sl_n'] / 1e3, c['F_ar_n'] / 1e3,
             c['force_per_actuator_n'] / 1e3, c['iterations'])
            for nm, c in s1c['cases'].items()]
    pi = s1c['inputs']
    out += ['', format_table(
        ('g_z case', 'g_z', 'theta0 mrad', 'alpha mrad', 'theta mrad', 'F_s kN', 'F_ar kN',
         'kN/actuator', 'iter'), rows, floatfmt='.4g',
        title=(f"Scenario 1, car body parallel to bogie (eq. 5.2-5.14): m = {pi['m_kg']:.6g} kg, "
               f"h = {pi['h_m']:.4g} m, e = {pi['e_m']:.4g} m, d = {pi['d_m']:.4g} m, "
               f"f = {pi['f_m']:.4g} m, k_p = {pi['k_p_npm']:.4g} N/m, "
               f"{pi['actuators_per_side_2d']} actuator(s) per side"))]
    out += ['', f"Case 2/3 speed limit (R 300 m, cant 150 mm, eq. 5.1): "
                f"{rep['context']['case2_speed_limit_kmh']:.1f} km/h"]
    if rep['notes']:
        out += ['', 'Notes:'] + [f'- {n}' for n in rep['notes']]
    return '\n'.join(out)
