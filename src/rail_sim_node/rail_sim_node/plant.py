"""The simulated plant: sampled vehicle model + actuator model + sensor noise (no ROS).

Continuous vehicle model (thesis eq. 8.11-8.12) ``x' = A x + B F + N w``,
``y = C x + D F + M w`` with ``F`` the forces the actuators apply.  Each actuator is a
first-order lag to its commanded force ``u`` (bandwidth ``f_a``, ``omega_a = 2 pi f_a``):

.. math::

    \\dot F = \\omega_a (u - F)

so the plant used online has the augmented state ``[x; F]`` and input ``u``
(:func:`augment_with_actuators`); the direct feed-through ``D F`` becomes part of ``C``,
hence a measurement at sample ``k`` does not depend on the command of the same sample
and the lock-step loop has no algebraic loop.  The augmented model is discretised once
with the exact zero-order hold (:func:`rail_core.sim.simulation.discretize`) and stepped
``x_{k+1} = A_d x_k + B_d u_k + N_d w_k``.

Limits (the actuator's own, enforced again after the controller's): the held command is
clipped to ``+-force_limit_n`` and then to ``F_k +- rate_limit / omega_a``.  Because the
lag's rate ``omega_a (u - F(t))`` is largest at the start of the interval and ``F(t)``
moves monotonically towards ``u``, this bounds ``|dF/dt|`` by ``rate_limit`` and ``|F|``
by ``force_limit_n`` exactly, while leaving the LTI model untouched whenever no limit is
active.  A passive actuator has command zero (force decays with the lag).

Sensor noise: white Gaussian, ``acc_noise_std`` (m/s^2) on the accelerations and
``defl_noise_std`` (m) on the deflections, from ``numpy.random.default_rng(seed)``.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

from rail_core import compiled
from rail_core.model.actuator import ActuatorModel, with_actuator_dynamics
from rail_core.signals import ACTUATOR_CHANNELS, COMFORT_POINT_LABELS, MEASUREMENT_CHANNELS
from rail_core.sim.simulation import discretize
from rail_core.statespace import NamedStateSpace

__all__ = ['ActuatorConfig', 'Plant', 'PlantStep', 'TrackFeed', 'augment_with_actuators',
           'MEASURED', 'COMFORT_MODEL_OUTPUTS', 'APPLIED_FORCE_OUTPUTS']

MEASURED = MEASUREMENT_CHANNELS
ACTUATORS = ACTUATOR_CHANNELS
#: model outputs of the comfort accelerations, in rail_msgs_py COMFORT_CHANNELS order
#: (acc_y_<label>, acc_z_<label> per comfort point: the lateral and vertical channels)
COMFORT_MODEL_OUTPUTS = tuple(f'acc_{ax}_{lbl}' for lbl in COMFORT_POINT_LABELS
                              for ax in ('y', 'z'))
APPLIED_FORCE_OUTPUTS = tuple(f'applied_{a}' for a in ACTUATORS)


#: first-order actuator lag with force and rate limits: the one definition is rail_core's
ActuatorConfig = ActuatorModel


def augment_with_actuators(model: NamedStateSpace, bandwidth_hz: float,
                           actuators: Sequence[str] = ACTUATORS) -> NamedStateSpace:
    """Continuous model with first-order actuator lags in front of the named inputs.

    States ``[x; F]`` (``F`` named ``act.<input>``), inputs = the commanded forces (same
    names), outputs = the model's outputs (their ``D F`` part moved into ``C``) followed
    by ``applied_<input>`` (= ``F``, N).  Thin wrapper of
    :func:`rail_core.model.actuator.with_actuator_dynamics` (the one implementation).
    """
    if not isinstance(model, NamedStateSpace) or model.is_discrete:
        raise ValueError('model must be a continuous-time NamedStateSpace')
    if not (math.isfinite(bandwidth_hz) and bandwidth_hz > 0):
        raise ValueError(f'bandwidth_hz must be positive, got {bandwidth_hz!r}')
    if tuple(model.input_names) != tuple(actuators):
        raise ValueError(f'model inputs {model.input_names} are not exactly the actuators '
                         f'{tuple(actuators)}')
    return with_actuator_dynamics(model, ActuatorModel(bandwidth_hz=bandwidth_hz))


@dataclasses.dataclass
class PlantStep:
    """Bookkeeping of one :meth:`Plant.step`."""

    u_applied: np.ndarray       #: held command after the actuator limits (N)
    force_limited: bool
    rate_limited: bool
    passive: bool


class Plant:
    """Sampled vehicle + actuators + sensors, stepped one sample at a time.

    Parameters
    ----------
    model : NamedStateSpace
        Continuous vehicle model with the 4 actuator inputs and (at least) the 8 measured
        outputs; disturbances in any subset/order of the eq. 4.3 names.
    dt : float
        Sample time (s).
    actuator : ActuatorConfig
    acc_noise_std, defl_noise_std : float
        Sensor noise standard deviations (m/s^2, m), >= 0.
    seed : int
        Noise seed.
    extra_outputs : sequence of str
        More model outputs to compute each sample (default: the comfort accelerations
        that the model has).
    compiled_kernels : bool
        Step with the compiled kernels of :mod:`rail_core.compiled` (default when numba
        is available); False = their numpy twins (the same arithmetic, for comparison).

    Attributes
    ----------
    dmodel : NamedStateSpace
        The discrete augmented model actually stepped (input = commanded force).
    k : int
        Index of the current sample; :attr:`x` is ``x_k``.
    """

    def __init__(self, model: NamedStateSpace, dt: float, actuator: ActuatorConfig | None = None,
                 *, acc_noise_std: float = 0.0, defl_noise_std: float = 0.0, seed: int = 0,
                 extra_outputs: Sequence[str] | None = None, compiled_kernels: bool = True):
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f'dt must be a positive sample time, got {dt!r}')
        self.actuator = actuator or ActuatorConfig()
        missing = [nm for nm in MEASURED if nm not in model.output_names]
        if missing:
            raise ValueError(f'model has no measured output(s) {missing}')
        self.dt = float(dt)
        self.dmodel = discretize(augment_with_actuators(model, self.actuator.bandwidth_hz),
                                 self.dt)
        dm = self.dmodel
        if extra_outputs is None:
            extra_outputs = [o for o in COMFORT_MODEL_OUTPUTS if o in dm.output_names]
        self.extra_outputs = tuple(extra_outputs)
        # hot path (compiled kernels, rail_core.compiled): outputs [y; extra] = C x + M w in
        # one call, x_{k+1} = [A B N] @ [x; u; w] with the actuator limits in another
        io = dm.output_index(list(MEASURED) + list(self.extra_outputs))
        self._C_out = np.ascontiguousarray(dm.C[io])
        self._M_out = np.ascontiguousarray(dm.M[io])
        self._n_meas = len(MEASURED)
        self._nu = dm.n_inputs
        self._ABN = np.ascontiguousarray(np.hstack([dm.A, dm.B, dm.N]))
        self._z = np.zeros(self._ABN.shape[1])
        self._k_step = compiled.get('plant_step', compiled_kernels)
        self._k_out = compiled.get('matvec2', compiled_kernels)
        self._k_finite = compiled.get('all_finite', compiled_kernels)
        self._is_acc = np.array([nm.startswith('acc_') for nm in MEASURED])
        self.set_noise(acc_noise_std, defl_noise_std)
        self._rng = np.random.default_rng(seed)
        self.x = np.zeros(dm.n_states)
        self.k = 0
        self.counters = {'force_limited': 0, 'rate_limited': 0, 'passive': 0}

    # ------------------------------------------------------------------ settings
    def set_noise(self, acc_noise_std: float, defl_noise_std: float) -> None:
        for nm, v in (('acc_noise_std', acc_noise_std), ('defl_noise_std', defl_noise_std)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f'{nm} must be a non-negative number, got {v!r}')
        self.acc_noise_std, self.defl_noise_std = float(acc_noise_std), float(defl_noise_std)
        self._noise_std = np.where(self._is_acc, self.acc_noise_std, self.defl_noise_std)

    def set_limits(self, force_limit_n: float | None = None,
                   rate_limit_n_per_s: float | None = None) -> None:
        """Change the actuator limits (the bandwidth is fixed: it is in ``dmodel``)."""
        self.actuator = ActuatorConfig(
            self.actuator.bandwidth_hz,
            self.actuator.force_limit_n if force_limit_n is None else force_limit_n,
            self.actuator.rate_limit_n_per_s if rate_limit_n_per_s is None
            else rate_limit_n_per_s)

    @property
    def actuator(self) -> ActuatorConfig:
        """The actuator model (limits changeable with :meth:`set_limits`)."""
        return self._actuator

    @actuator.setter
    def actuator(self, a: ActuatorConfig) -> None:
        self._actuator = a
        # what the step kernel needs, once per change instead of once per sample
        self._f_lim = float(a.force_limit_n)
        self._du_lim = float(a.rate_limit_n_per_s / a.omega_rad_s)   # max |u - F_k| (N)

    @property
    def n_disturbances(self) -> int:
        return self.dmodel.n_disturbances

    @property
    def applied_forces(self) -> np.ndarray:
        """Forces the actuators apply at the current sample, ``F_k`` (N)."""
        return self.x[-self._nu:].copy()

    @property
    def time_s(self) -> float:
        return self.k * self.dt

    # ------------------------------------------------------------------ sampling
    def measure(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(y_measured, extra)`` at the current sample: 8 measurements with sensor noise
        (MEASURED order) and the noise-free extra outputs (e.g. comfort accelerations)."""
        out = np.empty(self._C_out.shape[0])
        self._k_out(self._C_out, self.x, self._M_out, np.asarray(w, dtype=float), out)
        y, extra = out[:self._n_meas], out[self._n_meas:]
        if self.acc_noise_std or self.defl_noise_std:
            y = y + self._noise_std * self._rng.standard_normal(y.size)
        return y, extra

    def step(self, u_cmd: np.ndarray | None, w: np.ndarray) -> PlantStep:
        """Advance ``x_k -> x_{k+1}`` holding ``u_cmd`` (None = passive: zero command).

        Actuator limits on the held command first: force clip to ``+-force_limit_n``, then
        rate clip to ``F_k +- rate_limit / omega_a`` around the applied forces.
        """
        passive = u_cmd is None
        if passive:
            u = np.zeros(self._nu)
        else:
            u = np.array(u_cmd, dtype=float)        # a copy: the limits write into it
            if u.shape != (self._nu,) or not self._k_finite(u):
                raise ValueError(f'u_cmd must be {self._nu} finite forces, got {u_cmd!r}')
        w = np.asarray(w, dtype=float)
        if w.shape != (self.n_disturbances,):
            raise ValueError(f'w must have {self.n_disturbances} values, got shape {w.shape}')
        flags = self._k_step(self._ABN, self._z, self.x, u, w, self._nu, self._f_lim,
                             self._du_lim)
        fl, rl = bool(flags & 1), bool(flags & 2)
        self.k += 1
        self.counters['force_limited'] += fl
        self.counters['rate_limited'] += rl
        self.counters['passive'] += passive
        return PlantStep(u, fl, rl, passive)


