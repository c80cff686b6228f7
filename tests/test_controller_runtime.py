"""ControllerRuntime's defences of the measurement stream (no ROS): stamps far ahead,
re-synchronisation on a consistent stream, plausibility by unit, source faults, and the
judgement of a degraded run."""
from __future__ import annotations

import numpy as np
import pytest

from rail_core.control.controller_file import static_gain_controller
from rail_core.signals import MEASUREMENT_UNITS
from rail_controller_node.runtime import (ERROR, WARN, G_M_S2, PLAUSIBLE_ACC_G,
                                         STROKE_FACTOR, ControllerRuntime, WatchdogState,
                                         plausible_limits, suspension_stroke_m)
from rail_sim_node.params import build_plant, defaults

DT_NS = 1_000_000
GOOD = np.array([0.5, -0.4, 0.01, -0.02, 0.3, 0.2, 0.015, -0.01])   # m/s^2 and m


def _controller():
    Dc = np.zeros((4, 8))
    for j, i in enumerate((0, 1, 4, 5)):
        Dc[j, i] = -1500.0
    return static_gain_controller(Dc)


def _runtime(**kw):
    kw.setdefault('plausible', plausible_limits(MEASUREMENT_UNITS))
    return ControllerRuntime(_controller(), **kw)


def _stream(rt, k0, k1, y=GOOD, stamp_offset_ns=0, t_offset=0.0):
    """Samples k0..k1-1 of a 1 kHz stream (stamp k ms, wall time k ms): the forces."""
    return [rt.step_sample(y, k * DT_NS + stamp_offset_ns, k * 1e-3 + t_offset)
            for k in range(k0, k1)]


def test_a_stamp_far_ahead_is_rejected_and_the_stream_goes_on():
    rt = _runtime()
    assert all(u is not None for u in _stream(rt, 0, 50))
    forged = rt.step_sample(GOOD, 50 * DT_NS + 100 * 10 ** 9, 0.0495)     # +100 s
    assert forged is None and 'ahead' in rt.last_reject_reason
    after = _stream(rt, 50, 150)
    assert all(u is not None and np.any(u != 0) for u in after)            # never locked out
    assert rt.rejected == {'stamp_ahead': 1} and rt.resyncs == 0
    level, msg, vals = rt.status(0.15)
    assert level == WARN and 'ahead' in msg and vals['rejected_stamp_ahead'] == 1
    assert rt.degraded() == []          # one rejected message: fended off, not degraded


def test_without_the_lead_check_one_stamp_locks_the_stream_out_until_a_resync():
    """The lock-out of the stream seen without the lead check (max_stamp_lead_s very
    large: the forged stamp is taken) lasts ``resync_samples`` samples, then the runtime
    takes the real stream again by itself; with re-synchronisation disabled too it lasts
    to the end (what the defences are for)."""
    for resync, locked in ((10, 10), (100000, 100)):
        rt = _runtime(max_stamp_lead_s=3600.0, resync_samples=resync)
        _stream(rt, 0, 50)
        assert rt.step_sample(GOOD, 50 * DT_NS + 100 * 10 ** 9, 0.0495) is not None
        after = _stream(rt, 50, 150)
        n_rejected = sum(u is None for u in after)
        assert n_rejected == min(locked, 100) and all(u is None for u in after[:n_rejected])
        assert all(u is not None and np.any(u != 0) for u in after[n_rejected:])
        assert rt.rejected['out_of_order'] == n_rejected
        if resync < 100:
            assert rt.resyncs == 1 and rt.y_stamp_ns == 149 * DT_NS
            assert any('1 re-synchronisation' in d for d in rt.degraded())
        else:
            assert rt.resyncs == 0 and any('rejected in a row' in d for d in rt.degraded())


def test_a_burst_of_other_stamps_cannot_take_over_a_stream_that_keeps_coming():
    rt = _runtime()
    _stream(rt, 0, 20)
    for k in range(20, 60):            # the real sample, then a forged one 10 s ahead
        assert rt.step_sample(GOOD, k * DT_NS, k * 1e-3) is not None
        assert rt.step_sample(GOOD * 2, k * DT_NS + 10 ** 10, k * 1e-3 + 1e-4) is None
    assert rt.resyncs == 0 and rt.rejected['stamp_ahead'] == 40
    assert rt.y_stamp_ns == 59 * DT_NS


