"""On-disk cache of the work a sweep repeats: vehicle models, track inputs, discretised
plants, passive references.

An entry is keyed by the SHA-256 of the content it is computed from (the numbers of the
track parameters and the run-in, a track file's bytes, a model's matrices, names and
units, the sample rate, the outputs) together with a fingerprint of the ``rail_core`` source and the numpy and
scipy versions, so that a change of any input or of the code computing it is a miss,
never a stale hit.

Entries live in :func:`cache_dir` (``$RAIL_CACHE_DIR``, else ``$XDG_CACHE_HOME/rail``,
else ``~/.cache/rail``), one uncompressed ``.npz`` per entry, holding its arrays, a JSON
header and the SHA-256 of the arrays.  A write goes to a temporary file in the same
directory and is renamed into place (atomic on POSIX), so two processes writing the same
key leave one complete entry.  A read that fails (truncated or corrupt file, wrong key,
checksum mismatch) warns with :class:`CacheWarning`, removes the entry and recomputes: a
bad entry costs time, never wrong numbers.

Whether a run uses the cache is the caller's choice (``cache`` arguments: ``None`` or
``False`` off, ``True`` the default directory of the process that runs the work, a path
or a :class:`DiskCache`).  ``True`` is what a sweep sends to its workers: each machine
uses its own directory.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
import warnings
import zipfile
from importlib import resources
from pathlib import Path
from typing import Any, Callable

import numpy as np
import scipy

import rail_core
from rail_core.model.parameters import DEFAULT_FILE
from rail_core.model.vehicle import VehicleConfig, build_vehicle_model
from rail_core.sim.simulation import discretize
from rail_core.statespace import NamedStateSpace
from rail_core.track.inputs import run_inputs

__all__ = ['CACHE_ENV', 'CacheWarning', 'DiskCache', 'cache_dir', 'resolve_cache',
           'content_key', 'code_fingerprint', 'cached_run_inputs', 'cached_discretize',
           'cached_vehicle_model', 'file_digest']

#: Environment variable naming the cache directory (overrides the XDG location).
CACHE_ENV = 'RAIL_CACHE_DIR'
#: Layout of an entry; a change makes every older entry a miss.
FORMAT = 1
_HEADER = '__header__'
_FINGERPRINT: list[str] = []


class CacheWarning(UserWarning):
    """A cache entry could not be used (unreadable, corrupt): it is recomputed."""


def cache_dir() -> Path:
    """``$RAIL_CACHE_DIR``, else ``$XDG_CACHE_HOME/rail``, else ``~/.cache/rail``."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get('XDG_CACHE_HOME')
    base = Path(xdg).expanduser() if xdg and Path(xdg).is_absolute() else \
        Path.home() / '.cache'
    return base / 'rail'


def code_fingerprint() -> str:
    """SHA-256 of every ``rail_core`` source file and the numpy/scipy versions (computed
    once per process)."""
    if not _FINGERPRINT:
        h = hashlib.sha256(f'numpy {np.__version__} scipy {scipy.__version__}'.encode())
        root = Path(rail_core.__file__).resolve().parent
        for path in sorted(root.rglob('*.py')):
            h.update(str(path.relative_to(root)).encode() + b'\0')
            h.update(path.read_bytes())
        _FINGERPRINT.append(h.hexdigest())
    return _FINGERPRINT[0]


def file_digest(path) -> str:
    """SHA-256 of a file's bytes (what a track file contributes to a key)."""
    h = hashlib.sha256()
    with open(path, 'rb') as f:
        for block in iter(lambda: f.read(1 << 20), b''):
            h.update(block)
    return h.hexdigest()


