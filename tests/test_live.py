"""The live view (rail_bringup.live): a run served to Foxglove over its WebSocket protocol.

ROS-free: the rolling Wz is the offline Wz (rail_core.comfort.ride_index_wz) of the last
window, lost samples held and counted; the reader QoS is best effort for every data topic;
the shipped layout is the generated one and plots only fields the channels carry.

Real processes (launcher with --live, simulator, controller, live view over DDS on
loopback; the test's own WebSocket client, rail_bringup.live_client): every channel is
advertised, the measurement messages carry the 8 values the simulator published, the
forces and the loop health arrive, the rolling Wz is finite and positive (and equal to
the offline Wz of the same samples); a lock-step run completes, every sample recorded,
while the live view is stopped (SIGSTOP) throughout, so it never paces the loop.
"""
from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from rclpy.qos import ReliabilityPolicy

from rail_bringup import live
from rail_bringup.dds_profile import local_udp_env
from rail_bringup.live_client import FoxgloveClient
from rail_core.comfort import ride_index_wz
from rail_core.control.controller_file import save_controller, static_gain_controller
from rail_msgs_py import channels as ch
from rail_msgs_py import topics as tp
from rail_msgs_py.qos import LOCKSTEP_QOS

sys.path.insert(0, str(Path(__file__).parent))
from ros_helpers import RosSide, ros_env, wait_for  # noqa: E402,F401

ROOT = Path(__file__).resolve().parents[1]
EPS = np.finfo(float).eps


# ------------------------------------------------------------------------ ROS-free
def test_rolling_wz_is_the_offline_wz_of_the_last_window():
    fs, window_s = 200.0, 3.0
    rng = np.random.default_rng(3)
    x = rng.standard_normal((int(7.3 * fs), 4)) * [0.1, 0.2, 0.3, 0.4]
    r = live.RollingWz(fs, window_s)
    for k in range(int(live.MIN_WZ_S * fs) - 1):
        r.push(k, x[k])
    assert r.wz() is None                        # less than 2.5 s in
    for k in range(int(live.MIN_WZ_S * fs) - 1, len(x)):
        r.push(k, x[k])
    got = r.wz()
    n = int(window_s * fs)                       # the ring has wrapped twice
    assert got['samples'] == n and got['held'] == 0 and got['last_k'] == len(x) - 1
    assert got['first_k'] == len(x) - n
    want = [ride_index_wz(x[-n:, j], fs) for j in range(4)]
    assert got['wz'] == want                     # the same samples, the same arithmetic


def test_rolling_wz_holds_lost_samples_and_ignores_repeats():
    fs = 100.0
    r = live.RollingWz(fs, 3.0)
    x = np.arange(400.0)[:, None] * np.ones(4)
    for k in [*range(0, 200), 150, *range(205, 400)]:   # a repeat, then 5 lost
        r.push(k, x[k])
    assert r.ignored == 1
    got = r.wz()
    assert got['held'] == 5 and got['samples'] == 300
    held = x[100:400].copy()
    held[100:105] = x[199]                       # samples 200..204 hold sample 199
    assert np.array_equal(r.ordered(), held)
    assert got['wz'] == [ride_index_wz(held[:, j], fs) for j in range(4)]


def test_rolling_wz_starts_afresh_on_a_new_run():
    fs = 100.0
    r = live.RollingWz(fs, 3.0)
    for k in range(500):
        r.push(k, np.ones(4))
    for k in range(300):                         # a new run: its stamps start at 0 again
        r.push(k, np.full(4, 2.0))
    got = r.wz()
    assert got['first_k'] == 0 and got['last_k'] == 299 and got['held'] == 0
    assert np.array_equal(r.ordered(), np.full((300, 4), 2.0))


def test_bad_rolling_wz_set_up_is_refused():
    with pytest.raises(ValueError, match='window_s'):
        live.RollingWz(1000.0, 1.0)
    with pytest.raises(ValueError):
        live.RollingWz(20.0, 10.0)               # Nyquist below the filter's band


def test_every_data_topic_is_read_best_effort_in_either_mode():
    for topic in live.SIGNAL_TOPICS:
        q = live.live_qos(topic)
        assert q.reliability == ReliabilityPolicy.BEST_EFFORT and q.depth == live.DEPTH
        # the lock-step writers are reliable keep-all: a reliable reader would pace them
        assert LOCKSTEP_QOS.reliability == ReliabilityPolicy.RELIABLE
    assert live.live_qos(tp.DIAGNOSTICS).reliability == ReliabilityPolicy.RELIABLE
    with pytest.raises(ValueError):
        live.live_qos('/not/a/rail/topic')


