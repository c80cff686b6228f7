"""Two hosts on one machine: network namespaces joined by a veth pair, and link faults.

A HIL bench has a plant computer (simulator, recorder) and a controller computer joined
by a network cable. :class:`Link` stands in for it on one machine: two network
namespaces, ``rail-<tag>-plant`` and ``rail-<tag>-controller`` (``tag`` = the launcher's
pid), joined by a veth pair ``rl<tag>p`` / ``rl<tag>c`` with the link-local addresses
``169.254.N.1`` (plant) and ``169.254.N.2`` (controller) on a /30. Both ends are created
inside their namespaces (nothing of it is ever in the host's), loopback in each is up,
IPv6 address generation is off on the veth ends and each knows the other's hardware
address (a permanent neighbour entry: no ARP), so nothing but what DDS sends crosses it,
and a datagram sent while the link is down is dropped at once (an unresolved neighbour
would queue the last hundred and deliver them, stale, when the link returns).
A process enters its side with ``ip netns exec NS ...`` (:meth:`Link.command`; ``ip``
execs the command, so the pid is the node's own).

DDS: each side's processes get a Fast DDS XML profile (:func:`profile_xml`, through
``FASTRTPS_DEFAULT_PROFILES_FILE`` / ``FASTDDS_DEFAULT_PROFILES_FILE``;
:mod:`rail_bringup.dds_profile`) with UDPv4 as the only transport (no shared memory: ``/dev/shm`` is the same in both namespaces and would
carry the traffic past the link), the interface white list holding that side's veth
address only, unicast discovery to static initial peers (both ends' addresses: the other
host, and the processes of the same host, which reach each other through the kernel's
local route, also while the veth is down), no multicast locator.
``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` makes rmw_fastrtps take the profile as it is
(``LOCALHOST`` would add a 127.0.0.1 peer and an any-address locator).

Link faults (:class:`Outage`, ``--link-down AT:SECONDS``): ``python -m rail_bringup.netns
faults ...`` runs on the plant side, reads the stamps of ``/rail/measurements`` (the
simulator's clock) and takes the controller's end of the veth down at stamp ``AT`` and up
again at ``AT + SECONDS`` (``ip link set dev VETH down/up``): the plant side then sees no
carrier, as with a pulled cable; its own traffic (simulator to recorder) goes on.

Clean-up: :meth:`Link.remove` deletes both namespaces (the veth pair goes with them), on
every way out of the launcher; a run killed before it could (SIGKILL) leaves its
namespaces behind, and :func:`remove_stale` deletes those of launchers no longer running
(their processes first) at the next start.
"""
from __future__ import annotations

import argparse
import math
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence

from rail_bringup.dds_profile import udp_only_env, udp_only_xml

__all__ = ['Link', 'Hosts', 'Outage', 'NetnsError', 'unavailable_reason', 'profile_xml',
           'remove_stale', 'parse_outage', 'check_outages', 'SIDES', 'NODE_SIDE',
           'LINK_STATUS_NAME', 'enter_namespace']

SIDES = ('plant', 'controller')
#: Which host each launcher process runs on (the lifecycle client drives the controller
#: from its own host; the live view watches the plant's topics).
NODE_SIDE = {'sim': 'plant', 'recorder': 'plant', 'live': 'plant', 'controller': 'controller',
             'lifecycle': 'controller', 'transitions': 'controller'}
_NS_RE = re.compile(r'^rail-(\d+)(?:x\d+)?-(plant|controller)$')
#: Participants per side the discovery announcements reach (Fast DDS's port range).
MAX_PARTICIPANTS_PER_SIDE = 8


class NetnsError(RuntimeError):
    """A step of setting up or changing the link failed (one line: the command and why)."""


def unavailable_reason(ip: Optional[str] = None) -> Optional[str]:
    """Why two namespaces cannot be made here (one line), None if they can: they need
    root (CAP_SYS_ADMIN, CAP_NET_ADMIN) and iproute2's ``ip``."""
    if (ip or shutil.which('ip')) is None:
        return "--netns needs iproute2's ip (not found on PATH)"
    if os.geteuid() != 0:
        return ('--netns needs root (it creates network namespaces and a veth pair); '
                f'running as uid {os.geteuid()}')
    return None


