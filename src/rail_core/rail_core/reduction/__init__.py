"""Model reduction of the vehicle model (thesis Chapter 8).

Three methods, all on :class:`~rail_core.statespace.NamedStateSpace` in continuous time,
all keeping the names of inputs ``u``, disturbances ``w`` and outputs ``y``:

- :func:`reduce_tailored` -- the tailored modal algorithm of Section 8.3.2 (Figure 8.2):
  diagonalise (eq. 8.7-8.10), drop modes above ``f_max_hz``, drop near-unobservable modes
  (normalised column sums of ``|C|``), drop near-uncontrollable modes (normalised row sums
  of ``|B|``, version a, or the set rule eq. 8.13, version b), then return to a real
  block-diagonal form.  The transfer function of the result is the sum of the kept modal
  terms, eq. 8.14 / C.8.
- :func:`reduce_bt` -- balanced truncation (square-root method, the algorithm of SLICOT
  ``AB09AD``/``AB09AX``; Matlab's ``balred`` with the 'Truncate' option, Section 8.1.5) with
  the Hankel singular values and the error bound in the report.
- :func:`reduce_fwbt` -- frequency-weighted balanced truncation after Enns (the method
  behind SLICOT ``fwbred``, Section 8.3.3) with input and output weights;
  :func:`thesis_weights` gives the thesis weights (input weight 1 on control inputs and 0
  on disturbances; comfort filter H_C,z on accelerations and H_bp of eq. 8.15 on
  deflections).

Unstable and near-zero modes (integrators, rigid-body modes, the wheelset rotations of
Section 8.3.1) are split off with an ordered real Schur form and a Sylvester equation
before any balancing, and kept unreduced (``unstable='keep'``, what ``balred`` and
``fwbred`` do) or removed (``unstable='drop'``, what the thesis does by hand before
calling them, Section 8.3.3).  The tailored algorithm by default passes them through its
own criteria (``unstable='criteria'``: "they disappear automatically since they are
unobservable", Section 8.3.2).

:func:`compare_reductions` and :func:`plot_bode_overlays` give the evaluation of
Section 8.2/8.4: comfort-weighted errors over 1-40 Hz and Bode overlays like Figures
8.5-8.15.

Notes
-----
Truncation does not preserve the DC gain (Section 8.3.1, "State Removal": the thesis
deliberately does not compensate).  ``reduce_tailored(..., dc_match=True)`` adds the
static contribution of the dropped stable modes to ``D``/``M`` (modal residualisation).
"""
from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import scipy.linalg as sla

from rail_core.statespace import NamedStateSpace

__all__ = ['ReductionReport', 'reduce_tailored', 'reduce_bt', 'reduce_fwbt',
           'thesis_weights', 'bandpass_weight', 'split_slow_modes', 'modal_scores',
           'compare_reductions', 'ComparisonTable', 'plot_bode_overlays',
           'DEFLECTION_WEIGHT_K', 'default_output_weights']

