"""Two hosts on one machine: network namespaces joined by a veth pair (rail_bringup.netns),
DDS across it with the Fast DDS profile, the launcher's --netns and --link-down.

Needs root and iproute2's ``ip`` (CI runs as root); skipped with the reason otherwise.
Every address used is one of the namespaces made here (169.254.N.1/.2 on the veth);
nothing is sent on the host's interfaces.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from rail_bringup import netns

sys.path.insert(0, str(Path(__file__).parent))
from ros_helpers import domain_for, wait_for  # noqa: E402

REASON = netns.unavailable_reason()
needs_netns = pytest.mark.skipif(REASON is not None, reason=f'needs root and ip: {REASON}')
DOMAIN = domain_for(__name__)

#: A node that publishes a counter (pub TOPIC HISTORY) or prints what it receives (sub
#: TOPIC HISTORY), reliable, keeping the last 10 (as the command topic) or all.
PUBSUB = textwrap.dedent('''
    import sys, rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Int64
    role, topic, history = sys.argv[1], sys.argv[2], sys.argv[3]
    rclpy.init()
    node = rclpy.create_node('netns_' + role + topic.replace('/', '_'))
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     history=HistoryPolicy.KEEP_ALL if history == 'all' else
                     HistoryPolicy.KEEP_LAST)
    if role == 'pub':
        pub = node.create_publisher(Int64, topic, qos)
        i = 0
        def tick():
            global i
            pub.publish(Int64(data=i)); i += 1
        node.create_timer(0.01, tick)
    else:
        node.create_subscription(Int64, topic, lambda m: print(m.data, flush=True), qos)
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
''')


def _env() -> dict:
    env = dict(os.environ)
    env.update({'ROS_DOMAIN_ID': str(DOMAIN), 'PYTHONUNBUFFERED': '1'})
    return env


def _host_links() -> str:
    return subprocess.run(['ip', '-o', 'link'], capture_output=True, text=True).stdout


class Lines:
    """A process whose stdout lines (integers) are collected by a reader thread."""

    def __init__(self, cmd, env):
        import threading
        self.proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)
        self.values: list[int] = []
        self.other: list[str] = []
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self):
        for line in self.proc.stdout:
            (self.values.append(int(line)) if line.strip().lstrip('-').isdigit()
             else self.other.append(line))

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(2)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@pytest.fixture
def link():
    netns.remove_stale()
    lk = netns.Link(f'{os.getpid()}x{time.monotonic_ns() % 1000}')
    lk.create()
    try:
        yield lk
    finally:
        lk.remove()


# ============================================================== without root / ip
def test_outage_arguments_are_checked_with_reasons():
    assert netns.parse_outage('3:1.5') == netns.Outage(3.0, 1.5)
    for bad, needle in (('3', 'AT:SECONDS'), ('a:1', 'AT:SECONDS'), ('-1:1', 'AT must'),
                        ('1:0', 'SECONDS must'), ('1:nan', 'SECONDS must'),
                        ('inf:1', 'AT must'), ('1:2:3', 'AT:SECONDS')):
        with pytest.raises(ValueError, match=needle):
            netns.parse_outage(bad)
    o = [netns.Outage(4, 1), netns.Outage(1, 1)]
    assert netns.check_outages(o, 10) == sorted(o, key=lambda x: x.at_s)
    with pytest.raises(ValueError, match='overlap'):
        netns.check_outages([netns.Outage(1, 2), netns.Outage(2.5, 1)], 10)
    with pytest.raises(ValueError, match='after the end'):
        netns.check_outages([netns.Outage(10, 1)], 10)


def test_names_fit_the_kernel_and_addresses_are_link_local():
    lk = netns.Link('4194304x999')                      # the largest pid, a test suffix
    for side in netns.SIDES:
        assert len(lk.veth(side)) <= 15
        assert lk.address(side).startswith('169.254.')
    assert lk.address('plant') != lk.address('controller')
    xml = netns.profile_xml(lk.address('plant'), [lk.address(s) for s in netns.SIDES])
    assert '<type>UDPv4</type>' in xml and 'SHM' not in xml
    assert '<useBuiltinTransports>false</useBuiltinTransports>' in xml
    assert 'Multicast' not in xml and '239.' not in xml


def test_unavailable_without_ip_on_path(monkeypatch, tmp_path):
    monkeypatch.setenv('PATH', str(tmp_path))
    assert 'iproute2' in netns.unavailable_reason()


# ============================================================== namespaces and veth
@needs_netns
def test_link_is_made_inside_its_namespaces_and_removed_with_them(link):
    have = netns.namespaces()
    assert link.ns('plant') in have and link.ns('controller') in have
    assert link.veth('plant') not in _host_links()        # never in the host's namespace
    for side in netns.SIDES:
        out = subprocess.run(['ip', '-n', link.ns(side), '-o', 'addr'], capture_output=True,
                             text=True, check=True).stdout
        assert f'inet {link.address(side)}/30' in out and 'inet 127.0.0.1/8' in out
        assert 'inet6 fe80' not in out                    # no IPv6 link-local on the veth
        assert link.operstate(side) == 'UP'
    ping = subprocess.run(['ip', 'netns', 'exec', link.ns('controller'), sys.executable,
                           '-c', 'import socket; s = socket.socket(socket.AF_INET, '
                           'socket.SOCK_DGRAM); s.connect(("%s", 9)); print(s.getsockname()[0])'
                           % link.address('plant')], capture_output=True, text=True)
    assert ping.stdout.strip() == link.address('controller'), ping.stderr
    link.set_up(False)
    assert link.operstate('controller') == 'DOWN'
    link.set_up(True)
    assert wait_for(lambda: link.operstate('plant') == 'UP', 10)
    assert link.remove() == []
    assert not any(link.exists().values())
    assert link.veth('plant') not in _host_links()


@needs_netns
def test_a_killed_runs_namespaces_and_processes_are_removed_at_the_next_start(tmp_path):
    dead = subprocess.Popen(['true'])
    dead.wait()
    stale = netns.Link(str(dead.pid))                   # a launcher no longer running
    stale.create()
    left = subprocess.Popen(stale.command('plant', ['sleep', '120']))
    assert wait_for(lambda: netns._ns_pids(stale.ns('plant')), 10)
    live = netns.Link(str(os.getppid()))                  # a running process's: kept
    live.create()
    try:
        netns.remove_stale()          # (another --netns start on this host may come first)
        assert left.wait(10) is not None                  # its process ended first
        assert not any(stale.exists().values())
        assert all(live.exists().values())
    finally:
        live.remove()
        stale.remove()


@needs_netns
def test_dds_crosses_the_veth_and_an_outage_cuts_only_the_link(link, tmp_path):
    """A publisher on the controller side reaches a subscriber on the plant side over the
    veth; a publisher and a subscriber on the plant side go on talking while the link is
    down (keep all: nothing lost); the cross stream (keep last 10) loses what was sent
    during the outage, more than the writer's history, and resumes by itself."""
    script = tmp_path / 'pubsub.py'
    script.write_text(PUBSUB)
    env = _env()
    py = [sys.executable, str(script)]
    cross = Lines(link.command('plant', [*py, 'sub', '/netns_cross', 'last']),
                  link.env('plant', env, tmp_path))
    local = Lines(link.command('plant', [*py, 'sub', '/netns_local', 'all']),
                  link.env('plant', env, tmp_path))
    pubs = [Lines(link.command('controller', [*py, 'pub', '/netns_cross', 'last']),
                  link.env('controller', env, tmp_path)),
            Lines(link.command('plant', [*py, 'pub', '/netns_local', 'all']),
                  link.env('plant', env, tmp_path))]
    try:
        assert wait_for(lambda: len(cross.values) >= 50 and len(local.values) >= 50, 60), \
            (cross.other[-5:], local.other[-5:])
        link.set_up(False)
        n_local = len(local.values)
        assert wait_for(lambda: len(local.values) >= n_local + 200, 60)
        last_before_up = cross.values[-1]
        link.set_up(True)
        assert wait_for(lambda: cross.values[-1] > last_before_up + 200, 60), cross.values[-3:]
    finally:
        for p in (*pubs, cross, local):
            p.stop()
    gaps = [b - a for a, b in zip(cross.values, cross.values[1:])]
    assert max(gaps) > 10, 'the outage did not cut the cross-namespace stream'
    assert cross.values == sorted(cross.values)
    local_gaps = [b - a for a, b in zip(local.values, local.values[1:])]
    assert local.values == list(range(local.values[0], local.values[-1] + 1)), \
        f'the plant side lost its own traffic: gaps {sorted(local_gaps)[-3:]}'
    print(f'outage: cross stream lost {max(gaps) - 1} samples; the plant side received '
          f'{len(local.values)} in all, largest gap {max(local_gaps) - 1}')


# ============================================================== the launcher's --netns
def _launcher(*args, env=None, stderr=subprocess.PIPE):
    return subprocess.Popen([sys.executable, '-m', 'rail_bringup.launcher', *args],
                            env=env or _env(), stdout=subprocess.PIPE, stderr=stderr,
                            text=True)


def _our_namespaces(pid: int) -> list[str]:
    return [ns for ns in netns.namespaces() if ns.startswith(f'rail-{pid}-')]


def test_launcher_without_ip_says_so_in_one_line_and_exits_2(tmp_path):
    """No ``ip`` on PATH (the launcher itself runs by its absolute path): exit 2 and one
    line on stderr, before any node starts."""
    env = dict(_env(), PATH=str(tmp_path))
    p = _launcher('--netns', '--duration', '1', '--no-record', env=env)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 2, out + err
    assert err.strip().count('\n') == 0 and 'error:' in err and 'iproute2' in err, err
    assert 'started' not in out


def test_launcher_without_root_says_so_in_one_line_and_exits_2():
    """Run as an unprivileged user (setpriv to nobody): exit 2, one line naming root."""
    setpriv = shutil.which('setpriv')
    if os.geteuid() != 0 or setpriv is None:
        pytest.skip('needs root and setpriv to run the launcher as another user')
    probe = subprocess.run([setpriv, '--reuid=65534', '--regid=65534', '--clear-groups',
                            sys.executable, '-c', 'import rail_bringup.launcher'],
                           capture_output=True, text=True, env=_env())
    if probe.returncode:
        pytest.skip(f'user nobody cannot import the launcher here: {probe.stderr[-200:]}')
    p = subprocess.run([setpriv, '--reuid=65534', '--regid=65534', '--clear-groups',
                        sys.executable, '-m', 'rail_bringup.launcher', '--netns',
                        '--duration', '1', '--no-record'], capture_output=True, text=True,
                       env=dict(_env(), HOME='/tmp'), timeout=120)
    assert p.returncode == 2, p.stdout + p.stderr
    assert p.stderr.strip().count('\n') == 0 and 'needs root' in p.stderr, p.stderr
    assert 'started' not in p.stdout


def test_link_down_needs_netns_and_a_valid_outage():
    for args, needle in ((['--link-down', '1:1'], 'needs --netns'),
                         (['--netns', '--link-down', '1'], 'AT:SECONDS'),
                         (['--netns', '--duration', '2', '--run-in', '1', '--link-down', '3:1'],
                          'after the end'),
                         (['--netns', '--link-down', '1:2', '--link-down', '2:1'], 'overlap')):
        p = _launcher(*args, '--no-record')
        out, err = p.communicate(timeout=60)
        assert p.returncode == 2 and needle in err and 'Traceback' not in err, (args, err)


def test_scheduled_transitions_are_checked_with_reasons():
    """--transition AT:TRANSITION: deactivate or activate, at a time in the run, in order;
    else one line and exit 2 before anything starts (the lifecycle tool's AT:COMMAND
    likewise)."""
    for args, needle in ((['--transition', '3:configure'], 'one of deactivate, activate'),
                         (['--transition', 'deactivate'], 'AT:TRANSITION'),
                         (['--transition', 'x:activate'], 'must be a number'),
                         (['--transition', 'nan:activate'], 'finite'),
                         (['--transition=-1:activate'], 'finite'),
                         (['--duration', '2', '--run-in', '1', '--transition', '3:activate'],
                          'after the end of the run'),
                         (['--transition', '5:deactivate', '--transition', '4:activate'],
                          'order of their times')):
        p = _launcher(*args, '--no-record')
        out, err = p.communicate(timeout=60)
        assert p.returncode == 2 and needle in err and 'Traceback' not in err, (args, err)
    from rail_bringup.lifecycle import parse_timed_command
    assert parse_timed_command('4.5:activate') == (4.5, 'activate')
    assert parse_timed_command('get') == (None, 'get')
    for bad in ('4:', ':activate', '1:2:activate', 'inf:get'):
        with pytest.raises(ValueError):
            parse_timed_command(bad)
    r = subprocess.run([sys.executable, '-m', 'rail_bringup.lifecycle', '3:get', '2:get'],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and 'the times go back' in r.stderr, r.stderr


def test_live_view_into_a_missing_namespace_is_one_error_line():
    r = subprocess.run([sys.executable, '-m', 'rail_bringup.live', '--port', '0', '--netns',
                        'rail-no-such-namespace'], capture_output=True, text=True,
                       timeout=60, env=_env())
    assert r.returncode == 2 and 'Traceback' not in r.stderr, r.stderr
    assert "network namespace 'rail-no-such-namespace'" in r.stderr, r.stderr


def _read_bag(path: Path):
    """(measurement-like topics {topic: [(log_ns, stamp_ns, values)]}, diagnostics
    [(log_ns, stamp_ns, name, level, message, values)]), read with rosbags' AnyReader."""
    import numpy as np
    from rosbags.highlevel import AnyReader
    rows, diags = {}, []
    with AnyReader([path]) as reader:
        for conn, log_ns, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec \
                if hasattr(msg, 'header') else None
            if conn.topic == '/diagnostics':
                diags += [(log_ns, stamp, s.name, int(s.level), s.message,
                           {kv.key: kv.value for kv in s.values}) for s in msg.status]
            elif conn.msgtype == 'sensor_msgs/msg/JointState':
                vals = msg.effort if len(msg.effort) else msg.position
                rows.setdefault(conn.topic, []).append((log_ns, stamp, np.array(vals)))
    return rows, diags


def _start_killed_run(tmp_path) -> tuple[int, list[int]]:
    """A --netns run whose launcher is SIGKILLed once its nodes started: its pid and its
    nodes' (left running in its namespaces)."""
    import re
    p = _launcher('--netns', '--duration', '60', '--passive', '--no-record')
    pids, lines = [], []
    t_end = time.monotonic() + 120
    while len(pids) < 2 and time.monotonic() < t_end:
        line = p.stdout.readline()
        if not line:
            break
        lines.append(line)
        m = re.search(r'started (?:sim|controller) \(pid (\d+)\)', line)
        if m:
            pids.append(int(m.group(1)))
    assert len(pids) == 2, ''.join(lines)
    p.kill()
    p.wait()
    p.stdout.close()
    p.stderr.close()
    assert _our_namespaces(p.pid)                       # left behind
    return p.pid, pids


@needs_netns
def test_launcher_netns_run_with_a_link_outage(tmp_path):
    """A realtime --netns run of 8 s with the link down at 4 s for 1 s, started after a
    killed --netns run: the killed run's namespaces and nodes are removed at the start; the
    bag (rosbags) holds every measurement and plant force of the run; no command arrived
    while the link was down, those stamped in the outage answer what crossed before the
    cut (stale), commands resume after it; the plant forces are zero in the outage's
    second half and the simulator reports its actuators passive (stale commands); the
    controller's diagnostics name the stale measurement stream; all namespaces and veth
    ends are gone at the end."""
    import numpy as np

    from rail_bringup.launcher import EXIT_DEGRADED
    from rail_core.control.controller_file import save_controller, static_gain_controller
    killed, killed_nodes = _start_killed_run(tmp_path)
    Dc = np.zeros((4, 8))
    for j, i in enumerate((0, 1, 4, 5)):
        Dc[j, i] = -1500.0
    ctl = save_controller(static_gain_controller(Dc), tmp_path / 'gain.json')
    bag = tmp_path / 'run.mcap'
    # no run-in: the run is the 8 s the samples below are counted on
    p = _launcher('--netns', '--mode', 'realtime', '--duration', '8', '--run-in', '0',
                  '--controller', str(ctl), '--bag', str(bag), '--link-down', '4:1')
    out, err = p.communicate(timeout=600)
    log = out + err
    # the killed run's leftovers went at this start (or at another --netns start on this
    # host meanwhile: any launcher removes them); this run's are gone too
    assert not _our_namespaces(killed) and not _our_namespaces(p.pid), netns.namespaces()
    assert all(wait_for(lambda q=q: not netns._alive(q), 10) for q in killed_nodes)
    assert 'netns: namespaces and veth removed' in out
    host = _host_links()
    assert f'rl{p.pid}p' not in host and f'rl{killed}p' not in host
    assert '[link] link down (--link-down 4:1)' in out and '[link] link up' in out, log[-3000:]
    assert p.returncode == EXIT_DEGRADED, log[-3000:]       # the stream was interrupted
    assert 'Traceback' not in log, log[-3000:]

    rows, diags = _read_bag(bag)
    link = [d for d in diags if d[2] == netns.LINK_STATUS_NAME]
    downs = [d for d in link if d[5]['state'] == 'down']
    assert len(downs) == 1, link
    t_down, s_down = downs[0][0], downs[0][1]
    s_up = next(d[1] for d in link if d[5]['state'] == 'up' and d[0] > t_down)
    # (the fault process acts at the first stamp it sees at or past each time)
    assert 4e9 <= s_down < 5e9 <= s_up

    # measurements and plant forces: every sample from the first recorded to the last
    dt_ns = 10**6
    for topic in ('/rail/measurements', '/rail/plant_forces'):
        k = np.array([r[1] for r in rows[topic]]) // dt_ns
        assert k[0] < s_down // dt_ns and k[-1] == 8000 - 1, (topic, k[0], k[-1])
        assert np.array_equal(np.unique(k), np.arange(k[0], k[-1] + 1)), \
            f'{topic}: {k[-1] - k[0] + 1 - np.unique(k).size} samples missing'

    # commands: before, none answering a sample taken while down, resumed after. Judged by
    # their stamps: the recorder's receive times of the link's own diagnostics lag the
    # link on a loaded host (commands for samples after the link came back can be received
    # before its 'up' report), so a window of receive times is no bound
    cmd = rows['/rail/actuator_forces_stamped']
    assert sum(1 for c in cmd if c[1] < s_down) > 100
    y = rows['/rail/measurements']
    crossed = next(r[1] for r in y if r[0] > t_down)      # the newest one that could cross
    in_outage = [c for c in cmd if s_down <= c[1] < s_up]
    assert all(c[1] <= crossed for c in in_outage), \
        ('a command crossed the cut link', crossed, [c[1] for c in in_outage][-5:])
    resumed = [c for c in cmd if c[1] >= s_up]
    assert len(resumed) > 100
    assert max(np.max(np.abs(c[2])) for c in resumed) > 0         # active again

    # the actuators passive: zero force in the outage's second half, the simulator's word
    f = rows['/rail/plant_forces']
    peak = max(np.max(np.abs(r[2])) for r in f if r[1] < s_down)
    late = [np.max(np.abs(r[2])) for r in f if (s_down + s_up) // 2 <= r[1] < s_up]
    assert peak > 100 and late and max(late) <= 1e-9 * peak, (peak, max(late))
    assert any(d[2].startswith('rail_sim') and 'passive' in d[4] and 'stale' in d[4]
               for d in diags), [d[2:5] for d in diags if d[2].startswith('rail_sim')]
    # the controller named the stale measurement stream (sent while the link was down,
    # delivered after it returned: its diagnostics are reliable)
    stale = [d for d in diags if d[2].startswith('rail_controller') and d[3] == 2
             and 'stale' in d[4] and d[0] > t_down]
    assert stale, [d[2:5] for d in diags if d[2].startswith('rail_controller')][-8:]
    # the bag analysis says what is missing (commands, in the outage) and does not fail
    r = subprocess.run([sys.executable, '-m', 'rail_core.cli', 'bag', 'analyze', str(bag)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    warnings = [ln for ln in r.stderr.splitlines() if 'warning' in ln]
    assert any('/rail/actuator_forces_stamped' in w and 'missing' in w for w in warnings), \
        warnings
    # a realtime simulator does not wait for the recorder: the recording may lack the first
    # samples of a topic (before DDS matched the recorder's reader across the link), never
    # any later one
    late_start = lambda w: ('missing: the first' in w and 'gap' not in w  # noqa: E731
                            and 'the last' not in w)
    assert not any(('/rail/measurements' in w or '/rail/plant_forces' in w)
                   and not late_start(w) for w in warnings), warnings
    _report_outage(f, cmd, t_down, s_down, s_up)


def _report_outage(f, cmd, t_down, s_down, s_up) -> None:
    """Print the measured figures (not asserted: they depend on the host's load)."""
    import numpy as np
    last_cmd = max((c for c in cmd if c[0] < t_down), key=lambda c: c[0])
    fk = [r for r in f if last_cmd[1] <= r[1] < s_up]
    zero_at = next((r for r in fk if np.max(np.abs(r[2])) < 0.01 * np.max(np.abs(fk[0][2]))),
                   None)
    first_after = min(c[1] for c in cmd if c[1] >= s_up)
    print(f'outage {s_down * 1e-9:.3f}-{s_up * 1e-9:.3f} s: plant forces below 1 % '
          f'{(zero_at[1] - last_cmd[1]) * 1e-6:.0f} ms of simulation time after the last '
          f'command\'s stamp; first command after the link returned stamped '
          f'{(first_after - s_up) * 1e-6:.0f} ms after it')


def _wait_line(p, pattern: str, timeout_s: float = 120) -> list[str]:
    import re
    lines = []
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        line = p.stdout.readline()
        if not line:
            break
        lines.append(line)
        if re.search(pattern, line):
            return lines
    raise AssertionError(f'no line /{pattern}/ in:\n' + ''.join(lines[-30:]))


@needs_netns
def test_launcher_removes_the_link_on_ctrl_c():
    """Ctrl-C once the simulator runs (its plant built: a node still starting may take
    longer than the launcher's first stop timeout on a loaded host, which is not what
    this test is about): exit 130, the link removed."""
    p = _launcher('--netns', '--duration', '60', '--passive', '--no-record',
                  stderr=subprocess.STDOUT)
    try:
        _wait_line(p, r'\[rail_sim\]: plant: ', 300)
        assert _our_namespaces(p.pid)
        p.send_signal(2)
        out, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, out[-3000:]
    assert 'netns: namespaces and veth removed' in out
    assert not _our_namespaces(p.pid) and f'rl{p.pid}p' not in _host_links()


@needs_netns
def test_launcher_removes_the_link_when_the_run_fails(tmp_path):
    """A controller file for another rate: the controller refuses it, the run fails
    (exit 1), and the link is removed all the same."""
    import numpy as np

    from rail_core.control.controller_file import save_controller, static_gain_controller
    ctl = save_controller(static_gain_controller(np.zeros((4, 8)), rate_hz=500.0),
                          tmp_path / 'c500.json')
    p = _launcher('--netns', '--duration', '5', '--controller', str(ctl), '--no-record')
    out, err = p.communicate(timeout=300)
    assert p.returncode == 1, out[-2000:] + err[-2000:]
    assert 'netns: namespaces and veth removed' in out
    assert not _our_namespaces(p.pid) and f'rl{p.pid}p' not in _host_links()


def _transitions(path: Path) -> list[tuple]:
    """(start state, goal state) of each event the bag holds on
    /rail_controller/transition_event, in order."""
    from rosbags.highlevel import AnyReader
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections
                 if c.topic == '/rail_controller/transition_event']
        events = [reader.deserialize(raw, conn.msgtype)
                  for conn, _, raw in reader.messages(connections=conns)]
    return [(e.start_state.label, e.goal_state.label) for e in events]


@needs_netns
def test_hil_run_live_view_across_the_namespaces_and_scheduled_transitions(tmp_path):
    """The HIL bench in one run: realtime, --netns, the live view (its server in the
    host's namespace, its DDS reader on the plant's side: a WebSocket client here receives
    the run), and the controller deactivated at 3 s and activated again at 4.5 s of
    simulation time by --transition, across the link. The bag holds both transitions, the
    commands are zeros over a stretch after 3 s (and only then) and the law's forces
    before and after it; the launcher reports every process's exit code 0."""
    import re
    import threading

    import numpy as np

    from rail_bringup.live_client import FoxgloveClient
    from rail_core.control.controller_file import save_controller, static_gain_controller
    Dc = np.zeros((4, 8))
    for j, i in enumerate((0, 1, 4, 5)):
        Dc[j, i] = -1500.0
    ctl = save_controller(static_gain_controller(Dc), tmp_path / 'gain.json')
    bag = tmp_path / 'hil.mcap'
    p = _launcher('--netns', '--live', '--live-port', '0', '--mode', 'realtime',
                  '--duration', '7', '--run-in', '0', '--controller', str(ctl),
                  '--bag', str(bag), '--transition', '3:deactivate',
                  '--transition', '4.5:activate', stderr=subprocess.STDOUT)
    lines, t_live = [], []
    client = None
    try:
        lines += _wait_line(p, r'\[live\] Foxglove WebSocket: ws://127\.0\.0\.1:(\d+)', 300)
        port = int(re.search(r'ws://127\.0\.0\.1:(\d+)', lines[-1]).group(1))
        # the rest of the output read meanwhile (a full pipe would stall the nodes)
        reader = threading.Thread(target=lambda: lines.extend(p.stdout), daemon=True)
        reader.start()
        client = FoxgloveClient('127.0.0.1', port, timeout_s=1.0)
        channels = client.wait_for_channels(['/rail/measurements'], 60)
        client.subscribe([channels['/rail/measurements']['id']])
        t_end = time.monotonic() + 600
        while p.poll() is None and time.monotonic() < t_end:
            try:
                kind, msg = client.recv()
            except TimeoutError:
                continue
            except OSError:                   # the server went (ConnectionError among them)
                break
            if kind == 'message':
                t_live.append(json.loads(msg[2])['t_s'])
        p.wait(120)
        reader.join(30)
    finally:
        if client is not None:
            client.close()
        if p.poll() is None:
            p.kill()
            p.wait()
    out = ''.join(lines)
    assert p.returncode == 0, out[-3000:]
    assert re.search(r'exit codes: sim 0, controller 0, recorder 0, live 0, transitions 0',
                     out), out[-3000:]
    assert re.search(r'/rail_controller: at t = 3(\.\d+)? s: deactivate: active -> inactive',
                     out) and re.search(r'at t = 4\.5\d* s: activate: inactive -> active',
                                        out), out[-3000:]
    assert 'netns: namespaces and veth removed' in out and not _our_namespaces(p.pid)
    # the live view served the plant side's measurements to this namespace, over the run
    t_live = np.array(t_live)
    assert t_live.size > 100 and t_live.max() > 5.0, t_live[-5:]
    # configure, activate by the launcher; then deactivate, activate (each passes through
    # its transition state)
    assert _transitions(bag)[-4:] == [('active', 'deactivating'), ('deactivating', 'inactive'),
                                      ('inactive', 'activating'), ('activating', 'active')], \
        _transitions(bag)
    cmd = _read_bag(bag)[0]['/rail/actuator_forces_stamped']
    stamps = np.array([c[1] for c in cmd]) * 1e-9
    zero = np.array([np.all(c[2] == 0.0) for c in cmd])
    # the deactivated stretch: the longest run of zero commands after 3 s (a loaded host
    # may stall the stream past the watchdog's 50 ms elsewhere, a few zeros of its own)
    edges = np.flatnonzero(np.diff(np.r_[0, (zero & (stamps >= 3.0)).astype(int), 0]))
    starts, ends = edges[::2], edges[1::2]                 # [start, end) of each run
    assert starts.size, 'no zero command after the deactivation'
    j = int(np.argmax(ends - starts))
    i0, i1 = starts[j], ends[j]
    assert i1 < len(cmd), 'the law did not resume after the activation'
    s0, s1 = stamps[i0], stamps[i1]          # s1: the first command of the law again
    # off from after 3 s until the activation (asked for at 4.5 s); the law's forces
    # before and after it, up to the run's end (where the watchdog ramps to zero)
    assert s1 > 4.5 - 0.05 and s1 - s0 >= 0.5, (s0, s1)
    before = ~zero[(stamps > 0.5) & (stamps < 3.0)]
    after = ~zero[(stamps > s1) & (stamps < 6.9)]
    assert before.size > 500 and before.mean() > 0.9, before.mean()
    assert after.size > 500 and after.mean() > 0.9, 'zeros after the activation'
