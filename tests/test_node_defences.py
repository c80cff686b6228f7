"""The controller's defences in real runs (real rclpy nodes over DDS on loopback, a forged
publisher of the test's own): a stamp far ahead, an implausible sample, a second
publisher, and the launcher's verdict on a degraded run."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rail_core.control.controller_file import save_controller, static_gain_controller
from rail_msgs_py import topics as tp
from rail_msgs_py.channels import MEASUREMENT_CHANNELS

sys.path.insert(0, str(Path(__file__).parent))
from ros_helpers import NodeProcess, python_module_cmd, ros_env, ros_node  # noqa: E402,F401

pytestmark = pytest.mark.ros
GAIN = -1500.0
#: the controller's defences switched off by their parameters: what the stream logic
#: does without them
NO_DEFENCES = dict(max_stamp_lead_s=3600.0, resync_samples=100000,
                   plausible_acc_m_s2=1e9, plausible_defl_m=1e9)


def _gain_file(tmp_path):
    Dc = np.zeros((4, 8))
    for j, i in enumerate((0, 1, 4, 5)):
        Dc[j, i] = GAIN
    return save_controller(static_gain_controller(Dc), tmp_path / 'gain.json')


def _params(**kw):
    out = []
    for k, v in kw.items():
        out += ['-p', f'{k}:={v}']
    return out


class Run:
    """A realtime simulator and controller, the commands and the controller's
    diagnostics as the test's node receives them."""

    def __init__(self, side, env, tmp_path, **ctl_params):
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState
        from rail_msgs_py.qos import qos_for
        self.side = side
        self.commands = []                  # (stamp ns, forces, monotonic time received)
        self.diag = []                      # (level, message, values)
        node = side.node

        def on_cmd(m):
            self.commands.append((m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec,
                                  np.array(m.effort), time.monotonic()))

        def on_diag(m):
            for st in m.status:
                if st.name.startswith('rail_controller'):
                    self.diag.append((st.level[0] if isinstance(st.level, bytes)
                                      else int(st.level), st.message,
                                      {kv.key: kv.value for kv in st.values}))
        self.subs = [node.create_subscription(JointState, tp.ACTUATOR_FORCES_STAMPED, on_cmd,
                                              qos_for(tp.ACTUATOR_FORCES_STAMPED, 'realtime')),
                     node.create_subscription(DiagnosticArray, tp.DIAGNOSTICS, on_diag, 50)]
        self.ctl = NodeProcess(python_module_cmd(
            'rail_controller_node.controller_node',
            *_params(controller_file=_gain_file(tmp_path), mode='realtime',
                     diagnostics_period_s=0.2, **ctl_params)), env, tmp_path / 'ctl.log')
        self.sim = NodeProcess(python_module_cmd(
            'rail_sim_node.sim_node', *_params(mode='realtime', track_scale=3.0)),
            env, tmp_path / 'sim.log')
        if not side.spin_until(lambda: len(self.commands) > 300 and
                               np.any(self.commands[-1][1] != 0), 60):
            # stopped here, or the two realtime nodes (no duration) would run on after the
            # test and feed the module's later tests on the same domain
            out = f'{self.sim.output()[-2000:]}\n{self.ctl.output()[-2000:]}'
            self.close()
            raise AssertionError(f'no active loop\n{out}')

    def active_after(self, t0: float, n: int, timeout_s: float = 10.0) -> bool:
        """Whether ``n`` non-zero commands arrive after monotonic time ``t0``."""
        return self.side.spin_until(lambda: sum(
            1 for _, u, t in self.commands if t > t0 and np.any(u != 0)) >= n, timeout_s)

    def diag_where(self, cond, timeout_s: float = 10.0):
        """The newest diagnostic meeting ``cond(level, message, values)``, or None."""
        self.side.spin_until(lambda: any(cond(*d) for d in self.diag), timeout_s)
        hits = [d for d in self.diag if cond(*d)]
        return hits[-1] if hits else None

    def close(self):
        for s in self.subs:
            self.side.node.destroy_subscription(s)
        rc = {'sim': self.sim.stop(), 'ctl': self.ctl.stop()}
        return rc


