"""The tailored modal reduction of thesis Section 8.3.2 (Figure 8.2), versions a and b.

:func:`reduce_tailored` runs the algorithm in four parts:

1. :func:`_modal_scores` -- diagonalise (eq. 8.7-8.10) and score every mode: natural
   frequency, damping, observability (normalised weighted ``|C|`` column sums), the raw
   controllability (``|B|`` row sums) and track-disturbance (``|N|`` row sums) scores;
2. :func:`_select_modes` -- the frequency, observability and controllability tests
   (version a) or the set rule of eq. 8.13 (version b), optionally with the limits
   searched for a target order;
3. :func:`_real_block_form` -- the kept modes back in a real block-diagonal form, and
   :func:`_mode_table` -- one entry per kept / dropped mode for the report;
4. :func:`_dc_match` -- optionally the static gain of the dropped stable modes into
   ``D`` and ``M`` (modal residualisation).
"""
from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, Sequence

import numpy as np

from rail_core.reduction.common import (ReductionReport, _assemble, _check_model,
                                        _check_order, _check_policy, _check_positive,
                                        _combine, _finish, _is_slow, _is_stable, _slow_info,
                                        _split, _Split)
from rail_core.reduction.weights import default_output_weights
from rail_core.statespace import NamedStateSpace

__all__ = ['reduce_tailored']


# ====================================================================== modes
@dataclasses.dataclass
class _Modes:
    lam: np.ndarray        # one eigenvalue per mode group (Im >= 0)
    size: np.ndarray       # 1 (real) or 2 (conjugate pair)
    b: np.ndarray          # complex modal B rows (groups x m)
    nn: np.ndarray         # complex modal N rows (groups x q)
    c: np.ndarray          # complex modal C columns (p x groups)
    cond: float


def _conjugate_groups(lam: np.ndarray, what: str) -> list[tuple[int, ...]]:
    """Indices of the eigenvalues grouped into modes: ``(i,)`` real, ``(i, j)`` a pair
    with ``Im lam[i] > 0`` and ``lam[j]`` its conjugate."""
    n = lam.size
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
    return groups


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
    groups = _conjugate_groups(lam, what)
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


def _join(a: _Modes, b: _Modes) -> _Modes:
    return _Modes(np.concatenate([a.lam, b.lam]), np.concatenate([a.size, b.size]),
                  np.vstack([a.b, b.b]), np.vstack([a.nn, b.nn]), np.hstack([a.c, b.c]),
                  max(a.cond, b.cond))


def _normalise(x: np.ndarray, among: np.ndarray) -> np.ndarray:
    ref = float(np.max(x[among])) if np.any(among) else 0.0
    return x / ref if ref > 0 else np.zeros_like(x)


# ====================================================================== scores
@dataclasses.dataclass
class _ModalScores:
    """Steps 1-3 of the algorithm: the modes and their scores, before any selection.

    ``split`` is the slow-mode split to recombine with (``None`` when the slow modes went
    through the criteria), ``F`` the modes passing the frequency test, ``obs`` the
    normalised observability score, ``rowB`` / ``rowN`` the raw controllability and
    track-disturbance scores, ``wy`` the output weights and ``s2`` the S2 disturbances.
    """

    modes: _Modes
    split: _Split | None
    notes: list
    freq: np.ndarray
    zeta: np.ndarray
    F: np.ndarray
    obs: np.ndarray
    wy: np.ndarray
    s2: list
    rowB: np.ndarray
    rowN: np.ndarray
    f_max_hz: float


def _default_s2(model: NamedStateSpace) -> list[int]:
    """Disturbances forming S2 of eq. 8.13: the track irregularity inputs ``ws*``."""
    idx = [i for i, n in enumerate(model.disturbance_names) if n.startswith('ws')]
    return idx if idx else list(range(model.n_disturbances))


def _output_weights(model: NamedStateSpace, output_weights) -> np.ndarray:
    if output_weights is None:
        return default_output_weights(model)
    wy = np.asarray(output_weights, dtype=float).ravel()
    if wy.size != model.n_outputs or not np.all(np.isfinite(wy)) or np.any(wy < 0):
        raise ValueError(f'output_weights must be {model.n_outputs} finite non-negative '
                         f'numbers, got {output_weights!r}')
    return wy


