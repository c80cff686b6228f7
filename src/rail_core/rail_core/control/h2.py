"""H2 / LQG design whose criterion is what the evaluation judges.

Generalised plant (continuous, then sampled exactly for the ZOH controller):

- the reduced design model with the actuator lag (:func:`rail_core.control.design_model.
  reduced_design_model`, 30 states by default) driven by the track shaping filters of
  :mod:`rail_core.control.observer` (unit white noise, so the H2 norm is the expected cost on the
  ERRI track at the design speed);
- performance outputs ``z``:
  * ``w_acc * H_C,z(s) a_i`` at the four actuator positions and ``w_cp * H_C,z(s) a_j`` at
    the five comfort points (thesis Section 2.3 comfort filter, eq. 2.2-2.5, as state-space
    weights: the Wz ride index is ``(100 rms)^0.3`` of exactly this signal);
  * ``w_defl * H_bp(s) d_i`` on the four measured deflections and the four comfort-point
    deflections (band-pass eq. 8.15, K = 317);
  * ``u_i * w_force / 10 kN`` (actuator force command).
- measured: the eight signals of eq. 4.2 with the sensor noise of
  :class:`rail_core.model.actuator.SensorNoise`.

The LQ state feedback on (plant + track model + weight states) with the sampled criterion
and the current-form Kalman filter on the same model give the LQG = H2-optimal output
feedback (separation principle); :func:`rail_core.control.observer.observer_compensator` writes it
as one discrete controller.  ``preview=True`` uses the track model with the wheelset delay
line (see :mod:`rail_core.control.preview`).
"""
from __future__ import annotations

import numpy as np

from rail_core.comfort import get_filter
from rail_core.control.controller_file import Controller
from rail_core.control.design_model import (COMFORT_ACC, COMFORT_DEFL, design_kalman_filter,
                                            design_provenance, design_set)
from rail_core.control.lq import dlqr, sampled_lq_weights
from rail_core.control.observer import observer_compensator, van_loan_noise
from rail_core.model.vehicle import MEASURED_OUTPUTS
from rail_core.reduction import bandpass_weight
from rail_core.signals import POSITIONS as _POS
from rail_core.sim.simulation import discretize
from rail_core.statespace import NamedStateSpace

__all__ = ['H2_DEFAULTS', 'weighted_plant', 'h2_gain', 'design_h2']

#: default weights and noise scales (``rail design --weights`` overrides any)
H2_DEFAULTS = dict(w_acc=1.0, w_cp=1.0, w_defl=1.0, w_force=10.0, w_front=1.0, w_rear=1.0,
                   process_noise_scale=1.0, measurement_noise_scale=1.0)


def _perf_channels(opts) -> list[tuple[str, str, float]]:
    """(output name, weight kind 'comfort' | 'bandpass', gain)."""
    fr = lambda p: float(opts['w_front'] if p.startswith('front') else opts['w_rear'])
    ch = [(f'acc_{p}', 'comfort', float(opts['w_acc']) * fr(p)) for p in _POS]
    ch += [(c, 'comfort', float(opts['w_cp'])) for c in COMFORT_ACC]
    ch += [(f'defl_{p}', 'bandpass', float(opts['w_defl']) * fr(p)) for p in _POS]
    ch += [(c, 'bandpass', float(opts['w_defl'])) for c in COMFORT_DEFL]
    return [c for c in ch if c[2] > 0]


