"""The README's commands, run as written, so that the README cannot drift from the product.

Every line of a README code block that starts with ``rail`` is run in order in one working
directory (later lines read what earlier ones wrote under ``out/``), except lines with a
placeholder (an upper-case file name such as ``RUN.mcap``, or ``[...]`` / ``a|b`` usage
syntax) and the long runs listed in :data:`LONG`, each with why. Each must exit 0 and
print no traceback.
"""
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: README commands not run here, by their start, with the reason.
LONG = {
    'rail tune ': 'hundreds of closed-loop evaluations',
    'rail bound': 'a dual ascent of 40 Riccati solutions on 318 states per target: about '
                  '1.5 min each (tests/test_target_lqg.py runs it small)',
    'rail evaluate --envelope': '15 conditions x 3 seeds: about 1.5 min on two workers',
    'rail design --method target-lqg --weights ros2_ws/controllers/lqg-scenario1':
        'five target-LQG designs of 381 states: about 15 min on two workers',
    'rail reduce --compare --model out/high.npz': 'every method at three orders on 300 states',
}
PLACEHOLDER = re.compile(r'\b[A-Z][A-Z_]*\.(mcap|mat|npz|csv|json|toml)\b|\[|\|')


def readme_commands(text: str) -> list[str]:
    commands = []
    for block in re.findall(r'```[a-z]*\n(.*?)```', text, re.S):
        for line in block.splitlines():
            command = line.split(' #')[0].strip()
            if command.startswith('rail ') or command == 'rail':
                commands.append(command)
    return commands


def runnable(command: str) -> bool:
    return not PLACEHOLDER.search(command) and not any(command.startswith(s) for s in LONG)


COMMANDS = readme_commands((ROOT / 'README.md').read_text())


def test_the_readme_has_commands_and_the_filter_keeps_most_of_them():
    assert len(COMMANDS) >= 15
    assert sum(map(runnable, COMMANDS)) >= 12
    assert not runnable('rail bag info RUN.mcap') and not runnable('rail coupling --outputs acc|defl')
    for start in LONG:
        assert any(c.startswith(start) for c in COMMANDS), f'{start!r} is no longer in the README'


@pytest.fixture(scope='module')
def workdir(tmp_path_factory):
    work = tmp_path_factory.mktemp('readme')
    (work / 'ros2_ws').symlink_to(ROOT / 'ros2_ws')
    return work


@pytest.mark.slow
@pytest.mark.parametrize('command', [c for c in COMMANDS if runnable(c)])
def test_readme_command_runs_as_written(command, workdir):
    argv = shlex.split(command)
    r = subprocess.run([sys.executable, '-m', 'rail_core.cli', *argv[1:]], cwd=workdir,
                       capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, MPLBACKEND='Agg'))
    assert r.returncode == 0 and 'Traceback' not in r.stderr, (command, r.stderr[-2000:])