def _ip_path() -> str:
    ip = shutil.which('ip')
    if ip is None:
        raise NetnsError("iproute2's ip not found on PATH")
    return ip


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run([_ip_path(), *args], capture_output=True, text=True,
                       stdin=subprocess.DEVNULL)
    if check and r.returncode:
        why = (r.stderr.strip() or r.stdout.strip() or f'exit code {r.returncode}')
        raise NetnsError(f"ip {' '.join(args)}: {why.splitlines()[-1]}")
    return r


def namespaces() -> List[str]:
    """The named network namespaces (``ip netns list``)."""
    r = _ip('netns', 'list', check=False)
    return [line.split()[0] for line in r.stdout.splitlines() if line.strip()]


_CLONE_NEWNET = 0x40000000


def enter_namespace(name: str) -> None:
    """Move the calling thread into the named network namespace ``name`` (``setns`` on
    ``/run/netns/NAME``, as ``ip netns exec`` does for a whole process). Sockets made
    before keep their namespace, threads started after inherit the new one: a process
    that listens here first and then enters ``name`` serves, in this namespace, what it
    reads in the other (the live view of a --netns run). NetnsError with the reason."""
    import ctypes
    path = f'/run/netns/{name}'
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    except OSError as exc:
        raise NetnsError(f'network namespace {name!r}: {exc.strerror} ({path})') from None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.setns(fd, _CLONE_NEWNET) != 0:
            err = ctypes.get_errno()
            raise NetnsError(f'cannot enter network namespace {name!r}: '
                             f'{os.strerror(err)}')
    finally:
        os.close(fd)


@dataclass(frozen=True)
class Link:
    """The two namespaces of one run, their veth ends and addresses."""
    tag: str

    @classmethod
    def for_this_process(cls) -> 'Link':
        return cls(str(os.getpid()))

    def ns(self, side: str) -> str:
        return f'rail-{self.tag}-{_side(side)}'

    def veth(self, side: str) -> str:
        return f'rl{self.tag}{_side(side)[0]}'            # <= 15 characters (IFNAMSIZ)

    def address(self, side: str) -> str:
        third = 1 + int(re.sub(r'\D', '', self.tag) or 0) % 254
        return f'169.254.{third}.{1 if _side(side) == "plant" else 2}'

    def other(self, side: str) -> str:
        return SIDES[1 - SIDES.index(_side(side))]

    # ------------------------------------------------------------------ life cycle
    def create(self) -> None:
        """Both namespaces, loopback up, the veth pair with its addresses, up. On a
        failure whatever was made is removed again and :class:`NetnsError` raised."""
        try:
            for side in SIDES:
                _ip('netns', 'add', self.ns(side))
            _ip('link', 'add', self.veth('plant'), 'netns', self.ns('plant'), 'type', 'veth',
                'peer', 'name', self.veth('controller'), 'netns', self.ns('controller'))
            for side in SIDES:
                ns, dev = self.ns(side), self.veth(side)
                _ip('-n', ns, 'link', 'set', 'dev', 'lo', 'up')
                _ip('-n', ns, 'link', 'set', 'dev', dev, 'addrgenmode', 'none')
                _ip('-n', ns, 'addr', 'add', f'{self.address(side)}/30', 'dev', dev)
                _ip('-n', ns, 'link', 'set', 'dev', dev, 'up')
            for side in SIDES:
                other = self.other(side)
                _ip('-n', self.ns(side), 'neigh', 'replace', self.address(other), 'lladdr',
                    self.mac(other), 'dev', self.veth(side), 'nud', 'permanent')
            self.wait_until_up()
        except BaseException:
            self.remove()
            raise

    def wait_until_up(self, timeout_s: float = 10.0) -> None:
        """Wait until both veth ends report operational state UP (the kernel settles it
        after the carrier, up to a second later): Fast DDS leaves an interface that is not
        running out of its white list, and a node started before has no locator."""
        t_end = time.monotonic() + timeout_s
        while True:
            states = {side: self.operstate(side) for side in SIDES}
            if all(s == 'UP' for s in states.values()):
                return
            if time.monotonic() > t_end:
                raise NetnsError(f'the veth pair did not come up within {timeout_s:g} s '
                                 f'(operational state {states})')
            time.sleep(0.02)

    def mac(self, side: str) -> str:
        """The hardware address of ``side``'s veth end."""
        r = _ip('-n', self.ns(side), '-o', 'link', 'show', 'dev', self.veth(side))
        m = re.search(r'link/ether (\S+)', r.stdout)
        if not m:
            raise NetnsError(f'{self.veth(side)}: no hardware address in {r.stdout.strip()!r}')
        return m.group(1)

    def operstate(self, side: str) -> str:
        """The kernel's operational state of ``side``'s veth end (UP, DOWN, ...)."""
        r = _ip('-n', self.ns(side), '-o', 'link', 'show', 'dev', self.veth(side))
        m = re.search(r' state (\S+)', r.stdout)
        return m.group(1) if m else 'UNKNOWN'

    def exists(self) -> Dict[str, bool]:
        have = set(namespaces())
        return {side: self.ns(side) in have for side in SIDES}

    def remove(self) -> List[str]:
        """Delete both namespaces (the veth pair with them), after ending any process
        still in them; the problems met, as lines (empty: all gone)."""
        problems = []
        have = set(namespaces())
        for side in SIDES:
            ns = self.ns(side)
            if ns not in have:
                continue
            _end_processes(ns)
            r = _ip('netns', 'delete', ns, check=False)
            if r.returncode:
                problems.append(f'ip netns delete {ns}: {r.stderr.strip()}')
        return problems

    def set_up(self, up: bool) -> None:
        """The controller's end of the veth up or down (the plant's end follows as
        carrier / no carrier)."""
        _ip('-n', self.ns('controller'), 'link', 'set', 'dev', self.veth('controller'),
            'up' if up else 'down')

    # ------------------------------------------------------------------ processes
    def command(self, side: str, cmd: Sequence[str]) -> List[str]:
        """``cmd`` run in ``side``'s namespace."""
        return [_ip_path(), 'netns', 'exec', self.ns(side), *cmd]

    def env(self, side: str, env: Dict[str, str], directory: Path) -> Dict[str, str]:
        """``env`` for a process on ``side``: that side's Fast DDS profile (written to
        ``directory``), discovery range SUBNET, Fast DDS, and none of the variables that
        would change the profile's set-up."""
        return udp_only_env(env, self.address(side), [self.address(s) for s in SIDES],
                            Path(directory) / f'fastdds_{_side(side)}.xml',
                            MAX_PARTICIPANTS_PER_SIDE)


