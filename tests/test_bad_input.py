"""Bad input to every ``rail`` command: one clear error line, exit code 2, no traceback.

The table :data:`ROWS` holds, per row, the command line (``{d}`` is the directory of the
input files :func:`files` writes once), the files the row needs and a regular expression
the one ``error:`` line on stderr must match.  Rows run in this process through
``rail_core.cli.main`` (an argparse error is a ``SystemExit(2)``); every one fails in the
argument checks, so the table costs no model build or simulation but where a row says
so.  Output paths that cannot be written are paths under a regular file or in ``/proc``:
they fail for every user, also for root, whom permission bits do not stop.  The few
cases that need a real process (a signal to ``rail bag play``) are separate tests.
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from rail_core.cli import main as rail_main

sys.path.insert(0, str(Path(__file__).parent))
from ros_helpers import ros_env, ros_node  # noqa: E402,F401

REPO = Path(__file__).resolve().parents[1]
CTRL = str(REPO / 'ros2_ws' / 'controllers' / 'best-parallel.json')
#: A directory no user can write in (root included): ``/proc`` takes no new files.
NOWRITE = '/proc/rail-bad-input'


def _mcap(path: Path, encoding: str, schema: tuple | None, n: int = 3) -> None:
    from mcap.writer import Writer
    with open(path, 'wb') as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(*schema) if schema else 0
        cid = w.register_channel(topic='/foo', message_encoding=encoding, schema_id=sid)
        for i in range(n):
            w.add_message(cid, log_time=i * 10 ** 9, data=b'\0\1\0\0{}',
                          publish_time=i * 10 ** 9)
        w.finish()


def _ros_mcap(path: Path, n: int = 3, step_ns: int = 10 ** 9, values: int = 8) -> None:
    """Measurements as the simulator publishes them; ``values`` < 8 keeps the eight names
    but cuts the position array (a malformed JointState)."""
    from rclpy.serialization import serialize_message
    from rail_msgs_py import convert, topics
    from rail_recorder.mcap_bag import Ros2McapWriter
    with Ros2McapWriter(path) as w:
        w.add_topic(topics.MEASUREMENTS, topics.JOINT_STATE)
        for k in range(n):
            m = convert.measurements_to_msg(np.full(8, float(k)), k * step_ns)
            m.position = m.position[:values]
            w.write(topics.MEASUREMENTS, serialize_message(m), 10 ** 9 + k * step_ns)


@pytest.fixture(scope='module')
def files(tmp_path_factory) -> Path:
    """Every input file of the table, written once."""
    from rail_core.track.irregularities import generate_track
    d = tmp_path_factory.mktemp('bad_input')
    rng = np.random.default_rng(0)
    np.savetxt(d / 'acc.csv', rng.normal(size=2000))
    (d / 'file.txt').write_text('a regular file\n')
    (d / 'comma.csv').write_text('acc\n' + ''.join(f'0,{i % 10}\n' for i in range(2000)))
    (d / 'ragged.csv').write_text('0.1\n0.2,0.3\n' + '0.1\n' * 100)
    (d / 'nan.csv').write_text('acc\n' + '0.1\n' * 50 + 'nan\n')
    (d / 'empty.csv').write_text('')
    generate_track('erri-high', 300.0, 0.5, 1).to_csv(d / 'track.csv')
    (d / 'track_bad.csv').write_text('distance_m,vertical_m\n0,0\n')
    (d / 'w_unknown.json').write_text('{"c_sky": 1e5, "no_such_gain": 2}')
    (d / 'w_wrongkey.json').write_text('{"w_acc": 1.0, "c_sky": 2}')
    (d / 'w_list.json').write_text('[1, 2, 3]')
    (d / 'w_broken.json').write_text('{"c_sky": ')
    (d / 'w_badvalue.json').write_text('{"hp_hz": -1}')
    (d / 's_one.json').write_text('{"schedule": {"80": {}}}')
    (d / 's_good.json').write_text('{"schedule": {"80": {}, "200": {}}}')
    (d / 's_list.json').write_text('{"schedule": [80, 200]}')
    (d / 's_speed.json').write_text('{"schedule": {"fast": {}, "200": {}}}')
    (d / 's_zero.json').write_text('{"schedule": {"0": {}, "200": {}}}')
    (d / 's_point.json').write_text('{"schedule": {"80": [1], "200": {}}}')
    (d / 's_key.json').write_text('{"schedule": {"80": {"no_such_gain": 1}, "200": {}}}')
    (d / 's_own_speed.json').write_text('{"schedule": {"80": {"speed_kmh": 120}, "200": {}}}')
    (d / 's_default.json').write_text('{"schedule": {"80": {}, "200": {}}, "default_kmh": -1}')
    (d / 's_shape.json').write_text('{"schedule": {"80": {"hp_order": 2}, "200": {}}}')
    (d / 'ctrl_broken.json').write_text('{"not": "a controller"}')
    B = np.ones((3, 1))
    scipy.io.savemat(d / 'complex.mat', dict(A=np.diag([-1 + 1j, -2, -3]), B=B))
    scipy.io.savemat(d / 'nan.mat', dict(A=np.diag([np.nan, -2, -3]), B=B))
    scipy.io.savemat(d / 'inf_b.mat', dict(A=np.diag([-1.0, -2, -3]), B=B * np.inf))
    np.savez(d / 'text.npz', A=np.array([['a', 'b']]), B=B)
    scipy.io.savemat(d / 'noB.mat', dict(A=np.diag([-1.0, -2, -3])))
    scipy.io.savemat(d / 'small.mat', dict(A=np.diag([-1.0, -2, -3]), B=B))
    (d / 'garbage.mat').write_bytes(b'not a mat file')
    (d / 'garbage.mcap').write_bytes(b'not an mcap file at all')
    _mcap(d / 'json.mcap', 'json', ('Foo', 'jsonschema', b'{}'))
    _mcap(d / 'noschema.mcap', 'cdr', None)
    _ros_mcap(d / 'ros.mcap')
    _ros_mcap(d / 'run.mcap', 2000, 1_000_000)
    _ros_mcap(d / 'names8_values7.mcap', 2000, 1_000_000, values=7)
    (d / 'params_bad.toml').write_text('this is = not [ toml')
    (d / 'front_text.pareto.json').write_text(
        '{"front": {"points": {"80": [[1.0, "a"]]}, "envelope": []}}')
    (d / 'front_nan.pareto.json').write_text(
        '{"front": {"points": {}, "envelope": [[NaN, 1.0]]}}')
    (d / 'front_shape.pareto.json').write_text(
        '{"front": {"points": {}, "envelope": [[1.0, 1.0, 1.0]]}}')
    (d / 'front_none.pareto.json').write_text('{"label": "x"}')
    return d


# (id, argv, regex of the error line); {d}: the files directory, {nw}: NOWRITE,
# {ctrl}: the shipped controller file
ROWS = [
    # ------------------------------------------------------------------ top level
    ('no-command', [], r'required: COMMAND|arguments are required'),
    ('unknown-command', ['fly'], r"invalid choice: 'fly'"),
    # ------------------------------------------------------------------ simulate
    ('sim-no-source', ['simulate'], r'one of the arguments --case --track is required'),
    ('sim-case-6', ['simulate', '--case', '6'], r'invalid choice: 6'),
    ('sim-case-and-track', ['simulate', '--case', '1', '--track', '{d}/track.csv'],
     r'not allowed with argument'),
    ('sim-speed-0', ['simulate', '--case', '1', '--speed', '0'], r'--speed must be a positive'),
    ('sim-speed-neg', ['simulate', '--case', '1', '--speed', '-120'], r'--speed must be a pos'),
    ('sim-speed-nan', ['simulate', '--case', '1', '--speed', 'nan'], r'--speed must be a pos'),
    ('sim-speed-text', ['simulate', '--case', '1', '--speed', 'fast'], r"invalid float"),
    ('sim-length-0', ['simulate', '--case', '1', '--length', '0'], r'--length must be a pos'),
    ('sim-length-inf', ['simulate', '--case', '1', '--length', 'inf'], r'--length must be a pos'),
    ('sim-length-huge', ['simulate', '--case', '1', '--length', '1e9'],
     r'would take .* GiB .* above the limit'),
    ('sim-fs-0', ['simulate', '--case', '1', '--fs', '0'], r'--fs must be a positive'),
    ('sim-fs-tiny', ['simulate', '--case', '1', '--fs', '1e-300'],
     r'--fs 1e-300 Hz is too low for the thesis-z weighting'),
    ('sim-fs-1', ['simulate', '--case', '1', '--fs', '1'], r'too low .* sample at'),
    ('sim-fs-huge', ['simulate', '--case', '1', '--fs', '1e9'], r'GiB .* lower --fs'),
    ('sim-factor-neg', ['simulate', '--case', '1', '--factor', '-1'], r'--factor must be'),
    ('sim-seed-neg', ['simulate', '--case', '1', '--seed', '-1'], r'--seed must be >= 0'),
    ('sim-spectrum', ['simulate', '--case', '1', '--spectrum', 'erri-medium'],
     r"unknown spectrum 'erri-medium'"),
    ('sim-track-missing', ['simulate', '--track', '{d}/nope.csv', '--speed', '100'],
     r'--track .*nope.csv: no such file'),
    ('sim-track-dir', ['simulate', '--track', '{d}', '--speed', '100'], r'is a directory'),
    ('sim-track-no-speed', ['simulate', '--track', '{d}/track.csv'], r'--track needs --speed'),
    ('sim-track-bad', ['simulate', '--track', '{d}/track_bad.csv', '--speed', '100'],
     r'missing column'),
    ('sim-out-is-file', ['simulate', '--case', '1', '--out', '{d}/file.txt'],
     r'--out .*file.txt: is a file, not a directory'),
    ('sim-out-under-file', ['simulate', '--case', '1', '--out', '{d}/file.txt/out'],
     r'file.txt is not a directory'),
    ('sim-out-nowrite', ['simulate', '--case', '1', '--out', '{nw}/out'], r'cannot write in'),
    ('sim-payload', ['simulate', '--case', '1', '--payload', 'half'], r'invalid choice'),
    # ------------------------------------------------------------------ track
    ('track-no-sub', ['track'], r'required: SUBCOMMAND|arguments are required'),
    ('gen-no-out', ['track', 'generate', '--spectrum', 'erri-high', '--length', '100'],
     r'required: --out'),
    ('gen-length-0', ['track', 'generate', '--spectrum', 'erri-high', '--length', '0',
                      '--out', '{d}/t.csv'], r'--length must be a positive'),
    ('gen-length-huge', ['track', 'generate', '--spectrum', 'erri-high', '--length', '1e9',
                         '--out', '{d}/t.csv'], r'119 GiB .* limit of 2 GiB'),
    ('gen-dx-0', ['track', 'generate', '--spectrum', 'erri-high', '--length', '100',
                  '--dx', '0', '--out', '{d}/t.csv'], r'--dx must be a positive'),
    ('gen-dx-tiny', ['track', 'generate', '--spectrum', 'erri-high', '--length', '100',
                     '--dx', '1e-9', '--out', '{d}/t.csv'], r'GiB .* coarser --dx'),
    ('gen-spectrum', ['track', 'generate', '--spectrum', 'nope', '--length', '100',
                      '--out', '{d}/t.csv'], r"unknown spectrum 'nope'"),
    ('gen-band', ['track', 'generate', '--spectrum', 'erri-high', '--length', '100',
                  '--band-min', '200', '--out', '{d}/t.csv'], r'band|wavelength'),
    ('gen-seed-neg', ['track', 'generate', '--spectrum', 'erri-high', '--length', '100',
                      '--seed', '-3', '--out', '{d}/t.csv'], r'seed'),
    ('gen-out-under-file', ['track', 'generate', '--spectrum', 'erri-high', '--length',
                            '100', '--out', '{d}/file.txt/t.csv'], r'is not a directory'),
    ('gen-out-nowrite', ['track', 'generate', '--spectrum', 'erri-high', '--length', '100',
                         '--out', '{nw}/t.csv'], r'cannot write in /proc'),
    ('gen-out-dir', ['track', 'generate', '--spectrum', 'erri-high', '--length', '100',
                     '--out', '{d}'], r'is a directory, not a file'),
    ('psd-missing', ['track', 'psd', '{d}/nope.csv'], r'not found'),
    ('psd-bad-file', ['track', 'psd', '{d}/track_bad.csv'], r'missing column'),
    ('psd-spectrum', ['track', 'psd', '{d}/track.csv', '--spectrum', 'nope', '--out',
                      '{d}/psd'], r"unknown spectrum 'nope'"),
    ('psd-band-neg', ['track', 'psd', '{d}/track.csv', '--band-min', '-1', '--out',
                      '{d}/psd'], r'--band-min must be a positive'),
    ('psd-out-is-file', ['track', 'psd', '{d}/track.csv', '--out', '{d}/file.txt'],
     r'is a file, not a directory'),
    ('psd-out-nowrite', ['track', 'psd', '{d}/track.csv', '--out', '{nw}'],
     r'cannot write in'),
    # ------------------------------------------------------------------ comfort
    ('comfort-no-sub', ['comfort'], r'required: SUBCOMMAND|arguments are required'),
    ('weight-filter', ['comfort', 'weighting', '--filter', 'nope', '--freq', '1'],
     r'unknown filter'),
    ('weight-freq-text', ['comfort', 'weighting', '--filter', 'iso-wk', '--freq', '1,x'],
     r'not a number'),
    ('weight-freq-neg', ['comfort', 'weighting', '--filter', 'iso-wk', '--freq', '-1'],
     r'finite frequency >= 0'),
    ('weight-freq-nan', ['comfort', 'weighting', '--filter', 'iso-wk', '--freq', 'nan'],
     r'finite frequency'),
    ('weight-freq-empty', ['comfort', 'weighting', '--filter', 'iso-wk', '--freq', ','],
     r'at least one frequency'),
    ('eval-missing', ['comfort', 'evaluate', '{d}/nope.csv', '--fs', '100'], r'no such file'),
    ('eval-no-fs', ['comfort', 'evaluate', '{d}/acc.csv'], r'required: --fs'),
    ('eval-fs-0', ['comfort', 'evaluate', '{d}/acc.csv', '--fs', '0'], r'positive finite'),
    ('eval-fs-tiny', ['comfort', 'evaluate', '{d}/acc.csv', '--fs', '1e-300'],
     r'too low for the thesis-z weighting'),
    ('eval-fs-1', ['comfort', 'evaluate', '{d}/acc.csv', '--fs', '1'],
     r'Nyquist frequency 0.5 Hz is below the weighting band'),
    ('eval-fs-1-y', ['comfort', 'evaluate', '{d}/acc.csv', '--fs', '1', '--direction', 'y'],
     r'thesis-xy'),
    ('eval-fs-inf', ['comfort', 'evaluate', '{d}/acc.csv', '--fs', 'inf'], r'positive fin'),
    ('eval-direction', ['comfort', 'evaluate', '{d}/acc.csv', '--fs', '100',
                        '--direction', 'w'], r'invalid choice'),
    ('eval-comma', ['comfort', 'evaluate', '{d}/comma.csv', '--fs', '100'],
     r'2 cells, but the header has 1 \(a decimal comma'),
    ('eval-ragged', ['comfort', 'evaluate', '{d}/ragged.csv', '--fs', '100'],
     r'line 2: 2 cells, but the first line has 1'),
    ('eval-nan', ['comfort', 'evaluate', '{d}/nan.csv', '--fs', '100'], r'non-finite'),
    ('eval-empty', ['comfort', 'evaluate', '{d}/empty.csv', '--fs', '100'], r'empty'),
    ('eval-column', ['comfort', 'evaluate', '{d}/acc.csv', '--fs', '100', '--column', 'az'],
     r'no header'),
    # ------------------------------------------------------------------ model
    ('model-no-sub', ['model'], r'required: SUBCOMMAND|arguments are required'),
    ('info-speed-0', ['model', 'info', '--speed', '0'], r'--speed must be a positive'),
    ('info-speed-inf', ['model', 'info', '--speed', 'inf'], r'--speed must be a positive'),
    ('info-max-freq', ['model', 'info', '--max-freq', '-1'], r'--max-freq must be a positive'),
    ('info-params-missing', ['model', 'info', '--params', '{d}/nope.toml'],
     r'no such parameter file'),
    ('info-params-bad', ['model', 'info', '--params', '{d}/params_bad.toml'],
     r'params_bad.toml'),
    ('info-passengers-empty', ['model', 'info', '--passengers', 'rigid'],
     r'--passengers describes the full payload'),
    ('info-fidelity', ['model', 'info', '--fidelity', 'ultra'], r'invalid choice'),
    ('export-suffix', ['model', 'export', '--out', '{d}/m.txt'], r'must end in .mat or .npz'),
    ('export-under-file', ['model', 'export', '--out', '{d}/file.txt/m.mat'],
     r'file.txt is not a directory'),
    ('export-nowrite', ['model', 'export', '--out', '{nw}/m.npz'], r'cannot write in'),
    ('export-form', ['model', 'export', '--out', '{d}/m.mat', '--form', 'x'],
     r'invalid choice'),
    # ------------------------------------------------------------------ reduce
    ('reduce-nothing', ['reduce'], r'give --method'),
    ('reduce-ctrl-missing', ['reduce', '--controller', '{d}/nope.json', '--order', '3',
                             '--out', '{d}/r.json'], r'--controller .*nope.json: no such file'),
    ('reduce-ctrl-broken', ['reduce', '--controller', '{d}/ctrl_broken.json', '--order', '3',
                            '--out', '{d}/r.json'], r'not a rail-controller file'),
    ('reduce-ctrl-no-order', ['reduce', '--controller', '{ctrl}', '--out', '{d}/r.json'],
     r'--controller needs --order N'),
    ('reduce-ctrl-order-0', ['reduce', '--controller', '{ctrl}', '--order', '0', '--out',
                             '{d}/r.json'], r'--controller needs --order N'),
    ('reduce-ctrl-order-big', ['reduce', '--controller', '{ctrl}', '--order', '999', '--out',
                               '{d}/r.json'], r'order 999 exceeds the controller'),
    ('reduce-ctrl-no-out', ['reduce', '--controller', '{ctrl}', '--order', '3'],
     r'give --out FILE.json'),
    ('reduce-ctrl-suffix', ['reduce', '--controller', '{ctrl}', '--order', '3', '--out',
                            '{d}/r.mat'], r'--out must end in .json'),
    ('reduce-ctrl-method', ['reduce', '--controller', '{ctrl}', '--method', 'bt', '--order',
                            '3', '--out', '{d}/r.json'], r'--method is for models'),
    ('reduce-no-out', ['reduce', '--method', 'bt', '--order', '5'], r'give --out'),
    ('reduce-suffix', ['reduce', '--method', 'bt', '--order', '5', '--out', '{d}/r.txt'],
     r'must end in .mat or .npz'),
    ('reduce-order-neg', ['reduce', '--method', 'bt', '--order', '-1', '--out', '{d}/r.mat'],
     r'--order must be >= 0'),
    ('reduce-fmax-0', ['reduce', '--method', 'tailored-a', '--f-max', '0', '--out',
                       '{d}/r.mat'], r'--f-max must be positive'),
    ('reduce-obs-nan', ['reduce', '--method', 'tailored-a', '--obs-limit', 'nan', '--out',
                        '{d}/r.mat'], r'--obs-limit must be a finite'),
    ('reduce-order-and-ctrb', ['reduce', '--method', 'tailored-a', '--order', '5',
                               '--ctrb-limit', '0.1', '--out', '{d}/r.mat'],
     r'exclude each other'),
    ('reduce-under-file', ['reduce', '--method', 'bt', '--order', '5', '--out',
                           '{d}/file.txt/r.mat'], r'is not a directory'),
    ('reduce-nowrite', ['reduce', '--method', 'bt', '--order', '5', '--out', '{nw}/r.mat'],
     r'cannot write in'),
    ('reduce-model-missing', ['reduce', '--model', '{d}/nope.mat', '--method', 'bt',
                              '--order', '2', '--out', '{d}/r.mat'], r'no such file'),
    ('reduce-model-complex', ['reduce', '--model', '{d}/complex.mat', '--method', 'bt',
                              '--order', '2', '--out', '{d}/r.mat'],
     r'A is complex; a state-space model here has real matrices'),
    ('reduce-model-nan', ['reduce', '--model', '{d}/nan.mat', '--method', 'bt', '--order',
                          '2', '--out', '{d}/r.mat'], r'A has 1 non-finite entries'),
    ('reduce-model-inf-b', ['reduce', '--model', '{d}/inf_b.mat', '--method', 'bt',
                            '--order', '2', '--out', '{d}/r.mat'], r'B has 3 non-finite'),
    ('reduce-model-text', ['reduce', '--model', '{d}/text.npz', '--method', 'bt', '--order',
                           '2', '--out', '{d}/r.mat'], r'A is not a numeric matrix'),
    ('reduce-model-noB', ['reduce', '--model', '{d}/noB.mat', '--method', 'bt', '--order',
                          '2', '--out', '{d}/r.mat'], r'needs at least A and B'),
    ('reduce-model-garbage', ['reduce', '--model', '{d}/garbage.mat', '--method', 'bt',
                              '--order', '2', '--out', '{d}/r.mat'], r'cannot read model'),
    ('reduce-order-too-big', ['reduce', '--model', '{d}/small.mat', '--method', 'bt',
                              '--order', '9', '--out', '{d}/r.mat'],
     r'--order 9 exceeds the model order 3'),
    ('compare-no-dir', ['reduce', '--compare'], r'--compare needs --out-dir'),
    ('compare-orders', ['reduce', '--compare', '--orders', '9,x', '--out-dir', '{d}/c'],
     r'--orders must be comma-separated integers'),
    ('compare-methods', ['reduce', '--compare', '--methods', 'pca', '--out-dir', '{d}/c'],
     r"unknown --methods \['pca'\]"),
    ('compare-dir-is-file', ['reduce', '--compare', '--out-dir', '{d}/file.txt'],
     r'is a file, not a directory'),
    # ------------------------------------------------------------------ coupling, validity
    ('coupling-freqs', ['coupling', '--freqs', '1,x', '--no-plots'], r'comma-separated'),
    ('coupling-freq-neg', ['coupling', '--freqs', '-1', '--no-plots'], r'not a valid freq'),
    ('coupling-crossover-0', ['coupling', '--crossover', '0', '--no-plots'], r'> 0 Hz'),
    ('coupling-tol', ['coupling', '--tol', '0', '--no-plots'], r'--tol must be positive'),
    ('coupling-decouple', ['coupling', '--decouple-at', '-5', '--no-plots'],
     r'--decouple-at must be a positive'),
    ('coupling-out-file', ['coupling', '--out-dir', '{d}/file.txt'],
     r'--out-dir .*is a file'),
    ('coupling-speed', ['coupling', '--speed', '0', '--no-plots'], r'--speed must be a pos'),
    ('validity-fmin', ['validity', '--fmin', '0', '--no-plots'], r'fmin'),
    ('validity-order', ['validity', '--fmin', '10', '--fmax', '1', '--no-plots'], r'fmin'),
    ('validity-per-decade', ['validity', '--per-decade', '0', '--no-plots'], r'per_decade'),
    ('validity-tol', ['validity', '--tol-db', '-1', '--no-plots'], r'tolerance'),
    ('validity-out-nowrite', ['validity', '--out-dir', '{nw}'], r'cannot write in'),
    # ------------------------------------------------------------------ requirements
    ('req-payload', ['requirements', '--payload-mass', '-1'], r'payload_mass'),
    ('req-rated-force', ['requirements', '--rated-force', '0'], r'rated_force'),
    ('req-cog', ['requirements', '--cog-height', 'nan'], r'cog_height'),
    ('req-params', ['requirements', '--params', '{d}/nope.toml'], r'no such parameter file'),
    ('req-text', ['requirements', '--peak-force', 'big'], r'invalid float'),
    # ------------------------------------------------------------------ design
    ('bound-low-above-high', ['bound', '--low', '1', '--high', '0.5'], r'must be below'),
    ('bound-steps', ['bound', '--steps', '-1'], r'--steps must be at least 0'),
    ('bound-iterations', ['bound', '--iterations', '0'], r'--iterations must be at least 1'),
    ('bound-speed', ['bound', '--speed', '-5'], r'--speed'),
    ('bound-wz-nan', ['bound', '--wz-positions', 'nan'], r'--wz-positions'),
    ('bound-scenario', ['bound', '--scenario', '2'], r"invalid choice: '2'"),
    ('design-no-method', ['design', '--out', '{d}/c.json'], r'required: --method'),
    ('design-method', ['design', '--method', 'lq', '--out', '{d}/c.json'],
     r"unknown --method 'lq'"),
    ('design-rate-0', ['design', '--method', 'skyhook', '--rate', '0', '--out', '{d}/c.json'],
     r'--rate must be a positive'),
    ('design-rate-0-lq', ['design', '--method', 'lq-thesis', '--rate', '0', '--out',
                          '{d}/c.json'], r'--rate must be a positive'),
    ('design-rate-nan', ['design', '--method', 'h2', '--rate', 'nan', '--out', '{d}/c.json'],
     r'--rate must be a positive'),
    ('design-out-nowrite', ['design', '--method', 'skyhook', '--out', '{nw}/c.json'],
     r'--out /proc/.*cannot write in /proc'),
    ('design-out-under-file', ['design', '--method', 'skyhook', '--out',
                               '{d}/file.txt/c.json'], r'file.txt is not a directory'),
    ('design-out-dir', ['design', '--method', 'skyhook', '--out', '{d}'], r'is a directory'),
    ('design-weights-missing', ['design', '--method', 'skyhook', '--weights', '{d}/no.json',
                                '--out', '{d}/c.json'], r'--weights .*no such file'),
    ('design-weights-unknown', ['design', '--method', 'skyhook', '--weights',
                                '{d}/w_unknown.json', '--out', '{d}/c.json'],
     r'no_such_gain not taken by skyhook; it takes: c_sky'),
    ('design-weights-other-method', ['design', '--method', 'h2', '--weights',
                                     '{d}/w_wrongkey.json', '--out', '{d}/c.json'],
     r'c_sky not taken by h2'),
    ('design-weights-list', ['design', '--method', 'skyhook', '--weights', '{d}/w_list.json',
                             '--out', '{d}/c.json'], r'must hold a JSON object'),
    ('design-weights-broken', ['design', '--method', 'skyhook', '--weights',
                               '{d}/w_broken.json', '--out', '{d}/c.json'], r'not valid JSON'),
    ('design-weights-value', ['design', '--method', 'skyhook', '--weights',
                              '{d}/w_badvalue.json', '--out', '{d}/c.json'],
     r'hp_hz must be positive'),
    ('design-model-missing', ['design', '--method', 'h2', '--model', '{d}/nope.mat',
                              '--out', '{d}/c.json'], r'--model .*no such file'),
    ('design-workers-single', ['design', '--method', 'skyhook', '--workers', '2', '--out',
                               '{d}/c.json'], r'--workers / --scheduler run the points of a '
                                              r'schedule recipe'),
    ('design-schedule-one', ['design', '--method', 'skyhook', '--weights', '{d}/s_one.json',
                             '--out', '{d}/c.json'], r'schedule needs two or more speed points'),
    ('design-schedule-list', ['design', '--method', 'skyhook', '--weights', '{d}/s_list.json',
                              '--out', '{d}/c.json'], r'schedule must be an object of speed'),
    ('design-schedule-speed', ['design', '--method', 'skyhook', '--weights',
                               '{d}/s_speed.json', '--out', '{d}/c.json'],
     r"schedule point 'fast': a speed point must be a number"),
    ('design-schedule-zero', ['design', '--method', 'skyhook', '--weights', '{d}/s_zero.json',
                              '--out', '{d}/c.json'], r"point '0': a speed point must be a pos"),
    ('design-schedule-point', ['design', '--method', 'skyhook', '--weights',
                               '{d}/s_point.json', '--out', '{d}/c.json'],
     r"schedule point '80': its options must be an object"),
    ('design-schedule-key', ['design', '--method', 'skyhook', '--weights', '{d}/s_key.json',
                             '--out', '{d}/c.json'],
     r"schedule point '80': option\(s\) no_such_gain not taken by skyhook"),
    ('design-schedule-own-speed', ['design', '--method', 'target-lqg', '--weights',
                                   '{d}/s_own_speed.json', '--out', '{d}/c.json'],
     r"schedule point '80' sets speed_kmh 120: a point is designed at its own speed"),
    ('design-schedule-default', ['design', '--method', 'skyhook', '--weights',
                                 '{d}/s_default.json', '--out', '{d}/c.json'],
     r'default_kmh: the speed of the default design must be a positive'),
    ('design-schedule-shape', ['design', '--method', 'skyhook', '--weights',
                               '{d}/s_shape.json', '--out', '{d}/c.json'],
     r'skyhook schedule: .*\(80 km/h\): Ac has shape \(18, 18\), the controller.s is '
     r'\(14, 14\): every design of a schedule has the same shape'),
    ('design-workers-0', ['design', '--method', 'skyhook', '--weights', '{d}/s_good.json',
                          '--workers', '0', '--out', '{d}/c.json'], r'--workers must be >= 1'),
    # ------------------------------------------------------------------ evaluate
    ('eval-no-ctrl', ['evaluate'], r'required: --controller'),
    ('eval-ctrl-missing', ['evaluate', '--controller', '{d}/nope.json'], r'nope.json'),
    ('eval-ctrl-broken', ['evaluate', '--controller', '{d}/ctrl_broken.json'],
     r'ctrl_broken.json'),
    ('eval-speed-0', ['evaluate', '--controller', '{ctrl}', '--speed', '0'],
     r'--speed: 0 is not a positive speed'),
    ('eval-speed-list', ['evaluate', '--controller', '{ctrl}', '--speed', '200,-1'],
     r'--speed: -1 is not a positive'),
    ('eval-speed-text', ['evaluate', '--controller', '{ctrl}', '--speed', '200,x'],
     r'--speed takes numbers'),
    ('eval-case-speed', ['evaluate', '--controller', '{ctrl}', '--case', '1', '--speed',
                         '120'], r'--case sets the speed and track'),
    ('eval-track-spectrum', ['evaluate', '--controller', '{ctrl}', '--track',
                             '{d}/track.csv', '--spectrum', 'erri-low'],
     r'--spectrum goes with a generated'),
    ('eval-length', ['evaluate', '--controller', '{ctrl}', '--length', '0'],
     r'--length must be a positive'),
    ('eval-spectrum', ['evaluate', '--controller', '{ctrl}', '--spectrum', 'erri-high,x'],
     r'--spectrum: unknown x'),
    ('eval-track-missing', ['evaluate', '--controller', '{ctrl}', '--track', '{d}/no.csv'],
     r'--track .*no such file'),
    ('eval-seed', ['evaluate', '--controller', '{ctrl}', '--seed', '-1'], r'--seed must be'),
    ('eval-front-single', ['evaluate', '--controller', '{ctrl}', '--front',
                           '{d}/f.pareto.json'], r'--front and --front-label go with --envelope'),
    ('eval-front-suffix', ['evaluate', '--envelope', '--controller', '{ctrl}', '--front',
                           '{d}/f.png'], r'--front must end in .pareto.json'),
    ('eval-front-dir', ['evaluate', '--envelope', '--controller', '{ctrl}', '--front',
                        '{d}/track.csv/f.pareto.json'], r'--front'),
    # ------------------------------------------------------------------ tune
    ('tune-no-out', ['tune'], r'required: --out'),
    ('tune-evals-0', ['tune', '--evaluations', '0', '--out', '{d}/t.json'],
     r'--evaluations must be at least 1'),
    ('tune-speeds-0', ['tune', '--speeds', '0', '--out', '{d}/t.json'],
     r'--speeds: 0 is not a positive'),
    ('tune-seeds-text', ['tune', '--seeds', '1,a', '--out', '{d}/t.json'],
     r'--seeds takes integers'),
    ('tune-rate', ['tune', '--rate', '-1', '--out', '{d}/t.json'], r'--rate must be a pos'),
    ('tune-out-nowrite', ['tune', '--out', '{nw}/t.json'], r'cannot write in'),
    ('tune-start-missing', ['tune', '--start', '{d}/nope.json', '--out', '{d}/t.json'],
     r'nope.json'),
    ('tune-method', ['tune', '--method', 'lq-thesis', '--out', '{d}/t.json'], r'invalid choice'),
    # ------------------------------------------------------------------ pareto
    ('pareto-none', ['pareto'], r'required: FILE.pareto.json'),
    ('pareto-missing', ['pareto', '{d}/nope.pareto.json'], r'rail pareto .*nope.pareto.json'),
    ('pareto-text', ['pareto', '{d}/front_text.pareto.json'], r'not a pareto file.*float'),
    ('pareto-nan', ['pareto', '{d}/front_nan.pareto.json'], r'finite \[comfort, deflection'),
    ('pareto-shape', ['pareto', '{d}/front_shape.pareto.json'], r'finite \[comfort, def'),
    ('pareto-no-front', ['pareto', '{d}/front_none.pareto.json'], r"KeyError: 'front'"),
    ('pareto-not-json', ['pareto', '{d}/w_broken.json'], r'not a pareto file.*JSON'),
    ('pareto-out-svg', ['pareto', '{ctrl}', '--out', '{d}/f.svg'], r'--out must end in .png'),
    ('pareto-out-nowrite', ['pareto', '{ctrl}', '--out', '{nw}/f.png'], r'cannot write in'),
    ('tune-h2-alone', ['tune', '--method', 'h2', '--out', '{d}/t.json'],
     r'--method h2 is tuned with --envelope only'),
    # ------------------------------------------------------------------ bag
    ('bag-no-sub', ['bag'], r'required: SUBCOMMAND|arguments are required'),
    ('bag-info-missing', ['bag', 'info', '{d}/nope.mcap'], r'nope.mcap'),
    ('bag-info-garbage', ['bag', 'info', '{d}/garbage.mcap'], r'garbage.mcap'),
    ('bag-info-topic-map', ['bag', 'info', '{d}/ros.mcap', '--topic-map', 'nonsense'],
     r'topic'),
    ('bag-analyze-missing', ['bag', 'analyze', '{d}/nope.mcap'], r'nope.mcap'),
    ('bag-analyze-garbage', ['bag', 'analyze', '{d}/garbage.mcap'], r'garbage.mcap'),
    ('bag-analyze-report-under-file', ['bag', 'analyze', '{d}/run.mcap', '--report',
                                       '{d}/file.txt/report'], r'file.txt.*[Nn]ot a directory'),
    ('bag-analyze-report-nowrite', ['bag', 'analyze', '{d}/run.mcap', '--report',
                                    '{nw}/report'], r'--report .*cannot write in'),
    ('bag-analyze-names-values', ['bag', 'analyze', '{d}/names8_values7.mcap'],
     r'malformed sensor_msgs/msg/JointState: 8 names but 7 position values'),
    ('bag-compare-missing', ['bag', 'compare', '{d}/nope.mcap', '{d}/ros.mcap'],
     r'nope.mcap'),
    ('bag-compare-one', ['bag', 'compare', '{d}/ros.mcap'], r'required: OTHER.mcap'),
    ('play-rate-0', ['bag', 'play', '{d}/ros.mcap', '--rate', '0'], r'--rate: must be a pos'),
    ('play-rate-neg', ['bag', 'play', '{d}/ros.mcap', '--rate', '-2'], r'--rate: must be'),
    ('play-rate-nan', ['bag', 'play', '{d}/ros.mcap', '--rate', 'nan'], r'--rate: must be'),
    ('play-rate-inf', ['bag', 'play', '{d}/ros.mcap', '--rate', 'inf'], r'--rate: must be'),
    ('play-delay-neg', ['bag', 'play', '{d}/ros.mcap', '--delay', '-1'],
     r'--delay: must be a finite number of seconds >= 0'),
    ('play-delay-inf', ['bag', 'play', '{d}/ros.mcap', '--delay', 'inf'], r'--delay: must'),
    ('play-wait-neg', ['bag', 'play', '{d}/ros.mcap', '--wait-subscribers', '-1'],
     r'--wait-subscribers: must be >= 0'),
    ('play-topic-map', ['bag', 'play', '{d}/ros.mcap', '--topic-map', 'nonsense'], r'topic'),
    ('play-missing', ['bag', 'play', '{d}/nope.mcap'], r'nope.mcap'),
    ('play-garbage', ['bag', 'play', '{d}/garbage.mcap'], r'garbage.mcap'),
    ('play-json-schema', ['bag', 'play', '{d}/json.mcap'],
     r"topic /foo holds json-encoded messages of type 'Foo'; only ROS 2 messages"),
    ('play-no-schema', ['bag', 'play', '{d}/noschema.mcap'], r"\(no schema\).*only ROS 2"),
    ('play-topic-absent', ['bag', 'play', '{d}/ros.mcap', '--topics', '/nope'],
     r'topic\(s\) /nope not in the bag'),
]


def _argv(row_argv, d: Path) -> list[str]:
    return [a.format(d=d, nw=NOWRITE, ctrl=CTRL) for a in row_argv]


def _run(argv: list[str], capsys) -> tuple[int, str]:
    try:
        rc = rail_main(argv)
    except SystemExit as exc:              # argparse
        rc = exc.code
    return rc, capsys.readouterr().err


def test_the_table_covers_every_command():
    import rail_core.cli as cli
    ids = [r[0] for r in ROWS]
    assert len(ids) == len(set(ids)) and len(ROWS) >= 100
    commands = {r[1][0] for r in ROWS if r[1]}
    assert set(cli.COMMANDS) <= commands
    subs = {(r[1][0], r[1][1]) for r in ROWS if len(r[1]) > 1}
    for pair in [('bag', 'info'), ('bag', 'analyze'), ('bag', 'compare'), ('bag', 'play'),
                 ('comfort', 'weighting'), ('comfort', 'evaluate'), ('model', 'info'),
                 ('model', 'export'), ('track', 'generate'), ('track', 'psd')]:
        assert pair in subs, pair


@pytest.mark.parametrize('row_id, argv, pattern', ROWS, ids=[r[0] for r in ROWS])
def test_bad_input_is_one_line_and_exit_2(row_id, argv, pattern, files, capsys):
    rc, err = _run(_argv(argv, files), capsys)
    assert 'Traceback' not in err, err
    errors = [ln for ln in err.splitlines() if 'error:' in ln]
    assert len(errors) == 1, err
    assert re.search(pattern, errors[0]), errors[0]
    assert rc == 2, err


@pytest.mark.skipif(os.geteuid() == 0, reason='permission bits do not stop root')
def test_read_only_directory(tmp_path, capsys):
    ro = tmp_path / 'ro'
    ro.mkdir()
    ro.chmod(0o500)
    try:
        for argv in (['design', '--method', 'skyhook', '--out', str(ro / 'c.json')],
                     ['simulate', '--case', '1', '--out', str(ro / 'sim')],
                     ['track', 'generate', '--spectrum', 'erri-high', '--length', '100',
                      '--out', str(ro / 't.csv')]):
            rc, err = _run(argv, capsys)
            assert rc == 2 and 'cannot write in' in err and 'Traceback' not in err, err
    finally:
        ro.chmod(0o700)


def test_checks_run_before_the_work(files, capsys):
    """A path that cannot be written fails before the track is generated: with a length
    whose generation takes long, the error comes at once (no file is made either)."""
    out = files / 'file.txt' / 't.csv'
    rc, err = _run(['track', 'generate', '--spectrum', 'erri-high', '--length', '2e7',
                    '--out', str(out)], capsys)
    assert rc == 2 and 'is not a directory' in err
    assert not (files / 't.csv').exists()


# ---------------------------------------------------------------------- silent wrong results
def test_case_speed_is_applied(tmp_path, capsys):
    """``--speed`` with ``--case`` runs at that speed (and says so), not the case's."""
    rc = rail_main(['simulate', '--case', '1', '--speed', '120', '--length', '200',
                    '--fs', '200', '--json'])
    import json
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out['run']['speed_kmh'] == 120.0
    assert '120 km/h' in out['run']['name']


