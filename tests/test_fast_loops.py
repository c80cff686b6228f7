"""The fast paths of the offline simulators give the textbook loop's numbers.

``simulate``: the compiled modal scan and the numpy block scan, the disturbance matrix
factored to its rank, feed-through columns that are zero skipped. ``simulate_limited``:
the disturbance factored, the modal form taken from its cache. Each compares with the
plain sample-by-sample loop to a tolerance set by rounding (1e-9 of the peak: the
recursions are stable, their condition numbers are below 1e3)."""

import numpy as np
import pytest

from rail_core import compiled
from rail_core.sim import limited, simulation
from rail_core.sim.simulation import discretize, simulate, step_loop_reference
from rail_core.statespace import NamedStateSpace

needs_numba = pytest.mark.skipif(not compiled.numba_enabled(), reason='numba not in use')


def _rank_deficient_model(seed=0, n=24, nu=3, nw=9, p=7):
    """A stable continuous model whose disturbance matrix has rank 3 of 9 columns, two of
    them zero (as the vehicle's acceleration inputs), and feed-through only from w[:, 4]."""
    rng = np.random.default_rng(seed)
    nd = n // 2
    wn = 2 * np.pi * rng.uniform(0.5, 30.0, nd)
    zeta = rng.uniform(0.05, 0.3, nd)
    A = np.block([[np.zeros((nd, nd)), np.eye(nd)], [-np.diag(wn ** 2), -np.diag(2 * zeta * wn)]])
    T = np.eye(n) + 0.2 * rng.standard_normal((n, n)) / np.sqrt(n)
    A = T @ A @ np.linalg.inv(T)
    B = rng.standard_normal((n, nu))
    N = rng.standard_normal((n, 3)) @ rng.standard_normal((3, nw)) * 10.0
    N[:, [2, 6]] = 0.0
    C = rng.standard_normal((p, n))
    D = np.zeros((p, nu))
    M = np.zeros((p, nw))
    M[:, 4] = rng.standard_normal(p)
    return NamedStateSpace.build(A, B, N, C, D, M)


