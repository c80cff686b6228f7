"""Sweeps on Dask: ``rail evaluate`` / ``rail tune`` / ``rail reduce --compare`` with
``--scheduler`` (a real ``dask scheduler`` and two ``dask worker`` processes on loopback)
and ``--workers`` (a local cluster) give the serial numbers; a worker killed mid-sweep is
retried or the sweep fails naming the missing runs; progress shows on stderr.

The clusters listen on 127.0.0.1 only, on ports the system picks (``--port 0``; the
address comes back through ``--scheduler-file``), with the venv's ``dask`` command.
Workers run one thread, with their own cache directory (``RAIL_CACHE_DIR``).

Same numbers: a worker runs the same code on the same inputs as the serial run, so the
results agree to rounding: the summation order inside a BLAS product depends on the memory
alignment of its operands, which depends on what the process ran before (a passive run
after another run differs from the same run first in a process by up to about 100 eps).
:data:`RTOL` allows 4096 eps: far below any figure printed (3 decimals) and far below the
effect of any different input (a seed, a speed).
"""
import fcntl
import json
import os
import pty
import re
import select
import signal
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import numpy as np
import pytest

from rail_core.control.evaluation import EvalSpec
from rail_core.control.sweep import Executor
from rail_core.control.tuning import skyhook_parameterisation, tune

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
DASK = Path(sys.executable).parent / 'dask'
CONTROLLER = str(ROOT / 'ros2_ws' / 'controllers' / 'best-parallel.json')
RTOL = 4096 * np.finfo(float).eps
#: generous: a loaded 2-core host starts a worker (imports scipy, numba) in tens of seconds
START_TIMEOUT_S = 240
RUN_TIMEOUT_S = 900


class Cluster:
    """A ``dask scheduler`` and ``n`` ``dask worker`` processes on 127.0.0.1."""

    def __init__(self, tmp: Path, n: int = 2, nanny: bool = True, env: dict | None = None):
        self.tmp = tmp
        self.env = dict(os.environ, RAIL_CACHE_DIR=str(tmp / 'worker-cache'), **(env or {}))
        self.file = tmp / 'scheduler.json'
        self.procs = []
        self.scheduler = self._start([str(DASK), 'scheduler', '--host', '127.0.0.1',
                                      '--port', '0', '--no-dashboard',
                                      '--scheduler-file', str(self.file)], 'scheduler')
        deadline = time.monotonic() + START_TIMEOUT_S
        while not (self.file.exists() and self.file.stat().st_size):
            assert self.scheduler.poll() is None, self._logs()
            assert time.monotonic() < deadline, 'the scheduler did not start'
            time.sleep(0.2)
        self.address = json.loads(self.file.read_text())['address']
        assert self.address.startswith('tcp://127.0.0.1:'), self.address
        self.workers = [self._start(
            [str(DASK), 'worker', '--scheduler-file', str(self.file), '--host', '127.0.0.1',
             '--nworkers', '1', '--nthreads', '1', '--no-dashboard',
             '--nanny' if nanny else '--no-nanny'], f'worker{i}') for i in range(n)]
        self.wait_for_workers(n)

    def _start(self, argv, name):
        log = open(self.tmp / f'{name}.log', 'w')
        p = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=self.env,
                             cwd=self.tmp)
        self.procs.append((p, log))
        return p

    def _logs(self) -> str:
        return '\n'.join(f'--- {p.name}\n{p.read_text()[-2000:]}'
                         for p in sorted(self.tmp.glob('*.log')))

    def client(self):
        from distributed import Client
        return Client(self.address, timeout='60s')

    def wait_for_workers(self, n):
        with self.client() as c:
            c.wait_for_workers(n, timeout=START_TIMEOUT_S)

    def stop(self):
        for p, log in reversed(self.procs):
            if p.poll() is None:
                p.terminate()
        for p, log in reversed(self.procs):
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=30)
            log.close()


@pytest.fixture(scope='module')
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp('dask'))
    yield c
    c.stop()


def rail(*args, env=None, **kw):
    return subprocess.run([sys.executable, '-m', 'rail_core.cli', *args], capture_output=True,
                          text=True, timeout=RUN_TIMEOUT_S, cwd=ROOT,
                          env=dict(os.environ, **(env or {})), **kw)


SWEEP = ['evaluate', '--controller', CONTROLLER, '--speed', '80,120', '--length', '300',
         '--json']


@pytest.fixture(scope='module')
def serial():
    r = rail(*SWEEP, '--no-cache')
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def numbers(obj, path=''):
    """Every number of a JSON result by its path (strings and flags compared as they are)."""
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            out.update(numbers(v, f'{path}/{k}'))
        return out
    if isinstance(obj, list):
        out = {}
        for i, v in enumerate(obj):
            out.update(numbers(v, f'{path}/{i}'))
        return out
    return {path: obj}


