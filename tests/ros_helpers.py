"""Shared helpers for tests that run real rclpy nodes over DDS on loopback.

Each test module gets its own ``ROS_DOMAIN_ID`` (:func:`domain_for`: distinct within
the process, offset by the pid, in 110..209) and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, so parallel test
runs and other users of the machine do not see each other's topics. Nodes under test run
as subprocesses (the real entry points); the test side uses its own rclpy context.

Import from a test module with::

    sys.path.insert(0, str(Path(__file__).parent))
    from ros_helpers import ros_env, ros_node  # noqa: E402  (fixtures)
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional

import pytest

DOMAIN_BASE = 110
DOMAIN_SPAN = 100


_DOMAINS: Dict[str, int] = {}


def domain_for(module_name: str) -> int:
    """A domain id in 110..209 for a test module: a different one for every module of this
    process (in the order they ask: a process one module leaves behind cannot talk into
    another module's run), offset by the pid so that parallel runs mostly differ too."""
    if module_name not in _DOMAINS:
        if len(_DOMAINS) >= DOMAIN_SPAN:
            raise RuntimeError(f'more than {DOMAIN_SPAN} test modules ask for a DDS domain')
        _DOMAINS[module_name] = DOMAIN_BASE + (os.getpid() * 31 + len(_DOMAINS)) % DOMAIN_SPAN
    return _DOMAINS[module_name]


@pytest.fixture(scope='module')
def ros_env(request) -> Dict[str, str]:
    """Environment (also applied to ``os.environ``) isolating this module's DDS traffic."""
    domain = domain_for(request.module.__name__)
    update = {'ROS_DOMAIN_ID': str(domain), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
              'RMW_IMPLEMENTATION': os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp'),
              'PYTHONUNBUFFERED': '1'}
    saved = {k: os.environ.get(k) for k in update}
    os.environ.update(update)
    env = dict(os.environ)
    env.pop('ROS_LOCALHOST_ONLY', None)
    try:
        yield env
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class RosSide:
    """The test's own rclpy context, node and executor."""

    def __init__(self, name: str):
        import rclpy
        from rail_msgs_py.executor import make_executor
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = make_executor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, condition: Callable[[], bool], timeout_s: float = 10.0,
                   step_s: float = 0.02) -> bool:
        """Spin until ``condition()`` is true; False on timeout."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=step_s)
        return bool(condition())

    def close(self) -> None:
        import rclpy
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture(scope='module')
def ros_node(ros_env, request):
    """A :class:`RosSide` for the module (created after the domain is set)."""
    side = RosSide('test_' + request.module.__name__.rsplit('.', 1)[-1])
    try:
        yield side
    finally:
        side.close()


def wait_for(condition: Callable[[], bool], timeout_s: float = 10.0,
             step_s: float = 0.05) -> bool:
    """Poll ``condition()`` without spinning; False on timeout."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(step_s)
    return bool(condition())


#: Every node process a test started and has not stopped: ``stop_leftover_processes``
#: (an autouse fixture of conftest.py) kills what a failed test left running, so that a
#: realtime node without a duration never feeds the next tests on the module's domain.
RUNNING: List[subprocess.Popen] = []


def stop_leftover_processes() -> List[str]:
    """SIGKILL every process in :data:`RUNNING` still alive; their command lines."""
    left = []
    for p in RUNNING:
        if p.poll() is None:
            left.append(' '.join(map(str, p.args))[:200])
            p.kill()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                pass
    RUNNING.clear()
    return left


class NodeProcess:
    """A node started as a subprocess; output captured to a log file."""

    def __init__(self, args: List[str], env: Dict[str, str], log_path: Path):
        self.args = args
        self.log_path = Path(log_path)
        self._log = open(self.log_path, 'wb')
        self.proc = subprocess.Popen(args, env=env, stdout=self._log,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        RUNNING.append(self.proc)

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors='replace')

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 15.0) -> Optional[int]:
        """Send ``sig`` and wait; kill after ``timeout_s``. Returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        if not self._log.closed:
            self._log.close()
        return self.proc.returncode

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop(signal.SIGKILL, timeout_s=5)


def python_module_cmd(module: str, *ros_args: str) -> List[str]:
    """``python -m module --ros-args ...`` with this interpreter."""
    cmd = [sys.executable, '-m', module]
    if ros_args:
        cmd += ['--ros-args', *ros_args]
    return cmd
