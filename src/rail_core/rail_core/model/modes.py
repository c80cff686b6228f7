"""Modal analysis and static deflection of a vehicle model.

Modes come from the eigenvalues of ``A``: frequency ``|lambda| / 2 pi`` and damping ratio
``-Re(lambda) / |lambda|`` (undamped natural frequency and damping of each complex pair).
The body and motion that dominate a mode are the generalised coordinate carrying the
largest share of the mode's kinetic energy ``|v_i|^2 M_ii``, with car-body flexible-mode
coordinates named as such.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rail_core.statespace import NamedStateSpace

__all__ = ['Mode', 'modal_analysis', 'static_deflection', 'static_equilibrium',
           'describe_coordinate']

_MOTION = {'y': 'lateral', 'z': 'bounce', 'roll': 'roll', 'pitch': 'pitch', 'yaw': 'yaw',
           'x': 'longitudinal'}


@dataclass(frozen=True)
class Mode:
    freq_hz: float
    damping_ratio: float
    eigenvalue: complex
    body: str
    motion: str
    share: float           # energy share of the dominant coordinate
    kind: str              # 'oscillatory' | 'real'


def describe_coordinate(name: str) -> tuple[str, str]:
    body, dof = name.split('.')[0], name.split('.')[1]
    motion = _MOTION.get(dof, dof.replace('bend_v', 'vertical bending ')
                         .replace('bend_y', 'lateral bending ').replace('torsion', 'torsion ')
                         .replace('warp', 'frame warp').replace('_stage', ' stage'))
    return body, motion


def modal_analysis(model: NamedStateSpace, mass_diag: np.ndarray | None = None) -> list[Mode]:
    """All modes of ``model.A``, sorted by frequency (one entry per complex pair)."""
    lam, V = np.linalg.eig(model.A)
    n = model.meta.get('n_coordinates')
    names = model.state_names
    if mass_diag is None and n is not None:
        mass_diag = np.ones(n)
    modes = []
    for i, l in enumerate(lam):
        if l.imag < -1e-9:
            continue
        w = abs(l)
        f = w / (2 * np.pi)
        zeta = -l.real / w if w > 0 else 1.0
        v = V[:, i]
        if n is not None:
            e = np.abs(v[:n]) ** 2 * mass_diag * max(w, 1e-9) ** 2 + np.abs(v[n:2 * n]) ** 2 * mass_diag
            j = int(np.argmax(e))
            share = float(e[j] / e.sum()) if e.sum() > 0 else 0.0
            body, motion = describe_coordinate(names[j])
        else:
            j = int(np.argmax(np.abs(v)))
            share = float(np.abs(v[j]) ** 2 / np.sum(np.abs(v) ** 2))
            body, motion = names[j], ''
        modes.append(Mode(float(f), float(zeta), complex(l), body, motion, share,
                          'oscillatory' if abs(l.imag) > 1e-9 else 'real'))
    modes.sort(key=lambda m: (m.freq_hz, m.kind))
    return modes


def static_deflection(model: NamedStateSpace) -> tuple[dict, np.ndarray]:
    """Static response to gravity: every output at equilibrium, ``y = -C A^-1 Bg g``.

    Signs: deflections are car body minus bogie (negative = compressed).  Needs the model's
    ``meta['gravity_state_input']`` (the state derivative per unit gravity).

    Returns ``(outputs, x)``: output name -> static value, ``None`` where the equilibrium
    does not fix it, and the equilibrium state (see :func:`static_equilibrium`).
    """
    y, x, _ = static_equilibrium(model)
    return y, x


def static_equilibrium(model: NamedStateSpace) -> tuple[dict, np.ndarray, list[str]]:
    """Equilibrium under gravity, ``A x + Bg g = 0``, with what it leaves undetermined.

    The integrator states of the Appendix B form (the last ``meta['n_integrator_states']``,
    track position and velocity) are held at zero: the track at rest in its reference
    position.  The rest is solved exactly, or in the least-squares sense when ``A`` is
    singular there; an output that a motion in
    the null space of ``A`` changes (a rigid-body motion no spring restrains) is not
    fixed by the equilibrium and is ``None``, and if no state satisfies the equations
    (gravity accelerates such a motion) every output is ``None``.  ``notes`` says which.
    """
    import scipy.linalg as sla
    Bg = np.asarray(model.meta['gravity_state_input'], float) * model.meta.get('gravity', 9.81)
    n = model.n_states
    Bg = np.concatenate([Bg, np.zeros(n - Bg.size)])
    n_int = int(model.meta.get('n_integrator_states', 0) or 0)
    n0 = n - n_int
    A, C = model.A[:n0, :n0], model.C[:, :n0]
    notes = []
    if n_int:
        notes.append(f'{n_int} integrator states of the track inputs (Appendix B form) held '
                     f'at zero: the track at rest')
    x = np.zeros(n)
    free = sla.null_space(A, rcond=1e-12)
    x[:n0] = (np.linalg.lstsq(A, -Bg[:n0], rcond=None)[0] if free.size
              else np.linalg.solve(A, -Bg[:n0]))
    scale = max(float(np.linalg.norm(Bg[:n0])), 1e-300)
    names = list(model.output_names)
    if float(np.linalg.norm(A @ x[:n0] + Bg[:n0])) > 1e-8 * scale:
        notes.append('no static equilibrium: gravity accelerates a motion no spring '
                     f'restrains ({_free_states(model, free)})')
        return dict.fromkeys(names), x, notes
    y = C @ x[:n0]
    moved = (np.abs(C @ free).max(axis=1) > 1e-9 * (np.abs(C).max(axis=1) + 1e-300)
             if free.size else np.zeros(len(names), bool))
    if moved.any():
        notes.append(f'{int(moved.sum())} outputs not fixed by the equilibrium: a motion no '
                     f'spring restrains moves them ({_free_states(model, free)})')
    return {nm: (None if mv else float(v)) for nm, v, mv in zip(names, y, moved)}, x, notes


def _free_states(model: NamedStateSpace, free: np.ndarray) -> str:
    """The states that dominate the null-space directions of ``A``."""
    if not free.size:
        return 'none'
    weight = np.abs(free).max(axis=1)
    top = np.argsort(-weight)[:4]
    return ', '.join(model.state_names[i] for i in top)
