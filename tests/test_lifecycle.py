"""The controller as a managed (lifecycle) node: what each transition does to the forces,
a new controller file without a restart, a bad one refused with its reason, the command
that drives the transitions by hand, and the transitions in the bag.

ROS-free: the runtime's halt / restart and the ramp to zero of a deactivation. Real
processes (rclpy over DDS on loopback, a domain of this module's own): a lock-step run of
the simulator and the controller (``autostart:=false``) whose transitions the test drives
with ``python -m rail_bringup.lifecycle`` while a probe takes every measurement, command
and applied force. Everything is judged by the samples' stamps and order, never by wall
time: a transition happens after the command tool was started, so every command the probe
had before the call precedes it.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from rail_controller_node.params import DEACTIVATE_RAMP_MAX_S
from rail_controller_node.runtime import ControllerRuntime, WatchdogState, ZeroRamp
from rail_core.cli import main as rail_main
from rail_core.control.controller_file import save_controller, static_gain_controller
from rail_core.signals import CONTROLLER_TRANSITION_EVENT, TRANSITION_EVENT_TYPE
from rail_msgs_py import topics as tp

sys.path.insert(0, str(Path(__file__).parent))
from ros_helpers import NodeProcess, python_module_cmd, ros_env, ros_node  # noqa: E402,F401

DT_NS = 1_000_000               # 1 kHz
RATE_LIMIT = 5e4                # N/s of the test's controller files: 50 N per sample
DU = RATE_LIMIT * 1e-3
GAIN_A, GAIN_B = -1500.0, -600.0
ACC = (0, 1, 4, 5)              # the acceleration channels of the measurement order
RAMP_NS = int(DEACTIVATE_RAMP_MAX_S * 1e9)      # the longest a deactivation may take
TOOL = [sys.executable, '-m', 'rail_bringup.lifecycle']


def _gain(g: float) -> np.ndarray:
    K = np.zeros((4, 8))
    for j, i in enumerate(ACC):
        K[j, i] = g
    return K


def _gain_file(path: Path, g: float) -> Path:
    return save_controller(static_gain_controller(_gain(g), rate_limit_n_per_s=RATE_LIMIT),
                           path)


# ============================================================== ROS-free
def test_the_ramp_of_a_deactivation_goes_to_zero_in_sample_time():
    r = ZeroRamp(4)
    u0 = np.array([1000.0, -500.0, 0.0, 20.0])
    r.start(u0, 5 * DT_NS, 0.02)
    out = [r.output(5 * DT_NS + k * DT_NS).copy() for k in range(1, 30)]
    np.testing.assert_allclose(out[0], u0 * 0.95, rtol=1e-12)
    np.testing.assert_allclose(out[9], u0 * 0.5, rtol=1e-12)
    assert all(np.all(o == 0.0) for o in out[19:]) and not np.all(out[18] == 0.0)
    assert r.done
    r.start(u0, 0, 0.02)
    a = r.output(10 * DT_NS).copy()
    b = r.output(3 * DT_NS)               # a stamp out of order does not raise the forces
    np.testing.assert_array_equal(a, b)
    assert np.all(r.output(None) == 0.0) and r.done        # the stream stale: zero at once
    r.start(np.zeros(4), 0, 0.02)
    assert r.done and np.all(r.output(DT_NS) == 0.0)


def test_a_halted_runtime_restarts_from_the_forces_commanded_within_its_rate_limit():
    c = static_gain_controller(_gain(GAIN_A), rate_limit_n_per_s=RATE_LIMIT)
    rt = ControllerRuntime(c, stale_timeout_s=1.0)
    y = np.array([2.0, -1.0, 0.0, 0.0, 1.5, 0.5, 0.0, 0.0])
    for k in range(200):
        u = rt.step_sample(y, k * DT_NS, k * 1e-3, realtime=False)
    np.testing.assert_allclose(u, _gain(GAIN_A) @ y)        # ramped in, then the law
    rt.halt()
    assert rt.state == WatchdogState.INACTIVE and not rt.tripped
    rt.check_watchdog(100.0)                                 # no trip while inactive
    assert rt.state == WatchdogState.INACTIVE and rt.watchdog_trips == 0
    rt.restart(np.zeros(4))
    # far later stamps (the stream went on while inactive): a fresh start, not rejected
    prev = np.zeros(4)
    for k in range(5000, 5100):
        u = rt.step_sample(y, k * DT_NS, k * 1e-3, realtime=False)
        assert u is not None and np.max(np.abs(u - prev)) <= DU * (1 + 1e-12)
        prev = u
    np.testing.assert_allclose(u, _gain(GAIN_A) @ y)
    assert rt.rejected == {} and rt.degraded() == []


# ============================================================== real processes
class Probe:
    """What the test's node takes: measurements, commands and applied forces (by
    stamp), the controller's diagnostics and transition events, in arrival order."""

    def __init__(self, side):
        from diagnostic_msgs.msg import DiagnosticArray
        from lifecycle_msgs.msg import TransitionEvent
        from sensor_msgs.msg import JointState
        from rail_msgs_py.qos import qos_for
        self.side = side
        self.y, self.u, self.f = [], [], []
        self.diag, self.events = [], []
        node = side.node

        def collect(store, field):
            return lambda m: store.append((m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec,
                                           np.array(getattr(m, field), dtype=float)))
        self.subs = [
            node.create_subscription(JointState, tp.MEASUREMENTS, collect(self.y, 'position'),
                                     qos_for(tp.MEASUREMENTS, 'lockstep')),
            node.create_subscription(JointState, tp.ACTUATOR_FORCES_STAMPED,
                                     collect(self.u, 'effort'),
                                     qos_for(tp.ACTUATOR_FORCES_STAMPED, 'lockstep')),
            node.create_subscription(JointState, tp.PLANT_FORCES, collect(self.f, 'effort'),
                                     qos_for(tp.PLANT_FORCES, 'lockstep')),
            node.create_subscription(DiagnosticArray, tp.DIAGNOSTICS, self._on_diag, 50),
            node.create_subscription(TransitionEvent, CONTROLLER_TRANSITION_EVENT,
                                     lambda m: self.events.append(m.goal_state.label), 50)]

    def _on_diag(self, msg):
        for st in msg.status:
            if st.hardware_id == 'rail_controller':
                self.diag.append((st.level[0] if isinstance(st.level, bytes) else int(st.level),
                                  st.message, {kv.key: kv.value for kv in st.values}))

    def close(self):
        for s in self.subs:
            self.side.node.destroy_subscription(s)

    def spin_for_commands(self, n: int, timeout_s: float = 180.0) -> None:
        """Spin until ``n`` more commands have come."""
        n0 = len(self.u)
        assert self.side.spin_until(lambda: len(self.u) >= n0 + n, timeout_s), \
            f'{len(self.u) - n0} of {n} commands within {timeout_s} s'

    def spin_after(self, mark: int, kind: str, n: int, timeout_s: float = 180.0) -> None:
        """Spin until ``n`` commands stamped after ``mark`` have come that are non-zero
        (``kind`` 'law'), zero ('zeros') or either ('any'): the probe may be far behind
        the loop (its reader keeps all), so a count of arrivals says nothing."""
        seen, at = set(), [0]

        def enough():
            while at[0] < len(self.u):
                stamp, v = self.u[at[0]]
                at[0] += 1
                if stamp > mark and (kind == 'any' or (kind == 'zeros') != bool(np.any(v))):
                    seen.add(stamp)
            return len(seen) >= n
        assert self.side.spin_until(enough, timeout_s), \
            f'{len(seen)} of {n} {kind} commands after {mark} within {timeout_s} s'

    def mark(self) -> int:
        """The newest command stamp taken so far (every one precedes what comes next)."""
        return max(s for s, _ in self.u)


