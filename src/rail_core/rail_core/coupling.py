"""Coupling between actuators and outputs: gains, RGA, pairing, decoupling (thesis Chapter 7).

=========================  =====================================================================
:func:`rga`                relative gain array, eq. 7.1 (square) and eq. 7.2 (pseudo-inverse)
:func:`relative_gains`     ``|G_ik| / |G_kk|``, eq. 7.5 (gain quotients of Figures 7.3-7.6)
:func:`plant`              the 4 x 4 plant from the actuator forces u to 4 accelerations or
                           4 deflections (Section 7.2)
:func:`rga_at`             RGA of that plant at 0, 1, 5, 10, 40 Hz (Section 7.2.2)
:func:`pairing_analysis`   the two pairing rules of Section 7.1.2 over all permutations
:func:`decouple`           constant weights W1, W2 of eq. 7.3 (Section 7.3)
:func:`decoupling_study`   RGA of the decoupled plant beside the decoupling frequency
:func:`frequency_response` any input-output pair, optionally comfort weighted
:func:`plot_gains`         Figures 7.1-7.6 style gain and relative-gain plots
=========================  =====================================================================

Conventions.  Matrices are indexed ``G[output, input]`` (``y = G u``).  The thesis writes
``G_ik`` for "input i to output k"; eq. 7.5 divides the gain from every actuator to
output ``k`` by the gain from actuator ``k`` (the one at the same position), so
:func:`relative_gains` returns ``R[k, i] = |G[k, i]| / |G[k, k]|`` (same layout as ``G``).

Useful facts the functions rely on and the tests check: the RGA is invariant to diagonal
input/output scaling (``RGA(D1 G D2) = RGA(G)``), hence to a scalar comfort weighting of
all accelerations, and it is permutation-equivariant (``RGA(P1 G P2) = P1 RGA(G) P2``).

Model: OUR vehicle (:mod:`rail_core.model.vehicle`, Manchester Benchmark Vehicle 1 extended), not
the thesis's Bombardier coach, so the numbers differ from eq. 7.6-7.21.
"""
from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from rail_core.comfort import get_filter
from rail_core.plotting import FREQUENCY_LABEL, Curve, Panel, figure
from rail_core.signals import ACC_CHANNELS as ACC_OUTPUTS
from rail_core.signals import DEFL_CHANNELS as DEFL_OUTPUTS
from rail_core.statespace import NamedStateSpace

__all__ = ['ACC_OUTPUTS', 'DEFL_OUTPUTS', 'DEFAULT_FREQS_HZ', 'DECOUPLING_METHODS',
           'MODAL_PATTERNS', 'MODAL_NAMES',
           'rga', 'relative_gains', 'plant', 'plant_response', 'RgaPoint', 'rga_at',
           'pairing_analysis', 'Decoupler', 'decouple', 'decoupling_study',
           'frequency_response', 'plot_gains', 'format_complex']

DEFAULT_FREQS_HZ = (0.0, 1.0, 5.0, 10.0, 40.0)
DECOUPLING_METHODS = ('inverse', 'swap', 'W1G=P', 'GW2=P', 'modal')
#: Columns: bounce, pitch, roll, warp patterns over (front right, front left, rear right,
#: rear left); H / 2 is orthogonal.
MODAL_PATTERNS = np.array([[1.0, 1.0, -1.0, -1.0],
                           [1.0, 1.0, 1.0, 1.0],
                           [1.0, -1.0, -1.0, 1.0],
                           [1.0, -1.0, 1.0, -1.0]])
MODAL_NAMES = ('bounce', 'pitch', 'roll', 'warp')
#: ``||G(0)|| / ||G(1 Hz)||`` below this: the DC gain is zero up to round-off.
STRUCTURAL_ZERO_RATIO = 1e-8
#: condition number above which a plant matrix is called ill-conditioned.
ILL_CONDITIONED = 1e6


# ------------------------------------------------------------------------------------
# RGA and relative gains
# ------------------------------------------------------------------------------------


def _as_stack(name: str, G) -> np.ndarray:
    G = np.asarray(G)
    if G.dtype == object:
        raise ValueError(f'{name} must be a numeric matrix')
    if G.ndim < 2:
        raise ValueError(f'{name} must be a matrix (at least 2-D), got {G.ndim} dimension(s)')
    if 0 in G.shape[-2:]:
        raise ValueError(f'{name} must not be empty, got shape {G.shape}')
    if not np.all(np.isfinite(G)):
        raise ValueError(f'{name} contains non-finite values')
    return G.astype(complex) if np.iscomplexobj(G) else G.astype(float)


