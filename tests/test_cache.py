"""The on-disk cache of passive references, track inputs and discretised plants.

Every test uses its own directory (``RAIL_CACHE_DIR`` or an explicit path), never the
user's.  A hit must give the numbers of the run that wrote the entry, bit for bit (the
cache stores the float64 values themselves), and the numbers of a run without the cache to
rounding (:data:`RTOL`: the same computation at another point of a process's history can
differ by ~100 eps, the summation order of a BLAS product following the memory alignment
of its operands); any changed input must miss; a damaged entry must be noticed, warned
about and recomputed; ``--no-cache`` must neither read nor write.
"""
import dataclasses
import json
import multiprocessing
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from rail_core.control.controller_file import load_controller, save_controller
from rail_core.control.evaluation import EvalSpec, _vehicle, evaluate
from rail_core.control.skyhook import design_skyhook
from rail_core.control.tuning import default_skyhook_start
from rail_core.report import to_jsonable
from rail_core.sim.cache import (CACHE_ENV, CacheWarning, DiskCache, cache_dir, content_key,
                                 cached_discretize, cached_vehicle_model)
from rail_core.sim.simulation import discretize

ROOT = Path(__file__).resolve().parents[1]
SPEC = EvalSpec(speed_kmh=120.0, length_m=300.0)
RTOL = 4096 * np.finfo(float).eps


@pytest.fixture(scope='module')
def controller():
    return design_skyhook(default_skyhook_start('parallel'), rate_hz=1000.0)


@pytest.fixture(scope='module')
def uncached(controller):
    return _canon(evaluate(controller, SPEC))


def _canon(result) -> str:
    return json.dumps(to_jsonable(result), sort_keys=True)


def _flat(obj, path=''):
    if isinstance(obj, dict):
        return {p: v for k, x in obj.items() for p, v in _flat(x, f'{path}/{k}').items()}
    if isinstance(obj, list):
        return {p: v for i, x in enumerate(obj) for p, v in _flat(x, f'{path}/{i}').items()}
    return {path: obj}


def assert_close(a, b):
    """The same results to rounding (strings, flags and counts exactly)."""
    fa, fb = _flat(json.loads(a) if isinstance(a, str) else to_jsonable(a)), \
        _flat(json.loads(b) if isinstance(b, str) else to_jsonable(b))
    assert fa.keys() == fb.keys()
    for k, x in fa.items():
        if isinstance(x, float) and isinstance(fb[k], float):
            assert x == pytest.approx(fb[k], rel=RTOL, abs=0.0), k
        else:
            assert x == fb[k], k


def _entries(root: Path, kind: str | None = None) -> list[Path]:
    base = root / kind if kind else root
    return sorted(base.rglob('*.npz')) if base.exists() else []


def test_the_directory_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv(CACHE_ENV, raising=False)
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path / 'xdg'))
    assert cache_dir() == tmp_path / 'xdg' / 'rail'
    monkeypatch.delenv('XDG_CACHE_HOME')
    monkeypatch.setenv('HOME', str(tmp_path / 'home'))
    assert cache_dir() == tmp_path / 'home' / '.cache' / 'rail'
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / 'own'))
    assert cache_dir() == tmp_path / 'own'


def test_a_hit_gives_the_same_numbers_and_writes_nothing(controller, uncached, tmp_path):
    cold = _canon(evaluate(controller, SPEC, cache=tmp_path))
    assert_close(cold, uncached)
    kinds = {p.relative_to(tmp_path).parts[0] for p in _entries(tmp_path)}
    assert kinds == {'passive_reference', 'track_inputs', 'discrete_plant', 'vehicle_model'}
    before = {p: p.stat().st_mtime_ns for p in _entries(tmp_path)}
    with warnings.catch_warnings():
        warnings.simplefilter('error', CacheWarning)
        assert _canon(evaluate(controller, SPEC, cache=tmp_path)) == cold       # warm
    assert {p: p.stat().st_mtime_ns for p in _entries(tmp_path)} == before


@pytest.mark.parametrize('change', [dict(seed=2), dict(speed_kmh=121.0), dict(rate_hz=500.0),
                                    dict(payload='full'), dict(irregularity_factor=0.5)],
                         ids=lambda c: next(iter(c)))
