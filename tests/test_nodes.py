"""Simulator and controller nodes: ROS-free cores (Plant, ControllerRuntime) and real
rclpy nodes over DDS on loopback (subprocesses, a private ROS_DOMAIN_ID per module)."""
from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Optional

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from rail_bringup.launcher import catches_stop_requests
from rail_core import compiled
from rail_core.control.controller_file import (Controller, load_controller, save_controller,
                                               static_gain_controller)
from rail_core.sim.limited import simulate_limited
from rail_core.sim.simulation import closed_loop, simulate
from rail_core.statespace import NamedStateSpace
from rail_controller_node.params import RECONFIGURABLE as CTL_RECONFIGURABLE
from rail_controller_node.params import SCHEMA as CTL_SCHEMA
from rail_controller_node.runtime import (ERROR, LOOP_STALL_S, OK, WARN, ControllerRuntime,
                                         WatchdogState)
from rail_msgs_py import topics as tp
from rail_msgs_py.channels import ACTUATOR_CHANNELS, MEASUREMENT_CHANNELS
from rail_msgs_py.params import Param
from rail_sim_node.params import SCHEMA as SIM_SCHEMA
from rail_sim_node.params import build_plant, defaults, validate, validate_all
from rail_sim_node.plant import MEASURED, ActuatorConfig, Plant, augment_with_actuators

sys.path.insert(0, str(Path(__file__).parent))
from ros_helpers import RUNNING, domain_for, wait_for  # noqa: E402

ACTS = ('act_front_right', 'act_front_left', 'act_rear_right', 'act_rear_left')


# ============================================================== ROS-free: Plant
def _toy_model():
    """4 independent masses on springs, force input, measured acc and 'defl' = position."""
    m, k, c = 1000.0, 4e5, 2e3
    A = np.zeros((8, 8))
    B = np.zeros((8, 4))
    C, D = np.zeros((8, 8)), np.zeros((8, 4))
    N = np.zeros((8, 1))
    for i in range(4):
        A[i, 4 + i] = 1.0
        A[4 + i, i], A[4 + i, 4 + i] = -k / m, -c / m
        B[4 + i, i] = 1 / m
        N[4 + i, 0] = k / m
    # outputs in the MEASURED order: acc fr, acc fl, defl fr, defl fl, acc rr, acc rl, ...
    which = [(0, 'acc'), (1, 'acc'), (0, 'pos'), (1, 'pos'), (2, 'acc'), (3, 'acc'),
             (2, 'pos'), (3, 'pos')]
    for r, (i, kind) in enumerate(which):
        if kind == 'acc':
            C[r], D[r] = A[4 + i], B[4 + i]
        else:
            C[r, i] = 1.0
    return NamedStateSpace.build(A, B, N, C, D, np.zeros((8, 1)), input_names=ACTS,
                                 output_names=MEASURED, disturbance_names=['ws1_vert_pos'],
                                 meta={'axle_x_m': [10.0, 8.0, -8.0, -10.0]})


def test_actuator_lag_is_exact_first_order_and_removes_feedthrough():
    model = _toy_model()
    aug = augment_with_actuators(model, 20.0)
    assert np.all(aug.D == 0)                           # no algebraic loop in lock-step
    plant = Plant(model, 1e-3, ActuatorConfig(20.0, 1e9, 1e12))
    for _ in range(5):
        plant.step(np.full(4, 100.0), np.zeros(1))
    a = math.exp(-2 * math.pi * 20.0 * 1e-3)
    np.testing.assert_allclose(plant.applied_forces, 100.0 * (1 - a ** 5), rtol=1e-12)


