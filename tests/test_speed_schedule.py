"""Speed-scheduled controllers: designs at speed points interpolated in the controller file,
evaluated at a given speed, and followed without a kick by the runtime when the speed
changes during a run (no ROS here; the node's speed topic is tested with the nodes)."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from rail_core.control.controller_file import (ControllerFileError, load_controller,
                                               save_controller, scheduled_controller)
from rail_core.control.skyhook import SkyhookGains, design_skyhook
from rail_controller_node.runtime import SCHEDULE_SLEW_KMH_PER_S, ControllerRuntime

EPS = np.finfo(float).eps
DT_NS = 1_000_000


def _designs():
    """Two skyhooks of one structure whose crossover differs (as a schedule in wavelength
    gives at 80 and 200 km/h)."""
    slow = design_skyhook(SkyhookGains(hp_hz=0.2, follow=1.0, c_sky=(2e5, 2e5, 1e5, 1e5)))
    fast = design_skyhook(SkyhookGains(hp_hz=0.5, follow=1.0, c_sky=(4e5, 4e5, 2e5, 2e5)))
    return slow, fast


def test_the_schedule_interpolates_between_its_points_and_clamps_outside():
    slow, fast = _designs()
    c = scheduled_controller({80.0: slow, 200.0: fast}, default_kmh=200.0)
    assert c.scheduled and c.schedule_speeds_kmh == (80.0, 200.0)
    for m in ('Ac', 'Bc', 'Cc', 'Dc'):
        assert np.array_equal(getattr(c, m), getattr(fast, m))          # the default design
    for v, want in ((80.0, slow), (50.0, slow), (200.0, fast), (300.0, fast)):
        for got, m in zip(c.matrices_at(v), ('Ac', 'Bc', 'Cc', 'Dc')):
            assert np.array_equal(got, getattr(want, m)), (v, m)
    w = (140.0 - 80.0) / 120.0
    for got, m in zip(c.matrices_at(140.0), ('Ac', 'Bc', 'Cc', 'Dc')):
        ref = (1 - w) * getattr(slow, m) + w * getattr(fast, m)
        scale = np.abs(getattr(slow, m)).max() + np.abs(getattr(fast, m)).max()
        assert np.abs(got - ref).max() <= 4 * EPS * scale, m
    plain = c.at_speed(140.0)
    assert not plain.scheduled and plain.provenance['scheduled_at_kmh'] == 140.0
    assert np.array_equal(plain.Dc, c.matrices_at(140.0)[3])


def test_a_schedule_survives_its_file_and_a_bad_one_is_refused(tmp_path):
    slow, fast = _designs()
    p = save_controller(scheduled_controller({80: slow, 200: fast}), tmp_path / 's.json')
    back = load_controller(p)
    assert back.schedule_speeds_kmh == (80.0, 200.0)
    assert all(np.array_equal(a, b) for a, b in zip(back.matrices_at(123.0),
                                                    scheduled_controller(
                                                        {80: slow, 200: fast}).matrices_at(123.0)))
    good = json.loads(p.read_text())
    # the top-level design is the default (highest) point's, named, not held twice
    assert good['design_at_kmh'] == 200.0 and 'Ac' not in good

    def refused(edit, words):
        d = json.loads(json.dumps(good))
        edit(d)
        p.write_text(json.dumps(d))
        with pytest.raises(ControllerFileError) as exc:
            load_controller(p)
        assert str(p) in str(exc.value) and all(w in str(exc.value) for w in words), exc.value

    refused(lambda d: d['schedule'][0].update(speed_kmh=300), ['must increase'])
    refused(lambda d: d['schedule'][1].update(speed_kmh=60), ['design_at_kmh 200.0', 'no point'])
    refused(lambda d: d['schedule'][0].update(speed_kmh=-5), ['speed_kmh', 'positive'])
    refused(lambda d: d['schedule'][0].update(Ac=[[0.5]]), ['Ac', 'same shape'])
    refused(lambda d: d.update(schedule=d['schedule'][:1]), ['two or more'])
    refused(lambda d: d['schedule'][0].pop('Dc'), ['lacks', 'Dc'])
    refused(lambda d: d.update(schedule={'80': 1}), ['list'])

    def unstable(d):
        A = np.array(d['schedule'][0]['Ac'])
        A[0, 0] = 1.5                           # one design (and its interpolations) unstable
        d['schedule'][0]['Ac'] = A.tolist()
    refused(unstable, ['unstable', 'km/h'])


def test_the_anti_windup_is_scheduled_with_the_designs_and_followed_by_the_runtime(tmp_path):
    slow, fast = _designs()
    rng = np.random.default_rng(5)
    slow = dataclasses.replace(slow, Ec=rng.normal(size=slow.Ec.shape))
    fast = dataclasses.replace(fast, Ec=rng.normal(size=fast.Ec.shape))
    c = load_controller(save_controller(scheduled_controller({80: slow, 200: fast}),
                                        tmp_path / 's.json'))
    assert c.has_anti_windup and np.array_equal(c.Ec, fast.Ec)        # the default design
    w = (140.0 - 80.0) / 120.0
    ref = (1 - w) * slow.Ec + w * fast.Ec
    got = c.anti_windup_at(140.0)
    assert np.abs(got - ref).max() <= 4 * EPS * (np.abs(slow.Ec).max() + np.abs(fast.Ec).max())
    assert np.array_equal(c.at_speed(140.0).Ec, got)
    assert np.array_equal(c.anti_windup_at(50.0), slow.Ec)
    assert np.array_equal(_runtime_at(c, 140.0)._E, got)
    d = json.loads(json.dumps(c.to_json()))
    d['schedule'][0]['Ec'] = [[1.0]]
    (tmp_path / 'bad.json').write_text(json.dumps(d))
    with pytest.raises(ControllerFileError, match=r'schedule point 0 \(80 km/h\): Ec has shape'):
        load_controller(tmp_path / 'bad.json')


def test_a_design_unstable_on_its_own_by_intent_makes_a_schedule_that_allows_it(tmp_path):
    """An LQG may be unstable on its own with a stable loop; its design says so
    (``allow_unstable_controller``).  A schedule of it and a stable design is made, kept
    through its file, and says so too; its file without the flag is refused."""
    slow, fast = _designs()
    A = slow.Ac.copy()
    A[0, 0] = 1.5
    wild = dataclasses.replace(slow, Ac=A, provenance=dict(slow.provenance,
                                                           allow_unstable_controller=True))
    c = scheduled_controller({80: wild, 200: fast}, default_kmh=200.0)
    assert c.provenance['allow_unstable_controller'] is True
    assert 'allow_unstable_controller' not in fast.provenance
    p = save_controller(c, tmp_path / 's.json')
    assert np.array_equal(load_controller(p).matrices_at(80.0)[0], A)
    doc = json.loads(p.read_text())
    del doc['provenance']['allow_unstable_controller']
    p.write_text(json.dumps(doc))
    with pytest.raises(ControllerFileError, match='unstable on its own at 80 km/h'):
        load_controller(p)


def test_designs_of_another_shape_or_rate_make_no_schedule():
    slow, _ = _designs()
    other = design_skyhook(SkyhookGains(hp_hz=0.5))           # 14 states, not 18
    with pytest.raises(ControllerFileError, match='shape'):
        scheduled_controller({80: slow, 200: other})
    with pytest.raises(ControllerFileError, match='rate_hz'):
        scheduled_controller({80: slow, 200: design_skyhook(SkyhookGains(hp_hz=0.5, follow=1.0),
                                                            rate_hz=500.0)})
    with pytest.raises(ControllerFileError, match='two or more'):
        scheduled_controller({80: slow})


def _measurements(n, seed=3):
    """A ride-like measurement stream: band-limited accelerations and deflections."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    y = np.zeros((n, 8))
    for i in range(8):
        for f in (0.7, 1.3, 4.0, 9.0):
            y[:, i] += rng.normal() * np.sin(2 * np.pi * f * t + rng.uniform(0, 6.3))
    y[:, [2, 3, 6, 7]] *= 0.003                  # deflections in m, accelerations in m/s^2
    y[:, [0, 1, 4, 5]] *= 0.3
    return y


