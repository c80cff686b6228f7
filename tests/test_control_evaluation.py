"""Closed-loop evaluation on the full model, skyhook design, tuning objective, CLI."""
import json
from pathlib import Path

import numpy as np
import pytest

from rail_core.model.actuator import ActuatorModel, with_actuator_dynamics, with_sensor_noise
from rail_core.control.controller_file import load_controller, save_controller, static_gain_controller, \
    zero_controller
from rail_core.control.evaluation import EvalSpec, criteria_margin, evaluate
from rail_core.control.skyhook import MODAL_TRANSFORM, SkyhookGains, design_skyhook, skyhook_statespace
from rail_core.control.tuning import objective_from_results
from rail_core.model.vehicle import build_vehicle_model

SHORT = dict(length_m=400.0)


def test_zero_controller_reproduces_the_passive_vehicle_exactly():
    r = evaluate(zero_controller(), EvalSpec(**SHORT))
    for name, p in r['positions'].items():
        assert p['wz_ratio'] == pytest.approx(1.0, abs=1e-9), name
        assert p['deflection_ratio'] == pytest.approx(1.0, abs=1e-9), name
    assert r['max_force_n'] == 0.0 and not r['limits_applied']
    assert r['plant_states'] == build_vehicle_model().n_states + 4      # + actuator lags


def test_actuator_lag_has_its_bandwidth_and_no_feedthrough():
    m = build_vehicle_model()
    p = with_actuator_dynamics(m, ActuatorModel(bandwidth_hz=20.0))
    assert np.all(p.D == 0)
    f = np.array([20.0])
    G = p.freqresp(f)[0, p.output_index('applied_act_front_right')[0], 0]
    assert abs(G) == pytest.approx(1 / np.sqrt(2), rel=1e-9)         # -3 dB at 20 Hz
    pn = with_sensor_noise(p, ['acc_front_right'])
    assert pn.disturbance_names[-1] == 'noise_acc_front_right'
    assert pn.M[pn.output_index('noisy_acc_front_right')[0], -1] == 1.0
    assert pn.M[pn.output_index('acc_front_right')[0], -1] == 0.0    # truth stays clean


def test_skyhook_is_velocity_feedback_through_the_modal_transform():
    g = SkyhookGains(c_sky=(2e5, 0, 0, 0), hp_hz=0.3, c_flex=0.0)
    ss = skyhook_statespace(g)
    f = 3.0
    s = 2j * np.pi * f
    G = ss.freqresp([f])[0]                     # (4 forces, 8 measurements)
    expected = -2e5 / (s + 2 * np.pi * 0.3) * np.outer(MODAL_TRANSFORM[0], MODAL_TRANSFORM[0])
    assert np.allclose(G[:, [0, 1, 4, 5]], expected, rtol=1e-9, atol=1e-9)
    assert np.allclose(G[:, [2, 3, 6, 7]], 0.0)
    # the total vertical force is -c * mean velocity
    assert np.sum(G[:, [0, 1, 4, 5]], axis=0) == pytest.approx(-2e5 / (s + 2 * np.pi * 0.3) / 4)


def test_collocated_skyhook_damps_the_car_body_bounce_mode():
    """Closed loop on the continuous full model: bounce damping ratio goes up."""
    m = build_vehicle_model()
    plant = with_actuator_dynamics(m, ActuatorModel())
    from rail_core.sim.simulation import closed_loop, discretize
    ctrl = design_skyhook(SkyhookGains(c_sky=(4e5, 0, 0, 0)))
    dpl = discretize(plant, 1e-3)
    cl = closed_loop(dpl, ctrl.as_statespace(), list(ctrl.input_names))
    lam = np.log(np.linalg.eigvals(cl.A).astype(complex)) / 1e-3
    ol = np.linalg.eigvals(m.A)

    def bounce_zeta(ev):
        cand = ev[(np.abs(ev.imag) > 2 * np.pi * 1.0) & (np.abs(ev.imag) < 2 * np.pi * 1.3)]
        return min(-c.real / abs(c) for c in cand)
    assert np.max(np.abs(np.linalg.eigvals(cl.A))) < 1.0
    assert bounce_zeta(lam) > bounce_zeta(ol) + 0.05