def _feed(h, value) -> None:
    """Feed ``value`` to the hash ``h`` unambiguously (type tag, length, content)."""
    if isinstance(value, NamedStateSpace):
        _feed(h, ('NamedStateSpace', value.A, value.B, value.N, value.C, value.D, value.M,
                  value.state_names, value.input_names, value.disturbance_names,
                  value.output_names, value.input_units, value.disturbance_units,
                  value.output_units, value.dt))
    elif isinstance(value, np.ndarray):
        a = np.ascontiguousarray(value)
        h.update(f'a{a.dtype.str}{a.shape}:'.encode())
        h.update(memoryview(a.reshape(-1)).cast('B'))      # the bytes of tobytes(), uncopied
    elif isinstance(value, (list, tuple)):
        h.update(f'l{len(value)}:'.encode())
        for v in value:
            _feed(h, v)
    elif isinstance(value, dict):
        h.update(f'd{len(value)}:'.encode())
        for k in sorted(value, key=str):
            _feed(h, str(k))
            _feed(h, value[k])
    elif value is None or isinstance(value, (bool, str)):
        text = repr(value)
        h.update(f's{len(text)}:{text}'.encode())
    elif isinstance(value, (int, np.integer)):
        h.update(f'i{int(value)};'.encode())
    elif isinstance(value, (float, np.floating)):
        h.update(f'f{float(value).hex()};'.encode())
    else:
        raise TypeError(f'cannot key a cache entry on a {type(value).__name__}')


def content_key(kind: str, *parts) -> str:
    """The key of an entry of ``kind`` computed from ``parts`` (numbers, strings, arrays,
    models, nested lists/dicts of them), including :func:`code_fingerprint`."""
    h = hashlib.sha256(f'rail cache {FORMAT} {kind}\0'.encode())
    _feed(h, code_fingerprint())
    for p in parts:
        _feed(h, p)
    return h.hexdigest()


def _arrays_digest(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        _feed(h, name)
        _feed(h, arrays[name])
    return h.hexdigest()


@dataclasses.dataclass(frozen=True)
class DiskCache:
    """Entries ``<directory>/<kind>/<key[:2]>/<key>.npz`` (see the module docstring)."""
    directory: Path

    def path(self, kind: str, key: str) -> Path:
        return Path(self.directory) / kind / key[:2] / f'{key}.npz'

    def load(self, kind: str, key: str) -> tuple[dict, dict[str, np.ndarray]] | None:
        """``(header, arrays)`` of the entry, or ``None`` when absent; an unusable entry
        warns (:class:`CacheWarning`), is removed and counts as absent."""
        path = self.path(kind, key)
        if not path.exists():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                raw = {k: z[k] for k in z.files}
            header = json.loads(str(raw.pop(_HEADER)))
            if header.get('key') != key or header.get('kind') != kind:
                raise ValueError('the entry holds another key')
            if header.get('sha256') != _arrays_digest(raw):
                raise ValueError('checksum mismatch')
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            warnings.warn(f'rail cache: {path} is unusable ({type(exc).__name__}: {exc}); '
                          f'recomputing it', CacheWarning, stacklevel=2)
            try:
                path.unlink()
            except OSError:
                pass
            return None
        return header.get('info', {}), raw

    def store(self, kind: str, key: str, arrays: dict[str, np.ndarray],
              info: dict | None = None) -> None:
        """Write an entry atomically (temporary file + rename); a failed write (full disk,
        read-only directory) warns and leaves no entry."""
        path = self.path(kind, key)
        arrays = {k: np.ascontiguousarray(v) for k, v in arrays.items()}
        header = dict(kind=kind, key=key, sha256=_arrays_digest(arrays), info=info or {})
        tmp = None
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f'.{key[:16]}-', suffix='.tmp', dir=path.parent)
            with os.fdopen(fd, 'wb') as f:
                np.savez(f, **arrays, **{_HEADER: np.array(json.dumps(header))})
                f.flush()
                os.fsync(f.fileno())
            os.chmod(tmp, 0o644)
            os.replace(tmp, path)
            tmp = None
        except OSError as exc:
            warnings.warn(f'rail cache: cannot write {path} ({exc}); continuing without it',
                          CacheWarning, stacklevel=2)
        finally:
            if tmp is not None:
                try:
                    os.unlink(tmp)
                except OSError:
                    pass

    def get_or_compute(self, kind: str, key: str,
                       compute: Callable[[], tuple[dict[str, np.ndarray], dict]]):
        """``(info, arrays)`` from the entry, else from ``compute()`` (then stored)."""
        hit = self.load(kind, key)
        if hit is not None:
            return hit
        arrays, info = compute()
        self.store(kind, key, arrays, info)
        return info, arrays


def resolve_cache(cache: Any) -> DiskCache | None:
    """A :class:`DiskCache` from a ``cache`` argument: ``None``/``False`` -> no cache,
    ``True`` -> :func:`cache_dir`, a path -> that directory, a ``DiskCache`` as is."""
    if cache is None or cache is False:
        return None
    if cache is True:
        return DiskCache(cache_dir())
    if isinstance(cache, DiskCache):
        return cache
    return DiskCache(Path(cache))


