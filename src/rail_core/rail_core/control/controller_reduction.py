"""Balanced truncation of a discrete controller, its anti-windup input included.

A model-based design carries its whole design model in its state (the target-LQG: the
full vehicle, the actuator lag, the track model and the comfort filters, 190-420 states),
most of which the map from measurements to forces hardly needs.  The controller is
reduced as the system

    x_c+ = Ac x_c + [Bc, Ec] [y; cut],      u = Cc x_c + [Dc, 0] [y; cut]

so that the reduced anti-windup acts as the full one does: the cut is one more input of
the map.  Inputs and outputs are first scaled to the sizes they have in a run
(:data:`INPUT_SCALE`, :data:`FORCE_SCALE`): balancing weighs what a channel does relative to
the others, and a deflection in metres beside a force in newtons would leave the forces'
channel all the weight.  Square-root balanced truncation on the discrete Gramians
(``A P A' - P + B B' = 0``, ``A' Q A - Q + C' C = 0``; Laub et al., IEEE TAC 32(2), 1987);
Glover's bound ``||G - G_r||_inf <= 2 sum_{i>r} sigma_i`` holds for the discrete case as
for the continuous (Al-Saggaf & Franklin, IEEE TAC 32(9), 1987) in the scaled channels.

A speed schedule interpolates its designs' matrices, which means something only while the
states of every design mean the same signals.  Each design balanced on its own would have a
basis of its own; so a schedule is balanced once, on the Gramians summed over its designs,
and that one projection is applied to every design (interpolating the reduced designs is
then projecting the interpolated full ones).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from rail_core.control.controller_file import Controller, SchedulePoint
from rail_core.signals import UNITS

__all__ = ['reduce_controller', 'hankel_singular_values', 'INPUT_SCALE', 'FORCE_SCALE']

#: the order of magnitude of a measured channel in a run, per unit: car-body accelerations
#: of tenths of m/s^2, secondary deflections of millimetres (and the rates of the same)
INPUT_SCALE = {'m/s^2': 0.3, 'm': 5e-3, 'rad/s^2': 0.3, 'rad': 5e-3, 'm/s': 0.05,
               'rad/s': 0.05}
#: the order of magnitude of a force command and of its cut (N)
FORCE_SCALE = 1e4


def _channel_scales(c: Controller) -> tuple[np.ndarray, np.ndarray]:
    """``(s_in, s_out)``: the sizes of ``[y; cut]`` and of ``u`` in a run."""
    units = [u or UNITS.get(n, '') for n, u in zip(c.input_names, c.input_units)]
    unknown = sorted({u for u in units if u not in INPUT_SCALE})
    if unknown:
        raise ValueError(f'no run size for inputs in {unknown} (known: {sorted(INPUT_SCALE)})')
    nu = len(c.output_names)
    return (np.array([INPUT_SCALE[u] for u in units] + [FORCE_SCALE] * nu),
            np.full(nu, FORCE_SCALE))


def _gramian_factor(A: np.ndarray, BB: np.ndarray) -> np.ndarray:
    """``L`` with ``P = L L'`` of ``A P A' - P + BB BB' = 0``, every direction kept (the
    negative eigenvalues of rounding clipped to zero): a state hardly reached can still be
    seen strongly, and only the product of the two Gramians says what it is worth."""
    import scipy.linalg as sla
    P = sla.solve_discrete_lyapunov(A, BB @ BB.T)
    s, U = np.linalg.eigh(0.5 * (P + P.T))
    return U * np.sqrt(np.clip(s, 0.0, None))[None, :]


def _designs(c: Controller) -> list[tuple]:
    """``(Ac, Bc, Cc, Dc, Ec)`` of every design of ``c`` (its schedule's points, else
    itself), each checked stable."""
    pts = c.schedule or (c,)
    out = []
    for p in pts:
        rho = float(np.max(np.abs(np.linalg.eigvals(p.Ac)))) if p.Ac.size else 0.0
        if rho >= 1.0:
            at = f' at {p.speed_kmh:g} km/h' if c.schedule else ''
            raise ValueError(f'the controller is not stable on its own{at} (spectral radius '
                             f'{rho:.6f}): balanced truncation needs a stable controller')
        out.append((p.Ac, p.Bc, p.Cc, p.Dc, p.Ec))
    return out


def _balancing(c: Controller):
    """The common balancing of every design of ``c``: the Gramians summed over the designs
    (one design: its own), so that one projection serves them all and a schedule's states
    keep meaning the same signals at every point (its designs still interpolate)."""
    s_in, s_out = _channel_scales(c)
    Lcs, Los = [], []
    for Ac, Bc, Cc, _, Ec in _designs(c):
        Lcs.append(_gramian_factor(Ac, np.hstack([Bc, Ec]) * s_in[None, :]))
        Los.append(_gramian_factor(Ac.T, (Cc / s_out[:, None]).T))
    Lc, Lo = np.hstack(Lcs), np.hstack(Los)
    U, sv, Vt = np.linalg.svd(Lo.T @ Lc, full_matrices=False)
    n = c.n_states
    return s_in, s_out, Lc, Lo, U[:, :n], sv[:n], Vt[:n]


def hankel_singular_values(c: Controller) -> np.ndarray:
    """The Hankel singular values of ``c`` on ``[y; cut]`` in the scaled channels (of a
    schedule: of its designs' summed Gramians)."""
    if c.n_states == 0:
        return np.zeros(0)
    return _balancing(c)[5]


def reduce_controller(c: Controller, order: int) -> tuple[Controller, dict]:
    """``(reduced, report)``: ``c`` balanced and truncated to ``order`` states.

    A schedule is reduced with one projection for all its designs (:func:`_balancing`).
    ``report``: ``hsv`` (all Hankel singular values), ``order``, ``error_bound`` (Glover's,
    on the scaled map: for one design; a schedule's summed Gramians give no such bound per
    design) and ``relative_bound`` (over the largest singular value).  The reduced
    controller keeps channels, limits, rate and speeds; its provenance records the
    reduction.  ValueError for an unstable design or a bad order.
    """
    if isinstance(order, bool) or not isinstance(order, int) or order < 1:
        raise ValueError(f'order must be a positive integer, got {order!r}')
    if order > c.n_states:
        raise ValueError(f'order {order} exceeds the controller\'s {c.n_states} states')
    s_in, s_out, Lc, Lo, U, sv, Vt = _balancing(c)
    r = min(order, int(np.count_nonzero(sv > 0)))
    S = 1.0 / np.sqrt(sv[:r])
    T = Lc @ Vt[:r].T * S[None, :]
    Ti = (U[:, :r] * S[None, :]).T @ Lo.T
    ny = len(c.input_names)

    def project(Ac, Bc, Cc, Ec):
        Br = Ti @ np.hstack([Bc, Ec])
        return Ti @ Ac @ T, Br[:, :ny], Cc @ T, Br[:, ny:]

    bound = float(2.0 * sv[r:].sum())
    report = dict(hsv=[float(x) for x in sv], order=r, full_order=c.n_states,
                  error_bound=bound if not c.scheduled else None,
                  relative_bound=bound / float(sv[0]) if sv.size else 0.0)
    prov = dict(c.provenance, reduction=dict(
        method='balanced truncation (discrete, square root) on [y; cut]'
               + (', one projection for every design of the schedule' if c.scheduled else ''),
        full_order=c.n_states, order=r, relative_bound=report['relative_bound'],
        scales=dict(inputs=[float(x) for x in s_in[:ny]], force_n=FORCE_SCALE)))
    Ar, Br, Cr, Er = project(c.Ac, c.Bc, c.Cc, c.Ec)
    schedule = None
    if c.schedule:
        schedule = []
        for p in c.schedule:
            Ap, Bp, Cp, Ep = project(p.Ac, p.Bc, p.Cc, p.Ec)
            schedule.append(SchedulePoint(p.speed_kmh, Ap, Bp, Cp, p.Dc.copy(), Ep))
    red = dataclasses.replace(c, Ac=Ar, Bc=Br, Cc=Cr, Dc=c.Dc.copy(), provenance=prov,
                              Ec=Er, schedule=schedule)
    if not math.isfinite(float(np.abs(red.Ac).max(initial=0.0))):
        raise ValueError('the balanced realisation is not finite')
    return red, report
