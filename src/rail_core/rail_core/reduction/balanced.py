"""Balanced reduction (thesis Sections 8.1.4-8.1.5 and 8.3.3) on one square-root core.

One core serves three methods:

- :func:`_gramian_factor` -- a factor ``L`` of a gramian, ``P = L L^T``;
- :func:`_balancing` -- the square-root balancing projection from two factors
  (SVD of ``Lo^T Lc``, SLICOT ``AB09AX`` job 'B'), with the Hankel singular values.

On it:

- :func:`reduce_bt` -- balanced truncation (SLICOT ``AB09AD``, Matlab
  ``balred(..., 'Truncate')``) of the stable part, slow modes split off first;
- :func:`reduce_fwbt` -- frequency-weighted balanced truncation after Enns (SLICOT
  ``fwbred``): the same with the gramians of ``G W_i`` and ``W_o G``;
- :func:`balanced_residualization` -- the balanced singular perturbation approximation
  (the balanced states are residualised instead of truncated, so the DC gain is exact),
  on input- and output-scaled gramians of the whole model; the design model of
  :mod:`rail_core.control.lq`.
"""
from __future__ import annotations

import time

import numpy as np

from rail_core.reduction.common import (ReductionReport, _assemble, _check_model,
                                        _check_order, _check_policy, _check_positive,
                                        _combine, _finish, _is_stable, _slow_info, _split)
from rail_core.statespace import NamedStateSpace

__all__ = ['reduce_bt', 'reduce_fwbt', 'balanced_residualization']


# ====================================================================== core
def _gramian_factor(A: np.ndarray, BB: np.ndarray, rtol: float | None = 1e-14) -> np.ndarray:
    """Factor ``L`` with ``P = L L^T`` of ``A P + P A^T + BB BB^T = 0``.

    Bartels-Stewart (scipy) and a symmetric eigen-decomposition ``P = U diag(s) U^T``;
    eigenvalues up to ``rtol`` x the largest (round-off, including the negative ones) are
    left out, so near-singular gramians do not break the balancing.  ``rtol=None`` keeps
    all ``n`` columns, the negative eigenvalues clipped to 0 (zero columns).
    """
    import scipy.linalg as sla
    if BB.shape[1] == 0 or A.shape[0] == 0:
        return np.zeros((A.shape[0], 0))
    P = sla.solve_continuous_lyapunov(A, -BB @ BB.T)
    P = 0.5 * (P + P.T)
    s, U = np.linalg.eigh(P)
    if rtol is None:
        return U * np.sqrt(np.clip(s, 0, None))[None, :]
    s_max = float(s.max()) if s.size else 0.0
    keep = s > rtol * max(s_max, 0.0)
    return U[:, keep] * np.sqrt(s[keep])


def _balancing(Lc: np.ndarray, Lo: np.ndarray, order: int, rel_floor: float):
    """Square-root balancing projection from gramian factors (SLICOT AB09AX, job 'B').

    SVD ``Lo^T Lc = U S V^T``; the Hankel singular values are ``S``, the numerically
    minimal order ``nmin`` counts those above ``rel_floor`` x the largest.  With
    ``r = min(order, nmin)``: ``T = Lc V_r S_r^-1/2``, ``W = Lo U_r S_r^-1/2``
    (``W^T T = I_r``); ``x_b = W^T x`` are the ``r`` leading balanced states.

    Returns ``(T, W, hsv, nmin)``.
    """
    n = Lc.shape[0]
    if Lc.shape[1] == 0 or Lo.shape[1] == 0:
        return np.zeros((n, 0)), np.zeros((n, 0)), np.zeros(0), 0
    U, hsv, Vt = np.linalg.svd(Lo.T @ Lc, full_matrices=False)
    nmin = int(np.sum(hsv > rel_floor * hsv[0]))
    r = min(order, nmin)
    sr = 1.0 / np.sqrt(hsv[:r])
    return Lc @ Vt[:r].T * sr, Lo @ U[:, :r] * sr, hsv, nmin


