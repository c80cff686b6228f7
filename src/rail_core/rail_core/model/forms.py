"""The two forms of the vehicle model's track inputs ``w`` (thesis eq. 4.3 and Appendix B).

*eq. 4.3*: per wheelset k = 1..4 (front first) the lateral, vertical and roll track input,
each as position, velocity and acceleration (``ws{k}_{lat,vert,roll}_{pos,vel,acc}``, 9 per
wheelset), then the quasi-static lateral acceleration ``qs_lateral_acc``: 37 inputs.

*Appendix B* (eq. B.5-B.16): the accelerations only (``ws{k}_{lat,vert,roll}_acc``, then
``qs_lateral_acc``): 13 inputs.  The positions and velocities become integrator states of
the model, so one physical disturbance is one input signal; :func:`to_appendix_b` turns a
model of the eq. 4.3 form into this one.

The channel names and SI units are those of :mod:`rail_core.signals`.
"""
from __future__ import annotations

import numpy as np

from rail_core.signals import track_preview_channels, unit_of
from rail_core.statespace import NamedStateSpace

__all__ = ['FORMS', 'N_WHEELSETS', 'check_form', 'disturbance_names', 'disturbance_units',
           'to_appendix_b']

#: Disturbance forms: thesis eq. 4.3 (pos, vel, acc) and Appendix B (acc only).
FORMS = ('eq43', 'appendix-b')
#: Wheelsets of the vehicle, front first.
N_WHEELSETS = 4


def check_form(form: str) -> str:
    """``form`` if it is one of :data:`FORMS`, else ``ValueError``."""
    if form not in FORMS:
        raise ValueError(f"form must be 'eq43' or 'appendix-b', got {form!r}")
    return form


def disturbance_names(form: str = 'eq43') -> tuple[str, ...]:
    """Disturbance names in model order: 37 for ``'eq43'``, 13 for ``'appendix-b'``."""
    acc_only = check_form(form) == 'appendix-b'
    names = [nm for k in range(1, N_WHEELSETS + 1)
             for nm in track_preview_channels(k, include_qs=False)
             if not acc_only or nm.endswith('_acc')]
    return tuple(names) + ('qs_lateral_acc',)


def disturbance_units(form: str = 'eq43') -> tuple[str, ...]:
    """SI unit of each disturbance, aligned with :func:`disturbance_names`."""
    return tuple(unit_of(nm) for nm in disturbance_names(form))


def to_appendix_b(model: NamedStateSpace) -> NamedStateSpace:
    """Appendix B (eq. B.5-B.16): acceleration inputs only, integrator states added.

    For every physical disturbance (position ``p``, velocity ``v``, acceleration ``a``):
    new states ``p, v`` with ``p' = v``, ``v' = a``; the position and velocity columns of
    N and M move into A and C.  Inputs without a ``_pos`` partner (``qs_lateral_acc``) stay.
    """
    names = list(model.disturbance_names)
    groups = []
    for i, nm in enumerate(names):
        if nm.endswith('_pos'):
            base = nm[:-4]
            groups.append((base, i, names.index(base + '_vel'), names.index(base + '_acc')))
    n0 = model.n_states
    ng = len(groups)
    nx = n0 + 2 * ng
    A = np.zeros((nx, nx))
    A[:n0, :n0] = model.A
    C = np.zeros((model.n_outputs, nx))
    C[:, :n0] = model.C
    keep = [i for i in range(len(names)) if not names[i].endswith(('_pos', '_vel'))]
    N = np.zeros((nx, len(keep)))
    M = np.zeros((model.n_outputs, len(keep)))
    col = {i: j for j, i in enumerate(keep)}
    for j, i in enumerate(keep):
        N[:n0, j] = model.N[:, i]
        M[:, j] = model.M[:, i]
    state_names = list(model.state_names)
    for g_i, (base, ip, iv, ia) in enumerate(groups):
        sp, sv = n0 + 2 * g_i, n0 + 2 * g_i + 1
        A[:n0, sp] = model.N[:, ip]
        A[:n0, sv] = model.N[:, iv]
        A[sp, sv] = 1.0
        N[sv, col[ia]] = 1.0
        C[:, sp] = model.M[:, ip]
        C[:, sv] = model.M[:, iv]
        state_names += [f'track.{base}.pos', f'track.{base}.vel']
    meta = dict(model.meta, form='appendix-b', n_integrator_states=2 * ng)
    B = np.zeros((nx, model.n_inputs))
    B[:n0] = model.B
    return NamedStateSpace.build(
        A, B, N, C, model.D, M, state_names=state_names, input_names=model.input_names,
        disturbance_names=[names[i] for i in keep], output_names=model.output_names,
        input_units=model.input_units, disturbance_units=[model.disturbance_units[i] for i in keep],
        output_units=model.output_units, meta=meta)
