"""Two hosts on one machine: network namespaces joined by a veth pair (rail_bringup.netns),
DDS across it with the Fast DDS profile, the launcher's --netns and --link-down.

Needs root and iproute2's ``ip`` (CI runs as root); skipped with the reason otherwise.
Every address used is one of the namespaces made here (169.254.N.1/.2 on the veth);
nothing is sent on the host's interfaces.
"""
from __future__ import annotations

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

#: A node that publishes a counter (pub TOPIC) or prints what it receives (sub TOPIC),
#: reliable keep-last 10 as the command topic.
PUBSUB = textwrap.dedent('''
    import sys, rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Int64
    role, topic = sys.argv[1], sys.argv[2]
    rclpy.init()
    node = rclpy.create_node('netns_' + role + topic.replace('/', '_'))
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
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
        removed = netns.remove_stale()
        assert set(removed) >= {stale.ns('plant'), stale.ns('controller')}
        assert left.wait(10) is not None                  # its process ended first
        assert not any(stale.exists().values())
        assert all(live.exists().values())
    finally:
        live.remove()
        stale.remove()


@needs_netns
def test_dds_crosses_the_veth_and_an_outage_cuts_only_the_link(link, tmp_path):
    """A publisher on the controller side reaches a subscriber on the plant side over the
    veth (UDPv4 only: with shared memory the outage would not cut it); a publisher and a
    subscriber on the plant side go on talking while the link is down; the cross stream
    loses what was sent during the outage (more than the writer's history of 10) and
    resumes by itself."""
    script = tmp_path / 'pubsub.py'
    script.write_text(PUBSUB)
    env = _env()
    py = [sys.executable, str(script)]
    cross = Lines(link.command('plant', [*py, 'sub', '/netns_cross']),
                  link.env('plant', env, tmp_path))
    local = Lines(link.command('plant', [*py, 'sub', '/netns_local']),
                  link.env('plant', env, tmp_path))
    pubs = [Lines(link.command('controller', [*py, 'pub', '/netns_cross']),
                  link.env('controller', env, tmp_path)),
            Lines(link.command('plant', [*py, 'pub', '/netns_local']),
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
    assert max(local_gaps) <= 10, 'the plant side lost its own traffic during the outage'
    print(f'outage: cross stream lost {max(gaps) - 1} samples; the plant side received '
          f'{len(local.values)} in all, largest gap {max(local_gaps) - 1}')