def test_limits_are_applied_step_by_step_when_exceeded():
    Dc = np.zeros((4, 8))
    Dc[[0, 1, 2, 3], [2, 3, 6, 7]] = -3e6        # a stiff relative spring: big forces
    ctrl = static_gain_controller(Dc, force_limit_n=2000.0)
    r = evaluate(ctrl, EvalSpec(**SHORT, noise=None))
    assert r['limits_applied'] and r['saturated_samples'] > 0
    assert r['max_force_n'] <= 2000.0 + 1e-9


def _textbook_limited_loop(dplant, dctrl, measured, W, limit, rate_limit, outputs):
    """The closed loop with limits written out sample by sample, as the thesis would."""
    im, io = dplant.output_index(measured), dplant.output_index(outputs)
    x, xc, u_prev = np.zeros(dplant.n_states), np.zeros(dctrl.n_states), np.zeros(4)
    Y, U = [], []
    for w in W:
        ym = dplant.C[im] @ x + dplant.M[im] @ w
        u = dctrl.C @ xc + dctrl.D @ ym
        u = np.clip(np.clip(u, u_prev - rate_limit * dplant.dt, u_prev + rate_limit * dplant.dt),
                    -limit, limit)
        Y.append(dplant.C[io] @ x + dplant.M[io] @ w)
        U.append(u)
        xc = dctrl.A @ xc + dctrl.B @ ym
        x = dplant.A @ x + dplant.B @ u + dplant.N @ w
        u_prev = u
    return np.array(Y), np.array(U)


@pytest.mark.parametrize('chunk, modal', [(8192, False), (8192, True), (37, True)])
def test_limited_closed_loop_is_the_textbook_loop_in_any_chunking(monkeypatch, chunk, modal):
    from rail_core.control import evaluation as ev
    from rail_core.sim import limited
    from rail_core.sim.simulation import discretize
    monkeypatch.setattr(limited, 'CHUNK', chunk)
    Dc = np.zeros((4, 8))
    Dc[[0, 1, 2, 3], [2, 3, 6, 7]] = -3e6                # big forces: both limits active
    ctrl = static_gain_controller(Dc, force_limit_n=2000.0)
    spec = EvalSpec(**SHORT, noise=None)
    plant = discretize(ev.active_plant(spec, ctrl), 1e-3)
    _, W, names = ev.run_inputs(spec.spectrum, spec.seed, 100.0, 1.0, None, spec.speed_kmh,
                                None, 0.0, tuple(plant.meta['axle_x_m']), 1000.0)
    W = W[:, [list(names).index(n) for n in plant.disturbance_names]]
    measured = list(ctrl.input_names)
    outs = list(ctrl.input_names[:4])
    dctrl = ctrl.as_statespace()
    Y, U, n_sat = limited.simulate_limited(plant, dctrl, measured, W, 2000.0, 2e6, outs,
                                           modal=modal)
    Yr, Ur = _textbook_limited_loop(plant, dctrl, measured, W, 2000.0, 2e6, outs)
    assert 0 < n_sat < len(W)
    np.testing.assert_allclose(U, Ur, rtol=1e-9, atol=1e-9 * np.abs(Ur).max())
    np.testing.assert_allclose(Y, Yr, rtol=1e-9, atol=1e-9 * np.abs(Yr).max())


#: a 160 km/h design of an earlier skyhook schedule: a loop that,
#: once kicked into its limits, stays in a warp limit cycle at about 20 Hz
CYCLING_160 = {
    "c_sky": [233396.25284985144, 198779.58675384524, 1004711.8944726661, 6932047.695597883],
    "c_rel": [-3965.6260551063806, 1576.3929425747137, 4177.162828671565, 9595.38523521594],
    "k_rel": [299049.14551889425, 387960.4425783605, 15974.488952671978, 115693.82402678962],
    "hp_hz": 0.08504732967170628, "deriv_hz": 30.0, "c_flex": 753720.7885089851,
    "flex_hz": 11.099980615407862, "flex_q": 2.1748754302702,
    "c_hf": [-64642.216693180104, -44888.28867931728, 23917.10080454656, 9897.64701393062],
    "hf_hz": 1.5502643554380517,
    "k_hf": [-222740.83809513587, 258924.01274134486, 233792.26642589964, -230672.75970307717],
    "hp_order": 1, "follow": 0.8436513248543692}


