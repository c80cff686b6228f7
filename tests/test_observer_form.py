"""The observer form of a controller file: an observer-based controller held as its design
model and gains, its matrices computed on reading."""
import json

import numpy as np
import pytest
import scipy.linalg as sla

from rail_core.control.controller_file import (Controller, ControllerFileError, load_controller,
                                               save_controller, scheduled_controller)
from rail_core.control.observer_form import ObserverForm, ObserverFormError

N, M, P = 6, 4, 8
DT = 1e-3


def _form(seed=0, shift=0.0):
    """A random sparse stable model with measurement, filter and feedback gains."""
    rng = np.random.default_rng(seed)
    A = np.diag(-rng.uniform(1.0, 30.0, N)) + np.diag(rng.normal(size=N - 1), 1) * 5.0
    A[0, -1] = 3.0 + shift
    B = np.zeros((N, M))
    B[[1, 2, 3, 5], range(M)] = rng.normal(size=M)
    C = rng.normal(size=(P, N)) * (rng.uniform(size=(P, N)) < 0.5)
    return ObserverForm(A, B, C, 0.01 * rng.normal(size=(N, P)), 0.01 * rng.normal(size=(M, N)),
                        0.001 * np.eye(M), rng.uniform(0.5, 2.0, N + M), 1234.5)


def _controller(form, **prov):
    return Controller(*form.matrices(DT)[:4], 1.0 / DT, Ec=form.matrices(DT)[4],
                      provenance=dict(method='test', allow_unstable_controller=True, **prov),
                      observer_form=form)


def test_the_forms_matrices_run_the_observer_recursion_they_stand_for():
    """Stepped as a controller file (``u = Cc s + Dc y``, ``s+ = Ac s + Bc y + Ec (u_a - u)``)
    the matrices give the forces of the recursion itself, written out with the sampled model
    (filter update, command, prediction with the applied force), in physical coordinates,
    under a force limit that acts."""
    f = _form()
    Ac, Bc, Cc, Dc, Ec = f.matrices(DT)
    E = sla.expm(np.block([[f.A, f.B], [np.zeros((M, N + M))]]) * DT)
    Ad, Bd = E[:N, :N], E[:N, N:]
    T = f.state_scale
    rng = np.random.default_rng(1)
    s = np.zeros(N + M)
    xp, up = np.zeros(N), np.zeros(M)        # x^[k|k-1] and u[k-1], scaled
    limit = 40.0                             # N: cuts the commands of this noise
    cut = 0
    for _ in range(200):
        y = rng.normal(size=P)
        u_file = Cc @ s + Dc @ y
        xu = xp + f.Kf @ (y - f.C @ xp)
        u = up - f.Kx @ xu - f.Ku @ up
        u_a = np.clip(f.force_scale * u, -limit, limit) / f.force_scale
        cut += np.any(u_a != u)
        np.testing.assert_allclose(u_file, f.force_scale * u, rtol=1e-9,
                                   atol=1e-12 * f.force_scale)
        ua_file = np.clip(u_file, -limit, limit)
        s = Ac @ s + Bc @ y + Ec @ (ua_file - u_file)
        xp, up = Ad @ xu + Bd @ u_a, u_a
        np.testing.assert_allclose(s, T * np.concatenate([xp, up]), rtol=1e-9, atol=1e-12)
    assert cut > 20                          # the anti-windup was exercised


def test_a_file_holds_the_form_and_reads_back_the_same_matrices_bit_for_bit(tmp_path):
    f = _form()
    c = _controller(f)
    path = save_controller(c, tmp_path / 'c.json')
    d = json.loads(path.read_text())
    assert d['version'] == 2 and 'observer_form' in d and 'Ac' not in d
    assert len(d['observer_form']['A']['values']) == np.count_nonzero(f.A)
    back = load_controller(path)
    for k in ('Ac', 'Bc', 'Cc', 'Dc', 'Ec'):
        assert np.array_equal(getattr(back, k), getattr(c, k)), k
    assert back.observer_form is not None
    assert save_controller(back, tmp_path / 'again.json').read_text() == path.read_text()


def test_a_controller_changed_after_its_design_is_written_as_its_matrices(tmp_path):
    """The form is written only while the matrices are still its own: here the anti-windup
    was taken out, so the file holds the matrices (and is version 1, as before)."""
    import dataclasses
    c = dataclasses.replace(_controller(_form()), Ec=None)
    d = json.loads(save_controller(c, tmp_path / 'c.json').read_text())
    assert d['version'] == 1 and 'observer_form' not in d and 'Ac' in d and 'Ec' not in d
    back = load_controller(tmp_path / 'c.json')
    assert np.array_equal(back.Ac, c.Ac) and not back.has_anti_windup