def assert_same(a, b):
    na, nb = numbers(a), numbers(b)
    assert na.keys() == nb.keys()
    for k in na:
        x, y = na[k], nb[k]
        if isinstance(x, float) and isinstance(y, float):
            assert x == pytest.approx(y, rel=RTOL, abs=0.0), k
        else:
            assert x == y, k


def test_evaluate_on_a_dask_cluster_gives_the_serial_numbers(cluster, serial):
    r = rail(*SWEEP, '--scheduler', cluster.address)
    assert r.returncode == 0, r.stderr + cluster._logs()
    assert len(serial) == 2 and [x['spec']['speed_kmh'] for x in serial] == [80.0, 120.0]
    assert_same(json.loads(r.stdout), serial)
    assert list((cluster.tmp / 'worker-cache').rglob('*.npz'))     # computed on the workers


def test_evaluate_on_a_local_cluster_gives_the_serial_numbers(serial, tmp_path):
    r = rail(*SWEEP, '--workers', '2', env=dict(RAIL_CACHE_DIR=str(tmp_path)))
    assert r.returncode == 0, r.stderr
    assert_same(json.loads(r.stdout), serial)


def test_tune_on_a_cluster_follows_the_serial_search(cluster):
    specs = [EvalSpec(speed_kmh=120.0, length_m=300.0), EvalSpec(speed_kmh=200.0,
                                                                  length_m=300.0)]
    here = tune(skyhook_parameterisation(), specs, 6)
    with Executor(scheduler=cluster.address) as ex:
        there = tune(skyhook_parameterisation(), specs, 6, executor=ex)
    assert there.evaluations == here.evaluations == 6
    np.testing.assert_array_equal(there.x, here.x)        # the same points, in the same order
    np.testing.assert_allclose(there.history, here.history, rtol=RTOL, atol=0)
    assert_same(there.results, here.results)


def test_reduce_compare_on_a_cluster_gives_the_serial_table(cluster, tmp_path):
    args = ['reduce', '--compare', '--methods', 'tailored-a,bt', '--orders', '9,15',
            '--no-figures', '--json']
    a = rail(*args, '--out-dir', str(tmp_path / 'serial'))
    b = rail(*args, '--out-dir', str(tmp_path / 'dask'), '--scheduler', cluster.address)
    assert a.returncode == 0 and b.returncode == 0, a.stderr + b.stderr
    ra, rb = json.loads(a.stdout), json.loads(b.stdout)
    for row in ra['rows'] + rb['rows']:
        assert row.pop('runtime_s') >= 0                   # a wall time, not a result
    assert len(ra['rows']) == 4
    assert_same(rb, ra)


KILL_SWEEP = ['evaluate', '--controller', CONTROLLER, '--speed', '80,100,120',
              '--spectrum', 'erri-low,erri-high', '--length', '1000', '--json', '--no-cache']
LABELS = [f'best-parallel.json {v} km/h {s} scenario parallel'
          for s in ('erri-low', 'erri-high') for v in (80, 100, 120)]


def _kill_a_busy_worker_after_the_first_result(cluster, proc) -> list[int]:
    """Wait until the scheduler holds the first result of the sweep, then SIGKILL a worker
    that is running a call of it; return the indices of the calls the scheduler had given
    that worker (running or next in line)."""
    def finished_runs(dask_scheduler):             # local: sent to the scheduler by value
        return [k for k, ts in dask_scheduler.tasks.items()
                if str(k).startswith('rail-') and ts.state == 'memory']

    with cluster.client() as c:
        pids = c.run(os.getpid)                      # worker address -> process id
        assert sorted(pids.values()) == sorted(p.pid for p in cluster.workers)
        deadline = time.monotonic() + RUN_TIMEOUT_S
        while not c.run_on_scheduler(finished_runs):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, 'no first result'
            time.sleep(0.1)
        while time.monotonic() < deadline:
            busy = {w: ks for w, ks in c.processing().items() if ks}
            if busy:
                addr, keys = next(iter(busy.items()))
                os.kill(pids[addr], signal.SIGKILL)
                return sorted(int(str(k).rsplit('-', 1)[1]) for k in keys)
            assert proc.poll() is None, 'the sweep ended before a worker could be killed'
            time.sleep(0.02)
    pytest.fail('no worker was running a call')


@pytest.fixture(scope='module')
def kill_serial():
    r = rail(*KILL_SWEEP)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def _sweep(cluster):
    return subprocess.Popen([sys.executable, '-m', 'rail_core.cli', *KILL_SWEEP,
                             '--scheduler', cluster.address], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT)


