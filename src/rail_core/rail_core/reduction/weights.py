"""Weights of the thesis's reductions (Sections 8.2, 8.3.2 and 8.3.3).

- :func:`default_output_weights` -- the output normalisation of the tailored algorithm
  (Section 8.3.2 step 3): ``K = 317`` on deflections, 1 on accelerations.
- :func:`bandpass_weight` -- H_bp of eq. 8.15 on deflections.
- :func:`thesis_weights` -- the input and output weights of frequency-weighted balanced
  truncation (Section 8.3.3): the comfort filter H_C,z (:mod:`rail_core.comfort`) on
  accelerations, H_bp on deflections.
- :func:`_output_weight_response` -- the same output weights on a frequency grid, for the
  comfort-weighted errors and Bode overlays of Section 8.2.
"""
from __future__ import annotations

import math

import numpy as np

from rail_core import comfort
from rail_core.reduction.common import _check_model, _check_positive
from rail_core.statespace import NamedStateSpace

__all__ = ['DEFLECTION_WEIGHT_K', 'BANDPASS_W1', 'BANDPASS_W2', 'default_output_weights',
           'bandpass_weight', 'thesis_weights']

#: Relative importance of deflection (m) to acceleration (m/s^2) outputs: the gain K of
#: eq. 8.15, "chosen ... to the same number as the relative importance of the deflection
#: compared to the acceleration ... in Section 8.3.2 (normalization of C matrix)".
DEFLECTION_WEIGHT_K = 317.0
#: Corner frequencies of H_bp, eq. 8.15: w1 = 1/2 * 2 pi, w2 = 40 * 2 pi (rad/s).
BANDPASS_W1 = 0.5 * 2.0 * math.pi
BANDPASS_W2 = 40.0 * 2.0 * math.pi


def _is_acc(name: str, unit: str) -> bool:
    """Acceleration output: unit m/s^2 or a name starting with ``acc``."""
    return unit.replace(' ', '') in ('m/s^2', 'm/s2', 'm s^-2') or name.lower().startswith('acc')


def _is_defl(name: str, unit: str) -> bool:
    """Deflection output: unit m or a name starting with ``defl``."""
    return unit.strip() == 'm' or name.lower().startswith('defl')


def default_output_weights(model: NamedStateSpace) -> np.ndarray:
    """Output normalisation of Section 8.3.2 step 3 ("equal weight to all outputs").

    Deflection outputs (unit ``m`` or name starting with ``defl``) get weight
    ``K = 317`` (:data:`DEFLECTION_WEIGHT_K`, the same number as the gain of H_bp in
    eq. 8.15), accelerations and all other outputs weight 1.
    """
    w = np.ones(model.n_outputs)
    for i, (name, unit) in enumerate(zip(model.output_names, model.output_units)):
        if _is_defl(name, unit):
            w[i] = DEFLECTION_WEIGHT_K
    return w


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
    """(A, B, C, D) of the vertical comfort filter H_C,z (thesis Section 2.3)."""
    ss = comfort.get_filter('thesis-z').statespace()
    return ss.A, ss.B, ss.C, ss.D


def _input_weight(model: NamedStateSpace, inputs: str) -> NamedStateSpace:
    """Static input weight: 1 on the control inputs, 0 on the disturbances."""
    m, q = model.n_inputs, model.n_disturbances
    k = m + q if inputs == 'uw' else m
    Di = np.zeros((k, m))
    Di[:m, :m] = np.eye(m)
    weighted = list(model.input_names) + (list(model.disturbance_names)
                                          if inputs == 'uw' else [])
    return NamedStateSpace.build(np.zeros((0, 0)), np.zeros((0, m)), None,
                                 np.zeros((k, 0)), Di, input_names=list(model.input_names),
                                 output_names=[f'to_{n}' for n in weighted],
                                 meta={'weight': 'input, thesis 8.3.3'})


def _output_weight(model: NamedStateSpace) -> NamedStateSpace:
    """Block-diagonal output weight: H_C,z on accelerations, H_bp on deflections, else 1."""
    import scipy.linalg as sla
    p = model.n_outputs
    hcz = _comfort_z()
    blocks = []
    for name, unit in zip(model.output_names, model.output_units):
        if _is_acc(name, unit):
            blocks.append(hcz)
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
    return NamedStateSpace.build(Ao, Bo, None, Co, Do, input_names=list(model.output_names),
                                 output_names=[f'w_{n}' for n in model.output_names],
                                 meta={'weight': 'output, thesis 8.3.3 (H_C,z, H_bp)'})


def thesis_weights(model: NamedStateSpace, inputs: str = 'uw'):
    """The weights of Section 8.3.3 for :func:`~rail_core.reduction.reduce_fwbt`.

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
    return _input_weight(model, inputs), _output_weight(model)


def _tf_eval(A, B, C, D, s):
    """Scalar transfer function ``C (s I - A)^-1 B + D`` at the points ``s``."""
    n = A.shape[0]
    out = np.empty(s.size, dtype=complex)
    for k, sk in enumerate(s):
        out[k] = ((C @ np.linalg.solve(sk * np.eye(n) - A, B))[0, 0] if n else 0) + D[0, 0]
    return out


def _output_weight_response(model: NamedStateSpace, f: np.ndarray) -> np.ndarray:
    """Complex per-output weight on the grid ``f`` (Hz), shape ``(n_f, n_outputs)``:
    H_C,z on accelerations, H_bp on deflections, 1 on any other output."""
    w = np.ones((f.size, model.n_outputs), dtype=complex)
    s = 2j * np.pi * f
    acc = [i for i, (n, u) in enumerate(zip(model.output_names, model.output_units))
           if _is_acc(n, u)]
    defl = [i for i, (n, u) in enumerate(zip(model.output_names, model.output_units))
            if _is_defl(n, u) and i not in acc]
    if acc:
        w[:, acc] = _tf_eval(*_comfort_z(), s)[:, None]
    if defl:
        w[:, defl] = _tf_eval(*bandpass_weight(), s)[:, None]
    return w