def test_a_restarted_stream_is_taken_after_resync_samples():
    """A stream that starts again at stamp 0 (a restarted simulator) after a pause."""
    rt = _runtime(resync_samples=5)
    _stream(rt, 0, 100)
    restart = _stream(rt, 0, 20, t_offset=1.0)
    assert [u is None for u in restart] == [True] * 4 + [False] * 16
    assert rt.resyncs == 1 and rt.state == WatchdogState.RUNNING


def test_implausible_values_are_rejected_and_a_run_of_them_is_a_fault():
    rt = _runtime(implausible_fault_samples=5, ramp_time_s=0.0)
    _stream(rt, 0, 10)
    forged = GOOD.copy()
    forged[0], forged[2] = 1000.0, 1000.0                  # 1000 m/s^2 / 1000 m
    assert rt.step_sample(forged, 10 * DT_NS, 0.010) is None
    assert 'acc_front_right = 1000 m/s^2 is beyond the plausible 49.0' in rt.last_reject_reason
    assert rt.state == WatchdogState.RUNNING               # one: rejected, no fault
    assert rt.step_sample(GOOD, 11 * DT_NS, 0.011) is not None
    for k in range(12, 17):
        assert rt.step_sample(forged, k * DT_NS, k * 1e-3) is None
    assert rt.state == WatchdogState.FAULT and rt.implausible_faults == 1
    assert np.all(rt.update(0.0171) == 0.0)                # forces at zero
    level, msg, vals = rt.status(0.0172)
    assert level == ERROR and 'implausible measurements in a row' in msg
    assert vals['rejected_implausible'] == 6 and vals['implausible_faults'] == 1
    u = rt.step_sample(GOOD, 17 * DT_NS, 0.017)            # plausible again: restart
    assert u is not None and rt.state == WatchdogState.RUNNING
    assert rt.degraded() == ['1 fault(s) on implausible measurements']


def test_a_fault_before_any_accepted_sample_ramps_to_zero_too():
    rt = _runtime(implausible_fault_samples=3)
    for k in range(3):
        assert rt.step_sample(GOOD * 1e4, k * DT_NS, k * 1e-3) is None
    assert rt.state == WatchdogState.FAULT
    assert np.all(rt.update(0.01) == 0.0) and rt.stale_to_zero_s is None
    assert rt.status(0.01)[0] == ERROR


def test_non_finite_values_stay_non_finite_rejections():
    rt = _runtime()
    _stream(rt, 0, 3)
    assert rt.step_sample(np.r_[np.inf, GOOD[1:]], 3 * DT_NS, 0.003) is None
    assert rt.step_sample(np.r_[np.nan, GOOD[1:]], 4 * DT_NS, 0.004) is None
    assert rt.rejected == {'non_finite': 2}


def test_the_steady_stream_read_in_one_call_is_checked_for_plausibility():
    from rail_core.signals import MEASUREMENT_CHANNELS
    from rail_msgs_py.convert import JointStateParser, JointStateWriter
    rt = _runtime()
    w, parser = JointStateWriter(MEASUREMENT_CHANNELS), JointStateParser()
    data = w.fill_serialized(GOOD, 0)
    assert rt.step(parser(data).position, 0, 0.0) is not None
    fr = parser.frame
    assert rt.step_frame(w.fill_serialized(GOOD, DT_NS), fr.template, fr.at, 0.001) is not None
    bad = GOOD.copy()
    bad[3] = 5.0                                           # 5 m deflection
    assert rt.step_frame(w.fill_serialized(bad, 2 * DT_NS), fr.template, fr.at, 0.002) is None
    assert rt.step(bad, 2 * DT_NS, 0.002) is None and rt.rejected == {'implausible': 1}
    assert rt.frame_steps == 1


def test_a_source_fault_holds_the_forces_at_zero_until_cleared():
    rt = _runtime(ramp_time_s=0.0)
    _stream(rt, 0, 10)
    rt.set_source_fault('second source: 2 publishers on /rail/measurements', 0.0095)
    assert all(u is None for u in _stream(rt, 10, 20))
    assert np.all(rt.update(0.020) == 0.0) and rt.rejected['source_fault'] == 10
    level, msg, _ = rt.status(0.020)
    assert level == ERROR and '2 publishers' in msg
    rt.set_source_fault('', 0.0205)
    assert all(u is not None for u in _stream(rt, 21, 30))
    assert rt.degraded() == ['1 source fault(s) (a second publisher)']


