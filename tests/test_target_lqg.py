"""The target-weighted LQG (rail_core.control.target_lqg) and the track model it needs:
second-order Pade delay sections, the alignment shaping filter, the dual ascent's
optimality and weak duality, and the discrete controller against its own prediction."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rail_core.control.observer import (_delay_chain, _pade_section, shaping_filter,
                                        track_disturbance_model)
from rail_core.control.target_lqg import (ACC_CHANNELS, DEFL_CHANNELS, check_target_options,
                                          design_target_lqg, lqg_of_multipliers, lqg_variances,
                                          target_problem, target_weights)
from rail_core.track.irregularities import spectrum as track_spectrum

EPS = np.finfo(float).eps


def _response(A, b, c, d, s):
    return c @ np.linalg.solve(s * np.eye(A.shape[0]) - A, b) + d


@pytest.mark.parametrize('order', [1, 2])
def test_a_pade_section_is_all_pass_with_the_pade_phase(order):
    """|H(j w)| = 1 at every frequency; the phase is that of the Pade form."""
    h = 0.02
    A, b, c, d = _pade_section(h, order)
    for f in (0.5, 3.0, 10.0, 40.0):
        s = 2j * np.pi * f
        H = _response(A, b, c, d, s)
        x = s * h
        exact = ((1 - x / 2) / (1 + x / 2) if order == 1 else
                 (1 - x / 2 + x ** 2 / 12) / (1 + x / 2 + x ** 2 / 12))
        assert abs(abs(H) - 1.0) < 1e3 * EPS
        assert abs(H - exact) < 1e3 * EPS


def test_second_order_sections_delay_better_for_fewer_states():
    """The delay line to the last wheelset (21.55 m at 160 km/h): order 2 with 42 states
    beats order 1 with 80 states at 2 and 5 Hz; the phase error of order 2 falls like
    h^4 per unit delay (halving h: about 16 times)."""
    v = 160 / 3.6
    delays = [0.0, 2.56 / v, 18.99 / v, 21.55 / v]

    def err(section, order, f):
        A, B, taps = _delay_chain(delays, section, order)
        c, d = taps[3]
        s = 2j * np.pi * f
        H = c @ np.linalg.solve(s * np.eye(A.shape[0]) - A, B[:, 0]) + d
        assert abs(abs(H) - 1.0) < 1e-9
        return abs(np.angle(H * np.exp(s * delays[3]))), A.shape[0]

    for f in (2.0, 5.0):
        e2, n2 = err(1.11 / v, 2, f)
        e1, n1 = err(1.11 / v / 4, 1, f)
        assert n2 < n1 and e2 < e1
    e_h, _ = err(1.11 / v, 2, 5.0)
    e_h2, _ = err(1.11 / v / 2, 2, 5.0)
    assert 10 < e_h / e_h2 < 24


@pytest.mark.parametrize('section_m, within', [(0.7, True), (1.11, False)])
def test_the_default_delay_line_is_converged_at_the_lowest_speed(section_m, within):
    """At 80 km/h (the envelope's lowest speed) the wavelengths that the comfort at the
    positions feels are shortest: the design model's passive Wz there, with the default
    sections (0.7 m), is within 2 % of the model with sections half as long (the phase
    error of an order-2 section falls like its length^4); with 1.11 m sections it is
    not (10 % too high: the designs missed their predictions by 0.08-0.09 in Wz ratio)."""
    def wz(section):
        p = target_problem(dict(speed_kmh=80.0, pade_section_m=section))
        return (100 * np.sqrt(p.passive_var[:len(ACC_CHANNELS)])) ** 0.3
    assert check_target_options({})['pade_section_m'] == 0.7
    err = np.max(np.abs(wz(section_m) / wz(0.35) - 1))
    assert (err < 0.02) == within, err


def test_the_alignment_filter_has_the_erri_alignment_spectrum():
    """|H(j w)|^2 / pi = S(w / v) / v for the alignment, as for the vertical profile."""
    v = 50.0
    A, B, Cp, _ = shaping_filter('erri-high', 'lateral_m', speed_mps=v)
    S = track_spectrum('erri-high', 'lateral_m')
    for om in (0.05, 0.5, 2.0):
        w = om * v
        H = (np.atleast_2d(Cp) @ np.linalg.solve(1j * w * np.eye(A.shape[0]) - A, B))[0, 0]
        assert abs(abs(H) ** 2 / math.pi - S.psd_omega(np.array([om]))[0] / v) \
            < 1e-9 * S.psd_omega(np.array([om]))[0] / v


def test_the_track_model_with_alignment_feeds_the_lateral_inputs():
    m = track_disturbance_model(50.0, 'erri-high', preview=True, lateral=True,
                                delays_s=[0.0, 0.05, 0.38, 0.43], pade_order=2,
                                pade_section_s=0.02)
    assert m.disturbance_names == ('xi_vert', 'xi_roll', 'xi_lat')
    i = m.output_names.index('ws4_lat_pos')
    assert np.any(m.C[i]) and m.meta['lateral'] and m.meta['pade_order'] == 2
    plain = track_disturbance_model(50.0, 'erri-high')
    assert not np.any(plain.C[plain.output_names.index('ws1_lat_pos')])


@pytest.fixture(scope='module')
def problem():
    return target_problem(dict(speed_kmh=160.0))


def test_the_passive_reference_is_left_right_symmetric(problem):
    """The vehicle and the track statistics are symmetric: the passive variance at a right
    position equals the left one's to rounding."""
    var = dict(zip(ACC_CHANNELS + DEFL_CHANNELS, problem.passive_var))
    for a, b in (('acc_front_right', 'acc_front_left'), ('acc_rear_right', 'acc_rear_left'),
                 ('defl_front_right', 'defl_front_left')):
        assert abs(var[a] - var[b]) <= 1e-6 * var[a], (a, b)


def test_each_lqg_is_optimal_for_its_own_multipliers():
    """With the Kalman filter of the true noises (no fictitious force noise: its
    innovations are white), the LQ gain of multipliers lam minimises sum lam_i v_i against
    the gain of any other multipliers (the separation principle); and the dual value
    lam . v(lam) - 1 is at most the worst v - 1 (weak duality with sum lam = 1)."""
    problem = target_problem(dict(speed_kmh=160.0, input_noise_n=0.0, curving_rms=0.0))
    n = problem.n_criteria
    rng = np.random.default_rng(5)
    lams = [np.full(n, 1.0 / n)] + [x / x.sum() for x in rng.uniform(0.2, 1.0, (2, n))]
    vs = [lqg_variances(problem, lam)[0] for lam in lams]
    for i, lam in enumerate(lams):
        own = lam @ vs[i]
        for j, v in enumerate(vs):
            assert own <= lam @ v * (1 + 1e-6), (i, j)
        assert own - 1.0 <= vs[i].max() - 1.0 + 1e-12


def test_the_ascent_keeps_its_best_point_and_reports_a_dual_below_it(problem):
    res = target_weights(problem, iterations=3)
    assert res['worst'] == min(res['history'])
    assert res['dual'] <= res['worst'] - 1.0 + 1e-9
    assert abs(res['lam'].sum() - 1.0) < 1e3 * EPS and np.all(res['lam'] > 0)


def test_state_noise_speeds_up_the_filter_errors_it_hardly_sees(problem):
    """``state_noise`` q adds q I to the filter's process noise and nothing else, it is not
    a certificate (the filter is detuned), and it speeds up the slowest error mode of the
    Kalman filter: without it, at 160 km/h, the yaw and lateral states the vertical
    measurements hardly see decay with a time constant of about 9 s.  Every error mode
    also obeys the Lyapunov bound of the filter's Riccati solution Y:
    (A - L C) Y + Y (A - L C)' = -(G G' + L V L') <= -q I gives Re(lambda) <= -q / (2
    lambda_max(Y))."""
    import dataclasses
    import scipy.linalg as sla
    q = 1e-3
    noisy = dataclasses.replace(problem, state_noise=q)
    assert not noisy.dual_is_bound
    np.testing.assert_allclose(noisy.kalman_noise - problem.kalman_noise,
                               q * np.eye(problem.A.shape[0]), rtol=0,
                               atol=1e3 * EPS * np.abs(problem.kalman_noise).max())
    slowest = {}
    for p in (problem, noisy):
        V = p.V * p.measurement_noise_scale
        Y = sla.solve_continuous_are(p.A.T, p.Cm.T, p.kalman_noise, V)
        L = Y @ p.Cm.T @ np.linalg.inv(V)
        slowest[p.state_noise] = np.linalg.eigvals(p.A - L @ p.Cm).real.max()
        if p.state_noise:
            lam_max = np.linalg.eigvalsh(0.5 * (Y + Y.T)).max()
            assert slowest[q] <= -q / (2 * lam_max)
    assert slowest[q] < 2.0 * slowest[0.0] < 0, slowest


@pytest.mark.parametrize('bad, msg', [
    ({'iterations': 0}, 'iterations'), ({'pade_order': 3}, 'pade_order'),
    ({'deflection': float('nan')}, 'deflection'), ({'wz_positions': -0.7}, 'wz_positions'),
    ({'input_noise_n': -1.0}, 'input_noise_n'), ({'scenario': 'both'}, 'scenario'),
    ({'payload': 'half'}, 'payload'), ({'spectrum': 'fra-4'}, 'spectrum'),
    ({'preview': 'yes'}, 'preview'), ({'vehicle': [1]}, 'vehicle'),
    ({'speed': 200}, 'unknown'), ({'speed_kmh': True}, 'speed_kmh'),
    ({'anti_windup': 'both'}, 'anti_windup'), ({'alignment': 'no'}, 'alignment'),
    ({'state_noise': -0.01}, 'state_noise'), ({'state_noise': float('inf')}, 'state_noise'),
    ({'curving_rms': -0.5}, 'curving_rms'), ({'curving_s': 0.0}, 'curving_s')])
def test_bad_options_are_refused_by_name(bad, msg):
    with pytest.raises(ValueError, match=msg):
        check_target_options(bad)


@pytest.fixture(scope='module')
def design():
    return design_target_lqg(dict(speed_kmh=160.0, iterations=2))


def _static_deflections(controller, speed_kmh: float) -> np.ndarray:
    """Deflections (m) at the four positions per 1 m/s^2 of steady uncompensated lateral
    acceleration, in closed loop with ``controller`` (None: open) on the full model with
    the actuator lag at the controller's rate: the steady state of the sampled loop."""
    from rail_core.control import evaluation as ev
    from rail_core.control.controller_file import zero_controller
    from rail_core.sim.simulation import closed_loop, discretize
    c = controller or zero_controller()
    plant = discretize(ev.active_plant(ev.EvalSpec(speed_kmh=speed_kmh, scenario='1',
                                                   noise=None), c), c.dt)
    cl = closed_loop(plant, c.as_statespace(), list(c.input_names))
    j = cl.disturbance_index(['qs_lateral_acc'])[0]
    io = cl.output_index([f'defl_{p}' for p in ('front_right', 'front_left', 'rear_right',
                                                'rear_left')])
    x = np.linalg.solve(np.eye(cl.n_states) - cl.A, cl.N[:, j])
    return cl.C[io] @ x + cl.M[io, j]


@pytest.fixture(scope='module')
def curving_designs():
    return {rms: design_target_lqg(dict(speed_kmh=80.0, scenario='1', iterations=2,
                                        curving_rms=rms)) for rms in (0.0, 0.5)}


def test_a_steady_curve_does_not_twist_the_body_with_the_curving_state(curving_designs):
    """A steady curve's uncompensated lateral acceleration rolls the car body on its
    secondary suspension, front and rear alike in the open loop.  With the curving state
    (the default) the filter knows where a steady roll comes from, and the loop holds the
    static deflection at every position below half the open loop's, front and rear alike;
    without it the filter explains the roll by track and body states, and the loop holds
    the front more than the rear, twisting the body (the full 80 km/h design in thesis
    case 2: mean deflection 1.4 mm at the front and 23.8 mm at the rear, against the
    passive 7.8 mm at both)."""
    open_loop = _static_deflections(None, 80.0)
    ref = np.abs(open_loop).max()
    assert abs(open_loop[0] - open_loop[2]) < 1e-6 * ref            # front = rear
    for rms, c in curving_designs.items():
        assert c.provenance['design_model_states'] == (curving_designs[0.0].provenance[
            'design_model_states'] + (1 if rms else 0))
    with_state = _static_deflections(curving_designs[0.5], 80.0)
    without = _static_deflections(curving_designs[0.0], 80.0)
    assert np.abs(with_state).max() < 0.5 * ref, with_state / ref
    assert abs(with_state[0] - with_state[2]) < 0.1 * ref, with_state / ref
    print('static deflection over the open loop\'s: with', with_state / ref, 'without',
          without / ref)
    assert abs(without[0] - without[2]) > 0.1 * ref, without / ref


def test_the_controller_reads_the_eight_measurements_and_holds_the_command(design):
    from rail_core.model.vehicle import MEASURED_OUTPUTS
    assert design.input_names == tuple(MEASURED_OUTPUTS)
    assert design.n_states == design.provenance['design_model_states'] + 4
    pred = design.provenance['predicted']
    assert set(pred['wz_ratio']) == set(ACC_CHANNELS)
    assert 0 < pred['force_rms_n'] < 37e3 / 3 * math.sqrt(pred['worst_normalised']) * 1.0001


def test_the_anti_windup_gives_the_filter_and_the_command_state_the_applied_force(design):
    """Ec = [B_d; I] in the controller's state [x^; u]: where a limit cuts the command the
    filter's prediction takes the applied force (B_d, the sampled plant's input matrix)
    and the command state holds it (I)."""
    from rail_core.control.target_lqg import target_problem
    from rail_core.sim.simulation import discretize
    from rail_core.statespace import NamedStateSpace
    assert design.has_anti_windup
    n = design.n_states - 4
    np.testing.assert_allclose(design.Ec[n:], np.eye(4), rtol=0, atol=1e-12)
    p = target_problem(design.provenance['options'])
    Bd = discretize(NamedStateSpace.build(p.A, p.B, None, p.Cm, None, None), 1e-3).B
    want = Bd * p.state_scale[:, None] / p.force_rms          # in the physical states
    np.testing.assert_allclose(design.Ec[:n], want, rtol=0, atol=1e-9 * np.abs(want).max())


def test_the_discrete_controller_does_what_the_continuous_design_predicts(design):
    """The designed controller in closed loop with the design's own plant (track model
    driven by white noise, the sensor noise of the design), simulated at 1 kHz for 200 s:
    the Wz ratios at the four positions and three comfort points agree with the
    continuous-time prediction.  The tolerance is the sampling spread of a ratio of two
    estimated rms values over about 200 s / 1 s of correlation (about 5 % on the variance,
    1.5 % on Wz) plus the zero-order hold of a 1 kHz design (a fraction of that)."""
    from rail_core.comfort import ride_indices_wz
    from rail_core.control.target_lqg import _plant, check_target_options
    from rail_core.model.actuator import SensorNoise, with_sensor_noise
    from rail_core.model.vehicle import MEASURED_OUTPUTS
    from rail_core.sim.simulation import closed_loop, discretize, simulate
    opts = check_target_options(dict(speed_kmh=160.0))
    dt, T = 1e-3, 200.0
    n = int(T / dt)
    rng = np.random.default_rng(11)
    passive, _, _, _ = _plant('passive', opts)
    active, _, _, _ = _plant('parallel', opts)
    xi = rng.normal(size=(n, passive.n_disturbances)) / math.sqrt(dt)
    outs = list(ACC_CHANNELS)
    yp = simulate(discretize(passive, dt), w=xi, outputs=outs).y
    plant = discretize(with_sensor_noise(active, list(MEASURED_OUTPUTS)), dt)
    sn = SensorNoise()
    noise = rng.normal(size=(n, 8)) * np.array([sn.std_of(m) for m in MEASURED_OUTPUTS])
    cl = closed_loop(plant, design.as_statespace(), [f'noisy_{m}' for m in MEASURED_OUTPUTS])
    ya = simulate(cl, w=np.hstack([xi, noise]), outputs=outs).y
    k0 = int(10.0 / dt)
    ratio = ride_indices_wz(ya[k0:], 1000.0) / ride_indices_wz(yp[k0:], 1000.0)
    pred = np.array([design.provenance['predicted']['wz_ratio'][c] for c in outs])
    assert np.all(np.abs(ratio - pred) < 0.03), dict(zip(outs, ratio - pred))


def test_a_design_is_rebuilt_from_its_multipliers_and_its_file_holds_its_observer_form(
        design, tmp_path):
    """The design's last step alone, from the multipliers in its provenance, gives its
    matrices (the same arithmetic: equal bit for bit); its file holds the observer form
    (model and gains, a seventh of the matrices' size) and reads back the same matrices."""
    import os
    from rail_core.control.controller_file import load_controller, save_controller
    pred = design.provenance['predicted']
    again = lqg_of_multipliers(design.provenance['options'], pred['multipliers'])
    for k in ('Ac', 'Bc', 'Cc', 'Dc', 'Ec'):
        assert np.array_equal(getattr(again, k), getattr(design, k)), k
    path = save_controller(design, tmp_path / 'c.json')
    d = json.loads(path.read_text())
    assert 'observer_form' in d and 'Ac' not in d
    back = load_controller(path)
    assert all(np.array_equal(getattr(back, k), getattr(design, k))
               for k in ('Ac', 'Bc', 'Cc', 'Dc', 'Ec'))
    full = dict(d, version=1, **{k: getattr(design, k).tolist()
                                 for k in ('Ac', 'Bc', 'Cc', 'Dc', 'Ec')})
    del full['observer_form']
    (tmp_path / 'full.json').write_text(json.dumps(full, indent=1))
    assert os.path.getsize(path) * 7 < os.path.getsize(tmp_path / 'full.json')


@pytest.mark.parametrize('bad, msg', [
    ({}, 'missing'),
    (dict(nonsense=1.0), 'unknown'),
    ('x', 'must be an object'),
])
def test_bad_multipliers_are_refused(design, bad, msg):
    with pytest.raises(ValueError, match=msg):
        lqg_of_multipliers(design.provenance['options'], bad)
    lam = dict(design.provenance['predicted']['multipliers'])
    lam[next(iter(lam))] = -1.0
    with pytest.raises(ValueError, match='non-negative'):
        lqg_of_multipliers(design.provenance['options'], lam)
    lam[next(iter(lam))] = 'a'
    with pytest.raises(ValueError, match='must be numbers'):
        lqg_of_multipliers(design.provenance['options'], lam)


def test_rail_design_writes_a_target_lqg_file(tmp_path, capsys):
    from rail_core.cli import main as rail_main
    w = tmp_path / 'w.json'
    w.write_text(json.dumps(dict(speed_kmh=120.0, iterations=1)))
    out = tmp_path / 'c.json'
    assert rail_main(['design', '--method', 'target-lqg', '--weights', str(w),
                      '--out', str(out)]) == 0
    from rail_core.control.controller_file import load_controller
    c = load_controller(out)
    assert c.provenance['method'] == 'target-lqg'
    assert c.provenance['options']['speed_kmh'] == 120.0
    assert c.has_anti_windup and 'with anti-windup' in capsys.readouterr().out


def test_an_impossible_target_is_proven_out_of_reach_and_a_loose_one_is_met(capsys):
    """A deflection 0.3 times the passive one with the comfort targets: the dual is
    positive (weak duality: no controller from the eight measurements can); targets the
    passive vehicle nearly meets already are met by the design, and the dual, a lower
    bound of the worst criterion minus 1, stays below zero.  ``rail design`` says which."""
    from rail_core.cli import main as rail_main
    cert = dict(speed_kmh=120.0, iterations=2, input_noise_n=0.0, force_peak_factor=1.0,
                rate_peak_factor=1.0, curving_rms=0.0)
    p = target_problem(dict(cert, deflection=0.3))
    assert p.dual_is_bound
    assert target_weights(p, iterations=1)['dual'] > 0
    loose = target_weights(target_problem(dict(cert, wz_positions=0.99,
                                               wz_comfort_points=0.99, deflection=2.0)), 2)
    assert loose['worst'] <= 1.0 and loose['dual'] <= loose['worst'] - 1.0 + 1e-9
    assert not target_problem(dict(speed_kmh=120.0)).dual_is_bound     # detuned filter
    assert not target_problem(dict(cert, curving_rms=0.5)).dual_is_bound
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        w = f'{d}/w.json'
        with open(w, 'w') as fh:
            json.dump(dict(cert, deflection=0.3, iterations=1), fh)
        assert rail_main(['design', '--method', 'target-lqg', '--weights', w,
                          '--out', f'{d}/c.json']) == 0
    out = capsys.readouterr().out
    assert 'NO controller from the eight measurements meets these targets' in out, out


def test_rail_bound_brackets_the_deflection_floor(capsys):
    """``rail bound``: a deflection target of 0.3 is proven out of reach, a loose one is
    met, and the bisection keeps out_of_reach < met with every run's verdict behind it."""
    from rail_core.cli import main as rail_main
    assert rail_main(['bound', '--speed', '120', '--wz-positions', '0.99',
                      '--wz-comfort-points', '0.99', '--low', '0.3', '--high', '3.0',
                      '--steps', '1', '--iterations', '2', '--json']) == 0
    res = json.loads(capsys.readouterr().out)
    assert res['out_of_reach'] == 0.3 and res['met'] is not None
    assert res['out_of_reach'] < res['met'] <= 3.0
    assert len(res['runs']) == 3 and res['options']['input_noise_n'] == 0.0
    for r in res['runs']:
        if r['deflection'] <= res['out_of_reach']:
            assert r['dual'] > 0
        if r['deflection'] == res['met']:
            assert r['worst'] <= 1.0