def rga(G, method: str = 'auto') -> np.ndarray:
    """Relative gain array (thesis eq. 7.1, 7.2).

    .. math::

        \\mathrm{RGA}(G) = G \\circ (G^{-1})^T \\quad (7.1), \\qquad
        \\mathrm{RGA}(G) = G \\circ (G^{\\dagger})^T \\quad (7.2)

    with ``∘`` the element-wise product and ``T`` the plain (not conjugate) transpose.

    Parameters
    ----------
    G : array_like, shape (..., p, m)
        Real or complex gain matrix, or a stack of them (e.g. ``(n_f, p, m)``).
    method : 'auto' | 'inv' | 'pinv'
        ``auto`` uses eq. 7.1 for square and eq. 7.2 (Moore-Penrose) for non-square matrices.

    Returns
    -------
    ndarray, same shape as ``G``
        Rows and columns of a square RGA sum to 1.

    Raises
    ------
    ValueError
        Non-finite or empty input, unknown method, or a singular square matrix with
        ``method='inv'``/``'auto'`` (use ``method='pinv'`` for eq. 7.2).

    Examples
    --------
    >>> rga([[1.0, 0.5], [0.5, 1.0]]).round(4)
    array([[ 1.3333, -0.3333],
           [-0.3333,  1.3333]])
    """
    G = _as_stack('G', G)
    if method not in ('auto', 'inv', 'pinv'):
        raise ValueError(f"method must be 'auto', 'inv' or 'pinv', got {method!r}")
    square = G.shape[-1] == G.shape[-2]
    if method == 'inv' and not square:
        raise ValueError(f'eq. 7.1 needs a square matrix, got {G.shape[-2:]}; use pinv')
    if method == 'pinv' or not square:
        Ginv = np.linalg.pinv(G)
    else:
        cond = np.linalg.cond(G)
        if np.any(~np.isfinite(cond)) or np.any(cond > 1.0 / np.finfo(float).eps):
            raise ValueError(f'G is singular (condition number {np.max(cond):.3g}): eq. 7.1 '
                             "does not apply; use method='pinv' (eq. 7.2)")
        Ginv = np.linalg.inv(G)
    return G * np.swapaxes(Ginv, -1, -2)


def relative_gains(G) -> np.ndarray:
    """Gain quotients of thesis eq. 7.5, ``R[k, i] = |G[k, i]| / |G[k, k]|``.

    Row ``k`` is output ``k``; the denominator is the gain from the paired (same position)
    actuator ``k``, so the diagonal is 1.  ``G`` may be a stack ``(..., n, n)``.
    A zero diagonal gain gives ``inf`` (``nan`` for 0/0) in that row.
    """
    G = _as_stack('G', G)
    if G.shape[-1] != G.shape[-2]:
        raise ValueError(f'relative gains need a square G (one paired input per output), '
                         f'got {G.shape[-2:]}')
    mag = np.abs(G)
    diag = np.diagonal(mag, axis1=-2, axis2=-1)[..., :, None]
    with np.errstate(divide='ignore', invalid='ignore'):
        return mag / diag


def format_complex(z: complex, digits: int = 3, atol: float = 1e-9) -> str:
    """Compact ``a+bj`` with ``digits`` significant figures (``'1.37-1.09j'``); parts
    smaller than ``atol`` in magnitude (round-off) print as 0."""
    z = complex(z)
    z = complex(0.0 if abs(z.real) < atol else z.real, 0.0 if abs(z.imag) < atol else z.imag)
    re, im = float(f'{z.real:.{digits}g}'), float(f'{z.imag:.{digits}g}')
    if im == 0.0:
        return f'{re:.{digits}g}'
    return f'{re:.{digits}g}{im:+.{digits}g}j'


# ------------------------------------------------------------------------------------
# The plant
# ------------------------------------------------------------------------------------


def _output_set(outputs) -> tuple[str, ...]:
    if isinstance(outputs, str):
        if outputs == 'acc':
            return ACC_OUTPUTS
        if outputs == 'defl':
            return DEFL_OUTPUTS
        raise ValueError(f"outputs must be 'acc', 'defl' or a sequence of output names, "
                         f'got {outputs!r}')
    outs = tuple(str(o) for o in outputs)
    if not outs:
        raise ValueError('outputs is empty')
    return outs