def _side(side: str) -> str:
    if side not in SIDES:
        raise ValueError(f'side must be one of {SIDES}, got {side!r}')
    return side


def _end_processes(ns: str, timeout_s: float = 3.0) -> None:
    """End the processes left in namespace ``ns`` (a killed run's nodes): SIGTERM, then
    SIGKILL."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        pids = _ns_pids(ns)
        for pid in pids:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        t_end = time.monotonic() + timeout_s
        while pids and time.monotonic() < t_end:
            pids = [p for p in pids if _alive(p)]
            time.sleep(0.05)
        if not pids:
            return


def _ns_pids(ns: str) -> List[int]:
    r = _ip('netns', 'pids', ns, check=False)
    return [int(p) for p in r.stdout.split() if p.isdigit()]


def _alive(pid: int) -> bool:
    try:
        with open(f'/proc/{pid}/stat') as f:
            return f.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except (OSError, IndexError):
        return False


def remove_stale() -> List[str]:
    """Delete the namespaces of runs whose launcher is no longer running (and this
    process's own, which a run of it cannot have left on purpose); the names removed."""
    removed = []
    for ns in namespaces():
        m = _NS_RE.match(ns)
        if not m:
            continue
        pid = int(m.group(1))
        if pid != os.getpid() and _alive(pid):
            continue
        _end_processes(ns)
        if not _ip('netns', 'delete', ns, check=False).returncode:
            removed.append(ns)
    return removed


def profile_xml(own: str, peers: Sequence[str]) -> str:
    """The Fast DDS profile of a side with address ``own``
    (:func:`rail_bringup.dds_profile.udp_only_xml`): UDPv4 only on that interface, unicast
    discovery to ``peers``, the first :data:`MAX_PARTICIPANTS_PER_SIDE` participants at
    each."""
    return udp_only_xml(own, peers, MAX_PARTICIPANTS_PER_SIDE)


# ---------------------------------------------------------------------- link faults
@dataclass(frozen=True)
class Outage:
    """The link down from simulation time ``at_s`` for ``seconds``."""
    at_s: float
    seconds: float

    @property
    def end_s(self) -> float:
        return self.at_s + self.seconds

    def __str__(self) -> str:
        return f'{self.at_s:g}:{self.seconds:g}'


def parse_outage(text: str) -> Outage:
    """``AT:SECONDS`` -> :class:`Outage` (ValueError with the reason)."""
    parts = text.split(':')
    try:
        if len(parts) != 2:
            raise ValueError
        at, seconds = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f'--link-down {text!r}: expected AT:SECONDS (simulation time and '
                         'length of the outage, seconds), e.g. 3:1') from None
    if not (math.isfinite(at) and at >= 0):
        raise ValueError(f'--link-down {text!r}: AT must be a finite time >= 0')
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f'--link-down {text!r}: SECONDS must be finite and > 0')
    return Outage(at, seconds)


