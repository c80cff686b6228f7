"""Linear quadratic design as in thesis Chapter 9, its rank-3 finding, and LQ + Kalman.

Thesis LQ (Section 9.3): output weighting ``y = W y_p`` (Table 9.1 weights) and the
criterion of eq. 9.11/9.12

    V(L) = int (y' Q y + delta u' u) dt
         = int (x' C'QC x + 2 x' C'QD u + u' (D'QD + delta I) u) dt        (eq. 9.13)

(``lqry`` with the cross term from ``D``), minimised by state feedback ``u = -L x`` on a
reduced design model.  Without ``delta`` the criterion of eq. 9.7-9.10 needs ``D'D`` positive
definite, and :func:`rank_dtd` reproduces the thesis's finding that its rank is 3 with a
rigid car body (warp -- the twist pattern FR - FL - RR + RL -- cannot be accelerated):
:func:`rank3_finding` reports our default model (with car-body torsion, rank 4) and the
model without torsion modes (``flex_torsion=0``, rank 3).

Design model (default): our vehicle model with the 20 Hz first-order actuator lag (104
states), reduced by frequency-weighted balanced truncation (:func:`rail_core.reduction.
reduce_fwbt`, thesis weights of Section 8.3.3: H_C,z on accelerations, H_bp eq. 8.15 on
deflections; balanced on the control inputs) to 24 states, with the eight measurements,
the comfort-point accelerations and the comfort-point deflections as outputs.  With the
actuator lag ``D = 0`` (the force is a state), so the cross term vanishes and the
``delta`` penalty is what makes the problem regular; ``actuator_lag=False`` gives the
thesis's own form (``D != 0``).

The continuous criterion is sampled exactly for the zero-order-hold controller
(:func:`sampled_lq_weights`, Van Loan) and solved with the discrete Riccati equation.

Registered designs:

- ``lq-thesis``: Table 9.1 weights, ``delta = 1e-10``, 4 actuators; the thesis assumed the
  full state measured -- :func:`thesis_full_state_evaluation` reproduces that evaluation
  (on the design model, true states); the controller FILE needs measured signals, so the
  state there comes from the Kalman filter of :mod:`rail_core.control.observer` (no feed-forward of
  the estimated track states: the thesis gain only).
- ``lq-thesis-3act``: the same with the rear-left actuator removed (Table 9.4 weights).
- ``lq-kalman``: the thesis criterion on the design model augmented with the track model
  (so the gain also acts on the estimated track states), Kalman filter, tuned weights.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from rail_core.model.actuator import ActuatorModel, SensorNoise, with_actuator_dynamics
from rail_core.control.controller_file import Controller
from rail_core.statespace import NamedStateSpace
from rail_core.model.vehicle import MEASURED_OUTPUTS
from rail_core.signals import POSITIONS

__all__ = ['DESIGN_OUTPUTS', 'reduced_design_model', 'lqr', 'dlqr', 'lqry',
           'sampled_lq_weights', 'thesis_output_weights', 'rank_dtd', 'rank3_finding',
           'DesignSet', 'design_set', 'lq_thesis_gain', 'design_lq_thesis', 'design_lq_kalman',
           'thesis_full_state_evaluation', 'THESIS_WEIGHTS_4ACT', 'THESIS_WEIGHTS_3ACT',
           'LQ_KALMAN_DEFAULTS']

ACC = [m for m in MEASURED_OUTPUTS if m.startswith('acc')]
DEFL = [m for m in MEASURED_OUTPUTS if m.startswith('defl')]
COMFORT_ACC = ['acc_z_B1_C', 'acc_z_C_C', 'acc_z_B2_C', 'acc_z_B1_R', 'acc_z_B1_L']
COMFORT_DEFL = ['defl_b1_centre', 'defl_b2_centre', 'defl_airspring_b1_right',
                'defl_airspring_b1_left']
#: outputs kept in the design model
DESIGN_OUTPUTS = tuple(MEASURED_OUTPUTS) + tuple(COMFORT_ACC) + tuple(COMFORT_DEFL)
#: Table 9.1 (4 actuators) / Table 9.4 (3 actuators): per position FR, FL, RR, RL
#: delta: the thesis's 1e-10 was relative to ITS output scaling; on our model 1e-10 asks
#: for ~200 kN and destabilises the full model with the Kalman filter; 1e-5 gives forces of
#: 1-4 kN, the thesis's range (Table 9.2: 0.6-1.6 kN).  actuator_lag=False: the thesis form
#: y = Cx + Du with the cross term of eq. 9.13.
THESIS_WEIGHTS_4ACT = dict(deflection=(100, 100, 2000, 2000), acceleration=(1, 1, 0.2, 0.2),
                           delta=1e-5, actuator_lag=False)
THESIS_WEIGHTS_3ACT = dict(deflection=(200, 200, 1700, 1700),
                           acceleration=(0.7, 0.8, 0.3, 0.3), delta=1e-5, actuator_lag=False)


# ====================================================================== design model
def balanced_residualization(model: NamedStateSpace, order: int, input_scale, output_scale,
                             hsv_rtol: float = 1e-10):
    """Balanced singular-perturbation approximation (Fernando & Nicholson; Liu & Anderson).

    Gramians of ``(A, [B N] diag(input_scale), diag(output_scale) C)``; square-root
    balancing of the minimal part (Hankel singular values above ``hsv_rtol`` x the largest),
    then the ``order`` leading balanced states are kept and the others RESIDUALISED
    (``x_2' = 0``): the DC gain of every channel is exact -- in particular the accelerations
    keep their zero static gain, which truncation (Section 8.3.1 "State Removal") loses.

    Returns ``(reduced, hsv)``.
    """
    A, G = model.A, np.hstack([model.B, model.N])
    si = np.asarray(input_scale, float)
    so = np.asarray(output_scale, float)
    Gs, Cs = G * si[None, :], model.C * so[:, None]
    P = sla.solve_continuous_lyapunov(A, -Gs @ Gs.T)
    Q = sla.solve_continuous_lyapunov(A.T, -Cs.T @ Cs)

    def factor(X):
        w, U = np.linalg.eigh(0.5 * (X + X.T))
        w = np.clip(w, 0, None)
        return U * np.sqrt(w)[None, :]
    Lc, Lo = factor(P), factor(Q)
    W, sig, Vt = np.linalg.svd(Lo.T @ Lc)
    nmin = int(np.sum(sig > hsv_rtol * sig[0]))
    W, sig, V = W[:, :nmin], sig[:nmin], Vt[:nmin].T
    r = min(int(order), nmin)
    T1 = Lc @ V[:, :r] / np.sqrt(sig[:r])[None, :]
    Ti1 = (W[:, :r] / np.sqrt(sig[:r])[None, :]).T @ Lo.T
    # complete to a full similarity transform with T2 spanning null(Ti1), so that the
    # residualisation covers the weak balanced states AND the non-minimal part (exact DC)
    T2 = sla.null_space(Ti1)
    T = np.hstack([T1, T2])
    Ti = np.linalg.solve(T, np.eye(T.shape[0]))
    Ab, Gb, Cb = Ti @ A @ T, Ti @ G, model.C @ T
    Db = np.hstack([model.D, model.M])
    if r < A.shape[0]:
        A11, A12, A21, A22 = Ab[:r, :r], Ab[:r, r:], Ab[r:, :r], Ab[r:, r:]
        X = np.linalg.solve(A22, np.hstack([A21, Gb[r:]]))
        Ar = A11 - A12 @ X[:, :r]
        Gr = Gb[:r] - A12 @ X[:, r:]
        Cr = Cb[:, :r] - Cb[:, r:] @ X[:, :r]
        Dr = Db - Cb[:, r:] @ X[:, r:]
    else:
        Ar, Gr, Cr, Dr = Ab, Gb, Cb, Db
    m = model.n_inputs
    red = NamedStateSpace.build(
        Ar, Gr[:, :m], Gr[:, m:], Cr, Dr[:, :m], Dr[:, m:],
        state_names=[f'bspa_{i + 1}' for i in range(r)], input_names=model.input_names,
        input_units=model.input_units, disturbance_names=model.disturbance_names,
        disturbance_units=model.disturbance_units, output_names=model.output_names,
        output_units=model.output_units, meta=dict(model.meta))
    return red, sig


def _track_input_scale(model: NamedStateSpace, speed_mps: float, spectrum: str = 'erri-high'):
    """Per-disturbance rms (m, m/s, rad, rad/s) of the ERRI shaping filters; 0 elsewhere."""
    from rail_core.control.observer import shaping_filter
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


#: typical actuator force (N) balancing the control path against the track path
FORCE_SCALE_N = 2e3


@functools.lru_cache(maxsize=16)
def _design_model_cached(scenario, speed_kmh, payload, order, actuator_lag, bandwidth_hz,
                         flex_torsion, method):
    from rail_core.reduction import reduce_fwbt, thesis_weights
    from rail_core.model.vehicle import build_vehicle_model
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


#: relative importance of deflection (m) to acceleration (m/s^2) in the balancing (eq. 8.15 K)
DEFLECTION_SCALE = 317.0


def reduced_design_model(scenario: str = 'parallel', speed_kmh: float = 200.0,
                         payload: str = 'empty', order: int = 24, actuator_lag: bool = True,
                         bandwidth_hz: float = 20.0, flex_torsion: int | None = None,
                         method: str = 'bspa') -> NamedStateSpace:
    """The reduced continuous design model (cached); see the module docstring."""
    if not (isinstance(order, (int, np.integer)) and 2 <= order <= 60):
        raise ValueError(f'order must be an integer in 2..60, got {order!r}')
    if scenario not in ('parallel', '1', 'scenario1', 'passive'):
        raise ValueError(f"scenario must be 'parallel' or '1', got {scenario!r}")
    return _design_model_cached(scenario, float(speed_kmh), payload, int(order),
                                bool(actuator_lag), float(bandwidth_hz), flex_torsion,
                                str(method))


# ====================================================================== LQ
def _check_square(name, M, n):
    M = np.atleast_2d(np.asarray(M, float))
    if M.shape != (n, n) or not np.all(np.isfinite(M)):
        raise ValueError(f'{name} must be a finite {n}x{n} matrix, got shape {M.shape}')
    return M


def _lq_args(A, B, Q, R, N):
    A = np.atleast_2d(np.asarray(A, float))
    B = np.atleast_2d(np.asarray(B, float))
    n, m = B.shape
    if A.shape != (n, n):
        raise ValueError(f'A must be {n}x{n} to match B, got {A.shape}')
    Q = _check_square('Q', Q, n)
    R = _check_square('R', R, m)
    N = np.zeros((n, m)) if N is None else np.asarray(N, float).reshape(n, m)
    if np.min(np.linalg.eigvalsh(0.5 * (R + R.T))) <= 0:
        raise ValueError('R must be positive definite (thesis eq. 9.10: D\'D is singular; add '
                         'the delta penalty of eq. 9.11)')
    return A, B, Q, R, N


def lqr(A, B, Q, R, N=None):
    """Continuous LQ (eq. 9.5): ``u = -L x`` minimising ``int x'Qx + u'Ru + 2x'Nu``.

    Returns ``(L, S, E)``: gain, Riccati solution, closed-loop eigenvalues (as Matlab ``lqr``).
    """
    A, B, Q, R, N = _lq_args(A, B, Q, R, N)
    S = sla.solve_continuous_are(A, B, Q, R, s=N)
    L = np.linalg.solve(R, B.T @ S + N.T)
    return L, S, np.linalg.eigvals(A - B @ L)


def dlqr(A, B, Q, R, N=None):
    """Discrete LQ: ``u[k] = -L x[k]`` minimising ``sum x'Qx + u'Ru + 2x'Nu``; ``(L, S, E)``."""
    A, B, Q, R, N = _lq_args(A, B, Q, R, N)
    S = sla.solve_discrete_are(A, B, Q, R, s=N)
    L = np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A + N.T)
    return L, S, np.linalg.eigvals(A - B @ L)


