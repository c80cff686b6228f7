"""The reduced design model of the model-based designs and what they share (thesis Ch. 8-9).

The LQ (:mod:`rail_core.control.lq`), H2 (:mod:`rail_core.control.h2`) and preview designs
work on a reduced continuous model of the vehicle and a Kalman filter on the eight measured
signals; this module holds both and the provenance they write.

Design model (:func:`reduced_design_model`): our vehicle model, with the 20 Hz first-order
actuator lag unless ``actuator_lag=False`` (then the thesis's form ``y = Cx + Du``, ``D != 0``),
with the eight measurements, the comfort-point accelerations and the comfort-point
deflections as outputs (:data:`DESIGN_OUTPUTS`), reduced to ``order`` states by

- ``'bspa'`` (default): balanced residualisation
  (:func:`rail_core.reduction.balanced_residualization`, DC-exact) with gramians of the
  actuator forces scaled by :data:`FORCE_SCALE_N` and the track inputs by their rms under
  the ERRI shaping filters, accelerations scaled 1 and deflections :data:`DEFLECTION_SCALE`;
- ``'fwbt'``: frequency-weighted balanced truncation (:func:`rail_core.reduction.reduce_fwbt`)
  with the thesis weights of Section 8.3.3 (H_C,z on accelerations, H_bp of eq. 8.15 on
  deflections), balanced on the control inputs.

A user's model (``rail design --model FILE``) replaces the reduced one.  :func:`design_set`
adds the track model of :mod:`rail_core.control.observer` (the states the Kalman filter
estimates) and samples the result (ZOH) at the controller rate; the designs' option
``order`` defaults to 30 there.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from rail_core.control.observer import (KalmanFilter, augment_with_disturbance_model,
                                        kalman_filter, shaping_filter,
                                        track_disturbance_model, van_loan_noise)
from rail_core.model.actuator import ActuatorModel, SensorNoise, with_actuator_dynamics
from rail_core.model.vehicle import ACTUATOR_INPUTS, MEASURED_OUTPUTS, build_vehicle_model
from rail_core.reduction import balanced_residualization, reduce_fwbt, thesis_weights
from rail_core.sim.simulation import discretize
from rail_core.statespace import NamedStateSpace

__all__ = ['COMFORT_ACC', 'COMFORT_DEFL', 'DESIGN_OUTPUTS', 'FORCE_SCALE_N',
           'DEFLECTION_SCALE', 'reduced_design_model', 'DesignSet', 'design_set',
           'design_kalman_filter', 'design_provenance']

#: comfort-point accelerations kept in the design model
COMFORT_ACC = ['acc_z_B1_C', 'acc_z_C_C', 'acc_z_B2_C', 'acc_z_B1_R', 'acc_z_B1_L']
#: comfort-point deflections kept in the design model
COMFORT_DEFL = ['defl_b1_centre', 'defl_b2_centre', 'defl_airspring_b1_right',
                'defl_airspring_b1_left']
#: outputs kept in the design model
DESIGN_OUTPUTS = tuple(MEASURED_OUTPUTS) + tuple(COMFORT_ACC) + tuple(COMFORT_DEFL)
#: typical actuator force (N) balancing the control path against the track path
FORCE_SCALE_N = 2e3
#: relative importance of deflection (m) to acceleration (m/s^2) in the balancing (eq. 8.15 K)
DEFLECTION_SCALE = 317.0


# ====================================================================== design model
def _track_input_scale(model: NamedStateSpace, speed_mps: float, spectrum: str = 'erri-high'):
    """Per-disturbance rms (m, m/s, rad, rad/s) of the ERRI shaping filters; 0 elsewhere."""
    import scipy.linalg as sla
    scale = np.zeros(model.n_disturbances)
    for kind, ch in (('vert', 'vertical_m'), ('roll', 'roll')):
        A, B, Cp, Cv = shaping_filter(spectrum, ch, speed_mps=speed_mps)
        P = sla.solve_continuous_lyapunov(A, -B @ B.T)
        sp, sv = float(np.sqrt(Cp @ P @ Cp.T)[0, 0]), float(np.sqrt(Cv @ P @ Cv.T)[0, 0])
        for i, nm in enumerate(model.disturbance_names):
            if f'_{kind}_pos' in nm:
                scale[i] = sp
            elif f'_{kind}_vel' in nm:
                scale[i] = sv
    return scale


@functools.lru_cache(maxsize=16)
def _design_model_cached(scenario, speed_kmh, payload, order, actuator_lag, bandwidth_hz,
                         flex_torsion, method):
    kw = {} if flex_torsion is None else dict(flex_torsion=flex_torsion)
    vehicle = build_vehicle_model(scenario={'parallel': 'passive', '1': 'scenario1',
                                            'scenario1': 'scenario1'}.get(scenario, scenario),
                                  payload=payload, speed_kmh=speed_kmh, form='eq43', **kw)
    plant = (with_actuator_dynamics(vehicle, ActuatorModel(bandwidth_hz=bandwidth_hz))
             if actuator_lag else vehicle)
    plant = plant.select(outputs=list(DESIGN_OUTPUTS))
    lag = f'with a {bandwidth_hz:g} Hz actuator lag ' if actuator_lag else ''
    if method == 'fwbt':
        _, wout = thesis_weights(plant, inputs='u')
        red, _ = reduce_fwbt(plant, order, None, wout, inputs='u')
        desc = (f'FWBT (thesis weights H_C,z / H_bp, balanced on u) of the vehicle {lag}'
                f'({plant.n_states} states) to {red.n_states} states')
    elif method == 'bspa':
        si = np.concatenate([np.full(plant.n_inputs, FORCE_SCALE_N),
                             _track_input_scale(plant, speed_kmh / 3.6)])
        so = np.array([DEFLECTION_SCALE if u == 'm' else 1.0 for u in plant.output_units])
        red, _ = balanced_residualization(plant, order, si, so)
        desc = (f'balanced residualisation (DC-exact; gramians of [u x {FORCE_SCALE_N:g} N, '
                f'track inputs x their ERRI rms], outputs acc x 1, defl x {DEFLECTION_SCALE:g}) '
                f'of the vehicle {lag}({plant.n_states} states) to {red.n_states} states')
    else:
        raise ValueError(f"method must be 'bspa' or 'fwbt', got {method!r}")
    meta = dict(plant.meta, design_model=dict(
        description=desc, method=method, scenario=scenario, speed_kmh=speed_kmh,
        payload=payload, order=order, actuator_lag=actuator_lag,
        actuator_bandwidth_hz=bandwidth_hz, full_states=plant.n_states))
    red = red.with_(meta=meta)
    if not red.is_stable():
        raise ValueError(f'reduced design model of order {order} is unstable; pick another order')
    return red


def reduced_design_model(scenario: str = 'parallel', speed_kmh: float = 200.0,
                         payload: str = 'empty', order: int = 24, actuator_lag: bool = True,
                         bandwidth_hz: float = 20.0, flex_torsion: int | None = None,
                         method: str = 'bspa') -> NamedStateSpace:
    """The reduced continuous design model (cached); see the module docstring.

    ``scenario`` 'parallel' (passive elements kept) or '1' (Scenario 1: anti-roll bars and
    vertical dampers removed); ``method`` 'bspa' or 'fwbt'.  ValueError for an order
    outside 2..60, an unknown scenario or method, or an unstable reduced model.
    """
    if not (isinstance(order, (int, np.integer)) and 2 <= order <= 60):
        raise ValueError(f'order must be an integer in 2..60, got {order!r}')
    if scenario not in ('parallel', '1', 'scenario1', 'passive'):
        raise ValueError(f"scenario must be 'parallel' or '1', got {scenario!r}")
    return _design_model_cached(scenario, float(speed_kmh), payload, int(order),
                                bool(actuator_lag), float(bandwidth_hz), flex_torsion,
                                str(method))


# ====================================================================== design set
@dataclass
class DesignSet:
    """Everything an observer-based design needs, discretised at the controller rate."""
    design_model: NamedStateSpace        # reduced continuous vehicle (+ actuator lag)
    augmented: NamedStateSpace           # + track model, continuous
    daug: NamedStateSpace                # discretised (ZOH), meta['process_noise_Qd']
    dt: float


def design_set(options: dict, rate_hz: float, preview: bool = False) -> DesignSet:
    """Design model, its track-model augmentation, and the sampled version.

    ``options`` (a design's options; defaults in brackets): ``model_file`` (a user's
    model instead of the reduced one), ``scenario`` ('parallel'), ``speed_kmh`` (200),
    ``payload`` ('empty'), ``order`` (30), ``actuator_lag`` (True),
    ``actuator_bandwidth_hz`` (20), ``reduction`` ('bspa'), ``spectrum`` ('erri-high'),
    ``pade_section_s`` (0.01), ``irregularity_factor`` (1).  ``preview=True`` takes the
    track model with the wheelset delay line.  ``daug.meta['process_noise_Qd']`` holds the
    sampled process noise of the track model's unit white noises.
    """
    if options.get('model_file'):
        dm = _design_model_from_file(options['model_file'], options)
    else:
        dm = reduced_design_model(scenario=str(options.get('scenario', 'parallel')),
                                  speed_kmh=float(options.get('speed_kmh', 200.0)),
                                  payload=options.get('payload', 'empty'),
                                  order=int(options.get('order', 30)),
                                  actuator_lag=bool(options.get('actuator_lag', True)),
                                  bandwidth_hz=float(options.get('actuator_bandwidth_hz', 20.0)),
                                  method=str(options.get('reduction', 'bspa')))
    v = float(options.get('speed_kmh', 200.0)) / 3.6
    dist = track_disturbance_model(v, options.get('spectrum', 'erri-high'),
                                   delays_s=dm.meta['wheelset_delays_s'], preview=preview,
                                   pade_section_s=float(options.get('pade_section_s', 0.01)),
                                   irregularity_factor=float(options.get('irregularity_factor',
                                                                         1.0)),
                                   disturbance_names=dm.disturbance_names)
    aug = augment_with_disturbance_model(dm, dist)
    dt = 1.0 / rate_hz
    daug = discretize(aug, dt)
    Qd = van_loan_noise(aug.A, aug.N, np.eye(aug.n_disturbances), dt)
    daug = daug.with_(meta=dict(daug.meta, process_noise_Qd=Qd))
    return DesignSet(dm, aug, daug, dt)


def _design_model_from_file(path, options: dict) -> NamedStateSpace:
    """A user's continuous design model (``rail design --model FILE``): our export or any
    state-space file with the four actuator inputs and the eight measured outputs named as in
    thesis eq. 4.1/4.2.  The actuator lag is added unless the model already has it."""
    dm = NamedStateSpace.load(path)
    if dm.is_discrete:
        raise ValueError(f'{path}: the design model must be continuous-time')
    if tuple(dm.input_names) != ACTUATOR_INPUTS:
        raise ValueError(f'{path}: inputs must be {ACTUATOR_INPUTS}, got {dm.input_names}')
    missing = [o for o in MEASURED_OUTPUTS if o not in dm.output_names]
    if missing:
        raise ValueError(f'{path}: the design model lacks the measured output(s) {missing}')
    if 'n_actuator_states' not in dm.meta and bool(options.get('actuator_lag', True)):
        dm = with_actuator_dynamics(dm, ActuatorModel(
            bandwidth_hz=float(options.get('actuator_bandwidth_hz', 20.0))))
    if 'wheelset_delays_s' not in dm.meta:
        axle = dm.meta.get('axle_x_m') or [10.78, 8.22, -8.22, -10.78]
        v = float(options.get('speed_kmh', 200.0)) / 3.6
        dm = dm.with_(meta=dict(dm.meta, wheelset_delays_s=[(axle[0] - x) / v for x in axle]))
    return dm.with_(meta=dict(dm.meta, design_model=f'file {path}'))


def design_provenance(method: str, options: dict, ds: DesignSet, **extra) -> dict:
    """The controller file's provenance of an observer-based design on ``ds``.

    The method, its options (tuples as lists, for JSON), the design model (states, hash,
    description), the observer model's states and the track model; ``extra`` is added.
    """
    dm = ds.design_model
    return dict(method=method, options={k: (list(v) if isinstance(v, tuple) else v)
                                        for k, v in options.items()},
                design_model_states=dm.n_states,
                design_model_hash=dm.hash(),
                design_model=dm.meta.get('design_model'),
                observer_model_states=ds.daug.n_states,
                disturbance_model=ds.augmented.meta.get('disturbance_model'),
                discretization='zoh', **extra)


def design_kalman_filter(ds: DesignSet, options: dict,
                         measured=tuple(MEASURED_OUTPUTS)) -> KalmanFilter:
    """The Kalman filter of a design on ``ds.daug`` from the ``measured`` outputs.

    Sensor noise from ``options`` (``acc_noise_std``, ``defl_noise_std``; default
    :class:`~rail_core.model.actuator.SensorNoise`), ``track_measurement_std`` (default
    1e-5) for measured outputs that are not sensors (the track inputs a bound reads), and
    the tuning factors ``process_noise_scale`` and ``measurement_noise_scale``.
    """
    noise = SensorNoise(acc_std=float(options.get('acc_noise_std', SensorNoise().acc_std)),
                        defl_std=float(options.get('defl_noise_std', SensorNoise().defl_std)))
    R = None
    extra = [m for m in measured if m not in MEASURED_OUTPUTS]
    if extra:
        std = [noise.std_of(m) if m in MEASURED_OUTPUTS
               else float(options.get('track_measurement_std', 1e-5)) for m in measured]
        R = np.asarray(std)
    return kalman_filter(ds.daug, list(measured), noise=noise, measurement_noise=R,
                         process_noise_scale=float(options.get('process_noise_scale', 1.0)),
                         measurement_noise_scale=float(options.get('measurement_noise_scale',
                                                                   1.0)))