def test_the_kick_finds_a_limit_cycle_and_a_loop_that_comes_to_rest():
    """A stable linear loop that oscillates for ever at its limits after a hard kick, and
    the same design with the warp skyhook halved, which comes to rest; and the kick drives
    the actuators to their force limit in both."""
    from rail_core.control.evaluation import limit_cycle_check  # noqa: F401 (public)
    spec = EvalSpec(speed_kmh=160.0, length_m=300.0)
    g = SkyhookGains.from_dict(CYCLING_160)
    cycling = evaluate(design_skyhook(g), spec)
    assert cycling['kick']['limit_cycle'] > 0.9
    assert cycling['kick']['tail_rms_force_n'] > 0.25 * cycling['force_limit_n']
    assert cycling['criteria']['margins']['limit_cycle'] > 0.9
    assert not cycling['criteria']['all_met']
    halved = SkyhookGains.from_dict(dict(CYCLING_160, c_sky=list(
        np.array(CYCLING_160['c_sky']) * [1, 1, 1, 0.5])))
    resting = evaluate(design_skyhook(halved), spec)
    assert resting['limit_cycle'] == 0.0
    # at rest the force decays (the slow modes still carry some of the hardest kick's):
    # well below the limit cycle's, which holds its amplitude
    assert resting['kick']['tail_rms_force_n'] < 0.5 * cycling['kick']['tail_rms_force_n']
    # a limit cycle holds its amplitude, a resting loop's response dies out
    from rail_core.control.evaluation import KICK_SUSTAIN
    assert cycling['kick']['sustain'] > 0.95
    assert resting['kick']['sustain'] < KICK_SUSTAIN
    assert resting['kick']['kicks'] == cycling['kick']['kicks'] == 18    # 9 per kick gain
    assert resting['kick']['limit_cycle_by_gain'] == {1.0: 0.0, 1.25: 0.0}
    # a cycle of the limits themselves: the linear loop is stable under both gains, and the
    # report says nothing of a gain margin
    from rail_core.cli.cmd_control import _gain_margin_note
    assert max(cycling['kick']['spectral_radius_by_gain'].values()) < 1.0
    assert _gain_margin_note(cycling['kick']) == ''
    for r in (cycling, resting):
        assert r['kick']['kick_max_force_n'] == r['force_limit_n']
        assert r['kick']['kick_scale'] > 1
    # the passive vehicle (a controller that never pushes) is not kicked
    z = evaluate(zero_controller(), spec)['kick']
    assert z['limit_cycle'] == 0.0 and z['kick_scale'] == 0.0


def test_the_kicks_with_a_quarter_more_gain_find_a_design_at_the_edge_of_a_cycle():
    """Between the cycling design and the halved one lie designs that come to rest as
    designed but cycle with their force a quarter higher (the kicks' gain margin): they
    count as cycling. The second kick gain is the controller's force scaled, nothing else:
    a controller file scaled by 1.25 shows, as designed, what the kicks at 1.25 showed."""
    import dataclasses
    spec = EvalSpec(speed_kmh=160.0, length_m=300.0)

    def warp_scaled(f):
        return design_skyhook(SkyhookGains.from_dict(dict(CYCLING_160, c_sky=list(
            np.array(CYCLING_160['c_sky']) * [1, 1, 1, f]))))
    edge = evaluate(warp_scaled(0.9), spec)
    assert edge['kick']['limit_cycle_by_gain'][1.0] == 0.0
    assert edge['kick']['limit_cycle_by_gain'][1.25] > 0.9
    assert edge['limit_cycle'] > 0.9 and edge['kick']['gain'] == 1.25
    assert not edge['criteria']['all_met']
    # a share between 0 and 1 (a cycle that starts late), met again to the last digit
    c = warp_scaled(0.7)
    part = evaluate(c, spec)['kick']['limit_cycle_by_gain']
    assert 0.0 == part[1.0] < part[1.25] < 1.0
    up = dataclasses.replace(c, Cc=c.Cc * 1.25, Dc=c.Dc * 1.25)
    # where the linear loop under a kick gain is unstable, the report names the gain margin
    from rail_core.cli.cmd_control import _gain_margin_note
    unstable = dict(edge['kick'], spectral_radius_by_gain={1.0: 0.9995, 1.25: 1.0013})
    assert 'LINEAR loop is unstable under force x 1.25' in _gain_margin_note(unstable)
    assert 'spectral radius 1.00130' in _gain_margin_note(unstable)
    assert evaluate(up, spec)['kick']['limit_cycle_by_gain'][1.0] == part[1.25]


