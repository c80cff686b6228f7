"""State-space model with named signals (thesis eq. 8.11-8.12 notation).

.. math::

    \\dot x = A x + B u + N w, \\qquad y = C x + D u + M w

``u`` are control inputs (actuator forces), ``w`` disturbances (track irregularities),
``y`` outputs.  Every signal carries a name and a unit so that a reduced model, a plot or a
report can say "front right acceleration" instead of "column 0".
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any, Sequence

import numpy as np

__all__ = ['NamedStateSpace', 'ModelFileError']


class ModelFileError(ValueError):
    """A model file could not be read or is not a valid state-space model."""


def _as_matrix(name: str, value, rows: int | None, cols: int | None) -> np.ndarray:
    arr = np.array(value, dtype=float, ndmin=2, copy=True)
    if arr.ndim != 2:
        raise ValueError(f'{name} must be a 2-D matrix, got {arr.ndim} dimensions')
    if rows is not None and arr.shape[0] != rows:
        raise ValueError(f'{name} has {arr.shape[0]} rows, expected {rows}')
    if cols is not None and arr.shape[1] != cols:
        raise ValueError(f'{name} has {arr.shape[1]} columns, expected {cols}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} contains non-finite values')
    return arr


def _names(kind: str, names: Sequence[str] | None, n: int, prefix: str) -> tuple[str, ...]:
    if names is None:
        return tuple(f'{prefix}{i + 1}' for i in range(n))
    names = tuple(str(s) for s in names)
    if len(names) != n:
        raise ValueError(f'{kind} has {len(names)} names for {n} signals')
    if len(set(names)) != n:
        dup = sorted({s for s in names if names.count(s) > 1})
        raise ValueError(f'{kind} names are not unique: {dup}')
    return names


def _units(kind: str, units: Sequence[str] | None, n: int) -> tuple[str, ...]:
    if units is None:
        return ('',) * n
    units = tuple(str(s) for s in units)
    if len(units) != n:
        raise ValueError(f'{kind} has {len(units)} units for {n} signals')
    return units


@dataclasses.dataclass(frozen=True, eq=False)
class NamedStateSpace:
    """Continuous-time (``dt is None``) or discrete-time LTI model with named signals.

    Parameters
    ----------
    A, B, N, C, D, M : array_like
        System matrices; ``B``/``D`` may have zero columns (no control input) and
        ``N``/``M`` zero columns (no disturbance).
    state_names, input_names, disturbance_names, output_names : sequence of str
        Unique names; defaults ``x1..``, ``u1..``, ``w1..``, ``y1..``.
    input_units, disturbance_units, output_units : sequence of str
        SI unit of each signal (``'N'``, ``'m'``, ``'m/s^2'`` ...).
    dt : float or None
        Sample time in seconds for a discrete-time model, ``None`` for continuous time.
    meta : dict
        Free-form provenance (configuration, parameter file, method ...), JSON-able.
    """

    A: np.ndarray
    B: np.ndarray
    N: np.ndarray
    C: np.ndarray
    D: np.ndarray
    M: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    disturbance_names: tuple[str, ...]
    output_names: tuple[str, ...]
    input_units: tuple[str, ...]
    disturbance_units: tuple[str, ...]
    output_units: tuple[str, ...]
    dt: float | None = None
    meta: dict = dataclasses.field(default_factory=dict)

    @classmethod
    def build(cls, A, B=None, N=None, C=None, D=None, M=None, *, state_names=None,
              input_names=None, disturbance_names=None, output_names=None,
              input_units=None, disturbance_units=None, output_units=None,
              dt=None, meta=None) -> 'NamedStateSpace':
        """Validate shapes and names and build a model (missing matrices are zero)."""
        A = np.array(A, dtype=float, ndmin=2)
        if A.shape[0] != A.shape[1]:
            raise ValueError(f'A must be square, got shape {A.shape}')
        n = A.shape[0]
        A = _as_matrix('A', A, n, n)
        B = np.zeros((n, 0)) if B is None else _as_matrix('B', B, n, None)
        N = np.zeros((n, 0)) if N is None else _as_matrix('N', N, n, None)
        C = np.eye(n) if C is None else _as_matrix('C', C, None, n)
        p = C.shape[0]
        D = np.zeros((p, B.shape[1])) if D is None else _as_matrix('D', D, p, B.shape[1])
        M = np.zeros((p, N.shape[1])) if M is None else _as_matrix('M', M, p, N.shape[1])
        if dt is not None and not (np.isfinite(dt) and dt > 0):
            raise ValueError(f'dt must be a positive sample time or None, got {dt!r}')
        return cls(A, B, N, C, D, M,
                   _names('states', state_names, n, 'x'),
                   _names('inputs', input_names, B.shape[1], 'u'),
                   _names('disturbances', disturbance_names, N.shape[1], 'w'),
                   _names('outputs', output_names, p, 'y'),
                   _units('inputs', input_units, B.shape[1]),
                   _units('disturbances', disturbance_units, N.shape[1]),
                   _units('outputs', output_units, p),
                   None if dt is None else float(dt), dict(meta or {}))

    # ------------------------------------------------------------------ sizes
    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        return self.B.shape[1]

    @property
    def n_disturbances(self) -> int:
        return self.N.shape[1]

    @property
    def n_outputs(self) -> int:
        return self.C.shape[0]

    @property
    def is_discrete(self) -> bool:
        return self.dt is not None

    # ------------------------------------------------------------------ indexing
    def output_index(self, names: str | Sequence[str]) -> list[int]:
        """Indices of outputs by name (a name, or a sequence of names)."""
        return _index('output', self.output_names, names)

    def input_index(self, names: str | Sequence[str]) -> list[int]:
        return _index('input', self.input_names, names)

    def disturbance_index(self, names: str | Sequence[str]) -> list[int]:
        return _index('disturbance', self.disturbance_names, names)

    def select(self, outputs: Sequence[str] | None = None, inputs: Sequence[str] | None = None,
               disturbances: Sequence[str] | None = None) -> 'NamedStateSpace':
        """Sub-model with the named outputs / inputs / disturbances (``None`` keeps all)."""
        io = list(range(self.n_outputs)) if outputs is None else self.output_index(outputs)
        iu = list(range(self.n_inputs)) if inputs is None else self.input_index(inputs)
        iw = (list(range(self.n_disturbances)) if disturbances is None
              else self.disturbance_index(disturbances))
        return dataclasses.replace(
            self, B=self.B[:, iu], N=self.N[:, iw], C=self.C[io], D=self.D[np.ix_(io, iu)],
            M=self.M[np.ix_(io, iw)],
            input_names=tuple(self.input_names[i] for i in iu),
            input_units=tuple(self.input_units[i] for i in iu),
            disturbance_names=tuple(self.disturbance_names[i] for i in iw),
            disturbance_units=tuple(self.disturbance_units[i] for i in iw),
            output_names=tuple(self.output_names[i] for i in io),
            output_units=tuple(self.output_units[i] for i in io),
            meta=dict(self.meta))

    def with_(self, **changes) -> 'NamedStateSpace':
        """Copy with fields replaced (re-validated)."""
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        fields.update(changes)
        return NamedStateSpace.build(**fields)

    # ------------------------------------------------------------------ analysis
    def poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.A)

    def is_stable(self, margin: float = 0.0) -> bool:
        p = self.poles()
        if self.is_discrete:
            return bool(np.all(np.abs(p) < 1.0 - margin))
        return bool(np.all(p.real < -margin))

    def freqresp(self, freq_hz, *, inputs: str = 'u') -> np.ndarray:
        """Frequency response ``G(j 2 pi f)`` with shape ``(len(f), n_outputs, n_in)``.

        ``inputs`` is ``'u'`` (control, ``C (sI-A)^-1 B + D``) or ``'w'`` (disturbance,
        ``C (sI-A)^-1 N + M``).  For a discrete model ``z = exp(j 2 pi f dt)``.
        Uses one Hessenberg reduction of ``A`` and a solve per frequency.
        """
        import scipy.linalg as sla
        if inputs not in ('u', 'w'):
            raise ValueError(f"inputs must be 'u' or 'w', got {inputs!r}")
        Bx, Dx = (self.B, self.D) if inputs == 'u' else (self.N, self.M)
        f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
        s = (np.exp(2j * np.pi * f * self.dt) if self.is_discrete else 2j * np.pi * f)
        H, Q = sla.hessenberg(self.A, calc_q=True)
        QB = Q.T @ Bx
        CQ = self.C @ Q
        out = np.empty((f.size, self.n_outputs, Bx.shape[1]), dtype=complex)
        eye = np.eye(self.n_states)
        for k, sk in enumerate(s):
            X = np.linalg.solve(sk * eye - H, QB)
            out[k] = CQ @ X + Dx
        return out

    def hash(self) -> str:
        """SHA-256 of the matrices and names: identifies a model in design files."""
        h = hashlib.sha256()
        for name in 'ABNCDM':
            mat = np.ascontiguousarray(getattr(self, name), dtype='<f8')
            h.update(name.encode())
            h.update(str(mat.shape).encode())
            h.update(mat.tobytes())
        for names in (self.state_names, self.input_names, self.disturbance_names,
                      self.output_names):
            h.update('\x1f'.join(names).encode())
        h.update(repr(self.dt).encode())
        return h.hexdigest()

    def to_control(self, inputs: str = 'u'):
        """python-control ``StateSpace`` from ``u`` (or ``w``, or ``'uw'`` stacked) to ``y``."""
        import control
        if inputs == 'u':
            B, D = self.B, self.D
        elif inputs == 'w':
            B, D = self.N, self.M
        elif inputs == 'uw':
            B, D = np.hstack([self.B, self.N]), np.hstack([self.D, self.M])
        else:
            raise ValueError(f"inputs must be 'u', 'w' or 'uw', got {inputs!r}")
        return control.ss(self.A, B, self.C, D, 0 if self.dt is None else self.dt)

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in 'ABNCDM'}
        d.update(state_names=list(self.state_names), input_names=list(self.input_names),
                 disturbance_names=list(self.disturbance_names),
                 output_names=list(self.output_names), input_units=list(self.input_units),
                 disturbance_units=list(self.disturbance_units),
                 output_units=list(self.output_units),
                 dt=0.0 if self.dt is None else self.dt,
                 meta_json=json.dumps(self.meta, default=str))
        return d

    def save(self, path: str | Path) -> Path:
        """Write ``.npz`` or MATLAB ``.mat`` (v5, loadable by MATLAB and scipy.io.loadmat)."""
        import scipy.io
        path = Path(path)
        d = self.to_dict()
        if path.suffix == '.npz':
            np.savez_compressed(path, **{k: np.asarray(v) for k, v in d.items()})
        elif path.suffix == '.mat':
            mat = {k: (np.array(v, dtype=object) if isinstance(v, list) else v)
                   for k, v in d.items()}
            scipy.io.savemat(path, mat, do_compression=True, oned_as='column')
        else:
            raise ValueError(f'unknown model file type {path.suffix!r}: use .npz or .mat')
        return path

    @classmethod
    def load(cls, path: str | Path) -> 'NamedStateSpace':
        """Read our own export or any state-space ``.mat``/``.npz`` with ``A``, ``B``, ``C``.

        Missing matrices follow the SLICOT benchmark convention: ``C = B'`` when ``C`` is
        missing, ``D = 0``, no disturbance input when ``N``/``M`` are missing.  A matrix
        with a non-zero imaginary part or a NaN/inf entry is refused (``ModelFileError``).
        """
        import scipy.io
        path = Path(path)
        if not path.exists():
            raise ModelFileError(f'{path}: no such file')
        try:
            if path.suffix == '.npz':
                with np.load(path, allow_pickle=False) as z:
                    raw = {k: z[k] for k in z.files}
            elif path.suffix == '.mat':
                raw = {k: v for k, v in scipy.io.loadmat(path).items()
                       if not k.startswith('__')}
            else:
                raise ModelFileError(f'{path}: unknown model file type {path.suffix!r}')
        except ModelFileError:
            raise
        except Exception as exc:  # corrupt file: say which and why
            raise ModelFileError(f'{path}: cannot read model file ({exc})') from exc
        if 'A' not in raw or 'B' not in raw:
            raise ModelFileError(f'{path}: a state-space model needs at least A and B '
                                 f'(found {sorted(raw)})')

        def dense(x, key):
            if hasattr(x, 'toarray'):
                x = x.toarray()
            x = np.asarray(x)
            if np.iscomplexobj(x):
                if np.any(x.imag != 0):
                    raise ModelFileError(f'{path}: {key} is complex; a state-space model '
                                         f'here has real matrices')
                x = x.real
            try:
                x = np.asarray(x, dtype=float)
            except (TypeError, ValueError):
                raise ModelFileError(f'{path}: {key} is not a numeric matrix '
                                     f'(dtype {x.dtype})') from None
            bad = ~np.isfinite(x)
            if bad.any():
                raise ModelFileError(f'{path}: {key} has {int(bad.sum())} non-finite '
                                     f'entries (NaN or inf)')
            return x

        def names(key):
            if key not in raw:
                return None
            v = np.asarray(raw[key]).ravel()
            return [str(np.asarray(s).ravel()[0]) if np.asarray(s).size else '' for s in v]

        A, B = dense(raw['A'], 'A'), dense(raw['B'], 'B')
        C = dense(raw['C'], 'C') if 'C' in raw else B.T.copy()
        D = dense(raw['D'], 'D') if 'D' in raw else None
        N = dense(raw['N'], 'N') if 'N' in raw else None
        M = dense(raw['M'], 'M') if 'M' in raw else None
        if N is not None and N.size == 0:
            N = np.zeros((A.shape[0], 0))
        if M is not None and M.size == 0:
            M = np.zeros((C.shape[0], N.shape[1] if N is not None else 0))
        if D is not None and D.size == 0:
            D = np.zeros((C.shape[0], B.shape[1]))
        meta = {}
        if 'meta_json' in raw:
            try:
                meta = json.loads(str(np.asarray(raw['meta_json']).ravel()[0]))
            except (ValueError, IndexError):
                meta = {}
        meta.setdefault('source_file', str(path))
        dt = float(np.asarray(raw.get('dt', 0.0)).ravel()[0]) if 'dt' in raw else 0.0
        try:
            return cls.build(A, B, N, C, D, M, state_names=names('state_names'),
                             input_names=names('input_names'),
                             disturbance_names=names('disturbance_names'),
                             output_names=names('output_names'),
                             input_units=names('input_units'),
                             disturbance_units=names('disturbance_units'),
                             output_units=names('output_units'),
                             dt=dt if dt > 0 else None, meta=meta)
        except ValueError as exc:
            raise ModelFileError(f'{path}: {exc}') from exc


def _index(kind: str, all_names: Sequence[str], names) -> list[int]:
    if isinstance(names, str):
        names = [names]
    lookup = {n: i for i, n in enumerate(all_names)}
    missing = [n for n in names if n not in lookup]
    if missing:
        raise KeyError(f'unknown {kind} name(s) {missing}; known: {list(all_names)}')
    return [lookup[n] for n in names]
