"""Coupling (thesis Chapter 7: RGA, pairing, decoupling) and model validity (Chapter 6).

Invariants and closed forms of the RGA, the two pairing rules on constructed matrices,
exact decoupling at w0, the symmetry of OUR vehicle, and the self-consistency of its model.
"""
import json

import numpy as np
import pytest

from rail_core.cli import main
from rail_core.coupling import (ACC_OUTPUTS, MODAL_PATTERNS, decouple, decoupling_study,
                                format_complex, frequency_response, pairing_analysis, plant,
                                plant_response, plot_gains, relative_gains, rga, rga_at)
from rail_core.model.validity import (default_grid, derivative_consistency, low_frequency_limits,
                                validity_report)
from rail_core.model.vehicle import build_vehicle_model

RNG = np.random.default_rng(7)
LR = [1, 0, 3, 2]          # left/right mirror of (FR, FL, RR, RL)
FB = [2, 3, 0, 1]          # front/rear mirror
COARSE = default_grid(1e-3, 1e3, 3)


@pytest.fixture(scope='module')
def model():
    return build_vehicle_model()


def _crandn(*shape):
    return RNG.standard_normal(shape) + 1j * RNG.standard_normal(shape)


# ------------------------------------------------------------------------------ RGA
@pytest.mark.parametrize('G', [RNG.standard_normal((3, 3)), _crandn(4, 4), _crandn(5, 4, 4)])
def test_rga_rows_and_columns_sum_to_one(G):
    R = rga(G)
    assert R.shape == G.shape
    np.testing.assert_allclose(R.sum(axis=-1), 1.0, atol=1e-10)
    np.testing.assert_allclose(R.sum(axis=-2), 1.0, atol=1e-10)