def _rel(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.mark.parametrize('scan', ['numpy', pytest.param('compiled', marks=needs_numba)])
def test_simulate_with_a_factored_disturbance_matrix_is_the_loop(monkeypatch, scan):
    d = discretize(_rank_deficient_model(), 1e-3)
    if scan == 'compiled':
        monkeypatch.setattr(simulation, '_SCAN_MIN_WORK', 0)     # even before numba loads
    else:
        monkeypatch.setenv('RAIL_NUMBA', '0')
    rng = np.random.default_rng(1)
    T = 3000
    w, u = rng.standard_normal((T, d.n_disturbances)), rng.standard_normal((T, d.n_inputs))
    x0 = rng.standard_normal(d.n_states)
    simulation._PLAN_CACHE.clear()
    r = simulate(d, w, u, x0, chunk_samples=700, method='modal')
    plan = next(iter(simulation._PLAN_CACHE.values()))
    inputs = plan.parts[0].inputs
    assert inputs.P is not None and inputs.P.shape == (7, 3)       # rank 3 of 7 columns
    assert list(plan.jM) == [4] and plan.jD.size == 0
    work = {'scan': simulation._scan_kernel(T, d.n_states)}
    assert (work['scan'] is None) == (scan == 'numpy')
    ref = step_loop_reference(d, w, u, x0)
    assert _rel(r.y, ref.y) <= 1e-9
    assert _rel(r.x_final, ref.x_final) <= 1e-9


@needs_numba
def test_modal_scan_kernel_is_its_numpy_twin():
    """Both run real modes (one column) and complex pairs (their re columns, then their im
    columns) and equal the complex recursion z <- lam z + g."""
    fast, ref = compiled.get('modal_scan'), compiled.REFERENCE['modal_scan']
    rng = np.random.default_rng(2)
    nr, nc, T = 3, 6, 50
    lr = rng.uniform(-0.9, 0.99, nr)
    lc = 0.99 * np.exp(1j * rng.uniform(0, np.pi, nc))
    G = rng.standard_normal((T, nr + 2 * nc))
    z = rng.standard_normal(nr + 2 * nc)
    out = []
    for fn in (fast, ref):
        Gk, zk = G.copy(), z.copy()
        fn(lr, lc.real.copy(), lc.imag.copy(), Gk, zk)
        out.append((Gk, zk))
    np.testing.assert_allclose(out[0][0], out[1][0], rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(out[0][1], out[1][1], rtol=1e-13, atol=1e-13)
    a, b = slice(nr, nr + nc), slice(nr + nc, nr + 2 * nc)
    zr, zc = z[:nr].copy(), z[a] + 1j * z[b]
    for t in range(T):
        zr = lr * zr + G[t, :nr]
        zc = lc * zc + (G[t, a] + 1j * G[t, b])
    for got in (out[0][1], out[1][1]):
        np.testing.assert_allclose(got[:nr], zr, rtol=1e-13)
        np.testing.assert_allclose(got[a] + 1j * got[b], zc, rtol=1e-13)


def test_the_factored_disturbance_of_the_limited_loop_is_its_matrix():
    N = _rank_deficient_model().N
    P, Q = limited._factor(N)
    assert Q.shape[0] == 3
    np.testing.assert_allclose(P @ Q, N.T, rtol=0, atol=1e-13 * np.abs(N).max())


def _loop_case():
    d = discretize(_rank_deficient_model(), 1e-3)
    rng = np.random.default_rng(3)
    nu, p = d.n_inputs, d.n_outputs
    # a controller reading the first 4 outputs: small static gains plus one slow state
    Dc = 0.02 * rng.standard_normal((nu, 4))
    ctrl = NamedStateSpace.build(np.array([[0.9]]), 0.01 * rng.standard_normal((1, 4)), None,
                                 0.01 * rng.standard_normal((nu, 1)), Dc, None, dt=d.dt,
                                 input_names=list(d.output_names[:4]),
                                 output_names=list(d.input_names))
    W = rng.standard_normal((2000, d.n_disturbances))
    # an anti-windup on the controller's state (the loop below applies it where limits act)
    ctrl = ctrl.with_(meta=dict(anti_windup=0.05 * rng.standard_normal((1, nu))))
    return d, ctrl, list(d.output_names[:4]), W, list(d.output_names[:p])


def _textbook(d, ctrl, measured, W, limit, du, outs):
    im, io = d.output_index(measured), d.output_index(outs)
    x, xc, up = np.zeros(d.n_states), np.zeros(ctrl.n_states), np.zeros(d.n_inputs)
    Y, U = [], []
    for w in W:
        ym = d.C[im] @ x + d.M[im] @ w
        raw = ctrl.C @ xc + ctrl.D @ ym
        u = np.clip(np.clip(raw, up - du, up + du), -limit, limit)
        Y.append(d.C[io] @ x + d.M[io] @ w)
        U.append(u)
        xc = ctrl.A @ xc + ctrl.B @ ym + ctrl.meta['anti_windup'] @ (u - raw)
        x = d.A @ x + d.B @ u + d.N @ w
        up = u
    return np.array(Y), np.array(U)


def test_limited_loop_reuses_the_modal_form_and_is_the_textbook_loop(monkeypatch):
    d, ctrl, measured, W, outs = _loop_case()
    calls = []
    real = limited.real_modal_form
    monkeypatch.setattr(limited, 'real_modal_form', lambda A: calls.append(1) or real(A))
    limited._MODAL_CACHE.clear()
    _, U0, _ = limited.simulate_limited(d, ctrl, measured, W, np.inf, np.inf, outs)
    limit, rate = 0.6 * np.abs(U0).max(), 0.6 * np.abs(np.diff(U0, axis=0)).max() / d.dt
    runs = [limited.simulate_limited(d, ctrl, measured, W, limit, rate, outs, modal=True)
            for _ in range(2)]
    assert len(calls) == 1                       # the form computed once, then cached
    Yr, Ur = _textbook(d, ctrl, measured, W, limit, rate * d.dt, outs)
    for Y, U, n_sat in runs:
        assert 0 < n_sat < len(W)
        np.testing.assert_allclose(U, Ur, rtol=0, atol=1e-9 * np.abs(Ur).max())
        np.testing.assert_allclose(Y, Yr, rtol=0, atol=1e-9 * np.abs(Yr).max())
    # the anti-windup is part of that loop: without it the run is another one
    _, U_plain, _ = limited.simulate_limited(d, ctrl.with_(meta={}), measured, W, limit,
                                             rate, outs)
    assert np.abs(U_plain - Ur).max() > 1e-6 * np.abs(Ur).max()


@pytest.mark.parametrize('kernel', ['compiled', 'numpy'])
def test_comfort_filter_of_many_channels_is_one_call_per_channel(monkeypatch, kernel):
    from rail_core import comfort
    if kernel == 'numpy':
        monkeypatch.setenv('RAIL_NUMBA', '0')
    elif not compiled.numba_enabled():
        pytest.skip('numba not in use')
    rng = np.random.default_rng(4)
    fs, n = 1000.0, 20000
    X = np.cumsum(rng.standard_normal((n, 5)), axis=0) * 1e-3        # low-frequency rich
    X -= X.mean(axis=0)
    filt = comfort.get_filter('thesis-z')
    Y = filt.apply(X, fs)
    wz = comfort.ride_indices_wz(X, fs, 'z')
    for c in range(X.shape[1]):
        y = filt.apply(X[:, c], fs)
        np.testing.assert_allclose(Y[:, c], y, rtol=0, atol=1e-12 * np.abs(y).max())
        assert wz[c] == pytest.approx(comfort.ride_index_wz(X[:, c], fs, 'z'), rel=1e-12)


@pytest.mark.parametrize('nch', [1, 2])
@pytest.mark.parametrize('n, pad, reflect', [(3000, 400, True), (3000, 1, False),
                                            (50, 130, True)])   # pad > n: reflected again
def test_comfort_filter_is_the_textbook_recursion_of_its_modes(n, pad, reflect, nch):
    """The kernel (and its twin) against padding, pre-emphasis and the modes' recursion
    written out sample by sample."""
    from rail_core import comfort
    filt = comfort.get_filter('thesis-xy')
    ex, b0, b1, wt, d = comfort._modal_coefficients(filt, 1e-3)
    rng = np.random.default_rng(5)
    x = rng.standard_normal((n, nch))
    p = np.pad(x, ((pad, pad), (0, 0)), mode='reflect' if reflect else 'edge')
    v = p.copy()
    v[1:-1] = (7.0 * p[1:-1] - 0.5 * (p[:-2] + p[2:])) / 6.0
    ref = np.empty_like(v)
    for c in range(nch):
        xi = np.zeros(ex.size, complex)
        prev = 0.0
        for t in range(len(v)):
            xi = ex * xi + b0 * v[t, c] + b1 * prev
            ref[t, c] = d * v[t, c] + wt @ xi.real
            prev = v[t, c]
    ref = ref[pad:pad + n]
    for fn in {compiled.get('weighting_filter'), compiled.REFERENCE['weighting_filter']}:
        y = np.empty_like(x)
        fn(x, pad, reflect, ex, b0, b1, wt, d, y)
        np.testing.assert_allclose(y, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