def test_a_changed_input_misses(controller, tmp_path, change):
    evaluate(controller, SPEC, cache=tmp_path)
    first = set(_entries(tmp_path, 'passive_reference'))
    rate = change.pop('rate_hz', None)
    ctrl = controller if rate is None else design_skyhook(default_skyhook_start('parallel'),
                                                          rate_hz=rate)
    r = evaluate(ctrl, dataclasses.replace(SPEC, **change), cache=tmp_path)
    new = set(_entries(tmp_path, 'passive_reference')) - first
    assert len(new) == 1
    assert_close(r, evaluate(ctrl, dataclasses.replace(SPEC, **change)))


def test_a_changed_model_parameter_changes_every_model_key(tmp_path):
    model = _vehicle('default', 'passive', 'empty', 120.0)
    A = model.A.copy()
    A[np.nonzero(A)[0][0], np.nonzero(A)[1][0]] *= 1 + 2 ** -40      # one stiffness, barely
    changed = dataclasses.replace(model, A=A)
    assert content_key('m', model) != content_key('m', changed)
    assert content_key('m', model) == content_key('m', dataclasses.replace(model))
    d0 = cached_discretize(tmp_path, model, 1e-3)
    d1 = cached_discretize(tmp_path, changed, 1e-3)
    assert len(_entries(tmp_path, 'discrete_plant')) == 2
    fresh = discretize(changed, 1e-3)
    for k in 'ABNCDM':
        assert np.array_equal(getattr(d1, k), getattr(fresh, k))
    assert d1.meta == fresh.meta and d1.dt == fresh.dt
    assert not np.array_equal(d0.A, d1.A)


def test_the_vehicle_model_from_the_cache_is_the_model_built(tmp_path):
    """A hit gives the built model exactly (matrices, names, units, meta); another speed,
    scenario or parameter file is another entry, and a parameter file's content is in the
    key (an edit of it misses)."""
    from rail_core.model.vehicle import build_vehicle_model
    kw = dict(scenario='scenario1', payload='full', speed_kmh=160.0, form='eq43')
    first = cached_vehicle_model(tmp_path, **kw)
    hit = cached_vehicle_model(tmp_path, **kw)
    fresh = build_vehicle_model(**kw)
    for m in (first, hit):
        for k in 'ABNCDM':
            assert np.array_equal(getattr(m, k), getattr(fresh, k))
        for k in ('state_names', 'input_names', 'disturbance_names', 'output_names',
                  'input_units', 'disturbance_units', 'output_units'):
            assert getattr(m, k) == getattr(fresh, k)
        assert m.meta == fresh.meta and m.dt is None and m.hash() == fresh.hash()
    assert len(_entries(tmp_path, 'vehicle_model')) == 1
    cached_vehicle_model(tmp_path, **dict(kw, speed_kmh=120.0))
    cached_vehicle_model(tmp_path, **dict(kw, scenario='passive'))
    assert len(_entries(tmp_path, 'vehicle_model')) == 3
    params = tmp_path / 'p.toml'
    params.write_text('[car_body]\nmass = 32000.0\n')
    heavy = cached_vehicle_model(tmp_path, **dict(kw, parameter_file=str(params)))
    params.write_text('[car_body]\nmass = 33000.0\n')
    heavier = cached_vehicle_model(tmp_path, **dict(kw, parameter_file=str(params)))
    assert len(_entries(tmp_path, 'vehicle_model')) == 5
    assert not np.array_equal(heavy.A, heavier.A)
    assert np.array_equal(heavier.A, build_vehicle_model(
        **dict(kw, parameter_file=str(params))).A)


def _truncate(path: Path):
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])


def _flip_a_data_byte(path: Path):
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def _garbage(path: Path):
    path.write_bytes(b'not an npz file at all')


def _wrong_values_same_header(path: Path):
    """A well-formed archive whose arrays no longer match the checksum in its header."""
    with np.load(path, allow_pickle=False) as z:
        raw = {k: z[k] for k in z.files}
    key = next(k for k in raw if k != '__header__')
    raw[key] = raw[key] * 1.5
    with open(path, 'wb') as f:
        np.savez(f, **raw)


@pytest.mark.parametrize('damage', [_truncate, _flip_a_data_byte, _garbage,
                                    _wrong_values_same_header], ids=lambda f: f.__name__[1:])