def _tool(probe: Probe, env, tmp_path, *args, timeout_s: float = 180.0):
    """Run the lifecycle command while the probe spins (a reader that stops taking would
    hold the lock-step loop, the controller with it); ``(code, stdout, stderr)``."""
    out, err = tmp_path / 'tool.out', tmp_path / 'tool.err'
    with open(out, 'w') as fo, open(err, 'w') as fe:
        p = subprocess.Popen(TOOL + list(args), env=env, stdout=fo, stderr=fe)
        try:
            assert probe.side.spin_until(lambda: p.poll() is not None, timeout_s), args
        finally:
            if p.poll() is None:
                p.kill()
            p.wait()
    return p.returncode, out.read_text(), err.read_text()


def _ok(probe, env, tmp_path, *args) -> str:
    rc, out, err = _tool(probe, env, tmp_path, *args)
    assert rc == 0 and err == '', (args, rc, out, err)
    return out


def _by_stamp(items):
    """``{stamp: values}``; a repeated stamp (a resent sample) must carry the same."""
    d = {}
    for s, v in items:
        if s in d:
            np.testing.assert_array_equal(d[s], v)
        d[s] = v
    return d


def _law(K, y, u_prev, f=37000.0):
    """The controller file's law with its limits (rail_core.compiled.lti_limits)."""
    lo, hi = np.maximum(u_prev - DU, -f), np.minimum(u_prev + DU, f)
    return np.minimum(np.maximum(K @ y, lo), hi)