#: a weak Scenario 1 design at 87 km/h (a schedule's gains scaled to a quarter): without
#: passive dampers, kicked some twenty times the track's size to reach the force limit, it is
#: still ringing down at a limit after 2 s of rest
WEAK_SCENARIO1_87 = {
    "c_sky": [51222.73130997946, 49543.756298537446, 187703.5446960433, 33268.67605459732],
    "c_rel": [11887.468403866738, 17005.979952587284, 16232.574035799395, 8587.17392919752],
    "k_rel": [-56868.19961873736, 134939.70320161336, 832502.4580099803, -175343.98008082944],
    "hp_hz": 0.14645854188311513, "deriv_hz": 30.0, "c_flex": 201624.48461722364,
    "flex_hz": 7.958447155445597, "flex_q": 2.509828711713623,
    "c_hf": [1957.8849711352395, -14787.987053903606, 3995.425197570434, 7343.8405257180275],
    "hf_hz": 0.7883239294353228,
    "k_hf": [-29547.165956830147, 101509.09813300174, 46802.51852030021, -23949.892363136994],
    "hp_order": 1, "follow": 0.9416046381138663}


def test_a_response_dying_out_at_a_limit_is_no_limit_cycle():
    """A loop still at a limit after 2 s of rest whose force dies out (the rms of the last
    second well below the second before's) comes to rest: no limit cycle."""
    from rail_core.control.envelope import condition_by_name
    from rail_core.control.evaluation import KICK_SUSTAIN
    spec = condition_by_name('case 3').spec(seed=2, scenario='1', length_m=500.0)
    k = evaluate(design_skyhook(SkyhookGains.from_dict(WEAK_SCENARIO1_87)), spec)['kick']
    assert k['at_limit'] > 0.05 and k['sustain'] < 0.8 * KICK_SUSTAIN
    assert k['limit_cycle'] == 0.0 and max(k['limit_cycle_by_gain'].values()) == 0.0


def test_criteria_margin_and_objective():
    pos = {p: dict(wz_ratio=0.7, deflection_ratio=0.9) for p in
           ('front_right', 'front_left', 'rear_right', 'rear_left')}
    pos.update({c: dict(wz_ratio=0.8, deflection_ratio=1.1) for c in
                ('B1_C', 'C_C', 'B2_C', 'B1_R', 'B1_L')})
    r = dict(positions=pos, max_force_n=10e3, force_limit_n=37e3)
    c = criteria_margin(r)
    assert c['margins']['deflection'] == pytest.approx(0.1)
    assert not c['all_met']
    r['criteria'] = c
    # a violated target always dominates the small bonus of the others
    assert objective_from_results([r]) > 0.09
    # and a limit cycle after the kicks (any share of a rest at a limit) outweighs them all
    from rail_core.control.tuning import CYCLE_PENALTY
    cyc = dict(r, limit_cycle=0.003)
    cyc['criteria'] = criteria_margin(cyc)
    assert cyc['criteria']['margins']['limit_cycle'] == 0.003 and not cyc['criteria']['all_met']
    assert objective_from_results([r, cyc]) > CYCLE_PENALTY > objective_from_results([r])


@pytest.mark.parametrize('name, scenario', [('best-parallel', 'parallel'),
                                            ('skyhook-scenario1', '1')])
