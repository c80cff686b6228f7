"""LQG whose criterion weights are set by the targets themselves (a dual ascent).

The envelope judges a controller by many criteria at once: the Wz ratio at each actuator
position and comfort point, the deflection ratio at every point, the force.  A weighted
LQ/H2 criterion trades them through its weights, and weights tuned by hand or by a search
over a few scalars leave most criteria with margin and one without.  Here the weights are
the Lagrange multipliers of the targets:

    minimise  sum_i lambda_i v_i(K)     v_i = E[z_i^2] / (E[z_i,passive^2] t_i)

over every causal controller ``K`` from the eight measured signals (thesis eq. 4.2, with
their sensor noise), for the track spectrum as white noise through its shaping filters.
``v_i <= 1`` is criterion ``i`` met in the mean-square sense: for a Wz ratio target ``t``
(Wz = (100 sigma_w)^0.3, thesis eq. 2.1) ``t_i = t^(2/0.3)`` on the comfort-filtered
acceleration's variance; for a deflection ratio ``t`` on the deflection's variance,
``t_i = t^2``; the force command and its rate have absolute rms targets (the force limit
and rate limit over a peak factor, :data:`PEAK_FACTOR`, :data:`RATE_PEAK_FACTOR`).  For
fixed ``lambda`` the optimum is an LQG controller (separation principle), and
``g(lambda) = min_K sum lambda_i v_i(K) - sum lambda_i`` is concave in ``lambda``:
:func:`target_weights` climbs it by exponentiated gradient (the gradient is ``v_i - 1`` at
the current optimum), keeping the LQG with the smallest worst ``v``.  Two facts follow and
are reported:

- a controller with every ``v_i <= 1`` meets every target in the mean-square sense;
- ``g(lambda) > 0`` for some ``lambda`` proves that NO causal controller from these
  measurements meets them all (weak duality): the certificate of a target out of reach.
  It needs the Kalman filter of the true noises (:attr:`TargetProblem.dual_is_bound`); with
  peak factors 1 the rms bounds are implied by the limits themselves.

The model is the FULL vehicle model (not reduced) with the actuator lag, driven by the
track model of :mod:`rail_core.control.observer` with the alignment and the delay line from
the front wheelset to the others (sections of a fixed length of track).  The command is the integral of the LQ input (the controller holds ``u`` as a state), so
its rate is a criterion and the sensor noise is not fed through to the force.  The
continuous-time problem chooses the weights; the controller is the discrete LQG with those
weights at the controller rate (:func:`design_target_lqg`).  Where the runtime's limits cut
the command, option ``anti_windup`` says how the controller learns the force applied
(:mod:`rail_core.control.anti_windup`): ``'observer'`` (the filter predicts with it and the
command state holds it), ``'model-recovery'`` (a copy of the vehicle driven by the cut) or
``'none'``.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from rail_core.control.anti_windup import model_recovery
from rail_core.control.controller_file import DEFAULT_OUTPUTS, Controller
from rail_core.control.h2 import weighted_plant
from rail_core.control.lq import dlqr
from rail_core.control.observer import (augment_with_disturbance_model, kalman_filter,
                                        track_disturbance_model, van_loan_noise)
from rail_core.control.observer_form import ObserverForm
from rail_core.model.actuator import ActuatorModel, SensorNoise, with_actuator_dynamics
from rail_core.model.vehicle import MEASURED_OUTPUTS, build_vehicle_model
from rail_core.signals import POSITIONS
from rail_core.sim.simulation import discretize
from rail_core.statespace import NamedStateSpace

__all__ = ['ACC_CHANNELS', 'DEFL_CHANNELS', 'PEAK_FACTOR', 'RATE_PEAK_FACTOR',
           'TARGET_LQG_DEFAULTS', 'ANTI_WINDUP', 'CERTIFICATE_OPTIONS', 'TargetProblem',
           'check_target_options', 'target_problem', 'target_scale', 'lqg_variances',
           'target_weights', 'design_target_lqg', 'lqg_of_multipliers', 'deflection_floor']

#: comfort-filtered accelerations with a Wz target: the four positions, then B1_C, C_C, B2_C
ACC_CHANNELS = tuple(f'acc_{p}' for p in POSITIONS) + ('acc_z_B1_C', 'acc_z_C_C',
                                                        'acc_z_B2_C')
#: deflections with a ratio target (the points of the envelope's deflection criterion)
DEFL_CHANNELS = tuple(f'defl_{p}' for p in POSITIONS) + (
    'defl_b1_centre', 'defl_b2_centre', 'defl_airspring_b1_right', 'defl_airspring_b1_left')
#: rms target of the force = force limit / PEAK_FACTOR (a Gaussian signal exceeds 3 sigma in
#: 0.27 % of samples)
PEAK_FACTOR = 3.0
#: rms target of the command rate = rate limit / RATE_PEAK_FACTOR: the rate limit acts on
#: the sampled command, whose sensor-noise part the continuous design does not see, and a
#: command held at its rate limit leaves the controller's own copy of the command behind
RATE_PEAK_FACTOR = 6.0
#: design options (``rail design --method target-lqg --weights``).  The delay line: second
#: order Pade sections of 0.7 m of track (fewer states than first-order ones for the same
#: phase error, see observer._pade_section).  The section sets the shortest wavelength the
#: line delays right, whatever the speed, and at the envelope's lowest speed the
#: wavelengths the positions' comfort feels are short: 0.7 m sections are within 2 % of
#: sections half as long at 80 km/h, longer ones are not (tests/test_target_lqg.py).  The
#: Kalman filter's fictitious force noise of
#: 300 N keeps the loop stable on the high-fidelity model and with full payload, which the
#: exact-model filter does not.  ``state_noise`` (0: none) is a fictitious white noise of
#: intensity q (1/s) on every state of the filter's model in the scaled coordinates, where
#: each state's passive rms is 1: it bounds how long the filter trusts what it cannot see
#: (the yaw and lateral states the vertical measurements hardly see keep error modes of
#: seconds without it, which hold the forces at their limits after a large disturbance).
#: ``curving_rms`` (m/s^2; 0: none) gives the filter's model the curves: the uncompensated
#: lateral acceleration (the plant's ``qs_lateral_acc``) as a first-order process of that
#: rms and time constant ``curving_s``.  It drives the filter's model only (it is in no
#: predicted variance, and the criteria are those of the track irregularities); the
#: feedback acts on its estimate as on any state it cannot change.  Without it the filter
#: explains the steady roll of a curve by the track and body states it has, and the loop
#: twists the car body (tests/test_target_lqg.py; the figures are in the README).
TARGET_LQG_DEFAULTS = dict(speed_kmh=200.0, scenario='parallel', payload='empty',
                           spectrum='erri-high', wz_positions=0.75, wz_comfort_points=0.85,
                           deflection=1.0, force_limit_n=37e3, rate_limit_n_per_s=2e6,
                           force_peak_factor=PEAK_FACTOR, rate_peak_factor=RATE_PEAK_FACTOR,
                           actuator_bandwidth_hz=20.0, pade_section_m=0.7, pade_order=2,
                           preview=True, alignment=True, input_noise_n=300.0,
                           measurement_noise_scale=1.0, state_noise=0.0,
                           curving_rms=0.5, curving_s=10.0,
                           vehicle={}, iterations=30, step=1.0, anti_windup='observer')
#: how the design learns the force applied where a limit cuts its command
#: (:mod:`rail_core.control.anti_windup`)
ANTI_WINDUP = ('observer', 'model-recovery', 'none')


@dataclass
class TargetProblem:
    """The continuous model of :func:`target_problem` and what the criteria need.

    The state is SCALED: ``x = S x~`` with ``S`` (``state_scale``) the rms of each state when
    the passive track and a white force of the rms force target drive the open loop, and the
    command is ``u = force_rms u~``, its rate ``u' = rate_rms v~``.  Without it the Riccati
    equations of this model (track states of metres, Pade states, forces of kN) are too
    ill-conditioned for the LQ gain to stay optimal (the test of optimality fails).

    ``A, B, N``: the plant (vehicle, actuator lag, track model, comfort-filter states) from
    ``u~``; ``Cz``: the criteria rows (:data:`ACC_CHANNELS` filtered, then
    :data:`DEFL_CHANNELS`); ``Cm``: the measured outputs and ``V`` their noise intensity;
    ``scale``: the passive variance times the target of each row (:func:`target_scale`).
    """
    A: np.ndarray
    B: np.ndarray
    N: np.ndarray
    Cz: np.ndarray
    Cm: np.ndarray
    V: np.ndarray
    scale: np.ndarray
    passive_var: np.ndarray
    force_rms: float
    rate_rms: float
    names: tuple
    state_scale: np.ndarray
    #: Kalman filter robustness: fictitious white force noise at the commands (N, its
    #: intensity's square root), a factor on the sensor noise and a white noise of
    #: intensity ``state_noise`` on every scaled state (none is in the predicted variances,
    #: which have the real noises only)
    input_noise: float = 0.0
    measurement_noise_scale: float = 1.0
    state_noise: float = 0.0
    #: the curving state (``curving_rms``): the last ``n_filter_only`` states, of unit rms,
    #: first order of time constant ``filter_only_s``, driven in the filter's model only
    n_filter_only: int = 0
    filter_only_s: float = 1.0

    @property
    def n_criteria(self) -> int:
        """Rows of ``Cz`` plus the force and its rate."""
        return self.Cz.shape[0] + 2

    @property
    def dual_is_bound(self) -> bool:
        """Whether the dual is a bound: only with the Kalman filter of the true noises is
        each LQG optimal for its multipliers (a detuned filter gives a larger cost)."""
        return (self.input_noise == 0.0 and self.measurement_noise_scale == 1.0
                and self.state_noise == 0.0 and self.n_filter_only == 0)

    @property
    def n_inputs(self) -> int:
        return self.B.shape[1]

    @property
    def kalman_noise(self) -> np.ndarray:
        """The process noise intensity the Kalman filter assumes (scaled states)."""
        G = _noise_factor(self)
        return G @ G.T


def _scenario(name: str) -> str:
    return {'parallel': 'passive', 'passive': 'passive', '1': 'scenario1',
            'scenario1': 'scenario1'}[name]


def _vehicle_plant(scenario: str, opts: dict) -> NamedStateSpace:
    """The vehicle with the actuator lag, from the force commands (no track model)."""
    veh = build_vehicle_model(scenario=_scenario(scenario), payload=opts['payload'],
                              speed_kmh=float(opts['speed_kmh']), form='eq43',
                              **dict(opts['vehicle']))
    return with_actuator_dynamics(veh, ActuatorModel(
        bandwidth_hz=float(opts['actuator_bandwidth_hz'])))


def _plant(scenario: str, opts: dict) -> tuple[NamedStateSpace, np.ndarray, np.ndarray,
                                               np.ndarray]:
    """The design model, its criteria rows, its measured rows, and the column by which the
    uncompensated lateral acceleration (``qs_lateral_acc``) drives its states."""
    speed = float(opts['speed_kmh'])
    pl = _vehicle_plant(scenario, opts)
    keep = list(dict.fromkeys(list(MEASURED_OUTPUTS) + list(ACC_CHANNELS) +
                              list(DEFL_CHANNELS)))
    pl = pl.select(outputs=keep)
    # the rear wheelsets see the front's track later: a Pade delay line whose sections are
    # a fixed length of track (the phase error depends on the wavelength, not the speed)
    section = float(opts['pade_section_m']) / (speed / 3.6)
    dist = track_disturbance_model(speed / 3.6, opts['spectrum'], preview=bool(opts['preview']),
                                   delays_s=pl.meta['wheelset_delays_s'],
                                   pade_section_s=section, lateral=bool(opts['alignment']),
                                   pade_order=int(opts['pade_order']),
                                   disturbance_names=pl.disturbance_names)
    aug = augment_with_disturbance_model(pl, dist, track_outputs=False)
    mw, Cz, _ = weighted_plant(aug, [(a, 'comfort', 1.0) for a in ACC_CHANNELS])
    Cd = mw.C[mw.output_index(list(DEFL_CHANNELS))]
    # the vehicle's states come first in the augmented and weighted models
    qs = np.zeros(mw.n_states)
    qs[:pl.n_states] = pl.N[:, pl.disturbance_index(['qs_lateral_acc'])[0]]
    return mw, np.vstack([Cz, Cd]), mw.C[mw.output_index(list(MEASURED_OUTPUTS))], qs


_POSITIVE = ('speed_kmh', 'wz_positions', 'wz_comfort_points', 'deflection', 'force_limit_n',
             'rate_limit_n_per_s', 'force_peak_factor', 'rate_peak_factor',
             'actuator_bandwidth_hz', 'pade_section_m', 'measurement_noise_scale', 'step',
             'curving_s')


def check_target_options(options: dict | None) -> dict:
    """``options`` over :data:`TARGET_LQG_DEFAULTS`, checked: ValueError naming the first
    key that is unknown or out of range."""
    options = dict(options or {})
    unknown = sorted(set(options) - set(TARGET_LQG_DEFAULTS))
    if unknown:
        raise ValueError(f'unknown target-lqg option(s) {unknown}; known: '
                         f'{sorted(TARGET_LQG_DEFAULTS)}')
    opts = dict(TARGET_LQG_DEFAULTS, **options)
    for k in _POSITIVE:
        v = opts[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or v <= 0:
            raise ValueError(f'option {k} must be a positive number, got {v!r}')
    for k in ('input_noise_n', 'state_noise', 'curving_rms'):
        v = opts[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or v < 0:
            raise ValueError(f'option {k} must be a number >= 0, got {v!r}')
    it = opts['iterations']
    if isinstance(it, bool) or not isinstance(it, int) or it < 1:
        raise ValueError(f'option iterations must be a positive integer, got {it!r}')
    if opts['pade_order'] not in (1, 2) or isinstance(opts['pade_order'], bool):
        raise ValueError(f"option pade_order must be 1 or 2, got {opts['pade_order']!r}")
    for k in ('preview', 'alignment'):
        if not isinstance(opts[k], bool):
            raise ValueError(f'option {k} must be true or false, got {opts[k]!r}')
    if opts['scenario'] not in ('parallel', '1', 'scenario1'):
        raise ValueError(f"option scenario must be 'parallel' or '1', got "
                         f"{opts['scenario']!r}")
    if opts['payload'] not in ('empty', 'full'):
        raise ValueError(f"option payload must be 'empty' or 'full', got {opts['payload']!r}")
    if not str(opts['spectrum']).startswith('erri-'):
        raise ValueError(f"option spectrum must be an ERRI spectrum (erri-low, erri-high), got "
                         f"{opts['spectrum']!r}")
    if opts['anti_windup'] not in ANTI_WINDUP:
        raise ValueError(f"option anti_windup must be one of {list(ANTI_WINDUP)}, got "
                         f"{opts['anti_windup']!r}")
    if not isinstance(opts['vehicle'], dict):
        raise ValueError(f"option vehicle must be a mapping of vehicle model settings, got "
                         f"{opts['vehicle']!r}")
    clash = sorted(set(opts['vehicle']) & {'scenario', 'payload', 'speed_kmh', 'form'})
    if clash:
        raise ValueError(f'option vehicle must not set {clash}: they are options of their own '
                         f'(the form is eq43)')
    return opts


def target_scale(opts: dict, passive_var: np.ndarray) -> np.ndarray:
    """Each criterion row's passive variance times its target: ``t^(2/0.3)`` for a Wz
    ratio ``t`` (Wz = (100 sigma)^0.3), ``t^2`` for a deflection ratio."""
    t_acc = [float(opts['wz_positions'])] * 4 + [float(opts['wz_comfort_points'])] * 3
    t = np.array([x ** (2 / 0.3) for x in t_acc] + [float(opts['deflection']) ** 2] *
                 len(DEFL_CHANNELS))
    return passive_var * t


def target_problem(options: dict | None = None, rate_hz: float = 1000.0) -> TargetProblem:
    """The problem of ``options`` (:data:`TARGET_LQG_DEFAULTS`); the passive reference is the
    original passive vehicle on the same track model (as in the evaluation)."""
    import scipy.linalg as sla
    opts = check_target_options(options)
    passive, Czp, _, _ = _plant('passive', opts)
    P = sla.solve_continuous_lyapunov(passive.A, -passive.N @ passive.N.T)
    var_p = np.einsum('ij,jk,ik->i', Czp, P, Czp)
    mw, Cz, Cm, qs = _plant(str(opts['scenario']), opts)
    noise = SensorNoise()
    V = np.diag([noise.std_of(m) ** 2 / rate_hz for m in MEASURED_OUTPUTS])
    f_rms = float(opts['force_limit_n']) / float(opts['force_peak_factor'])
    r_rms = float(opts['rate_limit_n_per_s']) / float(opts['rate_peak_factor'])
    Bf = mw.B * f_rms
    P = sla.solve_continuous_lyapunov(mw.A, -(mw.N @ mw.N.T + Bf @ Bf.T))
    S = np.sqrt(np.clip(np.diag(P), 0.0, None))
    S = np.where(S > 0, S, 1.0)
    A, B, N = mw.A / S[:, None] * S[None, :], Bf / S[:, None], mw.N / S[:, None]
    Cz, Cm = Cz * S[None, :], Cm * S[None, :]
    n_extra = 0
    if float(opts['curving_rms']) > 0:
        A, B, N, Cz, Cm, S = _with_filter_state(A, B, N, Cz, Cm, S,
                                                qs * float(opts['curving_rms']) / S,
                                                float(opts['curving_s']))
        n_extra = 1
    return TargetProblem(A, B, N, Cz, Cm, V, target_scale(opts, var_p), var_p, f_rms, r_rms,
                         ACC_CHANNELS + DEFL_CHANNELS + ('force', 'force_rate'), S,
                         float(opts['input_noise_n']), float(opts['measurement_noise_scale']),
                         float(opts['state_noise']), n_extra, float(opts['curving_s']))


def _with_filter_state(A, B, N, Cz, Cm, S, column: np.ndarray, tau: float):
    """The scaled model with one more state ``c`` of unit rms, ``c' = -c / tau`` (+ its
    white noise, the Kalman filter's alone: :func:`_noise_factor`), which drives the
    others through ``column``; no criterion and no measurement reads it directly, and
    its scale is 1."""
    n = A.shape[0]
    A = np.block([[A, column[:, None]], [np.zeros((1, n)), -np.ones((1, 1)) / tau]])
    return (A, np.vstack([B, np.zeros((1, B.shape[1]))]),
            np.vstack([N, np.zeros((1, N.shape[1]))]),
            np.hstack([Cz, np.zeros((Cz.shape[0], 1))]),
            np.hstack([Cm, np.zeros((Cm.shape[0], 1))]), np.concatenate([S, [1.0]]))


def _augmented(p: TargetProblem):
    """States ``[x~; u~]``, input ``v~`` (``u~' = (rate_rms / force_rms) v~``)."""
    n, m = p.A.shape[0], p.n_inputs
    A = np.block([[p.A, p.B], [np.zeros((m, n + m))]])
    B = np.vstack([np.zeros((n, m)), np.eye(m) * (p.rate_rms / p.force_rms)])
    return A, B


def _lq_weights(p: TargetProblem, lam: np.ndarray):
    """``(Q, R)`` on ``[x~; u~]`` and ``v~`` of the multipliers ``lam``: the criteria
    ``v_i`` with the mean square of the four forces and of their rates over their targets."""
    nz, m = p.Cz.shape[0], p.n_inputs
    w = lam[:nz] / p.scale
    Q = np.zeros((p.A.shape[0] + m,) * 2)
    Q[:-m, :-m] = p.Cz.T @ (w[:, None] * p.Cz)
    Q[-m:, -m:] = lam[nz] / m * np.eye(m)
    R = lam[nz + 1] / m * np.eye(m)
    return Q, R


def _kalman_continuous(p: TargetProblem) -> np.ndarray:
    import scipy.linalg as sla
    V = p.V * p.measurement_noise_scale
    Y = sla.solve_continuous_are(p.A.T, p.Cm.T, p.kalman_noise, V)
    return Y @ p.Cm.T @ np.linalg.inv(V)


def lqg_variances(p: TargetProblem, lam: np.ndarray, L: np.ndarray | None = None):
    """``(v, K)``: the normalised criteria (``v_i <= 1`` met) of the continuous LQG of
    multipliers ``lam``, and its state feedback on ``[x~^; u~]``.  ``L``: the Kalman gain
    (:func:`_kalman_continuous`, computed when not given)."""
    import scipy.linalg as sla
    Aa, Ba = _augmented(p)
    Q, R = _lq_weights(p, lam)
    X = sla.solve_continuous_are(Aa, Ba, Q, R)
    K = np.linalg.solve(R, Ba.T @ X)
    L = _kalman_continuous(p) if L is None else L
    n, m, q = p.A.shape[0], p.n_inputs, p.Cm.shape[0]
    Kx, Ku = K[:, :n], K[:, n:]
    g = p.rate_rms / p.force_rms
    # closed loop on [x; e; u], e = x - x^:  v = -Kx (x - e) - Ku u,  u' = g v
    Acl = np.block([[p.A, np.zeros((n, n)), p.B],
                    [np.zeros((n, n)), p.A - L @ p.Cm, np.zeros((n, m))],
                    [-g * Kx, g * Kx, -g * Ku]])
    G = np.block([[p.N, np.zeros((n, q))], [p.N, -L], [np.zeros((m, p.N.shape[1] + q))]])
    W = sla.block_diag(np.eye(p.N.shape[1]), p.V)
    P = sla.solve_continuous_lyapunov(Acl, -G @ W @ G.T)
    P = 0.5 * (P + P.T)
    Px, Pu = P[:n, :n], P[-m:, -m:]
    Cv = np.hstack([-Kx, Kx, -Ku])
    v = np.concatenate([np.einsum('ij,jk,ik->i', p.Cz, Px, p.Cz) / p.scale,
                        [np.trace(Pu) / m, np.trace(Cv @ P @ Cv.T) / m]])
    return v, K


def target_weights(p: TargetProblem, iterations: int = 40, step: float = 1.0,
                   progress=None, L: np.ndarray | None = None) -> dict:
    """The multipliers of the LQG with the smallest worst criterion found by exponentiated
    gradient ascent of the dual ``g``; returns ``lam``, its criteria ``v``, ``worst``
    (max v), ``dual`` (the largest ``g`` seen: > 0 proves the targets out of reach when
    :attr:`TargetProblem.dual_is_bound`) and the iteration history of ``worst``.  ``L``:
    the continuous Kalman gain, which does not depend on the targets (computed when not
    given)."""
    if not (isinstance(iterations, int) and iterations >= 1):
        raise ValueError(f'iterations must be a positive integer, got {iterations!r}')
    if not (math.isfinite(step) and step > 0):
        raise ValueError(f'step must be positive, got {step!r}')
    L = _kalman_continuous(p) if L is None else L
    lam = np.full(p.n_criteria, 1.0 / p.n_criteria)
    best, dual, history = None, -math.inf, []
    for it in range(iterations):
        v, _ = lqg_variances(p, lam, L)
        dual = max(dual, float(lam @ v) - 1.0)
        worst = float(v.max())
        history.append(worst)
        if best is None or worst < best[0]:
            best = (worst, lam.copy(), v)
        if progress:
            progress(it + 1, iterations, worst)
        lam = lam * np.exp(step * np.clip(v - 1.0, -5.0, 5.0))
        lam /= lam.sum()
    worst, lam, v = best
    return dict(lam=lam, v=v, worst=worst, dual=dual, history=history)


def _discrete_controller(p: TargetProblem, lam: np.ndarray, rate_hz: float, provenance: dict,
                         force_limit_n: float, rate_limit_n_per_s: float) -> Controller:
    """The discrete LQG of ``lam``: current-form Kalman filter of the plant (the command is
    known to it) and ``v = -Kx x^[k|k] - Ku u[k-1]``, ``u[k] = u[k-1] + dt v``; designed in
    the scaled coordinates, returned in physical ones (state ``[x^; u]``, forces in N),
    with the anti-windup that gives the filter and the command state the applied force."""
    dt = 1.0 / rate_hz
    n, m = p.A.shape[0], p.n_inputs
    # ZOH of the scaled plant and Van Loan of the Kalman filter's noise
    G = _noise_factor(p)
    dmodel = discretize(NamedStateSpace.build(p.A, p.B, None, p.Cm, None, None,
                                              output_names=list(MEASURED_OUTPUTS)), dt)
    dmodel = dmodel.with_(meta=dict(
        dmodel.meta, process_noise_Qd=van_loan_noise(p.A, G, np.eye(G.shape[1]), dt)))
    Ad, Bd = dmodel.A, dmodel.B
    R = np.diag([SensorNoise().std_of(x) ** 2 for x in MEASURED_OUTPUTS])
    kf = kalman_filter(dmodel, list(MEASURED_OUTPUTS), measurement_noise=R,
                       measurement_noise_scale=p.measurement_noise_scale)
    g = p.rate_rms / p.force_rms
    # [x~; u~_prev] from v~: u~ = u~_prev + dt g v~
    Aa = np.block([[Ad, Bd], [np.zeros((m, n)), np.eye(m)]])
    Ba = np.vstack([Bd * dt * g, np.eye(m) * dt * g])
    Q, Rv = _lq_weights(p, lam)
    K, _, _ = dlqr(Aa, Ba, Q * dt, Rv * dt)
    Kx, Ku = K[:, :n], K[:, n:]
    # the controller file's matrices from the sampled model and the gains (its reader
    # computes the same ones from the same form), the filter and the command state
    # predicting with the applied force (anti-windup); state [x^; u] = T s in physical
    # coordinates, u[k] = force_rms u~[k]
    T = np.concatenate([p.state_scale, np.full(m, p.force_rms)])
    form = ObserverForm(p.A, p.B, p.Cm, kf.K_f, dt * g * Kx, dt * g * Ku, T, p.force_rms)
    Ac, Bc, Cc, Dc, Ec = form.matrices(dt)
    prov = dict(provenance)
    prov['controller_spectral_radius'] = float(np.max(np.abs(np.linalg.eigvals(Ac))))
    if prov['controller_spectral_radius'] >= 1.0:
        prov['allow_unstable_controller'] = True
    return Controller(Ac, Bc, Cc, Dc, rate_hz, input_names=tuple(MEASURED_OUTPUTS),
                      output_names=tuple(DEFAULT_OUTPUTS),
                      output_units=('N',) * len(DEFAULT_OUTPUTS),
                      force_limit_n=force_limit_n, rate_limit_n_per_s=rate_limit_n_per_s,
                      provenance=prov, Ec=Ec, observer_form=form)


def _noise_factor(p: TargetProblem) -> np.ndarray:
    """``G`` with ``G G' = `` :attr:`TargetProblem.kalman_noise`: the track's white noise,
    the fictitious force noise, the filter-only states' noise (``sqrt(2 / tau)`` on each,
    of unit rms) and, with ``state_noise`` q > 0, ``sqrt(q) I``."""
    G = [p.N, p.B * (p.input_noise / p.force_rms)]
    if p.n_filter_only:
        E = np.zeros((p.A.shape[0], p.n_filter_only))
        E[-p.n_filter_only:] = math.sqrt(2.0 / p.filter_only_s) * np.eye(p.n_filter_only)
        G.append(E)
    if p.state_noise > 0:
        G.append(math.sqrt(p.state_noise) * np.eye(p.A.shape[0]))
    return np.hstack(G)


def _report(p: TargetProblem, res: dict) -> dict:
    v = res['v']
    nacc = len(ACC_CHANNELS)
    ratio = [float(x) for x in np.sqrt(v[:p.Cz.shape[0]] * p.scale / p.passive_var)]
    return dict(wz_ratio={c: r ** 0.3 for c, r in zip(ACC_CHANNELS, ratio[:nacc])},
                rms_deflection_ratio=dict(zip(DEFL_CHANNELS, ratio[nacc:])),
                force_rms_n=float(math.sqrt(v[-2]) * p.force_rms),
                rate_rms_n_per_s=float(math.sqrt(v[-1]) * p.rate_rms),
                worst_normalised=res['worst'], dual=res['dual'],
                dual_is_bound=p.dual_is_bound,
                force_rms_target_n=p.force_rms, rate_rms_target_n_per_s=p.rate_rms,
                multipliers=dict(zip(p.names, (float(x) for x in res['lam']))))


def design_target_lqg(options: dict, rate_hz: float = 1000.0, progress=None) -> Controller:
    """The target-weighted LQG controller of ``options`` (:data:`TARGET_LQG_DEFAULTS`) at
    ``rate_hz``; its provenance holds the predicted criteria (``predicted``)."""
    opts = check_target_options(options)
    p = target_problem(opts, rate_hz)
    res = target_weights(p, int(opts['iterations']), float(opts['step']), progress)
    prov = dict(method='target-lqg', options=opts, design_model_states=p.A.shape[0],
                design_model='full vehicle model with the actuator lag, the ERRI track '
                             'model with the alignment and the delay line from the front '
                             'wheelset, and the comfort filters',
                criterion='LQG with the targets\' dual multipliers as weights: comfort-'
                          'filtered accelerations at the positions and B1_C, C_C, B2_C, '
                          'deflections, force and force rate',
                predicted=_report(p, res))
    return _controller(p, opts, res['lam'], rate_hz, prov)


def lqg_of_multipliers(options: dict, multipliers: dict, rate_hz: float = 1000.0
                       ) -> Controller:
    """The LQG of ``options`` with the given multipliers (a design's
    ``provenance['predicted']['multipliers']``, by criterion name) instead of those of the
    dual ascent: the design's last step alone, seconds instead of minutes, which rebuilds a
    design from its provenance.  ValueError for a missing, unknown or negative multiplier."""
    opts = check_target_options(options)
    p = target_problem(opts, rate_hz)
    if not isinstance(multipliers, dict):
        raise ValueError(f'multipliers must be an object by criterion, got '
                         f'{type(multipliers).__name__}')
    missing = [n for n in p.names if n not in multipliers]
    unknown = sorted(set(multipliers) - set(p.names))
    if missing or unknown:
        raise ValueError(f'multipliers: missing {missing}, unknown {unknown}')
    try:
        lam = np.array([multipliers[n] for n in p.names], dtype=float)
    except (TypeError, ValueError):
        raise ValueError('multipliers must be numbers') from None
    if not (np.all(np.isfinite(lam)) and np.all(lam >= 0) and lam.sum() > 0):
        raise ValueError('multipliers must be finite, non-negative and not all zero')
    prov = dict(method='target-lqg', options=opts, design_model_states=p.A.shape[0],
                multipliers=dict(zip(p.names, lam.tolist())),
                criterion='LQG of the given multipliers (no dual ascent)')
    return _controller(p, opts, lam, rate_hz, prov)


def _controller(p: TargetProblem, opts: dict, lam: np.ndarray, rate_hz: float,
                prov: dict) -> Controller:
    """The discrete LQG of ``lam`` with the anti-windup ``opts`` asks for."""
    c = _discrete_controller(p, lam, rate_hz, prov, float(opts['force_limit_n']),
                             float(opts['rate_limit_n_per_s']))
    if opts['anti_windup'] == 'none':
        return dataclasses.replace(c, Ec=None)
    if opts['anti_windup'] == 'model-recovery':
        plant = _vehicle_plant(str(opts['scenario']), opts)
        return model_recovery(c, plant.select(outputs=list(MEASURED_OUTPUTS)))
    return c


#: what a deflection floor search sets: the dual is a bound only with the Kalman filter of
#: the true noises, and the limits themselves bound the rms force and rate
CERTIFICATE_OPTIONS = dict(input_noise_n=0.0, measurement_noise_scale=1.0, state_noise=0.0,
                           curving_rms=0.0,
                           force_peak_factor=1.0, rate_peak_factor=1.0)


def deflection_floor(options: dict | None = None, low: float = 0.5, high: float = 1.2,
                     steps: int = 4, progress=None) -> dict:
    """How low the rms deflection ratio can go with the comfort targets of ``options``.

    Bisection on the deflection target between ``low`` and ``high`` with the certificate
    settings (:data:`CERTIFICATE_OPTIONS`): a target whose dual is positive is out of reach
    for any controller from the eight measurements (on the model), one whose design meets
    every criterion (worst <= 1) is reachable, and between them the floor lies; a target
    the ascent decides neither way (its iterations ran out) ends the search there.
    Feasibility only grows with the target, so ``out_of_reach < floor <= met``.

    Returns ``out_of_reach`` (the largest target proven out of reach, or None),
    ``met`` (the smallest target met, or None), ``undecided`` (a target neither proven nor
    met, or None) and ``runs`` (per target: ``deflection``, ``dual``, ``worst``).
    ``progress(text)`` is called before each design.
    """
    opts = check_target_options(dict(options or {}, **CERTIFICATE_OPTIONS))
    for name, v in (('low', low), ('high', high)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f'{name} must be a positive deflection ratio, got {v!r}')
    if not low < high:
        raise ValueError(f'low ({low:g}) must be below high ({high:g})')
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
        raise ValueError(f'steps must be an integer >= 0, got {steps!r}')
    runs, lo, hi, undecided = [], None, None, None
    # one model and Kalman gain for every target: a target only rescales its criteria
    base = target_problem(opts)
    L = _kalman_continuous(base)

    def judge(target):
        if progress:
            progress(f'deflection target {target:.4g}')
        p = dataclasses.replace(base, scale=target_scale(dict(opts, deflection=float(target)),
                                                         base.passive_var))
        res = target_weights(p, int(opts['iterations']), float(opts['step']), L=L)
        runs.append(dict(deflection=float(target), dual=res['dual'], worst=res['worst']))
        return 'out' if res['dual'] > 0 else 'met' if res['worst'] <= 1.0 else None

    for target in (low, high):
        verdict = judge(target)
        if verdict == 'out':
            lo = target if lo is None else max(lo, target)
        elif verdict == 'met':
            hi = target if hi is None else min(hi, target)
    if lo is not None and hi is not None and lo < hi:
        for _ in range(steps):
            mid = 0.5 * (lo + hi)
            verdict = judge(mid)
            if verdict == 'out':
                lo = mid
            elif verdict == 'met':
                hi = mid
            else:
                undecided = mid
                break
    return dict(out_of_reach=lo, met=hi, undecided=undecided, runs=runs,
                options={k: v for k, v in opts.items() if k != 'deflection'})