#: Relative importance of deflection (m) to acceleration (m/s^2) outputs: the gain K of
#: eq. 8.15, "chosen ... to the same number as the relative importance of the deflection
#: compared to the acceleration ... in Section 8.3.2 (normalization of C matrix)".
DEFLECTION_WEIGHT_K = 317.0
#: Corner frequencies of H_bp, eq. 8.15: w1 = 1/2 * 2 pi, w2 = 40 * 2 pi (rad/s).
BANDPASS_W1 = 0.5 * 2.0 * math.pi
BANDPASS_W2 = 40.0 * 2.0 * math.pi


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
        ``kept`` (how many of them are in the reduced model).
    kept_modes, dropped_modes : list of dict
        Tailored only: one entry per mode (a conjugate pair is one entry with
        ``n_states=2``) with frequency, damping, scores and (dropped) the reason.
    hsv : list of float
        Hankel singular values of the stable part (weighted ones for FWBT), descending.
    error_bound : dict
        BT only: ``lower`` = sigma_{r+1} and ``upper`` = 2 sum_{i>r} sigma_i for the stable
        part (H-infinity norm of the error, Glover's bound).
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


def _assemble(model: NamedStateSpace, A, B, N, C, D, M, state_names,
              meta: dict | None = None) -> NamedStateSpace:
    return NamedStateSpace.build(
        np.asarray(A, dtype=float).reshape(len(state_names), len(state_names)),
        np.asarray(B, dtype=float).reshape(len(state_names), model.n_inputs),
        np.asarray(N, dtype=float).reshape(len(state_names), model.n_disturbances),
        np.asarray(C, dtype=float).reshape(model.n_outputs, len(state_names)),
        D, M, state_names=state_names, input_names=model.input_names,
        disturbance_names=model.disturbance_names, output_names=model.output_names,
        input_units=model.input_units, disturbance_units=model.disturbance_units,
        output_units=model.output_units, dt=None,
        meta=dict(model.meta) if meta is None else meta)


def _combine(model: NamedStateSpace, red: tuple, slow: _Split | None, keep_slow: bool,
             red_names: list[str]) -> tuple[np.ndarray, ...]:
    """Block-diagonal recombination of a reduced stable part and the (kept) slow part."""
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


# ====================================================================== tailored
def default_output_weights(model: NamedStateSpace) -> np.ndarray:
    """Output normalisation of Section 8.3.2 step 3 ("equal weight to all outputs").

    Deflection outputs (unit ``m`` or name starting with ``defl``) get weight
    ``K = 317`` (:data:`DEFLECTION_WEIGHT_K`, the same number as the gain of H_bp in
    eq. 8.15), accelerations and all other outputs weight 1.
    """
    w = np.ones(model.n_outputs)
    for i, (name, unit) in enumerate(zip(model.output_names, model.output_units)):
        if unit.strip() == 'm' or name.lower().startswith('defl'):
            w[i] = DEFLECTION_WEIGHT_K
    return w


def _default_s2(model: NamedStateSpace) -> list[int]:
    """Disturbances forming S2 of eq. 8.13: the track irregularity inputs ``ws*``."""
    idx = [i for i, n in enumerate(model.disturbance_names) if n.startswith('ws')]
    return idx if idx else list(range(model.n_disturbances))


@dataclasses.dataclass
class _Modes:
    lam: np.ndarray        # one eigenvalue per mode group (Im >= 0)
    size: np.ndarray       # 1 (real) or 2 (conjugate pair)
    b: np.ndarray          # complex modal B rows (groups x m)
    nn: np.ndarray         # complex modal N rows (groups x q)
    c: np.ndarray          # complex modal C columns (p x groups)
    cond: float


def _diagonalise(A, B, N, C, what: str) -> _Modes:
    """Eigen-decomposition A = V diag(lam) V^-1 (eq. 8.7-8.10), grouped into modes.

    Eigenvectors have unit 2-norm (the LAPACK / Matlab ``eig`` convention); the scores of
    Section 8.3.2 depend on that scaling.
    """
    n = A.shape[0]
    if n == 0:
        z = np.zeros((0,), dtype=complex)
        return _Modes(z, np.zeros(0, int), np.zeros((0, B.shape[1]), complex),
                      np.zeros((0, N.shape[1]), complex), np.zeros((C.shape[0], 0), complex),
                      1.0)
    lam, V = np.linalg.eig(A)
    cond = float(np.linalg.cond(V))
    if not np.isfinite(cond) or cond > 1e12:
        raise ValueError(f'the {what} part of A is not (numerically) diagonalisable '
                         f'(condition number of the eigenvector matrix {cond:.3g}); use '
                         "unstable='keep' or 'drop' if this comes from integrators")
    W = np.linalg.solve(V, np.eye(n))          # rows: left eigenvectors, W V = I
    scale = max(1.0, float(np.max(np.abs(lam))))
    used = np.zeros(n, bool)
    groups = []
    for i in range(n):
        if used[i]:
            continue
        if abs(lam[i].imag) <= 1e-12 * scale:
            groups.append((i,))
            used[i] = True
            continue
        # partner: the unused eigenvalue closest to the conjugate
        cand = [j for j in range(n) if not used[j] and j != i]
        j = min(cand, key=lambda k: abs(lam[k] - lam[i].conjugate()))
        if abs(lam[j] - lam[i].conjugate()) > 1e-6 * max(1.0, abs(lam[i])):
            raise ValueError(f'eigenvalue {lam[i]} of the {what} part has no conjugate '
                             'partner (A must be real)')
        p = i if lam[i].imag > 0 else j
        groups.append((p, j if p == i else i))
        used[i] = used[j] = True
    lam_g = np.array([lam[g[0]] if len(g) == 2 else lam[g[0]].real + 0j for g in groups])
    size = np.array([len(g) for g in groups])
    idx = [g[0] for g in groups]
    b = W[idx] @ B
    nn = W[idx] @ N
    c = C @ V[:, idx]
    real = size == 1
    b[real] = b[real].real
    nn[real] = nn[real].real
    c[:, real] = c[:, real].real
    return _Modes(lam_g, size, b, nn, c, cond)


def _normalise(x: np.ndarray, among: np.ndarray) -> np.ndarray:
    ref = float(np.max(x[among])) if np.any(among) else 0.0
    return x / ref if ref > 0 else np.zeros_like(x)


def modal_scores(model: NamedStateSpace, *, f_max_hz: float = 40.0,
                 output_weights=None, s2_disturbances: Sequence[str] | None = None,
                 slow_tol: float = 1e-3, unstable: str = 'criteria') -> dict[str, Any]:
    """The quantities of Figures 8.3 and 8.4 for every mode (no selection).

    Returns a dict with ``eigenvalues``, ``n_states`` (1 or 2 per mode), ``freq_hz``,
    ``zeta``, ``obs`` (normalised weighted |C| column sums), ``ctrb`` (normalised |B| row
    sums) and ``dist`` (normalised |N| row sums over the S2 disturbances); normalisation
    as in :func:`reduce_tailored`.
    """
    _check_model(model)
    res = _tailored_core(model, f_max_hz=f_max_hz, output_weights=output_weights,
                         s2_disturbances=s2_disturbances, slow_tol=slow_tol,
                         unstable=unstable)
    m = res['modes']
    return {'eigenvalues': m.lam, 'n_states': m.size, 'freq_hz': res['freq'],
            'zeta': res['zeta'], 'obs': res['obs'], 'ctrb': res['ctrb'],
            'dist': res['dist']}


def _tailored_core(model, *, f_max_hz, output_weights, s2_disturbances, slow_tol, unstable):
    f_max_hz = _check_positive('f_max_hz', f_max_hz, allow_zero=False)
    slow_tol = _check_positive('slow_tol', slow_tol)
    _check_policy(unstable, ('criteria', 'keep', 'drop'))
    if output_weights is None:
        wy = default_output_weights(model)
    else:
        wy = np.asarray(output_weights, dtype=float).ravel()
        if wy.size != model.n_outputs or not np.all(np.isfinite(wy)) or np.any(wy < 0):
            raise ValueError(f'output_weights must be {model.n_outputs} finite non-negative '
                             f'numbers, got {output_weights!r}')
    s2 = (_default_s2(model) if s2_disturbances is None
          else model.disturbance_index(list(s2_disturbances)))
    sp = _split(model.A, slow_tol)
    modes = _diagonalise(sp.As, sp.Ls @ model.B, sp.Ls @ model.N, model.C @ sp.Ts,
                         'stable')
    notes: list[str] = []
    if unstable == 'criteria':
        # The slow part goes through the same tests (thesis 8.3.2: "they disappear
        # automatically since they are unobservable").  Diagonalised on its own so that
        # its conditioning does not spoil the stable modes.
        Bu = sp.Lu @ model.B
        try:
            mu = _diagonalise(sp.Au, Bu, sp.Lu @ model.N, model.C @ sp.Tu, 'slow')
            modes = _Modes(np.concatenate([modes.lam, mu.lam]),
                           np.concatenate([modes.size, mu.size]),
                           np.vstack([modes.b, mu.b]), np.vstack([modes.nn, mu.nn]),
                           np.hstack([modes.c, mu.c]), max(modes.cond, mu.cond))
        except ValueError:
            # defective slow part (integrator chains): only acceptable if it cannot be
            # reached from u, in which case step 4 would remove it anyway
            if np.linalg.norm(Bu) > 1e-9 * max(np.linalg.norm(model.B), 1e-300):
                raise ValueError('the slow/unstable part of A is defective (Jordan blocks) '
                                 'and controllable from u, so it cannot be diagonalised; '
                                 "use unstable='keep' or 'drop'") from None
            notes.append(f'{sp.Au.shape[0]} slow state(s) form a defective block that is '
                         'not controllable from u: dropped (step 4 would drop them)')
        sp_out = _Split(sp.As, np.zeros((0, 0)), sp.Ts, np.zeros((sp.Ts.shape[0], 0)),
                        sp.Ls, np.zeros((0, sp.Ts.shape[0])), sp.eig_slow)
        sp = sp_out if notes else None
    lam = modes.lam
    absl = np.abs(lam)
    freq = absl / (2 * np.pi)
    with np.errstate(invalid='ignore', divide='ignore'):
        zeta = np.where(absl > 0, -lam.real / np.where(absl > 0, absl, 1), 1.0)
    # Step 2: frequency.  Step 3: observability (|C| column sums, outputs weighted).
    F = freq <= f_max_hz
    colsum = np.sum(np.abs(wy[:, None] * modes.c), axis=0) if modes.c.size else \
        np.zeros(lam.size)
    obs = _normalise(colsum, F)
    return {'modes': modes, 'split': sp, 'notes': notes, 'freq': freq, 'zeta': zeta, 'F': F,
            'obs': obs, 'wy': wy, 's2': s2,
            'rowB': np.sum(np.abs(modes.b), axis=1) if modes.b.size else np.zeros(lam.size),
            'rowN': (np.sum(np.abs(modes.nn[:, s2]), axis=1) if s2 and modes.nn.size
                     else np.zeros(lam.size)),
            'ctrb': None, 'dist': None, 'f_max_hz': f_max_hz}


def _mode_name(lam: complex, size: int) -> str:
    f = abs(lam) / (2 * np.pi)
    if size == 1:
        return f'mode_{f:.4g}Hz_real' if lam.real < 0 else f'mode_{f:.4g}Hz_real_unstable'
    zeta = -lam.real / abs(lam)
    return f'mode_{f:.4g}Hz_z{zeta:.3g}'


def _unique(names: list[str]) -> list[str]:
    seen: dict[str, int] = {}
    out = []
    for n in names:
        k = seen.get(n, 0) + 1
        seen[n] = k
        out.append(n if k == 1 else f'{n}_{k}')
    # second pass in case a suffixed name collides with an original one
    if len(set(out)) != len(out):
        out = [f'{n}_{i}' for i, n in enumerate(out)]
    return out


def reduce_tailored(model: NamedStateSpace, version: str = 'a', f_max_hz: float = 40.0,
                    obs_limit: float = 0.01, ctrb_limit: float = 0.1,
                    order: int | None = None, *, dist_limit: float = 0.1,
                    ctrb_limit_b: float = 0.01, s2_disturbances: Sequence[str] | None = None,
                    output_weights=None, unstable: str = 'criteria', slow_tol: float = 1e-3,
                    dc_match: bool = False):
    """Tailored modal reduction, thesis Section 8.3.2 (Figure 8.2).

    1. Diagonalise ``A = V diag(lambda) V^-1`` (eq. 8.7-8.10); ``B_m = V^-1 B``,
       ``N_m = V^-1 N``, ``C_m = C V`` (unit-norm eigenvectors, as Matlab's ``eig``).
    2. Drop modes with natural frequency ``|lambda| / 2 pi > f_max_hz``.
    3. Drop near-unobservable modes: column sums of ``|W_y C_m|`` (``W_y`` = output
       weights, default 1 on accelerations and K = 317 on deflections), normalised so the
       largest among the modes left after step 2 is 1; drop if ``< obs_limit``.
    4. a) drop modes whose row sum of ``|B_m|``, normalised to max 1 over the modes left
       after step 3, is ``< ctrb_limit`` (thesis: 1/10, 1/5, 1/2 give 21, 15, 9 states);
       b) keep ``S1 u (S2 n S3 n S4)`` (eq. 8.13) where S1 = the version-a set
       (well controllable from ``u``), S2 = normalised ``|N_m|`` row sum over the track
       disturbances (``ws*`` names, or ``s2_disturbances``) ``>= dist_limit``,
       S3 = normalised ``|B_m|`` row sum ``>= ctrb_limit_b`` ("reasonably well
       controllable"), S4 = passed step 3 (well observable).
    5. Return to a real block-diagonal form: a conjugate pair ``sigma +- j omega`` becomes
       the block ``[[sigma, -omega], [omega, sigma]]`` with states ``sqrt2 Re z``,
       ``sqrt2 Im z``; a pair is always kept or dropped as a whole.

    The transfer function of the result is the sum of the kept modal terms,
    ``g_kj = sum_n c_kn b_nj / (s - a_nn) + d_kj`` (eq. 8.14 / C.8).

    Parameters
    ----------
    model : NamedStateSpace
        Continuous-time model.
    version : {'a', 'b'}
        Step 4 variant.
    f_max_hz, obs_limit, ctrb_limit : float
        Limits of steps 2-4 (defaults: the thesis's 40 Hz, 1/100, 1/10).
    order : int, optional
        Target order: keep ``f_max_hz`` and ``obs_limit`` and search the ``ctrb_limit``
        (for version b also ``dist_limit`` if needed) that gives the largest model with at
        most ``order`` states; the limits used are in ``report.parameters``.
    dist_limit, ctrb_limit_b : float
        Limits of S2 and S3 in eq. 8.13 (the thesis gives no numbers; ours).
    s2_disturbances : sequence of str, optional
        Disturbance names of S2 (default: every name starting with ``ws``).
    output_weights : array_like, optional
        Per-output weights of step 3 (default :func:`default_output_weights`).
    unstable : {'criteria', 'keep', 'drop'}
        ``'criteria'`` (thesis): slow/unstable modes go through the same tests;
        ``'keep'``: split off and kept unreduced (counted in ``order``); ``'drop'``:
        split off and removed.  With integrator chains (defective ``A``) use keep/drop.
    slow_tol : float
        Threshold in rad/s of :func:`split_slow_modes`.
    dc_match : bool
        Add the static gain of the dropped *stable* modes to ``D`` and ``M``
        (residualisation).  Default False as in the thesis.

    Returns
    -------
    reduced : NamedStateSpace
        States named ``mode_<f>Hz_z<zeta>_re``/``_im`` (pairs) or ``mode_<f>Hz_real``.
    report : ReductionReport
    """
    t0 = time.perf_counter()
    _check_model(model)
    if version not in ('a', 'b'):
        raise ValueError(f"version must be 'a' or 'b', got {version!r}")
    obs_limit = _check_positive('obs_limit', obs_limit)
    ctrb_limit = _check_positive('ctrb_limit', ctrb_limit)
    dist_limit = _check_positive('dist_limit', dist_limit)
    ctrb_limit_b = _check_positive('ctrb_limit_b', ctrb_limit_b)
    if order is not None:
        order = _check_order(order, model.n_states)
    res = _tailored_core(model, f_max_hz=f_max_hz, output_weights=output_weights,
                         s2_disturbances=s2_disturbances, slow_tol=slow_tol,
                         unstable=unstable)
    modes: _Modes = res['modes']
    sp: _Split | None = res['split']
    size = modes.size
    F = res['F']
    O = F & (res['obs'] >= obs_limit)
    ctrb = _normalise(res['rowB'], O)
    dist = _normalise(res['rowN'], O)
    notes: list[str] = list(res['notes'])
    n_slow_kept = sp.Au.shape[0] if (sp is not None and unstable == 'keep') else 0
    params: dict[str, Any] = {'version': version, 'f_max_hz': res['f_max_hz'],
                              'obs_limit': obs_limit, 'unstable': unstable,
                              'slow_tol': slow_tol, 'dc_match': bool(dc_match),
                              'output_weights': res['wy'].tolist(),
                              'eigenvector_condition': modes.cond}
    if version == 'b':
        params['s2_disturbances'] = [model.disturbance_names[i] for i in res['s2']]
        params['ctrb_limit_b'] = ctrb_limit_b

    def select(cl, dl):
        S1 = O & (ctrb >= cl)
        if version == 'a':
            return S1
        return S1 | (F & (dist >= dl) & (ctrb >= ctrb_limit_b) & O)

    if order is not None:
        budget = order - n_slow_kept
        if budget < 0:
            raise ValueError(f'order={order} is smaller than the {n_slow_kept} slow/unstable '
                             "states kept with unstable='keep'")
        dl = dist_limit
        if version == 'b':
            X = F & (dist >= dl) & (ctrb >= ctrb_limit_b) & O
            if size[X].sum() > budget:
                dl = _limit_for_budget(dist, X, size, budget)
                notes.append(f'raised dist_limit to {dl:.4g} to reach order {order}')
        base = select(np.inf, dl)
        cand = O & ~base
        cl = _limit_for_budget(ctrb, cand, size, budget - int(size[base].sum()))
        keep = select(cl, dl)
        ctrb_limit, dist_limit = cl, dl
        got = int(size[keep].sum()) + n_slow_kept
        if got < order:
            avail = int(size[select(0.0, dl)].sum()) + n_slow_kept
            if avail <= got:
                notes.append(f'only {got} states pass f_max_hz and obs_limit; asked for '
                             f'{order}')
            else:
                notes.append(f'{got} states (asked for {order}): the next mode by '
                             'controllability does not fit (pairs stay together)')
    else:
        keep = select(ctrb_limit, dist_limit)
    params['ctrb_limit'] = ctrb_limit
    if version == 'b':
        params['dist_limit'] = dist_limit

    # ------------------------------------------------------------- real block form
    order_idx = [i for i in np.argsort(res['freq'], kind='stable') if keep[i]]
    blocks_A, rows_B, rows_N, cols_C, names = [], [], [], [], []
    kept_modes, dropped_modes = [], []
    r2 = math.sqrt(2.0)
    for i in order_idx:
        lam, b, nn, c = modes.lam[i], modes.b[i], modes.nn[i], modes.c[:, i]
        base_name = _mode_name(lam, size[i])
        if size[i] == 1:
            blocks_A.append(np.array([[lam.real]]))
            rows_B.append(b.real[None, :])
            rows_N.append(nn.real[None, :])
            cols_C.append(c.real[:, None])
            names.append(base_name)
        else:
            s, w = lam.real, lam.imag
            blocks_A.append(np.array([[s, -w], [w, s]]))
            rows_B.append(r2 * np.vstack([b.real, b.imag]))
            rows_N.append(r2 * np.vstack([nn.real, nn.imag]))
            cols_C.append(r2 * np.column_stack([c.real, -c.imag]))
            names += [base_name + '_re', base_name + '_im']
    nk = int(size[keep].sum())
    Ar = sla.block_diag(*blocks_A) if blocks_A else np.zeros((0, 0))
    Br = np.vstack(rows_B) if rows_B else np.zeros((0, model.n_inputs))
    Nr = np.vstack(rows_N) if rows_N else np.zeros((0, model.n_disturbances))
    Cr = np.hstack(cols_C) if cols_C else np.zeros((model.n_outputs, 0))
    D, M = model.D.copy(), model.M.copy()

    reason = np.where(~F, 'f_max', np.where(~O, 'unobservable', 'uncontrollable'))
    slow_g = _is_slow(modes.lam, slow_tol)
    for i in np.argsort(res['freq'], kind='stable'):
        entry = {'name': _mode_name(modes.lam[i], size[i]),
                 'eigenvalue': [float(modes.lam[i].real), float(modes.lam[i].imag)],
                 'n_states': int(size[i]), 'freq_hz': float(res['freq'][i]),
                 'zeta': float(res['zeta'][i]), 'obs': float(res['obs'][i]),
                 'ctrb': float(ctrb[i]), 'dist': float(dist[i]), 'slow': bool(slow_g[i])}
        if keep[i]:
            kept_modes.append(entry)
        else:
            entry['reason'] = str(reason[i])
            dropped_modes.append(entry)
    if dc_match:
        drop = (~keep) & ~slow_g
        for i in np.flatnonzero(drop):
            lam = modes.lam[i]
            term_u = np.outer(modes.c[:, i], modes.b[i]) / (-lam)
            term_w = np.outer(modes.c[:, i], modes.nn[i]) / (-lam)
            f = 2.0 if size[i] == 2 else 1.0
            D += f * term_u.real
            M += f * term_w.real
        notes.append('dc_match: static gain of the dropped stable modes added to D and M '
                     '(the reduced model has a direct feedthrough)')
    else:
        notes.append('modes are truncated: the DC gain is not preserved (thesis 8.3.1)')

    if sp is not None:
        Ar, Br, Nr, Cr, names = _combine(model, (Ar, Br, Nr, Cr), sp, unstable == 'keep',
                                         names)
        slow_info = _slow_info(sp, unstable, n_slow_kept)
    else:
        lam_slow = modes.lam[slow_g]
        slow_info = {'policy': 'criteria', 'count': int(size[slow_g].sum()),
                     'kept': int(size[slow_g & keep].sum()),
                     'eigenvalues': [[float(z.real), float(z.imag)] for z in lam_slow],
                     'unstable': int(size[slow_g & (modes.lam.real > 0)].sum())}
        if slow_info['kept']:
            notes.append(f"{slow_info['kept']} slow/unstable state(s) passed the criteria "
                         'and are in the reduced model')
    names = _unique(names)
    meta = dict(model.meta)
    reduced = _assemble(model, Ar, Br, Nr, Cr, D, M, names, meta)
    report = ReductionReport(
        method=f'tailored-{version}', original_order=model.n_states,
        reduced_order=reduced.n_states, requested_order=order, parameters=params,
        slow_modes=slow_info, kept_modes=kept_modes, dropped_modes=dropped_modes,
        runtime_s=time.perf_counter() - t0,
        stable=bool(reduced.n_states == 0 or reduced.is_stable()), notes=notes)
    meta['reduction'] = report.summary()
    return dataclasses.replace(reduced, meta=meta), report


def _limit_for_budget(score: np.ndarray, cand: np.ndarray, size: np.ndarray,
                      budget: int) -> float:
    """Largest-set threshold: groups with ``score >= limit`` among ``cand`` fit ``budget``.

    Groups are taken in descending score; the first one that does not fit ends the
    search (a threshold, so no lower-score group is taken instead).  Returns the score of
    the last group taken (just above the best score when none fits, ``inf`` when there
    are no candidates).
    """
    idx = [i for i in np.argsort(-score, kind='stable') if cand[i]]
    total, limit = 0, np.inf
    k = 0
    while k < len(idx):
        # all groups with the same score go together (a threshold cannot split them)
        s = score[idx[k]]
        same = [j for j in idx[k:] if score[j] == s]
        add = int(size[same].sum())
        if total + add > budget:
            break
        total += add
        limit = float(s)
        k += len(same)
    if not np.isfinite(limit) and idx:
        # nothing fits: a limit just above the best score (finite, reproducible)
        limit = float(np.nextafter(score[idx[0]], np.inf))
    return limit


# ====================================================================== balancing
def _gramian_factor(A: np.ndarray, BB: np.ndarray, rtol: float = 1e-14) -> np.ndarray:
    """Factor ``L`` with ``P = L L^T`` of ``A P + P A^T + BB BB^T = 0``.

    Bartels-Stewart (scipy) and a symmetric eigen-decomposition with the (round-off)
    negative eigenvalues clipped, so near-singular gramians do not break it.
    """
    if BB.shape[1] == 0 or A.shape[0] == 0:
        return np.zeros((A.shape[0], 0))
    P = sla.solve_continuous_lyapunov(A, -BB @ BB.T)
    P = 0.5 * (P + P.T)
    s, U = np.linalg.eigh(P)
    s_max = float(s.max()) if s.size else 0.0
    keep = s > rtol * max(s_max, 0.0)
    return U[:, keep] * np.sqrt(s[keep])


def _sqrt_balance(A, B, N, C, Lc, Lo, order: int, notes: list[str]):
    """Square-root balanced truncation from gramian factors (SLICOT AB09AX, job 'B').

    SVD ``Lo^T Lc = U S V^T``; ``T = Lc V_r S_r^-1/2``, ``W = Lo U_r S_r^-1/2``
    (``W^T T = I``); reduced ``(W^T A T, W^T B, W^T N, C T)``.
    """
    if Lc.shape[1] == 0 or Lo.shape[1] == 0:
        hsv = np.zeros(0)
    else:
        U, hsv, Vt = np.linalg.svd(Lo.T @ Lc, full_matrices=False)
    n = A.shape[0]
    nmin = int(np.sum(hsv > max(n, 1) * np.finfo(float).eps * (hsv[0] if hsv.size else 0)))
    r = min(order, nmin)
    if r < order:
        notes.append(f'order capped at {r}: the stable part has only {nmin} Hankel singular '
                     'values above n*eps*sigma_1 (numerically minimal order)')
    if r == 0:
        return (np.zeros((0, 0)), np.zeros((0, B.shape[1])), np.zeros((0, N.shape[1])),
                np.zeros((C.shape[0], 0))), hsv
    sr = 1.0 / np.sqrt(hsv[:r])
    T = Lc @ Vt[:r].T * sr
    W = Lo @ U[:, :r] * sr
    return (W.T @ A @ T, W.T @ B, W.T @ N, C @ T), hsv


def _bt_inputs(model: NamedStateSpace, inputs: str) -> np.ndarray:
    if inputs == 'u':
        return model.B
    if inputs == 'w':
        return model.N
    if inputs == 'uw':
        return np.hstack([model.B, model.N])
    raise ValueError(f"inputs must be 'u', 'w' or 'uw', got {inputs!r}")


def _balanced_reduce(model, order, method, Bsel_fn, Cfac_fn, hsv_kind, unstable, slow_tol,
                     params, t0, extra_notes=()):
    """Common driver: split slow modes, balance the stable part, recombine, report."""
    _check_policy(unstable, ('keep', 'drop'))
    slow_tol = _check_positive('slow_tol', slow_tol)
    order = _check_order(order, model.n_states)
    sp = _split(model.A, slow_tol)
    nu = sp.Au.shape[0]
    n_keep_slow = nu if unstable == 'keep' else 0
    if order < n_keep_slow:
        raise ValueError(f'order={order} is smaller than the {nu} unstable/near-zero states '
                         "that unstable='keep' retains; raise order or use unstable='drop'")
    As, Bs, Ns, Cs = sp.As, sp.Ls @ model.B, sp.Ls @ model.N, model.C @ sp.Ts
    notes = list(extra_notes)
    r_stable = min(order - n_keep_slow, As.shape[0])
    if order - n_keep_slow > As.shape[0]:
        notes.append(f'order {order} exceeds stable + kept slow states; using '
                     f'{As.shape[0] + n_keep_slow}')
    Lc = Bsel_fn(As, Bs, Ns, sp)
    Lo = Cfac_fn(As, Cs)
    red, hsv = _sqrt_balance(As, Bs, Ns, Cs, Lc, Lo, r_stable, notes)
    r = red[0].shape[0]
    names = [f'{method}_{i + 1}' for i in range(r)]
    Ar, Br, Nr, Cr, names = _combine(model, red, sp, unstable == 'keep', names)
    meta = dict(model.meta)
    reduced = _assemble(model, Ar, Br, Nr, Cr, model.D, model.M, names, meta)
    bound = {}
    if hsv.size:
        bound = {'kind': hsv_kind, 'lower': float(hsv[r]) if r < hsv.size else 0.0,
                 'upper': float(2.0 * np.sum(hsv[r:]))}
    notes.append('truncation: the DC gain is not preserved')
    report = ReductionReport(
        method=method, original_order=model.n_states, reduced_order=reduced.n_states,
        requested_order=order, parameters=params, slow_modes=_slow_info(sp, unstable,
                                                                        n_keep_slow),
        hsv=[float(h) for h in hsv], error_bound=bound, runtime_s=time.perf_counter() - t0,
        stable=bool(reduced.n_states == 0 or reduced.is_stable()), notes=notes)
    meta['reduction'] = report.summary()
    return dataclasses.replace(reduced, meta=meta), report


def reduce_bt(model: NamedStateSpace, order: int, inputs: str = 'u', *,
              unstable: str = 'keep', slow_tol: float = 1e-3):
    """Balanced truncation (square-root method), Sections 8.1.4-8.1.5 and 8.3.3.

    The stable part ``(A_s, B_s, C_s)`` (after :func:`split_slow_modes`) is balanced from
    its controllability gramian (eq. 8.5) and observability gramian (eq. 8.6) and the
    states with the smallest Hankel singular values ``sigma_i = sqrt(lambda_i(P Q))`` are
    truncated; this is SLICOT ``AB09AD`` (``job='B'``) / Matlab ``balred(..., 'Truncate')``
    but with the projection kept, so that the inputs not used for balancing (``N`` when
    ``inputs='u'``) are projected onto the same reduced states.  Glover's bound holds for
    the stable part: ``sigma_{r+1} <= ||G - G_r||_inf <= 2 sum_{i>r} sigma_i``.

    Parameters
    ----------
    model : NamedStateSpace
    order : int
        Total reduced order (kept slow states included).
    inputs : {'u', 'w', 'uw'}
        Which input matrix defines the controllability gramian: ``B`` (control inputs,
        the thesis's choice), ``N`` or ``[B N]``.
    unstable : {'keep', 'drop'}
        Slow/unstable part kept unreduced (``balred``/``fwbred`` behaviour) or removed
        (the thesis, Section 8.3.3).
    slow_tol : float
        See :func:`split_slow_modes`.

    Returns
    -------
    reduced : NamedStateSpace
        States ``bt_1..bt_r`` (then ``slow_*``).
    report : ReductionReport
        ``hsv`` and ``error_bound``.
    """
    t0 = time.perf_counter()
    _check_model(model)
    _bt_inputs(model, inputs)

    def cfac(As, Bs, Ns, sp):
        Bsel = {'u': Bs, 'w': Ns, 'uw': np.hstack([Bs, Ns])}[inputs]
        return _gramian_factor(As, Bsel)

    def ofac(As, Cs):
        return _gramian_factor(As.T, Cs.T)

    return _balanced_reduce(model, order, 'bt', cfac, ofac, 'hankel', unstable, slow_tol,
                            {'inputs': inputs, 'unstable': unstable, 'slow_tol': slow_tol},
                            t0)


# ---------------------------------------------------------------------- weights
def _as_weight(weight, n_io: int, side: str):
    """(Aw, Bw, Cw, Dw) of a stable continuous-time weight, or None for identity."""
    if weight is None:
        return None
    if isinstance(weight, NamedStateSpace):
        if weight.is_discrete:
            raise ValueError(f'{side} weight must be continuous-time')
        if weight.n_disturbances and weight.n_inputs == 0:
            Aw, Bw, Cw, Dw = weight.A, weight.N, weight.C, weight.M
        else:
            Aw, Bw, Cw, Dw = weight.A, weight.B, weight.C, weight.D
    elif hasattr(weight, 'A') and hasattr(weight, 'D'):      # control.StateSpace
        if getattr(weight, 'dt', 0) not in (0, None):
            raise ValueError(f'{side} weight must be continuous-time')
        Aw, Bw, Cw, Dw = (np.asarray(weight.A, float), np.asarray(weight.B, float),
                          np.asarray(weight.C, float), np.asarray(weight.D, float))
    elif isinstance(weight, tuple) and len(weight) == 4:
        Aw, Bw, Cw, Dw = (np.atleast_2d(np.asarray(x, float)) for x in weight)
    else:
        Dw = np.atleast_2d(np.asarray(weight, dtype=float))
        Aw = np.zeros((0, 0))
        Bw = np.zeros((0, Dw.shape[1]))
        Cw = np.zeros((Dw.shape[0], 0))
    Aw = Aw.reshape(Aw.shape[0], Aw.shape[0]) if Aw.size else np.zeros((0, 0))
    nw = Aw.shape[0]
    Bw = Bw.reshape(nw, Dw.shape[1])
    Cw = Cw.reshape(Dw.shape[0], nw)
    for nm, mat in (('A', Aw), ('B', Bw), ('C', Cw), ('D', Dw)):
        if not np.all(np.isfinite(mat)):
            raise ValueError(f'{side} weight {nm} contains non-finite values')
    if nw and not np.all(np.linalg.eigvals(Aw).real < 0):
        raise ValueError(f'{side} weight must be asymptotically stable')
    if side == 'input' and Dw.shape[0] != n_io:
        raise ValueError(f'input weight has {Dw.shape[0]} outputs, the model has {n_io} '
                         'inputs to weight')
    if side == 'output' and Dw.shape[1] != n_io:
        raise ValueError(f'output weight has {Dw.shape[1]} inputs, the model has {n_io} '
                         'outputs')
    return Aw, Bw, Cw, Dw


def reduce_fwbt(model: NamedStateSpace, order: int, input_weight=None, output_weight=None,
                *, inputs: str | None = None, unstable: str = 'keep', slow_tol: float = 1e-3):
    """Frequency-weighted balanced truncation after Enns (SLICOT ``fwbred``, Section 8.3.3).

    For ``G = (A, B_sel, C)`` with input weight ``W_i = (A_i, B_i, C_i, D_i)`` and output
    weight ``W_o = (A_o, B_o, C_o, D_o)``:

    - weighted controllability gramian = (1,1) block of the gramian of ``G W_i``,
      ``[[A, B_sel C_i], [0, A_i]]``, ``[[B_sel D_i], [B_i]]``;
    - weighted observability gramian = (1,1) block of the gramian of ``W_o G``,
      ``[[A, 0], [B_o C, A_o]]``, ``[D_o C, C_o]``;
    - balance the two (square-root method, SVD of the factor product, robust to
      near-singular gramians) and truncate.

    Enns's method does not guarantee a stable result with two-sided weights; the report
    says whether it is.  With both weights ``None`` (identity) it equals :func:`reduce_bt`.

    Parameters
    ----------
    model : NamedStateSpace
    order : int
        Total reduced order (kept slow states included).
    input_weight, output_weight : NamedStateSpace, control.StateSpace, (A, B, C, D),
        array (static gain) or None (identity).  Stable, continuous time.
    inputs : {'u', 'w', 'uw'}, optional
        The model inputs the input weight feeds; default inferred from the input weight's
        number of outputs (``n_u`` -> ``'u'``, ``n_u + n_w`` -> ``'uw'``), else ``'u'``.
    unstable, slow_tol
        As :func:`reduce_bt`.
    """
    t0 = time.perf_counter()
    _check_model(model)
    if inputs is None:
        inputs = 'u'
        if input_weight is not None:
            k = _as_weight(input_weight, -1, 'any')[3].shape[0]
            if k == model.n_inputs + model.n_disturbances and model.n_disturbances:
                inputs = 'uw'
            elif k == model.n_disturbances and k != model.n_inputs:
                inputs = 'w'
    Bfull = _bt_inputs(model, inputs)
    Wi = _as_weight(input_weight, Bfull.shape[1], 'input')
    Wo = _as_weight(output_weight, model.n_outputs, 'output')

    def cfac(As, Bs, Ns, sp):
        Bsel = {'u': Bs, 'w': Ns, 'uw': np.hstack([Bs, Ns])}[inputs]
        if Wi is None:
            return _gramian_factor(As, Bsel)
        Ai, Bi, Ci, Di = Wi
        n, ni = As.shape[0], Ai.shape[0]
        Aa = np.block([[As, Bsel @ Ci], [np.zeros((ni, n)), Ai]])
        Ba = np.vstack([Bsel @ Di, Bi])
        return _gramian_factor(Aa, Ba)[:n]

    def ofac(As, Cs):
        if Wo is None:
            return _gramian_factor(As.T, Cs.T)
        Ao, Bo, Co, Do = Wo
        n, no = As.shape[0], Ao.shape[0]
        Aa = np.block([[As, np.zeros((n, no))], [Bo @ Cs, Ao]])
        Ca = np.hstack([Do @ Cs, Co])
        return _gramian_factor(Aa.T, Ca.T)[:n]

    params = {'inputs': inputs, 'unstable': unstable, 'slow_tol': slow_tol,
              'input_weight_states': 0 if Wi is None else Wi[0].shape[0],
              'output_weight_states': 0 if Wo is None else Wo[0].shape[0],
              'input_weight': 'identity' if Wi is None else 'given',
              'output_weight': 'identity' if Wo is None else 'given'}
    notes = ['Enns: stability of the reduced model is not guaranteed with two-sided weights']
    reduced, report = _balanced_reduce(model, order, 'fwbt', cfac, ofac, 'weighted-hankel',
                                       unstable, slow_tol, params, t0, notes)
    if Wi is None and Wo is None:
        report.error_bound['kind'] = 'hankel'
    else:
        report.error_bound = {'kind': 'weighted-hankel (no a-priori bound for Enns)',
                              'sigma_r_plus_1': report.error_bound.get('lower')}
    return reduced, report


def bandpass_weight(K: float = DEFLECTION_WEIGHT_K, w1: float = BANDPASS_W1,
                    w2: float = BANDPASS_W2):
    """H_bp of eq. 8.15: ``K (s/w1) / ((1 + s/w1)(1 + s/w2))`` as ``(A, B, C, D)``.

    Multiplying by ``w1 w2``: ``K w2 s / (s^2 + (w1 + w2) s + w1 w2)``, in controllable
    canonical form.  Defaults K = 317, w1 = pi rad/s, w2 = 80 pi rad/s.
    """
    for nm, v in (('K', K), ('w1', w1), ('w2', w2)):
        _check_positive(nm, v, allow_zero=False)
    A = np.array([[0.0, 1.0], [-w1 * w2, -(w1 + w2)]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[0.0, K * w2]])
    D = np.zeros((1, 1))
    return A, B, C, D


def _comfort_z():
    """(A, B, C, D) of the vertical comfort filter H_C,z (Section 2.3), lazily imported."""
    from rail_core import comfort  # noqa: WPS433 (another module; imported only when needed)
    ss = comfort.get_filter('thesis-z').statespace()
    if isinstance(ss, NamedStateSpace):
        return ss.A, ss.B, ss.C, ss.D
    if hasattr(ss, 'A'):
        return (np.asarray(ss.A, float), np.asarray(ss.B, float), np.asarray(ss.C, float),
                np.asarray(ss.D, float))
    A, B, C, D = ss
    return tuple(np.atleast_2d(np.asarray(x, float)) for x in (A, B, C, D))


def _is_acc(name: str, unit: str) -> bool:
    return unit.replace(' ', '') in ('m/s^2', 'm/s2', 'm s^-2') or name.lower().startswith('acc')


def _is_defl(name: str, unit: str) -> bool:
    return unit.strip() == 'm' or name.lower().startswith('defl')


def thesis_weights(model: NamedStateSpace, inputs: str = 'uw'):
    """The weights of Section 8.3.3 for :func:`reduce_fwbt`.

    Input weight: 1 on control inputs, 0 on disturbances (static, over ``[u; w]`` when
    ``inputs='uw'``; identity over ``u`` when ``inputs='u'``).  Output weight
    (block-diagonal): the comfort filter H_C,z (``rail_core.comfort``) on acceleration
    outputs, H_bp of eq. 8.15 on deflection outputs, 1 on any other output.

    Returns
    -------
    input_weight, output_weight : NamedStateSpace
    """
    _check_model(model)
    if inputs not in ('u', 'uw'):
        raise ValueError(f"inputs must be 'u' or 'uw', got {inputs!r}")
    m, q, p = model.n_inputs, model.n_disturbances, model.n_outputs
    k = m + q if inputs == 'uw' else m
    Di = np.zeros((k, m))
    Di[:m, :m] = np.eye(m)
    names_in = list(model.input_names)
    win = NamedStateSpace.build(np.zeros((0, 0)), np.zeros((0, m)), None,
                                np.zeros((k, 0)), Di, input_names=names_in,
                                output_names=[f'to_{n}' for n in
                                              (list(model.input_names)
                                               + (list(model.disturbance_names)
                                                  if inputs == 'uw' else []))],
                                meta={'weight': 'input, thesis 8.3.3'})
    blocks = []
    cz = None
    for name, unit in zip(model.output_names, model.output_units):
        if _is_acc(name, unit):
            if cz is None:
                cz = _comfort_z()
            blocks.append(cz)
        elif _is_defl(name, unit):
            blocks.append(bandpass_weight())
        else:
            blocks.append((np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)),
                           np.ones((1, 1))))
    Ao = sla.block_diag(*[b[0] for b in blocks]) if blocks else np.zeros((0, 0))
    nst = Ao.shape[0]
    Bo = np.zeros((nst, p))
    Co = np.zeros((p, nst))
    Do = np.zeros((p, p))
    off = 0
    for i, (A, B, C, D) in enumerate(blocks):
        ni = A.shape[0]
        Bo[off:off + ni, i] = B.reshape(ni, -1)[:, 0] if ni else 0
        Co[i, off:off + ni] = C.reshape(-1, ni)[0] if ni else 0
        Do[i, i] = float(np.asarray(D).ravel()[0])
        off += ni
    wout = NamedStateSpace.build(Ao, Bo, None, Co, Do, input_names=list(model.output_names),
                                 output_names=[f'w_{n}' for n in model.output_names],
                                 meta={'weight': 'output, thesis 8.3.3 (H_C,z, H_bp)'})
    return win, wout


