"""Actuator requirements of thesis Chapter 5 (quasi-static scenarios, dynamic statistics)."""
import json
import math

import numpy as np
import pytest

from rail_core.cli import main
from rail_core.model.parameters import load_parameters
from rail_core.sim.requirements import (THESIS_INPUTS, ActuatorRating, compare_with_rating,
                                    element_statistics, fit_cog_height_to_force,
                                    load_control_force_n, parallel_roll_equilibrium,
                                    parallel_roll_inputs, passive_quasi_static,
                                    requirements_report, speed_limit_mps, superpose_scenario3)
from rail_core.model.vehicle import build_vehicle_model

OURS = dict(m_kg=42776.0, h_m=1.05, e_m=1.3, d_m=1.0, f_m=1.0, k_p_npm=4.88e6)


@pytest.fixture(scope='module')
def params():
    return load_parameters()


@pytest.fixture(scope='module')
def model():
    return build_vehicle_model(payload='full')


# ------------------------------------------------------------------ eq. 5.1, 5.15
def test_speed_limit_reproduces_thesis_case2():
    from rail_core.track import layout as track_layout
    assert speed_limit_mps is track_layout.speed_limit_mps      # one implementation
    v = speed_limit_mps(300.0, 0.150)
    assert v * 3.6 == pytest.approx(87.3, abs=0.05)       # Section 5.3.1: 87 km/h
    assert v == pytest.approx(math.sqrt(300 * (0.98 + 9.81 * 0.15 / 1.5)))


def test_speed_limit_rejects_bad_radius():
    with pytest.raises(ValueError, match='radius_m'):
        speed_limit_mps(float('nan'), 0.1)


def test_load_control_force_is_eq_5_15():
    assert load_control_force_n(10776.0) == pytest.approx(13.2e3, rel=2e-3)
    assert load_control_force_n(10776.0) == pytest.approx(10776 * 9.81 / 8)
    assert load_control_force_n(10776.0, n_actuators=8) == pytest.approx(10776 * 9.81 / 16)
    for bad in (dict(m_load_kg=-1.0), dict(m_load_kg=float('nan')),
                dict(m_load_kg=1.0, n_actuators=0), dict(m_load_kg=1.0, n_actuators=2.5)):
        with pytest.raises(ValueError):
            load_control_force_n(**bad)


# ------------------------------------------------------------------ eq. 5.2-5.14
def test_parallel_roll_equilibrium_satisfies_the_equations():
    r = parallel_roll_equilibrium(**OURS)
    assert r['converged'] and r['iterations'] > 2
    w = r['inputs']['m_kg'] * r['g_tot_mps2']
    for key, val in r['residuals'].items():
        scale = w if key.endswith('_n') else (w * 2.0 if key.endswith('_nm') else 1.0)
        assert abs(val) < 1e-9 * scale, key
    # eq. 5.4 and 5.5 are the thesis's choice: air springs equal, actuators opposite
    assert r['F_sl_n'] == r['F_sr_n'] and r['F_al_n'] == -r['F_ar_n']
    # the fixed point: alpha from the primary deflections (eq. 5.10-5.12) at the final theta
    alpha = math.atan((r['F_pr_n'] - r['F_pl_n']) / OURS['k_p_npm'] / (2 * OURS['f_m']))
    assert r['theta_rad'] == pytest.approx(r['theta0_rad'] + alpha, abs=1e-12)
    assert r['alpha_rad'] > 0                          # primary deflection adds to the tilt
    assert r['theta0_rad'] == pytest.approx(math.asin(0.98 / 9.81))


def test_parallel_roll_moment_about_left_actuator_balances():
    """Eq. 5.6 recomputed independently of the implementation's residuals."""
    r = parallel_roll_equilibrium(**OURS, g_z_mps2=9.76)
    m, h, e, d = OURS['m_kg'], OURS['h_m'], OURS['e_m'], OURS['d_m']
    g_tot = math.hypot(9.76, 0.98)
    th = r['theta_rad']
    moment = (r['F_sl_n'] * (d - e) + e * m * g_tot * math.cos(th) + h * m * g_tot * math.sin(th)
              - 2 * r['F_ar_n'] * e - r['F_sr_n'] * (d + e))
    assert abs(moment) < 1e-6
    assert r['F_ar_n'] == pytest.approx(m * g_tot * h * math.sin(th) / (2 * e), rel=1e-12)


