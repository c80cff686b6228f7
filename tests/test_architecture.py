"""The structure of the source tree: a ROS-free core in layers, one signal vocabulary.

Measured by ``scripts/architecture.py`` (the same analysis a person reads as a summary);
the first test runs that analysis on a small made-up tree with one fault of each kind, so
the checks below are known to see what they look for.
"""
import ast
import importlib.util
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORE = ROOT / 'src' / 'rail_core' / 'rail_core'


def _architecture():
    spec = importlib.util.spec_from_file_location('architecture', ROOT / 'scripts' / 'architecture.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


arch = _architecture()


@pytest.fixture(scope='module')
def analysis():
    return arch.analyse(ROOT)


def _write(root: Path, rel: str, text: str) -> None:
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text))


def test_the_analysis_finds_each_kind_of_fault(tmp_path):
    core = 'src/rail_core/rail_core'
    _write(tmp_path, f'{core}/__init__.py', '')
    _write(tmp_path, f'{core}/statespace.py', 'X = 1\n')
    _write(tmp_path, f'{core}/model/__init__.py', '')
    # an upward import: model (layer 1) -> control (layer 4)
    _write(tmp_path, f'{core}/model/vehicle.py', 'from rail_core.control import lq\n')
    _write(tmp_path, f'{core}/control/__init__.py', '')
    long_body = ''.join(f'    x{i} = {i}\n' for i in range(arch.MAX_FUNCTION_LINES))
    _write(tmp_path, f'{core}/control/lq.py',
           'from rail_core.statespace import X\n\n'
           'def design():\n    from rail_core.model import vehicle\n    return vehicle\n\n'
           'def plot():\n    import matplotlib\n    return matplotlib\n\n'
           'def ros():\n    import rclpy\n    return rclpy\n\n'
           'def long():\n' + long_body)
    result = arch.analyse(tmp_path)
    assert [(v['module'], v['imports']) for v in result['layer_violations']] == [
        ('rail_core.model.vehicle', 'rail_core.control.lq')]
    hidden = sorted(h['import'] for h in result['imports_in_functions'])
    assert hidden == ['rail_core.model', 'rclpy']          # matplotlib may be lazy
    assert [r['import'] for r in result['ros_imports_in_core']] == ['rclpy']
    assert [f['function'] for f in result['functions_over_limit']] == ['rail_core.control.lq.long']


def test_no_ros_import_under_rail_core(analysis):
    assert analysis['ros_imports_in_core'] == []


def test_importing_the_whole_core_loads_no_ros():
    modules = sorted(m for m in arch.modules(ROOT)
                     if m.startswith('rail_core') and not m.endswith('__main__'))
    code = ('import importlib, json, sys\n'
            f'for m in {modules!r}:\n    importlib.import_module(m)\n'
            'print(json.dumps(sorted(k for k in sys.modules if k.split(".")[0] in '
            f'{list(arch.ROS_MODULES)!r})))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


def test_message_layer_imports_no_rclpy_until_used():
    code = ('import sys, rail_msgs_py\n'
            'from rail_msgs_py import channels, topics\n'
            'print("rclpy" in sys.modules)')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == 'False'


def test_imports_between_sub_packages_point_down(analysis):
    assert not analysis['layer_violations'], '\n'.join(
        f"{v['at']}: {v['module']} -> {v['imports']}" for v in analysis['layer_violations'])


def test_core_imports_at_the_top_of_each_file(analysis):
    hidden = [h for h in analysis['imports_in_functions'] if h['module'].startswith('rail_core')]
    assert not hidden, '\n'.join(f"{h['at']}: {h['import']}" for h in hidden)


def test_no_function_over_the_limit(analysis):
    assert not analysis['functions_over_limit'], '\n'.join(
        f"{f['file']}:{f['line']}: {f['function']} {f['lines']} lines"
        for f in analysis['functions_over_limit'])


def _string_tuples(tree):
    for node in ast.walk(tree):
        if isinstance(node, (ast.Tuple, ast.List)) and node.elts and all(
                isinstance(e, ast.Constant) and isinstance(e.value, str) for e in node.elts):
            yield node, tuple(e.value for e in node.elts)


def test_the_signal_vocabulary_is_defined_once():
    from rail_core import signals
    vocab = {tuple(signals.POSITIONS), tuple(signals.MEASUREMENT_CHANNELS),
             tuple(signals.ACTUATOR_CHANNELS), tuple(signals.COMFORT_POINT_LABELS),
             tuple(signals.ACC_CHANNELS), tuple(signals.DEFL_CHANNELS)}
    topic_names = {spec.name for spec in signals.TOPICS.values()}
    found = []
    for pkg in arch.PACKAGES:
        for path in sorted((ROOT / 'src' / pkg).rglob('*.py')):
            if path == CORE / 'signals.py':
                continue
            tree = ast.parse(path.read_text())
            for node, values in _string_tuples(tree):
                if values in vocab:
                    found.append(f'{path.relative_to(ROOT)}:{node.lineno}: {values}')
            for node in ast.walk(tree):
                if (isinstance(node, ast.Assign) and isinstance(node.value, ast.Constant)
                        and node.value.value in topic_names):
                    found.append(f'{path.relative_to(ROOT)}:{node.lineno}: {node.value.value}')
    assert not found, 'defined again outside rail_core.signals:\n' + '\n'.join(found)


def test_the_message_layer_re_exports_the_core_vocabulary():
    from rail_core import signals
    from rail_msgs_py import channels, topics
    for name in channels.__all__:
        assert getattr(channels, name) is getattr(signals, name), name
    for name in topics.__all__:
        assert getattr(topics, name) is getattr(signals, name), name


def _subcommands(parser):
    import argparse
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return set(action.choices)


def test_the_command_table_names_every_command_and_loads_only_its_module():
    from rail_core import cli
    assert _subcommands(cli.build_parser()) == set(cli.COMMANDS)
    for command, module in cli.COMMANDS.items():
        registered = _subcommands(cli.build_parser([command, '--help']))
        assert command in registered
        assert registered == {c for c, m in cli.COMMANDS.items() if m == module}
    code = ('import sys\nfrom rail_core import cli\ncli.build_parser(["bag", "info", "x.mcap"])\n'
            'print(sorted(m for m in sys.modules if m.startswith("rail_core.control")))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == '[]'
