"""The compiled hot-path kernels against their numpy twins (rail_core.compiled)."""
import struct

import numpy as np
import pytest

from rail_core import compiled

pytestmark = pytest.mark.skipif(not compiled.numba_enabled(),
                                reason='numba not importable or RAIL_NUMBA=0')


def _pair(name):
    return compiled.get(name), compiled.REFERENCE[name]


@pytest.mark.parametrize('nx', [0, 1, 14])
def test_lti_limits_matches_numpy_with_and_without_active_limits(nx):
    fast, ref = _pair('lti_limits')
    rng = np.random.default_rng(nx)
    M = rng.standard_normal((4 + nx, nx + 8)) * (0.5 / np.sqrt(nx + 8))   # stable A_c
    E = rng.standard_normal((nx, 4)) * 0.3                                  # anti-windup
    sat_seen = {0: 0, 1: 0}
    z1, z2 = np.zeros(nx + 8), np.zeros(nx + 8)
    u_prev = np.zeros(4)
    for k in range(200):
        y = rng.standard_normal(8) * (20.0 if k % 7 == 0 else 0.5)
        u1, u2 = np.empty(4), np.empty(4)
        zy = np.r_[z1[:nx], y]
        s1 = fast(M, E, z1, y, nx, u_prev, 1.5, 3.0, u1)
        s2 = ref(M, E, z2, y, nx, u_prev, 1.5, 3.0, u2)
        assert s1 == s2
        sat_seen[s1] += 1
        np.testing.assert_allclose(u1, u2, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(z1, z2, rtol=1e-12, atol=1e-12)
        # the definition: x+ = [Ac Bc] z + E (u - u_raw), the cut zero where no limit acts
        cut = u1 - M[:4] @ zy
        assert (np.abs(cut).max() > 1e-12 * (1.0 + np.abs(u1).max())) == bool(s1)
        np.testing.assert_allclose(z1[:nx], M[4:] @ zy + E @ cut, rtol=1e-12, atol=1e-12)
        assert np.all(np.abs(u1 - u_prev) <= 1.5 + 1e-12) and np.all(np.abs(u1) <= 3.0)
        u_prev = u1
    assert sat_seen[0] > 10 and sat_seen[1] > 10        # both branches exercised


@pytest.mark.parametrize('name', ['compiled', 'numpy'])
def test_checked_lti_limits_is_lti_limits_on_finite_input_and_writes_nothing_otherwise(name):
    k = compiled.get('checked_lti_limits', compiled=name == 'compiled')
    plain = compiled.REFERENCE['lti_limits']
    rng = np.random.default_rng(3)
    nx = 6
    M = rng.standard_normal((4 + nx, nx + 8)) * 0.15
    E = rng.standard_normal((nx, 4)) * 0.3
    z1, z2 = np.zeros(nx + 8), np.zeros(nx + 8)
    u_prev = np.zeros(4)
    for step in range(60):
        y = rng.standard_normal(8) * (20.0 if step % 5 == 0 else 0.5)
        if step % 9 == 4:
            y[step % 8] = (np.nan, np.inf, -np.inf)[step % 3]
        y.flags.writeable = step % 2 == 0           # message views are read-only
        u1, u2, y_keep = np.full(4, 7.0), np.empty(4), np.full(8, 7.0)
        z_before = z1.copy()
        s1 = k(M, E, z1, y, nx, u_prev, 1.5, 3.0, u1, y_keep)
        if not np.isfinite(y).all():
            assert s1 == -1
            np.testing.assert_array_equal(z1, z_before)     # nothing written
            assert np.all(u1 == 7.0) and np.all(y_keep == 7.0)
            continue
        s2 = plain(M, E, z2, y, nx, u_prev, 1.5, 3.0, u2)
        assert s1 == s2 and np.array_equal(y_keep, y)
        np.testing.assert_allclose(u1, u2, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(z1, z2, rtol=1e-12, atol=1e-12)
        u_prev = u1


def _frame(stamp_ns, y, at=44, size=None):
    """A message as frame_lti_limits reads it: a 4-byte header, the stamp (int32 sec,
    uint32 nanosec, little-endian), filler bytes, the float64 values at byte ``at``
    (4 mod 8, as in CDR) and a tail."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    head = bytes([0, 1, 0, 0]) + struct.pack('<iI', sec, nsec)
    body = bytes(range(100, 100 + at - 12))
    return head + body + np.asarray(y, '<f8').tobytes() + b'tail\x00\x07'


@pytest.mark.parametrize('name', ['compiled', 'numpy'])
def test_frame_lti_limits_reads_the_bytes_like_checked_lti_limits_and_refuses_other_frames(
        name):
    k = compiled.get('frame_lti_limits', compiled=name == 'compiled')
    plain = compiled.REFERENCE['checked_lti_limits']
    rng = np.random.default_rng(11)
    nx, at = 5, 44
    M = rng.standard_normal((4 + nx, nx + 8)) * 0.15
    E = rng.standard_normal((nx, 4)) * 0.3
    tmpl = np.frombuffer(_frame(0, np.zeros(8)), np.uint8).copy()
    z1, z2 = np.zeros(nx + 8), np.zeros(nx + 8)
    u_prev = np.zeros(4)
    dt = 1_000_000
    for step in range(40):
        stamp = -2_500_000_000 + step * 123_456_789        # through sec < 0 to > 0
        y = rng.standard_normal(8) * (20.0 if step % 5 == 0 else 0.5)
        if step % 7 == 3:
            y[step % 8] = (np.nan, np.inf, -np.inf)[step % 3]
        data = _frame(stamp, y)
        u1, u2, y1, y2 = np.full(4, 7.0), np.empty(4), np.full(8, 7.0), np.empty(8)
        z_before = z1.copy()
        # not the expected stamp, or a byte changed outside the stamp and the values, or
        # another length: -2 and nothing written
        bad = [(data, stamp + 1), (data, stamp - dt), (data[:-1], stamp),
               (data + b'\x00', stamp)]
        for i in [*range(4), *range(12, at), *range(at + 64, len(data))]:
            b = bytearray(data)
            b[i] ^= 0x5A
            bad.append((bytes(b), stamp))
        sec, nsec = divmod(stamp, 1_000_000_000)            # the same time, nanosec >= 1e9
        bad.append((data[:4] + struct.pack('<iI', sec - 1, nsec + 1_000_000_000) + data[12:],
                    stamp))
        for d, st in bad:
            assert k(d, tmpl, at, st, M, E, z1, nx, u_prev, 1.5, 3.0, u1, y1) == -2
            assert np.all(u1 == 7.0) and np.all(y1 == 7.0)
            np.testing.assert_array_equal(z1, z_before)
        s1 = k(data, tmpl, at, stamp, M, E, z1, nx, u_prev, 1.5, 3.0, u1, y1)
        s2 = plain(M, E, z2, y, nx, u_prev, 1.5, 3.0, u2, y2)
        assert s1 == s2
        if s1 == -1:                                         # not finite: no update
            np.testing.assert_array_equal(z1, z_before)
            assert np.all(u1 == 7.0)
            continue
        np.testing.assert_array_equal(y1, y)                  # bit for bit
        np.testing.assert_allclose(u1, u2, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(z1, z2, rtol=1e-12, atol=1e-12)
        u_prev = u1
    assert stamp > 0


def test_all_finite_finds_nan_and_inf_anywhere():
    fast, ref = _pair('all_finite')
    v = np.ones(8)
    assert fast(v) and ref(v)
    for i in range(8):
        for bad in (np.nan, np.inf, -np.inf):
            w = v.copy()
            w[i] = bad
            assert not fast(w) and not ref(w)
    assert fast(np.zeros(0))


def test_plant_step_matches_numpy_and_reports_each_limit():
    fast, ref = _pair('plant_step')
    rng = np.random.default_rng(3)
    nx, nu, nw = 12, 4, 5
    ABN = rng.standard_normal((nx, nx + nu + nw)) * 0.3
    w = rng.standard_normal(nw)
    # applied forces F = x[-nu:] = 0; force limit 2, rate band 0.5 around F
    for u0, flags, u_lim in (([0.1, -0.2, 0.3, 0.0], 0, [0.1, -0.2, 0.3, 0.0]),
                             ([1.0, 0.0, 0.0, 0.0], 2, [0.5, 0.0, 0.0, 0.0]),
                             ([10.0, 0.0, -9.0, 0.0], 3, [0.5, 0.0, -0.5, 0.0])):
        x1 = np.r_[rng.standard_normal(nx - nu), np.zeros(nu)]
        x2 = x1.copy()
        z1, z2 = np.zeros(nx + nu + nw), np.zeros(nx + nu + nw)
        u1, u2 = np.array(u0), np.array(u0)
        x_expect = ABN @ np.r_[x1, u_lim, w]
        assert fast(ABN, z1, x1, u1, w, nu, 2.0, 0.5) == flags
        assert ref(ABN, z2, x2, u2, w, nu, 2.0, 0.5) == flags
        np.testing.assert_array_equal(u1, u_lim)
        np.testing.assert_array_equal(u2, u_lim)
        np.testing.assert_allclose(x1, x_expect, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(x2, x_expect, rtol=1e-12, atol=1e-13)


def test_matvec2_matches_numpy():
    fast, ref = _pair('matvec2')
    rng = np.random.default_rng(4)
    A, B = rng.standard_normal((18, 100)), rng.standard_normal((18, 37))
    x, w = rng.standard_normal(100), rng.standard_normal(37)
    o1, o2 = np.empty(18), np.empty(18)
    fast(A, x, B, w, o1)
    ref(A, x, B, w, o2)
    np.testing.assert_allclose(o1, o2, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(o1, A @ x + B @ w, rtol=1e-12, atol=1e-12)


def test_unknown_kernel_is_a_clear_error():
    with pytest.raises(KeyError, match='plant_step'):
        compiled.get('no_such_kernel')


def test_rail_numba_0_selects_the_numpy_twins(monkeypatch):
    monkeypatch.setenv('RAIL_NUMBA', '0')
    assert not compiled.numba_enabled()
    assert compiled.get('lti_limits') is compiled.REFERENCE['lti_limits']
    assert compiled.status() == 'numpy (RAIL_NUMBA=0)'
    monkeypatch.delenv('RAIL_NUMBA')
    assert compiled.get('lti_limits') is not compiled.REFERENCE['lti_limits']
    assert compiled.get('lti_limits', compiled=False) is compiled.REFERENCE['lti_limits']
    assert compiled.status().startswith('compiled (numba ')


def _limited_case(seed=3, T=400):
    """A stable discrete plant in real modal form (its banded matrix and the same matrix
    dense) and a controller: the command hits both limits at 60 % of its unlimited peaks."""
    rng = np.random.default_rng(seed)
    nx, nc, nu, nm, nw = 12, 5, 4, 8, 3
    d, e, f = np.zeros(nx), np.zeros(nx), np.zeros(nx)
    for i in range(0, nx, 2):                       # pairs 0.95 exp(+-i theta), one real
        if i == nx - 2:
            d[i], d[i + 1] = 0.9, -0.5
            continue
        r, th = rng.uniform(0.8, 0.97), rng.uniform(0.05, 1.0)
        d[i] = d[i + 1] = r * np.cos(th)
        e[i], f[i + 1] = r * np.sin(th), -r * np.sin(th)
    Ad = np.diag(d) + np.diag(e[:-1], 1) + np.diag(f[1:], -1)
    Bd, Cm = rng.standard_normal((nx, nu)) * 0.1, rng.standard_normal((nm, nx))
    Ac = rng.standard_normal((nc, nc))
    Ac *= 0.9 / max(abs(np.linalg.eigvals(Ac)))
    Bc, Cc, Dc = (rng.standard_normal((nc, nm)) * 0.1, rng.standard_normal((nu, nc)),
                  rng.standard_normal((nu, nm)))
    for _ in range(60):                 # controller gains small enough for a stable loop
        cl = np.block([[Ad + Bd @ Dc @ Cm, Bd @ Cc], [Bc @ Cm, Ac]])
        if max(abs(np.linalg.eigvals(cl))) < 0.98:
            break
        Cc *= 0.7
        Dc *= 0.7
    Ec = rng.standard_normal((nc, nu)) * 0.1           # an anti-windup, nonzero
    W = rng.standard_normal((T, nw))
    NW, MmW = W @ rng.standard_normal((nx, nw)).T, W @ rng.standard_normal((nm, nw)).T
    return dict(Ad=Ad, bands=(d, e, f), rest=(Bd, Cm, Ac, Bc, Cc, Dc, Ec), NW=NW, MmW=MmW)


def _run_limited(fn, case, flim, du, banded=False):
    A = np.zeros((0, 0)) if banded else case['Ad']
    Bd, Cm, Ac = case['rest'][:3]
    x, xc, up = np.zeros(Bd.shape[0]), np.zeros(Ac.shape[0]), np.zeros(Bd.shape[1])
    n = len(case['NW'])
    X, U = np.empty((n, Bd.shape[0])), np.empty((n, Bd.shape[1]))
    n_sat = fn(A, *case['bands'], *case['rest'], case['NW'], case['MmW'], x, xc, up, flim,
               du, X, U)
    return n_sat, X, U, x, xc


@pytest.mark.parametrize('banded', [False, True])
def test_limited_loop_matches_numpy_and_hits_both_limits(banded):
    fast, ref = _pair('limited_loop')
    case = _limited_case()
    _, _, U0, _, _ = _run_limited(ref, case, np.inf, np.inf)        # no limit active
    flim, du = 0.6 * np.abs(U0).max(), 0.6 * np.abs(np.diff(U0, axis=0)).max()
    dense = _run_limited(ref, case, flim, du)
    out = {name: _run_limited(fn, case, flim, du, banded) for name, fn in
           (('fast', fast), ('ref', ref))}
    for name in out:                    # compiled and numpy, banded or dense: the same run
        assert out[name][0] == dense[0] and 0 < dense[0] < len(U0)
        for a, b in zip(out[name][1:], dense[1:]):
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10 * np.abs(b).max())
    U = dense[2]
    assert np.abs(U).max() == pytest.approx(flim)                # the force limit is reached
    assert np.abs(np.diff(U, axis=0)).max() == pytest.approx(du)  # and the rate limit