def test_parallel_roll_is_antisymmetric_in_lateral_acceleration():
    pos = parallel_roll_equilibrium(**OURS, a_mps2=0.98)
    neg = parallel_roll_equilibrium(**OURS, a_mps2=-0.98)
    for k in ('theta_rad', 'alpha_rad', 'F_ar_n', 'F_al_n'):
        assert neg[k] == pytest.approx(-pos[k], rel=1e-12)
    assert neg['F_sl_n'] == pytest.approx(pos['F_sl_n'], rel=1e-12)
    assert neg['F_pl_n'] == pytest.approx(pos['F_pr_n'], rel=1e-12)


def test_rigid_primary_gives_the_closed_form_eq_5_7():
    args = dict(OURS, k_p_npm=math.inf)
    r = parallel_roll_equilibrium(**args)
    g_tot = math.hypot(9.81, 0.98)
    closed = OURS['m_kg'] * g_tot * OURS['h_m'] / (2 * OURS['e_m']) * (0.98 / 9.81)
    assert r['alpha_rad'] == 0.0
    assert r['F_ar_n'] == pytest.approx(closed, rel=1e-12)
    assert parallel_roll_equilibrium(**OURS)['F_ar_n'] > r['F_ar_n']


def test_parallel_roll_rejects_bad_input_and_reports_divergence():
    with pytest.raises(ValueError, match='e_m'):
        parallel_roll_equilibrium(**dict(OURS, e_m=0.0))
    with pytest.raises(ValueError, match='a_mps2'):
        parallel_roll_equilibrium(**OURS, a_mps2=10.0)
    with pytest.raises(ValueError, match='m_kg'):
        parallel_roll_equilibrium(**dict(OURS, m_kg=float('nan')))
    with pytest.raises(RuntimeError, match='roll stiffness'):
        parallel_roll_equilibrium(**dict(OURS, k_p_npm=1e3), max_iter=50)


def test_thesis_inputs_reproduce_39_3_kN_for_both_gz():
    ti = THESIS_INPUTS
    m = ti['car_body_mass_kg'] + ti['payload_mass_kg']
    assert m == 53052.0
    h = ti['cog_height_m'] - ti['secondary_height_m']
    kp = 4 * ti['primary_stiffness_per_box_npm']
    for gz in (9.76, 9.81):
        r = parallel_roll_equilibrium(m, h, ti['actuator_semi_spacing_m'],
                                      ti['air_spring_semi_spacing_m'],
                                      ti['primary_semi_spacing_m'], kp, 0.98, gz)
        assert r['F_ar_n'] / ti['actuators_per_side_2d'] == pytest.approx(39.3e3, abs=50)
    fitted = fit_cog_height_to_force(39.3e3, m, ti['actuator_semi_spacing_m'],
                                     ti['air_spring_semi_spacing_m'], ti['primary_semi_spacing_m'],
                                     kp)
    assert fitted == pytest.approx(h, abs=1e-3)


def test_parallel_roll_inputs_map_our_parameters(params):
    pin = parallel_roll_inputs(params)
    assert pin['m_kg'] == params['car_body.mass'] + params['car_body.payload_full']
    assert pin['h_m'] == pytest.approx(params['car_body.cog_height']
                                       - params['secondary.air_spring_height'])
    assert pin['e_m'] == params['secondary.vertical_damper_semi_spacing']
    assert pin['k_p_npm'] == 4 * params['primary.vertical_stiffness']
    assert pin['actuators_per_side_2d'] == 2
    with pytest.raises(ValueError, match='unknown override'):
        parallel_roll_inputs(params, {'cog_hieght_m': 2.0})


