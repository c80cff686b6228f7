"""The operating envelope (rail_core.control.envelope) and ``rail evaluate --envelope``.

Runs are short (300 m) and on a few conditions where the test is about the machinery; the
condition set itself is checked as data.  Same numbers on Dask: a worker runs the same code
on the same inputs, so the figures agree to rounding (see tests/test_sweep.py for why that
is up to about 100 eps; RTOL allows 4096 eps, far below any printed figure).
"""
import io
import json
from pathlib import Path

import numpy as np
import pytest

from rail_core.control import envelope
from rail_core.control.controller_file import (load_controller, save_controller,
                                               static_gain_controller, zero_controller)
from rail_core.control.envelope import (CRITERIA, DESIGN_SEEDS, ENVELOPE, ENVELOPE_TARGETS,
                                        FAILED_MARGIN, REPORT_SEEDS, WZ_COMFORT_POINTS,
                                        Condition, condition_by_name, evaluate_envelope,
                                        worst_margin)
from rail_core.control.evaluation import EvalSpec, evaluate
from rail_core.control.sweep import Executor, Progress
from rail_core.model.vehicle import build_vehicle_model

ROOT = Path(__file__).resolve().parents[1]
BEST = str(ROOT / 'ros2_ws' / 'controllers' / 'best-parallel.json')
SHORT = dict(length_m=300.0)
#: a curve (thesis case), a full payload and the high-fidelity model
SUBSET = tuple(condition_by_name(n) for n in ('case 2', 'full-payload 120',
                                              'high-fidelity 200'))
RTOL = 4096 * np.finfo(float).eps
#: ratio of the zero controller's run to the passive run: the existing bound of
#: test_control_evaluation (the same paths to rounding)
ONE = dict(abs=1e-9)


def _unstable():
    Dc = np.zeros((4, 8))
    Dc[[0, 1, 2, 3], [2, 3, 6, 7]] = 5e7          # force = +k * deflection: negative stiffness
    return static_gain_controller(Dc)


def test_the_condition_set_is_the_envelope():
    names = [c.name for c in ENVELOPE]
    assert names == ['case 1', 'case 2', 'case 3', 'case 4', 'case 5',
                     'erri-high 80', 'erri-high 120', 'erri-high 160', 'erri-high 200',
                     'erri-high 250', 'full-payload 120', 'full-payload 200', 'fra-4 160',
                     'high-fidelity 120', 'high-fidelity 200']
    for k in range(1, 6):
        assert condition_by_name(f'case {k}').spec(seed=3) == EvalSpec.for_case(k, seed=3)
    key = lambda s: (s.speed_kmh, s.spectrum, s.irregularity_factor, s.payload, s.fidelity,
                     s.radius_m, s.track_file)
    expected = {f'erri-high {v}': (v, 'erri-high', 1.0, 'empty', 'default', None, None)
                for v in (80, 120, 160, 200, 250)}
    expected.update({f'full-payload {v}': (v, 'erri-high', 1.0, 'full', 'default', None, None)
                     for v in (120, 200)})
    expected['fra-4 160'] = (160, 'fra-4', 1.0, 'empty', 'default', None, None)
    expected.update({f'high-fidelity {v}': (v, 'erri-high', 1.0, 'empty', 'high', None, None)
                     for v in (120, 200)})
    for name, want in expected.items():
        assert key(condition_by_name(name).spec(seed=1)) == want, name
    assert ENVELOPE_TARGETS == dict(wz_positions=0.75, wz_comfort_points=0.85,
                                    deflection=1.0, force=1.0, limit_cycle=0.0)
    assert WZ_COMFORT_POINTS == ('B1_C', 'C_C', 'B2_C')


def test_a_condition_refuses_what_it_does_not_own():
    with pytest.raises(ValueError, match='sets speed_kmh'):
        condition_by_name('erri-high 80').spec(speed_kmh=200.0)
    with pytest.raises(ValueError, match='sets payload'):
        condition_by_name('case 3').spec(payload='empty')
    with pytest.raises(ValueError, match='not EvalSpec fields'):
        Condition('x', (('speed', 100.0),))


def test_design_and_report_seeds_are_disjoint():
    assert DESIGN_SEEDS and REPORT_SEEDS
    assert not set(DESIGN_SEEDS) & set(REPORT_SEEDS)
    assert len(set(REPORT_SEEDS)) == len(REPORT_SEEDS)