def test_the_live_view_talks_udp_only_and_stays_on_this_host(tmp_path):
    """The environment the launcher gives the readers that may stall (the live view, the
    recorder)."""
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_STATIC_PEERS': '10.0.0.9',
           'FASTDDS_DEFAULT_PROFILES_FILE': '/elsewhere.xml', 'ROS_DOMAIN_ID': '7'}
    out = local_udp_env(env, tmp_path)
    xml = Path(out['FASTDDS_DEFAULT_PROFILES_FILE']).read_text()
    assert out['FASTRTPS_DEFAULT_PROFILES_FILE'] == out['FASTDDS_DEFAULT_PROFILES_FILE']
    assert Path(out['FASTDDS_DEFAULT_PROFILES_FILE']).parent == tmp_path
    # the profile is only taken as it is with SUBNET; it alone keeps the traffic local
    assert out['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET' and 'ROS_STATIC_PEERS' not in out
    assert out['ROS_DOMAIN_ID'] == '7'
    assert '<type>UDPv4</type>' in xml and 'SHM' not in xml
    assert '<useBuiltinTransports>false</useBuiltinTransports>' in xml
    addresses = set(re.findall(r'<address>([^<]*)</address>', xml))
    assert addresses == {'127.0.0.1'}, addresses
    assert 'multicast' not in xml.lower()
    other = local_udp_env({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}, tmp_path)
    assert other == {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET',
                     'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}


def _panels(node):
    if node.get('type') == 'panel':
        yield node
    for item in node.get('items', []):
        yield from _panels(item['content'])


def test_the_shipped_layout_is_generated_and_plots_what_the_channels_carry():
    shipped = (ROOT / 'ros2_ws' / 'foxglove_layout.json').read_text()
    assert shipped == live.layout_json()
    fields = {t: set(live.signal_schema(tp.topic_spec(t).channels, '')['properties'])
              for t in live.SIGNAL_TOPICS}
    fields[live.LIVE_WZ] = set(live.wz_schema()['properties'])
    paths = []
    for panel in _panels(json.loads(shipped)['content']):
        cfg = panel['config']
        paths += [p['value'] for p in cfg.get('paths', [])]
        paths += [cfg[k] for k in ('path', 'topicPath') if k in cfg]
    plotted = {p for p in paths}
    for path in plotted:
        topic = next(t for t in sorted(live.CHANNELS, key=len, reverse=True)
                     if path == t or path.startswith(t + '.'))
        rest = path[len(topic) + 1:]
        if topic in fields:
            assert rest in fields[topic], path
    for names in (ch.ACC_CHANNELS, ch.DEFL_CHANNELS):
        assert {f'{tp.MEASUREMENTS}.{n}' for n in names} <= plotted
    for topic in (tp.ACTUATOR_FORCES_STAMPED, tp.PLANT_FORCES):
        assert {f'{topic}.{n}' for n in ch.ACTUATOR_CHANNELS} <= plotted
    assert {f'{live.LIVE_WZ}.{p}' for p in ch.POSITIONS} <= plotted
    assert {f'{live.LIVE_HEALTH}.{r}.level' for r in ('simulator', 'controller')} <= plotted


def test_a_port_in_use_is_one_error_line_before_any_node_starts(ros_env):
    import socket
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run([sys.executable, '-m', 'rail_bringup.launcher', '--live',
                            '--live-port', str(port), '--no-record'], env=ros_env,
                           capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stdout + r.stderr
    errors = [ln for ln in r.stderr.splitlines() if 'error:' in ln]
    assert len(errors) == 1 and f'--live-port: cannot listen on 127.0.0.1:{port}' in \
        errors[0], r.stderr
    assert 'Traceback' not in r.stderr and 'started' not in r.stdout


# ------------------------------------------------------------------------ processes
class Launch:
    """The launcher as a process, its output in a file read while it runs."""

    def __init__(self, args, env, log_path: Path):
        self.log = open(log_path, 'w+')
        self.proc = subprocess.Popen([sys.executable, '-m', 'rail_bringup.launcher', *args],
                                     env=env, stdout=self.log, stderr=subprocess.STDOUT,
                                     start_new_session=True)

    def output(self) -> str:
        if self.log.closed:
            return self.text
        self.log.flush()
        self.log.seek(0)
        return self.log.read()

    def find(self, pattern: str, timeout_s: float = 120.0):
        """The first match of ``pattern`` in the output, waiting for it; None when the
        launcher ends or the time passes without it."""
        found = []

        def seen():
            m = re.search(pattern, self.output())
            if m:
                found.append(m)
            return bool(m) or self.proc.poll() is not None
        wait_for(seen, timeout_s)
        return found[0] if found else None

    def close(self) -> int:
        try:
            return self.proc.wait(240)
        finally:
            if self.proc.poll() is None:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
            if not self.log.closed:
                self.text = self.output()
                self.log.close()


def _gain_file(tmp_path: Path) -> str:
    Dc = np.zeros((4, 8))
    for j, (ia, idf) in enumerate([(0, 2), (1, 3), (4, 6), (5, 7)]):
        Dc[j, ia], Dc[j, idf] = -1500.0, -1e4
    return str(save_controller(static_gain_controller(Dc), tmp_path / 'gain.json'))


class ClientThread(threading.Thread):
    """Connects, subscribes to every channel as it is advertised, collects the messages
    (topic -> list of (log time, decoded JSON)) until the server goes or :meth:`stop`."""

    def __init__(self, port: int):
        super().__init__(daemon=True)
        self.client = FoxgloveClient('127.0.0.1', port, timeout_s=1.0)
        self.messages = {}
        self.topics = {}             # subscription id -> topic
        self.times = []              # the server's time broadcasts (ns)
        self.error = None
        self._halt = threading.Event()

    def run(self):
        import socket
        c = self.client
        try:
            while not self._halt.is_set():
                try:
                    kind, msg = c.recv()
                except socket.timeout:
                    continue
                if kind == 'json' and msg.get('op') == 'advertise':
                    c.subscribe(ch_['id'] for ch_ in msg['channels'])
                elif kind == 'time':
                    self.times.append(msg)
                elif kind == 'message':
                    if msg[0] not in self.topics:
                        self.topics[msg[0]] = c.channels[c.subscriptions[msg[0]]]['topic']
                    topic = self.topics[msg[0]]
                    self.messages.setdefault(topic, []).append((msg[1], json.loads(msg[2])))
        except ConnectionError:
            pass
        except Exception as exc:            # noqa: BLE001 (reported by the test)
            self.error = exc

    def stop(self):
        self._halt.set()
        self.join(10)
        self.client.close()


@pytest.fixture()
def ros_side(ros_env):
    side = RosSide('test_live_side')
    try:
        yield side
    finally:
        side.close()


def test_live_view_serves_the_run_over_the_foxglove_websocket_protocol(ros_side, ros_env,
                                                                        tmp_path):
    from sensor_msgs.msg import JointState
    published = {}                               # stamp ns -> the simulator's 8 values
    run = Launch(['--mode', 'lockstep', '--duration', '6', '--no-record', '--live',
                  '--live-port', '0', '--controller', _gain_file(tmp_path)], ros_env,
                 tmp_path / 'launch.log')
    client = None
    try:
        m = run.find(r'\[live\] Foxglove WebSocket: ws://127\.0\.0\.1:(\d+)')
        assert m, run.output()
        # subscribed once the live view is (the simulator starts with 2 subscribers; a
        # reliable reader: every sample of the lock-step run)
        ros_side.node.create_subscription(
            JointState, tp.MEASUREMENTS,
            lambda m: published.__setitem__(
                m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, np.array(m.position)),
            LOCKSTEP_QOS)
        client = ClientThread(int(m.group(1)))
        assert client.client.subprotocol in ('foxglove.sdk.v1', 'foxglove.websocket.v1')
        client.start()
        ros_side.spin_until(lambda: run.proc.poll() is not None, 240)
        code = run.close()
    finally:
        if client is not None:
            client.stop()
        if run.proc.poll() is None:
            run.close()
    out = run.output()
    assert code == 0, out
    assert re.search(r'exit codes: sim 0, controller 0, live 0', out), out
    assert client.error is None, client.error
    assert client.client.advertised == set(live.CHANNELS)
    got = client.messages
    assert set(got) == set(live.CHANNELS), {t: len(v) for t, v in got.items()}
    _check_signals(got, published)
    # the app's clock: the simulation's, as far as the newest sample forwarded
    times = client.times
    assert times and times == sorted(times), times[-10:]
    assert times[-1] >= max(t for t, _ in got[tp.MEASUREMENTS])
    _check_wz(got[live.LIVE_WZ], published)
    health = [m for _, m in got[live.LIVE_HEALTH]]
    assert any({'simulator', 'controller'} <= set(m) for m in health), health[-1]
    last = next(m for m in reversed(health) if 'simulator' in m)['simulator']
    assert last['level'] in (0, 1, 2) and isinstance(last['values']['steps'], float)


def _check_signals(got, published):
    names = list(ch.MEASUREMENT_CHANNELS)
    matched = 0
    for t_ns, m in got[tp.MEASUREMENTS]:
        assert set(names) <= set(m), m
        stamp = m['stamp']['sec'] * 10**9 + m['stamp']['nsec']
        assert stamp == t_ns                     # the log time is the sample's stamp
        if stamp in published:
            vals = np.array([m[n] for n in names])
            want = published[stamp]
            assert np.all(np.abs(vals - want) <= 2 * EPS * np.abs(want)), (stamp, vals, want)
            matched += 1
    assert matched >= 10, (matched, len(got[tp.MEASUREMENTS]), len(published))
    for topic in (tp.ACTUATOR_FORCES_STAMPED, tp.PLANT_FORCES):
        for _, m in got[topic]:
            assert all(math.isfinite(m[n]) for n in ch.ACTUATOR_CHANNELS), m


def _check_wz(messages, published):
    assert messages, 'no rolling Wz'
    compared = 0
    for _, m in messages:
        wz = [m[p] for p in ch.POSITIONS]
        assert all(math.isfinite(w) and w > 0 for w in wz), m
        stamps = range(m['first_stamp_ns'], m['last_stamp_ns'] + 1, 10**6)   # 1 kHz grid
        assert len(stamps) == m['samples'] and m['samples'] >= live.MIN_WZ_S * 1000
        if m['held'] == 0 and all(s in published for s in stamps):
            idx = [ch.MEASUREMENT_CHANNELS.index(n) for n in ch.ACC_CHANNELS]
            acc = np.array([published[s][idx] for s in stamps])
            want = [ride_index_wz(acc[:, j], 1000.0) for j in range(4)]
            assert np.allclose(wz, want, rtol=1e-12, atol=0), (wz, want)
            compared += 1
    # a window with a sample the live view lost (held) is not the offline Wz of the
    # simulator's samples: compared are the windows without
    print(f'rolling Wz: {len(messages)} messages, {compared} compared with the offline Wz '
          f"(samples held per window: {[m['held'] for _, m in messages]})")


def test_a_stopped_live_view_never_paces_the_lockstep_loop(ros_env, tmp_path):
    """SIGSTOP the live view as the lock-step run starts, SIGCONT it once the simulator is
    done. No recorder: the controller, answering each sample, is then the only other
    reader, so a simulator's writer can only fill up (a publish refused, the simulator
    waiting and saying so) or end unacknowledged on the live view's account. A reliable
    keep-all live reader does both (checked: 'a reader is a full writer history behind',
    'not acknowledged'); a best-effort one neither. Nor may a writer wait on the stopped
    process's transport: over shared memory the controller's publish waited 1 s, twice,
    and its watchdog tripped; the live view talks UDP only."""
    n = 6000                   # more samples than a keep-all writer holds for a reader
    run = Launch(['--mode', 'lockstep', '--duration', str(n / 1000), '--run-in', '0',
                  '--no-record',
                  '--live', '--live-port', '0', '--controller', _gain_file(tmp_path)],
                 ros_env, tmp_path / 'launch.log')
    pid = None
    try:
        m = run.find(r'started live \(pid (\d+)\)')
        assert m, run.output()
        pid = int(m.group(1))
        assert run.find(r'lock-step start: 2 measurement subscriber'), run.output()
        # the live view's participant has no shared memory (a writer's shared-memory port
        # health check waits 1 s per publish on a reader stopped like this)
        shm = {ln.split()[-1] for ln in Path(f'/proc/{pid}/maps').read_text().splitlines()
               if '/dev/shm/fastrtps' in ln}
        assert not shm, shm
        os.kill(pid, signal.SIGSTOP)
        done = run.find(r'\[rail_sim\]: done: (\d+) steps', 240)
        os.kill(pid, signal.SIGCONT)
        code = run.close()
    finally:
        if pid is not None and run.proc.poll() is None:
            os.kill(pid, signal.SIGCONT)
            run.close()
    out = run.output()
    assert done and int(done.group(1)) == n, out
    assert 'full writer history behind' not in out, out
    assert 'not acknowledged' not in out, out
    assert code == 0 and 'exit codes: sim 0, controller 0, live 0' in out, out