# ------------------------------------------------------------------ passive model
def test_passive_forces_scale_linearly_with_lateral_acceleration(model, params):
    full = passive_quasi_static(model, 0.98, 9.81, params)
    half = passive_quasi_static(model, 0.49, 9.81, params)
    neg = passive_quasi_static(model, -0.98, 9.81, params)
    for b in ('b1', 'b2'):
        assert abs(full['arb_torque_nm'][b]) > 1e3
        assert half['arb_torque_nm'][b] == pytest.approx(0.5 * full['arb_torque_nm'][b], rel=1e-8)
        assert neg['arb_torque_nm'][b] == pytest.approx(-full['arb_torque_nm'][b], rel=1e-8)
        assert half['roll_rad'][b] == pytest.approx(0.5 * full['roll_rad'][b], rel=1e-8)
        assert full['airspring_force_change_n'][f'{b}_left'] == pytest.approx(
            -full['airspring_force_change_n'][f'{b}_right'], rel=1e-6)
    # the vertical gravity component does not roll the (symmetric) vehicle
    tilted = passive_quasi_static(model, 0.98, 9.76, params)
    assert tilted['arb_torque_nm']['b1'] == pytest.approx(full['arb_torque_nm']['b1'], rel=1e-8)
    # +y (left) load: car body rolls with its left side down; link force = T / (2 l)
    assert full['roll_rad']['b1'] < 0
    l = params['secondary.anti_roll_bar_link_semi_spacing']
    assert full['arb_link_force_n']['b1'] == pytest.approx(abs(full['arb_torque_nm']['b1']) / (2 * l))


def test_passive_arb_torque_closes_the_car_body_roll_moment_balance(model, params):
    """Lateral load at the cog height = air-spring + anti-roll-bar moments (both bogies)."""
    a = 0.98
    r = passive_quasi_static(model, a, 9.81, params)
    m = params['car_body.mass'] + params['car_body.payload_full']
    arm = params['car_body.cog_height'] - params['secondary.air_spring_height']
    ya = params['secondary.air_spring_semi_spacing']
    susp = 0.0
    for b in ('b1', 'b2'):
        f = r['airspring_force_n']
        susp += ya * (f[f'{b}_left'] - f[f'{b}_right']) + r['arb_torque_nm'][b]
    assert -susp == pytest.approx(m * a * arm, rel=1e-6)
    # the ARB part alone is what it would take from the actuators; roll stiffness ratio
    k_arb = params['secondary.anti_roll_bar_stiffness']
    k_air = 2 * ya ** 2 * params['secondary.air_spring_vertical_stiffness']
    share = r['roll_moment_balance']['arb_share']
    assert share == pytest.approx(k_arb / (k_arb + k_air), rel=1e-6)
    assert abs(r['roll_moment_balance']['residual_nm']) < 1e-6 * m * a * arm


def test_roll_moment_balance_holds_with_iso5982_passengers():
    hi = build_vehicle_model(payload='full', fidelity='high')
    r = passive_quasi_static(hi, 0.98, 9.81)
    bal = r['roll_moment_balance']
    assert abs(bal['load_moment_nm']) > 1e4
    assert abs(bal['residual_nm']) < 1e-6 * abs(bal['load_moment_nm'])
    assert hi.meta['form'] == 'appendix-b'        # integrator states handled


def test_passive_rejects_model_without_anti_roll_bars():
    m1 = build_vehicle_model(scenario='scenario1', payload='full')
    with pytest.raises(ValueError, match='anti-roll bar'):
        passive_quasi_static(m1)
    with pytest.raises(ValueError, match='NamedStateSpace'):
        passive_quasi_static('model.json')


# ------------------------------------------------------------------ scenarios 3, rating
def test_superposition_and_rating():
    s = superpose_scenario3(-32.3e3, 13.2e3)
    assert s['max_n'] == pytest.approx(45.5e3) and s['side_opposite_sign_n'] == pytest.approx(
        -19.1e3)
    rows = {r['name']: r for r in compare_with_rating({'s1': 32.3e3, 's2': 13.2e3, 'x': 5e3})}
    assert rows['s1']['verdict'] == 'no' and not rows['s1']['feasible']
    assert rows['s2']['verdict'].startswith('marginal')
    assert rows['x']['feasible'] and rows['x']['margin'] == pytest.approx(8e3)
    with pytest.raises(ValueError, match='peak_force_n'):
        ActuatorRating(rated_force_n=20e3, peak_force_n=10e3)
    with pytest.raises(ValueError, match='rated_power_w'):
        ActuatorRating(rated_power_w=float('nan'))


