"""Model-recovery anti-windup (rail_core.control.anti_windup): the plant copy driven by the
cut, and the loop it recovers."""
import numpy as np
import pytest

from rail_core import compiled
from rail_core.control.anti_windup import model_recovery
from rail_core.control.controller_file import Controller
from rail_core.sim.simulation import closed_loop
from rail_core.statespace import NamedStateSpace
from rail_core.signals import ACTUATOR_CHANNELS, MEASUREMENT_CHANNELS

EPS = np.finfo(float).eps


def _controller(n=5, seed=2):
    rng = np.random.default_rng(seed)
    A = np.diag(np.linspace(0.95, -0.4, n))
    # gains small beside the plant's margin (its slowest mode at 0.99): a stable loop
    return Controller(A, rng.normal(size=(n, 8)) * 0.1, rng.normal(size=(4, n)),
                      rng.normal(size=(4, 8)), 1000.0, Ec=rng.normal(size=(n, 4)))


def _plant(seed=4):
    """A stable, strictly proper discrete plant from the four forces to the eight channels."""
    rng = np.random.default_rng(seed)
    n = 6
    A = np.diag([0.99, 0.98, 0.95, 0.9, 0.5, -0.3])
    return NamedStateSpace.build(A, rng.normal(size=(n, 4)) * 1e-4, None,
                                 rng.normal(size=(8, n)), None, None, dt=1e-3,
                                 input_names=list(ACTUATOR_CHANNELS),
                                 output_names=list(MEASUREMENT_CHANNELS))


def test_model_recovery_adds_the_plant_copy_and_refuses_a_plant_it_cannot_use():
    c, p = _controller(), _plant()
    m = model_recovery(c, p)
    n, q = c.n_states, p.n_states
    assert m.n_states == n + q and m.provenance['anti_windup']['kind'] == 'model recovery'
    np.testing.assert_array_equal(m.Ec[:n], 0.0)              # the controller runs linear
    np.testing.assert_array_equal(m.Ec[n:], p.B)              # the copy takes the cut
    np.testing.assert_array_equal(m.Ac[n:, n:], p.A)
    np.testing.assert_array_equal(m.Cc[:, n:], -c.Dc @ p.C)
    with pytest.raises(ValueError, match='feeds the forces through'):
        model_recovery(c, p.with_(D=np.ones((8, 4))))
    with pytest.raises(ValueError, match='not stable'):
        model_recovery(c, p.with_(A=np.diag([1.01, 0.5, 0.5, 0.5, 0.5, 0.5])))
    with pytest.raises(ValueError, match='lacks the controller channel'):
        model_recovery(c, p.select(outputs=list(p.output_names[:4])))
    with pytest.raises(ValueError, match='sampled at'):
        model_recovery(c, p.with_(dt=2e-3))


def test_with_model_recovery_the_controller_sees_the_unlimited_loop():
    """The plant is its copy: whatever the limits cut, the controller's own states follow
    those of the unlimited loop (to rounding), and the applied forces stay within the
    limit; the plant's state is the unlimited loop's plus the copy's."""
    c, p = _controller(), _plant()
    m = model_recovery(c, p)
    n, T = c.n_states, 3000
    rng = np.random.default_rng(9)
    N = rng.normal(size=(p.n_states, 2)) * 1e-2
    W = np.sin(np.outer(np.arange(T) * 1e-3, [2.0, 7.0]) * 2 * np.pi)
    loop = compiled.REFERENCE['limited_loop']

    def run(ctrl, flim):
        x, xc, up = np.zeros(p.n_states), np.zeros(ctrl.n_states), np.zeros(4)
        X, U = np.empty((T, p.n_states)), np.empty((T, 4))
        z = np.zeros(p.n_states)
        n_sat = loop(p.A, z, z, z, p.B, p.C, ctrl.Ac, ctrl.Bc, ctrl.Cc, ctrl.Dc, ctrl.Ec,
                     W @ N.T, np.zeros((T, 8)), x, xc, up, flim, np.inf, X, U)
        return x, xc, U, n_sat

    cl = closed_loop(p, c.as_statespace(), list(c.input_names))
    assert np.max(np.abs(np.linalg.eigvals(cl.A))) < 1.0
    x_free, xc_free, U_free, n0 = run(c, np.inf)
    assert n0 == 0
    flim = 0.4 * np.abs(U_free).max()
    x_lim, xc_lim, U_lim, n_sat = run(m, flim)
    assert n_sat > T // 10 and np.abs(U_lim).max() <= flim
    scale = np.abs(xc_free).max()
    assert np.abs(xc_lim[:n] - xc_free).max() <= 1e4 * EPS * T * scale
    np.testing.assert_allclose(x_lim - xc_lim[n:], x_free, rtol=0,
                               atol=1e4 * EPS * T * np.abs(x_free).max())
    # the plain controller, told nothing, runs another loop
    _, xc_plain, _, _ = run(c.__class__(c.Ac, c.Bc, c.Cc, c.Dc, 1000.0), flim)
    assert np.abs(xc_plain - xc_free).max() > 1e-3 * scale
