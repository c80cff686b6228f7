"""Bad parameter files and values for each node and the launcher: exit code 2 and one
clear line on stderr before any work starts, never a traceback (real processes)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from rail_core.control.controller_file import save_controller, zero_controller
from rail_msgs_py.params import ParamsFileError, check_params_files

sys.path.insert(0, str(Path(__file__).parent))
from ros_helpers import ros_env  # noqa: E402,F401  (fixture)

pytestmark = pytest.mark.ros

MODULES = {'rail_sim': 'rail_sim_node.sim_node',
           'rail_controller': 'rail_controller_node.controller_node',
           'rail_recorder': 'rail_recorder.recorder_node'}
PROG = {'rail_sim': 'sim_node', 'rail_controller': 'controller_node',
        'rail_recorder': 'recorder', 'launcher': 'launch.sh'}
#: a double parameter of each node, for the typed rows
DOUBLE = {'rail_sim': 'speed_kmh', 'rail_controller': 'stale_timeout_s',
          'rail_recorder': 'flush_period_s'}

# (kind, file text for node section <S> and double parameter <P>, what the line must say)
CASES = [
    ('malformed YAML', '<S>:\n  ros__parameters:\n    mode: [realtime\n', 'not valid YAML'),
    ('misspelt section', '<S>x:\n  ros__parameters:\n    <P>: 1.0\n', "did you mean '<S>'"),
    ('a mapping for a number', '<S>:\n  ros__parameters:\n    <P>: {value: 160}\n',
     '<P> is given as a mapping'),
    ('a string for a number', '<S>:\n  ros__parameters:\n    <P>: fast\n',
     "<P> must be a number, got 'fast'"),
    ('not parameter YAML', '- <S>\n- <P>\n', 'not a ROS 2 parameter file'),
]
#: rows whose fault the node finds when it declares its parameters (the line names the
#: parameter; the launcher's, which checks the files first, names the file too)
AT_DECLARATION = ('a mapping for a number', 'a string for a number')
ROWS = [(who, *case) for who in (*MODULES, 'launcher') for case in CASES]


def _file(tmp_path, who, text):
    section = 'rail_controller' if who == 'launcher' else who
    f = tmp_path / 'bad.yaml'
    f.write_text(text.replace('<S>', section).replace('<P>', DOUBLE[section]))
    return f, section


def _command(who, f, tmp_path):
    if who == 'launcher':
        return [sys.executable, '-m', 'rail_bringup.launcher', '--params', str(f),
                '--duration', '0.1', '--no-record']
    cmd = [sys.executable, '-m', MODULES[who], '--ros-args', '--params-file', str(f)]
    if who == 'rail_controller':
        z = save_controller(zero_controller(), tmp_path / 'z.json')
        cmd += ['-p', f'controller_file:={z}']
    if who == 'rail_recorder':
        cmd += ['-p', f"output:={tmp_path / 'never.mcap'}"]
    return cmd


@pytest.mark.parametrize('who, kind, text, needle', ROWS,
                         ids=[f'{r[0]}: {r[1]}' for r in ROWS])
def test_bad_parameter_file_is_one_line_and_exit_code_2(ros_env, tmp_path, who, kind, text,
                                                        needle):
    f, section = _file(tmp_path, who, text)
    r = subprocess.run(_command(who, f, tmp_path), env=ros_env, capture_output=True,
                       text=True, timeout=120)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    needle = needle.replace('<S>', section).replace('<P>', DOUBLE[section])
    assert r.returncode == 2, (r.returncode, r.stdout[-2000:], r.stderr[-2000:])
    assert 'Traceback' not in r.stderr + r.stdout, r.stderr
    assert len(lines) == 1 and lines[0].startswith(f'{PROG[who]}: error: '), r.stderr
    assert needle in lines[0], lines[0]
    if who == 'launcher' or kind not in AT_DECLARATION:
        assert str(f) in lines[0], lines[0]
    if who == 'launcher':                     # before any node started
        assert 'started' not in r.stdout and \
            r.stdout.strip().splitlines()[-1] == '[launch] result: BAD INPUT (exit code 2)'
    else:
        assert not (tmp_path / 'never.mcap').exists()


def test_a_parameter_file_for_our_nodes_is_checked_without_ros(tmp_path):
    """The check itself: namespaced and wildcard sections are sections; with schemas a
    section of no node and a value a schema refuses are refused."""
    from rail_controller_node.params import SCHEMA
    f = tmp_path / 'p.yaml'
    f.write_text('/**:\n  ros__parameters:\n    mode: lockstep\n'
                 'ns:\n  rail_controller:\n    ros__parameters:\n      ramp_time_s: 0\n'
                 'other_node:\n  ros__parameters:\n    x: 1\n')
    merged = check_params_files([str(f)])
    assert merged['rail_controller'] == {'ramp_time_s': 0} and '/**' in merged or \
        '**' in merged
    with pytest.raises(ParamsFileError, match="section 'other_node' names no node"):
        check_params_files([str(f)], {'rail_controller': SCHEMA})
    f.write_text('rail_controller:\n  ros__parameters:\n    ramp_time_s: -1.0\n')
    with pytest.raises(ParamsFileError, match='ramp_time_s = -1.0 is outside'):
        check_params_files([str(f)], {'rail_controller': SCHEMA})