def weighted_plant(model: NamedStateSpace, channels) -> tuple[NamedStateSpace, np.ndarray,
                                                               np.ndarray]:
    """Append the weight filters' states; returns ``(model_w, Cz, Dz)``.

    ``model_w`` has states ``[x; x_w]`` (``x_w' = A_w x_w + B_w y_sel``) and the outputs of
    ``model``; ``z = Cz [x; x_w] + Dz u``.
    """
    cz = get_filter('thesis-z').statespace()
    filt = dict(comfort=(cz.A, cz.B, cz.C, cz.D), bandpass=bandpass_weight())
    n, m = model.n_states, model.n_inputs
    Aw_l, Bw_rows, Cz_rows, Dz_rows, names = [], [], [], [], []
    nw = sum(filt[k][0].shape[0] for _, k, _ in channels)
    A = np.zeros((n + nw, n + nw))
    A[:n, :n] = model.A
    B = np.zeros((n + nw, m))
    B[:n] = model.B
    N = np.zeros((n + nw, model.n_disturbances))
    N[:n] = model.N
    Cz = np.zeros((len(channels), n + nw))
    Dz = np.zeros((len(channels), m))
    off = n
    for j, (name, kind, g) in enumerate(channels):
        Af, Bf, Cf, Df = (np.atleast_2d(x) for x in filt[kind])
        k = Af.shape[0]
        i = model.output_index(name)[0]
        cy, dy, my = model.C[i], model.D[i], model.M[i]
        sl = slice(off, off + k)
        A[sl, sl] = Af
        A[sl, :n] += Bf @ cy[None, :]
        B[sl] += Bf @ dy[None, :]
        N[sl] += Bf @ my[None, :]
        Cz[j, sl] = g * Cf[0]
        Cz[j, :n] += g * Df[0, 0] * cy
        Dz[j] = g * Df[0, 0] * dy
        names += [f'w.{name}.{q + 1}' for q in range(k)]
        off += k
    mw = NamedStateSpace.build(
        A, B, N, np.hstack([model.C, np.zeros((model.n_outputs, nw))]), model.D, model.M,
        state_names=list(model.state_names) + names, input_names=model.input_names,
        input_units=model.input_units, disturbance_names=model.disturbance_names,
        output_names=model.output_names, output_units=model.output_units,
        meta=dict(model.meta, n_weight_states=nw))
    return mw, Cz, Dz


def h2_gain(mw: NamedStateSpace, Cz, Dz, w_force: float, dt: float, force_ref_n=1e4):
    """Sampled-criterion discrete LQ gain for ``|z|^2 + |w_force u / force_ref|^2``.

    Returns ``(L, d)``: the gain and the discretised (ZOH) ``mw``.
    """
    m = mw.n_inputs
    R = (w_force / force_ref_n) ** 2 * np.eye(m) + Dz.T @ Dz
    Qx, Nx = Cz.T @ Cz, Cz.T @ Dz
    Qd, Rd, Nd = sampled_lq_weights(mw.A, mw.B, Qx, R, Nx, dt)
    d = discretize(mw, dt)
    L, _, _ = dlqr(d.A, d.B, Qd, Rd, Nd)
    return L, d


def design_h2(options: dict, rate_hz: float, *, preview: bool = False, extra_measured=(),
              method: str = 'h2', note: str = '') -> Controller:
    """H2 / LQG controller (see the module docstring).

    ``options`` override :data:`H2_DEFAULTS` and the options of
    :func:`~rail_core.control.design_model.design_set`; ``preview`` takes the track model
    with the wheelset delay line, ``extra_measured`` adds measured channels (the track
    inputs of the perfect-knowledge bound).  ``method`` and ``note`` go to the provenance.
    """
    opts = dict(H2_DEFAULTS, **options)
    for k in ('w_acc', 'w_cp', 'w_defl', 'w_force', 'w_front', 'w_rear'):
        v = float(opts[k])
        if not (np.isfinite(v) and v >= 0):
            raise ValueError(f'option {k} must be a finite number >= 0, got {opts[k]!r}')
    if float(opts['w_force']) <= 0:
        raise ValueError('option w_force must be positive (the force penalty makes R > 0)')
    ds = design_set(opts, rate_hz, preview=preview)
    mw, Cz, Dz = weighted_plant(ds.augmented, _perf_channels(opts))
    L, dw = h2_gain(mw, Cz, Dz, float(opts['w_force']), ds.dt)
    Qd = van_loan_noise(mw.A, mw.N, np.eye(mw.n_disturbances), ds.dt)
    ds.daug = dw.with_(meta=dict(dw.meta, process_noise_Qd=Qd))
    measured = list(MEASURED_OUTPUTS) + list(extra_measured)
    kf = design_kalman_filter(ds, opts, measured)
    prov = design_provenance(method, opts, ds, weight_states=mw.meta['n_weight_states'],
                       criterion='comfort-filtered accelerations (H_C,z) at the actuator '
                                 'positions and comfort points, H_bp-weighted deflections, '
                                 'force penalty; LQG on the design model with actuator lag',
                       note=note)
    return observer_compensator(kf, L, rate_hz, provenance=prov)