# ====================================================================== comparison
def _output_weight_response(model: NamedStateSpace, f: np.ndarray, notes: list[str]):
    """Complex per-output weight on the grid: H_C,z on accelerations, H_bp on deflections."""
    w = np.ones((f.size, model.n_outputs), dtype=complex)
    s = 2j * np.pi * f
    acc = [i for i, (n, u) in enumerate(zip(model.output_names, model.output_units))
           if _is_acc(n, u)]
    defl = [i for i, (n, u) in enumerate(zip(model.output_names, model.output_units))
            if _is_defl(n, u) and i not in acc]
    if acc:
        try:
            A, B, C, D = _comfort_z()
            hz = _tf_eval(A, B, C, D, s)
            w[:, acc] = hz[:, None]
        except Exception as exc:  # comfort module missing: say so, fall back to 1
            notes.append(f'comfort filter unavailable ({exc}); accelerations unweighted')
    if defl:
        w[:, defl] = _tf_eval(*bandpass_weight(), s)[:, None]
    return w


def _tf_eval(A, B, C, D, s):
    n = A.shape[0]
    out = np.empty(s.size, dtype=complex)
    for k, sk in enumerate(s):
        out[k] = ((C @ np.linalg.solve(sk * np.eye(n) - A, B))[0, 0] if n else 0) + D[0, 0]
    return out