def test_rga_of_diagonal_and_triangular_matrices_is_identity():
    D = np.diag([2.0, -3.0, 0.5 + 1j])
    np.testing.assert_allclose(rga(D), np.eye(3), atol=1e-14)
    U = np.triu(_crandn(4, 4)) + 3 * np.eye(4)
    L = np.tril(RNG.standard_normal((4, 4))) + 3 * np.eye(4)
    np.testing.assert_allclose(rga(U), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(rga(L), np.eye(4), atol=1e-12)


def test_rga_is_permutation_equivariant_and_scaling_invariant():
    G = _crandn(4, 4)
    P1 = np.eye(4)[[2, 0, 3, 1]]
    P2 = np.eye(4)[[1, 3, 0, 2]]
    np.testing.assert_allclose(rga(P1 @ G @ P2), P1 @ rga(G) @ P2, atol=1e-12)
    D1, D2 = np.diag(_crandn(4)), np.diag(RNG.uniform(0.1, 10, 4))
    np.testing.assert_allclose(rga(D1 @ G @ D2), rga(G), atol=1e-10)


@pytest.mark.parametrize('g', [np.array([[2.0, 0.5], [1.5, 1.0]]),
                               np.array([[1 + 1j, 0.3 - 2j], [0.7j, -2 + 0.5j]])])
def test_rga_2x2_closed_form(g):
    lam = 1.0 / (1.0 - g[0, 1] * g[1, 0] / (g[0, 0] * g[1, 1]))
    np.testing.assert_allclose(rga(g), [[lam, 1 - lam], [1 - lam, lam]], rtol=1e-12)


def test_rga_non_square_uses_pseudo_inverse_eq_7_2():
    G = _crandn(2, 3)
    R = rga(G)
    np.testing.assert_allclose(R, G * np.linalg.pinv(G).T, rtol=1e-12)
    # full row rank: G G^+ = I, so every row sums to 1
    np.testing.assert_allclose(R.sum(axis=1), 1.0, atol=1e-12)
    with pytest.raises(ValueError, match='square'):
        rga(G, method='inv')


def test_rga_rejects_bad_input():
    with pytest.raises(ValueError, match='non-finite'):
        rga([[1.0, np.nan], [0.0, 1.0]])
    with pytest.raises(ValueError, match='2-D'):
        rga([1.0, 2.0])
    with pytest.raises(ValueError, match='singular'):
        rga([[1.0, 2.0], [2.0, 4.0]])
    with pytest.raises(ValueError, match='method'):
        rga(np.eye(2), method='svd')
    # eq. 7.2 is defined for the singular matrix
    assert np.all(np.isfinite(rga([[1.0, 2.0], [2.0, 4.0]], method='pinv')))


def test_relative_gains_eq_7_5():
    G = np.array([[2.0, -1.0, 4.0], [1j, 0.5, 1.0], [3.0, 3.0, -6.0]])
    R = relative_gains(G)
    np.testing.assert_allclose(np.diag(R), 1.0)
    assert R[0, 2] == pytest.approx(2.0) and R[1, 0] == pytest.approx(2.0)
    assert R[2, 1] == pytest.approx(0.5)
    with pytest.raises(ValueError, match='square'):
        relative_gains(np.ones((2, 3)))


def test_format_complex_is_compact():
    assert format_complex(1.3712 - 1.0861j) == '1.37-1.09j'
    assert format_complex(2.0 + 1e-20j) == '2'


# ------------------------------------------------------------------------------ pairing
def test_pairing_picks_identity_on_a_diagonally_dominant_plant():
    G = np.eye(4) * np.array([3.0, 2.0, 4.0, 1.5]) + 0.1 * RNG.standard_normal((4, 4))
    Gc = G * np.exp(0.2j)
    pa = pairing_analysis({0.0: rga(G), 10.0: rga(Gc)}, 10.0)
    assert pa['n_pairings'] == 24
    assert pa['best']['pairing'] == [0, 1, 2, 3]
    assert pa['accepted'] and pa['accepted'][0]['pairing'] == [0, 1, 2, 3]
    assert pa['verdict'].startswith('pairing [y1<-u1')


def test_pairing_rejects_negative_dc_diagonal():
    G0 = np.array([[1.0, 2.0], [1.0, 1.0]])          # lambda = -1 on the diagonal
    Gc = np.array([[1.0, 0.2], [0.3, 1.0]])          # lambda = 1.064 at crossover
    pa = pairing_analysis({0.0: rga(G0), 5.0: rga(Gc)}, 5.0)
    assert not pa['identity']['rule2'] and pa['identity']['rule1']
    assert pa['accepted'] == []
    assert 'no pairing' in pa['verdict'] and 'negative DC' in pa['verdict']


def test_pairing_needs_dc_and_crossover_entries():
    with pytest.raises(ValueError, match='0 Hz'):
        pairing_analysis({10.0: np.eye(2)}, 10.0)
    with pytest.raises(ValueError, match='10 Hz'):
        pairing_analysis({0.0: np.eye(2)}, 10.0)
    with pytest.raises(ValueError, match='crossover_hz'):
        pairing_analysis({0.0: np.eye(2)}, -1.0)


# ------------------------------------------------------------------------------ decoupling
@pytest.mark.parametrize('method', ['inverse', 'swap', 'W1G=P', 'GW2=P'])
def test_decoupling_is_exact_at_w0(method):
    G0 = _crandn(4, 4)
    dec = decouple(G0, method)
    Gt = dec.apply(G0)
    target = np.diag(np.diag(G0)) if method.endswith('=P') else np.eye(4)
    np.testing.assert_allclose(Gt, target, atol=1e-12)
    np.testing.assert_allclose(rga(Gt), np.eye(4), atol=1e-12)


def test_diagonal_P_weights_have_the_rga_of_the_plain_inverses():
    G0, G1 = _crandn(4, 4), _crandn(4, 4)
    for a, b in (('W1G=P', 'inverse'), ('GW2=P', 'swap')):
        np.testing.assert_allclose(rga(decouple(G0, a).apply(G1)),
                                   rga(decouple(G0, b).apply(G1)), atol=1e-9)
    # input and output weighting differ in general
    assert not np.allclose(rga(decouple(G0, 'inverse').apply(G1)),
                           rga(decouple(G0, 'swap').apply(G1)), atol=1e-3)


def test_real_align_weights():
    Gr = RNG.standard_normal((4, 4)) + 4 * np.eye(4)
    # real plant: ALIGN is the exact inverse
    np.testing.assert_allclose(decouple(Gr, 'inverse', real=True).W1, np.linalg.inv(Gr),
                               rtol=1e-9, atol=1e-12)
    # plant with one common phase: a real W decouples it exactly up to that phase
    G0 = Gr * np.exp(0.7j)
    for method in ('inverse', 'swap'):
        dec = decouple(G0, method, real=True)
        assert np.all(dec.W1.imag == 0) and np.all(dec.W2.imag == 0)
        np.testing.assert_allclose(rga(dec.apply(G0)), np.eye(4), atol=1e-9)


def test_decouple_rejects_bad_input():
    with pytest.raises(ValueError, match='method'):
        decouple(np.eye(3), 'magic')
    with pytest.raises(ValueError, match='singular'):
        decouple(np.ones((3, 3)))
    with pytest.raises(ValueError, match='square'):
        decouple(np.ones((2, 3)))


# ------------------------------------------------------------------------------ vehicle
def test_vehicle_rga_has_the_left_right_mirror_structure(model):
    for pt in rga_at(model, [1.0, 5.0, 10.0], 'acc'):
        R = pt.rga
        np.testing.assert_allclose(R[np.ix_(LR, LR)], R, atol=1e-6 * np.abs(R).max())
        np.testing.assert_allclose(R[np.ix_(FB, FB)], R, atol=1e-6 * np.abs(R).max())
        np.testing.assert_allclose(R.sum(axis=1), 1.0, atol=1e-8)


def test_vehicle_acc_dc_rga_is_the_low_frequency_limit(model):
    pts = rga_at(model, outputs='acc')
    assert [p.freq_hz for p in pts] == [0.0, 1.0, 5.0, 10.0, 40.0]
    dc = pts[0]
    assert dc.ill_conditioned and 'limit' in dc.source and 'structurally' in dc.note
    assert np.linalg.norm(dc.G) < 1e-10 * np.linalg.norm(pts[1].G)
    # lim_{w->0} RGA(G_acc(jw)) really is RGA(G_disp(0))
    near = rga(plant_response(model, [1e-3], 'acc')[0])
    np.testing.assert_allclose(near, dc.rga, rtol=1e-3, atol=1e-3)


def test_vehicle_deflection_pairing_follows_the_actuators(model):
    pts = rga_at(model, outputs='defl')
    assert not any(p.ill_conditioned for p in pts)
    pa = pairing_analysis(pts, 10.0)
    assert pa['accepted'] and pa['accepted'][0]['pairing'] == [0, 1, 2, 3]
    assert pa['output_names'][0] == 'defl_front_right'
    acc = pairing_analysis(rga_at(model, outputs='acc'), 10.0)
    assert acc['accepted'] == []


def test_decoupling_study_on_the_vehicle(model):
    st = decoupling_study(model, 5.0, 'inverse', eval_hz=[4.9, 5.0])
    assert st['at'][1]['dist_from_identity'] < 1e-10
    assert st['at'][0]['dist_from_identity'] > st['at'][1]['dist_from_identity']
    # the constant modal (bounce/pitch/roll/warp) transformation diagonalises the
    # symmetric vehicle at every frequency
    G = plant_response(model, [0.5, 3.0, 12.0, 40.0], 'acc')
    H = MODAL_PATTERNS / 2
    Gm = H.T @ G @ H
    off = np.abs(Gm - np.einsum('fii->fi', Gm)[:, :, None] * np.eye(4)).max()
    assert off < 1e-8 * np.abs(Gm).max()


def test_plant_drops_only_unreachable_states(model):
    from rail_core.model.vehicle import to_appendix_b
    mb = to_appendix_b(model)
    p = plant(mb, 'defl')
    assert p.n_states == model.n_states      # the 24 track integrators are not driven by u
    np.testing.assert_allclose(p.freqresp([0.0, 2.0]), plant(model, 'defl').freqresp([0.0, 2.0]),
                               rtol=1e-9, atol=1e-18)


def test_frequency_response_and_comfort_weighting(model):
    f = np.array([1.0, 4.0, 8.0])
    H = frequency_response(model, 'acc_front_right', 'act_rear_left', f)
    np.testing.assert_allclose(H, plant_response(model, f, ACC_OUTPUTS)[:, 0, 3], rtol=1e-8)
    comfort = pytest.importorskip('rail_core.comfort')
    W = comfort.get_filter('thesis-z').response(f)
    Hw = frequency_response(model, 'acc_front_right', 'act_rear_left', f, comfort_weighted=True)
    np.testing.assert_allclose(Hw, W * H, rtol=1e-12)
    # a scalar weighting of all accelerations leaves the RGA unchanged
    a = rga_at(model, [2.0, 8.0], 'acc')
    b = rga_at(model, [2.0, 8.0], 'acc', comfort_weighted=True)
    for x, y in zip(a, b):
        np.testing.assert_allclose(x.rga, y.rga, rtol=1e-9)
        assert not np.allclose(x.G, y.G)
    with pytest.raises(ValueError, match='accelerations'):
        frequency_response(model, 'defl_front_right', 'act_front_right', f, comfort_weighted=True)
    with pytest.raises(KeyError):
        frequency_response(model, 'acc_front_right', 'nonexistent', f)


def test_rga_at_rejects_bad_arguments(model):
    with pytest.raises(ValueError, match='outputs'):
        rga_at(model, [1.0], 'force')
    with pytest.raises(ValueError, match='non-finite'):
        rga_at(model, [1.0, np.nan])
    with pytest.raises(ValueError, match='square'):
        rga_at(model, [1.0], ['acc_front_right', 'acc_front_left'])


def test_gain_plot_writes_png(model, tmp_path):
    p = plot_gains(model, 'defl_rear_right', tmp_path / 'g.png', freqs_hz=np.logspace(-1, 1.5, 40))
    assert p.stat().st_size > 10_000 and p.read_bytes()[:4] == b'\x89PNG'
    with pytest.raises(ValueError, match='relative_to'):
        plot_gains(model, 'acc_z_B1_C', tmp_path / 'h.png')


# ------------------------------------------------------------------------------ validity
def test_validity_band_includes_1_to_40_hz(model):
    rep = validity_report(model, COARSE)
    s = rep['summary']
    lo, hi = s['self_consistent_band_hz']
    assert lo <= 1.0 and hi >= 40.0
    # exact by construction: agreement far inside the tolerance in 1-40 Hz
    assert s['consistency_worst_db_1_40hz'] < 1e-3
    assert s['consistency_worst_deg_1_40hz'] < 1e-2
    # physical model: the Section 6.2 limits hold at low frequency (unlike the thesis)
    assert s['limits_all_hold'] and s['limits_valid_from_hz'] == pytest.approx(COARSE[0])
    json.dumps(__import__('rail_core.report', fromlist=['x']).to_jsonable(s))


def test_low_frequency_limits_are_physical(model):
    lim = low_frequency_limits(model, COARSE)
    f = lim['freqs_hz']
    for r in lim['limits']:
        if r['output'].startswith('defl'):
            # deflection per unit track acceleration = static deflection under gravity / g
            assert r['limit'].real < 0
            assert r['response'][0].real == pytest.approx(r['limit'].real, rel=1e-3)
        else:
            assert abs(r['response'][0]) == pytest.approx(1.0, abs=1e-3)
        # the limit stops holding at the suspension modes (0.3 ... 1 Hz), not before
        assert 0.1 <= r['within_tol_up_to_hz'] <= 1.0 or f[-1] < 0.1


def test_validity_detects_a_corrupted_output(model):
    i = model.output_index('acc_front_right')[0]
    C = model.C.copy()
    C[i] *= 1.5                               # +3.5 dB: no longer s^2 * disp
    bad = model.with_(C=C)
    cons = derivative_consistency(bad, COARSE)
    assert cons['band_hz'] is None
    assert any(c['output'] == 'acc_front_right' and c['band_hz'] is None for c in cons['checks'])


def test_validity_rejects_bad_grid_and_tolerance(model):
    with pytest.raises(ValueError, match='> 0'):
        validity_report(model, [0.0, 1.0, 2.0])
    with pytest.raises(ValueError, match='increasing'):
        validity_report(model, [2.0, 1.0])
    with pytest.raises(ValueError, match='tolerance'):
        validity_report(model, COARSE, tol={'db': -1})
    with pytest.raises(ValueError, match='unknown tolerance'):
        validity_report(model, COARSE, tol={'dB': 1})


# ------------------------------------------------------------------------------ CLI
def test_cli_coupling_json(capsys):
    rc = main(['coupling', '--json', '--no-plots', '--freqs', '0,5,10', '--crossover', '10',
               '--decouple-at', '5', '--eval-freqs', '4.9'])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    acc, defl = out['families']['acc'], out['families']['defl']
    assert [r['freq_hz'] for r in acc['rga']] == [0.0, 5.0, 10.0]
    assert acc['rga'][0]['ill_conditioned'] is True
    assert acc['pairing'][0]['n_accepted'] == 0
    assert defl['pairing'][0]['identity']['rule1'] and defl['pairing'][0]['identity']['rule2']
    assert acc['decoupling']['at'][0]['freq_hz'] == 4.9
    R = np.array(defl['rga'][1]['rga_re']) + 1j * np.array(defl['rga'][1]['rga_im'])
    np.testing.assert_allclose(R.sum(axis=1), 1.0, atol=1e-9)


def test_cli_coupling_writes_figures_and_rejects_bad_freqs(tmp_path, capsys):
    rc = main(['coupling', '--outputs', 'defl', '--freqs', '0,10', '--crossover', '10',
               '--out-dir', str(tmp_path)])
    assert rc == 0
    text = capsys.readouterr().out
    assert 'RGA at 10 Hz' in text and 'pairing' in text
    assert sorted(p.name for p in tmp_path.iterdir()) == ['gains_defl_front_right.png',
                                                          'gains_defl_rear_right.png']
    assert main(['coupling', '--freqs', '1,x', '--no-plots']) == 2
    assert 'rail: error: --freqs' in capsys.readouterr().err


def test_cli_validity_json(tmp_path, capsys):
    rc = main(['validity', '--json', '--fmin', '1e-3', '--fmax', '1e3', '--per-decade', '3',
               '--out-dir', str(tmp_path)])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    lo, hi = out['self_consistent_band_hz']
    assert lo <= 1.0 and hi >= 40.0
    assert len(out['figures']) == 2 and all((tmp_path / p.split('/')[-1]).exists()
                                            for p in out['figures'])
    assert main(['validity', '--fmin', '10', '--fmax', '1', '--no-plots']) == 2