def test_a_source_fault_longer_than_the_stamp_lead_ends_without_a_resync():
    """The stream's stamps moved on while the fault rejected them: when it clears, the
    next genuine sample restarts the controller at once (not ``resync_samples`` later, and
    not counted as a stream taken over)."""
    rt = _runtime(ramp_time_s=0.0, max_stamp_lead_s=1.0)
    _stream(rt, 0, 10)
    rt.set_source_fault('second source: 2 publishers on /rail/measurements', 0.0095)
    _stream(rt, 10, 2500)                                   # 2.5 s of rejected samples
    rt.set_source_fault('', 2.4995)
    assert all(u is not None for u in _stream(rt, 2500, 2510))
    assert rt.resyncs == 0 and rt.rejected.get('stamp_ahead', 0) == 0
    assert rt.degraded() == ['1 source fault(s) (a second publisher)']


def test_a_run_is_degraded_by_a_trip_the_stream_outlived_not_by_its_end():
    rt = _runtime(stale_timeout_s=0.05)
    assert rt.degraded() == []          # nothing yet: a stop before any run is no fault
    _stream(rt, 0, 100)
    rt.check_watchdog(0.2)                                 # the stream ended: trip
    assert rt.state == WatchdogState.STALE and rt.degraded() == []
    _stream(rt, 300, 310)                                  # ... and it was only a gap
    assert rt.degraded() == ['1 watchdog trip(s) with the stream still coming (forces at '
                             'zero meanwhile)']
    assert rt.status(0.31)[2]['interruptions'] == 1


def test_plausible_limits_follow_the_units_and_the_stroke():
    lim = plausible_limits(MEASUREMENT_UNITS + ('N',))
    acc, defl = PLAUSIBLE_ACC_G * G_M_S2, STROKE_FACTOR * suspension_stroke_m()
    assert list(lim) == [acc, acc, defl, defl, acc, acc, defl, defl, np.inf]
    assert list(plausible_limits(('m/s^2', 'm'), 20.0, 0.5)) == [20.0, 0.5]
    with pytest.raises(ValueError, match='positive'):
        plausible_limits(('m',), 0.0, -1.0)


def test_the_default_limits_are_far_above_what_the_model_gives_on_erri_high_at_250():
    """The simulated measurements on the ERRI high track at 250 km/h (scenario 1, which
    keeps neither anti-roll bars nor vertical dampers: the largest deflections) stay
    below a third of the plausible limits."""
    p = defaults()
    p.update(scenario='scenario1', speed_kmh=250.0, track_spectrum='erri-high')
    plant, feed, _ = build_plant(p)
    peak = np.zeros(8)
    for _ in range(5000):
        w = feed.w(plant.k)
        y, _ = plant.measure(w)
        peak = np.maximum(peak, np.abs(y))
        plant.step(None, w)
    lim = plausible_limits(MEASUREMENT_UNITS)
    print('peak / limit:', np.round(peak / lim, 3))
    assert np.all(peak < lim / 3), peak / lim


def _pushing(gain=1e6):
    """A static law whose force on GOOD is far past the 37 kN limit (every update at it)."""
    Dc = np.zeros((4, 8))
    for j, i in enumerate((0, 1, 4, 5)):
        Dc[j, i] = -gain
    return ControllerRuntime(static_gain_controller(Dc), ramp_time_s=0.0,
                             plausible=plausible_limits(MEASUREMENT_UNITS))


def test_the_limit_cycle_guard_trips_on_a_window_held_at_the_limits_and_restart_clears_it():
    rt = _pushing()
    _stream(rt, 0, 999)
    assert rt.limit_cycle_reason == '' and rt.saturations == 999     # the window is 1000
    _stream(rt, 999, 1000)
    assert rt.limit_cycles == 1
    assert rt.limit_cycle_reason.startswith('limit cycle: a force or rate limit was active '
                                            'in 1000 of the last 1000 updates (100 %')
    rt.halt()                                               # what the node then does
    level, msg, values = rt.status(1.0)
    assert level == ERROR and msg.startswith('limit cycle') and values['limit_cycles'] == 1
    assert rt.degraded() == ['1 limit cycle(s): the forces held at their limits (the law '
                             'stopped, forces ramped to zero)']
    rt.restart(np.zeros(4))                                  # activated again: re-armed
    assert rt.limit_cycle_reason == ''
    _stream(rt, 2000, 3000)
    assert rt.limit_cycles == 2                              # and it trips again