@dataclasses.dataclass
class ComparisonTable:
    """Rows of :func:`compare_reductions` with Markdown / CSV / JSON writers."""

    headers: list
    rows: list
    definitions: dict
    notes: list

    def as_lists(self) -> list[list]:
        return [[r.get(h) for h in self.headers] for r in self.rows]

    def to_markdown(self) -> str:
        from rail_core.report import format_table
        text = format_table(self.headers, self.as_lists(), floatfmt='.4g')
        defs = '\n'.join(f'- `{k}`: {v}' for k, v in self.definitions.items())
        extra = ''.join(f'\n- note: {n}' for n in self.notes)
        return text + '\n\n' + defs + extra + '\n'

    def to_csv(self) -> str:
        import csv
        import io
        buf = io.StringIO()
        wr = csv.writer(buf, lineterminator='\n')
        wr.writerow(self.headers)
        for row in self.as_lists():
            wr.writerow(['' if v is None else v for v in row])
        return buf.getvalue()

    def to_dict(self) -> dict:
        return {'headers': self.headers, 'rows': self.rows, 'definitions': self.definitions,
                'notes': self.notes}


def _unpack(value):
    if isinstance(value, tuple) and len(value) == 2 and isinstance(value[0], NamedStateSpace):
        return value
    if isinstance(value, NamedStateSpace):
        return value, None
    raise TypeError('reduced_models values must be NamedStateSpace or (model, report), got '
                    f'{type(value).__name__}')


