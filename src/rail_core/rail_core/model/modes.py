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

__all__ = ['Mode', 'modal_analysis', 'static_deflection', 'describe_coordinate']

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


def static_deflection(model: NamedStateSpace) -> dict[str, float]:
    """Static response to gravity: every output at equilibrium, ``y = -C A^-1 Bg g``.

    Signs: deflections are car body minus bogie (negative = compressed).  Needs the model's
    ``meta['gravity_state_input']`` (the state derivative per unit gravity).
    """
    Bg = np.asarray(model.meta['gravity_state_input'], float) * model.meta.get('gravity', 9.81)
    n_extra = model.n_states - Bg.size
    if n_extra:
        Bg = np.concatenate([Bg, np.zeros(n_extra)])
    x = -np.linalg.solve(model.A, Bg)
    y = model.C @ x
    return dict(zip(model.output_names, y.tolist())), x