def test_a_worker_killed_mid_sweep_is_retried_and_the_numbers_hold(tmp_path, kill_serial):
    cluster = Cluster(tmp_path, n=2, nanny=False)
    try:
        proc = _sweep(cluster)
        lost = _kill_a_busy_worker_after_the_first_result(cluster, proc)
        out, err = proc.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        cluster.stop()
    assert proc.returncode == 0, err
    assert lost and set(lost) <= set(range(6))
    result = json.loads(out)
    assert [r['spec']['speed_kmh'] for r in result] == [80.0, 100.0, 120.0] * 2
    assert_same(result, kill_serial)


def test_a_sweep_that_loses_a_run_fails_naming_it(tmp_path):
    # no retry: the scheduler gives a call up when the worker running it is lost
    cluster = Cluster(tmp_path, n=2, nanny=False,
                      env={'DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES': '0'})
    try:
        proc = _sweep(cluster)
        lost = _kill_a_busy_worker_after_the_first_result(cluster, proc)
        out, err = proc.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        cluster.stop()
    assert proc.returncode == 2 and out == '', (out, err)
    m = re.search(r'^rail: error: (\d) of 6 runs have no result \(their workers were '
                  r'lost\): (.*)$', err, re.M)
    assert m, err
    assert int(m.group(1)) == len(lost) and m.group(2).split('; ') == [LABELS[i] for i in lost]
    assert 'Traceback' not in err


def test_progress_is_a_line_per_run_off_a_terminal_and_quiet_with_json(tmp_path):
    args = ['evaluate', '--controller', CONTROLLER, '--speed', '80,120', '--length', '300']
    plain = rail(*args)
    assert plain.returncode == 0, plain.stderr
    lines = [ln for ln in plain.stderr.splitlines() if ln.startswith('[rail evaluate]')]
    assert [ln.split()[2] for ln in lines] == ['1/2', '2/2'], plain.stderr
    assert 'ETA' in lines[0] and '120 km/h' in lines[1]
    quiet = rail(*args, '--json')
    assert quiet.returncode == 0 and quiet.stderr == '', quiet.stderr


def test_progress_is_a_tqdm_bar_on_a_terminal():
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack('HHHH', 24, 100, 0, 0))   # 100 columns
    proc = subprocess.Popen([sys.executable, '-m', 'rail_core.cli', 'evaluate', '--controller',
                             CONTROLLER, '--speed', '80,120', '--length', '300'],
                            stdout=subprocess.PIPE, stderr=slave, cwd=ROOT, text=True)
    os.close(slave)
    seen = b''
    while True:
        ready, _, _ = select.select([master], [], [], RUN_TIMEOUT_S)
        if not ready:
            break
        try:
            chunk = os.read(master, 4096)
        except OSError:                               # the child closed the terminal
            break
        if not chunk:
            break
        seen += chunk
    os.close(master)
    proc.communicate(timeout=RUN_TIMEOUT_S)
    text = seen.decode(errors='replace')
    assert proc.returncode == 0, text
    assert re.search(r'rail evaluate: 100%.*\b2/2\b', text), text     # tqdm's count
    assert '\r' in text                              # redrawn in place, not a line per run


def test_the_serial_path_imports_neither_dask_nor_tqdm(tmp_path):
    code = ('import sys\nfrom rail_core.cli import main\n'
            f'rc = main(["evaluate", "--controller", {CONTROLLER!r}, "--length", "300", '
            '"--speed", "80,120"])\n'
            'print(rc, sorted(m for m in ("dask", "distributed", "tqdm") if m in sys.modules))')
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                       timeout=RUN_TIMEOUT_S, cwd=ROOT)
    assert r.stdout.strip().splitlines()[-1] == '0 []', r.stdout + r.stderr


@pytest.mark.parametrize('args, message', [
    (['--workers', '0'], r'--workers must be >= 1'),
    (['--scheduler', 'nowhere'], r'--scheduler takes a Dask scheduler address'),
    (['--workers', '2', '--scheduler', 'tcp://127.0.0.1:1'], r'not allowed with argument'),
])
def test_bad_cluster_arguments_are_refused_in_one_line(args, message):
    r = rail('evaluate', '--controller', CONTROLLER, '--length', '300', *args)
    assert r.returncode == 2 and re.search(message, r.stderr), r.stderr
    assert 'Traceback' not in r.stderr


def test_an_unreachable_scheduler_is_a_clear_error():
    import socket
    with socket.socket() as s:                       # a port nobody listens on
        s.bind(('127.0.0.1', 0))
        port = s.getsockname()[1]
    r = rail('evaluate', '--controller', CONTROLLER, '--length', '300', '--scheduler',
             f'tcp://127.0.0.1:{port}')
    assert r.returncode == 2, r.stderr
    assert re.search(rf'^rail: error: cannot reach the Dask scheduler tcp://127.0.0.1:{port}',
                     r.stderr, re.M), r.stderr
    assert 'Traceback' not in r.stderr