def test_the_limit_cycle_guard_counts_the_timer_loop_too_and_can_be_switched_off():
    rt = _pushing()
    for k in range(1000):
        rt.accept(GOOD, k * DT_NS, k * 1e-3)
        rt.update(k * 1e-3)
    assert rt.limit_cycles == 1
    off = ControllerRuntime(_pushing().c, limit_cycle_window_s=0.0)
    _stream(off, 0, 5000)
    assert off.saturations == 5000 and off.limit_cycles == 0 and not off.limit_cycle_reason
    for bad in (dict(limit_cycle_window_s=-1.0), dict(limit_cycle_window_s=float('nan')),
                dict(limit_cycle_share=0.0), dict(limit_cycle_share=1.0)):
        with pytest.raises(ValueError, match='limit_cycle'):
            ControllerRuntime(_pushing().c, **bad)


def test_bursts_at_the_limits_below_the_share_do_not_trip_the_guard():
    """A rough stretch of track reaches the limits in bursts: 400 of every 1000 updates,
    however they fall across the guard's windows, stay under its half."""
    rt = _pushing(gain=5e4)                       # 0.5 m/s^2 -> 25 kN: within the limit
    big = GOOD * 4                                # -> 100 kN: at the limit
    for k in range(10_000):
        y = big if (k + 300) % 1000 < 400 else GOOD
        rt.step_sample(y, k * DT_NS, k * 1e-3)
    # at the limit in every burst (its edges rate-limited too), less than half the time
    assert 4000 <= rt.saturations < 5000 and rt.limit_cycles == 0


def test_the_runtime_applies_the_anti_windup_as_the_offline_loop_does():
    """A dynamic controller with an anti-windup, its command cut by the force and rate
    limits: every update of the runtime (lock-step ``step``) is the textbook recursion
    ``u = clip(Cc x + Dc y)``, ``x+ = Ac x + Bc y + Ec (u - u_raw)``, and a runtime without
    the anti-windup gives other forces."""
    from rail_core.control.controller_file import Controller
    rng = np.random.default_rng(8)
    Ac = np.diag([0.99, 0.95, -0.3])
    Bc, Cc = rng.normal(size=(3, 8)) * 0.5, rng.normal(size=(4, 3)) * 4e4
    Dc = rng.normal(size=(4, 8)) * 2e4
    Ec = 0.2 * np.linalg.pinv(Cc)       # at the limits the state moves by Ac - 0.2 I: stable
    flim, rlim = 3e4, 2e6
    c = Controller(Ac, Bc, Cc, Dc, 1000.0, force_limit_n=flim, rate_limit_n_per_s=rlim, Ec=Ec)
    rt = ControllerRuntime(c, limit_cycle_window_s=0)
    plain = ControllerRuntime(Controller(Ac, Bc, Cc, Dc, 1000.0, force_limit_n=flim,
                                         rate_limit_n_per_s=rlim), limit_cycle_window_s=0)
    t = np.arange(3000) * 1e-3
    Y = np.sin(2 * np.pi * np.outer(t, rng.uniform(0.5, 3.0, 8)))
    x, u_prev, du = np.zeros(3), np.zeros(4), rlim * 1e-3
    differ = 0.0
    for k, y in enumerate(Y):
        raw = Cc @ x + Dc @ y
        u = np.clip(np.clip(raw, u_prev - du, u_prev + du), -flim, flim)
        x = Ac @ x + Bc @ y + Ec @ (u - raw)
        got = rt.step(y, k * DT_NS, k * 1e-3)
        np.testing.assert_allclose(got, u, rtol=1e-9, atol=1e-9 * flim)
        differ = max(differ, np.abs(plain.step(y, k * DT_NS, k * 1e-3) - u).max())
        u_prev = u
    assert np.isfinite(x).all() and rt.saturations > len(Y) // 10
    assert differ > 1e-3 * flim