def lqry_weights(C, D, Q, R, N=None):
    """Output weighting (eq. 9.6, 9.13): state weights of ``y'Qy + u'Ru + 2y'Nu``.

    ``Qx = C'QC``, ``Nx = C'QD + C'N``, ``Rx = R + D'QD + D'N + N'D``.
    """
    C, D = np.atleast_2d(C), np.atleast_2d(D)
    p, m = D.shape
    Q = _check_square('Q', Q, p)
    R = _check_square('R', R, m)
    N = np.zeros((p, m)) if N is None else np.asarray(N, float).reshape(p, m)
    return C.T @ Q @ C, R + D.T @ Q @ D + D.T @ N + N.T @ D, C.T @ Q @ D + C.T @ N


def lqry(model: NamedStateSpace, Q, R, N=None, outputs=None):
    """Matlab ``lqry`` on a continuous model's outputs (all or ``outputs``); ``(L, S, E)``."""
    m = model if outputs is None else model.select(outputs=list(outputs))
    Qx, Rx, Nx = lqry_weights(m.C, m.D, Q, R, N)
    return lqr(m.A, m.B, Qx, Rx, Nx)


def sampled_lq_weights(A, B, Qx, Rx, Nx, dt):
    """Exact ZOH sampling of a continuous LQ criterion (Van Loan 1978).

    ``int_0^dt [x;u]' [[Qx, Nx],[Nx', Rx]] [x;u] dt`` with ``u`` held: returns ``(Qd, Rd, Nd)``.
    """
    n, m = np.shape(B)
    F = np.zeros((n + m, n + m))
    F[:n, :n] = A
    F[:n, n:] = B
    W = np.block([[Qx, Nx], [Nx.T, Rx]])
    k = n + m
    Mv = np.zeros((2 * k, 2 * k))
    Mv[:k, :k] = -F.T
    Mv[:k, k:] = W
    Mv[k:, k:] = F
    E = sla.expm(Mv * dt)
    Wd = E[k:, k:].T @ E[:k, k:]
    Wd = 0.5 * (Wd + Wd.T)
    return Wd[:n, :n], Wd[n:, n:], Wd[:n, n:]