@pytest.mark.parametrize('kind', ['passive_reference', 'track_inputs', 'discrete_plant'])
def test_a_damaged_entry_is_recomputed_with_a_warning(controller, uncached, tmp_path, damage,
                                                      kind):
    evaluate(controller, SPEC, cache=tmp_path)
    victims = _entries(tmp_path, kind)
    for path in victims:
        damage(path)
    with pytest.warns(CacheWarning, match='unusable'):
        r = evaluate(controller, SPEC, cache=tmp_path)
    assert_close(r, uncached)
    with warnings.catch_warnings():                   # repaired: the next run is a clean hit
        warnings.simplefilter('error', CacheWarning)
        assert _canon(evaluate(controller, SPEC, cache=tmp_path)) == _canon(r)


@pytest.mark.parametrize('damage', [_truncate, _flip_a_data_byte, _garbage,
                                    _wrong_values_same_header], ids=lambda f: f.__name__[1:])
def test_a_damaged_vehicle_model_entry_is_rebuilt_with_a_warning(tmp_path, damage):
    from rail_core.model.vehicle import build_vehicle_model
    cached_vehicle_model(tmp_path, speed_kmh=80.0)
    for path in _entries(tmp_path, 'vehicle_model'):
        damage(path)
    with pytest.warns(CacheWarning, match='unusable'):
        m = cached_vehicle_model(tmp_path, speed_kmh=80.0)
    assert m.hash() == build_vehicle_model(speed_kmh=80.0).hash()


def _store_many(directory, seed, n):
    rng = np.random.default_rng(0)                    # every writer: the same content
    cache = DiskCache(Path(directory))
    arrays = dict(W=rng.normal(size=(20000, 37)))
    for _ in range(n):
        cache.store('race', 'k' * 64, arrays, dict(seed=0))


def test_writers_of_the_same_key_leave_one_complete_entry(tmp_path):
    ctx = multiprocessing.get_context('spawn')
    procs = [ctx.Process(target=_store_many, args=(str(tmp_path), s, 15)) for s in range(3)]
    for p in procs:
        p.start()
    reads = 0
    cache = DiskCache(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter('error', CacheWarning)  # a reader never sees half an entry
        while any(p.is_alive() for p in procs):
            reads += cache.load('race', 'k' * 64) is not None
    for p in procs:
        p.join(timeout=120)
        assert p.exitcode == 0
    info, arrays = cache.load('race', 'k' * 64)
    assert info == dict(seed=0)
    assert np.array_equal(arrays['W'], np.random.default_rng(0).normal(size=(20000, 37)))
    assert [p.name for p in tmp_path.rglob('*')
            if p.is_file()] == [f'{"k" * 64}.npz']    # no temporary file left behind


def _rail(args, cache, **kw):
    env = dict(os.environ, **{CACHE_ENV: str(cache)})
    return subprocess.run([sys.executable, '-m', 'rail_core.cli', *args], env=env,
                          capture_output=True, text=True, timeout=600, cwd=ROOT, **kw)


def test_no_cache_neither_reads_nor_writes(controller, uncached, tmp_path):
    ctrl = save_controller(controller, tmp_path / 'sky.json')
    args = ['evaluate', '--controller', str(ctrl), '--speed', '120', '--length', '300',
            '--json']
    off = _rail(args + ['--no-cache'], tmp_path / 'cache')
    assert off.returncode == 0, off.stderr
    assert not (tmp_path / 'cache').exists()                          # wrote nothing
    assert_close(json.loads(off.stdout), dict(json.loads(uncached), controller_file=str(ctrl)))
    on = _rail(args, tmp_path / 'cache')
    assert on.returncode == 0, on.stderr
    assert json.loads(on.stdout) == json.loads(off.stdout)
    # a well-formed entry with other numbers under the right key: read with the cache,
    # ignored without it (so the flag really bypasses the reading)
    cache = DiskCache(tmp_path / 'cache')
    (path,) = _entries(tmp_path / 'cache', 'passive_reference')
    info, arrays = cache.load('passive_reference', path.stem)
    cache.store('passive_reference', path.stem, dict(values=arrays['values'] * 2.0), info)
    fooled = json.loads(_rail(args, tmp_path / 'cache').stdout)
    p = fooled['positions']['front_right']
    assert p['wz_passive'] == 2.0 * json.loads(off.stdout)['positions']['front_right'][
        'wz_passive']
    assert json.loads(_rail(args + ['--no-cache'], tmp_path / 'cache').stdout) == \
        json.loads(off.stdout)
    assert load_controller(ctrl).rate_hz == 1000.0