def _channel_errors(G, Gr, W):
    """Per-channel relative weighted L2 error over the grid; zero channels are skipped."""
    num = np.sqrt(np.sum(np.abs(W[:, :, None] * (G - Gr)) ** 2, axis=0))
    den = np.sqrt(np.sum(np.abs(W[:, :, None] * G) ** 2, axis=0))
    ok = den > 1e-12 * max(float(den.max()) if den.size else 0.0, 1e-300)
    with np.errstate(divide='ignore', invalid='ignore'):
        rel = np.where(ok, num / np.where(ok, den, 1.0), np.nan)
    return rel, ok


def _hinf_rel(G, Gr, W):
    if G.shape[1] == 0 or G.shape[2] == 0:
        return None
    E = W[:, :, None] * (G - Gr)
    R = W[:, :, None] * G
    se = np.linalg.svd(E, compute_uv=False)[:, 0].max()
    sr = np.linalg.svd(R, compute_uv=False)[:, 0].max()
    return float(se / sr) if sr > 0 else None


def compare_reductions(full: NamedStateSpace, reduced_models: Mapping[str, Any],
                       f_band: tuple[float, float] = (1.0, 40.0), n_freq: int = 200,
                       weight_outputs: bool = True,
                       progress: Callable[[str], None] | None = None) -> ComparisonTable:
    """Accuracy of reduced models against the full one over ``f_band`` (Section 8.2).

    On a log-spaced grid ``f_1..f_K`` in ``f_band`` and per channel ``(i, j)``:
    ``e_ij = ||W_i (G_ij - Gr_ij)||_2 / ||W_i G_ij||_2`` (sums over the grid), with
    ``W_i`` = H_C,z for acceleration outputs and H_bp (eq. 8.15) for deflections
    (``weight_outputs=False``: 1).  Reported per model: worst and median ``e_ij`` over the
    u->y channels and the w->y channels (zero channels skipped), the relative in-band
    H-infinity error ``max_f sigma_max(W (G - Gr)) / max_f sigma_max(W G)`` for u and w,
    stability, order and reduction runtime.

    Parameters
    ----------
    full : NamedStateSpace
    reduced_models : mapping name -> NamedStateSpace or (NamedStateSpace, ReductionReport)
        Names like ``'tailored-a/21'``; the part before ``/`` becomes the ``method``
        column and after it the ``order`` column.
    f_band : (float, float)
        Frequency band in Hz.
    n_freq : int
        Number of grid points.
    weight_outputs : bool
    progress : callable, optional
        Called with a message per model.
    """
    _check_model(full, 'full')
    lo, hi = (float(f_band[0]), float(f_band[1]))
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        raise ValueError(f'f_band must be (low, high) with 0 < low < high, got {f_band!r}')
    if isinstance(n_freq, bool) or not isinstance(n_freq, (int, np.integer)) or n_freq < 2:
        raise ValueError(f'n_freq must be an integer >= 2, got {n_freq!r}')
    f = np.logspace(np.log10(lo), np.log10(hi), int(n_freq))
    notes: list[str] = []
    W = (_output_weight_response(full, f, notes) if weight_outputs
         else np.ones((f.size, full.n_outputs), complex))
    Gu = full.freqresp(f, inputs='u')
    Gw = full.freqresp(f, inputs='w')
    rows = []
    for key, value in reduced_models.items():
        red, rep = _unpack(value)
        if progress:
            progress(f'comparing {key} ({red.n_states} states)')
        if (red.output_names != full.output_names or red.input_names != full.input_names
                or red.disturbance_names != full.disturbance_names):
            raise ValueError(f'reduced model {key!r} has different signal names than the '
                             'full model')
        method, _, order = str(key).partition('/')
        row: dict[str, Any] = {'method': method, 'order': order or None,
                               'n_states': red.n_states,
                               'stable': bool(red.n_states == 0 or red.is_stable())}
        for tag, G, inp in (('u', Gu, 'u'), ('w', Gw, 'w')):
            if G.shape[2] == 0:
                row.update({f'err_{tag}_worst': None, f'err_{tag}_median': None,
                            f'hinf_rel_{tag}': None})
                continue
            Gr = red.freqresp(f, inputs=inp)
            rel, ok = _channel_errors(G, Gr, W)
            vals = rel[ok]
            row[f'err_{tag}_worst'] = float(np.max(vals)) if vals.size else None
            row[f'err_{tag}_median'] = float(np.median(vals)) if vals.size else None
            row[f'hinf_rel_{tag}'] = _hinf_rel(G, Gr, W)
        rt = rep.runtime_s if rep is not None else red.meta.get('reduction', {}).get(
            'runtime_s')
        row['runtime_s'] = None if rt is None else float(rt)
        rows.append(row)
    headers = ['method', 'order', 'n_states', 'stable', 'err_u_worst', 'err_u_median',
               'err_w_worst', 'err_w_median', 'hinf_rel_u', 'hinf_rel_w', 'runtime_s']
    wdesc = ('W = H_C,z on accelerations, H_bp (eq. 8.15) on deflections' if weight_outputs
             else 'W = 1')
    definitions = {
        'err_*': f'per channel ||W (G - Gr)||_2 / ||W G||_2 over {n_freq} log-spaced points '
                 f'in {lo:g}-{hi:g} Hz ({wdesc}); worst / median over the u->y (w->y) '
                 'channels',
        'hinf_rel_*': 'max_f sigma_max(W (G - Gr)) / max_f sigma_max(W G) on the same grid',
        'runtime_s': 'wall-clock time of the reduction',
    }
    return ComparisonTable(headers, rows, definitions, notes)


