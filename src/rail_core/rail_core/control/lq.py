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

The design model is the reduced vehicle model of :mod:`rail_core.control.design_model`.
With the actuator lag ``D = 0`` (the force is a state), so the cross term vanishes and the
``delta`` penalty is what makes the problem regular; ``actuator_lag=False`` (the thesis
designs' default) gives the thesis's own form (``D != 0``).

The continuous criterion is sampled exactly for the zero-order-hold controller
(:func:`sampled_lq_weights`, Van Loan) and solved with the discrete Riccati equation.

Designs (``rail design --method``, :mod:`rail_core.control.registry`):

- ``lq-thesis``: Table 9.1 weights, ``delta = 1e-5`` (:data:`THESIS_WEIGHTS_4ACT`), 4
  actuators; the thesis assumed the full state measured -- :func:`thesis_full_state_evaluation`
  reproduces that evaluation (on the design model, true states); the controller FILE needs
  measured signals, so the state there comes from the Kalman filter of
  :mod:`rail_core.control.observer` (no feed-forward of the estimated track states: the
  thesis gain only).
- ``lq-thesis-3act``: the same with the rear-left actuator removed (Table 9.4 weights).
- ``lq-kalman``: the thesis criterion on the design model augmented with the track model
  (so the gain also acts on the estimated track states), Kalman filter, the weights of
  :data:`LQ_KALMAN_DEFAULTS`.
"""
from __future__ import annotations

import math

import numpy as np

from rail_core.comfort import ride_index_wz
from rail_core.control.controller_file import Controller
from rail_core.control.design_model import (DESIGN_OUTPUTS, DesignSet, design_kalman_filter,
                                            design_provenance, design_set,
                                            reduced_design_model)
from rail_core.control.evaluation import EvalSpec
from rail_core.control.observer import observer_compensator
from rail_core.model.vehicle import MEASURED_OUTPUTS, build_vehicle_model
from rail_core.signals import POSITIONS
from rail_core.sim.simulation import discretize, simulate
from rail_core.statespace import NamedStateSpace
from rail_core.track.inputs import run_in_samples, run_inputs

__all__ = ['DESIGN_OUTPUTS', 'reduced_design_model', 'lqr', 'dlqr', 'lqry',
           'sampled_lq_weights', 'thesis_output_weights', 'rank_dtd', 'rank3_finding',
           'lqry_weights', 'DesignSet', 'design_set', 'lq_thesis_gain', 'design_lq_thesis',
           'design_lq_kalman',
           'thesis_full_state_evaluation', 'THESIS_WEIGHTS_4ACT', 'THESIS_WEIGHTS_3ACT',
           'LQ_KALMAN_DEFAULTS']

ACC = [m for m in MEASURED_OUTPUTS if m.startswith('acc')]
DEFL = [m for m in MEASURED_OUTPUTS if m.startswith('defl')]
#: Table 9.1 (4 actuators) / Table 9.4 (3 actuators): per position FR, FL, RR, RL.
#: delta: the thesis's 1e-10 belongs to ITS output scaling; on our model it asks for forces
#: far beyond the actuators' 37 kN and destabilises the full model with the Kalman filter,
#: while 1e-5 gives forces in the thesis's range of a few kN (Table 9.2).  actuator_lag=False: the
#: thesis form y = Cx + Du with the cross term of eq. 9.13.
THESIS_WEIGHTS_4ACT = dict(deflection=(100, 100, 2000, 2000), acceleration=(1, 1, 0.2, 0.2),
                           delta=1e-5, actuator_lag=False)
THESIS_WEIGHTS_3ACT = dict(deflection=(200, 200, 1700, 1700),
                           acceleration=(0.7, 0.8, 0.3, 0.3), delta=1e-5, actuator_lag=False)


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
    import scipy.linalg as sla
    A, B, Q, R, N = _lq_args(A, B, Q, R, N)
    S = sla.solve_continuous_are(A, B, Q, R, s=N)
    L = np.linalg.solve(R, B.T @ S + N.T)
    return L, S, np.linalg.eigvals(A - B @ L)


def dlqr(A, B, Q, R, N=None):
    """Discrete LQ: ``u[k] = -L x[k]`` minimising ``sum x'Qx + u'Ru + 2x'Nu``; ``(L, S, E)``."""
    import scipy.linalg as sla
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
    import scipy.linalg as sla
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
    out = {}
    for label, kw in (('default (car body with 3 torsion modes)', {}),
                      ('no torsion (flex_torsion=0)', dict(flex_torsion=0)),
                      ('rigid car body (no flexible modes)', dict(flex_torsion=0,
                                                                  flex_vertical=0,
                                                                  flex_lateral=0))):
        out[label] = rank_dtd(build_vehicle_model(**kw))
    return out


# ====================================================================== designs
def lq_thesis_gain(dm: NamedStateSpace, dt: float, deflection, acceleration, delta: float,
                   actuators=(0, 1, 2, 3)) -> np.ndarray:
    """Discrete thesis LQ gain (eq. 9.12-9.13, sampled) on the design model; 4 x n rows.

    Rows of actuators not in ``actuators`` are zero (3-actuator variant, Section 9.3.1).
    """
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


def design_lq_thesis(options: dict, rate_hz: float, actuators=(0, 1, 2, 3),
                     method='lq-thesis') -> Controller:
    """Thesis LQ gain (full-state design) realised with the Kalman filter (no feed-forward).

    ``options`` override :data:`THESIS_WEIGHTS_4ACT` (:data:`THESIS_WEIGHTS_3ACT` when
    ``actuators`` has three entries) and the options of
    :func:`~rail_core.control.design_model.design_set`.
    """
    base = THESIS_WEIGHTS_4ACT if len(actuators) == 4 else THESIS_WEIGHTS_3ACT
    opts = dict(base, **options)
    ds = design_set(opts, rate_hz)
    L = lq_thesis_gain(ds.design_model, ds.dt, opts['deflection'], opts['acceleration'],
                       float(opts['delta']), actuators)
    L_aug = np.hstack([L, np.zeros((L.shape[0], ds.daug.n_states - L.shape[1]))])
    kf = design_kalman_filter(ds, opts)
    return observer_compensator(kf, L_aug, rate_hz, provenance=design_provenance(
        method, opts, ds, actuators_used=[int(a) for a in actuators],
        note='thesis LQ gain (eq. 9.12-9.13, full-state design on the design model); the '
             'file realises it with a Kalman filter because only the 8 measurements exist'))


#: default weights and noise scales of ``lq-kalman`` (``rail design --weights`` overrides)
LQ_KALMAN_DEFAULTS = dict(deflection=(300.0, 300.0, 300.0, 300.0),
                          acceleration=(1.0, 1.0, 1.0, 1.0), delta=1e-6,
                          process_noise_scale=1.0, measurement_noise_scale=1.0)


def design_lq_kalman(options: dict, rate_hz: float) -> Controller:
    """Thesis criterion on the design model + track model; Kalman filter (realisable).

    ``options`` override :data:`LQ_KALMAN_DEFAULTS` and the options of
    :func:`~rail_core.control.design_model.design_set`.
    """
    opts = dict(LQ_KALMAN_DEFAULTS, **options)
    ds = design_set(opts, rate_hz)
    daug = ds.daug
    W = thesis_output_weights(opts['deflection'], opts['acceleration'])
    Q = W.T @ W
    a = ds.augmented.select(outputs=list(MEASURED_OUTPUTS))
    Qx, Rx, Nx = lqry_weights(a.C, a.D, Q, float(opts['delta']) * np.eye(4))
    Qd, Rd, Nd = sampled_lq_weights(a.A, a.B, Qx, Rx, Nx, ds.dt)
    L, _, _ = dlqr(daug.A, daug.B, Qd, Rd, Nd)
    kf = design_kalman_filter(ds, opts)
    return observer_compensator(kf, L, rate_hz, provenance=design_provenance(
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
    spec = spec or EvalSpec()
    dt = 1.0 / rate_hz
    d = discretize(design_model, dt)
    L = np.asarray(L, float)
    if L.shape != (d.n_inputs, d.n_states):
        raise ValueError(f'L must be {d.n_inputs}x{d.n_states}, got {L.shape}')
    t, W, names = run_inputs(spec.spectrum, spec.seed, spec.length_m,
                             spec.irregularity_factor, spec.track_file, spec.speed_kmh,
                             spec.radius_m, spec.cant_m,
                             tuple(design_model.meta['axle_x_m']), rate_hz, spec.run_in_s)
    k0 = run_in_samples(spec.run_in_s, rate_hz)       # the run-in: simulated, not evaluated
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
    yp = simulate(ol, w=W).y[k0:]
    ya = ya[k0:]
    pos = {}
    for i, p in enumerate(POSITIONS):
        pos[p] = dict(wz_ratio=ride_index_wz(ya[:, i], rate_hz) / ride_index_wz(yp[:, i], rate_hz),
                      deflection_ratio=float(np.abs(ya[:, 4 + i]).max() /
                                             np.abs(yp[:, 4 + i]).max()),
                      max_force_n=float(np.abs(ya[:, 8 + i]).max()))
    return dict(positions=pos, design_model_states=design_model.n_states,
                closed_loop_stable=bool(cl.is_stable()),
                note='thesis methodology: design model only, all states measured')