def test_report_with_thesis_inputs_reproduces_the_thesis():
    rep = requirements_report(overrides=THESIS_INPUTS)
    s = rep['summary']
    assert s['scenario2'] == pytest.approx(13.2e3, rel=2e-3)
    assert s['scenario1_parallel'] == pytest.approx(39.3e3, abs=50)
    assert s['scenario1_passive'] == 32.3e3
    assert s['scenario3'] == pytest.approx(46e3, abs=1e3)
    assert rep['vehicle'].startswith('thesis inputs')
    verdict = {r['name']: r['verdict'] for r in rep['feasibility']}
    # thesis 5.4: the actuator handles Scenario 2 (approximately) but not 1 or 3
    assert verdict['scenario1_passive'] == 'no' and verdict['scenario3'] == 'no'
    assert verdict['scenario2'] != 'no'


def test_report_for_our_vehicle_is_consistent(model):
    rep = requirements_report(model)
    s = rep['summary']
    s1 = rep['scenario1_passive']
    assert s['scenario1_passive'] == pytest.approx(s1['arb_torque_nm'] / (2 * 1.3))
    assert s['scenario3'] == pytest.approx(s['scenario1_passive'] + s['scenario2'])
    # keeping the body parallel needs more than imitating the passive roll (thesis 5.2.3)
    assert s['scenario1_parallel'] > s['scenario1_passive']
    heavier = requirements_report(overrides={'payload_mass_kg': 2 * 10776.0})
    assert heavier['summary']['scenario2'] == pytest.approx(2 * s['scenario2'])
    assert heavier['summary']['scenario1_passive'] > s['scenario1_passive']
    with pytest.raises(ValueError, match='cog_height_m'):
        requirements_report(overrides={'cog_height_m': -1.0})
    with pytest.raises(ValueError, match='unknown override'):
        requirements_report(overrides={'speed': 3})


# ------------------------------------------------------------------ Appendix D statistics
def _sines(n=20000, fs=200.0, A=2000.0, B=0.05, f0=1.3):
    t = np.arange(n) / fs
    # an integer number of periods: 1.3 Hz * 100 s = 130 periods
    return t, A * np.sin(2 * np.pi * f0 * t), B * np.sin(2 * np.pi * f0 * t)


def test_element_statistics_on_sinusoids():
    fs, A, B = 200.0, 2000.0, 0.05
    t, F, v = _sines(fs=fs, A=A, B=B)
    sig = {'force_vdamper_b1_right': F, 'vel_vdamper_b1_right': v}
    st = element_statistics(sig, fs, arb_link_semi_spacing_m=1.1)
    e = st['elements']['VD_B1_R']
    assert e['F_mean_n'] == pytest.approx(2 * A / np.pi, rel=1e-3)
    assert e['F_max_n'] == pytest.approx(A, rel=1e-3)
    assert e['P_mean_w'] == pytest.approx(A * B / 2, rel=1e-3)
    assert e['P_net_w'] == pytest.approx(A * B / 2, rel=1e-3)
    assert e['P_max_w'] == pytest.approx(A * B, rel=1e-3)
    assert e['E_abs_j'] == pytest.approx(A * B / 2 * 100.0, rel=1e-3)
    assert st['duration_s'] == pytest.approx(100.0)
    # quadrature: no net power, mean |P| = A B / pi
    vq = B * np.cos(2 * np.pi * 1.3 * t)
    eq = element_statistics({'force_vdamper_b1_right': F, 'vel_vdamper_b1_right': vq}, fs,
                            1.1)['elements']['VD_B1_R']
    assert abs(eq['P_net_w']) < 1e-3 * A * B
    assert eq['P_mean_w'] == pytest.approx(A * B / np.pi, rel=1e-3)