def thesis_output_weights(deflection=(100, 100, 2000, 2000), acceleration=(1, 1, 0.2, 0.2),
                          outputs=MEASURED_OUTPUTS) -> np.ndarray:
    """Diagonal output weights ``W`` (Section 9.3.1, Table 9.1) over the measured outputs."""
    d = np.asarray(deflection, float).reshape(-1)
    a = np.asarray(acceleration, float).reshape(-1)
    if d.size != 4 or a.size != 4 or not (np.all(np.isfinite(d)) and np.all(np.isfinite(a))):
        raise ValueError('deflection and acceleration need 4 finite weights (FR, FL, RR, RL)')
    pos = POSITIONS
    w = []
    for o in outputs:
        kind, p = o.split('_', 1)
        w.append((a if kind == 'acc' else d)[pos.index(p)])
    return np.diag(w)


# ====================================================================== rank 3
def rank_dtd(model: NamedStateSpace, outputs=tuple(ACC), inputs=None, rtol: float = 1e-6
             ) -> dict:
    """Rank of ``D'D`` from the actuator forces to the four accelerations (eq. 9.10)."""
    m = model.select(outputs=list(outputs), inputs=None if inputs is None else list(inputs))
    DtD = m.D.T @ m.D
    sv = np.linalg.svd(DtD, compute_uv=False)
    rank = int(np.sum(sv > rtol * sv[0])) if sv.size and sv[0] > 0 else 0
    return dict(rank=rank, size=DtD.shape[0], singular_values=[float(s) for s in sv],
                relative=[float(s / sv[0]) for s in sv] if sv[0] > 0 else [])


