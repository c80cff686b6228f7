"""The controller design methods behind ``rail design`` and ``rail tune``, as one table.

A design method is a function ``design(options: dict, rate_hz: float) -> Controller`` that
uses measured signals only (the eight outputs of thesis eq. 4.2, plus the track preview
channel where the method says so).  Methods marked ``bound=True`` are not realisable (e.g.
perfect feed-forward, Section 9.3.3) and are labelled so wherever they are reported.

The table :data:`METHODS` names every method; the design modules know nothing of it.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field, fields
from functools import partial
from types import MappingProxyType
from typing import Callable, Mapping

from rail_core.control.controller_file import Controller
from rail_core.control.h2 import H2_DEFAULTS, design_h2
from rail_core.control.lq import (LQ_KALMAN_DEFAULTS, THESIS_WEIGHTS_3ACT, THESIS_WEIGHTS_4ACT,
                                  design_lq_kalman, design_lq_thesis)
from rail_core.control.preview import design_perfect_ff_bound, design_preview
from rail_core.control.skyhook import SkyhookGains, design_skyhook_from_options
from rail_core.control.target_lqg import TARGET_LQG_DEFAULTS, design_target_lqg

__all__ = ['DesignMethod', 'METHODS', 'get_method', 'method_names', 'check_options',
           'options_help']

#: Options of the shared design model (:func:`rail_core.control.design_model.design_set`)
#: and its Kalman filter, taken by every model-based method: key -> meaning (default).
_MODEL_OPTIONS = {
    'model_file': 'design model file instead of the reduced vehicle model (none; also '
                  '--model)',
    'scenario': "'parallel' or '1' (parallel)", 'speed_kmh': 'design speed, km/h (200)',
    'payload': "'empty' or 'full' (empty)", 'order': 'reduced model order (30)',
    'actuator_lag': 'model the actuator lag, true/false', 'reduction': "'bspa' or another "
    "rail reduce method (bspa)", 'actuator_bandwidth_hz': 'actuator bandwidth, Hz (20)',
    'spectrum': 'track spectrum of the disturbance model (erri-high)',
    'pade_section_s': 'delay per Pade section, s (0.01)',
    'irregularity_factor': 'track irregularity scale (1)',
    'acc_noise_std': 'accelerometer noise std, m/s^2 (SensorNoise)',
    'defl_noise_std': 'deflection sensor noise std, m (SensorNoise)',
    'process_noise_scale': 'Kalman process noise factor (1)',
    'measurement_noise_scale': 'Kalman measurement noise factor (1)',
}
_LQ_OPTIONS = {
    'deflection': 'weights of the 4 deflections, list of 4 (FR, FL, RR, RL)',
    'acceleration': 'weights of the 4 accelerations, list of 4',
    'delta': 'force penalty of the criterion',
}
_H2_OPTIONS = {
    'w_acc': 'comfort-filtered acceleration at the actuators', 'w_cp': 'comfort points',
    'w_defl': 'band-passed deflections', 'w_force': 'force penalty (> 0)',
    'w_front': 'factor on the front positions', 'w_rear': 'factor on the rear positions',
}


#: What each target-LQG option is (rail_core.control.target_lqg); it designs on the full
#: vehicle model, so it takes none of the reduced design model's options.
_TARGET_LQG_OPTIONS = {
    'speed_kmh': 'design speed, km/h', 'scenario': "'parallel' or '1'",
    'payload': "'empty' or 'full'", 'spectrum': 'ERRI track spectrum of the design',
    'wz_positions': 'Wz ratio target at the four actuator positions',
    'wz_comfort_points': 'Wz ratio target at B1_C, C_C, B2_C',
    'deflection': 'deflection ratio target (rms, every point)',
    'force_limit_n': 'force limit, N', 'rate_limit_n_per_s': 'force rate limit, N/s',
    'force_peak_factor': 'force limit / rms force target',
    'rate_peak_factor': 'rate limit / rms rate target',
    'actuator_bandwidth_hz': 'actuator bandwidth, Hz',
    'pade_section_m': 'track length per Pade section of the delay line, m',
    'pade_order': 'order of each Pade section, 1 or 2',
    'preview': 'delay line from the front wheelset (true) or independent wheelsets',
    'alignment': 'the track model has the alignment (true: it rolls the car body) or the '
                 'vertical and cross-level only',
    'input_noise_n': 'fictitious force noise at the commands in the Kalman filter, N '
                     '(robustness to model error; 0: none)',
    'measurement_noise_scale': 'Kalman measurement noise factor',
    'state_noise': 'fictitious white noise intensity on every scaled state of the Kalman '
                   'filter, 1/s (faster error modes of the states it hardly sees; 0: none)',
    'curving_rms': 'rms of the uncompensated lateral acceleration of curves in the Kalman '
                   "filter's model, m/s^2 (a steady curve's roll is then not taken for "
                   'track or body states; 0: none)',
    'curving_s': "time constant of that acceleration in the filter's model, s",
    'anti_windup': "where a limit cuts the command: 'observer' (the filter predicts with the "
                   "force applied), 'model-recovery' (a copy of the plant driven by the cut "
                   "corrects the measurements) or 'none'",
    'vehicle': 'further vehicle model settings, e.g. {"flex_vertical": 4}',
    'iterations': 'dual ascent iterations', 'step': 'dual ascent step',
}

#: What each skyhook gain is (rail_core.control.skyhook); 4-lists are per mode (bounce,
#: pitch, roll, warp), a single number is taken for all four.
_SKYHOOK_MEANING = {
    'c_sky': 'skyhook damping per mode, N s/m', 'c_rel': 'relative damping per mode, N s/m',
    'k_rel': 'relative stiffness per mode, N/m', 'hp_hz': 'high-pass of the velocity '
    'estimate, Hz', 'deriv_hz': 'filtered derivative of the deflection, Hz',
    'c_flex': 'band-passed velocity gain on the first bending mode, N s/m',
    'flex_hz': 'its band-pass centre, Hz', 'flex_q': 'its quality factor',
    'c_hf': 'high-passed relative damping per mode (negative cancels the dampers)',
    'hf_hz': 'corner of that high-pass, Hz', 'k_hf': 'high-passed relative stiffness per '
    'mode', 'hp_order': 'order of the velocity high-pass, 1 or 2',
}


def _json(v) -> str:
    return json.dumps([float(a) for a in v] if isinstance(v, (tuple, list)) else v)


def _skyhook_options() -> dict:
    d = SkyhookGains()
    return {f.name: f'{_SKYHOOK_MEANING.get(f.name, f.name)} (default '
                    f'{_json(getattr(d, f.name))})' for f in fields(SkyhookGains)}


def _with_defaults(table: dict, defaults: dict) -> dict:
    return {k: (f'{v} (default {_json(defaults[k])})' if k in defaults else v)
            for k, v in table.items()}


@dataclass(frozen=True)
class DesignMethod:
    """One row of the table: a design method under its ``rail design --method`` name.

    Attributes
    ----------
    name : str
        The name ``rail design --method`` takes.
    design : callable
        ``design(options: dict, rate_hz: float) -> Controller``.
    description : str
        One line on what the method does.
    bound : bool
        True for an upper bound that no controller can realise; ``rail design`` marks its
        file and output so.
    options : mapping
        The keys of its options (a ``rail design --weights`` file) with what each means and
        its default; any other key is refused (:func:`check_options`).
    iterative : bool
        True for a design that iterates and takes ``progress=callable(k, n, worst)``
        (``rail design`` shows its progress).
    """
    name: str
    design: Callable[[dict, float], Controller]
    description: str
    bound: bool = False
    options: Mapping[str, str] = field(default_factory=dict)
    iterative: bool = False


_TABLE = (
    DesignMethod('skyhook', design_skyhook_from_options,
                 'modal skyhook (bounce, pitch, roll, warp) with high-pass, damper '
                 'cancellation and a bending band-pass; measured signals only',
                 options=_skyhook_options()),
    DesignMethod('lq-thesis', design_lq_thesis,
                 'thesis LQ (eq. 9.12-9.13, Table 9.1 weights, delta penalty) on the reduced '
                 'design model; state from a Kalman filter',
                 options={**_with_defaults(_LQ_OPTIONS, THESIS_WEIGHTS_4ACT), **_MODEL_OPTIONS}),
    DesignMethod('lq-thesis-3act', partial(design_lq_thesis, actuators=(0, 1, 2),
                                           method='lq-thesis-3act'),
                 'thesis LQ with the rear-left actuator removed (Section 9.3.1, Table 9.4 '
                 'weights); state from a Kalman filter',
                 options={**_with_defaults(_LQ_OPTIONS, THESIS_WEIGHTS_3ACT), **_MODEL_OPTIONS}),
    DesignMethod('lq-kalman', design_lq_kalman,
                 'thesis LQ criterion on the design model + track shaping filters with a '
                 'Kalman filter on the 8 measurements (realisable)',
                 options={**_with_defaults(_LQ_OPTIONS, LQ_KALMAN_DEFAULTS), **_MODEL_OPTIONS}),
    DesignMethod('h2', design_h2,
                 'H2/LQG: comfort-filtered accelerations, band-pass deflections, force '
                 'penalty; reduced model with actuator lag + track model; Kalman filter on '
                 'the 8 measurements (realisable)',
                 options={**_with_defaults(_H2_OPTIONS, H2_DEFAULTS), **_MODEL_OPTIONS}),
    DesignMethod('preview', design_preview,
                 'H2 with preview: front wheelset input estimated from the 8 measurements, '
                 'fed forward to the trailing wheelsets after (x1-xk)/v through a Pade delay '
                 'line in the controller state (realisable)',
                 options={**_with_defaults(_H2_OPTIONS, H2_DEFAULTS), **_MODEL_OPTIONS}),
    DesignMethod('target-lqg', design_target_lqg,
                 'LQG on the full vehicle model whose criterion weights are the dual '
                 'multipliers of the comfort, deflection, force and rate targets (found by '
                 'ascent; a positive dual proves the targets out of reach); preview delay '
                 'line and alignment in the track model; Kalman filter on the 8 '
                 'measurements (realisable)',
                 options=_with_defaults(_TARGET_LQG_OPTIONS, TARGET_LQG_DEFAULTS),
                 iterative=True),
    DesignMethod('perfect-ff-bound', design_perfect_ff_bound,
                 'NOT REALISABLE upper bound: preview H2 that reads the TRUE track inputs at '
                 'every wheelset (thesis Section 9.3.3)', bound=True,
                 options={**_with_defaults(_H2_OPTIONS, H2_DEFAULTS), **_MODEL_OPTIONS,
                          'track_measurement_std': 'noise std of the true track inputs it '
                                                   'reads (1e-5)'}),
)

#: every design method by name
METHODS: Mapping[str, DesignMethod] = MappingProxyType({m.name: m for m in _TABLE})


def get_method(name: str) -> DesignMethod:
    """The design method registered under ``name``.

    Parameters
    ----------
    name : str
        A ``rail design --method`` name, e.g. ``'skyhook'`` or ``'h2'``.

    Returns
    -------
    DesignMethod
        Call ``get_method(name).design(options, rate_hz)`` for the controller.

    Raises
    ------
    KeyError
        ``name`` is not in the table; the message lists the known names.

    See Also
    --------
    method_names : the names the table holds.

    Examples
    --------
    >>> m = get_method('skyhook')
    >>> m.bound
    False
    >>> m.design({}, 1000.0).n_states
    14
    """
    if name not in METHODS:
        raise KeyError(f'unknown design method {name!r}; known: {sorted(METHODS)}')
    return METHODS[name]


def method_names() -> list[str]:
    """The names of every design method, sorted.

    Returns
    -------
    list of str
        The names :func:`get_method` accepts.

    See Also
    --------
    get_method : a method by name.

    Examples
    --------
    >>> 'lq-kalman' in method_names()
    True
    """
    return sorted(METHODS)


def check_options(method: DesignMethod, options: Mapping) -> None:
    """Refuse option keys ``method`` does not take (``ValueError`` naming them and the
    keys it does take)."""
    unknown = sorted(set(options) - set(method.options))
    if unknown:
        raise ValueError(f'option(s) {", ".join(unknown)} not taken by {method.name}; it '
                         f'takes: {", ".join(method.options)}')


def options_help() -> str:
    """The options of every method, as the text of ``rail design --help``."""
    lines = []
    for m in _TABLE:
        lines.append(f'{m.name}:')
        lines += [f'  {k}: {v}' for k, v in m.options.items()
                  if not set(_MODEL_OPTIONS) <= set(m.options) or k not in _MODEL_OPTIONS]
        if set(_MODEL_OPTIONS) <= set(m.options):
            lines.append('  + the design-model options below')
    lines.append('design-model options (the reduced-model methods):')
    lines += [f'  {k}: {v}' for k, v in _MODEL_OPTIONS.items()]
    return '\n'.join(lines)