def check_outages(outages: Sequence[Outage], duration_s: Optional[float]) -> List[Outage]:
    """The outages in order; ValueError if two overlap or one starts after the run."""
    out = sorted(outages, key=lambda o: o.at_s)
    for a, b in zip(out, out[1:]):
        if b.at_s <= a.end_s:
            raise ValueError(f'--link-down {a} and {b} overlap (or touch): give one outage')
    for o in out:
        if duration_s is not None and o.at_s >= duration_s:
            raise ValueError(f'--link-down {o}: starts at or after the end of the run '
                             f'(--duration {duration_s:g})')
    return out


def stamp_ns_of(data: bytes) -> int:
    """The ``header.stamp`` of a serialized stamped message (JointState): int32 seconds
    and uint32 nanoseconds after the 4-byte CDR encapsulation header."""
    sec, nsec = struct.unpack_from('<iI', data, 4)
    return sec * 1_000_000_000 + nsec


def run_faults(link: Link, outages: Sequence[Outage], log=print) -> int:
    """Follow the simulator's measurement stamps and apply ``outages`` to ``link`` (the
    process runs on the plant side, so its view of the stamps survives the outage); each
    change is logged and reported on ``/diagnostics`` (status ``rail_link: veth``, ERROR
    while down, header stamp = the simulation time it acted at), which the recorder beside
    it records. Runs until SIGINT/SIGTERM and leaves the link up. Exit code 0, 1 if a step
    of ``ip`` failed. rclpy is imported here: the launcher imports this module without it."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    from rail_msgs_py import topics as tp
    from rail_msgs_py.qos import DIAGNOSTICS_QOS, SENSOR_QOS

    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(1))
    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node('rail_link_faults')
    state = {'t_ns': -1}
    node.create_subscription(JointState, tp.MEASUREMENTS,
                             lambda d: state.__setitem__('t_ns', stamp_ns_of(d)),
                             SENSOR_QOS, raw=True)
    diag = node.create_publisher(DiagnosticArray, tp.DIAGNOSTICS, DIAGNOSTICS_QOS)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    pending = sorted([(o.at_s, False, o) for o in outages] + [(o.end_s, True, o) for o in outages],
                     key=lambda p: (p[0], p[1]))
    down, code = False, 0

    def change(up: bool, o: Optional[Outage], t_ns: int) -> None:
        nonlocal down
        link.set_up(up)
        down = not up
        what = f'link {"up" if up else "down"}' + (f' (--link-down {o})' if o else '')
        log(f'[link] {what} at simulation time {t_ns * 1e-9:.3f} s', flush=True)
        diag.publish(link_status(link, up, what, max(t_ns, 0)))
    try:
        while not stop:
            ex.spin_once(timeout_sec=0.005)
            t_ns = state['t_ns']
            while pending and t_ns * 1e-9 >= pending[0][0]:
                _, up, o = pending.pop(0)
                change(up, o, t_ns)
    except NetnsError as exc:
        log(f'[link] error: {exc}', flush=True)
        code = 1
    finally:
        if down:
            try:
                change(True, None, state['t_ns'])
            except NetnsError as exc:
                log(f'[link] error: {exc}', flush=True)
        ex.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
    return code


#: The name of the link's status on ``/diagnostics``.
LINK_STATUS_NAME = 'rail_link: veth'


def link_status(link: Link, up: bool, message: str, stamp_ns: int):
    """A DiagnosticArray with the link's state: ERROR while down, OK when up."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    msg = DiagnosticArray()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    st = DiagnosticStatus(level=DiagnosticStatus.OK if up else DiagnosticStatus.ERROR,
                          name=LINK_STATUS_NAME, message=message,
                          hardware_id=f'{link.veth("plant")}/{link.veth("controller")}')
    st.values = [KeyValue(key='state', value='up' if up else 'down'),
                 KeyValue(key='simulation_time_s', value=f'{stamp_ns * 1e-9:.6f}')]
    msg.status = [st]
    return msg