def cached_run_inputs(cache, spectrum, seed, length_m, factor, track_file, speed_kmh,
                      radius_m, cant_m, axle_x, fs_hz, run_in_s=0.0):
    """:func:`rail_core.track.inputs.run_inputs` through the cache: ``(t, W, names)``,
    W read-only, the run-in samples first (negative times).  The key holds every argument
    (the run-in too), a track file by its content."""
    args = (spectrum, seed, length_m, factor, track_file, speed_kmh, radius_m, cant_m,
            tuple(axle_x), fs_hz, float(run_in_s))
    store = resolve_cache(cache)
    if store is None:
        return run_inputs(*args)
    source = file_digest(track_file) if track_file else None
    key = content_key('track_inputs', spectrum, seed, float(length_m), float(factor), source,
                      float(speed_kmh), radius_m if radius_m is None else float(radius_m),
                      float(cant_m), [float(x) for x in axle_x], float(fs_hz),
                      float(run_in_s))

    def compute():
        t, W, names = run_inputs(*args)
        return dict(t=t, W=W), dict(names=list(names))

    info, arr = store.get_or_compute('track_inputs', key, compute)
    W = arr['W']
    W.setflags(write=False)
    return arr['t'], W, tuple(info['names'])


def cached_discretize(cache, model: NamedStateSpace, dt: float,
                      method: str = 'zoh') -> NamedStateSpace:
    """:func:`rail_core.sim.simulation.discretize` through the cache (same model, names,
    units and ``meta`` as a fresh discretisation)."""
    store = resolve_cache(cache)
    if store is None:
        return discretize(model, dt, method)
    key = content_key('discrete_plant', model, float(dt), method)

    def compute():
        d = discretize(model, dt, method)
        arrays = {k: getattr(d, k) for k in ('A', 'B', 'N', 'D', 'M')}
        disc = dict(d.meta['discretization'])
        shift = disc.pop('foh_state_shift', None)
        if shift is not None:
            arrays['foh_state_shift'] = np.asarray(shift)
        return arrays, dict(discretization=disc)

    info, arr = store.get_or_compute('discrete_plant', key, compute)
    disc = dict(info['discretization'])
    if 'foh_state_shift' in arr:
        disc['foh_state_shift'] = arr['foh_state_shift'].tolist()
    meta = dict(model.meta)
    meta['discretization'] = disc
    return dataclasses.replace(model, A=arr['A'], B=arr['B'], N=arr['N'], D=arr['D'],
                               M=arr['M'], dt=float(dt), meta=meta)


#: The fields of a NamedStateSpace that are arrays, and those that are names or units.
_MATRICES = ('A', 'B', 'N', 'C', 'D', 'M')
_LABELS = ('state_names', 'input_names', 'disturbance_names', 'output_names', 'input_units',
           'disturbance_units', 'output_units')


def cached_vehicle_model(cache, **config) -> NamedStateSpace:
    """:func:`rail_core.model.vehicle.build_vehicle_model` of the :class:`VehicleConfig`
    fields ``config`` through the cache: the same matrices, names, units and ``meta``.
    The key holds every field of the configuration, the bytes of the default parameter
    file and of a ``parameter_file`` (the code is in every key)."""
    store = resolve_cache(cache)
    if store is None:
        return build_vehicle_model(**config)
    cfg = dataclasses.asdict(VehicleConfig(**config))
    default = resources.files('rail_core.data').joinpath(DEFAULT_FILE).read_bytes()
    user = file_digest(cfg['parameter_file']) if cfg['parameter_file'] else None
    key = content_key('vehicle_model', cfg, hashlib.sha256(default).hexdigest(), user)

    def compute():
        m = build_vehicle_model(**config)
        info = {k: list(getattr(m, k)) for k in _LABELS}
        info.update(dt=m.dt, meta=m.meta)
        return {k: getattr(m, k) for k in _MATRICES}, info

    info, arr = store.get_or_compute('vehicle_model', key, compute)
    return NamedStateSpace(**{k: arr[k] for k in _MATRICES},
                           **{k: tuple(info[k]) for k in _LABELS}, dt=info['dt'],
                           meta=info['meta'])