def test_short_run_is_refused(capsys):
    """A track too short for the tables (the run is the track minus the wheelset spacing)
    is refused with the length it needs, not computed from a fraction of a second."""
    rc, err = _run(['simulate', '--case', '1', '--length', '10'], capsys)
    assert rc == 2 and re.search(r'lasts 0\.\d+ s .* at least 2.5 s', err), err


def test_low_sample_rate_warns_when_part_of_the_band_is_missing(files, capsys):
    """Between the -6 dB and the -20 dB upper edge of the weighting the index is computed
    and marked a lower bound."""
    assert rail_main(['comfort', 'evaluate', str(files / 'acc.csv'), '--fs', '100']) == 0
    out = capsys.readouterr().out
    assert re.search(r'note: thesis-z: the weighting band reaches 10\d Hz .* Nyquist '
                     r'frequency is 50 Hz', out), out
    assert rail_main(['comfort', 'evaluate', str(files / 'acc.csv'), '--fs', '1000']) == 0
    assert 'lower bound' not in capsys.readouterr().out


def test_design_help_describes_the_weights_file(capsys):
    with pytest.raises(SystemExit):
        rail_main(['design', '--help'])
    out = capsys.readouterr().out
    from rail_core.control.registry import METHODS
    for name, method in METHODS.items():
        assert f'\n{name}:' in out
        for key in method.options:
            assert f'  {key}: ' in out, (name, key)
    assert '{"c_sky": [3e5' in out and 'keys per method' in out