def _follows(K, Y, U, i) -> bool:
    want = _law(K, Y[i], U[i - 1])
    return bool(np.all(np.abs(U[i] - want) <= 1e-9 * max(1.0, np.max(np.abs(want)))))


def _active_stretch(K, Y, U, t, after_ns):
    """``(first, last)`` indices of the law ``K`` acting: the first non-zero command
    stamped after ``after_ns`` and the last of the run of commands following it."""
    first = next(i for i in range(len(t)) if t[i] > after_ns and np.any(U[i] != 0.0))
    assert np.all(U[(t > after_ns) & (np.arange(len(t)) < first)] == 0.0)
    last = first
    while last + 1 < len(t) and _follows(K, Y, U, last + 1):
        last += 1
    return first, last


def _check_ramp_in(K, Y, U, first, last):
    """No kick: from zero, each step within the rate limit, the law exactly."""
    assert np.all(U[first - 1] == 0.0) and _follows(K, Y, U, first)
    steps = np.max(np.abs(np.diff(U[first - 1:last + 1], axis=0)), axis=1)
    assert np.all(steps <= DU * (1 + 1e-9)), steps.max()
    return int(np.sum(steps >= DU * (1 - 1e-9)))       # updates the rate limit held


def _check_ramp_out(U, t, last, until):
    """After the law's last command: the forces decay (never grow, never change sign)
    to exactly zero within RAMP_NS of its stamp and stay zero until index ``until``."""
    seg = U[last:until]
    assert np.all(np.abs(seg[1:]) <= np.abs(seg[:-1])) and np.all(seg * seg[0] >= 0.0)
    late = t[last:until] >= t[last] + RAMP_NS
    assert np.all(seg[late] == 0.0), np.abs(seg[late]).max()
    return int(np.sum(np.all(seg == 0.0, axis=1)))