def test_shipped_skyhook_schedules_are_envelope_tuned_and_their_record_reproduces(
        name, scenario):
    """The shipped controllers are skyhook schedules tuned over the envelope
    (``rail tune --envelope``) on seeds the acceptance check never uses, one design per
    envelope speed, and re-evaluating the slowest point's conditions on its tuning seeds
    gives exactly the worst figures the tuner recorded (the file is the tuned one; the
    numbers are reproducible)."""
    from rail_core.control.envelope import REPORT_SEEDS, evaluate_envelope
    from rail_core.control.envelope_tuning import conditions_at, schedule_speeds
    ctrl = load_controller(f'ros2_ws/controllers/{name}.json')
    prov = ctrl.provenance
    assert prov['method'] == 'skyhook' and prov['tuned_for_scenario'] == scenario
    assert list(ctrl.schedule_speeds_kmh) == schedule_speeds()
    tuned = prov['tuned']
    assert not set(tuned['seeds']) & set(REPORT_SEEDS)
    point = tuned['points'][0]
    assert point['speed_kmh'] == ctrl.schedule_speeds_kmh[0]
    r = evaluate_envelope(ctrl, tuned['seeds'], conditions=conditions_at(point['speed_kmh']),
                          length_m=tuned['length_m'], kick_gains=tuned['kick_gains'])[0]
    for k, v in point['worst'].items():
        assert r['worst'][k] == pytest.approx(v, rel=1e-9, abs=0), k
    # and it beats the passive vehicle there on comfort, with the force within its limit
    assert r['worst']['wz_positions'] < 1 and r['worst']['wz_comfort_points'] < 1
    assert r['worst']['force'] < 1


def test_the_shipped_scenario1_lqg_schedule_is_the_design_of_its_recipe():
    """``best-scenario1.json`` is the target-LQG schedule of
    ``lqg-scenario1.weights.json`` (``rail design --weights RECIPE``), each design held as
    its observer form, and the LQG of a point's recorded multipliers is that point's design.
    On the machine that wrote the file they agree bit for bit; elsewhere the Riccati
    solutions and the matrix exponential round differently (relative ~1e-12 here times
    their conditioning), and a design of other multipliers differs in the leading digits:
    1e-6 of each matrix's largest entry separates the two."""
    from rail_core.control.target_lqg import lqg_of_multipliers
    ctrl = load_controller('ros2_ws/controllers/best-scenario1.json')
    prov = ctrl.provenance
    recipe = json.loads(Path('ros2_ws/controllers/lqg-scenario1.weights.json').read_text())
    assert prov['method'] == 'target-lqg' and prov['schedule_recipe'] == recipe
    assert ctrl.schedule_speeds_kmh == (80.0, 120.0, 160.0, 200.0, 250.0)
    assert all(p.observer_form is not None for p in ctrl.schedule)
    point, design = ctrl.schedule[-1], prov['schedule_designs'][-1]
    assert design['options']['input_noise_n'] == recipe['schedule']['250']['input_noise_n']
    again = lqg_of_multipliers(design['options'], design['predicted']['multipliers'])
    for k in ('Ac', 'Bc', 'Cc', 'Dc', 'Ec'):
        a, b = getattr(point, k), getattr(again, k)
        assert np.max(np.abs(a - b)) <= 1e-6 * np.max(np.abs(a)), k


@pytest.mark.parametrize('name, scenario', [('best-parallel', 'parallel'),
                                            ('best-scenario1', '1'),
                                            ('skyhook-scenario1', '1')])
def test_shipped_schedules_come_to_rest_after_a_kick_at_every_speed(name, scenario):
    """No design of a shipped schedule is left in a limit cycle by the kicks (stretches of
    ERRI high track driven past the force limit, then silence; as designed and with a
    quarter more force)."""
    ctrl = load_controller(f'ros2_ws/controllers/{name}.json')
    for v in ctrl.schedule_speeds_kmh:
        r = evaluate(ctrl, EvalSpec(speed_kmh=v, scenario=scenario, length_m=300.0))
        assert r['kick']['kick_max_force_n'] == r['force_limit_n'], v
        assert r['limit_cycle'] == 0.0, (v, r['kick'])


def test_design_and_evaluate_cli(tmp_path, capsys):
    from rail_core.cli import main
    out = tmp_path / 'sky.json'
    weights = tmp_path / 'w.json'
    weights.write_text(json.dumps({'c_sky': [3e5, 3e5, 1e5, 1e5], 'hp_hz': 0.3}))
    assert main(['design', '--method', 'skyhook', '--weights', str(weights), '--out', str(out),
                 '--json']) == 0
    assert json.loads(capsys.readouterr().out)['states'] == 14
    assert main(['evaluate', '--controller', str(out), '--length', '300', '--json']) == 0
    res = json.loads(capsys.readouterr().out)
    assert res['plant_states'] > 100 and res['max_force_n'] > 0
    for name in ('front_right', 'front_left', 'rear_right', 'rear_left', 'B1_C', 'C_C'):
        assert {'wz_ratio', 'deflection_ratio'} <= set(res['positions'][name])


def test_cli_rejects_bad_inputs(tmp_path, capsys):
    from rail_core.cli import main
    bad = tmp_path / 'bad.json'
    bad.write_text('{"format": "rail-controller", "version": 1, "rate_hz": 1000')
    assert main(['evaluate', '--controller', str(bad)]) == 2
    assert 'corrupt or truncated' in capsys.readouterr().err
    assert main(['design', '--method', 'nope', '--out', str(tmp_path / 'x.json')]) == 2
    assert 'unknown --method' in capsys.readouterr().err
    w = tmp_path / 'w.json'
    w.write_text('{"c_sky": [1, 2]}')
    assert main(['design', '--method', 'skyhook', '--weights', str(w),
                 '--out', str(tmp_path / 'x.json')]) == 2
    assert 'needs 4 finite values' in capsys.readouterr().err


def test_tune_cli_improves_or_keeps_its_start_and_writes_a_loadable_file(tmp_path, capsys):
    from rail_core.cli import main
    out = tmp_path / 'tuned.json'
    assert main(['tune', '--method', 'skyhook', '--start',
                 'ros2_ws/controllers/best-parallel.json', '--evaluations', '4',
                 '--out', str(out), '--json']) == 0
    res = json.loads(capsys.readouterr().out)
    from rail_core.control.tuning import TUNE_KICK_GAINS
    # the start is a candidate, judged as the tuner judges (its kicks' gains)
    start = evaluate(load_controller('ros2_ws/controllers/best-parallel.json'),
                     EvalSpec(kick_gains=TUNE_KICK_GAINS))
    assert res['objective'] <= objective_from_results([start]) + 1e-12
    tuned = load_controller(out)
    assert tuned.provenance['tuned']['evaluations'] == res['evaluations']


def test_a_tuner_kicks_with_more_margin_than_the_acceptance_check():
    """rail tune's runs kick the loop at TUNE_KICK_GAINS (1, 1.25, 1.5) whatever their
    specs say; an evaluation at KICK_GAINS (1, 1.25); bad gains are refused."""
    from rail_core.control.evaluation import KICK_GAINS
    from rail_core.control.tuning import TUNE_KICK_GAINS, skyhook_parameterisation, tune
    assert set(KICK_GAINS) < set(TUNE_KICK_GAINS) and max(TUNE_KICK_GAINS) > max(KICK_GAINS)
    spec = EvalSpec(**SHORT)
    assert spec.kick_gains == KICK_GAINS
    r = tune(skyhook_parameterisation(), [spec], 1)
    kick = r.results[0]['kick']
    assert sorted(kick['limit_cycle_by_gain']) == list(TUNE_KICK_GAINS)
    assert kick['kicks'] == 9 * len(TUNE_KICK_GAINS)
    for bad in [(), (0.0,), (1.0, float('nan')), ('x',), None]:
        with pytest.raises(ValueError, match='kick_gains'):
            EvalSpec(kick_gains=bad)


def test_unstable_closed_loop_is_refused_with_a_reason():
    Dc = np.zeros((4, 8))
    Dc[[0, 1, 2, 3], [2, 3, 6, 7]] = 5e7          # force = +k * deflection: negative stiffness
    with pytest.raises(ValueError, match='closed loop is unstable on the full model'):
        evaluate(static_gain_controller(Dc), EvalSpec(**SHORT, noise=None))


def test_second_order_high_pass_skyhook_response():
    g = SkyhookGains(c_sky=(2e5, 0, 0, 0), hp_hz=0.3, hp_order=2)
    f = np.array([0.05, 3.0])
    s = 2j * np.pi * f
    wh = 2 * np.pi * 0.3
    G = skyhook_statespace(g).freqresp(f)[:, :, [0, 1, 4, 5]].sum(axis=(1, 2))
    # total vertical force per unit (equal) acceleration at the four sensors
    assert np.allclose(G, -2e5 * s / (s + wh) ** 2, rtol=1e-9)
    with pytest.raises(ValueError, match='hp_order must be 1 or 2'):
        SkyhookGains(hp_order=3)