# ====================================================================== plots
def _default_channels(model: NamedStateSpace) -> list[tuple[str, str]]:
    """The channels of thesis Figures 8.5-8.15 when the names exist, else a generic pick."""
    want = [('act_front_right', 'acc_front_right'), ('act_front_right', 'defl_front_right'),
            ('act_rear_right', 'acc_rear_right'), ('act_rear_right', 'defl_rear_right')]
    out = [(i, o) for i, o in want if i in model.input_names and o in model.output_names]
    if 'acc_front_right' in model.output_names:
        for d in ('lat', 'vert', 'roll'):
            for kind in ('pos', 'acc'):
                nm = f'ws1_{d}_{kind}'
                if nm in model.disturbance_names:
                    out.append((nm, 'acc_front_right'))
                    break
    if not out:
        if model.n_inputs:
            out.append((model.input_names[0], model.output_names[0]))
            if model.n_outputs > 1:
                out.append((model.input_names[0], model.output_names[-1]))
        if model.n_disturbances:
            out.append((model.disturbance_names[0], model.output_names[0]))
    return out


def plot_bode_overlays(full: NamedStateSpace, models: Mapping[str, Any], out_dir,
                       channels: Sequence[tuple[str, str]] | None = None,
                       f_range: tuple[float, float] = (0.3, 100.0), n_freq: int = 400,
                       weight_outputs: bool = True, prefix: str = 'bode') -> list[Path]:
    """Bode overlays of full and reduced models, one PNG per channel (Figures 8.5-8.15).

    ``channels`` are ``(input_or_disturbance_name, output_name)``; acceleration outputs
    are multiplied by the comfort filter H_C,z when ``weight_outputs`` (Section 8.2), the
    1-40 Hz evaluation band is shaded.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    _check_model(full, 'full')
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    f = np.logspace(np.log10(f_range[0]), np.log10(f_range[1]), n_freq)
    notes: list[str] = []
    W = _output_weight_response(full, f, notes) if weight_outputs else None
    chans = list(channels) if channels is not None else _default_channels(full)
    resp_cache: dict = {}

    def resp(model, key, kind):
        k = (key, kind)
        if k not in resp_cache:
            resp_cache[k] = model.freqresp(f, inputs=kind)
        return resp_cache[k]

    paths = []
    all_models = {'full': (full, None)}
    all_models.update({k: _unpack(v) for k, v in models.items()})
    for ci, (src, dst) in enumerate(chans):
        kind = 'u' if src in full.input_names else 'w'
        j = (full.input_index(src) if kind == 'u' else full.disturbance_index(src))[0]
        i = full.output_index(dst)[0]
        wgt = W[:, i] if (W is not None and _is_acc(dst, full.output_units[i])) else 1.0
        fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
        for name, (mdl, _rep) in all_models.items():
            h = resp(mdl, name, kind)[:, i, j] * wgt
            lw, col = (2.5, 'k') if name == 'full' else (1.2, None)
            label = name if name == 'full' else f'{name} ({mdl.n_states} states)'
            ax1.loglog(f, np.maximum(np.abs(h), 1e-300), lw=lw, color=col, label=label)
            ax2.semilogx(f, np.degrees(np.unwrap(np.angle(h))), lw=lw, color=col)
        for ax in (ax1, ax2):
            ax.axvspan(1.0, 40.0, color='0.92', zorder=0)
            ax.grid(True, which='both', alpha=0.3)
        wtxt = ' (comfort weighted)' if not np.isscalar(wgt) else ''
        ax1.set_title(f'{src} -> {dst}{wtxt}')
        ax1.set_ylabel(f'|G| [{full.output_units[i] or "-"} / '
                       f'{(full.input_units[j] if kind == "u" else full.disturbance_units[j]) or "-"}]')
        ax2.set_ylabel('phase [deg]')
        ax2.set_xlabel('frequency [Hz]')
        ax1.legend(fontsize=8)
        fig.tight_layout()
        p = out_dir / f'{prefix}_{ci + 1:02d}_{src}_to_{dst}.png'
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths
