"""Model-based designs: LQ (thesis Chapter 9), Kalman filter, H2, preview."""
import json
import numpy as np
import pytest
import scipy.linalg as sla

from rail_core.control import lq
from rail_core.control.design_model import design_kalman_filter
from rail_core.control import observer as ob
from rail_core.sim.simulation import closed_loop, discretize, simulate
from rail_core.statespace import NamedStateSpace

EPS = np.finfo(float).eps


def _random_stable(n, m, p, seed):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A -= (np.max(np.linalg.eigvals(A).real) + 1.0) * np.eye(n)
    return A, rng.normal(size=(n, m)), rng.normal(size=(p, n)), rng.normal(size=(p, m))


# ---------------------------------------------------------------------- LQ
def test_lqr_satisfies_continuous_riccati_with_cross_term():
    A, B, C, D = _random_stable(6, 2, 3, 0)
    Qx, Rx, Nx = lq.lqry_weights(C, D, np.diag([1.0, 2.0, 3.0]), 0.1 * np.eye(2))
    L, S, E = lq.lqr(A, B, Qx, Rx, Nx)
    res = A.T @ S + S @ A - (S @ B + Nx) @ np.linalg.solve(Rx, B.T @ S + Nx.T) + Qx
    assert np.abs(res).max() < 1e-8 * np.abs(S).max()
    assert np.all(E.real < 0)
    np.testing.assert_allclose(L, np.linalg.solve(Rx, B.T @ S + Nx.T))


def test_dlqr_satisfies_discrete_riccati_and_matches_control():
    import control
    A, B, _, _ = _random_stable(5, 2, 1, 1)
    Ad = sla.expm(A * 0.01)
    Bd = B * 0.01
    Q, R = np.eye(5), np.eye(2) * 0.5
    L, S, E = lq.dlqr(Ad, Bd, Q, R)
    res = Ad.T @ S @ Ad - S - Ad.T @ S @ Bd @ np.linalg.solve(R + Bd.T @ S @ Bd,
                                                             Bd.T @ S @ Ad) + Q
    assert np.abs(res).max() < 1e-8 * np.abs(S).max()
    assert np.all(np.abs(E) < 1)
    Lc, _, _ = control.dlqr(Ad, Bd, Q, R)
    np.testing.assert_allclose(L, Lc, rtol=1e-8, atol=1e-10)


def test_lq_rejects_singular_R_as_in_eq_9_10():
    A, B, _, _ = _random_stable(3, 2, 1, 2)
    with pytest.raises(ValueError, match='delta'):
        lq.lqr(A, B, np.eye(3), np.zeros((2, 2)))


def test_sampled_lq_weights_tend_to_rectangle_rule():
    A, B, _, _ = _random_stable(4, 2, 1, 3)
    Q, R, N = np.eye(4), np.eye(2), np.zeros((4, 2))
    dt = 1e-5
    Qd, Rd, Nd = lq.sampled_lq_weights(A, B, Q, R, N, dt)
    np.testing.assert_allclose(Qd / dt, Q, atol=1e-3)
    np.testing.assert_allclose(Rd / dt, R, atol=1e-3)


def test_thesis_lq_closed_loop_stable_on_design_model():
    dm = lq.reduced_design_model(order=20)
    w = lq.THESIS_WEIGHTS_4ACT
    L = lq.lq_thesis_gain(dm, 1e-3, w['deflection'], w['acceleration'], 1e-5)
    d = discretize(dm, 1e-3)
    assert np.max(np.abs(np.linalg.eigvals(d.A - d.B @ L))) < 1.0
    L3 = lq.lq_thesis_gain(dm, 1e-3, w['deflection'], w['acceleration'], 1e-5, (0, 1, 2))
    assert np.all(L3[3] == 0) and np.any(L3[:3] != 0)