def _reachable_states(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """States structurally reachable from the columns of B (graph of A's sparsity).

    The other states stay exactly zero from zero initial state, so dropping them is exact;
    :func:`plant` drops them, which removes the Appendix-B track integrators (singular at
    s = 0) from the u-plant.
    """
    reach = np.any(B != 0, axis=1)
    adj = A != 0
    while True:
        new = reach | np.any(adj[:, reach], axis=1)
        if np.array_equal(new, reach):
            return reach
        reach = new


def plant(model: NamedStateSpace, outputs='acc') -> NamedStateSpace:
    """The plant from the actuator forces ``u`` to ``outputs`` (Section 7.2).

    ``outputs`` is ``'acc'`` (:data:`ACC_OUTPUTS`), ``'defl'`` (:data:`DEFL_OUTPUTS`) or a
    sequence of output names.  Disturbances are dropped and states not reachable from ``u``
    removed (exact), so ``G(0)`` exists also for the Appendix-B form.
    """
    if not isinstance(model, NamedStateSpace):
        raise TypeError(f'model must be a NamedStateSpace, got {type(model).__name__}')
    if model.n_inputs == 0:
        raise ValueError('model has no control inputs u')
    outs = _output_set(outputs)
    sub = model.select(outputs=outs, disturbances=[])
    keep = _reachable_states(sub.A, sub.B)
    if not np.all(keep):
        idx = np.flatnonzero(keep)
        sub = dataclasses.replace(sub, A=sub.A[np.ix_(idx, idx)], B=sub.B[idx], N=sub.N[idx],
                                  C=sub.C[:, idx],
                                  state_names=tuple(sub.state_names[i] for i in idx))
    return sub


def _comfort_response(freq_hz) -> np.ndarray:
    """The thesis comfort filter H_C,z (eq. 2.2, 2.4, 2.5) at ``freq_hz``."""
    return np.asarray(get_filter('thesis-z').response(np.asarray(freq_hz, float)), complex)


def _check_freqs(name: str, freqs_hz, allow_zero: bool = True) -> np.ndarray:
    f = np.atleast_1d(np.asarray(freqs_hz, dtype=float))
    if f.ndim != 1 or f.size == 0:
        raise ValueError(f'{name} must be a non-empty 1-D sequence of frequencies')
    if not np.all(np.isfinite(f)):
        raise ValueError(f'{name} contains non-finite values')
    if np.any(f < 0) or (not allow_zero and np.any(f == 0)):
        raise ValueError(f'{name} must be {">= 0" if allow_zero else "> 0"} Hz, got {f.tolist()}')
    return f


def _check_weightable(model: NamedStateSpace, outs: Sequence[str]) -> None:
    bad = [o for o, u in zip(outs, (model.output_units[i] for i in model.output_index(outs)))
           if u != 'm/s^2']
    if bad:
        raise ValueError(f'comfort weighting applies to accelerations (m/s^2) only, not {bad}')


def plant_response(model: NamedStateSpace, freqs_hz, outputs='acc',
                   comfort_weighted: bool = False) -> np.ndarray:
    """``G(j 2 pi f)`` of :func:`plant`, shape ``(n_f, n_out, 4)``.

    ``comfort_weighted`` multiplies every (acceleration) output by the thesis comfort filter
    ``H_C,z`` (eq. 2.2, 2.4, 2.5); a scalar weighting leaves the RGA unchanged.
    """
    f = _check_freqs('freqs_hz', freqs_hz)
    outs = _output_set(outputs)
    if comfort_weighted:
        _check_weightable(model, outs)
    G = plant(model, outs).freqresp(f)
    if comfort_weighted:
        G = G * _comfort_response(f)[:, None, None]
    return G


# ------------------------------------------------------------------------------------
# RGA at frequencies
# ------------------------------------------------------------------------------------


@dataclasses.dataclass
class RgaPoint:
    """RGA of the plant at one frequency.

    Attributes
    ----------
    freq_hz : float
    G : ndarray (n, n) complex
        The plant's frequency response (comfort weighted if asked) at ``freq_hz``.
    rga : ndarray (n, n) complex
        RGA used for the analysis.  For accelerations at 0 Hz this is the limit
        ``lim_{w->0} RGA(G(jw))`` (see ``source``), because ``G_acc(0) = 0``.
    cond : float
        2-norm condition number of the matrix the RGA was computed from.
    ill_conditioned : bool
        ``cond > ILL_CONDITIONED`` or the literal gain is zero up to round-off.
    source : str
        How ``rga`` was obtained (``'G(jw)'``, ``'limit via disp_* DC gain'`` ...).
    note : str
        Human-readable remark (empty when nothing to say).
    literal_rga, literal_cond : ndarray or None, float or None
        For the acceleration DC case: RGA and condition number of the literal ``G(0)``,
        which is round-off and reported only to show it is meaningless.
    """
    freq_hz: float
    G: np.ndarray
    rga: np.ndarray
    cond: float
    ill_conditioned: bool
    source: str
    note: str = ''
    literal_rga: np.ndarray | None = None
    literal_cond: float | None = None
    output_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        d = dict(freq_hz=self.freq_hz, cond=self.cond, ill_conditioned=self.ill_conditioned,
                 source=self.source, note=self.note,
                 rga_re=self.rga.real, rga_im=self.rga.imag,
                 rga_max_abs=float(np.max(np.abs(self.rga))),
                 G_re=self.G.real, G_im=self.G.imag,
                 output_names=list(self.output_names), input_names=list(self.input_names))
        if self.literal_rga is not None:
            d.update(literal_rga_re=self.literal_rga.real, literal_rga_im=self.literal_rga.imag,
                     literal_cond=self.literal_cond)
        return d


def _safe_rga(G: np.ndarray) -> tuple[np.ndarray, float]:
    cond = float(np.linalg.cond(G))
    if not math.isfinite(cond) or cond > 1.0 / np.finfo(float).eps:
        return rga(G, method='pinv'), cond
    return rga(G), cond


def rga_at(model: NamedStateSpace, freqs_hz=DEFAULT_FREQS_HZ, outputs='acc',
           comfort_weighted: bool = False) -> list[RgaPoint]:
    """RGA of the 4 x 4 plant u -> accelerations or deflections (thesis Section 7.2.2).

    Parameters
    ----------
    model : NamedStateSpace
        The vehicle (:func:`rail_core.model.vehicle.build_vehicle_model`), with the actuator
        inputs and the chosen outputs.
    freqs_hz : sequence of float
        Default 0, 1, 5, 10, 40 Hz (eq. 7.6-7.14).
    outputs : 'acc' | 'defl' | sequence of names
    comfort_weighted : bool
        Weight accelerations with ``H_C,z``; this changes ``G`` but not the RGA.

    Returns
    -------
    list of RgaPoint
        One per frequency, in the given order.

    Notes
    -----
    0 Hz with accelerations: a force between car body and bogie gives a static
    *displacement*, so ``G_acc(s) = s^2 G_disp(s)`` and ``G_acc(0) = 0``: the literal DC gain
    is round-off (``~1e-16`` against ``~1e-4`` at 1 Hz) and its RGA is noise.  Because the
    RGA is invariant to the scalar ``s^2``, ``lim_{w->0} RGA(G_acc(jw)) = RGA(G_disp(0))``,
    computed from the ``disp_<pos>`` outputs when the model has them (our vehicle model
    does), otherwise from ``G_acc`` at 1e-3 Hz.  Both the limit (used for pairing rule 2)
    and the literal value (flagged) are returned.
    """
    f = _check_freqs('freqs_hz', freqs_hz)
    outs = _output_set(outputs)
    if model.n_inputs != len(outs):
        raise ValueError(f'the RGA needs a square plant: {len(outs)} outputs but '
                         f'{model.n_inputs} inputs')
    G = plant_response(model, f, outs, comfort_weighted)
    is_acc = all(model.output_units[i] == 'm/s^2' for i in model.output_index(outs))
    g_ref = None
    points = []
    for fk, Gk in zip(f, G):
        if fk == 0.0 and is_acc:
            if g_ref is None:
                g_ref = float(np.linalg.norm(plant(model, outs).freqresp([1.0])[0], 2))
            lit_norm = float(np.linalg.norm(Gk, 2))
            structural_zero = lit_norm <= STRUCTURAL_ZERO_RATIO * g_ref
            lit_rga, lit_cond = _safe_rga(Gk) if lit_norm > 0 else (None, math.inf)
            disp = [o.replace('acc_', 'disp_', 1) for o in outs]
            if all(d in model.output_names for d in disp):
                Glim = plant(model, disp).freqresp([0.0])[0]
                source = 'limit w->0: RGA(G_disp(0)), disp_* = car-body displacement'
            else:
                Glim = plant(model, outs).freqresp([1e-3])[0]
                source = 'limit w->0: RGA(G_acc(j 2 pi 1e-3))'
            lim_rga, lim_cond = _safe_rga(Glim)
            note = (f'G_acc(0) = 0 structurally (s^2 factor): ||G(0)|| = {lit_norm:.2g} vs '
                    f'{g_ref:.2g} at 1 Hz, literal cond {lit_cond:.3g} is of round-off; '
                    f'RGA taken as the w->0 limit (cond {lim_cond:.3g})'
                    if structural_zero else
                    f'literal G(0) used is nonzero (||G(0)|| = {lit_norm:.2g}); limit shown')
            points.append(RgaPoint(float(fk), Gk, lim_rga, lim_cond,
                                   structural_zero or lim_cond > ILL_CONDITIONED, source, note,
                                   lit_rga, lit_cond, outs, model.input_names))
            continue
        R, cond = _safe_rga(Gk)
        ill = cond > ILL_CONDITIONED
        note = (f'ill-conditioned (cond {cond:.3g}): RGA elements are sensitive to model error'
                if ill else '')
        points.append(RgaPoint(float(fk), Gk, R, cond, ill, 'G(jw)', note, None, None,
                               outs, model.input_names))
    return points


# ------------------------------------------------------------------------------------
# Pairing (Section 7.1.2)
# ------------------------------------------------------------------------------------


def _rga_mapping(rga_by_freq) -> tuple[dict[float, np.ndarray], tuple, tuple]:
    onames, inames = (), ()
    if isinstance(rga_by_freq, Mapping):
        items = [(float(k), np.asarray(v)) for k, v in rga_by_freq.items()]
    else:
        items = []
        for p in rga_by_freq:
            if not isinstance(p, RgaPoint):
                raise TypeError('rga_by_freq must be a mapping {freq_hz: RGA} or a sequence '
                                f'of RgaPoint, got an element of type {type(p).__name__}')
            items.append((p.freq_hz, p.rga))
            onames, inames = p.output_names, p.input_names
    if not items:
        raise ValueError('rga_by_freq is empty')
    out = {}
    n = None
    for f, R in items:
        R = _as_stack(f'RGA at {f:g} Hz', R)
        if R.ndim != 2 or R.shape[0] != R.shape[1]:
            raise ValueError(f'RGA at {f:g} Hz must be a square matrix, got shape {R.shape}')
        if n is not None and R.shape[0] != n:
            raise ValueError(f'RGA at {f:g} Hz is {R.shape[0]}x{R.shape[0]}, others {n}x{n}')
        n = R.shape[0]
        out[f] = R.astype(complex)
    if n > 8:
        raise ValueError(f'pairing over all permutations is limited to 8x8, got {n}x{n}')
    return out, onames, inames


def _lookup(table: dict[float, np.ndarray], f: float, what: str) -> np.ndarray:
    for k, v in table.items():
        if math.isclose(k, f, rel_tol=1e-9, abs_tol=1e-12):
            return v
    raise ValueError(f'rga_by_freq has no entry at {f:g} Hz, needed for {what}; it has '
                     f'{sorted(table)} Hz')


def _pairing_verdict(entries, accepted, best, identity, intermediate, crossover_hz,
                     tol) -> str:
    """The sentence of :func:`pairing_analysis`: which pairing works, or why none does."""

    def name(e):
        return ', '.join(e['pairs'])

    if accepted:
        e = accepted[0]
        verdict = (f"pairing [{name(e)}] satisfies both rules at wc = {crossover_hz:g} Hz: "
                   f"max |lambda-1| = {e['max_dev']:.3g} <= {tol:g} and the DC diagonal is "
                   f"non-negative (min {e['dc_min']:.3g})")
        worse = {f: d for f, d in intermediate.items() if d > tol}
        if worse:
            verdict += ('; but at ' + ', '.join(f'{f:g} Hz (max |lambda-1| = {d:.3g})'
                                                for f, d in worse.items())
                        + ' it does not hold: check intermediate frequencies (cf. eq. 7.14)')
        if len(accepted) > 1:
            verdict += f'; {len(accepted)} pairings pass in all'
    else:
        reasons = []
        n1 = sum(e['rule1'] for e in entries)
        n2 = sum(e['rule2'] for e in entries)
        if n1 == 0:
            reasons.append(f"rule 1 fails for every pairing: the closest to 1 at "
                           f"{crossover_hz:g} Hz is [{name(best)}] with max |lambda-1| = "
                           f"{best['max_dev']:.3g} > {tol:g}")
        else:
            r1 = [e for e in entries if e['rule1']]
            reasons.append(f'{n1} pairing(s) meet rule 1 but all of them have a negative DC '
                           f"RGA element (best [{name(r1[0])}]: min {r1[0]['dc_min']:.3g})")
        if not identity['rule2']:
            reasons.append(f"the natural (same-position) pairing has a negative DC element "
                           f"(min {identity['dc_min']:.3g})")
        if n2 == 0:
            reasons.append('rule 2 fails for every pairing')
        verdict = 'no pairing satisfies both rules: ' + '; '.join(reasons)
    return verdict


def pairing_analysis(rga_by_freq, crossover_hz: float, tol: float = 0.5,
                     output_names: Sequence[str] | None = None,
                     input_names: Sequence[str] | None = None) -> dict:
    """Input-output pairing by the two RGA rules of thesis Section 7.1.2.

    1. Pair so that the paired elements of ``RGA(G(j wc))`` are as close to ``1 + 0j`` as
       possible; here "close" means ``max |lambda - 1| <= tol`` over the pairs.
    2. Avoid pairings whose elements of ``RGA(G(0))`` are negative (``Re lambda < 0``).

    All ``n!`` pairings (24 for 4 x 4) are scored.

    Parameters
    ----------
    rga_by_freq : mapping {freq_hz: RGA matrix} or list of :class:`RgaPoint`
        Must contain 0 Hz and ``crossover_hz``; other frequencies are used for the
        intermediate-frequency check (the warning of the thesis after eq. 7.14).
    crossover_hz : float
        Intended bandwidth ``wc / 2 pi`` of the controlled system.
    tol : float
        Rule-1 acceptance threshold on ``max |lambda_i,sigma(i) - 1|``.

    Returns
    -------
    dict
        ``pairings`` (all, best first by the RGA number ``sum |lambda - 1|`` at wc), each
        with ``pairing`` (``sigma[i]`` = input paired with output ``i``), ``pairs`` (names),
        ``diag_at_crossover``, ``max_dev``, ``rga_number``, ``dc_diag``, ``rule1``,
        ``rule2``; ``accepted`` (those meeting both rules), ``best``, ``identity``,
        ``intermediate`` (max deviation of the chosen pairing at every frequency) and a
        ``verdict`` sentence stating which pairing works, or why none does.
    """
    if not (isinstance(crossover_hz, (int, float)) and math.isfinite(crossover_hz)
            and crossover_hz > 0):
        raise ValueError(f'crossover_hz must be a positive frequency, got {crossover_hz!r}')
    if not (math.isfinite(tol) and tol > 0):
        raise ValueError(f'tol must be positive, got {tol!r}')
    table, on, inn = _rga_mapping(rga_by_freq)
    Rc = _lookup(table, crossover_hz, 'rule 1 (RGA at the crossover)')
    R0 = _lookup(table, 0.0, 'rule 2 (RGA at steady state)')
    n = Rc.shape[0]
    on = (tuple(output_names) if output_names is not None
          else on or tuple(f'y{i + 1}' for i in range(n)))
    inn = (tuple(input_names) if input_names is not None
           else inn or tuple(f'u{i + 1}' for i in range(n)))
    if len(on) != n or len(inn) != n:
        raise ValueError(f'need {n} output and input names, got {len(on)} and {len(inn)}')
    rows = np.arange(n)
    entries = []
    for perm in itertools.permutations(range(n)):
        sig = np.array(perm)
        lam = Rc[rows, sig]
        dev = np.abs(lam - 1.0)
        dc = R0[rows, sig]
        entries.append(dict(
            pairing=list(perm), pairs=[f'{on[i]}<-{inn[perm[i]]}' for i in range(n)],
            diag_at_crossover=lam, max_dev=float(dev.max()), rga_number=float(dev.sum()),
            dc_diag=dc, dc_min=float(dc.real.min()),
            rule1=bool(dev.max() <= tol), rule2=bool(np.all(dc.real >= 0.0))))
    entries.sort(key=lambda e: (e['rga_number'], e['pairing']))
    accepted = [e for e in entries if e['rule1'] and e['rule2']]
    identity = next(e for e in entries if e['pairing'] == list(range(n)))
    best = entries[0]
    chosen = accepted[0] if accepted else best
    sig = np.array(chosen['pairing'])
    intermediate = {f: float(np.abs(R[rows, sig] - 1.0).max()) for f, R in sorted(table.items())
                    if f > 0}
    verdict = _pairing_verdict(entries, accepted, best, identity, intermediate,
                               crossover_hz, tol)
    return dict(crossover_hz=float(crossover_hz), tol=tol, n_pairings=len(entries),
                pairings=entries, accepted=accepted, best=best, identity=identity,
                chosen=chosen, intermediate=intermediate, verdict=verdict,
                output_names=list(on), input_names=list(inn))


# ------------------------------------------------------------------------------------
# Decoupling (Section 7.3)
# ------------------------------------------------------------------------------------


@dataclasses.dataclass
class Decoupler:
    """Constant weights of thesis eq. 7.3, ``G~(s) = W2 G(s) W1``.

    ``W1`` weights the inputs (``u = W1 u~``), ``W2`` the outputs (``y~ = W2 y``); the
    decoupled controller in the original variables is eq. 7.4, ``u = -W1 F W2 y``.
    """
    method: str
    W1: np.ndarray
    W2: np.ndarray
    P: np.ndarray
    real: bool
    freq_hz: float | None = None

    def apply(self, G) -> np.ndarray:
        """``W2 G W1`` for one matrix or a stack ``(..., n, n)``."""
        G = _as_stack('G', G)
        n = self.W1.shape[0]
        if G.shape[-2:] != (n, n):
            raise ValueError(f'G must be {n}x{n} (the decoupled plant), got {G.shape[-2:]}')
        return self.W2 @ G @ self.W1


def _align_columns(G0: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Real X with ``G0 X ~ diag(target_k e^{j theta_k})`` (ALIGN, Kouvaritakis 1974).

    Column by column: minimise ``||G0 x - d e^{j theta} e_k||`` over real ``x`` and the
    free phase ``theta``; for fixed theta it is a real least-squares problem, the optimal
    theta is the smallest eigenvector of a 2 x 2 quadratic form.
    """
    n = G0.shape[0]
    Gr = np.vstack([G0.real, G0.imag])            # (2n, n)
    proj = np.eye(2 * n) - Gr @ np.linalg.pinv(Gr)
    X = np.zeros((n, n))
    for k in range(n):
        u = np.zeros(2 * n)
        v = np.zeros(2 * n)
        u[k], v[n + k] = 1.0, 1.0
        Q = np.array([[u @ proj @ u, u @ proj @ v], [v @ proj @ u, v @ proj @ v]])
        w, V = np.linalg.eigh(Q)
        c, s = V[:, 0]
        b = target[k] * (c * u + s * v)
        x = np.linalg.lstsq(Gr, b, rcond=None)[0]
        # the sign of the eigenvector is free: choose the one giving a positive real diagonal
        if (G0[k] @ x).real < 0:
            x = -x
        X[:, k] = x
    return X


def decouple(G_at_w0, method: str = 'inverse', real: bool = False,
             freq_hz: float | None = None) -> Decoupler:
    """Constant decoupling weights at one frequency (thesis Section 7.3, eq. 7.3).

    Parameters
    ----------
    G_at_w0 : array_like (n, n)
        The plant ``G(j w0)`` at the decoupling frequency (invertible).
    method : 'inverse' | 'swap' | 'W1G=P' | 'GW2=P' | 'modal'
        ``inverse``: ``W1 = G(jw0)^-1, W2 = I`` (input weighting, eq. 7.15/7.16);
        ``swap``: ``W1 = I, W2 = G(jw0)^-1`` (output weighting, eq. 7.17-7.19);
        ``W1G=P``: input weight with ``G~(jw0) = P``, i.e. ``W1 = G^-1 P``, ``W2 = I``;
        ``GW2=P``: output weight with ``G~(jw0) = P``, i.e. ``W2 = P G^-1``, ``W1 = I``;
        ``P = diag(diag(G(jw0)))``, "a diagonal matrix with the diagonal elements of G on
        its diagonal" (thesis, after eq. 7.19, citing Breitholtz 2009).  The thesis writes
        ``W1 G = P`` and ``G W2 = P`` with the products in the other order than eq. 7.3;
        we keep the roles of eq. 7.3 (W1 on the inputs, W2 on the outputs) and the stated
        aim ``G~(jw0) = P``.  Since the RGA is invariant to diagonal scaling, the RGA of
        ``W1G=P`` equals that of ``inverse`` and ``GW2=P`` that of ``swap`` at every
        frequency; they differ in the decoupled gains, not in the interaction.
        ``modal`` (beyond the thesis): the constant real transformation to bounce, pitch,
        roll and warp, ``W1 = H / 2``, ``W2 = H^T / 2`` (:data:`MODAL_PATTERNS`, 4 x 4 in
        the order FR, FL, RR, RL); it does not use ``G(jw0)``.  For a vehicle symmetric
        left/right and front/rear, every ``G(jw)`` commutes with both mirror permutations,
        so this ``H`` diagonalises ``G(jw)`` at *all* frequencies.
    real : bool
        ``False`` (thesis): exact complex weights.  ``True``: the real ALIGN approximation
        (Kouvaritakis), real ``W`` with ``G~(jw0)`` diagonal up to a phase per channel in
        the least-squares sense; for a real ``G(jw0)`` it is the exact inverse.
    freq_hz : float, optional
        Recorded in the result.

    Returns
    -------
    Decoupler
    """
    G0 = _as_stack('G_at_w0', G_at_w0)
    if G0.ndim != 2 or G0.shape[0] != G0.shape[1]:
        raise ValueError(f'G_at_w0 must be a square matrix, got shape {G0.shape}')
    if method not in DECOUPLING_METHODS:
        raise ValueError(f'method must be one of {DECOUPLING_METHODS}, got {method!r}')
    cond = np.linalg.cond(G0)
    if method != 'modal' and (not math.isfinite(cond) or cond > 1.0 / np.finfo(float).eps):
        raise ValueError(f'G_at_w0 is singular (condition number {cond:.3g}): cannot decouple')
    G0 = G0.astype(complex)
    n = G0.shape[0]
    eye = np.eye(n)
    if method == 'modal':
        if n != 4:
            raise ValueError(f"method 'modal' needs the 4 x 4 plant (FR, FL, RR, RL), got {n}x{n}")
        H = MODAL_PATTERNS / 2.0
        return Decoupler(method, H.astype(complex), H.T.astype(complex), eye.astype(complex),
                         True, None if freq_hz is None else float(freq_hz))
    P = np.diag(np.diag(G0)) if method in ('W1G=P', 'GW2=P') else eye.astype(complex)
    input_side = method in ('inverse', 'W1G=P')
    if real:
        target = np.abs(np.diag(P))
        if input_side:
            W = _align_columns(G0, target)
        else:
            W = _align_columns(G0.T, target).T
        W = W.astype(complex)
    else:
        Ginv = np.linalg.inv(G0)
        W = Ginv @ P if input_side else P @ Ginv
    W1, W2 = (W, eye.astype(complex)) if input_side else (eye.astype(complex), W)
    return Decoupler(method, W1, W2, P, bool(real), None if freq_hz is None else float(freq_hz))


def decoupling_study(model: NamedStateSpace, decouple_at_hz: float, method: str = 'inverse',
                     eval_hz: Sequence[float] | None = None, outputs='acc',
                     real: bool = False) -> dict:
    """RGA of the decoupled plant ``W2 G W1`` around the decoupling frequency (Section 7.3).

    ``eval_hz`` defaults to ``f0 - 0.1, f0, f0 + 0.1`` (the thesis evaluates 4.9 Hz for
    decoupling at 5 Hz and 1.9 Hz for 2 Hz), plus 1 Hz and 5 Hz when not already there.
    Returns per frequency the RGA, its distance from identity ``max |RGA - I|`` and the
    smallest real part on the diagonal (negative = positive feedback in that loop).
    """
    if not (isinstance(decouple_at_hz, (int, float)) and math.isfinite(decouple_at_hz)
            and decouple_at_hz > 0):
        raise ValueError(f'decouple_at_hz must be a positive frequency, got {decouple_at_hz!r}')
    f0 = float(decouple_at_hz)
    if eval_hz is None:
        ev = [f0 - 0.1, f0, f0 + 0.1, 1.0, 5.0]
        ev = sorted({round(f, 9) for f in ev if f > 0})
    else:
        ev = _check_freqs('eval_hz', eval_hz).tolist()
    outs = _output_set(outputs)
    G = plant_response(model, [f0] + list(ev), outs)
    dec = decouple(G[0], method, real=real, freq_hz=f0)
    Gt = dec.apply(G[1:])
    rows = []
    n = len(outs)
    for f, Gk in zip(ev, Gt):
        R, cond = _safe_rga(Gk)
        rows.append(dict(freq_hz=float(f), rga=R, cond=cond,
                         dist_from_identity=float(np.abs(R - np.eye(n)).max()),
                         max_abs=float(np.abs(R).max()),
                         min_diag_re=float(np.diag(R).real.min()),
                         offdiag_decoupled_gain=float(np.abs(Gk - np.diag(np.diag(Gk))).max()
                                                      / np.abs(np.diag(Gk)).max())))
    return dict(decouple_at_hz=f0, method=method, real=bool(real), outputs=list(outs),
                W1=dec.W1, W2=dec.W2, P=dec.P, cond_at_w0=float(np.linalg.cond(G[0])),
                at=rows)


# ------------------------------------------------------------------------------------
# Frequency responses and gain plots (Section 7.2.1)
# ------------------------------------------------------------------------------------


def frequency_response(model: NamedStateSpace, output: str, input: str, freqs_hz,
                       comfort_weighted: bool = False) -> np.ndarray:
    """Complex ``G(j 2 pi f)`` from one input (actuator ``u`` or disturbance ``w``) to one
    output; ``comfort_weighted`` applies ``H_C,z`` (acceleration outputs only)."""
    f = _check_freqs('freqs_hz', freqs_hz)
    if output not in model.output_names:
        raise KeyError(f'unknown output {output!r}')
    if input in model.input_names:
        sub = model.select(outputs=[output], inputs=[input], disturbances=[])
        kind = 'u'
    elif input in model.disturbance_names:
        sub = model.select(outputs=[output], inputs=[], disturbances=[input])
        kind = 'w'
    else:
        raise KeyError(f'unknown input {input!r}: neither a control input '
                       f'{list(model.input_names)} nor a disturbance')
    if comfort_weighted:
        _check_weightable(model, [output])
    H = sub.freqresp(f, inputs=kind)[:, 0, 0]
    if comfort_weighted:
        H = H * _comfort_response(f)
    return H


def _paired_input(model: NamedStateSpace, output: str) -> str:
    for pre in ('acc_', 'defl_', 'disp_', 'velz_'):
        if output.startswith(pre):
            cand = 'act_' + output[len(pre):]
            if cand in model.input_names:
                return cand
    raise ValueError(f'output {output!r} has no actuator at the same position: give '
                     'relative_to=<actuator name>')


def plot_gains(model: NamedStateSpace, output: str, path, freqs_hz=None,
               comfort_weighted: bool = False, relative_to: str | None = None) -> Path:
    """Figures 7.1-7.6: ``|G_ik|`` from every actuator to ``output`` and the gain quotients
    of eq. 7.5 relative to the actuator at the same position (or ``relative_to``); writes
    the PNG ``path`` (:func:`rail_core.plotting.figure`) and returns it."""
    f = (np.logspace(-1, np.log10(50.0), 200) if freqs_hz is None
         else _check_freqs('freqs_hz', freqs_hz, allow_zero=False))
    ref = relative_to or _paired_input(model, output)
    if ref not in model.input_names:
        raise KeyError(f'relative_to {ref!r} is not an actuator input')
    if comfort_weighted:
        _check_weightable(model, [output])
    H = plant(model, [output]).freqresp(f)[:, 0, :]
    if comfort_weighted:
        H = H * _comfort_response(f)[:, None]
    kref = model.input_index(ref)[0]
    with np.errstate(divide='ignore', invalid='ignore'):
        rel = np.abs(H) / np.abs(H[:, [kref]])
    unit = model.output_units[model.output_index(output)[0]]
    styles = [dict(lw=2.0 if i == kref else 1.2) for i in range(model.n_inputs)]
    w = ' (comfort weighted H_C,z)' if comfort_weighted else ''
    gains = Panel([Curve(f, np.abs(H[:, i]), nm, st)
                   for i, (nm, st) in enumerate(zip(model.input_names, styles))],
                  title=f'{output}{w}: gain from every actuator (thesis Fig. 7.1/7.2 style)',
                  ylabel=f'|G| ({unit}/N)')
    quotients = Panel([Curve(f, rel[:, i], nm, st)
                       for i, (nm, st) in enumerate(zip(model.input_names, styles))],
                      title='gain quotients, eq. 7.5 (thesis Fig. 7.3-7.6 style)',
                      ylabel=f'|G_ik| / |G_kk|, k = {ref} (-)', xlabel=FREQUENCY_LABEL)
    return figure(path, [gains, quotients], sharex=True,
                  footnote="our vehicle model (not the thesis's Bombardier coach)")
