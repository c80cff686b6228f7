"""Tests for rail_core.sim.simulation: exact discretisation, fast simulation, closed loop."""
import numpy as np
import pytest
import scipy.signal

from rail_core.sim.simulation import (closed_loop, discretize, simulate, simulate_iter,
                                  step_loop_reference)
from rail_core.statespace import NamedStateSpace

DT = 1e-3


def msd(m=2.0, c=3.0, k=800.0):
    """Mass-spring-damper m x'' + c x' + k x = F (u) + k w (base-spring input w)."""
    A = [[0.0, 1.0], [-k / m, -c / m]]
    B = [[0.0], [1.0 / m]]
    N = [[0.0], [k / m]]
    C = [[1.0, 0.0], [-k / m, -c / m]]          # position, acceleration
    D = [[0.0], [1.0 / m]]
    M = [[0.0], [k / m]]
    return NamedStateSpace.build(A, B, N, C, D, M, state_names=['pos', 'vel'],
                                 input_names=['force'], input_units=['N'],
                                 disturbance_names=['base'], disturbance_units=['m'],
                                 output_names=['pos_m', 'acc_mps2'],
                                 output_units=['m', 'm/s^2'], meta={'what': 'msd'})


def msd_step_analytic(t, F, m, c, k):
    """Position of the mass for a force step F at t = 0 from rest (underdamped)."""
    wn = np.sqrt(k / m)
    zeta = c / (2 * np.sqrt(k * m))
    wd = wn * np.sqrt(1 - zeta ** 2)
    s = zeta * wn
    return F / k * (1 - np.exp(-s * t) * (np.cos(wd * t) + s / wd * np.sin(wd * t)))


def msd_ramp_analytic(t, a, m, c, k):
    """Position for a force ramp F = a t from rest."""
    wn = np.sqrt(k / m)
    zeta = c / (2 * np.sqrt(k * m))
    wd = wn * np.sqrt(1 - zeta ** 2)
    s = zeta * wn
    A0 = a * c / k ** 2
    B0 = (s * A0 - a / k) / wd
    return a / k * (t - c / k) + np.exp(-s * t) * (A0 * np.cos(wd * t) + B0 * np.sin(wd * t))


def random_mechanical(nd, n_u, n_w, p, seed, jordan=False):
    """Random stable MIMO model in [q; q'] form, optionally with a free rigid-body dof."""
    rng = np.random.default_rng(seed)
    f = np.exp(rng.uniform(np.log(0.5), np.log(60.0), nd))
    zeta = rng.uniform(0.02, 0.3, nd)
    wn = 2 * np.pi * f
    if jordan:
        wn[0], zeta[0] = 0.0, 0.0          # double integrator: Jordan block at z = 1
    Phi = np.eye(nd) + 0.3 * rng.standard_normal((nd, nd)) / np.sqrt(nd)
    Pi = np.linalg.inv(Phi)
    K = Pi.T @ np.diag(wn ** 2) @ Pi
    Cd = Pi.T @ np.diag(2 * zeta * wn) @ Pi
    Mi = np.linalg.inv(Pi.T @ Pi)
    A = np.block([[np.zeros((nd, nd)), np.eye(nd)], [-Mi @ K, -Mi @ Cd]])
    B = np.vstack([np.zeros((nd, n_u)), Mi @ rng.standard_normal((nd, n_u))])
    N = np.vstack([np.zeros((nd, n_w)), Mi @ rng.standard_normal((nd, n_w))])
    C = rng.standard_normal((p, 2 * nd))
    D = rng.standard_normal((p, n_u))
    M = rng.standard_normal((p, n_w))
    return NamedStateSpace.build(A, B, N, C, D, M)


def rel_err(y, ref):
    scale = np.max(np.abs(ref), axis=0)
    return float(np.max(np.abs(y - ref) / np.where(scale > 0, scale, 1.0)))


# ---------------------------------------------------------------- discretisation
def test_zoh_step_response_equals_analytic_solution():
    m, c, k, F = 2.0, 3.0, 800.0, 5.0
    d = discretize(msd(m, c, k), DT)
    T = 3000
    r = simulate(d, u=np.full((T, 1), F), w=np.zeros((T, 1)))
    ref = msd_step_analytic(r.t, F, m, c, k)
    assert np.max(np.abs(r.output('pos_m') - ref)) <= 1e-10 * np.max(np.abs(ref))


def test_foh_ramp_response_equals_analytic_solution_and_changes_feedthrough():
    m, c, k, a = 2.0, 3.0, 800.0, 40.0
    mdl = msd(m, c, k)
    d = discretize(mdl, DT, method='foh')
    assert not np.allclose(d.D, mdl.D)           # FOH changes the direct feed-through
    assert d.meta['discretization']['method'] == 'foh'
    T = 2000
    t = np.arange(T) * DT
    r = simulate(d, u=(a * t)[:, None], w=np.zeros((T, 1)))
    ref = msd_ramp_analytic(t, a, m, c, k)
    assert np.max(np.abs(r.output('pos_m') - ref)) <= 1e-10 * np.max(np.abs(ref))
    # ZOH is not exact for a ramp: the test above can tell the two holds apart
    rz = simulate(discretize(mdl, DT), u=(a * t)[:, None], w=np.zeros((T, 1)))
    assert np.max(np.abs(rz.output('pos_m') - ref)) > 1e-4 * np.max(np.abs(ref))


def test_foh_on_w_only_keeps_D_and_matches_scipy():
    mdl = msd()
    d = discretize(mdl, DT, method='foh', u_method='zoh')
    np.testing.assert_array_equal(d.D, mdl.D)
    ss = scipy.signal.cont2discrete((mdl.A, mdl.N, mdl.C, mdl.M), DT, method='foh')
    np.testing.assert_allclose(d.A, ss[0], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(d.N, ss[1], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(d.M, ss[3], rtol=1e-12, atol=1e-14)
    dz = discretize(mdl, DT)
    np.testing.assert_allclose(d.B, dz.B, rtol=1e-13, atol=1e-16)


def test_discretize_keeps_names_units_and_meta():
    mdl = msd()
    d = discretize(mdl, DT)
    assert d.dt == DT and d.is_discrete
    assert d.output_names == mdl.output_names and d.output_units == mdl.output_units
    assert d.input_units == ('N',) and d.disturbance_names == ('base',)
    assert d.meta['what'] == 'msd'
    assert d.meta['discretization'] == {'method': 'zoh', 'u_method': 'zoh', 'dt': DT}


@pytest.mark.parametrize('kwargs, match', [
    ({'dt': -1.0}, 'dt'), ({'dt': float('nan')}, 'dt'), ({'dt': 'x'}, 'dt'),
    ({'dt': DT, 'method': 'tustin'}, 'method'), ({'dt': DT, 'u_method': 'bad'}, 'u_method'),
])
def test_discretize_rejects_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        discretize(msd(), **kwargs)


def test_discretize_rejects_discrete_model():
    with pytest.raises(ValueError, match='already discrete'):
        discretize(discretize(msd(), DT), DT)


# ---------------------------------------------------------------- fast = loop
@pytest.mark.parametrize('nd, seed', [(25, 1), (60, 2), (100, 3)])
def test_fast_simulate_equals_loop_reference(nd, seed):
    d = discretize(random_mechanical(nd, 3, 7, 9, seed), DT)
    rng = np.random.default_rng(seed)
    T = 1500
    w, u = rng.standard_normal((T, 7)), rng.standard_normal((T, 3))
    x0 = rng.standard_normal(d.n_states)
    ref = step_loop_reference(d, w, u, x0)
    r = simulate(d, w, u, x0, chunk_samples=700)
    assert r.method == 'modal'
    assert rel_err(r.y, ref.y) <= 1e-9
    assert np.max(np.abs(r.x_final - ref.x_final)) <= 1e-9 * np.max(np.abs(ref.x_final))


def test_jordan_block_uses_fallback_and_equals_loop():
    d = discretize(random_mechanical(40, 2, 5, 6, 7, jordan=True), DT)
    rng = np.random.default_rng(7)
    T = 1500
    w, u = rng.standard_normal((T, 5)), rng.standard_normal((T, 2))
    ref = step_loop_reference(d, w, u)
    r = simulate(d, w, u, chunk_samples=512)
    assert r.method in ('hybrid', 'block', 'loop') and r.method != 'modal'
    assert rel_err(r.y, ref.y) <= 1e-9
    # chosen because the eigenvector matrix is near singular (Jordan block at z = 1);
    # the hybrid path splits exactly the 2 rigid-body states off
    assert r.info['eigvec_cond'] > 1e5
    if r.method == 'hybrid':
        assert r.info['hybrid_block_size'] == 2
    assert np.max(np.abs(r.x_final - ref.x_final)) <= 1e-9 * np.max(np.abs(ref.x_final))


@pytest.mark.parametrize('method', ['modal', 'block', 'loop'])
def test_each_method_equals_loop_on_well_conditioned_model(method):
    d = discretize(random_mechanical(30, 2, 4, 5, 11), DT)
    rng = np.random.default_rng(11)
    w, u = rng.standard_normal((900, 4)), rng.standard_normal((900, 2))
    ref = step_loop_reference(d, w, u)
    assert rel_err(simulate(d, w, u, method=method, chunk_samples=333).y, ref.y) <= 1e-9


def test_chunk_size_does_not_change_result():
    d = discretize(random_mechanical(40, 2, 5, 6, 5), DT)
    rng = np.random.default_rng(5)
    w, u = rng.standard_normal((2500, 5)), rng.standard_normal((2500, 2))
    x0 = rng.standard_normal(d.n_states)
    base = simulate(d, w, u, x0, chunk_samples=2500)
    for chunk in (1, 7, 100, 1024, 5000):
        r = simulate(d, w, u, x0, chunk_samples=chunk)
        np.testing.assert_allclose(r.y, base.y, rtol=1e-12, atol=1e-12 * np.abs(base.y).max())
        np.testing.assert_allclose(r.x_final, base.x_final, rtol=1e-11,
                                   atol=1e-12 * np.abs(base.x_final).max())


def test_simulate_iter_yields_chunks_that_concatenate_to_simulate():
    d = discretize(random_mechanical(20, 1, 3, 4, 9), DT)
    rng = np.random.default_rng(9)
    w = rng.standard_normal((1000, 3))
    full = simulate(d, w=w)
    calls = []

    def w_fn(k0, k1):
        calls.append((k0, k1))
        return w[k0:k1]

    chunks = list(simulate_iter(d, w=w_fn, n_samples=1000, chunk_samples=300))
    assert [c.n_samples for c in chunks] == [300, 300, 300, 100]
    assert calls == [(0, 300), (300, 600), (600, 900), (900, 1000)]
    np.testing.assert_allclose(np.vstack([c.y for c in chunks]), full.y, rtol=1e-12,
                               atol=1e-13 * np.abs(full.y).max())
    np.testing.assert_allclose(np.concatenate([c.t for c in chunks]), full.t)
    np.testing.assert_allclose(chunks[-1].x_final, full.x_final, rtol=1e-11)


def test_output_selection_and_result_accessors():
    d = discretize(msd(), DT)
    r = simulate(d, u=np.ones((50, 1)), outputs=['acc_mps2'])
    assert r.output_names == ('acc_mps2',) and r.output_units == ('m/s^2',)
    assert r.y.shape == (50, 1)
    full = simulate(d, u=np.ones((50, 1)))
    np.testing.assert_allclose(r.output('acc_mps2'), full.output('acc_mps2'), rtol=1e-12)
    np.testing.assert_allclose(r.t, np.arange(50) * DT)
    with pytest.raises(KeyError, match='pos_m'):
        r.output('pos_m')


# ---------------------------------------------------------------- closed loop
def _controller(plant, meas, seed, with_d=True):
    rng = np.random.default_rng(seed)
    nc = 6
    Ac = np.diag(rng.uniform(0.3, 0.9, nc))
    Bc = rng.standard_normal((nc, len(meas))) * 0.1
    Cc = rng.standard_normal((plant.n_inputs, nc)) * 0.1
    Dc = rng.standard_normal((plant.n_inputs, len(meas))) * (0.05 if with_d else 0.0)
    return NamedStateSpace.build(Ac, Bc, None, Cc, Dc, None, dt=plant.dt,
                                 input_names=meas, output_names=plant.input_names)


def test_closed_loop_equals_explicit_plant_controller_loop():
    plant = discretize(random_mechanical(20, 2, 4, 5, 21), DT)
    meas = ['y1', 'y3', 'y4']
    ctrl = _controller(plant, meas, 22)
    cl = closed_loop(plant, ctrl, meas)
    assert cl.output_names[-2:] == plant.input_names and cl.n_inputs == 0
    rng = np.random.default_rng(23)
    T = 800
    w = rng.standard_normal((T, 4))
    r = simulate(cl, w=w)
    # explicit loop, algebraic loop solved per step
    im = plant.output_index(meas)
    Cm, Dm, Mm = plant.C[im], plant.D[im], plant.M[im]
    x, xc = np.zeros(plant.n_states), np.zeros(ctrl.n_states)
    Y, U = np.empty((T, plant.n_outputs)), np.empty((T, plant.n_inputs))
    for k in range(T):
        E = np.eye(plant.n_inputs) - ctrl.D @ Dm
        uk = np.linalg.solve(E, ctrl.C @ xc + ctrl.D @ (Cm @ x + Mm @ w[k]))
        ym = Cm @ x + Dm @ uk + Mm @ w[k]
        assert np.allclose(uk, ctrl.C @ xc + ctrl.D @ ym)
        Y[k] = plant.C @ x + plant.D @ uk + plant.M @ w[k]
        U[k] = uk
        x = plant.A @ x + plant.B @ uk + plant.N @ w[k]
        xc = ctrl.A @ xc + ctrl.B @ ym
    assert rel_err(r.y[:, :plant.n_outputs], Y) <= 1e-9
    assert rel_err(r.y[:, plant.n_outputs:], U) <= 1e-9
    np.testing.assert_allclose(r.output(plant.input_names[0]), U[:, 0], rtol=1e-8,
                               atol=1e-9 * np.abs(U[:, 0]).max())


def test_closed_loop_singular_algebraic_loop_is_an_error():
    plant = discretize(msd(), DT)                 # acc output has D = 1/m
    ctrl = NamedStateSpace.build(np.zeros((1, 1)), np.zeros((1, 1)), None,
                                 np.zeros((1, 1)), [[2.0]], None, dt=DT)  # Dc Dm = 1
    with pytest.raises(ValueError, match='algebraic loop'):
        closed_loop(plant, ctrl, ['acc_mps2'])


def test_closed_loop_rejects_mismatches():
    plant = discretize(msd(), DT)
    ctrl = NamedStateSpace.build(np.zeros((1, 1)), np.zeros((1, 1)), None,
                                 np.zeros((1, 1)), [[0.1]], None, dt=DT)
    with pytest.raises(ValueError, match='measured_outputs'):
        closed_loop(plant, ctrl, ['nope'])
    with pytest.raises(ValueError, match='inputs'):
        closed_loop(plant, ctrl, ['pos_m', 'acc_mps2'])
    with pytest.raises(ValueError, match='sample times'):
        closed_loop(plant, ctrl.with_(dt=2 * DT), ['pos_m'])
    with pytest.raises(ValueError, match='continuous'):
        closed_loop(plant, ctrl.with_(dt=None), ['pos_m'])


# ---------------------------------------------------------------- bad input
def test_simulate_rejects_continuous_model():
    with pytest.raises(ValueError, match='dmodel is continuous'):
        simulate(msd(), u=np.ones((10, 1)))


def test_simulate_rejects_nan_in_w():
    w = np.zeros((20, 1))
    w[5, 0] = np.nan
    with pytest.raises(ValueError, match=r'^w contains non-finite values \(first at sample 5'):
        simulate(discretize(msd(), DT), w=w)


def test_the_finiteness_check_tells_an_overflowing_sum_from_a_non_finite_value():
    """The check sums the input first: a sum past the largest float is no fault of the
    input, an infinity and a NaN of opposite signs' infinities are."""
    d = discretize(msd(), DT)
    big = np.full((20, 1), 1e308)                     # finite; its sum overflows
    with np.errstate(all='ignore'):                   # (the run overflows too)
        r = simulate(d, w=big)
    assert r.y.shape == (20, d.n_outputs)
    for bad in (np.inf, -np.inf, np.nan):
        w = big.copy()
        w[7, 0] = bad
        with pytest.raises(ValueError, match=r'^w contains non-finite values \(first at '
                                             r'sample 7'):
            simulate(d, w=w)


def test_simulate_rejects_nan_from_w_callable():
    d = discretize(msd(), DT)
    with pytest.raises(ValueError, match='w contains non-finite'):
        list(simulate_iter(d, w=lambda a, b: np.full((b - a, 1), np.inf), n_samples=10))


@pytest.mark.parametrize('kwargs, match', [
    ({'w': np.zeros((10, 2))}, r'^w has 2 columns'),
    ({'u': np.zeros((10, 3))}, r'^u has 3 columns'),
    ({'u': np.zeros((10, 1)), 'w': np.zeros((9, 1))}, 'different lengths'),
    ({'u': np.zeros((10, 1)), 'x0': np.zeros(3)}, r'^x0 has 3'),
    ({'u': np.zeros((10, 1)), 'outputs': ['bogus']}, r'^outputs'),
    ({'u': np.zeros((10, 1)), 'chunk_samples': 0}, r'^chunk_samples'),
    ({'u': np.zeros((10, 1)), 'method': 'fast'}, r'^method'),
    ({}, 'n_samples'),
])
def test_simulate_rejects_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        simulate(discretize(msd(), DT), **kwargs)


def test_real_modal_form_is_a_similarity_to_a_banded_matrix_or_none():
    from rail_core.sim.limited import COND_LIMIT, real_modal_form
    rng = np.random.default_rng(5)
    A = rng.standard_normal((9, 9)) * 0.3
    T, d, e, f = real_modal_form(A)
    B = np.diag(d) + np.diag(e[:-1], 1) + np.diag(f[1:], -1)
    # a similarity: A T = T B to the rounding of the eigenvectors (eps * cond(T) * |A|)
    tol = 100 * np.finfo(float).eps * np.linalg.cond(T) * np.abs(A).max()
    assert np.abs(A @ T - T @ B).max() <= tol
    assert np.allclose(np.sort_complex(np.linalg.eigvals(B)), np.sort_complex(np.linalg.eigvals(A)))
    assert np.count_nonzero(e) == np.count_nonzero(np.linalg.eigvals(A).imag > 0)
    # a Jordan block has no modal form: refused, not returned badly conditioned
    J = np.array([[0.5, 1.0, 0.0], [0.0, 0.5, 1.0], [0.0, 0.0, 0.5]])
    assert real_modal_form(J) is None and COND_LIMIT < 1e12


def _with_upstream_integrators(d_cont, n_int, seed):
    """``d_cont`` (continuous) with ``n_int`` double integrators of new acceleration inputs
    appended that drive its states and are driven by none (the Appendix-B structure)."""
    rng = np.random.default_rng(seed)
    n0, ng = d_cont.n_states, n_int // 2
    A = np.zeros((n0 + n_int, n0 + n_int))
    A[:n0, :n0] = d_cont.A
    N = np.zeros((n0 + n_int, d_cont.n_disturbances + ng))
    N[:n0, :d_cont.n_disturbances] = d_cont.N
    C = np.hstack([d_cont.C, np.zeros((d_cont.n_outputs, n_int))])
    for g in range(ng):
        sp, sv = n0 + 2 * g, n0 + 2 * g + 1
        A[sp, sv] = 1.0
        A[n0 // 2:n0, sp] = rng.standard_normal(n0 - n0 // 2)      # forces from the track
        N[sv, d_cont.n_disturbances + g] = 1.0
        C[g % d_cont.n_outputs, sp] = 1.0
    M = np.hstack([d_cont.M, np.zeros((d_cont.n_outputs, ng))])
    B = np.vstack([d_cont.B, np.zeros((n_int, d_cont.n_inputs))])
    return NamedStateSpace.build(A, B, N, C, d_cont.D, M)


def test_states_undriven_by_the_rest_run_first_then_the_rest_modally():
    """Double integrators that drive the model (Jordan blocks at z = 1: no modal form of
    the whole) go to the cascade: the undriven states by the block scan, the rest modally
    with them as inputs; the same numbers as the loop, across chunks and from a start
    state."""
    d = discretize(_with_upstream_integrators(random_mechanical(30, 2, 4, 6, 21), 8, 3), DT)
    rng = np.random.default_rng(5)
    T = 1600
    w, u = rng.standard_normal((T, d.n_disturbances)), rng.standard_normal((T, 2))
    x0 = rng.standard_normal(d.n_states)
    ref = step_loop_reference(d, w, u, x0)
    r = simulate(d, w, u, x0, chunk_samples=613)
    assert r.method == 'cascade' and r.info['eigvec_cond'] > 1e5
    assert r.info['cascade_tail_size'] >= 4                 # at least the velocities
    assert rel_err(r.y, ref.y) <= 1e-9
    assert np.max(np.abs(r.x_final - ref.x_final)) <= 1e-9 * np.max(np.abs(ref.x_final))


def test_cascade_is_refused_where_every_state_drives_every_other():
    d = discretize(random_mechanical(20, 2, 3, 4, 2), DT)
    with pytest.raises(ValueError, match='cascade'):
        simulate(d, np.zeros((10, 3)), np.zeros((10, 2)), method='cascade')


def test_the_high_fidelity_appendix_b_model_runs_as_a_cascade():
    """Its 24 integrator states carry Jordan blocks: modal is refused, the cascade is
    chosen and equals the loop."""
    from rail_core.model.vehicle import build_vehicle_model
    d = discretize(build_vehicle_model(fidelity='high'), DT)
    rng = np.random.default_rng(9)
    w = rng.standard_normal((700, d.n_disturbances))
    ref = step_loop_reference(d, w)
    r = simulate(d, w, chunk_samples=300)
    assert r.method == 'cascade'
    assert rel_err(r.y, ref.y) <= 1e-9


def test_outputs_through_a_basis_of_their_rank_equal_the_full_product():
    """82 outputs of the 300-state model span 48 state directions: the output map runs
    through 48 of them (the others as their combinations), to rounding (relative to the
    size of the summands) for every output."""
    from rail_core.model.vehicle import build_vehicle_model
    from rail_core.sim.simulation import _OutputMap
    d = discretize(build_vehicle_model(fidelity='high', form='eq43'), DT)
    rng = np.random.default_rng(4)
    Cout = d.C.T.copy()
    om = _OutputMap(Cout)
    assert om.E is not None and om.E.shape[1] == np.linalg.matrix_rank(Cout) < d.n_outputs
    Z = rng.standard_normal((257, d.n_states))
    z0 = rng.standard_normal(d.n_states)
    Y = np.empty((258, d.n_outputs))
    om.apply(Y, z0, Z, 258, {}, True)
    ref = np.vstack([z0, Z]) @ Cout
    assert om.basis.size == om.E.shape[1] and np.array_equal(om.F[:, om.basis],
                                                               np.eye(om.basis.size))
    Zs = np.abs(np.vstack([z0, Z]))
    # the size of the summands of either path (an output through the basis sums |K| terms)
    scale = np.maximum(Zs @ np.abs(Cout), (Zs @ np.abs(om.E)) @ np.abs(om.F))
    zero = scale == 0                                          # outputs no state reaches
    assert np.all(Y[zero] == 0.0)
    assert np.max(np.abs(Y - ref)[~zero] / scale[~zero]) <= 1e3 * np.finfo(float).eps