def rank3_finding() -> dict:
    """Thesis Section 9.3.1: rank of D'D with a rigid car body (3) and with torsion (4)."""
    from rail_core.model.vehicle import build_vehicle_model
    out = {}
    for label, kw in (('default (car body with 3 torsion modes)', {}),
                      ('no torsion (flex_torsion=0)', dict(flex_torsion=0)),
                      ('rigid car body (no flexible modes)', dict(flex_torsion=0,
                                                                  flex_vertical=0,
                                                                  flex_lateral=0))):
        out[label] = rank_dtd(build_vehicle_model(**kw))
    return out


# ====================================================================== designs
@dataclass
class DesignSet:
    """Everything an observer-based design needs, discretised at the controller rate."""
    design_model: NamedStateSpace        # reduced continuous vehicle (+ actuator lag)
    augmented: NamedStateSpace           # + track model, continuous
    daug: NamedStateSpace                # discretised (ZOH), meta['process_noise_Qd']
    dt: float


def design_set(options: dict, rate_hz: float, preview: bool = False) -> DesignSet:
    """Design model, its track-model augmentation, and the sampled version."""
    from rail_core.control.observer import augment_with_disturbance_model, track_disturbance_model, van_loan_noise
    from rail_core.sim.simulation import discretize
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
    from rail_core.model.actuator import ActuatorModel, with_actuator_dynamics
    from rail_core.model.vehicle import ACTUATOR_INPUTS, MEASURED_OUTPUTS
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