def test_plant_and_controller_compiled_kernels_equal_their_numpy_twins():
    if not compiled.numba_enabled():
        pytest.skip('numba not importable or RAIL_NUMBA=0')
    act = ActuatorConfig(20.0, 1000.0, 5e4)              # limits active part of the time
    fast, ref = (Plant(_toy_model(), 1e-3, act, compiled_kernels=c) for c in (True, False))
    rng = np.random.default_rng(5)
    for k in range(300):
        u, w = rng.standard_normal(4) * (3000.0 if k % 3 else 10.0), rng.standard_normal(1)
        a, b = fast.step(u, w), ref.step(u, w)
        assert (a.force_limited, a.rate_limited) == (b.force_limited, b.rate_limited)
        np.testing.assert_allclose(a.u_applied, b.u_applied, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(fast.x, ref.x, rtol=1e-12, atol=1e-9)
        ya, ea = fast.measure(w)
        yb, eb = ref.measure(w)
        np.testing.assert_allclose(ya, yb, rtol=1e-12, atol=1e-12)
    assert fast.counters == ref.counters and fast.counters['force_limited'] > 0
    c = _gain_controller(-3e4)
    rts = [ControllerRuntime(c, compiled_kernels=k) for k in (True, False)]
    for k in range(300):
        y = rng.standard_normal(8)
        outs = [rt.step(y, k, k * 1e-3).copy() for rt in rts]
        np.testing.assert_allclose(outs[0], outs[1], rtol=1e-12, atol=1e-9)
    assert rts[0].saturations == rts[1].saturations > 0


def test_plant_force_and_rate_limits():
    plant = Plant(_toy_model(), 1e-3, ActuatorConfig(20.0, 1000.0, 5e4))
    du = 5e4 / (2 * math.pi * 20.0)                     # max |u - F| per step
    prev = plant.applied_forces
    for _ in range(400):
        info = plant.step(np.array([1e6, -1e6, 10.0, 0.0]), np.zeros(1))
        F = plant.applied_forces
        assert np.all(np.abs(F) <= 1000.0 + 1e-9)
        assert np.all(np.abs(F - prev) <= 5e4 * 1e-3 + 1e-9)   # |dF/dt| <= rate limit
        assert np.all(np.abs(info.u_applied - prev) <= du + 1e-9)
        prev = F
    assert plant.counters['force_limited'] == 400
    assert plant.counters['rate_limited'] > 0
    assert F[0] == pytest.approx(1000.0, rel=1e-6) and F[1] == pytest.approx(-1000.0, rel=1e-6)
    assert F[2] == pytest.approx(10.0, rel=1e-6)


def test_plant_passive_decays_and_rejects_bad_command():
    plant = Plant(_toy_model(), 1e-3)
    for _ in range(50):
        plant.step(np.full(4, 500.0), np.zeros(1))
    for _ in range(300):
        info = plant.step(None, np.zeros(1))
    assert info.passive and np.all(np.abs(plant.applied_forces) < 1e-3)
    with pytest.raises(ValueError, match='finite'):
        plant.step(np.array([0, np.nan, 0, 0]), np.zeros(1))
    with pytest.raises(ValueError, match='4 finite'):
        plant.step(np.zeros(3), np.zeros(1))


def test_plant_noise_is_seeded_and_has_the_requested_std():
    ys = []
    for seed in (3, 3):
        p = Plant(_toy_model(), 1e-3, acc_noise_std=0.1, defl_noise_std=1e-4, seed=seed)
        ys.append(np.array([p.measure(np.zeros(1))[0] for _ in range(4000)]))
    np.testing.assert_array_equal(ys[0], ys[1])
    std = ys[0].std(axis=0)
    np.testing.assert_allclose(std[[0, 1, 4, 5]], 0.1, rtol=0.06)
    np.testing.assert_allclose(std[[2, 3, 6, 7]], 1e-4, rtol=0.06)


def test_sim_parameters_validated_with_reasons():
    assert validate('rate_hz', 1000.0) is None
    assert 'outside' in validate('rate_hz', 1e6)
    assert 'one of' in validate('mode', 'fast')
    assert 'does not exist' in validate('model', '/nonexistent/model.npz')
    assert 'bool' in validate('publish_preview', 1)
    with pytest.raises(ValueError, match='unknown parameter'):
        validate_all({'rate': 1.0})


# ============================================================== ROS-free: ControllerRuntime
def _gain_controller(g=-1000.0, **kw):
    Dc = np.zeros((4, 8))
    for j, i in enumerate((0, 1, 4, 5)):
        Dc[j, i] = g
    return static_gain_controller(Dc, **kw)


def test_runtime_rejects_nan_and_wrong_length_and_never_uses_them():
    rt = ControllerRuntime(_gain_controller())
    assert rt.accept(np.ones(8), 0, 0.0) is None
    u1 = rt.update(0.0).copy()
    assert 'non-finite' in rt.accept(np.r_[np.nan, np.ones(7)], 1, 0.001)
    assert 'expected 8' in rt.accept(np.ones(7), 2, 0.002)
    u2 = rt.update(0.002)
    np.testing.assert_array_equal(u1, u2)               # still the last good sample
    assert rt.rejected == {'non_finite': 1, 'wrong_length': 1}
    assert rt.step(np.full(8, np.inf), 3, 0.003) is None
    level, msg, vals = rt.status(0.004)
    assert level == WARN and vals['rejected_total'] == 3


def test_runtime_counts_deadline_misses_only_where_deadlines_apply():
    """Realtime: a compute longer than one period, or a period over 1.5 nominal ones, is a
    deadline miss (WARN). Lock-step has no wall-clock deadline (the plant waits for the
    answer): the same long compute is no miss, and the window stays OK."""
    for deadlines, misses in ((True, 1), (False, 0)):
        rt = ControllerRuntime(_gain_controller(), deadlines=deadlines)
        assert rt.step(np.ones(8), 0, 0.0) is not None
        rt.record_compute(0.5e-3)                       # inside the period
        rt.record_compute(1.5e-3)                       # longer than the period
        level, msg, vals = rt.status(0.001)
        assert vals['window_deadline_misses'] == misses and rt.deadline_misses == misses
        assert (level, msg) == ((WARN, '1 deadline misses') if misses else (OK, 'running'))
        assert vals['compute_p50_us'] == pytest.approx(1000.0)     # still measured


def test_runtime_force_and_rate_limits():
    c = _gain_controller(-1e5, force_limit_n=5000.0, rate_limit_n_per_s=1e6)
    rt = ControllerRuntime(c)
    us = []
    for k in range(20):
        us.append(rt.step(np.ones(8), k, k * 1e-3).copy())
    us = np.array(us)
    assert np.all(np.abs(np.diff(np.vstack([np.zeros(4), us]), axis=0)) <= 1e6 * 1e-3 + 1e-9)
    assert np.all(np.abs(us) <= 5000.0) and us[-1, 0] == -5000.0
    assert rt.saturations == 20
    with pytest.raises(ValueError, match='only be tightened'):
        ControllerRuntime(c, force_limit_n=1e6)


def test_runtime_watchdog_ramps_to_zero_and_reports_error():
    rt = ControllerRuntime(_gain_controller(), stale_timeout_s=0.01, ramp_time_s=0.005)
    assert rt.status(0.0)[0] == WARN                    # waiting
    t = 0.0
    for k in range(10):
        t = k * 1e-3
        rt.accept(np.ones(8), k, t)
        rt.update(t)
    u0 = rt.u.copy()
    assert np.all(u0 != 0)
    assert rt.status(t)[0] == OK
    # stream stops at t: stale after 10 ms, ramp over 5 ms, linear
    outs = [rt.update(t + j * 1e-3).copy() for j in range(1, 20)]
    assert rt.state == WatchdogState.STALE and rt.watchdog_trips == 1
    i_trip = next(j for j, u in enumerate(outs) if not np.array_equal(u, u0))
    assert np.all(np.abs(outs[i_trip]) < np.abs(u0))
    assert np.all(outs[-1] == 0.0)
    mags = [np.max(np.abs(u)) for u in outs[i_trip:]]
    assert all(a >= b for a, b in zip(mags, mags[1:]))
    level, msg, vals = rt.status(t + 0.02)
    assert level == ERROR and 'stale' in msg and vals['watchdog'] == 'stale'
    # zero reached at the first tick with the ramp over: trip at t + 11 ms (> 10 ms), ramp
    # 5 ms -> t + 16 ms, 16 ms after the last measurement
    i_zero = next(j for j, u in enumerate(outs) if np.all(u == 0.0))
    assert vals['stale_to_zero_s'] == pytest.approx((i_zero + 1) * 1e-3) == 0.016
    assert rt.zero_reached == 1                          # once per trip, not per zero tick
    # recovery: fresh sample -> running again, state reset
    rt.accept(np.ones(8), 100, t + 0.03)
    rt.update(t + 0.03)
    assert rt.state == WatchdogState.RUNNING
    assert rt.status(t + 0.03)[2]['stale_to_zero_s'] == pytest.approx(0.016)  # the last trip's


@pytest.mark.parametrize('kernels', [True, False])
def test_runtime_step_equals_accept_then_update_and_rejects_like_accept(kernels):
    """step() (one fused call) and accept() + update_once() give the same forces, state,
    counters and rejections, through non-finite and out-of-order samples, a watchdog
    trip and the fresh start after it."""
    rng = np.random.default_rng(5)
    nx = 3
    Ac = np.diag([0.6, -0.4, 0.2])
    Bc, Cc = rng.standard_normal((nx, 8)) * 0.1, rng.standard_normal((4, nx)) * 500.0
    Dc = rng.standard_normal((4, 8)) * 300.0
    c = Controller(Ac, Bc, Cc, Dc, 1000.0, force_limit_n=2000.0, rate_limit_n_per_s=1e6)
    a, b = (ControllerRuntime(c, stale_timeout_s=0.01, ramp_time_s=0.005,
                              compiled_kernels=kernels) for _ in range(2))
    t = 0.0
    for k in range(120):
        t = k * 1e-3 + (0.05 if k >= 60 else 0.0)        # a 50 ms gap: trip, fresh start
        y = rng.standard_normal(8)
        if k % 13 == 5:
            y[k % 8] = np.nan
        stamp = k - 3 if k % 17 == 9 else k              # now and then out of order
        if k == 60:
            a.update(t - 1e-3)                           # the watchdog sees the gap
            b.update(t - 1e-3)
        ua = a.step(y, stamp, t)
        rb = b.accept(y, stamp, t)
        ub = None if rb is not None else b.update_once()
        assert (ua is None) == (ub is None)
        if ua is not None:
            np.testing.assert_allclose(ua, ub, rtol=1e-12, atol=1e-9)
        assert a.last_reject_reason == b.last_reject_reason
        np.testing.assert_allclose(a.xc, b.xc, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(a.y, b.y)
        assert a.y is not y and (a.state, a.y_stamp_ns) == (b.state, b.y_stamp_ns)
    assert a.rejected == b.rejected and a.rejected['non_finite'] >= 5
    assert a.rejected['out_of_order'] >= 3
    assert (a.updates, a.saturations, a.watchdog_trips) == \
        (b.updates, b.saturations, b.watchdog_trips) and a.watchdog_trips == 1


@pytest.mark.parametrize('kernels', [True, False])
def test_runtime_step_frame_reads_cdr_like_step_and_leaves_the_rest_to_it(kernels):
    """step_frame() on the CDR bytes the simulator publishes, with step() where it declines
    (as the node does), gives the same forces, state and counters as step() alone on the
    parsed values, through non-finite, lost, repeated and out-of-order samples, a
    watchdog trip, a restart and another frame id; it takes every steady sample (the next
    stamp, the layout of the last accepted message, finite) and no other."""
    from rail_msgs_py.convert import JointStateParser, JointStateWriter
    rng = np.random.default_rng(8)
    nx = 3
    c = Controller(np.diag([0.6, -0.4, 0.2]), rng.standard_normal((nx, 8)) * 0.1,
                   rng.standard_normal((4, nx)) * 500.0, rng.standard_normal((4, 8)) * 300.0,
                   1000.0, force_limit_n=2000.0, rate_limit_n_per_s=1e6)
    a, b = (ControllerRuntime(c, stale_timeout_s=0.01, ramp_time_s=0.005,
                              compiled_kernels=kernels)
            for _ in range(2))
    w, w_other = (JointStateWriter(MEASUREMENT_CHANNELS, frame_id=f)
                  for f in ('', 'car_body'))
    parser = JointStateParser()
    frame, taken, t, w_last = None, 0, 0.0, None
    for k in range(150):
        t = k * 1e-3 + (0.05 if k >= 80 else 0.0)         # a 50 ms gap: trip, fresh start
        y = rng.standard_normal(8)
        if k % 13 == 5:
            y[k % 8] = np.nan
        stamp = k * 1_000_000
        if k % 17 == 9:
            stamp -= 3_000_000                           # out of order
        elif k % 19 == 7:
            stamp += 2_000_000                           # samples lost
        elif k % 23 == 11:
            stamp -= 1_000_000                           # the last one again
        wk = w_other if 100 <= k < 110 else w
        data = wk.fill_serialized(np.nan_to_num(y), stamp)
        if not np.isfinite(y).all():                    # the writer refuses NaN: patch it
            p0 = JointStateParser()
            p0(data)
            at = p0.frame.at + 8 * (k % 8)
            data = data[:at] + np.float64(np.nan).tobytes() + data[at + 8:]
        if k == 80:
            a.update(t - 1e-3)                           # the watchdog sees the gap
            b.update(t - 1e-3)
        steady = (b.state == WatchdogState.RUNNING and stamp == b.y_stamp_ns + 1_000_000
                  and wk is w_last and np.isfinite(y).all())
        ua = None if frame is None else a.step_frame(data, frame.template, frame.at, t)
        assert (ua is not None) == steady, k
        if ua is not None:
            taken += 1
        else:
            v = parser(data)
            ua = a.step(v.position, v.stamp_ns, t)
            frame = parser.frame if ua is not None else frame
        ub = b.step(parser(data).position, stamp, t)
        w_last = wk if ub is not None else w_last
        assert (ua is None) == (ub is None), k
        if ua is not None:
            np.testing.assert_array_equal(ua, ub)
        np.testing.assert_array_equal(a.xc, b.xc)
        np.testing.assert_array_equal(a.y, b.y)
        assert (a.state, a.y_stamp_ns, a.y_time_s) == (b.state, b.y_stamp_ns, b.y_time_s)
    assert a.rejected == b.rejected and a.rejected['non_finite'] >= 5
    assert (a.updates, a.saturations, a.watchdog_trips) == \
        (b.updates, b.saturations, b.watchdog_trips) and a.watchdog_trips == 1
    assert a.frame_steps == taken > 75 and b.frame_steps == 0


def test_runtime_counts_stalls_of_the_loop():
    rt = ControllerRuntime(_gain_controller())
    rt.accept(np.ones(8), 0, 0.0)
    rt.update(0.0)
    assert not any(rt.record_stall(s) for s in (2e-4, -1e-3, LOOP_STALL_S, float('nan')))
    assert rt.status(0.001)[0] == OK
    assert rt.record_stall(1.0) and rt.record_stall(0.2)
    rt.accept(np.ones(8), 1, 0.001)
    level, msg, vals = rt.status(0.001)
    assert level == WARN and msg == 'the loop stalled (1.000 s at most)'
    assert vals['loop_stalls'] == 2 == vals['window_loop_stalls']
    assert vals['loop_stall_max_s'] == 1.0
    assert vals['loop_stall_total_s'] == pytest.approx(1.2)
    level, msg, vals = rt.status(0.001)                  # the next window: none new
    assert level == OK and vals['window_loop_stalls'] == 0 and vals['loop_stalls'] == 2


def test_runtime_dynamic_update_matches_state_space():
    rng = np.random.default_rng(1)
    Ac = np.diag([0.5, -0.3])
    Bc, Cc, Dc = rng.normal(size=(2, 8)), rng.normal(size=(4, 2)), rng.normal(size=(4, 8))
    c = Controller(Ac, Bc, Cc, Dc, 1000.0, rate_limit_n_per_s=1e12, force_limit_n=1e9)
    rt = ControllerRuntime(c)
    Y = rng.normal(size=(50, 8))
    xc = np.zeros(2)
    for k, y in enumerate(Y):
        u = rt.step(y, k, k * 1e-3)
        np.testing.assert_allclose(u, Cc @ xc + Dc @ y, rtol=1e-13, atol=1e-13)
        xc = Ac @ xc + Bc @ y



def test_runtime_bridge_of_lost_samples_keeps_the_discrete_time_of_the_plant():
    """Realtime, measurement-triggered: samples k=3, 4 lost -> at k=5 two updates on the
    held y[2], then y[5]; the outputs equal the state space run on that held sequence,
    and the counters say so."""
    rng = np.random.default_rng(2)
    Ac = np.array([[0.9, 0.1], [-0.1, 0.8]])
    Bc, Cc, Dc = rng.normal(size=(2, 8)), rng.normal(size=(4, 2)), rng.normal(size=(4, 8))
    c = Controller(Ac, Bc, Cc, Dc, 1000.0, rate_limit_n_per_s=1e12, force_limit_n=1e9)
    rt = ControllerRuntime(c)
    Y = rng.normal(size=(8, 8))
    got = {}
    for k in (0, 1, 2, 5, 6, 7):
        prev_y, prev_stamp = rt.y, rt.y_stamp_ns
        assert rt.accept(Y[k], k * 10 ** 6, k * 1e-3) is None
        if prev_stamp is not None and k * 10 ** 6 - prev_stamp > 10 ** 6:
            rt.bridge(prev_y, (k * 10 ** 6 - prev_stamp) // 10 ** 6 - 1)
        got[k] = rt.update_once().copy()
    held = [Y[0], Y[1], Y[2], Y[2], Y[2], Y[5], Y[6], Y[7]]
    xc = np.zeros(2)
    for k, y in enumerate(held):
        if k in got:
            np.testing.assert_allclose(got[k], Cc @ xc + Dc @ y, rtol=1e-12, atol=1e-12)
        xc = Ac @ xc + Bc @ y
    assert rt.held_samples == 2 and rt.updates == 8
    np.testing.assert_array_equal(rt.y, Y[7])          # the newest stays the newest


def test_runtime_step_sample_bridges_lost_samples_in_realtime_only():
    """The measurement-triggered loop's step: in realtime a gap of n periods since the
    newest accepted stamp is bridged with n - 1 updates on the held measurement (the
    outputs equal the state space run on the held sequence); in lock-step, and for a gap
    longer than max_bridge, each sample is one update; a rejected sample bridges nothing."""
    rng = np.random.default_rng(3)
    Ac = np.array([[0.9, 0.1], [-0.1, 0.8]])
    Bc, Cc, Dc = rng.normal(size=(2, 8)), rng.normal(size=(4, 2)), rng.normal(size=(4, 8))
    c = Controller(Ac, Bc, Cc, Dc, 1000.0, rate_limit_n_per_s=1e12, force_limit_n=1e9)
    Y = rng.normal(size=(40, 8))
    for realtime in (True, False):
        rt = ControllerRuntime(c)
        ks = (0, 1, 2, 5, 6, 7, 7 + rt.max_bridge + 1, 7 + rt.max_bridge + 2)
        got = {k: rt.step_sample(Y[k % 40], k * 10 ** 6, k * 1e-3, realtime).copy()
               for k in ks}
        bad = np.r_[np.nan, np.ones(7)]
        assert rt.step_sample(bad, (ks[-1] + 3) * 10 ** 6, 1.0, realtime) is None
        assert 'non-finite' in rt.last_reject_reason
        held = [Y[0], Y[1], Y[2], Y[2], Y[2], Y[5], Y[6], Y[7]] if realtime else \
            [Y[0], Y[1], Y[2], Y[5], Y[6], Y[7]]
        held += [Y[ks[-2] % 40], Y[ks[-1] % 40]]
        xc = np.zeros(2)
        for k, y in zip(list(ks[:3]) + [None, None] * realtime + list(ks[3:]), held):
            if k is not None:
                np.testing.assert_allclose(got[k], Cc @ xc + Dc @ y, rtol=1e-12, atol=1e-12)
            xc = Ac @ xc + Bc @ y
        assert rt.held_samples == 2 * realtime and rt.updates == len(held)
        assert rt.window_stats()['n_periods'] == (len(ks) - 1) * realtime   # one per sample


def test_runtime_knows_stamps_off_the_sample_grid():
    rt = ControllerRuntime(_gain_controller())
    assert rt.sample_gap(5 * 10 ** 6) == 1 and not rt.off_grid(5 * 10 ** 6)   # none yet
    assert rt.step(np.ones(8), 10 ** 6, 0.0) is not None
    assert rt.sample_gap(2 * 10 ** 6) == 1 and not rt.off_grid(2 * 10 ** 6)
    assert rt.sample_gap(4 * 10 ** 6) == 3 and not rt.off_grid(4 * 10 ** 6)
    assert rt.sample_gap(2_500_000) == 2 and rt.off_grid(2_500_000)         # 1.5 periods
    assert rt.sample_gap(0) == -1 and not rt.off_grid(500_000)              # earlier


def test_channel_order_takes_reordered_names_in_order_and_rejects_others():
    CH = MEASUREMENT_CHANNELS
    rt = ControllerRuntime(_gain_controller())
    order = rt.channel_order
    v = np.arange(8.0)
    names = tuple(list(CH))                       # equal to the channels, another tuple
    assert rt.in_channel_order(names, v) is v and order.in_order(names)
    assert not order.in_order(tuple(list(CH)))     # known by identity
    assert rt.in_channel_order(tuple(list(CH)), v) is v
    swapped = (CH[1], CH[0]) + CH[2:]
    np.testing.assert_array_equal(rt.in_channel_order(swapped, v), v[[1, 0, 2, 3, 4, 5, 6, 7]])
    assert not order.in_order(swapped)
    assert rt.in_channel_order(CH, v[:7]) is not None   # the values' count: accept() checks
    assert rt.in_channel_order(CH[:7], v[:7]) is None
    assert rt.last_reject_reason == 'measurement has 7 values for 7 names, expected 8'
    renamed = ('acc_front_righ2',) + CH[1:]
    assert rt.in_channel_order(renamed, v) is None
    assert rt.last_reject_reason == f'measurement channels {list(renamed)}'
    assert rt.rejected == {'wrong_length': 1, 'wrong_channels': 1}


def test_parameter_schemas_check_values_with_reasons():
    """The controller's and the simulator's schemas: every parameter described, the
    defaults pass the checks, and a refused value is refused with its reason."""
    for schema in (SIM_SCHEMA, CTL_SCHEMA):
        assert all(p.description for p in schema)
        assert schema.validate_all({}) == schema.defaults()
    assert CTL_SCHEMA.validate('trigger', 'sometimes') == (
        "trigger must be one of 'measurement' or 'timer', got 'sometimes'")
    assert 'outside 0.05 .. 60' in CTL_SCHEMA.validate('diagnostics_period_s', 0.01)
    assert CTL_SCHEMA.validate('controller_file', 3) == 'controller_file must be a string, got 3'
    assert CTL_SCHEMA.validate('rt_priority', 2.5) == 'rt_priority must be an integer, got 2.5'
    assert 'finite' in CTL_SCHEMA.validate('stale_timeout_s', math.nan)
    # the file and its limits are read at configure: settable while the controller is not
    # active; everything else is read-only
    assert all(p.read_only == (p.name not in CTL_RECONFIGURABLE) for p in CTL_SCHEMA)
    assert {p.name for p in SIM_SCHEMA if not p.read_only} == {
        'force_limit_n', 'rate_limit_n_per_s', 'acc_noise_std', 'defl_noise_std',
        'command_timeout_s', 'publish_preview', 'publish_comfort'}
    scenario = SIM_SCHEMA.validate('scenario', 'bogus')
    assert scenario == "scenario must be one of 'passive', 'scenario1' or 'scenario3', got 'bogus'"
    with pytest.raises(TypeError, match='range'):
        Param('x', 'text', 'a string with a range', range=(0, 1))
    with pytest.raises(ValueError, match='no description'):
        Param('x', 1.0, '')


def test_executor_choice_and_realtime_priority_are_validated(monkeypatch):
    from rail_msgs_py import executor as ex
    monkeypatch.setenv('RAIL_EXECUTOR', 'bogus')
    with pytest.raises(ValueError, match='RAIL_EXECUTOR'):
        ex.executor_kind()
    monkeypatch.setenv('RAIL_EXECUTOR', 'single')
    assert ex.executor_kind() == 'single'
    assert ex.executor_kind('events') == 'events'
    assert ex.set_realtime_priority(0) is False           # off: scheduler untouched
    with pytest.raises(ValueError, match='rt_priority'):
        ex.set_realtime_priority(100)


def test_cpu_lists_are_read_as_taskset_writes_them():
    from rail_msgs_py.executor import parse_cpu_list, set_cpu_affinity
    assert parse_cpu_list('') == [] and parse_cpu_list('  ') == []
    assert parse_cpu_list('1') == [1]
    assert parse_cpu_list('0,2-3') == [0, 2, 3]
    assert parse_cpu_list(' 3 , 1-2,2 ') == [1, 2, 3]
    for bad in ('a', '3-1', '-1', '1-', ',', '1.5', '0x1', '1 2'):
        with pytest.raises(ValueError, match='cpu_affinity'):
            parse_cpu_list(bad)
    with pytest.raises(ValueError, match='must be a string'):
        parse_cpu_list(1)
    assert set_cpu_affinity('') == []                     # off: nothing pinned
    beyond = max(os.sched_getaffinity(0)) + 1             # never usable, on any machine
    with pytest.raises(ValueError, match=f"CPU {beyond} not usable here"):
        set_cpu_affinity(f'0-{beyond}')


def test_cpu_affinity_pins_every_thread_and_those_started_later():
    """Threads that exist (the middleware's) and one started after (inheriting): all on
    the CPU asked for (on a one-CPU machine this cannot fail; CI has two)."""
    cpu = max(os.sched_getaffinity(0))
    code = textwrap.dedent('''
        import os, sys, threading
        from rail_msgs_py.executor import set_cpu_affinity
        ev = threading.Event()
        ts = [threading.Thread(target=ev.wait) for _ in range(3)]
        ts[0].start(); ts[1].start()
        assert set_cpu_affinity(sys.argv[1]) == [int(sys.argv[1])]
        ts[2].start()
        masks = [sorted(os.sched_getaffinity(int(t))) for t in os.listdir('/proc/self/task')]
        ev.set()
        print(len(masks), sorted(set(map(tuple, masks))))
    ''')
    r = subprocess.run([sys.executable, '-c', code, str(cpu)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    n, masks = r.stdout.split(None, 1)
    assert int(n) >= 4 and masks.strip() == f'[({cpu},)]', r.stdout   # + library threads


# ============================================================== real nodes over DDS
ros = pytest.mark.ros
DOMAIN = str(domain_for(__name__))
ENV = dict(os.environ, ROS_DOMAIN_ID=DOMAIN, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
           RMW_IMPLEMENTATION=os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp'),
           PYTHONUNBUFFERED='1')
SIM = [sys.executable, '-m', 'rail_sim_node.sim_node', '--ros-args']
CTL = [sys.executable, '-m', 'rail_controller_node.controller_node', '--ros-args']
TEST_GAIN = -1500.0
N_LOCKSTEP = 300


def _args(**params):
    out = []
    for k, v in params.items():
        out += ['-p', f'{k}:={v}']
    return out


class Proc:
    """A node subprocess that is always stopped (by its pid) at the end."""

    def __init__(self, cmd, tmp: Path, name: str, env: Optional[dict] = None):
        self.name = name
        self.log = open(tmp / f'{name}.log', 'w+')
        self.p = subprocess.Popen(cmd, env=ENV if env is None else env, stdout=self.log,
                                  stderr=subprocess.STDOUT, start_new_session=True)
        RUNNING.append(self.p)

    def stop(self, sig=signal.SIGINT, timeout=5.0) -> int:
        for s in (sig, signal.SIGKILL):
            if self.p.poll() is None:
                self.p.send_signal(s)
                try:
                    self.p.wait(timeout)
                except subprocess.TimeoutExpired:
                    pass
        return self.p.wait()

    def output(self) -> str:
        self.log.flush()
        self.log.seek(0)
        return self.log.read()


def _probe(name):
    """The test's own rclpy context and node on this module's domain: ``(node,
    spin_until, close)``."""
    os.environ['ROS_DOMAIN_ID'] = DOMAIN
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    import rclpy
    from rail_msgs_py.executor import make_executor
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node(name, context=ctx)
    ex = make_executor(context=ctx)      # the nodes' own executor: keeps up with 2 x 1 kHz
    ex.add_node(node)

    def spin_until(cond, timeout):
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.01)
            if cond():
                return True
        return cond()

    def close():
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    return node, spin_until, close


@pytest.fixture(scope='module')
def ros_ctx():
    node, spin_until, close = _probe('rail_test_probe')
    yield node, spin_until
    close()


@pytest.fixture
def kill_probe():
    """A probe of its own for a test that SIGKILLs a node: Fast DDS's shared-memory
    transport can leave the survivors' reception stalled for seconds after a peer dies
    holding one of its locks, which must not spill into the module's other tests."""
    node, spin_until, close = _probe('rail_test_kill_probe')
    yield node, spin_until
    close()


@pytest.fixture
def procs(tmp_path):
    started = []

    def start(cmd, name):
        p = Proc(cmd, tmp_path, name)
        started.append(p)
        return p
    yield start
    for p in started:
        p.stop()


def _collector(node, topic, mode, field):
    from sensor_msgs.msg import JointState
    from rail_msgs_py.qos import qos_for
    got = []

    def cb(msg):
        got.append((msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec,
                    np.array(getattr(msg, field), dtype=float)))
    sub = node.create_subscription(JointState, topic, cb, qos_for(topic, mode))
    return got, sub


def _diag_collector(node, name_prefix):
    from diagnostic_msgs.msg import DiagnosticArray
    got = []

    def cb(msg):
        for st in msg.status:
            if st.name.startswith(name_prefix):
                got.append((st.level[0] if isinstance(st.level, bytes) else int(st.level),
                            st.message, {kv.key: kv.value for kv in st.values}))
    sub = node.create_subscription(DiagnosticArray, '/diagnostics', cb, 10)
    return got, sub


def _lockstep_run(ros_ctx, procs, ctl_file):
    """A lock-step run of N_LOCKSTEP samples (no run-in) of the simulator and a controller
    node on ``ctl_file``: the measurements, the commands and the plant's applied forces per
    sample, de-duplicated (a re-sent sample is identical) and ordered by stamp."""
    node, spin_until = ros_ctx
    ys, s1 = _collector(node, tp.MEASUREMENTS, 'lockstep', 'position')
    us, s2 = _collector(node, tp.ACTUATOR_FORCES_STAMPED, 'lockstep', 'effort')
    fs, s3 = _collector(node, tp.PLANT_FORCES, 'lockstep', 'effort')
    procs(CTL + _args(controller_file=ctl_file, mode='lockstep'), 'ctl')
    # our command subscription must be matched before the first command goes out (the sim
    # only waits for its own measurement subscribers), else stamp 0 is lost to this test
    assert spin_until(lambda: node.count_publishers(tp.ACTUATOR_FORCES_STAMPED) >= 1, 20)
    spin_until(lambda: False, 0.3)
    sim = procs(SIM + _args(mode='lockstep', duration_s=N_LOCKSTEP / 1000.0, run_in_s=0.0,
                            min_subscribers=2, start_settle_s=0.3), 'sim')
    assert spin_until(lambda: len(us) >= N_LOCKSTEP and sim.p.poll() is not None, 60), \
        f'lock-step run incomplete: {len(ys)} y, {len(us)} u\n{sim.output()}'
    spin_until(lambda: False, 0.2)
    for s in (s1, s2, s3):
        node.destroy_subscription(s)
    assert sim.p.returncode == 0, sim.output()
    Y, U, F = dict(ys), dict(us), dict(fs)
    stamps = sorted(Y)
    assert stamps == [k * 10 ** 6 for k in range(N_LOCKSTEP)]
    return tuple(np.array([d[s] for s in stamps]) for d in (Y, U, F))


@ros
def test_lockstep_through_ros_equals_offline_closed_loop(ros_ctx, procs, tmp_path):
    ctl_file = save_controller(_gain_controller(TEST_GAIN), tmp_path / 'gain.json')
    Y, U, F = _lockstep_run(ros_ctx, procs, ctl_file)
    # offline: the same discrete plant and controller, closed by rail_core.sim.simulation
    p = defaults()
    plant, feed, _ = build_plant(p)
    W = np.array([feed.w(k) for k in range(N_LOCKSTEP)])
    ctl = load_controller(ctl_file)
    cl = closed_loop(plant.dmodel, ctl.as_statespace(), list(MEASURED))
    out = list(MEASURED) + list(ACTS) + [f'applied_{a}' for a in ACTS]
    ref = simulate(cl, w=W, outputs=out).y
    assert np.max(np.abs(U)) > 10.0                     # the controller really acts
    for name, got, want in (('y', Y, ref[:, :8]), ('u', U, ref[:, 8:12]),
                            ('F', F, ref[:, 12:16])):
        scale = np.max(np.abs(want), axis=0)
        err = np.max(np.abs(got - want), axis=0) / scale
        print(f'lock-step vs offline, {name}: max relative error {err.max():.2e}')
        assert np.all(err < 1e-9), f'{name}: relative error {err}'


def _windup_controller(g=TEST_GAIN, force_limit_n=37e3):
    """The gain controller plus four filter states of the accelerations it feeds back, with
    an anti-windup on them (stable at the limits: Ac - Ec Cc = 0.85 I)."""
    Dc = _gain_controller(g).Dc
    Bc = np.zeros((4, 8))
    for j, i in enumerate((0, 1, 4, 5)):
        Bc[j, i] = 0.05
    return Controller(0.95 * np.eye(4), Bc, 0.5 * g * np.eye(4), Dc, 1000.0,
                      force_limit_n=force_limit_n, Ec=0.2 / g * np.eye(4))


@ros
def test_lockstep_with_the_limits_cutting_equals_the_offline_limited_loop(ros_ctx, procs,
                                                                          tmp_path):
    """A controller with states and an anti-windup, its force limit well inside what it
    asks for: the lock-step run through ROS is the offline limited loop
    (rail_core.sim.limited) sample for sample, the anti-windup included."""
    p = defaults()
    plant, feed, _ = build_plant(p)
    W = np.array([feed.w(k) for k in range(N_LOCKSTEP)])
    out = list(MEASURED) + [f'applied_{a}' for a in ACTS]
    free = _windup_controller()
    _, U0, _ = simulate_limited(plant.dmodel, free.as_statespace(), list(MEASURED), W, np.inf,
                                np.inf, out)
    ctl = _windup_controller(force_limit_n=0.4 * float(np.abs(U0).max()))
    ctl_file = save_controller(ctl, tmp_path / 'windup.json')
    ref_y, ref_u, n_sat = simulate_limited(plant.dmodel, ctl.as_statespace(), list(MEASURED),
                                           W, ctl.force_limit_n, ctl.rate_limit_n_per_s, out)
    _, plain_u, _ = simulate_limited(plant.dmodel, ctl.as_statespace().with_(meta={}),
                                     list(MEASURED), W, ctl.force_limit_n,
                                     ctl.rate_limit_n_per_s, out)
    assert n_sat > N_LOCKSTEP // 10                  # the limit cuts the command often
    assert np.abs(plain_u - ref_u).max() > 1e-3 * np.abs(ref_u).max()   # and Ec matters
    Y, U, _ = _lockstep_run(ros_ctx, procs, ctl_file)
    for name, got, want in (('y', Y, ref_y[:, :8]), ('u', U, ref_u)):
        err = np.max(np.abs(got - want), axis=0) / np.max(np.abs(want), axis=0)
        assert np.all(err < 1e-9), f'{name}: relative error {err}'


@ros
def test_lockstep_waits_for_its_named_readers_not_for_a_count(ros_ctx, procs, tmp_path):
    """The reader count is met by any reader: this test's own subscriber and the controller
    make two at once, before the simulator's named reader (the recorder, in a launcher run)
    subscribed. The simulator does not start until a node of that name subscribes, and
    that node then gets every sample from sample 0."""
    import rclpy
    from sensor_msgs.msg import JointState
    from rail_msgs_py.qos import qos_for
    node, spin_until = ros_ctx
    ctl_file = save_controller(_gain_controller(TEST_GAIN), tmp_path / 'gain.json')
    ys, s1 = _collector(node, tp.MEASUREMENTS, 'lockstep', 'position')  # a stray reader
    procs(CTL + _args(controller_file=ctl_file, mode='lockstep'), 'ctl')
    assert spin_until(lambda: node.count_publishers(tp.ACTUATOR_FORCES_STAMPED) >= 1, 20)
    n = 50
    sim = procs(SIM + _args(mode='lockstep', duration_s=n / 1000.0, run_in_s=0.0,
                            min_subscribers=2, start_settle_s=0.3,
                            lockstep_readers="['/rail_late_reader']"), 'sim')
    late = None
    try:
        assert spin_until(lambda: node.count_publishers(tp.MEASUREMENTS) >= 1, 60), \
            sim.output()
        assert spin_until(lambda: node.count_subscribers(tp.MEASUREMENTS) >= 2, 20)
        spin_until(lambda: False, 1.5)          # count met for 1.5 s: still no sample
        assert not ys and sim.p.poll() is None, sim.output()
        got = []
        late = rclpy.create_node('rail_late_reader', context=node.context)
        late.create_subscription(
            JointState, tp.MEASUREMENTS,
            lambda m: got.append(m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec),
            qos_for(tp.MEASUREMENTS, 'lockstep'))
        node.executor.add_node(late)
        assert spin_until(lambda: sim.p.poll() is not None and len(set(got)) >= n, 60), \
            f'{len(set(got))} samples\n{sim.output()}'
    finally:
        node.destroy_subscription(s1)
        if late is not None:
            node.executor.remove_node(late)
            late.destroy_node()
    assert sim.p.returncode == 0, sim.output()
    assert sorted(set(got)) == [k * 10 ** 6 for k in range(n)]
    assert 'lock-step start: 3 measurement subscriber(s)' in sim.output(), sim.output()


@ros
def test_a_scheduled_controller_runs_the_design_for_the_published_speed(ros_ctx, procs,
                                                                        tmp_path):
    """A speed-scheduled controller file (gains -800 at 80 km/h, -2400 at 200 km/h) with the
    simulator at 120 km/h: the controller takes the speed from /rail/vehicle_speed before
    it answers the first sample, so the lock-step run equals the offline closed loop with
    the design interpolated for 120 km/h (gain -1200), not the file's top-level one."""
    from rail_core.control.controller_file import scheduled_controller
    node, spin_until = ros_ctx
    sched = scheduled_controller({80.0: _gain_controller(-800.0),
                                  200.0: _gain_controller(-2400.0)})
    ctl_file = save_controller(sched, tmp_path / 'scheduled.json')
    us, s2 = _collector(node, tp.ACTUATOR_FORCES_STAMPED, 'lockstep', 'effort')
    diag, s3 = _diag_collector(node, 'rail_controller')
    ctl = procs(CTL + _args(controller_file=ctl_file, mode='lockstep',
                            diagnostics_period_s=0.2), 'ctl')
    assert spin_until(lambda: node.count_publishers(tp.ACTUATOR_FORCES_STAMPED) >= 1, 20)
    spin_until(lambda: False, 0.3)
    n = 200
    sim = procs(SIM + _args(mode='lockstep', duration_s=n / 1000.0, run_in_s=0.0,
                            speed_kmh=120.0, min_subscribers=1, start_settle_s=0.3), 'sim')
    assert spin_until(lambda: len(us) >= n and sim.p.poll() is not None, 60), \
        (sim.output()[-2000:], ctl.output()[-2000:], diag[-1:])
    assert spin_until(lambda: any(d[2].get('speed_source') == tp.VEHICLE_SPEED and
                                  d[2].get('schedule_speed_kmh') == '120' for d in diag), 10), \
        diag[-1:]
    # a forged speed (NaN, then another channel) is refused and counted, the node lives on
    from sensor_msgs.msg import JointState
    from rail_msgs_py.qos import qos_for
    pub = node.create_publisher(JointState, tp.VEHICLE_SPEED, qos_for(tp.VEHICLE_SPEED))
    assert spin_until(lambda: pub.get_subscription_count() >= 1, 10)
    # one at a time: the topic keeps the last message only, a second one sent at once can
    # replace the first before it is delivered
    for n_rejected, forged in ((1, JointState(name=['vehicle_speed'], velocity=[float('nan')])),
                               (2, JointState(name=['speed'], velocity=[33.0]))):
        pub.publish(forged)
        assert spin_until(lambda: any(d[2].get('speed_rejected') == str(n_rejected)
                                      for d in diag), 10), diag[-1:]
    assert ctl.p.poll() is None and diag[-1][2]['schedule_speed_kmh'] == '120'
    assert 'vehicle speed rejected' in ctl.output()
    node.destroy_publisher(pub)
    for sub in (s2, s3):
        node.destroy_subscription(sub)
    assert sim.p.returncode == 0, sim.output()
    U = dict(us)
    U = np.array([U[k * 10 ** 6] for k in range(n)])
    p = defaults()
    p['speed_kmh'] = 120.0
    plant, feed, _ = build_plant(p)
    W = np.array([feed.w(k) for k in range(n)])
    out = list(ACTS)
    for gain, ctl in ((-1200.0, sched.at_speed(120.0)), (-2400.0, sched)):
        cl = closed_loop(plant.dmodel, ctl.as_statespace(), list(MEASURED))
        ref = simulate(cl, w=W, outputs=out).y
        err = np.max(np.abs(U - ref)) / np.max(np.abs(ref))
        if gain == -1200.0:
            assert err < 1e-9, f'not the 120 km/h design: relative error {err:.2e}'
        else:
            assert err > 0.1, 'the top-level design gives other forces'


@ros
def test_controller_rejects_nan_wrong_length_and_malformed_bytes_and_counts_them(ros_ctx, procs,
                                                                               tmp_path):
    from sensor_msgs.msg import JointState
    from rail_msgs_py.qos import qos_for
    from std_msgs.msg import Float64MultiArray
    node, spin_until = ros_ctx
    ctl_file = save_controller(_gain_controller(TEST_GAIN), tmp_path / 'gain.json')
    us, s1 = _collector(node, tp.ACTUATOR_FORCES_STAMPED, 'lockstep', 'effort')
    diag, s2 = _diag_collector(node, 'rail_controller')
    plain = []                  # the forward command: published since this test listens
    s4 = node.create_subscription(Float64MultiArray, tp.ACTUATOR_FORCES,
                                  lambda m: plain.append(np.array(m.data)),
                                  qos_for(tp.ACTUATOR_FORCES, 'lockstep'))
    pub = node.create_publisher(JointState, tp.MEASUREMENTS, qos_for(tp.MEASUREMENTS,
                                                                     'lockstep'))
    procs(CTL + _args(controller_file=ctl_file, mode='lockstep',
                      diagnostics_period_s=0.2), 'ctl')
    assert spin_until(lambda: pub.get_subscription_count() >= 1 and
                      node.count_subscribers(tp.MEASUREMENTS) >= 1 and
                      node.count_publishers(tp.ACTUATOR_FORCES) >= 1, 20)
    spin_until(lambda: False, 0.5)

    def send(k, values, names=MEASUREMENT_CHANNELS):
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = 0, k * 10 ** 6
        m.name = list(names)
        m.position = [float(v) for v in values]
        pub.publish(m)
    good = np.linspace(0.1, 0.8, 8)
    good[[2, 3, 6, 7]] *= 0.1                            # deflections (m) within the stroke
    send(1, good)
    send(2, np.r_[np.nan, good[1:]])
    send(3, good[:7], MEASUREMENT_CHANNELS[:7])          # wrong length
    send(4, np.r_[good[:7], np.inf])
    from rclpy.serialization import serialize_message
    m = JointState(name=list(MEASUREMENT_CHANNELS), position=[float(v) for v in good])
    m.header.stamp.nanosec = 4_500_000
    pub.publish(serialize_message(m)[:60])               # truncated CDR bytes
    send(5, 2 * good)
    assert spin_until(lambda: len(us) >= 2 and any(
        d[2].get('rejected_total') == '4' for d in diag), 15), (us, diag[-1:])
    stamps = [s for s, _ in us]
    assert stamps == [1 * 10 ** 6, 5 * 10 ** 6]          # bad samples never answered
    assert all(np.all(np.isfinite(u)) for _, u in us)
    np.testing.assert_allclose(us[0][1], TEST_GAIN * good[[0, 1, 4, 5]], rtol=1e-12)
    last = [d for d in diag if d[2].get('rejected_total') == '4'][-1]
    assert last[2]['rejected_non_finite'] == '2' and last[2]['rejected_wrong_length'] == '1'
    assert last[2]['rejected_malformed'] == '1'
    assert last[2]['forward_command_subscribers'] == '1'
    assert spin_until(lambda: len(plain) >= 2, 5)
    np.testing.assert_array_equal(np.array(plain), np.array([u for _, u in us]))
    for s in (s1, s2, s4):
        node.destroy_subscription(s)
    node.destroy_publisher(pub)


@ros
def test_controller_reads_the_steady_stream_in_one_call_and_checks_everything_else(
        ros_ctx, procs, tmp_path):
    """The controller takes the steady stream (the simulator's exact CDR: the next stamp,
    the layout of the last accepted message) through the compiled read (frame_steps on
    /diagnostics), and a message of another layout still goes through every check: wrong
    channel names are rejected, reordered ones taken in order, and the stream after them
    is read in one call again."""
    from sensor_msgs.msg import JointState
    CH = MEASUREMENT_CHANNELS
    from rail_msgs_py.convert import JointStateWriter
    from rail_msgs_py.qos import qos_for
    node, spin_until = ros_ctx
    ctl_file = save_controller(_gain_controller(TEST_GAIN), tmp_path / 'gain.json')
    us, s1 = _collector(node, tp.ACTUATOR_FORCES_STAMPED, 'lockstep', 'effort')
    diag, s2 = _diag_collector(node, 'rail_controller')
    pub = node.create_publisher(JointState, tp.MEASUREMENTS, qos_for(tp.MEASUREMENTS,
                                                                     'lockstep'))
    procs(CTL + _args(controller_file=ctl_file, mode='lockstep',
                      diagnostics_period_s=0.2), 'ctl')
    assert spin_until(lambda: pub.get_subscription_count() >= 1 and
                      node.count_publishers(tp.ACTUATOR_FORCES_STAMPED) >= 1, 20)
    spin_until(lambda: False, 0.5)
    renamed = ('acc_front_righ2',) + CH[1:]              # same length, one name wrong
    swapped = (CH[1], CH[0]) + CH[2:]
    writers = {n: JointStateWriter(n) for n in (CH, renamed, swapped)}
    rng = np.random.default_rng(4)
    want = []

    def send(k, names=CH, answered=True):
        y = 0.2 * rng.standard_normal(8)                # within the force limit
        y[[2, 3, 6, 7]] *= 0.1                          # deflections (m) within the stroke
        v = y[[1, 0, 2, 3, 4, 5, 6, 7]] if names is swapped else y
        pub.publish(writers[names].fill_serialized(v, k * 10 ** 6))
        if answered:
            want.append((k * 10 ** 6, TEST_GAIN * y[[0, 1, 4, 5]]))
            assert spin_until(lambda: len(us) >= len(want), 10), (k, us[-1:])
        else:
            spin_until(lambda: False, 0.1)
    for k in range(1, 11):
        send(k)
    send(11, renamed, answered=False)
    send(11)
    send(12, swapped)
    send(13, swapped)                                   # taken in order again, not as is
    for k in range(14, 22):
        send(k)
    assert spin_until(lambda: any(d[2].get('updates') == '21' for d in diag), 10), diag[-1:]
    assert [s for s, _ in us] == [s for s, _ in want]
    for (_, got), (_, exp) in zip(us, want):
        np.testing.assert_allclose(got, exp, rtol=1e-12)
    last = [d for d in diag if d[2].get('updates') == '21'][-1][2]
    assert last['rejected_wrong_channels'] == '1' and last['rejected_total'] == '1'
    # read in one call: 2-10, 11, 15-21 (1, 12, 13 and 14 follow another layout)
    assert last['frame_steps'] == '17', last
    for s in (s1, s2):
        node.destroy_subscription(s)
    node.destroy_publisher(pub)


def _start_realtime_loop(procs, tmp_path, node, spin_until, trigger='measurement'):
    ctl_file = save_controller(_gain_controller(TEST_GAIN), tmp_path / 'gain.json')
    us, s1 = _collector(node, tp.ACTUATOR_FORCES_STAMPED, 'realtime', 'effort')
    fs, s2 = _collector(node, tp.PLANT_FORCES, 'realtime', 'effort')
    ctl = procs(CTL + _args(controller_file=ctl_file, mode='realtime', trigger=trigger,
                            diagnostics_period_s=0.2), 'ctl')
    sim = procs(SIM + _args(mode='realtime', track_scale=3.0), 'sim')
    assert spin_until(lambda: len(fs) > 200 and np.max(np.abs(fs[-1][1])) > 1.0 and
                      len(us) > 50 and np.max(np.abs(us[-1][1])) > 0, 40), \
        f'no active loop: {len(us)} u, {len(fs)} F\n{sim.output()}\n{ctl.output()}'
    return ctl, sim, us, fs, (s1, s2)


@ros
@pytest.mark.parametrize('trigger', ['measurement', 'timer'])
def test_measurement_stream_stops_controller_ramps_to_zero_and_reports_error(
        kill_probe, procs, tmp_path, trigger):
    node, spin_until = kill_probe
    ctl, sim, us, fs, subs = _start_realtime_loop(procs, tmp_path, node, spin_until, trigger)
    diag, s3 = _diag_collector(node, 'rail_controller')
    assert np.max(np.abs(us[-1][1])) > 0
    log_at_kill = len(ctl.output())     # a trip logged before the kill is not this one
    sim.stop(signal.SIGKILL)                             # simulator dies
    t_kill = time.monotonic()
    n0 = len(us)
    # The controller's own account first (its log: no DDS between it and this test): the
    # age of its newest measurement when the forces reached zero, stale 50 ms + ramp 20 ms
    # + up to a watchdog period of 10 ms. It can include stalls of its loop in the
    # transport: Fast DDS's shared-memory transport waits 1 s (a compiled-in interprocess
    # lock timeout) on a lock the killed process held, so the controller's loop can stall
    # for a second or more, mostly in its publish, its watchdog unable to run meanwhile.
    # It counts its stalls; the bound allows for them.
    line = re.compile(r'forces at zero ([0-9.]+) s after the newest measurement '
                      r'\(loop stalls so far: (\d+), ([0-9.]+) s\)')
    assert wait_for(lambda: line.search(ctl.output(), log_at_kill), 10), ctl.output()[-2000:]
    age, n_stalls, stalled = line.search(ctl.output(), log_at_kill).groups()
    age, stalled = float(age), float(stalled)
    print(f'forces at zero {age * 1e3:.0f} ms after the last measurement (the controller\'s '
          f'log; {n_stalls} stalls of its loop, {stalled:.3f} s)')
    assert 0.069 <= age < 0.5 + stalled                  # never before stale + ramp
    # what the rest of the system sees over DDS: zero forces and the ERROR diagnostic
    # (this probe's reception can stall too after the kill, for many seconds, hence the
    # generous waits)
    assert spin_until(lambda: len(us) > n0 + 5 and np.all(us[-1][1] == 0.0), 30), us[-3:]
    t_zero = time.monotonic() - t_kill
    assert spin_until(lambda: any(d[0] == ERROR and d[2].get('stale_to_zero_s')
                                  for d in diag), 30), diag[-1:]
    err = [d for d in diag if d[0] == ERROR and d[2].get('stale_to_zero_s')][-1]
    assert 'stale' in err[1] and err[2]['watchdog'] == 'stale'
    assert int(err[2]['watchdog_trips']) >= 1
    # the diagnostic reports the last trip's figure, one the log gave (a run may trip
    # twice, each trip logged)
    logged = [float(m[0]) for m in line.findall(ctl.output())]
    assert min(abs(float(err[2]['stale_to_zero_s']) - x) for x in logged) < 1e-3, logged
    print(f'zero forces observed by {t_zero * 1e3:.0f} ms after the simulator was killed '
          f'(the probe spun only once the log line was there)')
    for s in (*subs, s3):
        node.destroy_subscription(s)


@ros
def test_controller_killed_actuators_go_passive(kill_probe, procs, tmp_path):
    node, spin_until = kill_probe
    ctl, sim, us, fs, subs = _start_realtime_loop(procs, tmp_path, node, spin_until)
    diag, s3 = _diag_collector(node, 'rail_sim')
    ctl.stop(signal.SIGKILL)
    n0 = len(fs)
    assert spin_until(lambda: len(fs) > n0 + 300 and
                      np.max(np.abs(fs[-1][1])) < 1e-3, 10), fs[-1]
    assert spin_until(lambda: any(d[0] == ERROR and 'stale' in d[1] for d in diag), 5), \
        diag[-1:]
    d = [d for d in diag if d[0] == ERROR][-1]
    assert int(d[2]['stale_events']) >= 1 and int(d[2]['passive_steps']) > 0
    for s in (*subs, s3):
        node.destroy_subscription(s)


@ros
@pytest.mark.parametrize('content, needle', [
    ('{"format": "rail-controller", "version": 1, "rate_hz": 1000, "Ac": [[0.5', 'not valid JSON'),
    (None, 'no such controller file'),
    ('{"format": "rail-controller", "version": 1, "rate_hz": 1000, "Ac": [], "Bc": [], '
     '"Cc": [], "Dc": [[1, 2]], "input_names": ["a"], "output_names": ["b"]}', 'shape'),
])
def test_bad_controller_file_exits_nonzero_with_reason(tmp_path, content, needle):
    path = tmp_path / 'ctl.json'
    if content is not None:
        path.write_text(content)
    r = subprocess.run(CTL + _args(controller_file=path), env=ENV, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode != 0
    assert 'controller_node: error:' in r.stderr and needle in r.stderr, r.stderr


@ros
def test_realtime_sim_never_publishes_a_sample_before_it_is_due(tmp_path):
    """Sample k is due at t0 + k dt (t0 = the timer's phase): a late tick publishes the
    overdue samples, but no sample leaves before it is due (no timing assertion: this
    holds on any machine if the catch-up logic is right; an off-by-one would publish a
    sample a period early, rounding the due count up to half a period early)."""
    log = tmp_path / 'sim_timing.npz'
    r = subprocess.run(SIM + _args(mode='realtime', duration_s=0.4, run_in_s=0.0,
                                   timing_log=log),
                       env=ENV, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    d = np.load(log)
    k, t = d['pub_log'][:, 0], d['pub_log'][:, 1]
    assert k[0] == 0 and np.all(np.diff(k) == 1) and k[-1] >= 399   # every sample, in order
    early = (k - 0.021) * 1e-3 - (t - float(d['clock_t0']))   # 0.02 dt: float tolerance
    assert np.all(early <= 0), np.max(early)

@ros
def test_bad_trigger_parameter_exits_nonzero_with_reason(tmp_path):
    ctl_file = save_controller(_gain_controller(TEST_GAIN), tmp_path / 'gain.json')
    r = subprocess.run(CTL + _args(controller_file=ctl_file, trigger='sometimes'), env=ENV,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert 'controller_node: error:' in r.stderr and "'measurement' or 'timer'" in r.stderr, \
        r.stderr


_KIND_TYPES = {'bool': 1, 'integer': 2, 'double': 3, 'string': 4, 'string_array': 9}


def _declared_parameters(node, spin_until, name):
    """``(client, {parameter: (descriptor, value)})`` of what the node ``name`` (another
    process) declares, through its parameter services."""
    from rclpy.parameter import parameter_value_to_python
    from rclpy.parameter_client import AsyncParameterClient
    client = AsyncParameterClient(node, name)
    assert spin_until(client.services_are_ready, 60), f'no parameter services of {name}'

    def call(request):
        # The services' readiness says the request's way is matched, not yet the reply's:
        # a request sent in between gets no answer, so an
        # unanswered one is sent again (these requests only read).
        for _ in range(6):
            future = request()
            if spin_until(future.done, 15):
                return future.result()
        raise AssertionError(f'{name}: no answer from its parameter services in 6 tries')
    names = list(call(client.list_parameters).result.names)
    descriptors = call(lambda: client.describe_parameters(names)).descriptors
    values = call(lambda: client.get_parameters(names)).values
    return client, {n: (d, parameter_value_to_python(v))
                    for n, d, v in zip(names, descriptors, values)}


@ros
@pytest.mark.parametrize('who', ['sim', 'controller'])
def test_nodes_declare_exactly_their_schema_and_check_every_value(ros_ctx, procs, tmp_path,
                                                                  who):
    """The running node declares its schema and nothing else (besides what rclpy declares
    on every node, use_sim_time): names, types, descriptions, read-only flags, ranges and
    choices. The values given at start are taken (an integer for a double as that number)
    and a misspelt one is warned about; a set at run time is checked at the door: refused with
    the reason for a read-only parameter, a value out of range or of the wrong type,
    taken otherwise (an integer for a double again)."""
    from rclpy.parameter import Parameter
    node, spin_until = ros_ctx
    ctl_file = save_controller(_gain_controller(TEST_GAIN), tmp_path / 'gain.json')
    schema, given, typo, cmd = {
        'sim': (SIM_SCHEMA, {'mode': 'lockstep', 'start_timeout_s': 600.0, 'speed_kmh': 160},
                ('speed_km', 'speed_kmh'), SIM),
        'controller': (CTL_SCHEMA, {'controller_file': str(ctl_file), 'mode': 'lockstep',
                                    'stale_timeout_s': 1, 'ramp_time_s': 0},
                       ('ramp_time', 'ramp_time_s'), CTL)}[who]
    name = f'schema_{who}_{os.getpid()}'        # the graph may still list earlier nodes
    proc = procs(cmd + _args(**given, **{typo[0]: 1.5}) + ['-r', f'__node:={name}'], who)
    client, declared = _declared_parameters(node, spin_until, name)
    rclpys_own = set(node.list_parameters([], 0).names)    # of the probe, a plain Node
    assert set(declared) == set(schema.names) | rclpys_own, proc.output()
    want = dict(schema.defaults(), **given)
    for p in schema:
        d, value = declared[p.name]
        assert d.type == _KIND_TYPES[p.kind] and d.read_only == p.read_only, p.name
        assert d.description == p.description != '', p.name
        assert d.additional_constraints == (f'one of {list(p.choices)}' if p.choices else '')
        ranges = [(r.from_value, r.to_value) for r in (*d.integer_range,
                                                        *d.floating_point_range)]
        assert ranges == ([p.range] if p.range else []), p.name
        if p.kind == 'string_array':                    # a list over the services
            assert value == list(want[p.name]) and type(value) is list, (p.name, value)
        else:
            assert value == want[p.name] and type(value) is type(p.default), (p.name, value)
    assert f"parameter '{typo[0]}' is given but {name} has no such parameter: ignored " \
        f"(did you mean '{typo[1]}'?)" in proc.output()

    def set_(prm, value):
        future = client.set_parameters([Parameter(prm, value=value)])
        assert spin_until(future.done, 30)
        return future.result().results[0]
    r = set_('mode', 'realtime')
    assert not r.successful and r.reason == 'Trying to set a read-only parameter: mode.'
    if who == 'sim':
        r = set_('force_limit_n', 30000)                # an integer for a double
        assert r.successful, r.reason
        r = set_('acc_noise_std', 200.0)
        assert not r.successful and 'acc_noise_std out of range' in r.reason
        r = set_('publish_preview', 1)
        assert not r.successful and 'Wrong parameter type' in r.reason
        _, now = _declared_parameters(node, spin_until, name)
        assert now['force_limit_n'][1] == 30000.0 and now['publish_preview'][1] is False
    assert proc.p.poll() is None, proc.output()


def _cpus_allowed(pid: int) -> set:
    """The distinct ``Cpus_allowed_list`` of all threads of process ``pid``."""
    out = set()
    for tid in os.listdir(f'/proc/{pid}/task'):
        try:
            status = Path(f'/proc/{pid}/task/{tid}/status').read_text()
        except OSError:                 # a thread that ended meanwhile
            continue
        out.update(ln.split(':', 1)[1].strip() for ln in status.splitlines()
                   if ln.startswith('Cpus_allowed_list:'))
    return out


@ros
def test_nodes_pin_all_their_threads_to_the_cpus_asked_for(tmp_path):
    """``-p cpu_affinity:=N`` (an integer on the command line, as an engineer writes it):
    every thread of the running controller on CPU N; a CPU the machine does not have
    stops the simulator at start with the reason (exit 2)."""
    cpu = max(os.sched_getaffinity(0))
    ctl_file = save_controller(_gain_controller(TEST_GAIN), tmp_path / 'gain.json')
    ctl = Proc(CTL + _args(controller_file=ctl_file, cpu_affinity=cpu), tmp_path, 'ctl')
    try:
        t_end = time.monotonic() + 60
        while 'pinned to CPU' not in ctl.output() and time.monotonic() < t_end:
            assert ctl.p.poll() is None, ctl.output()
            time.sleep(0.1)
        assert f'pinned to CPU {cpu} (' in ctl.output(), ctl.output()
        assert _cpus_allowed(ctl.p.pid) == {str(cpu)}
    finally:
        assert ctl.stop() == 0, ctl.output()
    beyond = max(os.sched_getaffinity(0)) + 1
    r = subprocess.run(SIM + _args(cpu_affinity=f'0-{beyond}'), env=ENV,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert 'sim_node: error:' in r.stderr and f'CPU {beyond} not usable here' in r.stderr, \
        r.stderr


@ros
@pytest.mark.parametrize('who, sig', [('sim', signal.SIGTERM), ('sim', signal.SIGINT),
                                      ('controller', signal.SIGINT),
                                      ('controller', signal.SIGTERM)])
def test_a_stop_during_start_up_is_a_clean_stop(ros_ctx, tmp_path, who, sig):
    """SIGINT/SIGTERM while a node still starts (the simulator builds its plant, the
    controller loads and compiles its law: seconds, after the node is already in the
    graph) is a stop like any other: exit 0, a one-line notice, no traceback (rclpy's own
    signal handlers would shut the context down under the constructor: an RCLError
    traceback and exit 1, or numba's 'no compiled object yet' for a cut compilation)."""
    node, spin_until = ros_ctx
    ctl_file = save_controller(_gain_controller(TEST_GAIN), tmp_path / 'gain.json')
    prog, cmd = {'sim': ('sim_node', SIM + _args(mode='lockstep')),
                 'controller': ('controller_node', CTL + _args(controller_file=ctl_file))}[who]
    # The node is in the graph before its start-up ends, and the signal is sent as soon as
    # it is seen there. With numba's on-disk cache warm, a quick host's start-up (about a
    # second) can end before the test's discovery sees the node; each attempt therefore
    # starts with an empty cache of its own, so that the node compiles its kernels (seconds
    # on any host). An attempt whose start-up still ended first says nothing about a stop
    # during start-up (the node logged its start-up's last line, then stopped normally):
    # it is repeated. A traceback or another exit code fails at once.
    started = {'sim': 'plant: ', 'controller': f'controller {ctl_file}: '}[who]
    for attempt in range(4):
        # a name of its own: the graph still lists the nodes of earlier tests for a while
        name = f'start_up_{who}_{os.getpid()}_{int(sig)}_{attempt}'
        env = dict(ENV, NUMBA_CACHE_DIR=str(tmp_path / f'numba{attempt}'))
        p = Proc(cmd + ['-r', f'__node:={name}'], tmp_path, f'{who}{attempt}', env=env)
        try:
            assert spin_until(lambda: name in node.get_node_names(), 60), p.output()
            p.p.send_signal(sig)
            rc = p.p.wait(60)
        finally:
            p.stop()
        out = p.output()
        assert rc == 0 and 'Traceback' not in out, out
        if f'{prog}: stopped during start-up' in out:
            return
        assert started in out, out          # neither stopped during nor after start-up
    pytest.fail(f'the signal never arrived during the start-up in {attempt + 1} attempts')


@ros
def test_launcher_lockstep_run_records_every_sample(tmp_path):
    ctl_file = save_controller(_gain_controller(TEST_GAIN), tmp_path / 'gain.json')
    bag = tmp_path / 'run.mcap'
    r = subprocess.run([sys.executable, '-m', 'rail_bringup.launcher', '--mode', 'lockstep',
                        '--duration', '0.2', '--run-in', '0', '--controller', str(ctl_file),
                        '--bag', str(bag)],
                       env=ENV, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f'bag: {bag}' in r.stdout
    with open(bag, 'rb') as f:
        counts = {}
        for _, channel, _ in make_reader(f).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert counts['/rail/measurements'] >= 200          # >= : a re-sent sample is recorded
    # every message as the nodes published it deserializes with the strict rosbags reader
    with AnyReader([bag]) as reader:
        n = sum(1 for conn, _, raw in reader.messages()
                if reader.deserialize(raw, conn.msgtype) is not None)
    assert n == sum(counts.values())
    assert counts['/rail/actuator_forces_stamped'] == 200
    assert counts['/rail/plant_forces'] == 200 and counts['/rail/comfort_accelerations'] == 200
    # repeats of the stamps and of the stamped commands: not recorded by default, and then
    # not published at all (nobody subscribes)
    assert '/clock' not in counts and '/rail/actuator_forces' not in counts


def test_launcher_sees_when_a_process_takes_stop_requests():
    code = ('import signal, sys, time; sys.stdout.write("up\\n"); sys.stdout.flush(); '
            'time.sleep(0.5); signal.signal(signal.SIGTERM, lambda *a: None); '
            'sys.stdout.write("handler\\n"); sys.stdout.flush(); time.sleep(30)')
    p = subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline() == 'up\n'
        assert not catches_stop_requests(p.pid)       # Python's default: SIGTERM uncaught
        assert p.stdout.readline() == 'handler\n'
        assert catches_stop_requests(p.pid)
    finally:
        p.kill()
        p.wait()


@ros
def test_launcher_interrupted_during_start_up_stops_every_node_cleanly(tmp_path):
    """Ctrl-C on the launcher while its nodes still start: each is asked once (SIGINT),
    finishes starting and stops with exit code 0; the launcher exits 130 and the bag is
    closed (a signal to a node still importing would end it with a KeyboardInterrupt
    traceback, and a SIGTERM before the plant is built would end the simulator with
    -15)."""
    bag = tmp_path / 'run.mcap'
    log = open(tmp_path / 'launch.log', 'w+')
    p = subprocess.Popen([sys.executable, '-m', 'rail_bringup.launcher', '--mode',
                          'lockstep', '--duration', '2', '--bag', str(bag)], env=ENV,
                         stdout=log, stderr=subprocess.STDOUT, start_new_session=True)

    def output():
        log.flush()
        log.seek(0)
        return log.read()
    try:
        assert wait_for(lambda: 'started sim' in output(), 60), output()
        os.killpg(p.pid, signal.SIGINT)                # what a terminal's Ctrl-C does
        rc = p.wait(120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    out = output()
    log.close()
    assert rc == 130, out
    assert 'exit codes: sim 0, controller 0, recorder 0' in out, out
    assert 'Traceback' not in out and 'did not stop' not in out, out
    assert 'sim_node: stopped during start-up' in out, out
    assert bag.is_file() and f'bag: {bag}' in out


@ros
def test_simulator_rejects_malformed_and_non_finite_commands_and_counts_them(ros_ctx, procs):
    """Lock-step simulator fed by this test: a truncated command (unreadable: no step) and a
    NaN command for step 0 (readable: step 0 runs passive), then a good one for step 1."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from rail_msgs_py.qos import qos_for
    node, spin_until = ros_ctx
    ys, s1 = _collector(node, tp.MEASUREMENTS, 'lockstep', 'position')
    diag, s2 = _diag_collector(node, 'rail_sim')
    pub = node.create_publisher(JointState, tp.ACTUATOR_FORCES_STAMPED,
                                qos_for(tp.ACTUATOR_FORCES_STAMPED, 'lockstep'))
    sim = procs(SIM + _args(mode='lockstep', start_settle_s=0.2), 'sim')
    assert spin_until(lambda: len(ys) >= 1 and pub.get_subscription_count() >= 1, 40), \
        sim.output()

    def command(k, u):
        m = JointState(name=list(ACTUATOR_CHANNELS), effort=[float(v) for v in u])
        m.header.stamp.nanosec = k * 10 ** 6
        return serialize_message(m)
    pub.publish(command(0, np.zeros(4))[:40])            # truncated: not a command
    pub.publish(command(0, [0.0, np.nan, 0.0, 0.0]))     # step 0: passive
    assert spin_until(lambda: any(s == 10 ** 6 for s, _ in ys), 10), (ys[-2:], sim.output())
    pub.publish(command(1, np.full(4, 10.0)))
    assert spin_until(lambda: any(s == 2 * 10 ** 6 for s, _ in ys), 10), sim.output()
    assert spin_until(lambda: any(d[2].get('invalid_commands') == '2' and
                                  d[2].get('steps') == '2' for d in diag), 10), diag[-1:]
    last = [d for d in diag if d[2].get('invalid_commands') == '2'][-1][2]
    assert last['passive_steps'] == '1'
    assert 'non-finite' in last['last_invalid_reason']        # the NaN command came last
    assert 'invalid command rejected: JointState' in sim.output()   # (then throttled)
    for s in (s1, s2):
        node.destroy_subscription(s)
    node.destroy_publisher(pub)


class _Clock:
    """A monotonic clock the test sets (the simulator node reads only time.monotonic)."""

    def __init__(self):
        self.t = 1000.0

    def monotonic(self) -> float:
        return self.t


def test_realtime_step_waits_for_its_answer_within_the_grace_only(ros_ctx, monkeypatch):
    """Realtime: a step whose answer (the command stamped with the sample just before it)
    is not here at its due time waits for it up to answer_grace of a period, and steps at
    once when it arrives; past the grace, or with a grace of 0, or while no command stream
    is active, it steps with the newest command there is. Driven by hand on a clock the
    test sets (no spinning, no timing on the host): the counts and the plant's step index
    say exactly what happened."""
    from rclpy.parameter import Parameter
    from rail_msgs_py.convert import JointStateWriter
    from rail_sim_node import sim_node as sn
    clock = _Clock()
    monkeypatch.setattr(sn, 'time', clock)
    writer = JointStateWriter(ACTUATOR_CHANNELS, 'effort')

    def answer(node, k):
        node._on_command(writer.fill_serialized(np.full(4, 10.0 + k), k * 10 ** 6))

    context = ros_ctx[0].context

    def make(grace):
        return sn.SimNode(f'grace_probe_{int(grace * 10)}', context=context,
                          parameter_overrides=[Parameter('mode', value='realtime'),
                                               Parameter('run_in_s', value=0.0),
                                               Parameter('answer_grace', value=grace)])

    node = make(0.5)
    try:
        t0 = clock.t
        node._tick()                                   # sample 0 out
        assert (node.plant.k, node._published_k) == (0, 0)
        clock.t = t0 + 1e-3
        node._tick()                 # no command stream yet: steps passive, no wait
        assert node.plant.k == 1 and not node._waiting
        assert node.counts['passive_steps'] == 1
        answer(node, 1)
        clock.t = t0 + 2e-3
        node._tick()                                   # the answer to 1 is here: fresh
        assert node.plant.k == 2 and node.counts['answered_in_time'] == 1
        clock.t = t0 + 3e-3
        node._tick()                                   # no answer to 2 yet: waits
        assert node.plant.k == 2 and node._waiting and node._published_k == 2
        clock.t = t0 + 3.2e-3
        answer(node, 2)                                # ... and steps when it comes
        assert node.plant.k == 3 and not node._waiting and node._published_k == 3
        assert node.counts['answered_in_time'] == 2
        clock.t = t0 + 4e-3
        node._tick()                                   # waits for the answer to 3 ...
        assert node._waiting
        answer(node, 1)                                # (an old answer does not end it)
        assert node._waiting and node.plant.k == 3
        clock.t = t0 + 4.5e-3
        node._grace_over()                             # ... until the grace is over
        assert node.plant.k == 4 and not node._waiting
        assert node.counts['answered_late'] == 1
        assert np.allclose(node.cmd_u, 11.0)           # stepped with the newest command
        answer(node, 4)
        clock.t = t0 + 7.1e-3            # a tick late by over two periods: catches up
        node._tick()            # 4 -> 5 fresh; 5 -> 6 past its grace (6.5 ms): late;
        assert node.counts['late_steps'] == 2          # 6 -> 7 waits (until 7.5 ms)
        assert node.plant.k == 6 and node._waiting and node.counts['answered_late'] == 2
        assert node.counts['answered_in_time'] == 3
        clock.t = t0 + 7.6e-3
        node._tick()                                   # the next tick, past that grace
        assert node.plant.k == 7 and node._published_k == 7 and not node._waiting
        assert node.counts['answered_late'] == 3
        assert node.counts['answer_waits'] == 3        # steps 2 -> 3, 3 -> 4, 6 -> 7
    finally:
        node.destroy_node()
    strict = make(0.0)
    try:
        t0 = clock.t
        strict._tick()
        answer(strict, 0)
        clock.t = t0 + 1e-3
        strict._tick()
        assert strict.plant.k == 1 and strict.counts['answered_in_time'] == 1
        clock.t = t0 + 2e-3
        strict._tick()                                 # grace 0: never waits
        assert strict.plant.k == 2 and not strict._waiting
        assert strict.counts['answered_late'] == 1
    finally:
        strict.destroy_node()