def faults_command(link: Link, outages: Sequence[Outage]) -> List[str]:
    """The command of the link-fault process (run it with :meth:`Link.command`)."""
    return [sys.executable, '-m', 'rail_bringup.netns', 'faults', '--tag', link.tag,
            *[a for o in outages for a in ('--link-down', str(o))]]


class Hosts:
    """The launcher's two hosts: :meth:`open` makes the link (stale ones of killed runs
    removed first), :meth:`wrap` puts a node's command and environment on its side
    (:data:`NODE_SIDE`), :meth:`start_faults` starts the link-fault process, :meth:`close`
    ends it and removes the link (idempotent; every way out of the launcher calls it).
    With ``enabled`` false each is a no-op and :meth:`wrap` returns its input."""

    def __init__(self, enabled: bool, outages: Sequence[Outage], directory: Path, log):
        self.enabled, self.outages = enabled, list(outages)
        self.directory, self.log = Path(directory), log
        self.link = Link.for_this_process() if enabled else None
        self.faults: Optional[subprocess.Popen] = None
        self._open = False

    def open(self) -> None:
        if not self.enabled:
            return
        for ns in remove_stale():
            self.log(f'removed {ns}, left by a run that was killed')
        self._open = True
        self.link.create()
        lk = self.link
        self.log(f'netns: {lk.ns("plant")} ({lk.address("plant")}, simulator and recorder) '
                 f'<-> {lk.ns("controller")} ({lk.address("controller")}, controller): veth '
                 f'{lk.veth("plant")}/{lk.veth("controller")}, DDS over UDPv4 with static peers')

    def wrap(self, name: str, cmd: List[str], env: Dict[str, str]):
        if not self.enabled:
            return cmd, env
        side = NODE_SIDE[name]
        if name == 'live':
            # listens in the host's namespace (a viewer on this machine reaches it), reads
            # DDS in the plant's: it enters that namespace itself after listening
            return [*cmd, '--netns', self.link.ns(side)], self.link.env(side, env,
                                                                        self.directory)
        return self.link.command(side, cmd), self.link.env(side, env, self.directory)

    def start_faults(self, env: Dict[str, str]) -> None:
        if not (self.enabled and self.outages):
            return
        cmd, penv = self.link.command('plant', faults_command(self.link, self.outages)), \
            self.link.env('plant', env, self.directory)
        self.faults = subprocess.Popen(cmd, env=penv, start_new_session=True)
        self.log(f'started link faults (pid {self.faults.pid}): down '
                 + ', '.join(f'at {o.at_s:g} s for {o.seconds:g} s' for o in self.outages))

    def close(self) -> None:
        if self.faults is not None and self.faults.poll() is None:
            self.faults.send_signal(signal.SIGINT)
            try:
                self.faults.wait(10)
            except subprocess.TimeoutExpired:
                self.faults.kill()
                self.faults.wait()
        self.faults = None
        if not self._open:
            return
        self._open = False
        problems = self.link.remove()
        left = [ns for ns, there in self.link.exists().items() if there]
        for p in problems:
            self.log(f'netns: {p}')
        self.log('netns: namespaces and veth removed' if not left else
                 f'netns: could not remove {left}')


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='python -m rail_bringup.netns',
                                 description=__doc__.split('\n')[0])
    sub = ap.add_subparsers(dest='cmd', required=True)
    f = sub.add_parser('faults', help='apply link outages on the simulator\'s clock')
    f.add_argument('--tag', required=True, help='the run\'s tag (the launcher\'s pid)')
    f.add_argument('--link-down', action='append', default=[], metavar='AT:SECONDS')
    sub.add_parser('clean', help='remove namespaces left by runs no longer running')
    args = ap.parse_args(argv)
    if args.cmd == 'clean':
        for ns in remove_stale():
            print(f'removed {ns}')
        return 0
    try:
        outages = check_outages([parse_outage(t) for t in args.link_down], None)
    except ValueError as exc:
        ap.error(str(exc))
    return run_faults(Link(args.tag), outages)


if __name__ == '__main__':
    sys.exit(main())