def test_rank3_finding():
    res = lq.rank3_finding()
    ranks = {k.split(' ')[0]: v['rank'] for k, v in res.items()}
    assert ranks['default'] == 4          # our car body has torsion modes: warp is reachable
    assert ranks['no'] == 3               # flex_torsion = 0: the thesis's rank 3
    assert ranks['rigid'] == 3
    assert res['no torsion (flex_torsion=0)']['relative'][-1] < 1e-10


def test_balanced_residualization_keeps_dc_gain():
    from rail_core.model.vehicle import MEASURED_OUTPUTS
    dm = lq.reduced_design_model(order=20)
    assert dm.n_states == 20 and dm.is_stable()
    G0 = dm.select(outputs=list(MEASURED_OUTPUTS)).freqresp([0.0])[0]
    acc = [i for i, n in enumerate(MEASURED_OUTPUTS) if n.startswith('acc')]
    assert np.abs(G0[acc]).max() < 1e-12       # an acceleration has no static gain


# ---------------------------------------------------------------------- observer
def test_shaping_filter_variance_matches_erri_spectrum():
    from rail_core.track.irregularities import spectrum
    v = 200 / 3.6
    A, B, Cp, _ = ob.shaping_filter('erri-high', 'vertical_m', speed_mps=v)
    P = sla.solve_continuous_lyapunov(A, -B @ B.T)
    om = np.geomspace(1e-5, 1e3, 200001)
    ref = np.trapezoid(spectrum('erri-high', 'vertical_m').psd_omega(om), om)
    assert (Cp @ P @ Cp.T)[0, 0] == pytest.approx(ref, rel=2e-3)
    with pytest.raises(ValueError, match='speed_mps'):
        ob.shaping_filter(speed_mps=float('nan'))
    with pytest.raises(ValueError, match='ERRI'):
        ob.shaping_filter('fra-4', speed_mps=v)


def test_preview_track_model_delays_front_input():
    d = ob.track_disturbance_model(50.0, delays_s=[0, 0.05, 0.3, 0.35], preview=True,
                                   pade_section_s=0.01)
    assert d.is_stable()
    f = np.array([0.5, 2.0])
    G = d.freqresp(f, inputs='w')
    i1, i3 = d.output_index(['ws1_vert_pos', 'ws3_vert_pos'])
    ratio = G[:, i3, 0] / G[:, i1, 0]
    np.testing.assert_allclose(np.abs(ratio), 1.0, atol=1e-9)          # all-pass
    w, tau, h = 2 * np.pi * f, 0.3, 0.01
    bound = 1.5 * w ** 3 * tau * h ** 2 / 12          # Pade chain phase error ~ w^3 tau h^2/12
    err = np.angle(ratio * np.exp(1j * w * tau))
    assert np.all(np.abs(err) < bound) and np.abs(err[0]) < 1e-4
    with pytest.raises(ValueError, match='delays_s'):
        ob.track_disturbance_model(50.0, preview=True)


def _toy_discrete(seed=4):
    A, B, C, _ = _random_stable(4, 1, 2, seed)
    G = np.random.default_rng(seed).normal(size=(4, 2))
    m = NamedStateSpace.build(A, B, G, C, output_names=['y1', 'y2'])
    d = discretize(m, 0.01)
    return d.with_(meta=dict(process_noise_Qd=ob.van_loan_noise(A, G, np.eye(2), 0.01)))