def test_the_zero_controller_is_the_passive_vehicle_on_every_condition():
    stream = io.StringIO()
    r, = evaluate_envelope(zero_controller(), DESIGN_SEEDS, conditions=SUBSET,
                           progress=Progress(0, 'env', 'lines', stream=stream), **SHORT)
    assert len(stream.getvalue().splitlines()) == r['distinct_runs'] == 6
    for row in r['conditions'] + [r['worst']]:
        for k in ('wz_positions', 'wz_comfort_points', 'deflection'):
            assert row[k] == pytest.approx(1.0, **ONE), (row.get('name'), k)
        assert row['force'] == 0.0
        # a tie with the passive vehicle meets the deflection target of 1, not the Wz ones
        assert row['failing'] == ['wz_positions', 'wz_comfort_points'] and not row['passed']
    assert [run['seed'] for run in r['conditions'][0]['runs']] == list(DESIGN_SEEDS)
    assert worst_margin(r) == pytest.approx(1.0 - ENVELOPE_TARGETS['wz_positions'], **ONE)
    assert r['worst']['where']['wz_positions'].rsplit(' seed ', 1)[0] in \
        {c.name for c in SUBSET}


def test_a_failed_run_is_a_row_that_says_why():
    ok, bad = evaluate_envelope({'zero': zero_controller(), 'unstable': _unstable()},
                                (1,), conditions=SUBSET[:2], noise=None, **SHORT)
    assert ok['conditions'][0]['wz_positions'] == pytest.approx(1.0, **ONE)
    for row in bad['conditions'] + [bad['worst']]:
        assert not row['passed'] and row['failing'] == ['run']
        assert row['worst_margin'] == FAILED_MARGIN
        assert all(row[k] is None for k in CRITERIA)
        assert row['failed_runs'] and all('closed loop is unstable' in f['reason']
                                          for f in row['failed_runs'])
    assert len(bad['worst']['failed_runs']) == 2
    assert worst_margin(bad) == FAILED_MARGIN > worst_margin(ok)


def test_one_failed_seed_fails_its_condition_and_keeps_the_other_figures(monkeypatch):
    def flaky(controller, spec, **kw):
        if spec.seed == 2:
            raise np.linalg.LinAlgError('singular matrix')
        return evaluate(controller, spec, **kw)

    monkeypatch.setattr(envelope, 'evaluate', flaky)
    r, = evaluate_envelope(zero_controller(), (1, 2), conditions=SUBSET[:1], **SHORT)
    row = r['conditions'][0]
    assert row['failing'][0] == 'run' and not row['passed']
    assert row['failed_runs'] == [dict(where='case 2 seed 2',
                                       reason='LinAlgError: singular matrix')]
    assert row['wz_positions'] == pytest.approx(1.0, **ONE)      # seed 1's figures
    assert row['worst_margin'] == FAILED_MARGIN


def test_identical_specs_run_once():
    r, = evaluate_envelope(zero_controller(), (1,), conditions=(
        condition_by_name('case 4'), condition_by_name('erri-high 200')), **SHORT)
    assert r['distinct_runs'] == 1 and r['runs'] == 2
    a, b = r['conditions']
    assert a['wz_positions'] == b['wz_positions']


def test_the_spread_over_seeds_counts_the_runs_meeting_each_target(monkeypatch, capsys):
    # crafted figures per seed: 1 meets every target, 2 misses the deflection only, 3 fails
    # (a failed run meets nothing), 4 misses the comfort points and ties the deflection
    good = dict(failed=False, wz_positions=0.70, wz_comfort_points=0.80, deflection=0.95,
                force=0.3, limit_cycle=0.0, max_force_n=1e4, limits_applied=False)
    figures = {1: good, 2: dict(good, deflection=1.2), 3: dict(failed=True, reason='boom'),
               4: dict(good, wz_comfort_points=0.9, deflection=1.0, limit_cycle=0.5)}
    monkeypatch.setattr(envelope, 'run_figures', lambda ctrl, spec, cache=None:
                        dict(figures[spec.seed]))
    r, = evaluate_envelope(zero_controller(), (1, 2, 3, 4), conditions=SUBSET[:2], **SHORT)
    for row in r['conditions']:
        assert (row['runs_passed'], row['runs_total']) == (1, 4)
        assert row['met_share'] == dict(wz_positions=0.75, wz_comfort_points=0.5,
                                        deflection=0.5, force=0.75, limit_cycle=0.5)
    assert (r['worst']['runs_passed'], r['worst']['runs_total']) == (2, 8)
    from rail_core.cli.envelope import print_table
    print_table([r], (1, 2, 3, 4), None, 300.0)
    out = capsys.readouterr().out
    assert '| 1/4 ' in out and '| 2/8 ' in out
    assert ('- zero: Wz positions 75 %, Wz comfort points 50 %, deflection 50 %, force 75 %, '
            'limit cycle 50 %; every target 2/8 runs') in out
    assert '| limit cycle ' in out