def _provenance(method, options, ds: DesignSet, **extra):
    dm = ds.design_model
    return dict(method=method, options={k: (list(v) if isinstance(v, tuple) else v)
                                        for k, v in options.items()},
                design_model_states=dm.n_states,
                design_model_hash=dm.hash(),
                design_model=dm.meta.get('design_model'),
                observer_model_states=ds.daug.n_states,
                disturbance_model=ds.augmented.meta.get('disturbance_model'),
                discretization='zoh', **extra)


def lq_thesis_gain(dm: NamedStateSpace, dt: float, deflection, acceleration, delta: float,
                   actuators=(0, 1, 2, 3)) -> np.ndarray:
    """Discrete thesis LQ gain (eq. 9.12-9.13, sampled) on the design model; 4 x n rows.

    Rows of actuators not in ``actuators`` are zero (3-actuator variant, Section 9.3.1).
    """
    from rail_core.sim.simulation import discretize
    if not (math.isfinite(delta) and delta > 0):
        raise ValueError(f'delta must be positive (eq. 9.11), got {delta!r}')
    act = list(actuators)
    m = dm.select(outputs=list(MEASURED_OUTPUTS))
    W = thesis_output_weights(deflection, acceleration)
    Q = W.T @ W
    B = m.B[:, act]
    D = m.D[:, act]
    Qx, Rx, Nx = lqry_weights(m.C, D, Q, delta * np.eye(len(act)))
    Qd, Rd, Nd = sampled_lq_weights(m.A, B, Qx, Rx, Nx, dt)
    dd = discretize(dm, dt)
    Ld, _, _ = dlqr(dd.A, dd.B[:, act], Qd, Rd, Nd)
    L = np.zeros((dm.n_inputs, dm.n_states))
    L[act] = Ld
    return L


def _kalman(ds: DesignSet, options, measured=tuple(MEASURED_OUTPUTS)):
    from rail_core.control.observer import kalman_filter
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


def design_lq_thesis(options: dict, rate_hz: float, actuators=(0, 1, 2, 3),
                     method='lq-thesis') -> Controller:
    """Thesis LQ gain (full-state design) realised with the Kalman filter (no feed-forward)."""
    from rail_core.control.observer import observer_compensator
    base = THESIS_WEIGHTS_4ACT if len(actuators) == 4 else THESIS_WEIGHTS_3ACT
    opts = dict(base, **options)
    ds = design_set(opts, rate_hz)
    L = lq_thesis_gain(ds.design_model, ds.dt, opts['deflection'], opts['acceleration'],
                       float(opts['delta']), actuators)
    L_aug = np.hstack([L, np.zeros((L.shape[0], ds.daug.n_states - L.shape[1]))])
    kf = _kalman(ds, opts)
    return observer_compensator(kf, L_aug, rate_hz, provenance=_provenance(
        method, opts, ds, actuators_used=[int(a) for a in actuators],
        note='thesis LQ gain (eq. 9.12-9.13, full-state design on the design model); the '
             'file realises it with a Kalman filter because only the 8 measurements exist'))


