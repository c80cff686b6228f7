"""The observer form of a controller: its design model and gains, from which its matrices follow.

An observer-based controller -- a current-form Kalman filter of a continuous design model
``x' = A x + B u``, ``y = C x``, a state feedback on its estimate, and the command held as
a state -- runs at the sample time ``dt`` as

    x^[k|k]   = x^[k|k-1] + Kf (y[k] - C x^[k|k-1])
    u[k]      = u[k-1] - Kx x^[k|k] - Ku u[k-1]
    x^[k+1|k] = Ad x^[k|k] + Bd u_a[k]

with ``Ad, Bd`` the zero-order-hold sampling of ``(A, B)`` and ``u_a`` the command as
applied (the observer's anti-windup: its model predicts with the force that acted).  In
the controller file's form (:mod:`rail_core.control.controller_file`) the state is
``s = [x^[k|k-1]; u[k-1]]``:

    Ef = I - Kf C
    Cc = [-Kx Ef,  I - Ku]            Dc = -Kx Kf
    Ac = [[Ad Ef, 0], [0, 0]] + [Bd; I] Cc
    Bc = [Ad Kf; 0] + [Bd; I] Dc      Ec = [Bd; I]

and the physical coordinates are ``T s`` (``T`` = :attr:`ObserverForm.state_scale`) with the
forces ``force_scale u``.  The matrices hold ``(n + m)^2`` numbers, most of them in
``Ad Ef``, which is dense though ``A`` is not: a vehicle model's ``A`` has a few nonzeros per
row.  This form holds ``A, B, C`` sparse and the gains dense, about ``nnz(A) + n (p + m)``
numbers (for the 314-state target LQG: 2 MB of matrices in a file against ~0.2 MB), and
the file's reader computes the matrices from it (:meth:`ObserverForm.matrices`: one matrix
exponential and a few products).  The design computes its own matrices with the same function, so a
file's matrices are the design's, bit for bit on the same machine.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rail_core.sim.simulation import discretize
from rail_core.statespace import NamedStateSpace


class ObserverFormError(ValueError):
    """An observer form that is malformed: a field missing, a shape or a value wrong."""


@dataclass(frozen=True, eq=False)
class ObserverForm:
    """A continuous design model ``(A, B, C)`` (``n`` states, ``m`` inputs, ``p``
    measurements), the filter gain ``Kf`` (``n x p``), the feedback ``Kx`` (``m x n``) and
    ``Ku`` (``m x m``, the sample's share of the command's own feedback included), the
    state scale ``T`` (``n + m``) and the force scale (module docstring)."""
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Kf: np.ndarray
    Kx: np.ndarray
    Ku: np.ndarray
    state_scale: np.ndarray
    force_scale: float
    _expanded: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self):
        n = self.A.shape[0] if np.ndim(self.A) == 2 else -1
        m = np.shape(self.B)[1] if np.ndim(self.B) == 2 else -1
        p = np.shape(self.C)[0] if np.ndim(self.C) == 2 else -1
        want = dict(A=(n, n), B=(n, m), C=(p, n), Kf=(n, p), Kx=(m, n), Ku=(m, m))
        for name, shape in want.items():
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != shape or min(shape) < 1:
                raise ObserverFormError(f'observer_form.{name} has shape {arr.shape}, '
                                        f'expected {shape} for n = {n} states, m = {m} '
                                        f'inputs, p = {p} measurements')
            if not np.all(np.isfinite(arr)):
                raise ObserverFormError(f'observer_form.{name} contains non-finite values')
            object.__setattr__(self, name, arr)
        T = np.asarray(self.state_scale, dtype=float)
        if T.shape != (n + m,) or not np.all(np.isfinite(T)) or np.any(T <= 0):
            raise ObserverFormError(f'observer_form.state_scale must be {n + m} positive '
                                    f'numbers, got shape {T.shape}')
        object.__setattr__(self, 'state_scale', T)
        f = self.force_scale
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not np.isfinite(f) \
                or f <= 0:
            raise ObserverFormError(f'observer_form.force_scale must be a positive number, '
                                    f'got {f!r}')
        object.__setattr__(self, 'force_scale', float(f))

    def __getstate__(self) -> dict:
        # the computed matrices are not sent along (a worker computes them if it needs them)
        return {k: v for k, v in self.__dict__.items() if k != '_expanded'}

    def __setstate__(self, state: dict) -> None:
        for k, v in dict(state, _expanded={}).items():
            object.__setattr__(self, k, v)

    @property
    def n_states(self) -> int:
        """The controller's states, ``n + m``."""
        return self.A.shape[0] + self.B.shape[1]

    def matrices(self, dt: float) -> tuple[np.ndarray, ...]:
        """``(Ac, Bc, Cc, Dc, Ec)`` at the sample time ``dt``, physical coordinates (module
        docstring).  Computed once per ``dt`` and kept: the arrays returned are the same
        objects on every call."""
        key = float(dt)
        if key not in self._expanded:
            self._expanded[key] = self._compute(key)
        return self._expanded[key]

    def _compute(self, dt: float) -> tuple[np.ndarray, ...]:
        n, m = self.A.shape[0], self.B.shape[1]
        sampled = discretize(NamedStateSpace.build(self.A, self.B, None, self.C), dt)
        Ad, Bd = sampled.A, sampled.B
        Ef = np.eye(n) - self.Kf @ self.C
        Cc = np.hstack([-self.Kx @ Ef, np.eye(m) - self.Ku])
        Dc = -self.Kx @ self.Kf
        Bu = np.vstack([Bd, np.eye(m)])
        Ac = np.block([[Ad @ Ef, np.zeros((n, m))], [np.zeros((m, n + m))]]) + Bu @ Cc
        Bc = np.vstack([Ad @ self.Kf, np.zeros((m, self.C.shape[0]))]) + Bu @ Dc
        T, f = self.state_scale, self.force_scale
        return (Ac * T[:, None] / T[None, :], Bc * T[:, None], f * Cc / T[None, :], f * Dc,
                Bu * T[:, None] / f)

    def gives(self, dt: float, Ac, Bc, Cc, Dc, Ec) -> bool:
        """Whether these matrices are exactly the form's at ``dt`` (a controller changed
        after its design, e.g. another anti-windup, is no longer this form)."""
        return Ec is not None and all(
            np.array_equal(a, b) for a, b in zip(self.matrices(dt), (Ac, Bc, Cc, Dc, Ec)))

    def to_json(self) -> dict:
        """``{"A", "B", "C": sparse {"shape", "rows", "cols", "values"}, "Kf", "Kx", "Ku":
        dense, "state_scale", "force_scale"}``; the floats round-trip exactly."""
        return dict(A=_sparse(self.A), B=_sparse(self.B), C=_sparse(self.C),
                    Kf=self.Kf.tolist(), Kx=self.Kx.tolist(), Ku=self.Ku.tolist(),
                    state_scale=self.state_scale.tolist(), force_scale=self.force_scale)

    @classmethod
    def from_json(cls, d) -> 'ObserverForm':
        """The form of :meth:`to_json`; :class:`ObserverFormError` names what is wrong."""
        if not isinstance(d, dict):
            raise ObserverFormError(f'observer_form must be an object, got {type(d).__name__}')
        missing = [k for k in ('A', 'B', 'C', 'Kf', 'Kx', 'Ku', 'state_scale', 'force_scale')
                   if k not in d]
        if missing:
            raise ObserverFormError(f'observer_form lacks {missing}')
        try:
            return cls(_dense(d['A'], 'A'), _dense(d['B'], 'B'), _dense(d['C'], 'C'),
                       _array(d['Kf'], 'Kf'), _array(d['Kx'], 'Kx'), _array(d['Ku'], 'Ku'),
                       _array(d['state_scale'], 'state_scale'), d['force_scale'])
        except ObserverFormError:
            raise
        except (TypeError, ValueError) as exc:
            raise ObserverFormError(f'observer_form: {exc}') from None


