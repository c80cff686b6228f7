"""What every reduction method shares: input checks, the slow-mode split, assembly, report.

- :class:`ReductionReport` -- what a reduction did (orders, limits, modes, HSVs, notes).
- :func:`split_slow_modes` -- stable part and unstable / near-zero part (Section 8.3.1) by
  an ordered real Schur form and one Sylvester equation; :func:`_split` is the matrix form
  the methods use, :func:`_combine` puts a kept slow part back beside a reduced stable part.
- :func:`_assemble` -- a reduced :class:`~rail_core.statespace.NamedStateSpace` with the
  signal names and units of the original model.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import numpy as np

from rail_core.statespace import NamedStateSpace

__all__ = ['ReductionReport', 'split_slow_modes']


# ====================================================================== report
@dataclasses.dataclass
class ReductionReport:
    """What a reduction did: method, orders, limits used, kept/dropped modes, HSVs.

    Attributes
    ----------
    method : str
        ``'tailored-a'``, ``'tailored-b'``, ``'bt'`` or ``'fwbt'``.
    original_order, reduced_order : int
        Number of states before and after.
    requested_order : int or None
        The ``order`` argument, if any.
    parameters : dict
        Limits and options actually used (for ``order=`` searches, the limits found).
    slow_modes : dict
        Unstable / near-zero modes: ``policy``, ``count``, ``eigenvalues`` (``[re, im]``),
        ``kept`` (how many of them are in the reduced model), ``unstable`` (how many have
        a positive real part).
    kept_modes, dropped_modes : list of dict
        Tailored only: one entry per mode (a conjugate pair is one entry with
        ``n_states=2``) with frequency, damping, scores and (dropped) the reason.
    hsv : list of float
        Hankel singular values of the stable part (weighted ones for FWBT), descending.
    error_bound : dict
        BT: ``lower`` = sigma_{r+1} and ``upper`` = 2 sum_{i>r} sigma_i for the stable
        part (H-infinity norm of the error, Glover's bound); FWBT with weights:
        ``sigma_r_plus_1`` only (Enns's method has no a-priori bound).
    runtime_s : float
        Wall-clock time of the reduction.
    stable : bool
        Whether the reduced model is asymptotically stable.
    notes : list of str
        Anything a user should know (capped order, DC gain, fallbacks).
    """

    method: str
    original_order: int
    reduced_order: int
    requested_order: int | None = None
    parameters: dict = dataclasses.field(default_factory=dict)
    slow_modes: dict = dataclasses.field(default_factory=dict)
    kept_modes: list = dataclasses.field(default_factory=list)
    dropped_modes: list = dataclasses.field(default_factory=list)
    hsv: list = dataclasses.field(default_factory=list)
    error_bound: dict = dataclasses.field(default_factory=dict)
    runtime_s: float = 0.0
    stable: bool = True
    notes: list = dataclasses.field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dictionary (non-finite floats are left for ``to_jsonable``)."""
        return dataclasses.asdict(self)

    def summary(self) -> dict[str, Any]:
        """Short form stored in the reduced model's ``meta['reduction']``."""
        d = {k: v for k, v in self.to_dict().items() if k not in ('kept_modes',
                                                                   'dropped_modes')}
        d['hsv'] = list(self.hsv[:50])
        return d


def _finish(model: NamedStateSpace, reduced: NamedStateSpace,
            report: ReductionReport) -> tuple[NamedStateSpace, ReductionReport]:
    """Store the report summary in the reduced model's ``meta['reduction']``."""
    meta = dict(reduced.meta)
    meta['reduction'] = report.summary()
    return dataclasses.replace(reduced, meta=meta), report


def _is_stable(model: NamedStateSpace) -> bool:
    return bool(model.n_states == 0 or model.is_stable())


# ====================================================================== validation
def _check_model(model, name: str = 'model') -> NamedStateSpace:
    if not isinstance(model, NamedStateSpace):
        raise TypeError(f'{name} must be a NamedStateSpace, got {type(model).__name__}')
    if model.is_discrete:
        raise ValueError(f'{name} is discrete-time (dt={model.dt}); reduction needs a '
                         'continuous-time model')
    if model.n_states == 0:
        raise ValueError(f'{name} has no states: nothing to reduce')
    return model


def _check_order(order, n_max: int, name: str = 'order') -> int:
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)):
        raise TypeError(f'{name} must be an integer, got {order!r}')
    order = int(order)
    if order < 0:
        raise ValueError(f'{name} must be >= 0, got {order}')
    if order > n_max:
        raise ValueError(f'{name}={order} exceeds the model order {n_max}')
    return order


def _check_positive(name: str, value, allow_zero: bool = True) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f'{name} must be a number, got {value!r}') from None
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f'{name} must be a finite {"non-negative" if allow_zero else "positive"}'
                         f' number, got {value!r}')
    return v


def _check_policy(unstable: str, allowed: Sequence[str]) -> str:
    if unstable not in allowed:
        raise ValueError(f'unstable must be one of {list(allowed)}, got {unstable!r}')
    return unstable


# ====================================================================== slow part
def _is_slow(lam, slow_tol: float):
    lam = np.asarray(lam)
    return (lam.real >= -slow_tol) | (np.abs(lam) <= slow_tol)


@dataclasses.dataclass
class _Split:
    """x = Ts xs + Tu xu with xs' = As xs + ..., xu' = Au xu + ... (block diagonal)."""

    As: np.ndarray
    Au: np.ndarray
    Ts: np.ndarray   # n x ns (right basis of the stable part)
    Tu: np.ndarray   # n x nu
    Ls: np.ndarray   # ns x n (left projector rows: xs = Ls x)
    Lu: np.ndarray   # nu x n
    eig_slow: np.ndarray


def _split(A: np.ndarray, slow_tol: float) -> _Split:
    import scipy.linalg as sla
    n = A.shape[0]
    lam = np.linalg.eigvals(A)
    slow = _is_slow(lam, slow_tol)
    if not slow.any():
        eye = np.eye(n)
        return _Split(A.copy(), np.zeros((0, 0)), eye, np.zeros((n, 0)), eye,
                      np.zeros((0, n)), lam[slow])
    T, Z, ns = sla.schur(A, output='real',
                         sort=lambda re, im: not bool(_is_slow(re + 1j * im, slow_tol)))
    T11, T12, T22 = T[:ns, :ns], T[:ns, ns:], T[ns:, ns:]
    # T11 X - X T22 = -T12 decouples the two blocks (S^-1 T S block diagonal).
    X = sla.solve_sylvester(T11, -T22, -T12) if ns and n - ns else np.zeros((ns, n - ns))
    Z1, Z2 = Z[:, :ns], Z[:, ns:]
    Ts, Tu = Z1, Z1 @ X + Z2
    Ls, Lu = Z1.T - X @ Z2.T, Z2.T
    return _Split(T11, T22, Ts, Tu, Ls, Lu, np.linalg.eigvals(T22))


def split_slow_modes(model: NamedStateSpace, slow_tol: float = 1e-3):
    """Split a model into its stable part and its unstable / near-zero part (Section 8.3.1).

    A mode is *slow* if ``Re(lambda) >= -slow_tol`` or ``|lambda| <= slow_tol`` (rad/s):
    unstable modes, integrators, rigid-body modes and numerically-zero modes such as the
    wheelset rotations.  The split uses an ordered real Schur form and one Sylvester
    equation, so it also works when the slow part is defective (integrator chains).

    Returns
    -------
    stable, slow : NamedStateSpace
        Same inputs, disturbances and outputs; ``stable`` carries ``D`` and ``M``, ``slow``
        has zero feedthrough, so ``G = G_stable + G_slow``.  ``slow`` may have 0 states.
    eig_slow : ndarray
        Eigenvalues of the slow part.
    """
    _check_model(model)
    slow_tol = _check_positive('slow_tol', slow_tol)
    sp = _split(model.A, slow_tol)
    stable = _assemble(model, sp.As, sp.Ls @ model.B, sp.Ls @ model.N, model.C @ sp.Ts,
                       model.D, model.M, [f'stable_{i + 1}' for i in range(sp.As.shape[0])])
    slow = _assemble(model, sp.Au, sp.Lu @ model.B, sp.Lu @ model.N, model.C @ sp.Tu,
                     np.zeros_like(model.D), np.zeros_like(model.M),
                     [f'slow_{i + 1}' for i in range(sp.Au.shape[0])])
    return stable, slow, sp.eig_slow


def _assemble(model: NamedStateSpace, A, B, N, C, D, M, state_names) -> NamedStateSpace:
    """Reduced model with the signal names, units and ``meta`` of ``model``."""
    n = len(state_names)
    return NamedStateSpace.build(
        np.asarray(A, dtype=float).reshape(n, n),
        np.asarray(B, dtype=float).reshape(n, model.n_inputs),
        np.asarray(N, dtype=float).reshape(n, model.n_disturbances),
        np.asarray(C, dtype=float).reshape(model.n_outputs, n),
        D, M, state_names=state_names, input_names=model.input_names,
        disturbance_names=model.disturbance_names, output_names=model.output_names,
        input_units=model.input_units, disturbance_units=model.disturbance_units,
        output_units=model.output_units, dt=None, meta=dict(model.meta))


def _combine(model: NamedStateSpace, red: tuple, slow: _Split | None, keep_slow: bool,
             red_names: list[str]) -> tuple[np.ndarray, ...]:
    """Block-diagonal recombination of a reduced stable part and the (kept) slow part."""
    import scipy.linalg as sla
    Ar, Br, Nr, Cr = red
    names = list(red_names)
    if slow is not None and keep_slow and slow.Au.shape[0]:
        nu = slow.Au.shape[0]
        Ar = sla.block_diag(Ar, slow.Au)
        Br = np.vstack([Br, slow.Lu @ model.B])
        Nr = np.vstack([Nr, slow.Lu @ model.N])
        Cr = np.hstack([Cr, model.C @ slow.Tu])
        names += [f'slow_{i + 1}' for i in range(nu)]
    return Ar, Br, Nr, Cr, names


def _slow_info(sp: _Split, policy: str, kept: int) -> dict:
    lam = sp.eig_slow
    return {'policy': policy, 'count': int(lam.size), 'kept': int(kept),
            'eigenvalues': [[float(z.real), float(z.imag)] for z in lam],
            'unstable': int(np.sum(lam.real > 0))}