def _runtime_at(c, speed_kmh):
    rt = ControllerRuntime(c)
    rt.set_speed(speed_kmh)
    return rt


def _block(c, speed_kmh):
    A, B, C, D = c.matrices_at(speed_kmh)
    return np.block([[C, D], [A, B]])


def test_the_runtime_interpolates_in_place_what_the_file_interpolates():
    """The runtime moves its fused matrix and Ec in place, step by step of a slew; the
    numbers are the file's interpolation bit for bit, at the points, between them (three
    designs: both intervals), outside them and after moving back."""
    slow, fast = _designs()
    mid = design_skyhook(SkyhookGains(hp_hz=0.3, follow=1.0, c_sky=(3e5, 3e5, 1.5e5, 1.5e5)))
    rng = np.random.default_rng(2)
    designs = {v: dataclasses.replace(d, Ec=rng.normal(size=d.Ec.shape))
               for v, d in ((80.0, slow), (140.0, mid), (200.0, fast))}
    c = scheduled_controller(designs, default_kmh=200.0)
    rt = ControllerRuntime(c)
    for v in (200.0, 300.0, 80.0, 50.0, 97.25, 140.0, 171.3, 199.99, 80.01, 140.0):
        rt._schedule_to(v)
        assert np.array_equal(rt._M, _block(c, v)), v
        assert np.array_equal(rt._E, c.anti_windup_at(v)), v
        assert rt.schedule_speed_kmh == v


