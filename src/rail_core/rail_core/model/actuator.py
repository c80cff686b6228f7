"""Actuator and sensor models around the vehicle model (for control design).

The vehicle model's ``u`` are ideal forces.  Real actuators follow their command with a
first-order force bandwidth (default 20 Hz), saturate at a force limit (default 37 kN peak,
Kjellqvist 2002 via thesis Section 5.1.2) and a rate limit.  Sensors add noise.

- :func:`with_actuator_dynamics`: plant whose inputs are force *commands*; the applied
  forces are first-order-lagged states (named ``act.<input>``) and extra outputs
  ``applied_<input>``.  Output rows that feed through ``D`` in the ideal model read the
  lagged force states instead, so ``D`` is zero and a sampled loop has no algebraic loop.
- :func:`with_sensor_noise`: appends noisy copies of the measured outputs, each with its own
  noise disturbance: sensor noise travels the same fast LTI path as the track, and only the
  controller sees it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rail_core.statespace import NamedStateSpace

__all__ = ['ActuatorModel', 'SensorNoise', 'with_actuator_dynamics', 'with_sensor_noise']


@dataclass(frozen=True)
class ActuatorModel:
    """First-order actuator lag with force and rate limits.

    Parameters
    ----------
    bandwidth_hz : float
        Corner frequency of the lag (Hz), > 0 (default 20 Hz).
    force_limit_n : float
        ``|F| <= force_limit_n`` (N), > 0 (37 kN peak: Kjellqvist 2002, thesis 5.1.2).
    rate_limit_n_per_s : float
        ``|dF/dt| <= rate_limit_n_per_s`` (N/s), > 0.
    """
    bandwidth_hz: float = 20.0
    force_limit_n: float = 37e3
    rate_limit_n_per_s: float = 2.0e6

    def __post_init__(self):
        for k in ('bandwidth_hz', 'force_limit_n', 'rate_limit_n_per_s'):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or \
                    not np.isfinite(v) or v <= 0:
                raise ValueError(f'{k} must be a positive finite number, got {v!r}')
            object.__setattr__(self, k, float(v))

    @property
    def tau_s(self) -> float:
        return 1.0 / (2 * np.pi * self.bandwidth_hz)

    @property
    def omega_rad_s(self) -> float:
        return 2 * np.pi * self.bandwidth_hz


@dataclass(frozen=True)
class SensorNoise:
    """White measurement noise (standard deviation per sample at the controller rate)."""
    acc_std: float = 0.02      # m/s^2: a good MEMS/piezo accelerometer chain, ENG choice
    defl_std: float = 2e-4     # m: 0.2 mm, a displacement transducer, ENG choice

    def std_of(self, name: str) -> float:
        return self.acc_std if name.startswith('acc') else self.defl_std


def with_actuator_dynamics(model: NamedStateSpace, actuator: ActuatorModel) -> NamedStateSpace:
    """``F' = (u_cmd - F) / tau`` for every input; returns the plant from commands."""
    if model.is_discrete:
        raise ValueError('with_actuator_dynamics needs a continuous model')
    n, m = model.n_states, model.n_inputs
    tau = actuator.tau_s
    A = np.zeros((n + m, n + m))
    A[:n, :n] = model.A
    A[:n, n:] = model.B
    A[n:, n:] = -np.eye(m) / tau
    B = np.zeros((n + m, m))
    B[n:] = np.eye(m) / tau
    N = np.vstack([model.N, np.zeros((m, model.n_disturbances))])
    C = np.block([[model.C, model.D], [np.zeros((m, n)), np.eye(m)]])
    M = np.vstack([model.M, np.zeros((m, model.n_disturbances))])
    meta = dict(model.meta, actuator=dict(bandwidth_hz=actuator.bandwidth_hz,
                                          force_limit_n=actuator.force_limit_n,
                                          rate_limit_n_per_s=actuator.rate_limit_n_per_s),
                n_actuator_states=m)
    return NamedStateSpace.build(
        A, B, N, C, None, M,
        state_names=list(model.state_names) + [f'act.{u}' for u in model.input_names],
        input_names=model.input_names, disturbance_names=model.disturbance_names,
        output_names=list(model.output_names) + [f'applied_{u}' for u in model.input_names],
        input_units=model.input_units, disturbance_units=model.disturbance_units,
        output_units=list(model.output_units) + list(model.input_units),
        dt=model.dt, meta=meta)


def with_sensor_noise(model: NamedStateSpace, outputs) -> NamedStateSpace:
    """Add measured copies ``noisy_<output>`` = output + ``noise_<output>`` (a disturbance).

    The true outputs stay noise-free (comfort is judged on them); a controller reads the
    ``noisy_`` copies.
    """
    outputs = list(outputs)
    idx = model.output_index(outputs)
    k = len(idx)
    N = np.hstack([model.N, np.zeros((model.n_states, k))])
    M = np.hstack([model.M, np.zeros((model.n_outputs, k))])
    Mn = np.hstack([model.M[idx], np.eye(k)])
    return model.with_(N=N, M=np.vstack([M, Mn]), C=np.vstack([model.C, model.C[idx]]),
                       D=np.vstack([model.D, model.D[idx]]),
                       output_names=list(model.output_names) + [f'noisy_{o}' for o in outputs],
                       output_units=list(model.output_units) +
                       [model.output_units[i] for i in idx],
                       disturbance_names=list(model.disturbance_names) +
                       [f'noise_{o}' for o in outputs],
                       disturbance_units=list(model.disturbance_units) +
                       [model.output_units[i] for i in idx])