def _with_slow_modes(model: NamedStateSpace, sp: _Split, modes: _Modes, notes: list):
    """``unstable='criteria'``: the slow part goes through the same tests as the stable
    modes (thesis 8.3.2: "they disappear automatically since they are unobservable").

    It is diagonalised on its own so that its conditioning does not spoil the stable
    modes.  A defective slow part (integrator chains) is dropped if it cannot be reached
    from ``u`` (step 4 would drop it), else an error.  Returns the modes and the split to
    recombine with (``None``: nothing to recombine).
    """
    Bu = sp.Lu @ model.B
    try:
        mu = _diagonalise(sp.Au, Bu, sp.Lu @ model.N, model.C @ sp.Tu, 'slow')
        return _join(modes, mu), None
    except ValueError:
        if np.linalg.norm(Bu) > 1e-9 * max(np.linalg.norm(model.B), 1e-300):
            raise ValueError('the slow/unstable part of A is defective (Jordan blocks) '
                             'and controllable from u, so it cannot be diagonalised; '
                             "use unstable='keep' or 'drop'") from None
        notes.append(f'{sp.Au.shape[0]} slow state(s) form a defective block that is '
                     'not controllable from u: dropped (step 4 would drop them)')
        n = sp.Ts.shape[0]
        return modes, _Split(sp.As, np.zeros((0, 0)), sp.Ts, np.zeros((n, 0)), sp.Ls,
                             np.zeros((0, n)), sp.eig_slow)


def _modal_scores(model, *, f_max_hz, output_weights, s2_disturbances, slow_tol,
                  unstable) -> _ModalScores:
    """Steps 1-3: diagonalise, natural frequency and damping, observability score."""
    f_max_hz = _check_positive('f_max_hz', f_max_hz, allow_zero=False)
    slow_tol = _check_positive('slow_tol', slow_tol)
    _check_policy(unstable, ('criteria', 'keep', 'drop'))
    wy = _output_weights(model, output_weights)
    s2 = (_default_s2(model) if s2_disturbances is None
          else model.disturbance_index(list(s2_disturbances)))
    sp = _split(model.A, slow_tol)
    modes = _diagonalise(sp.As, sp.Ls @ model.B, sp.Ls @ model.N, model.C @ sp.Ts,
                         'stable')
    notes: list[str] = []
    if unstable == 'criteria':
        modes, sp = _with_slow_modes(model, sp, modes, notes)
    lam = modes.lam
    absl = np.abs(lam)
    freq = absl / (2 * np.pi)
    with np.errstate(invalid='ignore', divide='ignore'):
        zeta = np.where(absl > 0, -lam.real / np.where(absl > 0, absl, 1), 1.0)
    # Step 2: frequency.  Step 3: observability (|C| column sums, outputs weighted).
    F = freq <= f_max_hz
    colsum = np.sum(np.abs(wy[:, None] * modes.c), axis=0) if modes.c.size else \
        np.zeros(lam.size)
    return _ModalScores(
        modes=modes, split=sp, notes=notes, freq=freq, zeta=zeta, F=F,
        obs=_normalise(colsum, F), wy=wy, s2=s2,
        rowB=np.sum(np.abs(modes.b), axis=1) if modes.b.size else np.zeros(lam.size),
        rowN=(np.sum(np.abs(modes.nn[:, s2]), axis=1) if s2 and modes.nn.size
              else np.zeros(lam.size)),
        f_max_hz=f_max_hz)


# ====================================================================== selection
@dataclasses.dataclass
class _Selection:
    """Step 4: the kept modes, the observable set, the normalised scores, limits used."""

    keep: np.ndarray
    O: np.ndarray
    ctrb: np.ndarray
    dist: np.ndarray
    ctrb_limit: float
    dist_limit: float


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


def _search_limits(select, version, sc, O, ctrb, dist, dist_limit, ctrb_limit_b, order,
                   n_slow_kept, notes):
    """``order=``: the limits giving the largest model with at most ``order`` states.

    ``dist_limit`` (version b) is raised only if the S2 n S3 n S4 set alone is too big;
    then ``ctrb_limit`` is the threshold that fills the rest of the budget.  Returns
    ``(keep, ctrb_limit, dist_limit)``.
    """
    size, F = sc.modes.size, sc.F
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
    got = int(size[keep].sum()) + n_slow_kept
    if got < order:
        avail = int(size[select(0.0, dl)].sum()) + n_slow_kept
        if avail <= got:
            notes.append(f'only {got} states pass f_max_hz and obs_limit; asked for '
                         f'{order}')
        else:
            notes.append(f'{got} states (asked for {order}): the next mode by '
                         'controllability does not fit (pairs stay together)')
    return keep, cl, dl


