"""Robust tuning over the envelope: the schedule's points, CMA-ES per point, the objective,
the Pareto front of what the search saw, both families; short runs (300 m) keep it fast."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rail_core.control.envelope import (ENVELOPE, ENVELOPE_TARGETS, FAILED_MARGIN,
                                        condition_by_name)
from rail_core.control.evaluation import KICK_GAINS
from rail_core.control.envelope_tuning import (PointResult, comfort_score, conditions_at,
                                               condition_speed, objective, pareto_front,
                                               schedule_speeds, tune_envelope)

SHORT = dict(length_m=300.0)
REPO = Path(__file__).resolve().parents[1]


def test_every_envelope_condition_lies_on_one_schedule_point():
    speeds = schedule_speeds()
    assert speeds == [80.0, 87.0, 120.0, 160.0, 200.0, 250.0]   # cases 2-3 run at 87 km/h
    on = [c.name for v in speeds for c in conditions_at(v)]
    assert sorted(on) == sorted(c.name for c in ENVELOPE) and len(on) == len(set(on))
    assert {c.name for c in conditions_at(200.0)} == {
        'case 1', 'case 4', 'case 5', 'erri-high 200', 'full-payload 200', 'high-fidelity 200'}
    assert all(condition_speed(c) == 87.0 for c in conditions_at(87.0))


def test_the_objective_is_the_worst_margin_plus_a_bounded_share_of_the_others():
    worst = dict(margins=dict(wz_positions=-0.05, wz_comfort_points=0.02, deflection=0.1,
                              force=-0.7, limit_cycle=0.0), worst_margin=0.1)
    # 0.1 + 0.1 * (-0.02 - 0.02 ... counted down to -0.02 each) = 0.1 + 0.1 * 0.08
    assert objective(worst) == pytest.approx(0.1 + 0.1 * (-0.02 + 0.02 + 0.1 - 0.02), abs=1e-15)
    # a limit cycle after the kicks is no trade: any share of a rest at a limit ranks a
    # candidate below every one that comes to rest, however poor its comfort or deflection
    from rail_core.control.envelope_tuning import CYCLE_PENALTY
    cycling = dict(margins=dict(worst['margins'], limit_cycle=0.98), worst_margin=0.98)
    barely = dict(margins=dict(worst['margins'], limit_cycle=0.003), worst_margin=0.1)
    poor = dict(margins=dict(worst['margins'], deflection=2.0), worst_margin=2.0)
    assert objective(cycling) > objective(barely) > CYCLE_PENALTY > objective(poor) > \
        objective(worst)
    assert objective(barely) < FAILED_MARGIN
    # failed runs rank below every evaluable candidate, fewer failures first
    one = dict(worst, worst_margin=FAILED_MARGIN, failed_runs=[dict(reason='x')])
    two = dict(one, failed_runs=[dict(reason='x')] * 2)
    assert objective(worst) < FAILED_MARGIN < objective(one) < objective(two)
    assert objective(dict(one, margins={k: None for k in worst['margins']})) > objective(one)
    assert comfort_score(dict(wz_positions=0.75, wz_comfort_points=0.85 * 1.2)) == \
        pytest.approx(1.2, rel=1e-15)


def _point(v, hist):
    return PointResult(v, [], np.zeros(1), None, min(h[0] for h in hist if h), {}, len(hist),
                       0.0, hist)


def test_the_pareto_front_keeps_the_non_dominated_and_combines_points_by_their_worst():
    a = _point(80.0, [(0, 1.0, 1.5), (0, 0.9, 1.6), (0, 1.1, 1.55), None, (0, 1.2, 1.2)])
    b = _point(200.0, [(0, 0.8, 1.0), (0, 0.85, 0.95), (0, 0.7, 1.3)])
    front = pareto_front([a, b])
    assert front['points']['80'] == [(1.2, 1.2), (1.0, 1.5), (0.9, 1.6)]
    assert front['points']['200'] == [(0.85, 0.95), (0.8, 1.0), (0.7, 1.3)]
    # per deflection bound the most comfortable candidate of each point within it, the
    # worst of the points: bound 0.95 has none at 80 km/h; 1.2: (1.2, 1.2) and (0.8, 1.0)
    # -> (1.2, 1.2); 1.3 -> (1.2, 1.3), dominated; 1.5 -> (1.0, 1.5); 1.6 -> (0.9, 1.6)
    env = front['envelope']
    assert env == [(1.2, 1.2), (1.0, 1.5), (0.9, 1.6)]
    for c, d in env:                              # non-dominated
        assert not any(c2 <= c and d2 <= d and (c2, d2) != (c, d) for c2, d2 in env)


def test_a_schedule_is_tuned_point_by_point_and_the_search_only_improves_on_its_start():
    conds = [condition_by_name('erri-high 120'), condition_by_name('erri-high 200')]
    lines = []
    # the kicks at the acceptance check's gains (a tuner's default asks for more margin,
    # which the default start lacks on this short track: it would be no point of the front)
    r = tune_envelope(conditions=conds, seeds=(1,), evaluations=3, note=lines.append,
                      kick_gains=KICK_GAINS, **SHORT)
    c = r.controller
    assert c.scheduled and c.schedule_speeds_kmh == (120.0, 200.0)
    for p in r.points:
        assert p.evaluations == 3 and len(p.history) == 3
        assert p.objective == min(h[0] for h in p.history if h is not None)
        assert p.objective <= p.history[0][0]          # the start is a candidate
        assert p.conditions == [f'erri-high {p.speed_kmh:g}']
    tuned = c.provenance['tuned']
    assert [q['speed_kmh'] for q in tuned['points']] == [120.0, 200.0]
    assert tuned['kick_gains'] == list(KICK_GAINS)
    assert any(line.startswith('120 km/h: candidate 1:') for line in lines)
    # the schedule's designs are the points' best, and its top-level design the fastest
    for got, m in zip(c.matrices_at(120.0), ('Ac', 'Bc', 'Cc', 'Dc')):
        assert np.array_equal(got, getattr(r.points[0].controller, m))
    assert np.array_equal(c.Ac, r.points[1].controller.Ac)


def test_the_h2_family_is_one_design_for_every_speed():
    conds = [condition_by_name('erri-high 120'), condition_by_name('erri-high 200')]
    r = tune_envelope(family='h2', conditions=conds, seeds=(1,), evaluations=1, **SHORT)
    assert not r.controller.scheduled and r.controller.provenance['method'] == 'h2'
    assert r.points[0].speed_kmh is None and r.points[0].conditions == \
        ['erri-high 120', 'erri-high 200']
    assert r.controller.provenance['tuned']['worst']['force'] > 0
    with pytest.raises(ValueError, match='one design'):
        tune_envelope(family='h2', speeds=[120.0, 200.0], conditions=conds, evaluations=1)
    with pytest.raises(ValueError, match='family'):
        tune_envelope(family='pid', conditions=conds)
    with pytest.raises(ValueError, match='no condition'):
        tune_envelope(speeds=[120.0, 130.0], conditions=conds, evaluations=1)


def test_the_targets_are_the_envelopes():
    assert ENVELOPE_TARGETS == dict(wz_positions=0.75, wz_comfort_points=0.85, deflection=1.0,
                                    force=1.0, limit_cycle=0.0)


BEST = str(__import__('pathlib').Path(__file__).resolve().parents[1] / 'ros2_ws' /
           'controllers' / 'best-parallel.json')


def test_cli_tune_envelope_writes_the_schedule_its_front_and_the_picture(tmp_path, capsys):
    import json
    from rail_core.cli import main
    from rail_core.control.controller_file import load_controller
    out, png = tmp_path / 'sky.json', tmp_path / 'front.png'
    assert main(['tune', '--envelope', '--speeds', '120,200', '--evaluations', '2',
                 '--length', '300', '--start', BEST, '--out', str(out), '--pareto', str(png),
                 '--json']) == 0
    r = json.loads(capsys.readouterr().out)
    c = load_controller(out)
    assert c.schedule_speeds_kmh == (120.0, 200.0) and r['seeds'] == [1, 2]
    from rail_core.control.tuning import TUNE_KICK_GAINS
    assert c.provenance['tuned']['kick_gains'] == list(TUNE_KICK_GAINS)  # more than the check's
    assert [p['speed_kmh'] for p in r['points']] == [120.0, 200.0]
    front = json.loads((tmp_path / 'sky.pareto.json').read_text())
    assert front['front'] == json.loads(json.dumps(r['front']))
    assert png.stat().st_size > 10000 and png.read_bytes()[:4] == b'\x89PNG'
    # another run's front drawn beside: the h2 family, one design
    out2 = tmp_path / 'h2.json'
    assert main(['tune', '--envelope', '--method', 'h2', '--evaluations', '1',
                 '--conditions', 'erri-high 120,erri-high 200',
                 '--length', '300', '--seeds', '1', '--out', str(out2), '--pareto',
                 str(tmp_path / 'both.png'), '--compare', str(tmp_path / 'sky.pareto.json')]
                ) == 0
    text = capsys.readouterr().out
    assert '| all ' in text and 'rail evaluate --envelope --controller' in text
    assert not load_controller(out2).scheduled


@pytest.mark.parametrize('argv, message', [
    (['--envelope', '--seeds', '11'], '11 are report seeds'),
    (['--envelope', '--seeds', 'report'], 'are report seeds'),
    (['--envelope', '--speeds', '120,130'], "--speeds: a schedule takes two or more"),
    (['--envelope', '--speeds', '120'], "--speeds: a schedule takes two or more"),
    (['--envelope', '--speeds', 'fast,slow'], '--speeds takes km/h'),
    (['--envelope', '--method', 'h2', '--speeds', '120,200'], 'one design for every speed'),
    (['--envelope', '--evaluations', '0'], '--evaluations'),
    (['--envelope', '--length', '0'], '--length'),
    (['--envelope', '--pareto', 'x.svg'], '--pareto must end in .png'),
    (['--envelope', '--compare', 'nothere.json', '--pareto', 'x.png'], 'nothere.json'),
    (['--pareto', 'x.png'], '--pareto goes with --envelope'),
    (['--envelope', '--conditions', 'erri-high 90'], "no condition 'erri-high 90'"),
    (['--conditions', 'case 1'], '--conditions goes with --envelope'),
    (['--method', 'h2'], '--method h2 is tuned with --envelope only'),
])
def test_cli_tune_envelope_refuses_bad_input_before_any_work(argv, message, capsys, tmp_path):
    from rail_core.cli import main
    assert main(['tune', '--out', str(tmp_path / 'o.json')] + argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('rail: error: ') and message in err[0], err
    assert not (tmp_path / 'o.json').exists()


def test_rail_pareto_lists_the_point_nearest_the_targets_and_draws_the_fronts(tmp_path, capsys):
    """``rail pareto``: per front the point whose larger coordinate is smallest, whether it
    meets every target (both <= 1), the drawing; two files of one label stay two fronts."""
    from rail_core.cli import main
    fronts = {'a': [[1.2, 0.9], [1.05, 1.07], [0.9, 1.3]], 'b': [[0.99, 0.97], [0.9, 1.2]]}
    paths = []
    for name, env in fronts.items():
        paths.append(tmp_path / f'{name}.pareto.json')
        paths[-1].write_text(json.dumps(dict(label='same', controller=f'{name}.json',
                                             front=dict(points={'all': env}, envelope=env))))
    png = tmp_path / 'f.png'
    assert main(['pareto', *map(str, paths), '--out', str(png), '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    a, b = out['fronts']
    assert (a['label'], b['label']) == ('same', 'same #2')
    assert a['nearest'] == [1.05, 1.07] and not a['meets_targets']
    assert b['nearest'] == [0.99, 0.97] and b['meets_targets']
    assert png.stat().st_size > 10_000
    # the shipped fronts, as the README draws them
    shipped = sorted(str(p) for p in REPO.glob('ros2_ws/controllers/*.pareto.json'))
    assert len(shipped) >= 3
    assert main(['pareto', *shipped]) == 0
    text = capsys.readouterr().out
    assert 'nearest' in text and text.count('| no ') + text.count('| yes ') == len(shipped)
