"""Controller file: round trip, validation, corrupt files, closed-loop stability check."""
import json

import numpy as np
import pytest

from rail_core.control.controller_file import (Controller, ControllerFileError, load_controller,
                                       save_controller, static_gain_controller, zero_controller)
from rail_core.model.vehicle import build_vehicle_model


def _dynamic_controller():
    rng = np.random.default_rng(3)
    Ac = np.diag([0.5, 0.9, -0.2])
    return Controller(Ac, rng.normal(size=(3, 8)), rng.normal(size=(4, 3)),
                      rng.normal(size=(4, 8)), 1000.0, provenance=dict(method='test'))


def test_roundtrip_preserves_everything(tmp_path):
    c = _dynamic_controller()
    path = save_controller(c, tmp_path / 'c.json')
    back = load_controller(path)
    for k in ('Ac', 'Bc', 'Cc', 'Dc'):
        assert np.array_equal(getattr(back, k), getattr(c, k))
    assert back.input_names == c.input_names and back.rate_hz == 1000.0
    assert back.provenance == {'method': 'test'}


def test_the_anti_windup_survives_its_file_and_a_file_without_it_reads_as_zero(tmp_path):
    c = _dynamic_controller()
    assert not c.has_anti_windup and c.Ec.shape == (3, 4) and not c.Ec.any()
    assert 'Ec' not in c.to_json()              # a design without it: the file as before
    Ec = np.arange(12.0).reshape(3, 4) / 10.0
    w = Controller(c.Ac, c.Bc, c.Cc, c.Dc, 1000.0, Ec=Ec)
    back = load_controller(save_controller(w, tmp_path / 'w.json'))
    assert back.has_anti_windup and np.array_equal(back.Ec, Ec)
    assert np.array_equal(back.as_statespace().meta['anti_windup'], Ec)


@pytest.mark.parametrize('mutate, message', [
    (lambda d: d.update(Ac=[[float('nan')] * 3] * 3), 'non-finite'),
    (lambda d: d.update(Ec=[[0.0] * 4] * 2), r'Ec has shape (2, 4), expected (3, 4)'),
    (lambda d: d.update(Ec=[[float('nan')] * 4] * 3), 'Ec contains non-finite'),
    (lambda d: d.update(Ec='none'), 'Ec is not a numeric matrix'),
    (lambda d: d.update(Bc=[[0.0] * 7] * 3), 'Bc has shape'),
    (lambda d: d.update(rate_hz=0), 'rate_hz'),
    (lambda d: d.update(version=99), 'version 99'),
    (lambda d: d.pop('Cc'), "missing field(s) ['Cc']"),
    (lambda d: d.update(format='other'), 'not a rail-controller file'),
    (lambda d: d['limits'].update(force_limit_n=-1), 'force_limit_n must be a positive'),
    (lambda d: d.update(Ac=[[1.5, 0, 0], [0, 0, 0], [0, 0, 0]]), 'unstable on its own'),
])
def test_invalid_files_are_rejected_with_a_reason(tmp_path, mutate, message):
    d = _dynamic_controller().to_json()
    mutate(d)
    path = tmp_path / 'bad.json'
    path.write_text(json.dumps(d).replace('NaN', 'NaN'))
    with pytest.raises(ControllerFileError, match=message.replace('(', r'\(').replace(
            ')', r'\)').replace('[', r'\[').replace(']', r'\]')):
        load_controller(path)


def test_truncated_and_missing_files(tmp_path):
    path = save_controller(_dynamic_controller(), tmp_path / 'c.json')
    text = path.read_text()
    path.write_text(text[: len(text) // 2])
    with pytest.raises(ControllerFileError, match='corrupt or truncated'):
        load_controller(path)
    with pytest.raises(ControllerFileError, match='no such controller file'):
        load_controller(tmp_path / 'nope.json')


def test_closed_loop_stability_check_on_design_model(tmp_path):
    model = build_vehicle_model()
    ok = save_controller(zero_controller(), tmp_path / 'zero.json')
    load_controller(ok, design_model=model)      # passive: stable
    # strong positive acceleration feedback (a negative damper) destabilises the car body
    Dc = np.zeros((4, 8))
    Dc[[0, 1, 2, 3], [2, 3, 6, 7]] = 5e7          # force = +k * deflection: negative stiffness
    bad = save_controller(static_gain_controller(Dc), tmp_path / 'bad.json')
    with pytest.raises(ControllerFileError, match='closed loop is unstable'):
        load_controller(bad, design_model=model)


def test_declared_units_must_be_the_channels_units(tmp_path):
    """A controller made for other units (mm for a deflection, g for an acceleration, kN
    for a force) is refused with the channel and both units; undeclared units are taken
    as the channels'."""
    for side, i, unit, channel in (('input', 2, 'mm', 'defl_front_right'),
                                   ('input', 0, 'g', 'acc_front_right'),
                                   ('output', 1, 'kN', 'act_front_left')):
        d = _dynamic_controller().to_json()
        d[f'{side}_units'][i] = unit
        path = tmp_path / f'{unit}.json'
        path.write_text(json.dumps(d))
        with pytest.raises(ControllerFileError,
                           match=f"{side} {channel} is declared in '{unit}'"):
            load_controller(path)
    d = _dynamic_controller().to_json()
    del d['input_units']
    path = tmp_path / 'undeclared.json'
    path.write_text(json.dumps(d))
    assert load_controller(path).input_units == ('m/s^2', 'm/s^2', 'm', 'm') * 2


def test_a_file_made_for_another_rate_is_refused_for_a_node_at_its_rate(tmp_path):
    path = save_controller(_dynamic_controller(), tmp_path / 'c.json')
    assert load_controller(path, rate_hz=1000.0).rate_hz == 1000.0
    with pytest.raises(ControllerFileError, match='made for 1000 Hz, but it would run at '
                                                  '500 Hz'):
        load_controller(path, rate_hz=500.0)


def test_a_controller_names_the_scenario_it_was_made_for():
    """``rail evaluate`` and the envelope run a controller in its own scenario unless told:
    a tuned one's ``tuned_for_scenario``, a model-based design's ``options.scenario``."""
    c = _dynamic_controller()
    assert c.scenario == 'parallel'
    for prov, want in ((dict(tuned_for_scenario='1'), '1'),
                       (dict(options=dict(scenario='1', speed_kmh=200.0)), '1'),
                       (dict(options=dict(speed_kmh=200.0)), 'parallel'),
                       (dict(tuned_for_scenario='parallel', options=dict(scenario='1')),
                        'parallel')):
        assert Controller(c.Ac, c.Bc, c.Cc, c.Dc, 1000.0, provenance=prov).scenario == want
    assert load_controller('ros2_ws/controllers/best-scenario1.json').scenario == '1'
    assert load_controller('ros2_ws/controllers/best-parallel.json').scenario == 'parallel'