def test_seed_lists_take_ranges():
    from rail_core.cli import CliError
    from rail_core.cli.envelope import MAX_SEEDS, parse_seeds
    assert parse_seeds('21-23,30') == ([21, 22, 23, 30], None)
    assert parse_seeds('11-13') == ([11, 12, 13], 'report')
    assert parse_seeds('7') == ([7], None)
    for bad in ('5-3', '1-x', '-3', '1,,2', f'0-{MAX_SEEDS}'):
        with pytest.raises(CliError):
            parse_seeds(bad)
    with pytest.raises(CliError, match='a seed repeats'):
        parse_seeds('3-5,4')


@pytest.mark.slow
def test_dask_gives_the_serial_numbers():
    controllers = {'best': load_controller(BEST), 'unstable': _unstable()}
    serial = evaluate_envelope(controllers, (1, 2), conditions=SUBSET, **SHORT)
    with Executor(workers=2) as ex:
        stream = io.StringIO()
        parallel = evaluate_envelope(controllers, (1, 2), conditions=SUBSET, executor=ex,
                                     progress=Progress(0, 'env', 'lines', stream=stream),
                                     **SHORT)
    assert len(stream.getvalue().splitlines()) == 12
    for s, p in zip(serial, parallel):
        for cs, cp in zip(s['conditions'] + [s['worst']], p['conditions'] + [p['worst']]):
            assert (cs['passed'], cs['failing'], cs['failed_runs']) == \
                (cp['passed'], cp['failing'], cp['failed_runs'])
            for k in CRITERIA:
                if cs[k] is None:
                    assert cp[k] is None
                else:
                    assert cp[k] == pytest.approx(cs[k], rel=RTOL, abs=0), k
    assert serial[1]['worst']['failing'] == ['run']


def test_the_front_of_controllers_keeps_the_non_dominated_and_leaves_out_the_cycling(tmp_path):
    """Each controller is one point (worst comfort over its target, worst deflection); a
    controller that cycled after the kicks or failed a run is listed, not on the front."""
    from rail_core.cli.envelope import write_front

    def result(label, wz_pos, wz_cp, defl, cycle=0.0, failed=()):
        return dict(label=label, controller_file=f'{label}.json',
                    worst=dict(wz_positions=wz_pos, wz_comfort_points=wz_cp, deflection=defl,
                               limit_cycle=cycle, failed_runs=list(failed)))
    res = [result('a', 0.90, 0.95, 1.10),      # comfort 1.2, deflection 1.10
           result('b', 0.75, 0.85, 1.30),      # 1.0, 1.30
           result('c', 0.96, 0.95, 1.20),      # 1.28, 1.20: dominated by a
           result('d', 0.60, 0.70, 1.00, cycle=1.0),
           result('e', 0.60, 0.70, 1.00, failed=[dict(where='x', reason='unstable')])]
    d = write_front(tmp_path / 'f.pareto.json', res, [1, 2], 300.0, 'family')
    assert d['label'] == 'family'
    assert d['front']['envelope'] == [[pytest.approx(0.90 / 0.75), 1.10], [1.0, 1.30]]
    assert [m['left_out'] for m in d['members']] == [
        None, None, None, 'a limit cycle after the kicks', 'a run failed']
    assert json.loads((tmp_path / 'f.pareto.json').read_text()) == json.loads(json.dumps(d))