def test_a_speed_step_during_a_run_moves_the_forces_gradually_not_at_once():
    """The speed signal jumps from 120 to 200 km/h at sample k0: the forces leave those
    of the run that stays at 120 km/h gradually (each sample's change of the difference
    far below the jump that switching the matrices at once would give), and after the
    slew the runtime runs exactly the 200 km/h design."""
    slow, fast = _designs()
    c = scheduled_controller({80.0: slow, 200.0: fast})
    n, k0 = 12000, 2000
    y = _measurements(n)
    ref, sch = _runtime_at(c, 120.0), _runtime_at(c, 120.0)
    u_ref, u_sch = np.zeros((n, 4)), np.zeros((n, 4))
    kick = None
    for k in range(n):
        if k == k0:
            sch.set_speed(200.0)
            # switching at once: the first answer with the 200 km/h matrices on the same
            # state and sample, against the 120 km/h one
            z = np.concatenate([ref.xc, y[k]])
            kick = np.abs((_block(c, 200.0) - _block(c, 120.0))[:4] @ z).max()
        u_ref[k] = ref.step_sample(y[k], k * DT_NS, k * 1e-3)
        u_sch[k] = sch.step_sample(y[k], k * DT_NS, k * 1e-3)
    assert np.array_equal(u_sch[:k0], u_ref[:k0])
    diff = u_sch - u_ref
    step = np.abs(np.diff(diff[k0 - 1:k0 + 50], axis=0)).max()
    assert kick > 0 and step < 0.01 * kick, (step, kick)
    # it does move, and by the end the forces differ as much as the designs do
    assert np.abs(diff[-1000:]).max() > 0.1 * kick
    t_slew = (200.0 - 120.0) / SCHEDULE_SLEW_KMH_PER_S
    assert k0 + t_slew * 1000 < n - 1000
    assert sch.schedule_speed_kmh == 200.0 and not sch._sched_pending
    assert np.array_equal(sch._M, _block(c, 200.0))


