"""A speed schedule designed from a recipe (rail_core.control.schedule_design and
``rail design --weights RECIPE``): the points' options, the designs on a local Dask cluster
equal to the serial ones, the file as the hand-made schedule of the same designs.

The designs here are skyhooks (a fraction of a second each); the target-LQG points of the
README take minutes each and run through the same code.  Bad recipes: tests/test_bad_input.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from rail_core.cli import main as rail_main
from rail_core.control.controller_file import load_controller, scheduled_controller
from rail_core.control.registry import get_method
from rail_core.control.schedule_design import (design_schedule, is_schedule_recipe,
                                               schedule_recipe)
from rail_core.control.sweep import Executor

#: two skyhook points of one structure (as tests/test_speed_schedule.py's designs)
RECIPE = {'follow': 1.0, 'default_kmh': 200,
          'schedule': {'200': {'hp_hz': 0.5, 'c_sky': [4e5, 4e5, 2e5, 2e5]},
                       '80': {'hp_hz': 0.2}}}


def test_a_point_has_the_shared_options_under_its_own_and_is_designed_at_its_speed():
    r = schedule_recipe('skyhook', RECIPE)
    assert is_schedule_recipe(RECIPE) and not is_schedule_recipe({'follow': 1.0})
    assert r.speeds_kmh == (80.0, 200.0) and r.default_kmh == 200.0
    assert r.points[0][1] == {'follow': 1.0, 'hp_hz': 0.2}
    assert r.points[1][1] == {'follow': 1.0, 'hp_hz': 0.5, 'c_sky': [4e5, 4e5, 2e5, 2e5]}
    # a method that designs at a speed designs each point at its own (no design run here)
    lqg = schedule_recipe('target-lqg', {'scenario': '1', 'schedule': {
        '120': {'state_noise': 1e-3}, '80.0': {}, '250': {'speed_kmh': 250}}})
    assert [o['speed_kmh'] for _, o in lqg.points] == [80.0, 120.0, 250.0]
    assert lqg.points[1][1] == {'scenario': '1', 'state_noise': 1e-3, 'speed_kmh': 120.0}
    assert lqg.default_kmh is None
    with pytest.raises(ValueError, match="'80.0': 80 km/h is given twice"):
        schedule_recipe('skyhook', {'schedule': {'80': {}, '80.0': {}}})


def test_the_schedule_is_the_hand_made_one_and_the_cluster_gives_the_serial_designs():
    """The designs are deterministic: the file made from the recipe has, bit for bit, the
    matrices of the schedule made by hand from the same two designs, serially and on a
    local cluster of two workers."""
    r = schedule_recipe('skyhook', RECIPE)
    sky = get_method('skyhook')
    by_hand = scheduled_controller({v: sky.design(o, 1000.0) for v, o in r.points}, 200.0)
    serial = design_schedule(r)
    with Executor(workers=2) as ex:
        parallel = design_schedule(r, executor=ex)
    for c in (serial, parallel):
        assert c.schedule_speeds_kmh == (80.0, 200.0)
        for v in (80.0, 140.0, 200.0):
            for got, want in zip(c.matrices_at(v), by_hand.matrices_at(v)):
                assert np.array_equal(got, want), v
        assert c.provenance['schedule_recipe'] == RECIPE
        assert c.provenance['method'] == 'skyhook'
        assert c.provenance['schedule_default_kmh'] == 200.0


def test_rail_design_writes_the_schedule_of_a_recipe(tmp_path, capsys):
    (tmp_path / 'r.json').write_text(json.dumps(RECIPE))
    out = tmp_path / 's.json'
    assert rail_main(['design', '--method', 'skyhook', '--weights', str(tmp_path / 'r.json'),
                      '--out', str(out)]) == 0
    text = capsys.readouterr()
    assert 'skyhook schedule of 2 designs at 80, 200 km/h (default 200)' in text.out
    assert 'designing 2 points' in text.err and '2/2' in text.err
    c = load_controller(out)
    assert c.scheduled and c.schedule_speeds_kmh == (80.0, 200.0)
    assert c.provenance['schedule_recipe'] == RECIPE
    assert rail_main(['design', '--method', 'skyhook', '--weights', str(tmp_path / 'r.json'),
                      '--out', str(out), '--json']) == 0
    info = json.loads(capsys.readouterr().out)
    assert info['schedule_speeds_kmh'] == [80.0, 200.0] and info['states'] == c.n_states