def _sparse(a: np.ndarray) -> dict:
    rows, cols = np.nonzero(a)
    return dict(shape=list(a.shape), rows=rows.tolist(), cols=cols.tolist(),
                values=a[rows, cols].tolist())


def _array(value, name: str) -> np.ndarray:
    try:
        return np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ObserverFormError(f'observer_form.{name} is not numeric ({exc})') from None


def _dense(d, name: str) -> np.ndarray:
    """The matrix of a sparse ``{"shape", "rows", "cols", "values"}``."""
    if not isinstance(d, dict) or any(k not in d for k in ('shape', 'rows', 'cols', 'values')):
        raise ObserverFormError(f'observer_form.{name} must be a sparse matrix '
                                f'{{"shape", "rows", "cols", "values"}}')
    shape = d['shape']
    if not (isinstance(shape, list) and len(shape) == 2
            and all(isinstance(k, int) and not isinstance(k, bool) and k >= 1
                    for k in shape)):
        raise ObserverFormError(f'observer_form.{name}.shape must be two positive integers, '
                                f'got {shape!r}')
    rows, cols = (np.asarray(d[k]) if len(d[k]) else np.zeros(0, int)
                  for k in ('rows', 'cols'))
    values = _array(d['values'], f'{name}.values')
    if not (rows.ndim == cols.ndim == values.ndim == 1
            and rows.shape == cols.shape == values.shape):
        raise ObserverFormError(f'observer_form.{name}: rows, cols and values must be lists '
                                f'of one length')
    for k, idx, bound in (('rows', rows, shape[0]), ('cols', cols, shape[1])):
        if idx.size and (idx.dtype.kind not in 'iu' or idx.min() < 0 or idx.max() >= bound):
            raise ObserverFormError(f'observer_form.{name}.{k} must be integers in 0 .. '
                                    f'{bound - 1}')
    a = np.zeros(shape)
    a[rows, cols] = values
    return a