def _select_modes(sc: _ModalScores, version, obs_limit, ctrb_limit, dist_limit,
                  ctrb_limit_b, order, n_slow_kept, notes) -> _Selection:
    """Steps 3-4: observable set O, then version a (S1) or b (S1 u (S2 n S3 n S4))."""
    F = sc.F
    O = F & (sc.obs >= obs_limit)
    ctrb = _normalise(sc.rowB, O)
    dist = _normalise(sc.rowN, O)

    def select(cl, dl):
        S1 = O & (ctrb >= cl)
        if version == 'a':
            return S1
        return S1 | (F & (dist >= dl) & (ctrb >= ctrb_limit_b) & O)

    if order is None:
        return _Selection(select(ctrb_limit, dist_limit), O, ctrb, dist, ctrb_limit,
                          dist_limit)
    keep, cl, dl = _search_limits(select, version, sc, O, ctrb, dist, dist_limit,
                                  ctrb_limit_b, order, n_slow_kept, notes)
    return _Selection(keep, O, ctrb, dist, cl, dl)


# ====================================================================== result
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


def _real_block_form(model: NamedStateSpace, modes: _Modes, idx: Sequence[int]):
    """Step 5: the modes ``idx`` in real block-diagonal form, ``(A, B, N, C, names)``.

    A conjugate pair ``sigma +- j omega`` becomes ``[[sigma, -omega], [omega, sigma]]``
    with states ``sqrt2 Re z``, ``sqrt2 Im z``.
    """
    import scipy.linalg as sla
    blocks_A, rows_B, rows_N, cols_C, names = [], [], [], [], []
    r2 = math.sqrt(2.0)
    for i in idx:
        lam, b, nn, c = modes.lam[i], modes.b[i], modes.nn[i], modes.c[:, i]
        base_name = _mode_name(lam, modes.size[i])
        if modes.size[i] == 1:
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
    Ar = sla.block_diag(*blocks_A) if blocks_A else np.zeros((0, 0))
    Br = np.vstack(rows_B) if rows_B else np.zeros((0, model.n_inputs))
    Nr = np.vstack(rows_N) if rows_N else np.zeros((0, model.n_disturbances))
    Cr = np.hstack(cols_C) if cols_C else np.zeros((model.n_outputs, 0))
    return Ar, Br, Nr, Cr, names


def _mode_table(sc: _ModalScores, sel: _Selection, slow_g: np.ndarray):
    """Report entries of the kept and the dropped modes (with the reason), by frequency."""
    modes = sc.modes
    reason = np.where(~sc.F, 'f_max', np.where(~sel.O, 'unobservable', 'uncontrollable'))
    kept, dropped = [], []
    for i in np.argsort(sc.freq, kind='stable'):
        entry = {'name': _mode_name(modes.lam[i], modes.size[i]),
                 'eigenvalue': [float(modes.lam[i].real), float(modes.lam[i].imag)],
                 'n_states': int(modes.size[i]), 'freq_hz': float(sc.freq[i]),
                 'zeta': float(sc.zeta[i]), 'obs': float(sc.obs[i]),
                 'ctrb': float(sel.ctrb[i]), 'dist': float(sel.dist[i]),
                 'slow': bool(slow_g[i])}
        if sel.keep[i]:
            kept.append(entry)
        else:
            entry['reason'] = str(reason[i])
            dropped.append(entry)
    return kept, dropped


def _dc_match(modes: _Modes, drop: np.ndarray, D: np.ndarray, M: np.ndarray):
    """Static gain ``-c b / lambda`` of the modes ``drop`` added to ``D`` and ``M``."""
    D, M = D.copy(), M.copy()
    for i in np.flatnonzero(drop):
        lam = modes.lam[i]
        term_u = np.outer(modes.c[:, i], modes.b[i]) / (-lam)
        term_w = np.outer(modes.c[:, i], modes.nn[i]) / (-lam)
        f = 2.0 if modes.size[i] == 2 else 1.0
        D += f * term_u.real
        M += f * term_w.real
    return D, M


def _feedthrough(model: NamedStateSpace, modes: _Modes, drop: np.ndarray, dc_match: bool,
                 notes: list):
    """``D`` and ``M`` of the reduced model: the model's, plus the static gain of the
    dropped stable modes ``drop`` with ``dc_match``."""
    if dc_match:
        notes.append('dc_match: static gain of the dropped stable modes added to D and M '
                     '(the reduced model has a direct feedthrough)')
        return _dc_match(modes, drop, model.D, model.M)
    notes.append('modes are truncated: the DC gain is not preserved (thesis 8.3.1)')
    return model.D.copy(), model.M.copy()