@pytest.mark.ros
def test_transitions_drive_the_forces_of_a_lockstep_run(ros_env, ros_node, tmp_path):
    """Unconfigured and inactive: zeros. activate: the forces ramp in within the rate
    limit, then the law. deactivate: zero within 50 ms of sample time, and zeros go on;
    activated again, the forces ramp in again from zero. A
    new controller file (parameter + configure) while not active: the new law. A bad
    file: configure fails, the state stays unconfigured, the reason on /diagnostics and
    in the command's one error line, no traceback; a good one is taken again after it.
    shutdown while active: to zero, zeros on. The transitions on their topic."""
    file_a, file_b = _gain_file(tmp_path / 'a.json', GAIN_A), _gain_file(tmp_path / 'b.json',
                                                                          GAIN_B)
    bad = tmp_path / 'bad.json'
    bad.write_text('{"format": "rail-controller", "version": 1, "rate_hz": 1000, "Ac": [[0.5')
    probe = Probe(ros_node)
    ctl = NodeProcess(python_module_cmd(
        'rail_controller_node.controller_node', '-p', f'controller_file:={file_a}',
        '-p', 'mode:=lockstep', '-p', 'autostart:=false'), ros_env, tmp_path / 'ctl.log')
    sim = None
    try:
        assert ros_node.spin_until(
            lambda: ros_node.node.count_publishers(tp.ACTUATOR_FORCES_STAMPED) >= 1 and
            ros_node.node.count_publishers(CONTROLLER_TRANSITION_EVENT) >= 1, 60), ctl.output()
        sim = NodeProcess(python_module_cmd(
            'rail_sim_node.sim_node', '-p', 'mode:=lockstep', '-p', 'duration_s:=3600.0',
            '-p', 'min_subscribers:=2', '-p', 'start_settle_s:=0.3',
            '-p', 'lockstep_timeout_s:=3600.0'), ros_env, tmp_path / 'sim.log')
        marks = {}
        probe.spin_for_commands(300)
        assert _ok(probe, ros_env, tmp_path, 'get') == '/rail_controller: unconfigured\n'
        for step, args, then in (('configure', ['configure'], ('any', 300)),
                                 ('activate', ['activate'], ('law', 400)),
                                 ('deactivate', ['deactivate'], ('zeros', 400)),
                                 ('activate again', ['activate'], ('law', 400)),
                                 ('deactivate again', ['deactivate'], ('zeros', 400)),
                                 ('configure B', ['--file', str(file_b), 'configure'],
                                  ('any', 300)),
                                 ('activate B', ['activate'], ('law', 400)),
                                 ('deactivate B', ['deactivate'], ('zeros', 300)),
                                 ('configure bad', ['--file', str(bad), 'configure'],
                                  ('zeros', 400))):
            if step == 'deactivate':          # while active the file cannot change
                r = _set_controller_file(ros_node, str(file_b))
                assert not r.successful and 'the controller is active' in r.reason, r.reason
            marks[step] = probe.mark()
            rc, out, err = _tool(probe, ros_env, tmp_path, *args)
            if step == 'configure bad':
                lines = err.strip().splitlines()
                assert rc == 1 and len(lines) == 1, (rc, out, err)
                assert lines[0].startswith('lifecycle: error: /rail_controller: configure '
                                           'failed (unconfigured -> unconfigured): ')
                assert 'not valid JSON' in lines[0], lines[0]
            else:
                assert rc == 0 and err == '', (step, rc, out, err)
            probe.spin_after(marks[step], *then)
        assert _ok(probe, ros_env, tmp_path, 'get') == '/rail_controller: unconfigured\n'
        rc, _, err = _tool(probe, ros_env, tmp_path, 'deactivate')
        assert rc == 1 and err == ('lifecycle: error: /rail_controller: cannot deactivate '
                                   'from unconfigured (available: configure, shutdown)\n')
        # a good file again after the refused one, then shut down while active
        for step, args, then in (('configure again', ['--file', str(file_a), 'configure'],
                                  ('any', 300)),
                                 ('activate 3', ['activate'], ('law', 400)),
                                 ('shutdown', ['shutdown'], ('zeros', 400))):
            marks[step] = probe.mark()
            _ok(probe, ros_env, tmp_path, *args)
            probe.spin_after(marks[step], *then)
        assert _ok(probe, ros_env, tmp_path, 'list') == \
            '/rail_controller: finalized; available: none\n'
    finally:
        if sim is not None:
            sim.stop()
        rc_ctl = ctl.stop()
        ros_node.spin_until(lambda: False, 0.3)
        probe.close()
    out = ctl.output()
    assert rc_ctl == 0 and 'Traceback' not in out, out[-3000:]
    assert 'lifecycle: configure FAILED -> unconfigured' in out and 'not valid JSON' in out
    _judge(probe, marks)


def _set_controller_file(side, path):
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    client = AsyncParameterClient(side.node, '/rail_controller')
    assert side.spin_until(client.services_are_ready, 60)
    future = client.set_parameters([Parameter('controller_file', value=path)])
    assert side.spin_until(future.done, 60)
    return future.result().results[0]


def _judge(probe, marks):
    Yd, Ud, Fd = _by_stamp(probe.y), _by_stamp(probe.u), _by_stamp(probe.f)
    t = np.array(sorted(Ud))
    assert np.all(np.diff(t) == DT_NS) and t[0] == 0, 'a command missing in lock-step'
    Y = np.array([Yd[s] for s in t])
    U = np.array([Ud[s] for s in t])
    KA, KB = _gain(GAIN_A), _gain(GAIN_B)
    # unconfigured, configured (inactive): zeros, and the applied forces zero
    before = t <= marks['activate']
    assert before.sum() >= 500 and np.all(U[before] == 0.0)
    assert all(np.all(Fd[s] == 0.0) for s in t[before] if s in Fd)
    # activate: ramped in within the rate limit, then law A, until after the call to
    # deactivate at least
    a1, l1 = _active_stretch(KA, Y, U, t, marks['activate'])
    held = _check_ramp_in(KA, Y, U, a1, l1)
    assert t[l1] >= marks['deactivate'] and l1 - a1 >= 400, (t[l1], marks['deactivate'])
    # deactivate: to zero within 50 ms of the law's last command; zeros go on
    a2 = int(np.searchsorted(t, marks['activate again'], side='right'))
    zeros = _check_ramp_out(U, t, l1, a2)
    assert zeros >= 300, zeros
    # the applied forces follow (the actuator's 20 Hz lag: e^-30 of them 0.25 s later)
    peak = max(np.max(np.abs(Fd[s])) for s in t[a1:l1])
    quiet = [s for s in t[l1:a2] if s >= t[l1] + 250 * DT_NS and s in Fd]
    assert len(quiet) >= 100 and max(np.max(np.abs(Fd[s])) for s in quiet) <= 1e-6 * peak
    # activated again (the same controller): ramped in from zero again, no kick back to
    # the forces it had when it was deactivated
    a2, l2 = _active_stretch(KA, Y, U, t, marks['activate again'])
    _check_ramp_in(KA, Y, U, a2, l2)
    assert t[l2] >= marks['deactivate again'] and l2 - a2 >= 400
    a3 = int(np.searchsorted(t, marks['activate B'], side='right'))
    assert _check_ramp_out(U, t, l2, a3) >= 300
    # a new controller file, loaded while not active: law B acts, law A does not
    b1, m1 = _active_stretch(KB, Y, U, t, marks['activate B'])
    _check_ramp_in(KB, Y, U, b1, m1)
    assert t[m1] >= marks['deactivate B'] and m1 - b1 >= 400
    assert sum(_follows(KA, Y, U, i) for i in range(b1 + 50, m1)) < 0.05 * (m1 - b1 - 50)
    # the bad file leaves the controller unconfigured: zeros until it is active again
    c1, n1 = _active_stretch(KA, Y, U, t, marks['activate 3'])
    zeros = _check_ramp_out(U, t, m1, c1)
    assert zeros >= 600 and np.all(U[(t > marks['configure bad']) & (t <= marks['activate 3'])]
                                   == 0.0)
    # shutdown while active: to zero as a deactivation, and zeros on in finalized
    _check_ramp_in(KA, Y, U, c1, n1)
    assert t[n1] >= marks['shutdown'] and _check_ramp_out(U, t, n1, len(t)) >= 300
    print(f'{len(t)} commands; law A {l1 - a1 + 1} (the rate limit held in {held} of '
          f'them), law B {m1 - b1 + 1}; zero {np.argmax(np.all(U[l1:] == 0, axis=1))} ms '
          'after the last command of law A')
    # the transitions on their topic and on /diagnostics, with the bad file's reason
    assert probe.events == _expected_events(), probe.events
    states = [d[2].get('lifecycle_state') for d in probe.diag]
    assert {'unconfigured', 'inactive', 'active'} <= set(states)
    failed = [d for d in probe.diag if d[2].get('lifecycle_state') == 'unconfigured'
              and 'not valid JSON' in d[2].get('lifecycle_reason', '')]
    assert failed and all(d[0] == 2 for d in failed), probe.diag[-3:]
    assert 'unconfigured' in failed[-1][1] and 'not valid JSON' in failed[-1][1]


def _expected_events():
    """The goal states rcl publishes: each transition passes its transition state."""
    seq = []
    for _start, via, goal in (('unconfigured', 'configuring', 'inactive'),
                             ('inactive', 'activating', 'active'),
                             ('active', 'deactivating', 'inactive'),
                             ('inactive', 'activating', 'active'),
                             ('active', 'deactivating', 'inactive'),
                             ('inactive', 'cleaningup', 'unconfigured'),
                             ('unconfigured', 'configuring', 'inactive'),
                             ('inactive', 'activating', 'active'),
                             ('active', 'deactivating', 'inactive'),
                             ('inactive', 'cleaningup', 'unconfigured'),
                             ('unconfigured', 'configuring', 'unconfigured'),
                             ('unconfigured', 'configuring', 'inactive'),
                             ('inactive', 'activating', 'active'),
                             ('active', 'shuttingdown', 'finalized')):
        seq += [via, goal]
    return seq


@pytest.mark.ros
def test_the_lifecycle_command_refuses_bad_input_and_names_a_missing_node(ros_env):
    for args, code, needle in (
            (['bogus'], 2, "lifecycle: error: unknown command 'bogus'"),
            (['--timeout', '0', 'get'], 2, 'lifecycle: error: --timeout must be positive'),
            (['--file', 'x.json', 'activate'], 2, '--file goes with configure'),
            (['--node', '/nobody', '--timeout', '1', 'get'], 1,
             'lifecycle: error: /nobody: no lifecycle node answers (/nobody/get_state not '
             'available within 1 s)')):
        r = subprocess.run(TOOL + args, env=ros_env, capture_output=True, text=True,
                           timeout=120)
        lines = [ln for ln in r.stderr.splitlines() if ln.startswith('lifecycle: error:')]
        assert r.returncode == code and len(lines) == 1 and needle in lines[0], r.stderr
        assert 'Traceback' not in r.stderr


@pytest.mark.ros
def test_the_launcher_brings_the_controller_up_and_the_bag_holds_its_transitions(
        ros_env, tmp_path, capsys):
    """The launcher configures and activates the controller before the simulator's first
    sample (the first command already the law's) and the bag holds the transition events,
    read by the independent rosbags reader and listed by rail bag info."""
    bag = tmp_path / 'run.mcap'
    r = subprocess.run([sys.executable, '-m', 'rail_bringup.launcher', '--mode', 'lockstep',
                        '--duration', '0.3', '--run-in', '0', '--controller',
                        str(_gain_file(tmp_path / 'a.json', GAIN_A)), '--bag', str(bag)],
                       env=ros_env, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert r.stdout.index('controller configured and active') < r.stdout.index('started sim')
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == CONTROLLER_TRANSITION_EVENT]
        assert conns and conns[0].msgtype == TRANSITION_EVENT_TYPE
        events = [reader.deserialize(raw, c.msgtype)
                  for c, _, raw in reader.messages(connections=conns)]
        got = {tp.ACTUATOR_FORCES_STAMPED: {}, tp.MEASUREMENTS: {}}
        for c, _, raw in reader.messages(connections=[
                c for c in reader.connections if c.topic in got]):
            m = reader.deserialize(raw, c.msgtype)
            got[c.topic][m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec] = np.array(
                m.effort if c.topic == tp.ACTUATOR_FORCES_STAMPED else m.position)
    # In order, every one; the first may be missing: the graph shows the recorder's reader
    # before DDS has matched it with the controller's (volatile) event writer, and the
    # lifecycle command can only wait for the graph (rclpy gives no handle on that writer)
    expected = [('unconfigured', 'configuring'), ('configuring', 'inactive'),
                ('inactive', 'activating'), ('activating', 'active')]
    seen = [(e.start_state.label, e.goal_state.label) for e in events]
    assert seen in (expected, expected[1:]), seen
    cmds, meas = got[tp.ACTUATOR_FORCES_STAMPED], got[tp.MEASUREMENTS]
    t = [k * DT_NS for k in range(300)]
    for name, stamps in (('commands', cmds), ('measurements', meas)):
        missing, extra = sorted(set(t) - set(stamps)), sorted(set(stamps) - set(t))
        assert not missing and not extra, (
            f'{name}: {len(missing)} missing (ms: {[s // DT_NS for s in missing[:20]]}), '
            f'{len(extra)} extra (ns: {extra[:20]})\n' + r.stdout[-4000:] + r.stderr[-2000:])
    # the law answers from the first sample on (rate-limited from zero)
    U = np.array([np.zeros(4)] + [cmds[s] for s in t])
    Y = np.array([np.zeros(8)] + [meas[s] for s in t])
    assert all(_follows(_gain(GAIN_A), Y, U, i) for i in range(1, 301))
    assert np.max(np.abs(U)) > 10 * DU
    capsys.readouterr()
    assert rail_main(['bag', 'info', str(bag)]) == 0
    line = next(ln for ln in capsys.readouterr().out.splitlines()
                if CONTROLLER_TRANSITION_EVENT in ln)
    assert TRANSITION_EVENT_TYPE in line and f'|     {len(seen)} |' in line, line