@pytest.mark.slow
def test_cli_envelope_json_and_table(tmp_path, capsys):
    from rail_core.cli import main
    zero = save_controller(zero_controller(), tmp_path / 'zero.json')
    assert main(['evaluate', '--envelope', '--controller', BEST, '--controller', str(zero),
                 '--length', '300', '--seeds', '1', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['conditions'] == [c.name for c in ENVELOPE] and out['seeds'] == [1]
    best, z = out['controllers']
    assert (best['label'], z['label']) == ('best-parallel', 'zero')
    assert [c['name'] for c in best['conditions']] == out['conditions']
    for row in z['conditions']:
        assert row['wz_positions'] == pytest.approx(1.0, **ONE)
    # the row of a condition is the evaluate() run of that condition's spec
    row = best['conditions'][out['conditions'].index('fra-4 160')]
    spec = condition_by_name('fra-4 160').spec(seed=1, scenario='parallel', **SHORT)
    crit = evaluate(load_controller(BEST), spec)['criteria']
    assert row['wz_positions'] == pytest.approx(crit['max_wz_ratio_positions'], rel=RTOL)
    assert row['deflection'] == pytest.approx(crit['max_deflection_ratio'], rel=RTOL)
    assert row['force'] == pytest.approx(crit['force_utilisation'], rel=RTOL)

    front = tmp_path / 'pair.pareto.json'
    assert main(['evaluate', '--envelope', '--controller', f'{BEST},{zero}',
                 '--length', '300', '--seeds', '1', '--front', str(front)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    # the front: each controller one point, the passive one at (1 / 0.75, 1)
    f = json.loads(front.read_text())
    assert f['label'] == 'pair' and f['seeds'] == [1] and f['controller'] == [BEST, str(zero)]
    assert f['members'][1]['comfort'] == pytest.approx(1 / 0.75, **ONE)
    assert f['members'][1]['deflection'] == pytest.approx(1.0, **ONE)
    assert f['members'][0]['comfort'] < 1 / 0.75
    assert main(['pareto', str(front), 'ros2_ws/controllers/best-parallel.pareto.json',
                 '--json']) == 0
    listed = json.loads(capsys.readouterr().out)['fronts']
    assert listed[0]['label'] == 'pair' and listed[0]['envelope'] == f['front']['envelope']
    assert listed[0]['seeds'] == [1] and listed[1]['seeds'] is None     # a search's: design
    assert sum(line.startswith('| WORST OF ALL') for line in lines) == 2
    assert sum(line.startswith('| fra-4 160 ') for line in lines) == 2
    assert lines[-1].startswith('envelope: best-parallel ') and '; zero FAIL' in lines[-1]


def test_cli_fidelity_of_a_single_run(capsys):
    from rail_core.cli import main
    assert main(['evaluate', '--controller', BEST, '--fidelity', 'high', '--length', '300',
                 '--json']) == 0
    r = json.loads(capsys.readouterr().out)
    assert r['spec']['fidelity'] == 'high'
    assert r['plant_states'] == build_vehicle_model(fidelity='high', form='eq43').n_states + 4


@pytest.mark.parametrize('argv, message', [
    (['--envelope', '--seeds', '1,x'], "--seeds takes 'report', 'design' or track seeds"),
    (['--envelope', '--seeds', '-3'], "--seeds takes 'report', 'design' or track seeds"),
    (['--envelope', '--seeds', '2,2'], '--seeds: a seed repeats'),
    (['--envelope', '--seeds', '40-21'], "--seeds takes 'report', 'design' or track seeds"),
    (['--envelope', '--seeds', '0-5000'], '--seeds: 5001 seeds, at most 1000'),
    (['--envelope', '--speed', '120'], 'drop --speed'),
    (['--envelope', '--case', '2'], 'drop --case'),
    (['--envelope', '--fidelity', 'high', '--seed', '4'], 'drop --fidelity, --seed'),
    (['--seeds', '1,2'], '--seeds goes with --envelope'),
    (['--front', 'f.pareto.json'], '--front and --front-label go with --envelope'),
    (['--envelope', '--front', 'f.json'], '--front must end in .pareto.json'),
    (['--envelope', '--front-label', 'x'], '--front-label names the front of --front'),
    (['--envelope', '--front', '/proc/nope/f.pareto.json'], '--front'),
])
def test_cli_refuses_bad_envelope_input(argv, message, capsys):
    from rail_core.cli import main
    assert main(['evaluate', '--controller', BEST] + argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('rail: error: ') and message in err[0]