def test_design_help_examples_are_valid(tmp_path, capsys):
    """The skyhook example of ``rail design --help`` designs a controller."""
    with pytest.raises(SystemExit):
        rail_main(['design', '--help'])
    line = next(ln for ln in capsys.readouterr().out.splitlines()
                if ln.strip().startswith('sky.json:'))
    (tmp_path / 'sky.json').write_text(line.split(':', 1)[1])
    assert rail_main(['design', '--method', 'skyhook', '--weights', str(tmp_path / 'sky.json'),
                      '--out', str(tmp_path / 'c.json')]) == 0


def test_high_fidelity_model_info_reports_static_deflection(capsys):
    """The Appendix B integrators make A singular; the static deflection is that of the
    track at rest, with a note, and no traceback."""
    assert rail_main(['model', 'info', '--fidelity', 'high', '--json']) == 0
    import json
    out = json.loads(capsys.readouterr().out)
    defl = out['static_deflection_m']['defl_b1_centre']
    assert defl is not None and -0.5 < defl < 0.0
    assert any('integrator states' in n for n in out['static_deflection_notes'])


def test_static_equilibrium_says_what_it_cannot_fix():
    """A free mass (no spring) under gravity has no equilibrium; a free mass that gravity
    does not push has one, but its position is not fixed by it."""
    from rail_core.model.modes import static_equilibrium
    from rail_core.statespace import NamedStateSpace
    A = np.array([[0.0, 1.0], [0.0, 0.0]])             # x'' = force / m, no spring
    m = NamedStateSpace.build(A, np.zeros((2, 1)), None, np.array([[1.0, 0.0]]), None, None,
                              output_names=['pos'], meta={'gravity_state_input': [0.0, -1.0]})
    y, _, notes = static_equilibrium(m)
    assert y == {'pos': None} and 'no static equilibrium' in notes[0]
    m0 = m.with_(meta={'gravity_state_input': [0.0, 0.0]})
    y, _, notes = static_equilibrium(m0)
    assert y == {'pos': None} and 'not fixed' in notes[0]


# ---------------------------------------------------------------------- a real process
@pytest.mark.ros
def test_play_stops_at_sigterm_at_any_rate(files, ros_env, ros_node):
    """``rail bag play --rate 1e-9`` waits years for its second message; SIGTERM ends it
    at once, with exit code 0 and no traceback.  The signal is sent once the player
    publishes (its first message arrived), so it is in its schedule's wait."""
    from sensor_msgs.msg import JointState
    from rail_msgs_py import topics
    got = []
    ros_node.node.create_subscription(JointState, topics.MEASUREMENTS, got.append, 10)
    proc = subprocess.Popen([sys.executable, '-m', 'rail_core.cli', 'bag', 'play',
                             str(files / 'ros.mcap'), '--rate', '1e-9',
                             '--wait-subscribers', '1'], env=ros_env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert ros_node.spin_until(lambda: got or proc.poll() is not None, 60.0)
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.5)                          # into the wait for the second message
        proc.send_signal(signal.SIGTERM)
        # bounded generously: the player acts within one 50 ms sleep slice
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err.decode()
    assert b'Traceback' not in err
