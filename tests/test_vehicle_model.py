"""Physics of the full linear vehicle model.

Every test checks a physical law or a published range, not plumbing.
"""
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from rail_core.model.modes import modal_analysis, static_deflection
from rail_core.model.parameters import ParameterError, load_parameters
from rail_core.statespace import NamedStateSpace
from rail_core.model.vehicle import (ACTUATOR_INPUTS, MEASURED_OUTPUTS, VehicleConfig,
                                     build_assembly, build_vehicle_model, to_appendix_b)

sys.path.insert(0, str(Path(__file__).parent))
from lti_helpers import assert_lti_close  # noqa: E402


@pytest.fixture(scope='module')
def model():
    return build_vehicle_model()


@pytest.fixture(scope='module')
def params():
    return load_parameters()


def _mirror(name: str) -> str:
    return (name.replace('right', '@').replace('left', 'right').replace('@', 'left')
            .replace('_R', '_@').replace('_L', '_R').replace('_@', '_L'))


def test_default_model_has_the_thesis_signals_and_size(model):
    assert model.n_states >= 100
    assert model.input_names == ACTUATOR_INPUTS
    assert model.output_names[:8] == MEASURED_OUTPUTS
    assert model.n_disturbances == 37 and model.disturbance_names[:3] == (
        'ws1_lat_pos', 'ws1_lat_vel', 'ws1_lat_acc')
    assert model.disturbance_names[3] == 'ws1_vert_pos'
    assert model.disturbance_names[35] == 'ws4_roll_acc'


def test_high_fidelity_model_reaches_300_states_and_is_stable():
    hi = build_vehicle_model(fidelity='high')
    assert hi.n_states >= 300
    ev = hi.poles()
    # Appendix-B integrators sit exactly at zero; nothing is unstable
    assert ev.real.max() <= 1e-9
    n_int = hi.meta['n_integrator_states']
    assert np.sum(np.abs(ev) < 1e-9) == n_int


@pytest.mark.parametrize('kw', [{}, {'scenario': 'scenario1'}, {'wheelsets': 'track'},
                                {'payload': 'full', 'passengers': 'iso5982'},
                                {'payload': 'full', 'passengers': 'rigid'}])
def test_no_unstable_or_marginal_eigenvalue(kw):
    m = build_vehicle_model(**kw)
    assert m.poles().real.max() < -0.05


def test_left_right_symmetry(model):
    """Mirroring y -> -y maps every transfer function onto its mirror image."""
    f = np.array([0.7, 1.3, 4.0, 9.0, 20.0])
    G = model.freqresp(f, inputs='u')
    out_perm = [model.output_names.index(_mirror(n)) for n in model.output_names]
    in_perm = [model.input_names.index(_mirror(n)) for n in model.input_names]
    # vertical outputs are even under the mirror, lateral ones and roll angles odd
    sign = np.array([-1.0 if ('acc_y' in n or n.startswith('roll_') or 'latdamper' in n
                              or n.startswith('vel_arb') or n.startswith('force_arb'))
                     else 1.0 for n in model.output_names])
    Gm = G[:, out_perm][:, :, in_perm] * sign[None, out_perm, None]
    scale = np.abs(G).max(axis=(0, 2), keepdims=True) + 1e-30
    assert np.allclose(G / scale, Gm / scale, atol=1e-8)


def test_in_phase_vertical_track_acceleration_low_frequency_limits():
    """Section 6.2: all vertical track accelerations in phase -> car body follows (0 dB),
    deflection per unit track acceleration tends to a constant (quasi-static inertia)."""
    m = build_vehicle_model(form='appendix-b')
    cols = [m.disturbance_names.index(f'ws{k}_vert_acc') for k in range(1, 5)]
    f = np.array([0.002, 0.004, 0.01])
    Gw = m.freqresp(f, inputs='w')[:, :, cols].sum(axis=2)
    acc = Gw[:, m.output_index('acc_front_right')[0]]
    assert np.allclose(np.abs(acc), 1.0, atol=2e-3)
    defl = Gw[:, m.output_index('defl_front_right')[0]]
    assert abs(abs(defl[0]) / abs(defl[1]) - 1.0) < 1e-3
    # constant = - body mass / stiffness, i.e. minus 1/omega^2 of the secondary stage
    p = load_parameters()
    k_static = p['secondary.air_spring_vertical_stiffness']
    expected = p['car_body.mass'] / 4 / k_static
    assert abs(defl[0].real + expected) / expected < 0.05