def test_kalman_gain_matches_control_dlqe():
    import control
    d = _toy_discrete()
    Qd = d.meta['process_noise_Qd']
    kf = ob.kalman_filter(d, ['y1', 'y2'], measurement_noise=[0.1, 0.2])
    Lp, P, _ = control.dlqe(d.A, np.eye(4), d.C, Qd, np.diag([0.01, 0.04]))
    np.testing.assert_allclose(kf.K_p, Lp, rtol=1e-7, atol=1e-10)     # predictor gain
    np.testing.assert_allclose(kf.P, P, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(kf.K_p, d.A @ kf.K_f)
    with pytest.raises(ValueError, match='discrete'):
        ob.kalman_filter(NamedStateSpace.build(-np.eye(1), C=np.eye(1)), ['y1'])


def test_observer_error_covariance_matches_prediction():
    """Design model driven by its own noise: the estimation error covariance is P_filtered."""
    ds = lq.design_set({'order': 12}, 200.0)
    d = ds.daug
    kf = design_kalman_filter(ds, {})
    n, T = d.n_states, 40000
    rng = np.random.default_rng(11)
    w_, V = np.linalg.eigh(kf.Q)
    Qh = V * np.sqrt(np.clip(w_, 0, None))
    Rh = np.linalg.cholesky(kf.R)
    x = np.zeros(n)
    xp = np.zeros(n)
    err = np.empty((T, n))
    K, A, C = kf.K_f, kf.A, kf.C
    for k in range(T):
        y = C @ x + Rh @ rng.normal(size=C.shape[0])
        xf = xp + K @ (y - C @ xp)
        err[k] = x - xf
        x = A @ x + Qh @ rng.normal(size=n)
        xp = A @ xf
    err = err[2000:]
    cov = err.T @ err / len(err)
    # compare in the measured-output space (well scaled) and on the whole trace
    Cm = kf.C
    pred = Cm @ kf.P_filtered @ Cm.T
    got = Cm @ cov @ Cm.T
    np.testing.assert_allclose(np.diag(got), np.diag(pred), rtol=0.12)
    assert np.trace(cov) == pytest.approx(np.trace(kf.P_filtered), rel=0.12)


def test_observer_compensator_equals_separation_poles():
    d = _toy_discrete(5)
    kf = ob.kalman_filter(d, ['y1', 'y2'], measurement_noise=[0.1, 0.1])
    L, _, _ = lq.dlqr(d.A, d.B, np.eye(4), np.eye(1))
    c = ob.observer_compensator(kf, L, 100.0, output_names=('u1',), input_units=('', ''))
    cl = closed_loop(d, c.as_statespace(), ['y1', 'y2'])
    got = np.sort_complex(np.linalg.eigvals(cl.A))
    want = np.sort_complex(np.concatenate([np.linalg.eigvals(d.A - d.B @ L),
                                           np.linalg.eigvals(d.A - kf.K_p @ d.C)]))
    np.testing.assert_allclose(got, want, atol=1e-8)
    with pytest.raises(ValueError, match='L must be'):
        ob.observer_compensator(kf, np.ones((2, 4)), 100.0)


def test_the_anti_windup_keeps_the_observer_error_independent_of_the_limits():
    """Plant = the filter's model, driven by its process noise: the estimation error ``x -
    x^[k|k-1]`` obeys ``e+ = A (I - K_f C) e + (process noise)``, whatever force acts, so
    long as the filter is told the force that acted.  With the observer's anti-windup the
    error of a run whose command is cut by the limits is that of the unlimited run (to
    rounding); without it the filter predicts with the force it asked for, and the error
    grows wherever a limit acts."""
    from rail_core import compiled
    d = _toy_discrete(5)
    kf = ob.kalman_filter(d, ['y1', 'y2'], measurement_noise=[0.1, 0.1])
    L, _, _ = lq.dlqr(d.A, d.B, np.eye(4), 1e-3 * np.eye(1))
    c = ob.observer_compensator(kf, L, 100.0, output_names=('u1',), input_units=('', ''))
    assert c.has_anti_windup
    T = 400
    W = np.random.default_rng(6).normal(size=(T, d.n_disturbances))
    loop = compiled.REFERENCE['limited_loop']

    def error(Ec, flim):
        x, xc, up = np.zeros(4), np.zeros(4), np.zeros(1)
        X, U = np.empty((T, 4)), np.empty((T, 1))
        n_sat = loop(d.A, np.zeros(4), np.zeros(4), np.zeros(4), d.B, d.C, c.Ac, c.Bc, c.Cc,
                     c.Dc, Ec, W @ d.N.T, W @ d.M.T, x, xc, up, flim, np.inf, X, U)
        return x - xc, n_sat, U

    e_free, n_free, U_free = error(c.Ec, np.inf)
    assert n_free == 0
    flim = 0.3 * np.abs(U_free).max()
    e_aw, n_aw, _ = error(c.Ec, flim)
    e_plain, n_plain, _ = error(np.zeros_like(c.Ec), flim)
    assert n_aw > T // 10 and n_plain > T // 10                 # the limit acts, often
    scale = np.abs(e_free).max()
    assert np.abs(e_aw - e_free).max() <= 1e3 * EPS * T * max(scale, 1.0)
    assert np.abs(e_plain - e_free).max() > 0.1 * scale


# ---------------------------------------------------------------------- registered designs
FAST = {'order': 30, 'pade_section_s': 0.04}


def _full_rho(c):
    from rail_core.control.evaluation import EvalSpec, active_plant
    p = discretize(active_plant(EvalSpec(), c), c.dt)
    cl = closed_loop(p, c.as_statespace(), [n for n in c.input_names if n in p.output_names])
    return float(np.max(np.abs(np.linalg.eigvals(cl.A))))


@pytest.mark.parametrize('name', ['lq-thesis', 'lq-thesis-3act', 'lq-kalman', 'h2'])
def test_registered_design_is_stable_on_full_model(name):
    from rail_core.control.registry import get_method
    c = get_method(name).design(dict(FAST), 250.0)
    assert c.provenance['method'] == name
    assert c.provenance['design_model_states'] == 30
    assert len(c.provenance['design_model_hash']) == 64
    assert c.input_names[:8] == lq.MEASURED_OUTPUTS and c.Dc.shape[0] == 4
    assert _full_rho(c) < 1.0


def test_preview_designs_and_bound_label():
    from rail_core.control.registry import get_method
    from rail_core.control.preview import TRACK_CHANNELS
    m = get_method('perfect-ff-bound')
    assert m.bound and 'NOT REALISABLE' in m.description
    assert not get_method('preview').bound
    c = get_method('preview').design(dict(FAST), 250.0)
    assert c.input_names == lq.MEASURED_OUTPUTS
    assert c.provenance['disturbance_model']['preview'] is True
    assert any(s.startswith('track.delay_') for s in
               ob.track_disturbance_model(50.0, delays_s=[0, .05, .3, .35], preview=True)
               .state_names)
    assert _full_rho(c) < 1.0
    b = m.design(dict(FAST), 250.0)
    assert b.provenance['bound'] is True and b.provenance['realisable'] is False
    assert b.input_names[8:] == TRACK_CHANNELS


def test_design_from_a_user_model_file(tmp_path, capsys):
    """``rail design --model FILE``: a model-based design on the user's design model; a
    file without the measured outputs is refused with the reason."""
    from rail_core.cli import main
    from rail_core.reduction import reduce_bt
    from rail_core.model.vehicle import MEASURED_OUTPUTS, build_vehicle_model
    full = build_vehicle_model()
    small, _ = reduce_bt(full.select(outputs=list(MEASURED_OUTPUTS)), 30)
    path = small.save(tmp_path / 'dm.npz')
    out = tmp_path / 'c.json'
    assert main(['design', '--method', 'lq-kalman', '--model', str(path), '--out', str(out),
                 '--json']) == 0
    info = json.loads(capsys.readouterr().out)
    assert info['states'] > 30
    bad = full.select(outputs=['acc_front_right']).save(tmp_path / 'bad.npz')
    assert main(['design', '--method', 'lq-kalman', '--model', str(bad), '--out',
                 str(tmp_path / 'x.json')]) == 2
    assert 'lacks the measured output' in capsys.readouterr().err
