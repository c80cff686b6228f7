"""Every benchmark under ``benchmarks/`` runs to its summary on a tiny workload.

Not a measurement (figures from runs this short mean nothing, and tests never judge
timing): this keeps the scripts the closing notes quote runnable as the code under them
changes. Each must exit 0 and print its summary line with finite figures."""

import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from ros_helpers import ros_env  # noqa: E402,F401

BENCH = Path(__file__).resolve().parents[1] / 'benchmarks'
_NUMBER = r'([-+]?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?)'

#: (script, tiny arguments, regex of the summary line whose groups are figures, needs DDS)
CASES = [
    ('bench_cdr_read.py', ['--n', '20'], rf'command \(4 effort\)\s+paced 1 kHz\s+{_NUMBER}',
     False),
    ('bench_controller_step.py', ['--n', '20'], rf'paced / back-to-back: frame {_NUMBER}',
     False),
    ('bench_plant_step.py', ['--n', '20'], rf'paced 1 kHz\s+{_NUMBER}\s+{_NUMBER}', False),
    ('bench_simulation.py', ['--seconds', '1', '--states', '50', '--loop-seconds', '0.5',
                             '--quick'],
     rf'real-time factor {_NUMBER}x', False),
    ('bench_closed_loop.py', ['--seconds', '0.5', '--rounds', '1'],
     rf'RATIO numpy / compiled modal: {_NUMBER}x; real-time factor {_NUMBER}x', False),
    ('bench_sweep.py', ['--length', '300', '--speeds', '80,120', '--repeats', '1'],
     rf'RATIO serial / 2 workers: {_NUMBER}x cold, {_NUMBER}x with the cluster start, '
     rf'{_NUMBER}x warm on warmed workers; cold / warm cache: {_NUMBER}x serial, '
     rf'{_NUMBER}x 2 workers; real-time factor {_NUMBER}x serial cold, {_NUMBER}x 2 workers',
     False),
    ('bench_schedule_slew.py', ['--states', '20', '--n', '20'],
     rf'RATIO baseline / in place: {_NUMBER}x', False),
    ('bench_shared_args.py', ['--controller', '../ros2_ws/controllers/best-parallel.json',
                              '--calls', '4', '--rounds', '1'],
     rf'RATIO with every call / scattered once: {_NUMBER}x', False),
    ('bench_kick.py', ['--length', '300', '--rounds', '1'],
     rf'RATIO with / without the kick: {_NUMBER}x; the kick {_NUMBER} % of a run', False),
    ('bench_bag_decode.py', ['--minutes', '0.05', '--generic-messages', '100', '--repeat',
                             '1'], rf'RATIO bulk/generic: {_NUMBER}x', False),
    ('bench_publish.py', ['--n', '20'],
     rf'paced 1 kHz\s+{_NUMBER}\s+{_NUMBER}\s+{_NUMBER}\s+{_NUMBER}\s+{_NUMBER}', True),
    ('bench_recorder_take.py', ['--seconds', '0.5', '--rounds', '1', '--topics', '2'],
     rf'take / callback per round: {_NUMBER}', True),
    ('bench_executor.py', ['--seconds', '0.5', '--round-trips', '50'],
     rf'ping-pong round trips / s\s+{_NUMBER}\s+{_NUMBER}', True),
    ('bench_netns.py', ['--seconds', '0.5', '--rounds', '1'],
     rf'RATIO veth / loopback: (?:p50 {_NUMBER}x|n/a)', True),
    ('bench_realtime.py', ['--duration', '2', '--lockstep-duration', '0.5', '--triggers',
                           'measurement'],
     rf'lock-step \(with recorder\): 500 steps in {_NUMBER} s = {_NUMBER} steps/s', True),
    ('bench_live.py', ['--duration', '2', '--rounds', '1'],
     rf'RATIO with / without the live view: latency p50 {_NUMBER}x, p99 {_NUMBER}x', True),
]


def test_every_benchmark_is_covered():
    assert sorted(p.name for p in BENCH.glob('bench_*.py')) == sorted(c[0] for c in CASES)


@pytest.mark.slow
@pytest.mark.parametrize('script,args,summary,dds', CASES, ids=[c[0] for c in CASES])
def test_benchmark_runs_to_its_summary(script, args, summary, dds, request):
    env = None
    if dds:
        env = request.getfixturevalue('ros_env')
    proc = subprocess.run([sys.executable, str(BENCH / script), *args], cwd=BENCH, env=env,
                          capture_output=True, text=True, timeout=300)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-3000:]
    m = re.search(summary, proc.stdout)
    assert m, f'no summary line /{summary}/ in:\n{proc.stdout[-3000:]}'
    assert all(math.isfinite(float(g)) for g in m.groups()), m.group(0)