#: tuned (rail_core lq-kalman weight search against the full-model evaluation; see report)
LQ_KALMAN_DEFAULTS = dict(deflection=(300.0, 300.0, 300.0, 300.0),
                          acceleration=(1.0, 1.0, 1.0, 1.0), delta=1e-6,
                          process_noise_scale=1.0, measurement_noise_scale=1.0)


def design_lq_kalman(options: dict, rate_hz: float) -> Controller:
    """Thesis criterion on the design model + track model; Kalman filter (realisable)."""
    from rail_core.control.observer import observer_compensator
    opts = dict(LQ_KALMAN_DEFAULTS, **options)
    ds = design_set(opts, rate_hz)
    daug = ds.daug
    W = thesis_output_weights(opts['deflection'], opts['acceleration'])
    Q = W.T @ W
    a = ds.augmented.select(outputs=list(MEASURED_OUTPUTS))
    Qx, Rx, Nx = lqry_weights(a.C, a.D, Q, float(opts['delta']) * np.eye(4))
    Qd, Rd, Nd = sampled_lq_weights(a.A, a.B, Qx, Rx, Nx, ds.dt)
    L, _, _ = dlqr(daug.A, daug.B, Qd, Rd, Nd)
    kf = _kalman(ds, opts)
    return observer_compensator(kf, L, rate_hz, provenance=_provenance(
        'lq-kalman', opts, ds, note='thesis criterion (eq. 9.12-9.13) on the design model '
        'augmented with the track shaping filters; current-form Kalman filter'))


# ====================================================================== thesis evaluation
def thesis_full_state_evaluation(L: np.ndarray, design_model: NamedStateSpace, spec=None,
                                 rate_hz: float = 1000.0) -> dict:
    """The thesis's evaluation (Section 9.2.2): full-state feedback ON the design model.

    Closed loop ``u = -L x`` on the (discretised) reduced model itself, driven by the same
    track inputs as :func:`rail_core.control.evaluation.evaluate`; Wz and max-deflection ratios
    active/passive at the four actuator positions and the force maxima (Table 9.2 layout).
    """
    from rail_core.comfort import ride_index_wz
    from rail_core.control.evaluation import EvalSpec
    from rail_core.track.inputs import run_inputs
    from rail_core.sim.simulation import discretize, simulate
    spec = spec or EvalSpec()
    dt = 1.0 / rate_hz
    d = discretize(design_model, dt)
    L = np.asarray(L, float)
    if L.shape != (d.n_inputs, d.n_states):
        raise ValueError(f'L must be {d.n_inputs}x{d.n_states}, got {L.shape}')
    t, W, names = run_inputs(spec.spectrum, spec.seed, spec.length_m,
                             spec.irregularity_factor, spec.track_file, spec.speed_kmh,
                             spec.radius_m, spec.cant_m,
                             tuple(design_model.meta['axle_x_m']), rate_hz)
    iw = [list(names).index(n) for n in d.disturbance_names]
    W = W[:, iw]
    outs = ACC + DEFL
    io = d.output_index(outs)
    cl = NamedStateSpace.build(d.A - d.B @ L, None, d.N,
                               np.vstack([d.C[io] - d.D[io] @ L, -L]), None,
                               np.vstack([d.M[io], np.zeros((d.n_inputs, d.n_disturbances))]),
                               output_names=outs + list(d.input_names), dt=dt)
    ol = d.select(outputs=outs)
    ya = simulate(cl, w=W).y
    yp = simulate(ol, w=W).y
    pos = {}
    for i, p in enumerate(POSITIONS):
        pos[p] = dict(wz_ratio=ride_index_wz(ya[:, i], rate_hz) / ride_index_wz(yp[:, i], rate_hz),
                      deflection_ratio=float(np.abs(ya[:, 4 + i]).max() /
                                             np.abs(yp[:, 4 + i]).max()),
                      max_force_n=float(np.abs(ya[:, 8 + i]).max()))
    return dict(positions=pos, design_model_states=design_model.n_states,
                closed_loop_stable=bool(cl.is_stable()),
                note='thesis methodology: design model only, all states measured')