def _with_slow_part(model, sc: _ModalScores, sel: _Selection, slow_g, unstable, n_slow_kept,
                    red, notes):
    """The kept slow part beside the reduced modes (``unstable='keep'``; none with
    'drop'), and the ``slow_modes`` entry of the report.  With ``unstable='criteria'``
    the slow modes are among the modes: the entry counts those that passed."""
    Ar, Br, Nr, Cr, names = red
    if sc.split is not None:
        Ar, Br, Nr, Cr, names = _combine(model, (Ar, Br, Nr, Cr), sc.split,
                                         unstable == 'keep', names)
        return Ar, Br, Nr, Cr, names, _slow_info(sc.split, unstable, n_slow_kept)
    size, lam = sc.modes.size, sc.modes.lam
    info = {'policy': 'criteria', 'count': int(size[slow_g].sum()),
            'kept': int(size[slow_g & sel.keep].sum()),
            'eigenvalues': [[float(z.real), float(z.imag)] for z in lam[slow_g]],
            'unstable': int(size[slow_g & (lam.real > 0)].sum())}
    if info['kept']:
        notes.append(f"{info['kept']} slow/unstable state(s) passed the criteria "
                     'and are in the reduced model')
    return Ar, Br, Nr, Cr, names, info


def _tailored_params(model, sc: _ModalScores, sel: _Selection, version, obs_limit, unstable,
                     slow_tol, dc_match, ctrb_limit_b) -> dict[str, Any]:
    params: dict[str, Any] = {'version': version, 'f_max_hz': sc.f_max_hz,
                              'obs_limit': obs_limit, 'unstable': unstable,
                              'slow_tol': slow_tol, 'dc_match': bool(dc_match),
                              'output_weights': sc.wy.tolist(),
                              'eigenvector_condition': sc.modes.cond}
    if version == 'b':
        params['s2_disturbances'] = [model.disturbance_names[i] for i in sc.s2]
        params['ctrb_limit_b'] = ctrb_limit_b
    params['ctrb_limit'] = sel.ctrb_limit
    if version == 'b':
        params['dist_limit'] = sel.dist_limit
    return params


# ====================================================================== algorithm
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
        Per-output weights of step 3 (default
        :func:`~rail_core.reduction.default_output_weights`).
    unstable : {'criteria', 'keep', 'drop'}
        ``'criteria'`` (thesis): slow/unstable modes go through the same tests;
        ``'keep'``: split off and kept unreduced (counted in ``order``); ``'drop'``:
        split off and removed.  With integrator chains (defective ``A``) use keep/drop.
    slow_tol : float
        Threshold in rad/s of :func:`~rail_core.reduction.split_slow_modes`.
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
    obs_limit, ctrb_limit, dist_limit, ctrb_limit_b = (
        _check_positive(name, value) for name, value in (
            ('obs_limit', obs_limit), ('ctrb_limit', ctrb_limit), ('dist_limit', dist_limit),
            ('ctrb_limit_b', ctrb_limit_b)))
    if order is not None:
        order = _check_order(order, model.n_states)
    sc = _modal_scores(model, f_max_hz=f_max_hz, output_weights=output_weights,
                       s2_disturbances=s2_disturbances, slow_tol=slow_tol, unstable=unstable)
    notes: list[str] = list(sc.notes)
    n_slow_kept = sc.split.Au.shape[0] if (sc.split is not None and unstable == 'keep') else 0
    sel = _select_modes(sc, version, obs_limit, ctrb_limit, dist_limit, ctrb_limit_b, order,
                        n_slow_kept, notes)
    params = _tailored_params(model, sc, sel, version, obs_limit, unstable, slow_tol,
                              dc_match, ctrb_limit_b)
    red = _real_block_form(
        model, sc.modes, [i for i in np.argsort(sc.freq, kind='stable') if sel.keep[i]])
    slow_g = _is_slow(sc.modes.lam, slow_tol)
    kept_modes, dropped_modes = _mode_table(sc, sel, slow_g)
    D, M = _feedthrough(model, sc.modes, (~sel.keep) & ~slow_g, dc_match, notes)
    Ar, Br, Nr, Cr, names, slow_info = _with_slow_part(model, sc, sel, slow_g, unstable,
                                                       n_slow_kept, red, notes)
    reduced = _assemble(model, Ar, Br, Nr, Cr, D, M, _unique(names))
    report = ReductionReport(
        method=f'tailored-{version}', original_order=model.n_states,
        reduced_order=reduced.n_states, requested_order=order, parameters=params,
        slow_modes=slow_info, kept_modes=kept_modes, dropped_modes=dropped_modes,
        runtime_s=time.perf_counter() - t0, stable=_is_stable(reduced), notes=notes)
    return _finish(model, reduced, report)