def _forged_publisher(side):
    from sensor_msgs.msg import JointState
    from rail_msgs_py.qos import qos_for
    pub = side.node.create_publisher(JointState, tp.MEASUREMENTS,
                                     qos_for(tp.MEASUREMENTS, 'realtime'))

    def send(stamp_ns, values):
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(stamp_ns), 10 ** 9)
        m.name = list(MEASUREMENT_CHANNELS)
        m.position = [float(v) for v in values]
        pub.publish(m)
    side.spin_until(lambda: pub.get_subscription_count() >= 1, 10)
    return pub, send


GOOD = np.array([0.5, -0.4, 0.01, -0.02, 0.3, 0.2, 0.015, -0.01])
#: the implausible sample's stamp after the newest command received: half a period off
#: the grid, ahead of the stream by the few samples on their way meanwhile
AHEAD_NS = 20_500_000


def _send_until(run, send, make, taken, timeout_s: float = 10.0) -> list:
    """Send ``make()`` (stamp, values) every 0.3 s until ``taken(stamps sent)``: the
    measurement topic is best effort with a short queue (realtime), so on a loaded host one
    forged message can be dropped or overwritten before the controller reads it, which
    would test nothing. Returns the stamps sent (AssertionError if never taken)."""
    sent = []
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        stamp, values = make()
        send(stamp, values)
        sent.append(stamp)
        if run.side.spin_until(lambda: taken(sent), 0.3):     # diagnostics every 0.2 s
            return sent
    raise AssertionError(f'the controller never took the forged message ({len(sent)} sent)')


def _implausible():
    return np.r_[1000.0, GOOD[1], 1000.0, GOOD[3:]]


@pytest.mark.parametrize('defences', [True, False])
def test_a_forged_stamp_far_ahead_and_an_implausible_sample_cannot_take_the_stream(
        ros_env, ros_node, tmp_path, defences):
    """A JointState with the right names stamped 100 s ahead, then one of 1000 m/s^2 /
    1000 m stamped between two real samples, from a second publisher during a realtime
    run: the controller rejects both (counted on /diagnostics), keeps commanding non-zero
    forces on the real stream, answers neither, and names the second publisher. With its
    defences switched off by parameters the same messages lock the real stream out (the
    forces stay zero) and the implausible sample is answered: the failure this test
    exists to catch. (Each forged message is resent until the controller took it: see
    _send_until.)"""
    run = Run(ros_node, ros_env, tmp_path, **({} if defences else NO_DEFENCES))
    pub, send = _forged_publisher(ros_node)
    stamps = lambda: {s for s, _, _ in run.commands}  # noqa: E731
    counted = lambda key: lambda sent: any(  # noqa: E731
        int(v.get(key, 0)) >= 1 for _, _, v in run.diag)
    try:
        ahead = run.commands[-1][0] + 100 * 10 ** 9
        if not defences:                   # the implausible sample first, while it can land
            _send_until(run, send, lambda: (run.commands[-1][0] + AHEAD_NS, _implausible()),
                        lambda sent: bool(stamps() & set(sent)))
            ahead = run.commands[-1][0] + 100 * 10 ** 9
            n0 = len(run.commands)
            _send_until(run, send, lambda: (ahead, GOOD), lambda sent: ahead in stamps())
            # Locked out: the real stream's samples, older than the forged one, are refused,
            # the watchdog trips and ramps the forces to zero, and they stay zero. Judged by
            # the order of the commands (when the trip comes depends on the host's load):
            # from the first zero command after the forgery on, nothing but zeros.
            zero = lambda: next((i for i in range(n0, len(run.commands))  # noqa: E731
                                 if np.all(run.commands[i][1] == 0)), None)
            assert run.side.spin_until(lambda: zero() is not None, 10), \
                'the forces never went to zero'
            i0 = zero()
            ros_node.spin_until(lambda: False, 1.0)
            assert all(np.all(u == 0) for _, u, _ in run.commands[i0:]), \
                'the stream was not locked out'
            return
        t_forged = time.monotonic()
        forged = _send_until(run, send, lambda: (ahead, GOOD), counted('rejected_stamp_ahead'))
        assert run.active_after(t_forged, 500), run.ctl.output()[-2000:]
        bad = _send_until(run, send, lambda: (run.commands[-1][0] + AHEAD_NS, _implausible()),
                          counted('rejected_implausible'))
        t_bad = time.monotonic()
        assert run.active_after(t_bad, 300), run.ctl.output()[-2000:]
        assert not stamps() & set(forged + bad)          # neither was answered
        assert max(np.max(np.abs(u)) for _, u, t in run.commands if t > t_forged) < 30e3
        me = ros_node.node.get_fully_qualified_name()
        d = run.diag_where(lambda lv, msg, v: int(v.get('rejected_stamp_ahead', 0)) >= 1 and
                           int(v.get('rejected_implausible', 0)) >= 1)
        assert d is not None, run.diag[-1:]
        assert int(d[2]['rejected_stamp_ahead']) <= len(forged) and \
            int(d[2]['rejected_implausible']) <= len(bad)
        assert me in d[2]['measurement_publishers'] and \
            '/rail_sim' in d[2]['measurement_publishers']
        # no re-synchronisation: the real stream was never given up for the forged one (a
        # watchdog trip can still come from the host stalling the realtime loop past 50 ms:
        # timing, not a take-over; that the real stream went on
        # being answered is asserted above)
        assert d[2]['resyncs'] == '0'
        assert run.diag_where(lambda lv, msg, v: lv == 1 and 'second source' in msg
                              and me in msg) is not None
    finally:
        ros_node.node.destroy_publisher(pub)
        run.close()


def test_with_exclusive_source_a_second_publisher_is_a_fault_until_it_leaves(
        ros_env, ros_node, tmp_path):
    """exclusive_source: a second publisher on the measurement topic (no message needed:
    the ROS graph shows it) puts the forces at zero with an ERROR naming its node; when
    it leaves, the controller runs on the real stream again."""
    from sensor_msgs.msg import JointState
    from rail_msgs_py.qos import qos_for
    run = Run(ros_node, ros_env, tmp_path, exclusive_source='true')
    me = ros_node.node.get_fully_qualified_name()
    pub = None
    try:
        pub = ros_node.node.create_publisher(JointState, tp.MEASUREMENTS,
                                             qos_for(tp.MEASUREMENTS, 'realtime'))
        err = run.diag_where(lambda lv, msg, v: lv == 2 and 'second source' in msg and
                             me in msg and int(v.get('rejected_source_fault', 0)) > 0)
        assert err is not None, (run.diag[-1:], run.ctl.output()[-2000:])
        assert err[2]['watchdog'] == 'fault' and me in err[2]['measurement_publishers']
        n = len(run.commands)
        assert ros_node.spin_until(lambda: len(run.commands) > n + 5 and
                                   np.all(run.commands[-1][1] == 0), 10)
        ros_node.node.destroy_publisher(pub)
        pub = None
        t_left = time.monotonic()
        assert run.active_after(t_left, 300, 20), run.ctl.output()[-2000:]
    finally:
        if pub is not None:
            ros_node.node.destroy_publisher(pub)
        rc = run.close()
    assert rc['ctl'] == 3, rc                   # the run was degraded: exit code says so
    # the summary line; a loaded host's stall of the realtime stream may add watchdog trips
    # to it, but the stream after the fault is the same stream: never a re-synchronisation
    summary = [ln for ln in run.ctl.output().splitlines() if 'controller_node: DEGRADED' in ln]
    assert summary and '1 source fault(s) (a second publisher)' in summary[-1] and \
        're-synchronisation' not in summary[-1], summary


def _launch(env, tmp_path, *extra):
    # lock-step: the verdict must follow from the controller's faults alone; in realtime a
    # loaded host can stall the stream past the 50 ms watchdog (a trip with the stream
    # still coming is a degraded run too, rightly), which lock-step's plant, waiting for
    # every answer, cannot. The simulator also waits for the controller to be discovered.
    return subprocess.run([sys.executable, '-m', 'rail_bringup.launcher', '--mode', 'lockstep',
                           '--duration', '3.0', '--no-record', *extra], env=env,
                          capture_output=True, text=True, timeout=240)


def test_the_launcher_says_a_degraded_run_is_degraded(ros_env, tmp_path):
    """A run whose controller faulted (every measurement beyond a plausible limit set
    far too low) ends with exit code 3 and a last line DEGRADED naming why; the same run
    with the default limits ends OK (0)."""
    params = tmp_path / 'low.yaml'
    params.write_text('rail_controller:\n  ros__parameters:\n    plausible_acc_m_s2: 0.001\n')
    r = _launch(ros_env, tmp_path, '--params', str(params), '--controller',
                str(_gain_file(tmp_path)))
    last = r.stdout.strip().splitlines()[-1]
    assert r.returncode == 3, r.stdout[-3000:] + r.stderr[-3000:]
    assert last.startswith('[launch] result: DEGRADED: controller: ') and \
        'implausible measurements' in last and last.endswith('(exit code 3)'), last
    r = _launch(ros_env, tmp_path, '--controller', str(_gain_file(tmp_path)))
    last = r.stdout.strip().splitlines()[-1]
    assert r.returncode == 0 and last.startswith('[launch] result: OK'), \
        r.stdout[-3000:] + r.stderr[-3000:]


def test_the_verdict_of_a_run_from_the_controllers_summary():
    from rail_bringup.launcher import verdict
    ok = {'degraded': [], 'updates': 3000, 'rejected': {}}
    assert verdict(0, ok) == (0, 'OK')
    assert verdict(0, dict(ok, rejected={'stamp_ahead': 1})) == \
        (0, 'OK (controller rejected 1 stamp_ahead)')
    assert verdict(0, dict(ok, degraded=['1 re-synchronisation(s) on another stamp stream'])) \
        == (3, 'DEGRADED: controller: 1 re-synchronisation(s) on another stamp stream')
    code, text = verdict(0, dict(ok, updates=0))
    assert code == 3 and 'no update in the whole run (no measurement taken: none' in text
    assert verdict(1, ok) == (1, 'FAILED (see above)')
    assert verdict(0, None)[0] == 1 and verdict(130, ok) == (130, 'INTERRUPTED')


def test_the_simulator_names_a_second_source_of_commands(ros_env, ros_node, tmp_path):
    """A second node publishing on the command topic (the ROS graph shows it; no message
    needed) is a WARN on the simulator's /diagnostics naming both publishers; when it
    leaves, the simulator reports a single source again."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from rail_msgs_py.qos import qos_for
    plant = []

    def on_diag(m):
        plant.extend((st.level[0] if isinstance(st.level, bytes) else int(st.level),
                      st.message, {kv.key: kv.value for kv in st.values})
                     for st in m.status if st.name.endswith(': plant'))
    sub = ros_node.node.create_subscription(DiagnosticArray, tp.DIAGNOSTICS, on_diag, 50)
    run = Run(ros_node, ros_env, tmp_path)
    me = ros_node.node.get_fully_qualified_name()
    pub = None
    try:
        pub = ros_node.node.create_publisher(JointState, tp.ACTUATOR_FORCES_STAMPED,
                                             qos_for(tp.ACTUATOR_FORCES_STAMPED, 'realtime'))
        assert ros_node.spin_until(lambda: any(
            lv == 1 and 'second command source' in msg and me in msg and
            '/rail_controller' in v.get('command_publishers', '') for lv, msg, v in plant),
            20), plant[-1:]
        # the share of plant steps that applied the answer to the sample just before them
        shares = [float(v['fresh_answer_share']) for _, _, v in plant
                  if v.get('fresh_answer_share') not in (None, '', 'None')]
        assert shares and all(0.0 <= x <= 1.0 for x in shares) and shares[-1] > 0, plant[-1:]
        ros_node.node.destroy_publisher(pub)
        pub = None
        n = len(plant)
        assert ros_node.spin_until(lambda: any(
            lv == 0 and v.get('command_publishers') == '/rail_controller'
            for lv, msg, v in plant[n:]), 20), plant[-1:]
    finally:
        if pub is not None:
            ros_node.node.destroy_publisher(pub)
        ros_node.node.destroy_subscription(sub)
        run.close()
    assert 'second command source' in run.sim.output()