def test_acceleration_is_s_squared_times_displacement(model):
    """Chapter 6: the same transfer function from position, velocity and acceleration."""
    f = np.logspace(-0.5, 2, 30)
    s = 2j * np.pi * f
    # per-column track inputs are only consistent in the Appendix-B form (one signal per
    # physical disturbance); the eq. 4.3 columns treat position and velocity as independent
    mb = to_appendix_b(model)
    for src, m in (('u', model), ('w', mb)):
        G = m.freqresp(f, inputs=src)
        for pos in ('front_right', 'rear_left'):
            acc = G[:, model.output_index(f'acc_{pos}')[0]]
            disp = G[:, model.output_index(f'disp_{pos}')[0]]
            vel = G[:, model.output_index(f'velz_{pos}')[0]]
            ref = np.abs(acc).max()
            assert np.allclose(acc, s[:, None] ** 2 * disp, atol=1e-9 * ref + 1e-300)
            assert np.allclose(vel, s[:, None] * disp, atol=1e-9 * np.abs(vel).max() + 1e-300)


def test_appendix_b_form_is_eq43_model_plus_exact_integrators(model):
    """Appendix B: the eq. 4.3 model unchanged, plus per physical disturbance the states
    p' = v, v' = a (exact unit entries), the position and velocity columns of N and M
    moved into A and C."""
    mb = to_appendix_b(model)
    n0, names = model.n_states, list(model.disturbance_names)
    bases = [nm[:-4] for nm in names if nm.endswith('_pos')]
    assert mb.n_states == n0 + 2 * len(bases) == n0 + 24
    assert mb.state_names[:n0] == model.state_names
    assert mb.disturbance_names == tuple(nm for nm in names if not nm.endswith(('_pos', '_vel')))
    kept = [names.index(nm) for nm in mb.disturbance_names]
    assert np.array_equal(mb.A[:n0, :n0], model.A)
    assert np.array_equal(mb.B[:n0], model.B) and not mb.B[n0:].any()
    assert np.array_equal(mb.N[:n0], model.N[:, kept])
    assert np.array_equal(mb.C[:, :n0], model.C)
    assert np.array_equal(mb.D, model.D)
    assert np.array_equal(mb.M, model.M[:, kept])
    for base in bases:
        sp, sv = (mb.state_names.index(f'track.{base}.{q}') for q in ('pos', 'vel'))
        ip, iv = names.index(base + '_pos'), names.index(base + '_vel')
        unit_v = np.zeros(mb.n_states)
        unit_v[sv] = 1.0
        unit_a = np.zeros(mb.n_disturbances)
        unit_a[mb.disturbance_names.index(base + '_acc')] = 1.0
        assert np.array_equal(mb.A[sp], unit_v)                 # p' = v
        assert not mb.A[sv].any()                               # v' = a (from N only)
        assert not mb.N[sp].any() and np.array_equal(mb.N[sv], unit_a)
        assert np.array_equal(mb.A[:n0, sp], model.N[:, ip])
        assert np.array_equal(mb.A[:n0, sv], model.N[:, iv])
        assert np.array_equal(mb.C[:, sp], model.M[:, ip])
        assert np.array_equal(mb.C[:, sv], model.M[:, iv])


def test_appendix_b_form_equals_eq43_with_integrated_inputs(model):
    """The response to an acceleration input equals the eq. 4.3 responses to its position,
    velocity and acceleration, G_pos / s^2 + G_vel / s + G_acc, to within roundoff."""
    mb = to_appendix_b(model)
    f = np.array([0.5, 2.0, 8.0, 30.0])
    s = 2j * np.pi * f
    Ga = model.freqresp(f, inputs='w')
    Gb = mb.freqresp(f, inputs='w')
    ref = np.empty_like(Gb)
    terms = np.empty(Gb.shape)
    for j, name in enumerate(mb.disturbance_names):
        if name == 'qs_lateral_acc':
            parts = [Ga[:, :, model.disturbance_index(name)[0]]]
        else:
            base = name[:-4]
            ip, iv, ia = model.disturbance_index([base + '_pos', base + '_vel', base + '_acc'])
            parts = [Ga[:, :, ip] / s[:, None] ** 2, Ga[:, :, iv] / s[:, None], Ga[:, :, ia]]
        ref[:, :, j] = sum(parts)
        terms[:, :, j] = sum(np.abs(p) for p in parts)
    assert_lti_close(Gb, ref, (model.A, mb.A), s, terms=terms, output_names=mb.output_names)