class TrackFeed:
    """Disturbance samples for the plant and the leading-wheelset preview, block-cached.

    Wraps a :class:`rail_core.track.inputs.WheelsetInputStream` (eq. 4.3 form, 37
    channels) and maps its columns onto the model's disturbance names (a reduced or
    Appendix-B model uses a subset).
    """

    def __init__(self, stream, disturbance_names: Sequence[str], preview_names: Sequence[str],
                 block: int = 2000):
        names = list(stream.names)
        missing = [d for d in disturbance_names if d not in names]
        if missing:
            raise ValueError(f'the track stream has no disturbance(s) {missing}')
        self._iw = np.array([names.index(d) for d in disturbance_names], dtype=int)
        self._ip = np.array([names.index(d) for d in preview_names], dtype=int)
        self._stream = stream
        self._block = int(block)
        self._k0 = 0
        self._W = np.zeros((0, len(names)))

    def _row(self, k: int) -> np.ndarray:
        if not (self._k0 <= k < self._k0 + len(self._W)):
            self._k0 = k
            self._W = self._stream.samples(k, self._block)
        return self._W[k - self._k0]

    def w(self, k: int) -> np.ndarray:
        """Model disturbances of sample ``k``."""
        return self._row(k)[self._iw]

    def preview(self, k: int) -> np.ndarray:
        """Leading wheelset's track input of sample ``k`` (preview channel order)."""
        return self._row(k)[self._ip]