def test_a_schedule_of_forms_holds_each_design_once(tmp_path):
    """The top-level design (the one used while no speed is known) is the schedule's design
    at its default speed: the file names that point (``design_at_kmh``) instead of holding
    it twice; the points keep their forms."""
    designs = {80.0: _controller(_form(0)), 200.0: _controller(_form(0, shift=1.0))}
    s = scheduled_controller(designs, default_kmh=80.0)
    path = save_controller(s, tmp_path / 's.json')
    d = json.loads(path.read_text())
    assert d['design_at_kmh'] == 80.0 and 'observer_form' not in d and 'Ac' not in d
    assert all('observer_form' in p and 'Ac' not in p for p in d['schedule'])
    back = load_controller(path)
    for k in ('Ac', 'Bc', 'Cc', 'Dc', 'Ec'):
        assert np.array_equal(getattr(back, k), getattr(designs[80.0], k)), k
        for p, v in zip(back.schedule, (80.0, 200.0)):
            assert np.array_equal(getattr(p, k), getattr(designs[v], k)), (k, v)
    w = 0.25
    np.testing.assert_array_equal(
        back.matrices_at(110.0)[0], (1 - w) * designs[80.0].Ac + w * designs[200.0].Ac)
    assert save_controller(back, tmp_path / 'again.json').read_text() == path.read_text()


def _bad(d):
    d['observer_form']['Kf'] = d['observer_form']['Kf'][:-1]


@pytest.mark.parametrize('mutate, message', [
    (lambda d: d['observer_form'].pop('Kx'), r"observer_form lacks \['Kx'\]"),
    (_bad, r'observer_form.Kf has shape \(5, 8\), expected \(6, 8\)'),
    (lambda d: d['observer_form']['A']['values'].__setitem__(0, float('nan')),
     'observer_form.A contains non-finite'),
    (lambda d: d['observer_form']['A']['rows'].__setitem__(0, 6),
     r'observer_form.A.rows must be integers in 0 .. 5'),
    (lambda d: d['observer_form']['A']['cols'].__setitem__(0, 1.5),
     r'observer_form.A.cols must be integers'),
    (lambda d: d['observer_form']['B']['values'].pop(),
     'rows, cols and values must be lists of one length'),
    (lambda d: d['observer_form']['C'].update(shape=[8]), 'two positive integers'),
    (lambda d: d['observer_form'].update(A=[[0.0]]), 'must be a sparse matrix'),
    (lambda d: d['observer_form'].update(state_scale=[1.0] * 3), '10 positive numbers'),
    (lambda d: d['observer_form'].update(force_scale=0), 'force_scale must be a positive'),
    (lambda d: d['observer_form'].update(Ku='x'), 'observer_form.Ku is not numeric'),
    (lambda d: d.update(observer_form=[]), 'observer_form must be an object'),
    (lambda d: d.update(Ac=[[0.0]]), r'gives both \(observer_form and \[.Ac.\]\)'),
    (lambda d: d.update(rate_hz='fast'), 'rate_hz must be in'),
    (lambda d: d.update(version=3), 'versions 1, 2'),
])
def test_a_bad_observer_form_is_refused_with_its_fault(tmp_path, mutate, message):
    d = _controller(_form()).to_json()
    mutate(d)
    path = tmp_path / 'bad.json'
    path.write_text(json.dumps(d))
    with pytest.raises(ControllerFileError, match=message):
        load_controller(path)


@pytest.mark.parametrize('mutate, message', [
    (lambda d: d.update(design_at_kmh=120.0), 'design_at_kmh 120.0 names no point'),
    (lambda d: d.update(design_at_kmh=True), 'design_at_kmh True names no point'),
    (lambda d: d.update(Ac=[[0.0]]), r'given twice \(design_at_kmh and \[.Ac.\]\)'),
    (lambda d: d['schedule'][1]['observer_form'].pop('Ku'),
     r'schedule point 1: observer_form lacks \[.Ku.\]'),
])
def test_a_bad_schedule_of_forms_is_refused_with_its_fault(tmp_path, mutate, message):
    s = scheduled_controller({80.0: _controller(_form(0)), 200.0: _controller(_form(1))})
    d = s.to_json()
    mutate(d)
    path = tmp_path / 'bad.json'
    path.write_text(json.dumps(d))
    with pytest.raises(ControllerFileError, match=message):
        load_controller(path)


def test_the_form_is_checked_on_construction():
    f = _form()
    with pytest.raises(ObserverFormError, match=r'Kx has shape \(4, 5\)'):
        ObserverForm(f.A, f.B, f.C, f.Kf, f.Kx[:, :5], f.Ku, f.state_scale, 1.0)
    with pytest.raises(ObserverFormError, match='state_scale must be 10 positive'):
        ObserverForm(f.A, f.B, f.C, f.Kf, f.Kx, f.Ku, -f.state_scale, 1.0)