def test_the_limit_cycle_guard_deactivates_a_controller_held_at_its_limits(ros_env, tmp_path):
    """A law whose forces sit at their limits (a gain far too high) in a lock-step run:
    after one guard window (1 s of updates) the controller deactivates itself, the
    transitions are in the bag, the forces ramp to zero and stay there, and the run is
    DEGRADED with the reason."""
    path = save_controller(static_gain_controller(_gain(-1e6), rate_limit_n_per_s=2e6),
                           tmp_path / 'hot.json')
    bag = tmp_path / 'run.mcap'
    r = subprocess.run([sys.executable, '-m', 'rail_bringup.launcher', '--mode', 'lockstep',
                        '--duration', '2', '--run-in', '0', '--controller', str(path),
                        '--bag', str(bag)],
                       env=ros_env, capture_output=True, text=True, timeout=240)
    out = r.stdout + r.stderr
    assert r.returncode == 3, out[-4000:]
    assert 'limit cycle: a force or rate limit was active in' in out, out[-4000:]
    assert 'DEGRADED' in out and 'limit cycle(s)' in out, out[-3000:]
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == CONTROLLER_TRANSITION_EVENT]
        events = [reader.deserialize(raw, c.msgtype)
                  for c, _, raw in reader.messages(connections=conns)]
        cmds = {}
        for c, _, raw in reader.messages(connections=[
                c for c in reader.connections if c.topic == tp.ACTUATOR_FORCES_STAMPED]):
            m = reader.deserialize(raw, c.msgtype)
            cmds[m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec] = np.array(m.effort)
    seen = [(e.start_state.label, e.goal_state.label) for e in events]
    assert seen[-2:] == [('active', 'deactivating'), ('deactivating', 'inactive')], seen
    stamps = sorted(cmds)
    U = np.array([cmds[s] for s in stamps])
    # at the force limit (the largest force of the run) or moving at the rate limit
    dU = np.abs(np.diff(np.vstack([np.zeros(4), U]), axis=0))
    at_limit = (np.isclose(np.abs(U), np.abs(U).max()) | np.isclose(dU, 2e6 * 1e-3)).any(axis=1)
    # the law held the limits through the guard's window, then nothing but zeros after the
    # ramp of the deactivation (0.05 s at most)
    first_zero = next(i for i in range(len(U)) if not U[i:].any())
    assert at_limit[:900].mean() > 0.9
    assert 1000 <= first_zero <= 1000 + RAMP_NS // DT_NS + 5, first_zero
    assert len(stamps) == 2000