def test_a_speed_before_the_first_sample_is_taken_at_once_and_bad_speeds_are_refused():
    slow, fast = _designs()
    c = scheduled_controller({80.0: slow, 200.0: fast})
    rt = ControllerRuntime(c)
    assert rt.schedule_speed_kmh == 200.0                  # the default design
    rt.set_speed(80.0)                                     # not running yet: no slew
    assert rt.schedule_speed_kmh == 80.0 and not rt._sched_pending
    for bad in (float('nan'), -1.0, float('inf')):
        with pytest.raises(ValueError, match='speed'):
            rt.set_speed(bad)
    plain = ControllerRuntime(slow)
    plain.set_speed(150.0)                                 # unscheduled: only recorded
    assert plain.speed_kmh == 150.0 and plain.schedule_speed_kmh is None


def test_track_following_makes_the_skyhook_act_on_body_velocity_minus_low_passed_track():
    """follow = 1: for a car-body motion z_b over a bogie motion z_g (measured: acceleration
    s^2 z_b, deflection z_b - z_g), the bounce force is exactly -c (s z_b - LP(s) s z_g)
    with LP = 1 - HP the complement of the velocity estimate's high-pass (first order
    wh / (s + wh), second order (2 wh s + wh^2) / (s + wh)^2): skyhook above the
    crossover, the body following the bogies below it; follow = 0 is the high-passed
    skyhook alone, c HP(s) s z_b, which holds the body against long waves."""
    from rail_core.control.skyhook import skyhook_statespace
    c, hp = 3e5, 0.4
    wh = 2 * np.pi * hp
    for order in (1, 2):
        for follow in (1.0, 0.5, 0.0):
            ss = skyhook_statespace(SkyhookGains(c_sky=(c, 0, 0, 0), hp_hz=hp, follow=follow,
                                                 hp_order=order))
            assert ss.n_states == 14 + 4 * (order - 1) + (4 * order if follow else 0)
            for f in (0.01, 0.1, 0.4, 2.0, 8.0):
                s = 2j * np.pi * f
                HP = s / (s + wh) if order == 1 else s ** 2 / (s + wh) ** 2
                G = ss.freqresp([f])[0]                    # 4 forces x 8 measurements
                zb, zg = 1.0, 0.7 - 0.2j                   # bounce of body and bogies
                y = np.zeros(8, complex)
                y[[0, 1, 4, 5]] = s ** 2 * zb
                y[[2, 3, 6, 7]] = zb - zg
                total = (G @ y).sum()                      # the bounce force
                want = -c * (HP * s * zb + follow * (1 - HP) * s * (zb - zg))
                assert abs(total - want) <= 1e-9 * c * abs(s), (order, follow, f, total, want)
    # below the crossover the following skyhook is a damper c on the deflection rate
    ss = skyhook_statespace(SkyhookGains(c_sky=(c, 0, 0, 0), hp_hz=hp, follow=1.0))
    f = 0.001
    G = ss.freqresp([f])[0]
    s = 2j * np.pi * f
    bounce_defl = (G[:, [2, 3, 6, 7]] @ np.ones(4)).sum()     # bounce deflection of 1 m
    assert abs(bounce_defl / (-c * s) - 1) < 2 * f / hp


def test_evaluate_runs_a_scheduled_controller_with_the_design_for_the_runs_speed():
    from rail_core.control.evaluation import EvalSpec, evaluate
    slow, fast = _designs()
    c = scheduled_controller({80.0: slow, 200.0: fast})
    spec = EvalSpec(speed_kmh=120.0, length_m=300.0)
    a, b = evaluate(c, spec), evaluate(c.at_speed(120.0), spec)
    assert a['controller']['scheduled_at_kmh'] == 120.0
    assert a['positions'] == b['positions']
    assert evaluate(fast, spec)['positions'] != a['positions']     # not the top-level design
