"""Model reduction (thesis Chapter 8): invariants of BT, FWBT and the tailored algorithm."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import scipy.io
import scipy.linalg as sla

from rail_core import reduction as R
from rail_core.reduction.weights import _tf_eval
from rail_core.statespace import NamedStateSpace


# ---------------------------------------------------------------------- helpers
def random_stable(n, m, q, p, seed):
    """Random stable real system: block-diagonal modes, random orthogonal similarity."""
    rng = np.random.default_rng(seed)
    blocks, k = [], 0
    while k < n:
        if n - k >= 2 and rng.random() < 0.7:
            w = 2 * np.pi * rng.uniform(0.5, 60)
            z = rng.uniform(0.02, 0.6)
            wd = w * math.sqrt(1 - z * z)
            blocks.append(np.array([[-z * w, wd], [-wd, -z * w]]))
            k += 2
        else:
            blocks.append(np.array([[-rng.uniform(1, 300)]]))
            k += 1
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    A = Q @ sla.block_diag(*blocks) @ Q.T
    return NamedStateSpace.build(A, rng.normal(size=(n, m)), rng.normal(size=(n, q)),
                                 rng.normal(size=(p, n)), rng.normal(size=(p, m)) * 0.1,
                                 input_names=[f'act_{i}' for i in range(m)],
                                 disturbance_names=[f'ws1_d{i}' for i in range(q)],
                                 output_names=[f'out_{i}' for i in range(p)])


def hinf_grid(G, Gr, inputs='u', n=3000):
    """max singular value of G - Gr on a dense log grid plus 0 Hz."""
    poles = np.abs(G.poles())
    f = np.concatenate([[0.0], np.logspace(-3, np.log10(10 * poles.max() / (2 * np.pi)), n)])
    E = G.freqresp(f, inputs=inputs) - Gr.freqresp(f, inputs=inputs)
    return float(np.linalg.svd(E, compute_uv=False)[:, 0].max())


def hinf_err(G, Gr, inputs='u'):
    grid = hinf_grid(G, Gr, inputs)
    try:
        import control
        peak = float(control.linfnorm(G.to_control(inputs) - Gr.to_control(inputs))[0])
        return max(grid, peak), True
    except Exception:  # noqa: BLE001 (linfnorm needs slycot ab13dd)
        return grid, False


# ---------------------------------------------------------------------- BT
@pytest.mark.parametrize('seed', [0, 1, 2])
@pytest.mark.parametrize('r', [2, 5, 9])
def test_bt_error_bound_holds(seed, r):
    G = random_stable(16, 3, 2, 4, seed)
    Gr, rep = R.reduce_bt(G, r)
    hsv = np.array(rep.hsv)
    err, exact = hinf_err(G, Gr)
    lower, upper = hsv[r], 2 * hsv[r:].sum()
    assert rep.error_bound['lower'] == pytest.approx(lower)
    assert rep.error_bound['upper'] == pytest.approx(upper)
    assert err <= upper * (1 + 1e-8)
    assert err >= lower * (1 - (1e-8 if exact else 1e-2))
    assert Gr.n_states == r and Gr.is_stable() and rep.stable
    assert np.all(np.diff(hsv) <= 1e-12)


def test_bt_matches_slycot_ab09ad():
    slycot = pytest.importorskip('slycot')
    G = random_stable(14, 2, 1, 3, 7)
    r = 6
    Gr, rep = R.reduce_bt(G, r)
    nr, Ar, Br, Cr, hsv = slycot.ab09ad('C', 'B', 'N', 14, 2, 3, G.A, G.B, G.C, nr=r)
    assert nr == r
    np.testing.assert_allclose(rep.hsv, hsv, rtol=1e-8, atol=1e-12 * hsv[0])
    ref = NamedStateSpace.build(Ar, Br, None, Cr, G.D)
    f = np.logspace(-2, 3, 300)
    np.testing.assert_allclose(Gr.freqresp(f), ref.freqresp(f), rtol=1e-7, atol=1e-9)


def test_bt_names_and_disturbance_projection():
    G = random_stable(12, 2, 3, 4, 3)
    Gr, rep = R.reduce_bt(G, 5)
    assert Gr.input_names == G.input_names
    assert Gr.disturbance_names == G.disturbance_names
    assert Gr.output_names == G.output_names
    assert Gr.state_names == tuple(f'bt_{i}' for i in range(1, 6))
    assert Gr.N.shape == (5, 3) and np.array_equal(Gr.M, G.M) and np.array_equal(Gr.D, G.D)
    # full order reproduces the model from u and from w
    Gf, _ = R.reduce_bt(G, 12)
    f = np.logspace(-1, 3, 100)
    np.testing.assert_allclose(Gf.freqresp(f, inputs='w'), G.freqresp(f, inputs='w'),
                               rtol=1e-6, atol=1e-9)
    # inputs='uw' balances the stacked [B N]: error bound for the stacked system
    Guw, rep_uw = R.reduce_bt(G, 5, inputs='uw')
    err = hinf_err(G.with_(B=np.hstack([G.B, G.N]), D=np.hstack([G.D, G.M]), N=None, M=None,
                           input_names=None, disturbance_names=None, input_units=None,
                           disturbance_units=None),
                   Guw.with_(B=np.hstack([Guw.B, Guw.N]), D=np.hstack([Guw.D, Guw.M]),
                             N=None, M=None, input_names=None, disturbance_names=None,
                             input_units=None, disturbance_units=None))[0]
    assert err <= rep_uw.error_bound['upper'] * (1 + 1e-8)


def test_bt_bad_input():
    G = random_stable(6, 1, 1, 1, 0)
    with pytest.raises(ValueError, match='exceeds'):
        R.reduce_bt(G, 7)
    with pytest.raises(ValueError, match='>= 0'):
        R.reduce_bt(G, -1)
    with pytest.raises(TypeError, match='integer'):
        R.reduce_bt(G, 2.5)
    with pytest.raises(ValueError, match='inputs'):
        R.reduce_bt(G, 2, inputs='x')
    with pytest.raises(ValueError, match='discrete'):
        R.reduce_bt(G.with_(dt=0.01), 2)
    with pytest.raises(TypeError, match='NamedStateSpace'):
        R.reduce_bt(np.eye(3), 2)


# ---------------------------------------------------------------------- slow part
def test_unstable_and_integrator_split_off_and_kept():
    G = random_stable(10, 2, 1, 3, 4)
    # add an unstable mode (+0.5) and an integrator chain (double zero: defective)
    A = sla.block_diag(G.A, [[0.5]], [[0.0, 1.0], [0.0, 0.0]])
    rng = np.random.default_rng(1)
    B = np.vstack([G.B, rng.normal(size=(3, 2))])
    N = np.vstack([G.N, rng.normal(size=(3, 1))])
    C = np.hstack([G.C, rng.normal(size=(3, 3))])
    H = G.with_(A=A, B=B, N=N, C=C, state_names=None)
    Hr, rep = R.reduce_bt(H, 7)
    assert rep.slow_modes['count'] == 3 and rep.slow_modes['kept'] == 3
    assert rep.slow_modes['unstable'] == 1
    assert Hr.n_states == 7 and sum(n.startswith('slow_') for n in Hr.state_names) == 3
    # the stable part alone satisfies the BT bound; the slow part is exact
    st, slow, lam = R.split_slow_modes(H)
    assert slow.n_states == 3 and st.is_stable()
    f = np.logspace(-1, 3, 200)
    np.testing.assert_allclose(st.freqresp(f) + slow.freqresp(f), H.freqresp(f), rtol=1e-8,
                               atol=1e-10)
    Sr, srep = R.reduce_bt(st, 4)
    np.testing.assert_allclose(Hr.freqresp(f), Sr.freqresp(f) + slow.freqresp(f),
                               rtol=1e-6, atol=1e-9)
    Hd, rep_d = R.reduce_bt(H, 4, unstable='drop')
    assert Hd.n_states == 4 and Hd.is_stable() and rep_d.slow_modes['kept'] == 0
    with pytest.raises(ValueError, match='smaller than'):
        R.reduce_bt(H, 2)


# ---------------------------------------------------------------------- FWBT
def test_fwbt_identity_weights_equals_bt():
    G = random_stable(15, 3, 2, 4, 5)
    f = np.logspace(-1, 3, 200)
    for inputs, wi in (('u', None), ('uw', None), ('u', np.eye(3))):
        Gb, rb = R.reduce_bt(G, 6, inputs=inputs)
        Gf, rf = R.reduce_fwbt(G, 6, wi, None, inputs=inputs)
        np.testing.assert_allclose(rf.hsv, rb.hsv, rtol=1e-7, atol=1e-12 * rb.hsv[0])
        for kind in ('u', 'w'):
            np.testing.assert_allclose(Gf.freqresp(f, inputs=kind), Gb.freqresp(f, inputs=kind),
                                       rtol=1e-6, atol=1e-9)
    assert Gf.state_names[0] == 'fwbt_1'


def test_fwbt_weights_change_result_and_focus_band():
    G = random_stable(20, 2, 1, 2, 6)
    # output weight: band-pass H_bp (1-40 Hz) on both outputs
    A, B, C, D = R.bandpass_weight()
    Wo = (sla.block_diag(A, A), sla.block_diag(B, B), sla.block_diag(C, C), np.zeros((2, 2)))
    Gw, rw = R.reduce_fwbt(G, 6, None, Wo)
    Gb, _ = R.reduce_bt(G, 6)
    assert Gw.n_states == 6
    f = np.logspace(0, np.log10(40), 100)
    err_w = np.abs(Gw.freqresp(f) - G.freqresp(f)).max()
    assert not np.allclose(Gw.freqresp(f), Gb.freqresp(f))
    assert np.isfinite(err_w)
    assert rw.parameters['output_weight_states'] == 4


def test_fwbt_bad_weights():
    G = random_stable(6, 2, 1, 2, 0)
    with pytest.raises(ValueError, match='input weight has'):
        R.reduce_fwbt(G, 2, np.eye(3), None, inputs='u')
    with pytest.raises(ValueError, match='output weight has'):
        R.reduce_fwbt(G, 2, None, np.eye(3))
    unstable = (np.array([[1.0]]), np.ones((1, 2)), np.ones((2, 1)), np.eye(2))
    with pytest.raises(ValueError, match='stable'):
        R.reduce_fwbt(G, 2, None, unstable)
    with pytest.raises(ValueError, match='non-finite'):
        R.reduce_fwbt(G, 2, None, np.array([[np.nan, 0], [0, 1]]))


def test_bandpass_weight_is_eq_8_15():
    A, B, C, D = R.bandpass_weight()
    w1, w2, K = math.pi, 80 * math.pi, 317.0
    for f in (0.1, 0.5, 3.0, 40.0, 200.0):
        s = 2j * math.pi * f
        h = (C @ np.linalg.solve(s * np.eye(2) - A, B) + D)[0, 0]
        ref = K * (s / w1) / ((1 + s / w1) * (1 + s / w2))
        assert h == pytest.approx(ref, rel=1e-12)


def test_thesis_weights_shapes():
    pytest.importorskip('rail_core.comfort')
    names = ['acc_front_right', 'defl_front_right', 'other']
    G = NamedStateSpace.build(-np.eye(2), np.ones((2, 2)), np.ones((2, 3)), np.ones((3, 2)),
                              output_names=names, output_units=['m/s^2', 'm', 'N'],
                              input_names=['act_a', 'act_b'],
                              disturbance_names=['ws1_a', 'ws1_b', 'ws1_c'])
    wi, wo = R.thesis_weights(G)
    np.testing.assert_array_equal(wi.D, np.vstack([np.eye(2), np.zeros((3, 2))]))
    assert wo.n_inputs == 3 and wo.n_outputs == 3 and wo.is_stable()
    f = np.array([5.0])
    h = wo.freqresp(f)[0]
    assert abs(h[2, 2]) == pytest.approx(1.0) and abs(h[0, 1]) == 0 and abs(h[1, 0]) == 0
    bp = _tf_eval(*R.bandpass_weight(), 2j * np.pi * f)[0]
    assert h[1, 1] == pytest.approx(bp)
    Gr, rep = R.reduce_fwbt(G, 1, wi, wo)
    assert rep.parameters['inputs'] == 'uw' and Gr.n_states == 1


# ---------------------------------------------------------------------- tailored
def modal_system():
    """Known modes in a random real basis: (freq Hz, zeta, b-scale, c-scale)."""
    spec = [
        (1.0, 0.10, 1.0, 1.0),     # kept
        (2.5, 0.05, 0.8, 0.9),     # kept
        (6.0, 0.20, 1.0, 1e-4),    # tiny C -> unobservable
        (9.0, 0.15, 1e-3, 1.0),    # tiny B -> uncontrollable (u), large N (kept in b)
        (15.0, 0.30, 0.6, 0.7),    # kept
        (55.0, 0.10, 1.0, 1.0),    # above 40 Hz
        (120.0, 0.05, 1.0, 1.0),   # above 40 Hz
    ]
    real_modes = [(-8.0, 1.0, 1.0), (-5000.0, 1.0, 1.0)]   # 1.27 Hz kept, 796 Hz dropped
    rng = np.random.default_rng(11)
    m, q, p = 2, 2, 3
    blocks, Bm, Nm, Cm, expect = [], [], [], [], []
    for f, z, bs, cs in spec:
        w = 2 * np.pi * f
        s, wd = -z * w, w * math.sqrt(1 - z * z)
        blocks.append(np.array([[s, -wd], [wd, s]]))
        Bm.append(bs * rng.uniform(0.5, 1.0, size=(2, m)))
        nscale = 5.0 if f == 9.0 else 0.3
        Nm.append(nscale * rng.uniform(0.5, 1.0, size=(2, q)))
        Cm.append(cs * rng.uniform(0.5, 1.0, size=(p, 2)))
    for lam, bs, cs in real_modes:
        blocks.append(np.array([[lam]]))
        Bm.append(bs * rng.uniform(0.5, 1.0, size=(1, m)) * abs(lam) / 8)
        Nm.append(0.3 * rng.uniform(0.5, 1.0, size=(1, q)))
        Cm.append(cs * rng.uniform(0.5, 1.0, size=(p, 1)))
    A = sla.block_diag(*blocks)
    B, N, C = np.vstack(Bm), np.vstack(Nm), np.hstack(Cm)
    n = A.shape[0]
    T = rng.normal(size=(n, n)) + 3 * np.eye(n)
    Ti = np.linalg.inv(T)
    G = NamedStateSpace.build(T @ A @ Ti, T @ B, T @ N, C @ Ti, 0.01 * np.ones((p, m)),
                              0.02 * np.ones((p, q)),
                              input_names=['act_front_right', 'act_rear_right'],
                              disturbance_names=['ws1_vert_pos', 'ws1_vert_vel'],
                              output_names=['acc_a', 'acc_b', 'acc_c'],
                              output_units=['m/s^2'] * 3)
    return G, spec, real_modes


def modal_sum(G, f, keep_freqs):
    """Eq. C.8: sum of the kept modal terms of the full model, plus D."""
    lam, V = np.linalg.eig(G.A)
    W = np.linalg.inv(V)
    b, c = W @ G.B, G.C @ V
    sel = [i for i, l in enumerate(lam)
           if any(abs(abs(l) / (2 * np.pi) - k) < 1e-6 * k for k in keep_freqs)]
    s = 2j * np.pi * np.asarray(f)
    out = np.zeros((len(f), G.n_outputs, G.n_inputs), complex) + G.D
    for i in sel:
        out += np.einsum('p,m,f->fpm', c[:, i], b[i], 1.0 / (s - lam[i]))
    return out


def test_tailored_drops_exactly_expected_modes_version_a():
    G, spec, _ = modal_system()
    Gr, rep = R.reduce_tailored(G, 'a', f_max_hz=40, obs_limit=0.01, ctrb_limit=0.01)
    kept_f = sorted(round(m['freq_hz'], 3) for m in rep.kept_modes)
    assert kept_f == sorted([1.0, round(8 / (2 * np.pi), 3), 2.5, 15.0])
    reasons = {round(m['freq_hz'], 2): m['reason'] for m in rep.dropped_modes}
    assert reasons[6.0] == 'unobservable'
    assert reasons[9.0] == 'uncontrollable'
    assert reasons[55.0] == reasons[120.0] == reasons[round(5000 / (2 * np.pi), 2)] == 'f_max'
    assert Gr.n_states == 7 and np.isrealobj(Gr.A)
    # block-diagonal real form with 2x2 blocks [[s, -w], [w, s]] for pairs
    for mode in rep.kept_modes:
        if mode['n_states'] == 2:
            name = mode['name']
            i = Gr.state_names.index(name + '_re')
            assert Gr.state_names[i + 1] == name + '_im'
            blk = Gr.A[i:i + 2, i:i + 2]
            assert blk[0, 0] == pytest.approx(blk[1, 1]) and blk[0, 1] == pytest.approx(-blk[1, 0])
            off = np.delete(Gr.A[i:i + 2], [i, i + 1], axis=1)
            assert np.all(off == 0)
    f = np.logspace(-1, 2, 150)
    keep = [1.0, 2.5, 15.0, 8.0 / (2 * np.pi)]
    np.testing.assert_allclose(Gr.freqresp(f), modal_sum(G, f, keep), rtol=1e-8, atol=1e-10)
    assert Gr.input_names == G.input_names and Gr.output_names == G.output_names
    assert Gr.disturbance_names == G.disturbance_names
    assert any(n.startswith('mode_2.5Hz_z0.05') for n in Gr.state_names)
    assert 'mode_1.273Hz_real' in Gr.state_names
    assert Gr.is_stable() and rep.stable


def test_tailored_version_b_adds_disturbance_driven_mode():
    G, spec, _ = modal_system()
    Ga, ra = R.reduce_tailored(G, 'a', ctrb_limit=0.01)
    Gb, rb = R.reduce_tailored(G, 'b', ctrb_limit=0.01, dist_limit=0.5, ctrb_limit_b=1e-5)
    fa = {round(m['freq_hz'], 3) for m in ra.kept_modes}
    fb = {round(m['freq_hz'], 3) for m in rb.kept_modes}
    assert fa < fb and fb - fa == {9.0}          # eq. 8.13: S1 u (S2 n S3 n S4)
    assert Gb.n_states == Ga.n_states + 2
    # S3 too strict -> the 9 Hz mode is not reasonably controllable -> same as version a
    _, rb2 = R.reduce_tailored(G, 'b', ctrb_limit=0.01, dist_limit=0.5, ctrb_limit_b=0.01)
    assert {round(m['freq_hz'], 3) for m in rb2.kept_modes} == fa


def test_tailored_order_search_keeps_pairs_and_reports_limit():
    G, _, _ = modal_system()
    for order in (1, 2, 3, 4, 5, 7):
        Gr, rep = R.reduce_tailored(G, 'a', order=order)
        assert Gr.n_states <= order
        assert sum(m['n_states'] for m in rep.kept_modes) == Gr.n_states
        # the limit found reproduces the same model
        G2, _ = R.reduce_tailored(G, 'a', ctrb_limit=rep.parameters['ctrb_limit'])
        assert G2.state_names == Gr.state_names
    Gr, rep = R.reduce_tailored(G, 'a', order=7)
    assert Gr.n_states == 7
    assert np.isfinite(rep.parameters['ctrb_limit'])


def test_tailored_dc_match_restores_static_gain():
    G, _, _ = modal_system()
    Gr, _ = R.reduce_tailored(G, 'a', ctrb_limit=0.01, dc_match=True)
    g0 = G.freqresp([0.0])[0]
    np.testing.assert_allclose(Gr.freqresp([0.0])[0], g0, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(Gr.freqresp([0.0], inputs='w')[0],
                               G.freqresp([0.0], inputs='w')[0], rtol=1e-8, atol=1e-12)
    Gt, _ = R.reduce_tailored(G, 'a', ctrb_limit=0.01)
    assert not np.allclose(Gt.freqresp([0.0])[0], g0)


def test_tailored_unstable_unobservable_mode_disappears():
    G, _, _ = modal_system()
    n = G.n_states
    A = sla.block_diag(G.A, [[0.3]])
    B = np.vstack([G.B, [[50.0, 50.0]]])      # strongly driven ...
    C = np.hstack([G.C, 1e-9 * np.ones((3, 1))])  # ... but unobservable (thesis 8.3.2)
    H = G.with_(A=A, B=B, N=np.vstack([G.N, [[0, 0]]]), C=C, state_names=None)
    Hr, rep = R.reduce_tailored(H, 'a', ctrb_limit=0.01)
    assert Hr.is_stable() and Hr.n_states == 7
    assert rep.slow_modes['count'] == 1 and rep.slow_modes['kept'] == 0
    Hk, repk = R.reduce_tailored(H, 'a', ctrb_limit=0.01, unstable='keep')
    assert Hk.n_states == 8 and 'slow_1' in Hk.state_names and not Hk.is_stable()
    assert n + 1 == H.n_states


def test_tailored_bad_input():
    G, _, _ = modal_system()
    with pytest.raises(ValueError, match='version'):
        R.reduce_tailored(G, 'c')
    with pytest.raises(ValueError, match='obs_limit'):
        R.reduce_tailored(G, obs_limit=float('nan'))
    with pytest.raises(ValueError, match='f_max_hz'):
        R.reduce_tailored(G, f_max_hz=0)
    with pytest.raises(ValueError, match='output_weights'):
        R.reduce_tailored(G, output_weights=[1, 2])
    with pytest.raises(KeyError):
        R.reduce_tailored(G, 'b', s2_disturbances=['nope'])
    with pytest.raises(ValueError, match='unstable'):
        R.reduce_tailored(G, unstable='maybe')


# ---------------------------------------------------------------------- comparison
def test_compare_reductions_table_and_plots(tmp_path):
    G = random_stable(14, 2, 2, 3, 9)
    G = G.with_(output_names=['acc_front_right', 'defl_front_right', 'acc_rear_right'],
                output_units=['m/s^2', 'm', 'm/s^2'])
    models = {'bt/6': R.reduce_bt(G, 6), 'bt/14': R.reduce_bt(G, 14),
              'tailored-a/6': R.reduce_tailored(G, 'a', order=6)}
    table = R.compare_reductions(G, models, weight_outputs=False, n_freq=50)
    rows = {(r['method'], r['order']): r for r in table.rows}
    assert rows[('bt', '14')]['err_u_worst'] < 1e-6            # full order: exact
    assert rows[('bt', '6')]['err_u_worst'] > rows[('bt', '14')]['err_u_worst']
    assert 0 <= rows[('bt', '6')]['err_u_median'] <= rows[('bt', '6')]['err_u_worst']
    assert rows[('bt', '6')]['stable'] is True
    md = table.to_markdown()
    assert '| method' in md and 'err_*' in md
    assert table.to_csv().splitlines()[0].startswith('method,order')
    json.dumps(table.to_dict())
    paths = R.plot_bode_overlays(G, models, tmp_path, n_freq=60)
    assert paths and all(p.exists() and p.stat().st_size > 1000 for p in paths)
    with pytest.raises(ValueError, match='f_band'):
        R.compare_reductions(G, models, f_band=(40, 1))


# ---------------------------------------------------------------------- files and CLI
def test_mat_without_C_uses_B_transpose(tmp_path):
    G = random_stable(8, 2, 0, 2, 2)
    path = tmp_path / 'bench.mat'
    scipy.io.savemat(path, {'A': G.A, 'B': G.B})
    M = NamedStateSpace.load(path)
    np.testing.assert_array_equal(M.C, G.B.T)
    np.testing.assert_array_equal(M.D, np.zeros((2, 2)))
    Mr, rep = R.reduce_bt(M, 3)
    assert Mr.n_states == 3 and rep.hsv


def test_cli_reduce_json(tmp_path, capsys):
    from rail_core.cli import main
    G = random_stable(10, 2, 0, 2, 3)
    path = tmp_path / 'small.mat'
    scipy.io.savemat(path, {'A': G.A, 'B': G.B})
    out = tmp_path / 'red.mat'
    assert main(['reduce', '--model', str(path), '--method', 'bt', '--order', '4',
                 '--out', str(out), '--json']) == 0
    d = json.loads(capsys.readouterr().out)
    assert d['reduced_order'] == 4 and len(d['hsv']) == 10 and out.exists()
    R4 = NamedStateSpace.load(out)
    assert R4.n_states == 4 and R4.state_names[0] == 'bt_1'
    assert main(['reduce', '--model', str(path), '--method', 'tailored-a', '--order', '4',
                 '--out', str(tmp_path / 't.npz'), '--json']) == 0
    d = json.loads(capsys.readouterr().out)
    assert d['reduced_order'] <= 4 and 'ctrb_limit' in d['parameters']
    # compare without figures, JSON
    assert main(['reduce', '--model', str(path), '--compare', '--orders', '3,5',
                 '--methods', 'bt,tailored-a', '--no-figures', '--out-dir',
                 str(tmp_path / 'cmp'), '--json']) == 0
    d = json.loads(capsys.readouterr().out)
    assert len(d['rows']) == 4
    assert (tmp_path / 'cmp' / 'reduction_comparison.md').exists()
    assert (tmp_path / 'cmp' / 'reduction_comparison.csv').exists()


def test_cli_reduce_errors(tmp_path, capsys):
    from rail_core.cli import main
    bad = tmp_path / 'bad.mat'
    bad.write_bytes(b'not a mat file')
    assert main(['reduce', '--model', str(bad), '--method', 'bt', '--order', '2',
                 '--out', str(tmp_path / 'x.mat')]) == 2
    assert 'rail: error' in capsys.readouterr().err
    G = random_stable(5, 1, 0, 1, 1)
    path = tmp_path / 'm.mat'
    scipy.io.savemat(path, {'A': G.A, 'B': G.B})
    for argv in (['--method', 'bt', '--out', str(tmp_path / 'x.mat')],        # no order
                 ['--method', 'bt', '--order', '9', '--out', str(tmp_path / 'x.mat')],
                 ['--method', 'bt', '--order', '2', '--out', str(tmp_path / 'x.txt')],
                 ['--method', 'tailored-a', '--order', '2', '--ctrb-limit', '0.1',
                  '--out', str(tmp_path / 'x.mat')],
                 ['--compare'],
                 ['--compare', '--orders', 'a,b', '--out-dir', str(tmp_path)]):
        assert main(['reduce', '--model', str(path)] + argv) == 2, argv
        assert 'rail: error' in capsys.readouterr().err


def test_tailored_defective_integrators_not_reachable_from_u_are_dropped():
    G, _, _ = modal_system()
    # track-position integrator chain (Appendix B form): driven by w only, observed
    A = sla.block_diag(G.A, [[0.0, 1.0], [0.0, 0.0]])
    B = np.vstack([G.B, np.zeros((2, 2))])
    N = np.vstack([G.N, [[0, 0], [1.0, 0]]])
    C = np.hstack([G.C, np.ones((3, 2))])
    H = G.with_(A=A, B=B, N=N, C=C, state_names=None)
    Hr, rep = R.reduce_tailored(H, 'a', ctrb_limit=0.01)
    assert Hr.n_states == 7 and Hr.is_stable()
    assert any('defective' in n for n in rep.notes)
    # reachable from u: refuse and say what to do
    H2 = H.with_(B=np.vstack([G.B, np.ones((2, 2))]))
    with pytest.raises(ValueError, match="unstable='keep'"):
        R.reduce_tailored(H2, 'a')
    Hk, _ = R.reduce_tailored(H2, 'a', ctrb_limit=0.01, unstable='keep')
    assert Hk.n_states == 9
