"""Passive runs (Section 5.3.1 cases) and Appendix D tables: physics checks."""
import json

import numpy as np
import pytest
import scipy.linalg as sla

from rail_core.sim.cases import appendix_d_tables, case_spec, run_passive
from rail_core.sim.simulation import discretize, simulate
from rail_core.track.irregularities import TrackRecord
from rail_core.model.vehicle import VehicleConfig, build_assembly, build_vehicle_model


@pytest.fixture(scope='module')
def short_case1():
    return run_passive(case_spec(1, length_m=400.0, fs_hz=500.0))


def test_case1_tables_are_physical(short_case1):
    d = appendix_d_tables(short_case1)
    for name, c in d['comfort'].items():
        assert 1.0 < c['wz'] < 5.0, name          # ride index of a coach on real track
        assert 1.4 < c['crest'] < 9.0, name        # Wz valid (crest below 9)
    assert 0.002 < d['deflection_max_m']['B1_C'] < 0.06
    assert d['deflection_max_m']['B1_Side'] >= d['deflection_max_m']['B1_C'] * 0.9
    assert set(d['sums']) == {'B1_R', 'B1_L', 'B2_R', 'B2_L'}
    assert any('not modelled' in n for n in d['notes'])
    assert any('not the thesis' in n for n in d['notes'])


def test_vertical_only_symmetric_track_gives_symmetric_response(tmp_path):
    """Identical left and right rails (no lateral, no cross level): left = right."""
    n = 2400
    x = np.arange(n) * 0.25
    rng = np.random.default_rng(5)
    vert = np.convolve(rng.normal(size=n), np.ones(40) / 40, mode='same') * 3e-3
    z = np.zeros(n)
    path = tmp_path / 'sym.csv'
    TrackRecord(x, vert, z, z, z, {}).to_csv(path)
    from rail_core.sim.cases import RunSpec
    run = run_passive(RunSpec('sym', 160.0, track_file=str(path), fs_hz=500.0))
    scale = np.abs(run['acc_front_right']).max()
    assert scale > 0
    assert np.allclose(run['acc_front_right'], run['acc_front_left'], atol=1e-9 * scale)
    assert np.allclose(run['defl_rear_right'], run['defl_rear_left'], atol=1e-9 * np.abs(
        run['defl_rear_right']).max())
    assert np.abs(run['acc_y_C_C']).max() < 1e-9 * scale
    assert np.abs(run['roll_b1']).max() < 1e-9


def test_simulation_energy_balance_free_decay():
    """Discrete free response: E(0) - E(T) equals the integrated dissipation."""
    cfg = VehicleConfig()
    model = build_vehicle_model(cfg)
    asm, _ = build_assembly(cfg)
    s2 = asm.assemble()
    n, ns = s2.M.shape[0], len(s2.ks)
    S = np.hstack([s2.Gs, np.zeros((ns, n)), -np.eye(ns)])
    P = np.zeros((model.n_states,) * 2)
    P[:n, :n] = s2.K
    P[n:2 * n, n:2 * n] = s2.M
    P += S.T @ np.diag(s2.ks) @ S
    Q = model.A.T @ P + P @ model.A               # dE/dt = x'Qx / 2 (<= 0)
    dt = 1e-4
    dm = discretize(model, dt)
    x0 = np.zeros(model.n_states)
    x0[model.state_names.index('car_body.z.vel')] = 0.1
    x0[model.state_names.index('bogie1.z.pos')] = 0.005
    # states from the fast simulator: expose them through identity outputs
    from rail_core.statespace import NamedStateSpace
    ident = NamedStateSpace.build(dm.A, dm.B, dm.N, np.eye(model.n_states), None, None, dt=dt)
    X = simulate(ident, n_samples=20000, x0=x0).y
    E = 0.5 * np.einsum('ti,ij,tj->t', X, P, X)
    rate = 0.5 * np.einsum('ti,ij,tj->t', X, Q, X)
    dissipated = -np.trapezoid(rate, dx=dt)
    assert E[-1] < 0.2 * E[0]
    assert (E[0] - E[-1]) == pytest.approx(dissipated, rel=2e-3)


def test_simulate_cli_json_and_report(tmp_path, capsys):
    from rail_core.cli import main
    out = tmp_path / 'case2'
    assert main(['simulate', '--case', '2', '--length', '300', '--fs', '400', '--out', str(out),
                 '--json']) == 0
    d = json.loads(capsys.readouterr().out)
    assert d['run']['radius_m'] == 300.0
    # quasi-static cant deficiency loads the anti-roll bars in the curve: mean |F| well
    # above zero, as in Appendix D case 2
    assert d['forces_powers']['ARB_B1_R']['F_mean_n'] > 500.0
    for f in ('report.md', 'tables.csv', 'timeseries.png', 'psd.png'):
        assert (out / f).stat().st_size > 0
    assert 'D.3 Passenger comfort' in (out / 'report.md').read_text()


def test_simulate_cli_bad_track_file(tmp_path, capsys):
    from rail_core.cli import main
    bad = tmp_path / 'bad.csv'
    bad.write_text('distance_m,vertical_m\n0,0\n')
    assert main(['simulate', '--track', str(bad), '--speed', '100']) == 2
    assert 'rail: error' in capsys.readouterr().err