def _weighted_factors(A, Bsel, C, Wi, Wo):
    """Gramian factors of ``(A, Bsel, C)``, frequency weighted after Enns.

    Controllability: (1,1) block of the gramian of ``G W_i``; observability: (1,1) block
    of the gramian of ``W_o G``; a weight ``None`` is the identity (plain gramians).
    """
    n = A.shape[0]
    if Wi is None:
        Lc = _gramian_factor(A, Bsel)
    else:
        Ai, Bi, Ci, Di = Wi
        ni = Ai.shape[0]
        Aa = np.block([[A, Bsel @ Ci], [np.zeros((ni, n)), Ai]])
        Lc = _gramian_factor(Aa, np.vstack([Bsel @ Di, Bi]))[:n]
    if Wo is None:
        Lo = _gramian_factor(A.T, C.T)
    else:
        Ao, Bo, Co, Do = Wo
        no = Ao.shape[0]
        Aa = np.block([[A, np.zeros((n, no))], [Bo @ C, Ao]])
        Lo = _gramian_factor(Aa.T, np.hstack([Do @ C, Co]).T)[:n]
    return Lc, Lo


# ====================================================================== truncation
def _bt_inputs(model: NamedStateSpace, inputs: str) -> np.ndarray:
    if inputs == 'u':
        return model.B
    if inputs == 'w':
        return model.N
    if inputs == 'uw':
        return np.hstack([model.B, model.N])
    raise ValueError(f"inputs must be 'u', 'w' or 'uw', got {inputs!r}")


def _balanced_truncation(model, order, method, inputs, Wi, Wo, hsv_kind, unstable,
                         slow_tol, params, t0, extra_notes=()):
    """Split slow modes, balance and truncate the stable part, recombine, report."""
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
    Bsel = {'u': Bs, 'w': Ns, 'uw': np.hstack([Bs, Ns])}[inputs]
    Lc, Lo = _weighted_factors(As, Bsel, Cs, Wi, Wo)
    T, W, hsv, nmin = _balancing(Lc, Lo, r_stable, max(As.shape[0], 1) * np.finfo(float).eps)
    r = T.shape[1]
    if r < r_stable:
        notes.append(f'order capped at {r}: the stable part has only {nmin} Hankel singular '
                     'values above n*eps*sigma_1 (numerically minimal order)')
    red = (W.T @ As @ T, W.T @ Bs, W.T @ Ns, Cs @ T)
    names = [f'{method}_{i + 1}' for i in range(r)]
    Ar, Br, Nr, Cr, names = _combine(model, red, sp, unstable == 'keep', names)
    reduced = _assemble(model, Ar, Br, Nr, Cr, model.D, model.M, names)
    bound = {}
    if hsv.size:
        bound = {'kind': hsv_kind, 'lower': float(hsv[r]) if r < hsv.size else 0.0,
                 'upper': float(2.0 * np.sum(hsv[r:]))}
    notes.append('truncation: the DC gain is not preserved')
    report = ReductionReport(
        method=method, original_order=model.n_states, reduced_order=reduced.n_states,
        requested_order=order, parameters=params,
        slow_modes=_slow_info(sp, unstable, n_keep_slow), hsv=[float(h) for h in hsv],
        error_bound=bound, runtime_s=time.perf_counter() - t0, stable=_is_stable(reduced),
        notes=notes)
    return _finish(model, reduced, report)