def test_rank_of_D_three_with_rigid_car_body_four_with_torsion():
    """Section 9.3.1: D from u to the four accelerations has rank 3 for a rigid car body
    (bounce, pitch, roll only) and rank 4 once torsion (warp) is modelled."""
    accs = ['acc_front_right', 'acc_front_left', 'acc_rear_right', 'acc_rear_left']
    rigid = build_vehicle_model(flex_vertical=0, flex_torsion=0, flex_lateral=0)
    with_bending = build_vehicle_model(flex_vertical=3, flex_torsion=0, flex_lateral=2)
    with_torsion = build_vehicle_model()
    def rank(m):
        D = m.D[m.output_index(accs)]
        return np.linalg.matrix_rank(D, tol=1e-9 * np.abs(D).max())
    assert rank(rigid) == 3
    assert rank(with_bending) == 3       # symmetric / antisymmetric bending = bounce / pitch
    assert rank(with_torsion) == 4


def _modes_by_motion(m):
    asm, _ = build_assembly(VehicleConfig(**m.meta['config']))
    modes = modal_analysis(m, np.diag(asm.assemble().M))
    return [x for x in modes if x.kind == 'oscillatory']


def test_eigenfrequencies_in_published_ranges(model):
    modes = _modes_by_motion(model)
    def find(body, motion):
        hits = [x for x in modes if x.body.startswith(body) and x.motion == motion]
        assert hits, f'no {body} {motion} mode'
        return hits[0]
    bounce, pitch = find('car_body', 'bounce'), find('car_body', 'pitch')
    assert 1.0 <= bounce.freq_hz <= 1.5 and 0.05 < bounce.damping_ratio < 0.5
    assert 1.0 <= pitch.freq_hz <= 1.5 and 0.05 < pitch.damping_ratio < 0.5
    assert 5.0 <= find('bogie1', 'bounce').freq_hz <= 10.0
    assert 8.0 <= find('car_body', 'vertical bending 1').freq_hz <= 12.0
    assert 10.0 <= find('car_body', 'torsion 1').freq_hz <= 15.0


def test_static_deflection_consistent_with_stiffness(model, params):
    y, _ = static_deflection(model)
    g = params['environment.gravity']
    k_air = params['secondary.air_spring_vertical_stiffness']
    # the reservoir branch relaxes statically: only the area stiffness carries the load
    expected_sec = params['car_body.mass'] * g / 4 / k_air
    assert y['defl_b1_centre'] == pytest.approx(-expected_sec, rel=1e-6)
    assert y['defl_airspring_b2_left'] == pytest.approx(-expected_sec, rel=1e-6)
    assert abs(y['roll_b1']) < 1e-12
    from rail_core.cli.cmd_model import _primary_static
    load = (params['car_body.mass'] / 8 + params['bogie.mass'] / 4) * g
    prim = _primary_static(model)
    assert prim == pytest.approx(-load / params['primary.vertical_stiffness'], rel=1e-6)
    assert -0.06 < prim < -0.02      # 20-60 mm: typical primary static deflection


@pytest.mark.parametrize('kw', [{}, {'scenario': 'scenario1'},
                                {'payload': 'full', 'passengers': 'iso5982'}])
def test_passive_model_dissipates_energy(kw):
    """E = q'Mq'/2 + q'Kq/2 + sum ks (g q - s)^2 / 2 never grows: A'P + PA <= 0."""
    cfg = VehicleConfig(**kw)
    m = build_vehicle_model(cfg)
    asm, _ = build_assembly(cfg)
    s2 = asm.assemble()
    n, ns = s2.M.shape[0], len(s2.ks)
    # P such that E = x'Px/2 with x = [q, q', s]
    S = np.hstack([s2.Gs, np.zeros((ns, n)), -np.eye(ns)])
    P = np.zeros((2 * n + ns,) * 2)
    P[:n, :n] = s2.K
    P[n:2 * n, n:2 * n] = s2.M
    P += S.T @ np.diag(s2.ks) @ S
    assert np.linalg.eigvalsh(P).min() > -1e-6 * np.abs(P).max()
    Q = m.A.T @ P + P @ m.A          # dE/dt = x'Qx/2
    worst = np.linalg.eigvalsh((Q + Q.T) / 2).max()
    assert worst <= 1e-7 * np.abs(Q).max()
    # and it is strictly dissipative along a free response
    x = np.random.default_rng(1).normal(size=m.n_states) * 1e-3
    import scipy.linalg as sla
    E = [x @ P @ x]
    Phi = sla.expm(m.A * 0.01)
    for _ in range(200):
        x = Phi @ x
        E.append(x @ P @ x)
    assert np.all(np.diff(E) <= 1e-12 * E[0]) and E[-1] < 0.5 * E[0]


def test_scenario1_removes_anti_roll_bars_and_vertical_dampers(model):
    s1 = build_vehicle_model(scenario='scenario1')
    assert any(n.startswith('force_arb_') for n in model.output_names)
    assert not any(n.startswith('force_arb_') or n.startswith('force_vdamper') for n in s1.output_names)
    assert s1.n_states == model.n_states - 4      # the 4 damper series states go


def test_speed_sets_wheelset_delays():
    m = build_vehicle_model(speed_kmh=180.0)
    ax = m.meta['axle_x_m']
    assert m.meta['wheelset_delays_s'][3] == pytest.approx((ax[0] - ax[3]) / 50.0)


def test_full_payload_is_thesis_payload(params):
    empty = build_vehicle_model()
    full = build_vehicle_model(payload='full', passengers='iso5982')
    asm_e, _ = build_assembly(VehicleConfig())
    asm_f, _ = build_assembly(VehicleConfig(payload='full', passengers='iso5982'))
    m_e = sum(b.mass for b in asm_e.bodies.values())
    m_f = sum(b.mass for b in asm_f.bodies.values())
    assert m_f - m_e == pytest.approx(10776.0)
    # 2-DOF x (lateral, vertical) x six lumps = 24 more coordinates
    assert full.n_states - empty.n_states == 48


def test_export_roundtrip_mat_and_npz(tmp_path, model):
    for suffix in ('.mat', '.npz'):
        path = model.save(tmp_path / f'm{suffix}')
        back = NamedStateSpace.load(path)
        assert back.output_names == model.output_names
        assert back.disturbance_units == model.disturbance_units
        for k in 'ABNCDM':
            assert np.array_equal(getattr(back, k), getattr(model, k))
        assert back.meta['config'] == model.meta['config']


def test_model_info_cli_json(capsys):
    from rail_core.cli import main
    assert main(['model', 'info', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['states'] >= 100 and out['stable']
    assert any(m['body'] == 'car_body' and m['motion'] == 'bounce' for m in out['modes'])
    assert 'NOT the thesis' in out['note']


def test_model_export_cli(tmp_path, capsys):
    from rail_core.cli import main
    out = tmp_path / 'v.mat'
    assert main(['model', 'export', '--out', str(out), '--form', 'appendix-b', '--json']) == 0
    info = json.loads(capsys.readouterr().out)
    assert info['form'] == 'appendix-b' and info['disturbances'] == 13
    import scipy.io
    mat = scipy.io.loadmat(out)
    assert mat['A'].shape == (info['states'], info['states'])
    assert mat['N'].shape == (info['states'], 13)


def test_bad_configuration_and_parameter_files_give_clear_errors(tmp_path, capsys):
    with pytest.raises(ValueError, match='scenario must be one of'):
        build_vehicle_model(scenario='scenario9')
    bad = tmp_path / 'bad.toml'
    bad.write_text('[car_body]\nmass = -5.0\n')
    with pytest.raises(ParameterError, match='car_body.mass must be positive'):
        load_parameters(bad)
    bad.write_text('[car_body]\nmasss = 5.0\n')
    with pytest.raises(ParameterError, match="unknown parameter 'car_body.masss'"):
        load_parameters(bad)
    bad.write_text('this is not toml [')
    with pytest.raises(ParameterError, match='not valid TOML'):
        load_parameters(bad)
    from rail_core.cli import main
    assert main(['model', 'info', '--params', str(tmp_path / 'missing.toml')]) == 2
    assert 'no such parameter file' in capsys.readouterr().err


def test_user_parameter_file_overrides_defaults(tmp_path):
    f = tmp_path / 'heavy.toml'
    f.write_text('[car_body]\nmass = {value = 40000.0, unit = "kg", source = "test"}\n')
    p = load_parameters(f)
    assert p['car_body.mass'] == 40000.0 and p.info('car_body.mass').source == 'test'
    m = build_vehicle_model(parameter_file=str(f))
    y, _ = static_deflection(m)
    assert y['defl_b1_centre'] == pytest.approx(
        -40000.0 * 9.81 / 4 / p['secondary.air_spring_vertical_stiffness'], rel=1e-6)


def test_every_parameter_has_unit_and_source(params):
    for key, prm in params.items():
        assert prm.source, f'{key} has no source'
        assert prm.unit, f'{key} has no unit'