def test_anti_roll_bar_link_forces_and_power_split():
    fs, l, e = 200.0, 1.1, 1.3
    t, T, om = _sines(fs=fs, A=20e3, B=0.01)
    vc = 0.03 * np.sin(2 * np.pi * 0.7 * t)                # bogie bounce, other frequency
    Fd = np.zeros_like(t)
    sig = {'force_arb_b1': T, 'vel_arb_b1': om,
           'force_vdamper_b1_right': Fd, 'vel_vdamper_b1_right': vc - e * om,
           'force_vdamper_b1_left': Fd, 'vel_vdamper_b1_left': vc + e * om}
    st = element_statistics(sig, fs, l)
    assert st['arb_power_method'] == 'link'
    L, R = st['elements']['ARB_B1_L'], st['elements']['ARB_B1_R']
    assert L['F_max_n'] == pytest.approx(20e3 / (2 * l), rel=1e-3)
    assert L['F_mean_n'] == pytest.approx(R['F_mean_n'])
    # links together deliver the bar's T * omega (net = 20e3 * 0.01 / 2 W)
    assert L['P_net_w'] + R['P_net_w'] == pytest.approx(20e3 * 0.01 / 2, rel=1e-3)
    # per position: link + damper (damper force zero here)
    assert st['positions']['B1_L']['F_max_n'] == pytest.approx(L['F_max_n'])
    split = element_statistics({'force_arb_b1': T, 'vel_arb_b1': om}, fs, l)
    assert split['arb_power_method'] == 'split'
    sl = split['elements']['ARB_B1_L']
    assert sl['P_mean_w'] == pytest.approx(20e3 * 0.01 / 4, rel=1e-3)   # T omega / 2 per link
    assert split['overall']['F_max_n'] == pytest.approx(20e3 / (2 * l), rel=1e-3)


def test_signed_sum_per_position():
    fs = 100.0
    t = np.arange(1000) / fs
    T = np.full_like(t, 2.2e3)                 # constant bar torque: links +-1 kN
    Fd = 500.0 * np.sin(2 * np.pi * t)
    z = np.zeros_like(t)
    sig = {'force_arb_b2': T, 'vel_arb_b2': z,
           'force_vdamper_b2_right': Fd, 'vel_vdamper_b2_right': z,
           'force_vdamper_b2_left': Fd, 'vel_vdamper_b2_left': z}
    st = element_statistics(sig, fs, 1.1)
    assert st['positions']['B2_L']['F_max_n'] == pytest.approx(1500.0, rel=1e-3)
    assert st['positions']['B2_R']['F_max_n'] == pytest.approx(1500.0, rel=1e-3)
    assert st['positions']['B2_L']['F_mean_n'] == pytest.approx(1000.0, rel=1e-6)


def test_element_statistics_rejects_bad_signals():
    ok = np.ones(10)
    with pytest.raises(ValueError, match='non-finite'):
        element_statistics({'force_arb_b1': np.array([1.0, np.nan]),
                            'vel_arb_b1': np.ones(2)}, 10.0, 1.1)
    with pytest.raises(ValueError, match='samples'):
        element_statistics({'force_arb_b1': ok, 'vel_arb_b1': np.ones(9)}, 10.0, 1.1)
    with pytest.raises(ValueError, match='no velocity'):
        element_statistics({'force_vdamper_b1_left': ok}, 10.0, 1.1)
    with pytest.raises(ValueError, match='fs'):
        element_statistics({'force_arb_b1': ok, 'vel_arb_b1': ok}, 0.0, 1.1)
    with pytest.raises(ValueError, match="arb_power='link'"):
        element_statistics({'force_arb_b1': ok, 'vel_arb_b1': ok}, 10.0, 1.1, arb_power='link')


# ------------------------------------------------------------------ CLI
def test_cli_json_thesis_inputs(capsys):
    assert main(['requirements', '--thesis-inputs', '--json']) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep['summary']['scenario2'] == pytest.approx(13214.07)
    assert rep['summary']['scenario1_parallel'] == pytest.approx(39.3e3, abs=50)
    assert rep['rating']['rated_force_n'] == 13e3


def test_cli_table_and_overrides(capsys):
    assert main(['requirements', '--payload-mass', '5000', '--rated-force', '20000']) == 0
    out = capsys.readouterr().out
    assert 'Scenario 1, passive model' in out and 'overridden: payload_mass_kg' in out
    assert main(['requirements', '--json', '--lateral-acc', '0.49']) == 0
    half = json.loads(capsys.readouterr().out)
    assert main(['requirements', '--json']) == 0
    full = json.loads(capsys.readouterr().out)
    assert half['summary']['scenario1_passive'] == pytest.approx(
        0.5 * full['summary']['scenario1_passive'], rel=1e-8)


def test_cli_rejects_bad_values(capsys):
    assert main(['requirements', '--cog-height', 'nan']) == 2
    assert 'cog_height_m' in capsys.readouterr().err
    assert main(['requirements', '--peak-force', '1000']) == 2
    assert 'peak_force_n' in capsys.readouterr().err