def reduce_bt(model: NamedStateSpace, order: int, inputs: str = 'u', *,
              unstable: str = 'keep', slow_tol: float = 1e-3):
    """Balanced truncation (square-root method), Sections 8.1.4-8.1.5 and 8.3.3.

    The stable part ``(A_s, B_s, C_s)`` (after
    :func:`~rail_core.reduction.split_slow_modes`) is balanced from its controllability
    gramian (eq. 8.5) and observability gramian (eq. 8.6) and the states with the smallest
    Hankel singular values ``sigma_i = sqrt(lambda_i(P Q))`` are truncated; this is SLICOT
    ``AB09AD`` (``job='B'``) / Matlab ``balred(..., 'Truncate')`` but with the projection
    kept, so that the inputs not used for balancing (``N`` when ``inputs='u'``) are
    projected onto the same reduced states.  Glover's bound holds for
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
        See :func:`~rail_core.reduction.split_slow_modes`.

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
    return _balanced_truncation(model, order, 'bt', inputs, None, None, 'hankel', unstable,
                                slow_tol, {'inputs': inputs, 'unstable': unstable,
                                           'slow_tol': slow_tol}, t0)


# ====================================================================== weighted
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


def _infer_inputs(model: NamedStateSpace, input_weight) -> str:
    """The model inputs an input weight feeds, from its number of outputs."""
    if input_weight is None:
        return 'u'
    k = _as_weight(input_weight, -1, 'any')[3].shape[0]
    if k == model.n_inputs + model.n_disturbances and model.n_disturbances:
        return 'uw'
    if k == model.n_disturbances and k != model.n_inputs:
        return 'w'
    return 'u'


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
        inputs = _infer_inputs(model, input_weight)
    Bfull = _bt_inputs(model, inputs)
    Wi = _as_weight(input_weight, Bfull.shape[1], 'input')
    Wo = _as_weight(output_weight, model.n_outputs, 'output')
    params = {'inputs': inputs, 'unstable': unstable, 'slow_tol': slow_tol,
              'input_weight_states': 0 if Wi is None else Wi[0].shape[0],
              'output_weight_states': 0 if Wo is None else Wo[0].shape[0],
              'input_weight': 'identity' if Wi is None else 'given',
              'output_weight': 'identity' if Wo is None else 'given'}
    notes = ['Enns: stability of the reduced model is not guaranteed with two-sided weights']
    reduced, report = _balanced_truncation(model, order, 'fwbt', inputs, Wi, Wo,
                                           'weighted-hankel', unstable, slow_tol, params, t0,
                                           notes)
    if Wi is None and Wo is None:
        report.error_bound['kind'] = 'hankel'
    else:
        report.error_bound = {'kind': 'weighted-hankel (no a-priori bound for Enns)',
                              'sigma_r_plus_1': report.error_bound.get('lower')}
    return reduced, report


# ====================================================================== residualisation
def _residualize(A, G, C, Dg, T1, Ti1):
    """Residualise the states outside ``T1`` (``x_2' = 0``): ``(Ar, Gr, Cr, Dr)``.

    ``T1`` (n x r) and ``Ti1`` (r x n, ``Ti1 T1 = I``) span the kept balanced states;
    ``T2`` spanning ``null(Ti1)`` completes them to a similarity transform, so that the
    residualisation covers the weak balanced states and the non-minimal part alike and
    the DC gain of every channel is exact.
    """
    import scipy.linalg as sla
    r = T1.shape[1]
    T = np.hstack([T1, sla.null_space(Ti1)])
    Ti = np.linalg.solve(T, np.eye(T.shape[0]))
    Ab, Gb, Cb = Ti @ A @ T, Ti @ G, C @ T
    if r == A.shape[0]:
        return Ab, Gb, Cb, Dg
    A11, A12, A21, A22 = Ab[:r, :r], Ab[:r, r:], Ab[r:, :r], Ab[r:, r:]
    X = np.linalg.solve(A22, np.hstack([A21, Gb[r:]]))
    return (A11 - A12 @ X[:, :r], Gb[:r] - A12 @ X[:, r:], Cb[:, :r] - Cb[:, r:] @ X[:, :r],
            Dg - Cb[:, r:] @ X[:, r:])


def balanced_residualization(model: NamedStateSpace, order: int, input_scale, output_scale,
                             hsv_rtol: float = 1e-10):
    """Balanced singular-perturbation approximation (Fernando & Nicholson; Liu & Anderson).

    Gramians of ``(A, [B N] diag(input_scale), diag(output_scale) C)`` of the whole model
    (``A`` must be stable: no slow-mode split); square-root balancing (:func:`_balancing`)
    of the minimal part (Hankel singular values above ``hsv_rtol`` x the largest), then
    the ``order`` leading balanced states are kept and the others RESIDUALISED
    (``x_2' = 0``): the DC gain of every channel is exact -- in particular the
    accelerations keep their zero static gain, which truncation (Section 8.3.1 "State
    Removal") loses.

    Returns ``(reduced, hsv)``: states ``bspa_1..bspa_r`` with ``r = min(order, n_min)``,
    and the ``n_min`` Hankel singular values of the minimal part.
    """
    A, G = model.A, np.hstack([model.B, model.N])
    si = np.asarray(input_scale, float)
    so = np.asarray(output_scale, float)
    Lc = _gramian_factor(A, G * si[None, :], rtol=None)
    Lo = _gramian_factor(A.T, (model.C * so[:, None]).T, rtol=None)
    T1, W1, hsv, nmin = _balancing(Lc, Lo, int(order), hsv_rtol)
    Ar, Gr, Cr, Dr = _residualize(A, G, model.C, np.hstack([model.D, model.M]), T1, W1.T)
    m = model.n_inputs
    red = NamedStateSpace.build(
        Ar, Gr[:, :m], Gr[:, m:], Cr, Dr[:, :m], Dr[:, m:],
        state_names=[f'bspa_{i + 1}' for i in range(T1.shape[1])],
        input_names=model.input_names, input_units=model.input_units,
        disturbance_names=model.disturbance_names,
        disturbance_units=model.disturbance_units, output_names=model.output_names,
        output_units=model.output_units, meta=dict(model.meta))
    return red, hsv[:nmin]
