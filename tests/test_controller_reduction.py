"""Balanced truncation of a discrete controller with its anti-windup input
(rail_core.control.controller_reduction)."""
import dataclasses

import numpy as np
import pytest

from rail_core.control.controller_file import Controller, scheduled_controller
from rail_core.control.controller_reduction import (FORCE_SCALE, INPUT_SCALE,
                                                    hankel_singular_values, reduce_controller)
from rail_core.signals import MEASUREMENT_UNITS

EPS = np.finfo(float).eps


def _controller(n=14, seed=2):
    rng = np.random.default_rng(seed)
    # modes of graded size: a controller whose Hankel singular values fall off
    lam = 0.97 * np.exp(-np.linspace(0.01, 2.0, n))
    V = rng.normal(size=(n, n))
    A = V @ np.diag(lam * np.where(np.arange(n) % 2, 1.0, -1.0)) @ np.linalg.inv(V)
    return Controller(A, rng.normal(size=(n, 8)) * 1e3, rng.normal(size=(4, n)) * 1e2,
                      rng.normal(size=(4, 8)) * 1e3, 1000.0,
                      Ec=rng.normal(size=(n, 4)) * 1e-3)


def _response(c: Controller, f_hz):
    """The scaled map [y; cut] -> u of ``c`` at the frequencies ``f_hz`` (its G(z))."""
    s_in = np.array([INPUT_SCALE[u] for u in MEASUREMENT_UNITS] + [FORCE_SCALE] * 4)
    B = np.hstack([c.Bc, c.Ec]) * s_in
    D = np.hstack([c.Dc, np.zeros((4, 4))]) * s_in / FORCE_SCALE
    C = c.Cc / FORCE_SCALE
    n = c.n_states
    return np.array([C @ np.linalg.solve(np.exp(2j * np.pi * f * c.dt) * np.eye(n) - c.Ac, B)
                     + D for f in f_hz])


def test_the_truncated_controller_keeps_glovers_bound_and_the_full_order_is_exact():
    c = _controller()
    f = np.linspace(0.0, 500.0, 801)
    G = _response(c, f)
    hsv = hankel_singular_values(c)
    assert np.all(np.diff(hsv) <= 0) and hsv[0] > 0
    for r in (3, 6, 10):
        red, rep = reduce_controller(c, r)
        assert red.n_states == r and rep['order'] == r
        assert rep['error_bound'] == pytest.approx(2 * hsv[r:].sum(), rel=1e-12)
        err = max(np.linalg.norm(a - b, 2) for a, b in zip(G, _response(red, f)))
        assert hsv[r] * 0.5 < err <= rep['error_bound'] * (1 + 1e-9), (r, err, hsv[r])
        assert red.has_anti_windup and red.provenance['reduction']['order'] == r
    full, rep = reduce_controller(c, c.n_states)
    err = max(np.linalg.norm(a - b, 2) for a, b in zip(G, _response(full, f)))
    assert err <= 1e3 * EPS * np.abs(G).max() * c.n_states


def test_a_schedule_is_reduced_with_one_projection_for_every_design():
    """At full order every design's map is kept; at any order the reduced schedule
    interpolates as the full one projected does (one basis for all designs)."""
    slow, fast = _controller(seed=2), _controller(seed=2)
    fast = dataclasses.replace(fast, Ac=0.9 * fast.Ac, Cc=1.5 * fast.Cc, Ec=0.5 * fast.Ec)
    sched = scheduled_controller({80.0: slow, 200.0: fast})
    f = np.linspace(0.0, 500.0, 201)
    full, _ = reduce_controller(sched, sched.n_states)
    for v, d in ((80.0, slow), (200.0, fast)):
        G, Gr = _response(d, f), _response(full.at_speed(v), f)
        assert np.abs(G - Gr).max() <= 1e3 * EPS * np.abs(G).max() * sched.n_states
    red, rep = reduce_controller(sched, 6)
    assert red.schedule_speeds_kmh == (80.0, 200.0) and rep['error_bound'] is None
    w = 0.4
    mid = red.at_speed(80.0 + w * 120.0)
    for m in ('Ac', 'Bc', 'Cc', 'Ec'):
        ref = (1 - w) * getattr(red.at_speed(80.0), m) + w * getattr(red.at_speed(200.0), m)
        assert np.abs(getattr(mid, m) - ref).max() <= 8 * EPS * np.abs(ref).max()
    # and the reduced designs are close to the full ones (both kept by the common basis)
    for v, d in ((80.0, slow), (200.0, fast)):
        G, Gr = _response(d, f), _response(red.at_speed(v), f)
        assert np.abs(G - Gr).max() <= 0.5 * np.abs(G).max()


def test_a_reduction_it_cannot_do_is_refused():
    c = _controller()
    for order in (0, -1, 2.5, True, c.n_states + 1):
        with pytest.raises(ValueError, match='order'):
            reduce_controller(c, order)
    rng = np.random.default_rng(1)
    unstable = Controller(np.diag([1.2, 0.5]), rng.normal(size=(2, 8)), rng.normal(size=(4, 2)),
                          np.zeros((4, 8)), 1000.0,
                          provenance=dict(allow_unstable_controller=True))
    with pytest.raises(ValueError, match='not stable on its own'):
        reduce_controller(unstable, 1)


def test_rail_reduce_controller_writes_a_reduced_schedule(tmp_path, capsys):
    import json
    from pathlib import Path
    from rail_core.cli import main as rail_main
    from rail_core.control.controller_file import load_controller
    shipped = Path(__file__).resolve().parents[1] / 'ros2_ws' / 'controllers' / 'best-parallel.json'
    c = load_controller(shipped)
    out = tmp_path / 'r.json'
    assert rail_main(['reduce', '--controller', str(shipped), '--order', '10', '--out', str(out),
                      '--json']) == 0
    info = json.loads(capsys.readouterr().out)
    red = load_controller(out)
    assert red.n_states == info['order'] == 10 and info['full_order'] == c.n_states
    assert red.schedule_speeds_kmh == c.schedule_speeds_kmh and info['scheduled']
    assert info['hsv_relative'][0] == 1.0 and 0 < info['relative_bound'] < 2 * c.n_states
    assert red.provenance['reduction']['full_order'] == c.n_states
