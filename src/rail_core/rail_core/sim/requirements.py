"""Actuator requirements: quasi-static forces, dynamic forces and powers (thesis Chapter 5).

The thesis asks whether four vertical secondary actuators (at the secondary damper
positions) could replace passive components, by estimating what they would have to deliver:

* **Scenario 1** (Section 5.2.2-5.2.3): anti-roll bars and secondary vertical dampers are
  removed; the actuators must hold the quasi-static roll in the worst allowed curve
  (track-plane lateral acceleration ``a = 0.98 m/s^2``, eq. 5.1) at full payload.

  - *passive analogue* (5.2.2): the moment the passive anti-roll bars carry, from the
    static equilibrium of the passive linear model under a fictitious skewed gravity
    (``g_y = 0.98``, ``g_z = 9.76`` or ``9.81``): :func:`passive_quasi_static`.
  - *car body parallel to the bogie* (5.2.3): the 2-DOF analytic model of Figure 5.1,
    eq. 5.2-5.14, iterated as the thesis does: :func:`parallel_roll_equilibrium`.

* **Scenario 2** (5.2.4, eq. 5.15): the levelling (pneumatic) system is removed; the
  actuators carry half the payload: :func:`load_control_force_n`.
* **Scenario 3** (5.2.5, Figure 5.2): both; the two add with the same sign on one side:
  :func:`superpose_scenario3`.
* The forces are compared with an actuator rating (Section 5.1.2, Kjellqvist's actuator:
  13 kN rated, 37 kN peak, 4.2 kW): :class:`ActuatorRating`, :func:`compare_with_rating`.
* Dynamic needs (Section 5.3, Appendix D): statistics of element forces and powers from
  simulated time series: :func:`element_statistics`.

:func:`requirements_report` assembles all of it for our vehicle (or for the thesis's inputs,
:data:`THESIS_INPUTS`).  Our vehicle is the Manchester Benchmark Vehicle 1 extended (see the
parameter file), not the thesis's Bombardier coach, whose model is not public.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
from scipy.optimize import brentq

from rail_core.model.parameters import ParameterSet, load_parameters
from rail_core.model.vehicle import VehicleConfig, build_assembly, build_vehicle_model
from rail_core.statespace import NamedStateSpace
from rail_core.track.layout import speed_limit_mps

__all__ = ['speed_limit_mps', 'load_control_force_n', 'parallel_roll_equilibrium',
           'parallel_roll_inputs', 'fit_cog_height_to_force', 'passive_quasi_static',
           'superpose_scenario3', 'ActuatorRating', 'compare_with_rating',
           'element_statistics', 'requirements_report', 'THESIS_INPUTS', 'THESIS_RESULTS',
           'OVERRIDE_KEYS', 'A_Y_MAX_MPS2']

#: Maximum allowed track-plane lateral acceleration, category B vehicles in Sweden (5.1.1).
A_Y_MAX_MPS2 = 0.98

#: The thesis's numbers (kN in the text), for comparison in reports and tests.
THESIS_RESULTS = {
    'scenario1_passive_n': 32.3e3,      # Section 5.2.2, force in each anti-roll bar
    'scenario1_parallel_n': 39.3e3,     # Section 5.2.3, force in each actuator
    'scenario2_n': 13.2e3,              # eq. 5.15
    'scenario3_n': 46e3,                # Section 5.2.5 ("approximately 46 kN")
    'case2_speed_kmh': 87.0,            # Section 5.3.1, R 300 m, cant 150 mm
}

#: User-level override keys -> parameter-file keys (vehicle quantities).
OVERRIDE_KEYS = {
    'car_body_mass_kg': 'car_body.mass',
    'payload_mass_kg': 'car_body.payload_full',
    'cog_height_m': 'car_body.cog_height',
    'secondary_height_m': 'secondary.air_spring_height',
    'actuator_semi_spacing_m': 'secondary.vertical_damper_semi_spacing',
    'air_spring_semi_spacing_m': 'secondary.air_spring_semi_spacing',
    'arb_link_semi_spacing_m': 'secondary.anti_roll_bar_link_semi_spacing',
    'primary_semi_spacing_m': 'primary.semi_spacing',
    'primary_stiffness_per_box_npm': 'primary.vertical_stiffness',
    'gravity_mps2': 'environment.gravity',
}
#: Scenario keys (not vehicle parameters).
SCENARIO_KEYS = ('lateral_acc_mps2', 'n_actuators', 'actuators_per_side_2d',
                 'passive_force_per_actuator_n')

#: Inputs that reproduce the thesis's numbers.  ``source`` says what is read from the text
#: and what is inferred.  The geometry of the thesis's coach is not in the text: d, e, f and
#: the primary stiffness are OUR vehicle's (MBV1) values, and the car-body centre of gravity
#: height is FITTED so that the eq. 5.2-5.14 iteration returns the thesis's 39.3 kN
#: (see :func:`fit_cog_height_to_force`).
THESIS_INPUTS = {
    'car_body_mass_kg': 53052.0 - 10776.0,   # 5.2.2: car body + AW3 passengers 53 052 kg
    'payload_mass_kg': 10776.0,              # 5.2.2 / eq. 5.15
    'gravity_mps2': 9.81,                    # 5.2.3
    'lateral_acc_mps2': 0.98,                # 5.1.1 / 5.2.2
    'n_actuators': 4,                        # 5.2.4
    'actuators_per_side_2d': 1,              # INFERRED: eq. 5.7 with the whole car-body mass
    'passive_force_per_actuator_n': 32.3e3,  # QUOTED from 5.2.2 (Simpack model not public)
    'air_spring_semi_spacing_m': 1.0,        # NOT IN THESIS: our vehicle (MBV1)
    'actuator_semi_spacing_m': 1.3,          # NOT IN THESIS: our vehicle
    'primary_semi_spacing_m': 1.0,           # NOT IN THESIS: our vehicle (MBV1)
    'primary_stiffness_per_box_npm': 1.22e6,  # NOT IN THESIS: our vehicle (MBV1)
    'secondary_height_m': 0.95,              # NOT IN THESIS: our vehicle
    'cog_height_m': 0.95 + 1.771,            # FITTED: h = 1.771 m gives 39.3 kN
}
THESIS_INPUT_SOURCES = {
    'car_body_mass_kg': 'thesis 5.2.2 (53 052 kg with payload)',
    'payload_mass_kg': 'thesis 5.2.2 (AW3)',
    'gravity_mps2': 'thesis 5.2.3',
    'lateral_acc_mps2': 'thesis 5.1.1',
    'n_actuators': 'thesis 5.2.4',
    'actuators_per_side_2d': 'inferred: F_ar of eq. 5.7 with the whole car-body mass is called '
                             '"the force in each actuator" (half the mass would need h > 3 m)',
    'passive_force_per_actuator_n': 'quoted from thesis 5.2.2 (its Simpack model is not public)',
    'air_spring_semi_spacing_m': 'not in thesis: our vehicle',
    'actuator_semi_spacing_m': 'not in thesis: our vehicle',
    'primary_semi_spacing_m': 'not in thesis: our vehicle',
    'primary_stiffness_per_box_npm': 'not in thesis: our vehicle',
    'secondary_height_m': 'not in thesis: our vehicle',
    'cog_height_m': 'fitted to the thesis result 39.3 kN (h = cog height - secondary height)',
}


# ============================================================================ helpers
def _finite(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a number, got {value!r}') from None
    if not math.isfinite(v):
        raise ValueError(f'{name} must be finite, got {value!r}')
    return v


def _positive(name: str, value, allow_inf: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a number, got {value!r}') from None
    if allow_inf and v == math.inf:
        return v
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f'{name} must be positive and finite, got {value!r}')
    return v


def _nonneg(name: str, value) -> float:
    v = _finite(name, value)
    if v < 0:
        raise ValueError(f'{name} must be non-negative, got {value!r}')
    return v


# ======================================================================= Scenario 2
def load_control_force_n(m_load_kg: float, g: float = 9.81, n_actuators: int = 4) -> float:
    """Quasi-static levelling force per actuator without the pneumatic system (eq. 5.15).

    .. math:: F_{q,lc} = \\frac{m_{load} g}{2 \\cdot n}

    Equilibrium is set at half the maximum payload, so the actuators never compensate more
    than half of it (at full load pushing, empty pulling); ``n`` actuators share it.

    Examples
    --------
    >>> round(load_control_force_n(10776.0) / 1e3, 1)
    13.2
    """
    m = _nonneg('m_load_kg', m_load_kg)
    g = _positive('g', g)
    if isinstance(n_actuators, bool) or int(n_actuators) != n_actuators or n_actuators < 1:
        raise ValueError(f'n_actuators must be a positive integer, got {n_actuators!r}')
    return m * g / (2.0 * int(n_actuators))


# ============================================================ Scenario 1, 2-DOF model
def parallel_roll_equilibrium(m_kg: float, h_m: float, e_m: float, d_m: float, f_m: float,
                              k_p_npm: float, a_mps2: float = A_Y_MAX_MPS2,
                              g_z_mps2: float = 9.81, tol: float = 1e-12,
                              max_iter: int = 200) -> dict:
    """Actuator force that keeps the car body parallel to the bogie (eq. 5.2-5.14).

    The simplified 2-D model of thesis Figure 5.1 (a cross-section seen along the track):
    car body of mass ``m`` with its centre of gravity ``h`` above the actuator connection
    points, two air springs at ``+-d`` and two actuators at ``+-e`` from the centre line,
    on a bogie carried by two primary springs of stiffness ``k_p`` at ``+-f``.  The
    resultant acceleration ``g_tot`` (eq. 5.2) makes the angle ``theta`` with the car-body
    normal.  The air springs carry the weight (eq. 5.4, ``F_sl = F_sr``), the actuators the
    moment (eq. 5.5, 5.7):

    .. math:: F_{ar} = -F_{al} = \\frac{m g_{tot} h}{2 e} \\sin\\theta

    The primary springs then deflect unequally (eq. 5.8-5.11) and tilt the bogie by
    ``alpha`` (eq. 5.12), which adds to ``theta_0 = asin(a / g_z)`` (eq. 5.13-5.14).  As in the
    thesis, the force <-> angle loop is iterated until nothing changes.  Equations exactly
    as written: no bogie mass, no lateral force in the primary moment balance.

    Parameters
    ----------
    m_kg : float
        Car-body mass (incl. payload) carried by the 2-D model.
    h_m : float
        Height of the centre of gravity above the actuator connection points (moment
        point of eq. 5.6).
    e_m, d_m, f_m : float
        Lateral semi-spacings of actuators, air springs and primary springs.
    k_p_npm : float
        Vertical primary stiffness on each side of the 2-D model; ``inf`` = rigid primary
        (``alpha = 0``, the closed form eq. 5.7 with ``theta = theta_0``).
    a_mps2 : float
        Track-plane lateral acceleration, signed (the thesis's sign: towards the right
        actuator, which then pushes up, ``F_ar > 0``); ``|a| < g_z``.
    g_z_mps2 : float
        Vertical part of the acceleration (9.76 ... 9.81 m/s^2 in the thesis).

    Returns
    -------
    dict
        ``theta0_rad, theta_rad, alpha_rad, g_tot_mps2``; forces ``F_sl_n, F_sr_n, F_al_n,
        F_ar_n, F_pl_n, F_pr_n``; primary deflections ``x_l_m, x_r_m``; ``iterations``,
        ``converged``, ``theta_history_rad`` and ``residuals`` of eq. 5.3, 5.6, 5.8, 5.9, 5.13.

    Raises
    ------
    ValueError
        bad input; ``RuntimeError`` if the iteration does not converge (primary roll
        stiffness ``2 f^2 k_p`` too small against the overturning moment).
    """
    m = _positive('m_kg', m_kg)
    h = _finite('h_m', h_m)
    e = _positive('e_m', e_m)
    d = _positive('d_m', d_m)
    f = _positive('f_m', f_m)
    k_p = _positive('k_p_npm', k_p_npm, allow_inf=True)
    a = _finite('a_mps2', a_mps2)
    g_z = _positive('g_z_mps2', g_z_mps2)
    if abs(a) >= g_z:
        raise ValueError(f'|a_mps2| must be smaller than g_z_mps2 ({g_z}), got {a!r}')
    if isinstance(max_iter, bool) or int(max_iter) < 1:
        raise ValueError(f'max_iter must be a positive integer, got {max_iter!r}')
    tol = _positive('tol', tol)

    g_tot = math.hypot(g_z, a)                              # eq. 5.2
    theta0 = math.asin(a / g_z)                             # eq. 5.14
    geometry = (m, g_tot, h, e, d, f, k_p)
    theta, history, it = _iterate_parallel_roll(theta0, geometry, tol, int(max_iter))
    F_s, F_al, F_ar, F_pl, F_pr, x_l, x_r, alpha = _parallel_roll_forces(theta, *geometry)
    F_sl = F_sr = F_s
    w = m * g_tot
    residuals = {
        'eq5_3_n': F_sl + F_al + F_ar + F_sr - w * math.cos(theta),
        'eq5_6_nm': (F_sl * (d - e) + e * w * math.cos(theta) + h * w * math.sin(theta)
                     - 2.0 * F_ar * e - F_sr * (d + e)),
        'eq5_8_n': F_pl + F_pr - F_sl - F_al - F_ar - F_sr,
        'eq5_9_nm': (F_sl * (f - d) + F_al * (f - e) + F_ar * (f + e) + F_sr * (f + d)
                     - F_pr * 2.0 * f),
        'eq5_13_rad': theta - (theta0 + alpha),
    }
    return dict(theta0_rad=theta0, theta_rad=theta, alpha_rad=alpha, g_tot_mps2=g_tot,
                F_sl_n=F_sl, F_sr_n=F_sr, F_al_n=F_al, F_ar_n=F_ar, F_pl_n=F_pl, F_pr_n=F_pr,
                x_l_m=x_l, x_r_m=x_r, iterations=it, converged=True,
                theta_history_rad=history, residuals=residuals,
                inputs=dict(m_kg=m, h_m=h, e_m=e, d_m=d, f_m=f, k_p_npm=k_p, a_mps2=a,
                            g_z_mps2=g_z))


def _iterate_parallel_roll(theta0: float, geometry: tuple, tol: float,
                           max_iter: int) -> tuple[float, list[float], int]:
    """The force <-> angle loop of eq. 5.13: ``theta = theta0 + alpha(theta)`` until the
    step is below ``tol``; returns the angle, its history and the iterations taken."""
    theta = theta0
    history = [theta]
    converged = False
    it = 0
    for it in range(1, max_iter + 1):
        *_, alpha = _parallel_roll_forces(theta, *geometry)
        new = theta0 + alpha                                 # eq. 5.13
        history.append(new)
        step = abs(new - theta)
        theta = new
        if not math.isfinite(theta) or abs(theta) >= math.pi / 2:
            break
        if step <= tol * max(1.0, abs(theta)):
            converged = True
            break
    if not converged:
        m, g_tot, h, _, _, f, k_p = geometry
        raise RuntimeError(
            f'eq. 5.2-5.14 iteration did not converge in {it} steps (theta = {theta!r} rad): '
            f'the primary roll stiffness 2 f^2 k_p = {2 * f * f * k_p:.4g} N m/rad is too small '
            f'for the overturning moment m g h = {m * g_tot * h:.4g} N m')
    return theta, history, it


def _parallel_roll_forces(th: float, m: float, g_tot: float, h: float, e: float, d: float,
                          f: float, k_p: float) -> tuple[float, ...]:
    """Forces of the Figure 5.1 model at the angle ``th`` and the bogie tilt they cause.

    Returns ``F_s, F_al, F_ar, F_pl, F_pr, x_l, x_r, alpha`` (eq. 5.4-5.12).
    """
    F_s = m * g_tot * math.cos(th) / 2.0                 # eq. 5.4
    F_ar = m * g_tot * h * math.sin(th) / (2.0 * e)      # eq. 5.7
    F_al = -F_ar                                         # eq. 5.5
    # primary, eq. 5.8-5.9: F_pl + F_pr = sum; moment about the left primary spring
    F_pr = (F_s * (f - d) + F_al * (f - e) + F_ar * (f + e) + F_s * (f + d)) / (2.0 * f)
    F_pl = 2.0 * F_s + F_al + F_ar - F_pr
    if math.isinf(k_p):
        x_l = x_r = 0.0
    else:
        x_l, x_r = F_pl / k_p, F_pr / k_p                # eq. 5.10-5.11
    alpha = math.atan((x_r - x_l) / (2.0 * f))           # eq. 5.12
    return F_s, F_al, F_ar, F_pl, F_pr, x_l, x_r, alpha


def parallel_roll_inputs(params: ParameterSet | None = None,
                         overrides: Mapping[str, Any] | None = None) -> dict:
    """Inputs of the Figure 5.1 model derived from a vehicle (the mapping, stated).

    The 2-D model is the whole car seen along the track, each bogie side lumped:

    ========  ============================================================================
    ``m``     car-body mass + full payload (``car_body.mass + car_body.payload_full``)
    ``h``     car-body cog height above rail minus the actuator/air-spring connection
              height (``car_body.cog_height - secondary.air_spring_height``)
    ``e``     actuator semi-spacing = secondary vertical damper semi-spacing (Section 4.1.2)
    ``d``     air-spring semi-spacing
    ``f``     primary-spring (axle-box) semi-spacing
    ``k_p``   primary vertical stiffness on one side of the car: 4 axle boxes (2 bogies x 2
              wheelsets) x ``primary.vertical_stiffness``
    ========  ============================================================================

    With the whole car in the 2-D model ``F_ar`` is carried by the ``actuators_per_side_2d``
    actuators on that side (2 for our vehicle: one per bogie), so the force per actuator is
    ``F_ar / actuators_per_side_2d``.  (Per bogie with half the mass and half the stiffness
    gives the same angle and the same force per actuator.)

    ``overrides`` uses the keys of :data:`OVERRIDE_KEYS` plus ``actuators_per_side_2d``.
    """
    p = _apply_overrides(params or load_parameters(), overrides)
    ov = dict(overrides or {})
    per_side = ov.get('actuators_per_side_2d', 2)
    if isinstance(per_side, bool) or int(per_side) != per_side or per_side < 1:
        raise ValueError(f'actuators_per_side_2d must be a positive integer, got {per_side!r}')
    h = p['car_body.cog_height'] - p['secondary.air_spring_height']
    return dict(
        m_kg=p['car_body.mass'] + p['car_body.payload_full'],
        h_m=h, e_m=p['secondary.vertical_damper_semi_spacing'],
        d_m=p['secondary.air_spring_semi_spacing'], f_m=p['primary.semi_spacing'],
        k_p_npm=4.0 * p['primary.vertical_stiffness'],
        actuators_per_side_2d=int(per_side))


def fit_cog_height_to_force(target_force_n: float, m_kg: float, e_m: float, d_m: float,
                            f_m: float, k_p_npm: float, a_mps2: float = A_Y_MAX_MPS2,
                            g_z_mps2: float = 9.81, actuators_per_side_2d: int = 1) -> float:
    """Height ``h`` for which :func:`parallel_roll_equilibrium` gives ``target_force_n``.

    Used to infer the thesis's (unpublished) centre-of-gravity height from its 39.3 kN.
    """
    target = _positive('target_force_n', target_force_n)

    def resid(h):
        r = parallel_roll_equilibrium(m_kg, h, e_m, d_m, f_m, k_p_npm, abs(a_mps2), g_z_mps2)
        return r['F_ar_n'] / actuators_per_side_2d - target

    hi = 0.5
    while resid(hi) < 0:
        hi *= 1.5
        if hi > 50:
            raise ValueError('no centre-of-gravity height below 50 m reaches the target force')
    return float(brentq(resid, 0.0, hi, xtol=1e-9))


# ================================================================ Scenario 1, passive
def _apply_overrides(p: ParameterSet, overrides: Mapping[str, Any] | None) -> ParameterSet:
    if not overrides:
        return p
    unknown = set(overrides) - set(OVERRIDE_KEYS) - set(SCENARIO_KEYS)
    if unknown:
        raise ValueError(f'unknown override keys {sorted(unknown)}; use '
                         f'{sorted(OVERRIDE_KEYS) + list(SCENARIO_KEYS)}')
    vals = {}
    for key, pkey in OVERRIDE_KEYS.items():
        if key in overrides and overrides[key] is not None:
            v = overrides[key]
            if key in ('payload_mass_kg', 'secondary_height_m'):
                v = _nonneg(key, v)
            else:
                v = _positive(key, v)
            vals[pkey] = v
    return p.with_overrides(vals, source='requirements override') if vals else p


def _solve_static(model, rhs: np.ndarray) -> np.ndarray:
    n_int = int(model.meta.get('n_integrator_states', 0) or 0)
    n0 = model.n_states - n_int
    x = np.zeros(model.n_states)
    x[:n0] = -np.linalg.solve(model.A[:n0, :n0], rhs[:n0])
    return x


def passive_quasi_static(model, lateral_acc_mps2: float = A_Y_MAX_MPS2,
                         g_z_mps2: float = 9.81, params: ParameterSet | None = None) -> dict:
    """Quasi-static secondary forces of the passive model in a curve (Section 5.2.2).

    The thesis imitates the worst allowed curve by a straight track with a fictitious
    skewed gravity (``g_y = 0.98``, ``g_z = 9.76`` or ``9.81`` m/s^2).  For the linear model
    the settled simulation is the static equilibrium

    .. math:: A x = -(B_g g_z + N_{qs} a_y)

    with ``B_g = meta['gravity_state_input']`` and ``N_qs`` the column of ``qs_lateral_acc``
    (apparent lateral body force ``m a_y`` on every body, +y = left).  Forces are element
    forces (positive = tension); the anti-roll bar output is its torque ``T`` (N m), whose
    link forces are ``+-T / (2 l)`` (left ``+``, right ``-``) with ``l`` the link
    semi-spacing.  Deflection changes are relative to the straight-track equilibrium
    (``a_y = 0``, model gravity), as the thesis's preloads are.

    Returns
    -------
    dict
        ``arb_torque_nm`` and ``arb_link_force_n`` (per bogie ``b1``/``b2``),
        ``arb_force_at_actuators_n`` (``T / (2 e)``: the actuator force carrying the same
        moment), ``airspring_force_n`` (total and change), ``airspring_roll_moment_nm``,
        ``roll_rad`` (car body - bogie), ``car_body_roll_rad``, ``bogie_roll_rad``,
        ``deflection_m`` and ``deflection_change_m``, and ``roll_moment_balance``
        (lateral load moment about the secondary plane vs the suspension moments).
    """
    if not isinstance(model, NamedStateSpace):
        raise ValueError(f'model must be a NamedStateSpace, got {type(model).__name__}')
    a_y = _finite('lateral_acc_mps2', lateral_acc_mps2)
    g_z = _positive('g_z_mps2', g_z_mps2)
    if model.dt is not None:
        raise ValueError('model must be continuous-time (dt is None)')
    outs = model.output_names
    need = ['force_arb_b1', 'force_arb_b2']
    if any(n not in outs for n in need):
        raise ValueError('model has no anti-roll bar outputs (force_arb_b1/b2): build the '
                         "passive configuration (scenario='passive')")
    if 'gravity_state_input' not in model.meta or 'qs_lateral_acc' not in model.disturbance_names:
        raise ValueError("model lacks meta['gravity_state_input'] or the qs_lateral_acc input")
    cfg = model.meta.get('config', {})
    if params is None:
        params = load_parameters(cfg.get('parameter_file'))
    Bg = np.asarray(model.meta['gravity_state_input'], float)
    Bg = np.concatenate([Bg, np.zeros(model.n_states - Bg.size)])
    Nq = model.N[:, model.disturbance_names.index('qs_lateral_acc')]
    g0 = float(model.meta.get('gravity', 9.81))
    x = _solve_static(model, Bg * g_z + Nq * a_y)
    x0 = _solve_static(model, Bg * g0)
    y = dict(zip(outs, model.C @ x))
    y0 = dict(zip(outs, model.C @ x0))
    states = dict(zip(model.state_names, x))

    l_arb = params['secondary.anti_roll_bar_link_semi_spacing']
    e = params['secondary.vertical_damper_semi_spacing']
    ya = params['secondary.air_spring_semi_spacing']
    res: dict[str, Any] = dict(lateral_acc_mps2=a_y, g_z_mps2=g_z,
                               payload=cfg.get('payload'), scenario=cfg.get('scenario'))
    T = {f'b{i}': float(y[f'force_arb_b{i}']) for i in (1, 2)}
    res['arb_torque_nm'] = T
    res['arb_link_force_n'] = {b: abs(t) / (2 * l_arb) for b, t in T.items()}
    res['arb_force_at_actuators_n'] = {b: abs(t) / (2 * e) for b, t in T.items()}
    asf, asd, asm_ = {}, {}, {}
    for i in (1, 2):
        for side in ('right', 'left'):
            k = f'force_airspring_b{i}_{side}_z'
            asf[f'b{i}_{side}'] = float(y[k])
            asd[f'b{i}_{side}'] = float(y[k] - y0[k])
        # moment of the air springs on the car body about +x (force on car body = -element)
        asm_[f'b{i}'] = -ya * (asf[f'b{i}_left'] - asf[f'b{i}_right'])
    res['airspring_force_n'] = asf
    res['airspring_force_change_n'] = asd
    res['airspring_roll_moment_nm'] = asm_
    res['airspring_force_at_actuators_n'] = {b: abs(m) / (2 * e) for b, m in asm_.items()}
    res['roll_rad'] = {f'b{i}': float(y[f'roll_b{i}']) for i in (1, 2)}
    res['car_body_roll_rad'] = float(states.get('car_body.roll.pos', math.nan))
    res['bogie_roll_rad'] = {f'b{i}': float(states.get(f'bogie{i}.roll.pos', math.nan))
                             for i in (1, 2)}
    dn = [n for n in outs if n.startswith('defl_')]
    res['deflection_m'] = {n[5:]: float(y[n]) for n in dn}
    res['deflection_change_m'] = {n[5:]: float(y[n] - y0[n]) for n in dn}
    res['roll_moment_balance'] = _roll_moment_balance(model, params, a_y, g_z, T, asm_)
    return res


def _roll_moment_balance(model, params, a_y, g_z, T, air_moment) -> dict | None:
    """Moment about +x through the secondary plane of everything above the secondary."""
    cfg = model.meta.get('config')
    try:
        vc = VehicleConfig(**cfg)
        asm, extras = build_assembly(vc, params)
    except (TypeError, ValueError, KeyError):
        return None
    za = extras['geometry'].act_z
    # passenger lumps (translation only) pass their lateral load to the car body at the
    # attachment point of their chain, not at their own height
    attach_z = {}
    for link in asm.links:
        if link.kind == 'passenger' and tuple(link.direction) == (0, 1, 0):
            for _, pa, pb in link.terms:
                for pt in (pa, pb):
                    if pt.owner == 'car_body':
                        attach_z[link.name.split('_')[0]] = pt.xyz[2]
    load = 0.0
    for b in asm.bodies.values():
        if b.name == 'car_body' or b.name.startswith('pax'):
            z = b.cog[2] if b.name == 'car_body' else attach_z.get(b.name.split('_')[0])
            if z is None:
                return None
            # r x F for F = (0, m a_y, -m g_z) at r = (., y, z - za)
            load += -b.mass * a_y * (z - za) - b.mass * g_z * b.cog[1]
    susp = sum(air_moment.values()) - sum(T.values())   # ARB torque on the car body = -T
    return dict(load_moment_nm=load, suspension_moment_nm=susp, residual_nm=load + susp,
                arb_share=(-sum(T.values()) / -load) if load else math.nan)


# ======================================================================= Scenario 3
def superpose_scenario3(roll_force_n: float, level_force_n: float) -> dict:
    """Scenario 3 (Section 5.2.5, Figure 5.2): roll and levelling forces superposed.

    Levelling has the same sign and value on both sides, roll control opposite signs and
    equal value; on one side they add: ``max = |F_roll| + |F_level|``.
    """
    r = _finite('roll_force_n', roll_force_n)
    lv = _finite('level_force_n', level_force_n)
    r, lv = abs(r), abs(lv)
    return dict(side_same_sign_n=lv + r, side_opposite_sign_n=lv - r, max_n=lv + r)


# ======================================================================= ratings
@dataclass(frozen=True)
class ActuatorRating:
    """Actuator capability (default: Kjellqvist's electromechanical actuator, Section 5.1.2).

    ``rated_force_n`` is the continuous (thermal, average) force that quasi-static and mean
    forces are compared with; ``peak_force_n`` the short-time maximum; ``rated_power_w`` the
    rated power.
    """
    rated_force_n: float = 13e3
    peak_force_n: float = 37e3
    rated_power_w: float = 4.2e3
    name: str = 'Kjellqvist 2002 (thesis 5.1.2)'

    def __post_init__(self):
        for k in ('rated_force_n', 'peak_force_n', 'rated_power_w'):
            object.__setattr__(self, k, _positive(k, getattr(self, k)))
        if self.peak_force_n < self.rated_force_n:
            raise ValueError(f'peak_force_n ({self.peak_force_n}) must not be below '
                             f'rated_force_n ({self.rated_force_n})')


def _verdict(value: float, limit: float, marginal: float = 0.05) -> str:
    if value <= limit:
        return 'yes'
    if value <= limit * (1 + marginal):
        return f'marginal (+{100 * (value / limit - 1):.1f} %)'
    return 'no'


def compare_with_rating(requirements: Mapping[str, float], rating: ActuatorRating | None = None,
                        kind: str = 'force_continuous') -> list[dict]:
    """Margins of each requirement against the rating.

    ``kind``: ``force_continuous`` (against the rated force: quasi-static and mean forces),
    ``force_peak`` (against the peak force), ``power`` (against the rated power).
    Verdict ``yes`` if within the limit, ``marginal`` within 5 % above (the thesis calls
    13.2 kN "approximately 13 kN" and feasible), else ``no``.
    """
    rating = rating or ActuatorRating()
    limit = {'force_continuous': rating.rated_force_n, 'force_peak': rating.peak_force_n,
             'power': rating.rated_power_w}.get(kind)
    if limit is None:
        raise ValueError(f"kind must be 'force_continuous', 'force_peak' or 'power', got {kind!r}")
    rows = []
    for name, val in requirements.items():
        v = abs(_finite(f'requirement {name!r}', val))
        rows.append(dict(name=name, value=v, limit=limit, kind=kind, margin=limit - v,
                         utilisation=v / limit, feasible=v <= limit,
                         verdict=_verdict(v, limit)))
    return rows


# ================================================================ dynamic statistics
def _side_names(ib: int) -> dict:
    return {'R': f'b{ib}_right', 'L': f'b{ib}_left'}


def element_statistics(signals: Mapping[str, Any], fs: float, arb_link_semi_spacing_m: float,
                       arb_power: str = 'auto') -> dict:
    """Appendix D statistics of secondary element forces and powers (Section 5.3).

    Parameters
    ----------
    signals : dict name -> 1-D array
        Model output names: anti-roll bar torque ``force_arb_b{1,2}`` (N m) with the
        relative roll rate ``vel_arb_b{1,2}`` (rad/s); vertical dampers
        ``force_vdamper_b{1,2}_{right,left}`` (N) with ``vel_vdamper_...`` (m/s);
        optionally actuators ``force_act_{front,rear}_{right,left}`` with ``vel_act_...``.
        Missing elements are skipped; every present force needs its velocity.
    fs : float
        Sample rate (Hz); gives the duration and the energies.
    arb_link_semi_spacing_m : float
        ``l``: the bar torque ``T`` becomes link forces ``F_L = +T/(2l)``, ``F_R = -T/(2l)``.
    arb_power : 'auto' | 'split' | 'link'
        Power of an anti-roll bar link, thesis 5.3.2: link force times the vertical relative
        velocity between its car-body point and the bogie point below.  That velocity is
        ``v_c +- l omega`` (bogie-centre bounce rate ``v_c``, relative roll rate ``omega``),
        so ``P_L,R = T omega / 2 +- T v_c / (2 l)``: the bar's total power ``T omega`` split
        equally over the links plus a bounce term that cancels in the sum.  ``link`` uses
        ``v_c`` = mean of the two damper velocities of the bogie (needs them); ``split``
        uses ``T omega / 2`` per link; ``auto`` = ``link`` where the damper velocities are
        given, else ``split``.

    Returns
    -------
    dict
        ``elements``: ``{'ARB_B1_R': {...}, 'VD_B1_R': {...}, 'ACT_B1_R': ...}`` each with
        ``F_mean_n`` (mean of ``|F|``), ``F_max_n`` (max ``|F|``), ``P_mean_w`` (mean of
        ``|P|``), ``P_max_w`` (max ``|P|``), ``P_net_w`` (mean signed power, positive =
        absorbed), ``E_abs_j``; ``positions``: ``B1_R, B1_L, B2_R, B2_L``: the same for the
        signed sum anti-roll-bar link + damper (evaluated per sample, Appendix D.1-D.2);
        ``overall``: the largest of each statistic; ``duration_s``, ``arb_power_method``.
    """
    fs = _positive('fs', fs)
    l_arb = _positive('arb_link_semi_spacing_m', arb_link_semi_spacing_m)
    if arb_power not in ('auto', 'split', 'link'):
        raise ValueError(f"arb_power must be 'auto', 'split' or 'link', got {arb_power!r}")
    arr, n_samples = _checked_signals(signals)
    elements, series = {}, {}
    methods = set()
    for ib in (1, 2):
        method = _bogie_elements(arr, ib, fs, l_arb, arb_power, elements, series)
        if method is not None:
            methods.add(method)
    positions = {}
    for pos, parts in series.items():
        F = sum(p[0] for p in parts)
        P = sum(p[1] for p in parts)
        positions[pos] = _force_power_stats(F, P, fs)
    overall = {}
    for k in ('F_mean_n', 'F_max_n', 'P_mean_w', 'P_max_w'):
        vals = [(v[k], nm) for nm, v in list(elements.items()) + list(positions.items())]
        if vals:
            best = max(vals)
            overall[k] = best[0]
            overall[k + '_where'] = best[1]
    return dict(elements=elements, positions=positions, overall=overall,
                duration_s=(n_samples or 0) / fs, n_samples=n_samples or 0,
                arb_power_method=sorted(methods)[0] if len(methods) == 1 else sorted(methods))


def _checked_signals(signals: Mapping[str, Any]) -> tuple[dict[str, np.ndarray], int | None]:
    """The signals as float arrays of one length, each force with its velocity."""
    if not isinstance(signals, Mapping):
        raise ValueError('signals must be a mapping name -> array')
    arr: dict[str, np.ndarray] = {}
    n_samples = None
    for name, val in signals.items():
        a = np.asarray(val, dtype=float)
        if a.ndim != 1 or a.size == 0:
            raise ValueError(f'signal {name!r} must be a non-empty 1-D array, got shape {a.shape}')
        if not np.all(np.isfinite(a)):
            raise ValueError(f'signal {name!r} contains non-finite values')
        if n_samples is None:
            n_samples = a.size
        elif a.size != n_samples:
            raise ValueError(f'signal {name!r} has {a.size} samples, expected {n_samples}')
        arr[name] = a
    for name in arr:
        if name.startswith('force_') and ('vel_' + name[6:]) not in arr:
            raise ValueError(f'signal {name!r} has no velocity {"vel_" + name[6:]!r}')
    return arr, n_samples


def _force_power_stats(F: np.ndarray, P: np.ndarray, fs: float) -> dict:
    return dict(F_mean_n=float(np.mean(np.abs(F))), F_max_n=float(np.max(np.abs(F))),
                P_mean_w=float(np.mean(np.abs(P))), P_max_w=float(np.max(np.abs(P))),
                P_net_w=float(np.mean(P)), E_abs_j=float(np.sum(np.abs(P)) / fs))


_ACTUATOR_AT = {'B1_R': 'front_right', 'B1_L': 'front_left', 'B2_R': 'rear_right',
                'B2_L': 'rear_left'}


def _bogie_elements(arr: dict[str, np.ndarray], ib: int, fs: float, l_arb: float,
                    arb_power: str, elements: dict, series: dict) -> str | None:
    """Statistics of the anti-roll-bar links, vertical dampers and actuators of bogie
    ``ib`` into ``elements``; their signed (F, P) per position into ``series``.  Returns the
    anti-roll-bar power method used (None without a bar)."""
    sides = _side_names(ib)
    vd = {s: (arr.get(f'force_vdamper_{nm}'), arr.get(f'vel_vdamper_{nm}'))
          for s, nm in sides.items()}
    T, om = arr.get(f'force_arb_b{ib}'), arr.get(f'vel_arb_b{ib}')
    method = None
    if T is not None:
        have_vd = all(vd[s][1] is not None for s in 'RL')
        method = arb_power if arb_power != 'auto' else ('link' if have_vd else 'split')
        if method == 'link' and not have_vd:
            raise ValueError(f"arb_power='link' needs vel_vdamper_b{ib}_right/left")
        vc = 0.5 * (vd['R'][1] + vd['L'][1]) if method == 'link' else None
        for s, sgn in (('L', 1.0), ('R', -1.0)):
            F = sgn * T / (2 * l_arb)
            if method == 'link':
                P = F * (vc + sgn * l_arb * om)
            else:
                P = T * om / 2.0
            elements[f'ARB_B{ib}_{s}'] = _force_power_stats(F, P, fs)
            series.setdefault(f'B{ib}_{s}', []).append((F, P))
    for s in 'RL':
        F, v = vd[s]
        if F is not None:
            elements[f'VD_B{ib}_{s}'] = _force_power_stats(F, F * v, fs)
            series.setdefault(f'B{ib}_{s}', []).append((F, F * v))
        an = _ACTUATOR_AT[f'B{ib}_{s}']
        Fa, va = arr.get(f'force_act_{an}'), arr.get(f'vel_act_{an}')
        if Fa is not None:
            # u > 0 pushes the points apart: P = F v > 0 is power delivered by it
            elements[f'ACT_B{ib}_{s}'] = _force_power_stats(Fa, Fa * va, fs)
    return method


# ================================================================ the report
def requirements_report(model_or_config=None, overrides: Mapping[str, Any] | None = None,
                        rating: ActuatorRating | Mapping[str, float] | None = None) -> dict:
    """All quasi-static actuator requirements of Chapter 5 and their feasibility.

    Parameters
    ----------
    model_or_config : NamedStateSpace | VehicleConfig | None
        The passive model for Section 5.2.2 (used as given), or a configuration (built with
        ``scenario='passive', payload='full'``), or ``None`` (default configuration).
    overrides : dict
        Vehicle quantities (keys of :data:`OVERRIDE_KEYS`: ``payload_mass_kg``,
        ``cog_height_m``, ``actuator_semi_spacing_m`` ...) and scenario values
        (``lateral_acc_mps2``, ``n_actuators``, ``actuators_per_side_2d``,
        ``passive_force_per_actuator_n`` = a quoted Scenario 1 passive force used instead of
        the model).  ``dict(THESIS_INPUTS)`` reproduces the thesis's numbers.
    rating : ActuatorRating | dict | None
        Actuator to compare with (default Kjellqvist's: 13 kN, 37 kN, 4.2 kW).

    Returns
    -------
    dict
        ``inputs``, ``scenario1_passive``, ``scenario1_parallel``, ``scenario2``,
        ``scenario3``, ``summary`` (force per actuator per scenario), ``feasibility`` (rows),
        ``thesis`` (its numbers), ``notes``.  Forces in N, per actuator.
    """
    ov = dict(overrides or {})
    rating = _rating(rating)
    notes: list[str] = []
    model, cfg = _model_and_config(model_or_config)
    base = load_parameters(cfg.parameter_file)
    p = _apply_overrides(base, ov)
    a = _finite('lateral_acc_mps2', ov.get('lateral_acc_mps2', A_Y_MAX_MPS2))
    g = p['environment.gravity']
    if not abs(a) < g:
        raise ValueError(f'lateral_acc_mps2 must be smaller than gravity, got {a!r}')
    n_act = ov.get('n_actuators', 4)
    g_z_cases = {'gravity_tilted': math.sqrt(g * g - a * a), 'centripetal': g}

    s1p = _scenario1_passive(model, cfg, p, ov, a, g_z_cases, notes)
    s1c = _scenario1_parallel(p, ov, a, g_z_cases)
    m_load = p['car_body.payload_full']
    f2 = load_control_force_n(m_load, g, n_act)
    s2 = dict(payload_mass_kg=m_load, n_actuators=n_act, force_per_actuator_n=f2)
    s3 = superpose_scenario3(s1p['force_per_actuator_n'], f2)
    s3p = superpose_scenario3(s1c['force_per_actuator_n'], f2)
    s3 = dict(s3, force_per_actuator_n=s3['max_n'],
              with_parallel_roll_n=s3p['max_n'],
              note='thesis: Scenario 1 passive (32.3 kN) + Scenario 2 (13.2 kN) ~ 46 kN')

    summary = {
        'scenario1_passive': s1p['force_per_actuator_n'],
        'scenario1_parallel': s1c['force_per_actuator_n'],
        'scenario2': f2,
        'scenario3': s3['force_per_actuator_n'],
        'scenario3_parallel': s3['with_parallel_roll_n'],
    }
    feas = compare_with_rating(summary, rating, 'force_continuous')
    for row, pk in zip(feas, compare_with_rating(summary, rating, 'force_peak')):
        row['peak_limit'] = pk['limit']
        row['peak_margin'] = pk['margin']
        row['within_peak'] = pk['feasible']
    inputs = dict(
        car_body_mass_kg=p['car_body.mass'], payload_mass_kg=m_load,
        cog_height_m=p['car_body.cog_height'], secondary_height_m=p['secondary.air_spring_height'],
        actuator_semi_spacing_m=p['secondary.vertical_damper_semi_spacing'],
        air_spring_semi_spacing_m=p['secondary.air_spring_semi_spacing'],
        arb_link_semi_spacing_m=p['secondary.anti_roll_bar_link_semi_spacing'],
        primary_semi_spacing_m=p['primary.semi_spacing'],
        primary_stiffness_per_box_npm=p['primary.vertical_stiffness'],
        gravity_mps2=g, lateral_acc_mps2=a, g_z_cases_mps2=g_z_cases, n_actuators=n_act,
        overrides=sorted(ov))
    return dict(
        vehicle=_vehicle_label(ov),
        inputs=inputs, rating=dataclasses.asdict(rating),
        context=dict(case2_speed_limit_kmh=speed_limit_mps(300.0, 0.150, a_y_max=abs(a),
                                                           g=g) * 3.6),
        scenario1_passive=s1p, scenario1_parallel=s1c, scenario2=s2, scenario3=s3,
        summary=summary, feasibility=feas, thesis=dict(THESIS_RESULTS),
        thesis_input_sources=dict(THESIS_INPUT_SOURCES), notes=notes)


def _rating(rating) -> ActuatorRating:
    if rating is None:
        return ActuatorRating()
    if isinstance(rating, Mapping):
        return ActuatorRating(**rating)
    if not isinstance(rating, ActuatorRating):
        raise ValueError(f'rating must be an ActuatorRating or a dict, got {type(rating).__name__}')
    return rating


def _model_and_config(model_or_config) -> tuple[NamedStateSpace | None, VehicleConfig]:
    """The given model (or None) and its configuration."""
    if isinstance(model_or_config, NamedStateSpace):
        return model_or_config, VehicleConfig(**model_or_config.meta.get('config', {}))
    if model_or_config is None or isinstance(model_or_config, VehicleConfig):
        return None, model_or_config or VehicleConfig()
    raise ValueError('model_or_config must be a NamedStateSpace, a VehicleConfig or None, '
                     f'got {type(model_or_config).__name__}')


def _scenario1_passive(model: NamedStateSpace | None, cfg: VehicleConfig, p: ParameterSet,
                       ov: dict, a: float, g_z_cases: dict, notes: list[str]) -> dict:
    """Section 5.2.2: the quoted force, or the anti-roll bar moment of the passive model
    (built at full payload unless given and not overridden) under skewed gravity."""
    quoted = ov.get('passive_force_per_actuator_n')
    if quoted is not None:
        qv = _positive('passive_force_per_actuator_n', quoted)
        notes.append('Scenario 1 (passive) is the quoted value, not computed: the thesis\'s '
                     'vehicle model is not public.')
        return dict(method='quoted', force_per_actuator_n=qv,
                    source='passive_force_per_actuator_n (thesis 5.2.2: 32.3 kN per anti-roll '
                           'bar, from its Simpack model)')
    vehicle_ov = any(k in ov for k in OVERRIDE_KEYS)
    if model is None or vehicle_ov:
        cfg_b = dataclasses.replace(cfg, scenario='passive', payload='full')
        if model is not None:
            notes.append('model rebuilt from its configuration with the overridden '
                         'vehicle quantities')
        model = build_vehicle_model(cfg_b, p)
    mc = model.meta.get('config', {})
    if mc.get('payload') != 'full':
        notes.append(f"the given model has payload {mc.get('payload')!r}, not 'full' "
                     '(Section 5.2.2 asks for AW3)')
    cases = {}
    for nm, gz in g_z_cases.items():
        cases[nm] = passive_quasi_static(model, a, gz, params=p)
    worst = max(cases, key=lambda k: max(cases[k]['arb_force_at_actuators_n'].values()))
    w = cases[worst]
    notes.append('Scenario 1 (passive): the force per actuator is the anti-roll bar moment '
                 'moved to the actuator lever, T / (2 e); the link force T / (2 l) is what '
                 'the thesis quotes (its 32.3 kN).  The air springs\' share of the roll '
                 'moment stays with the air springs (thesis 5.2.2).')
    return dict(method='linear model static equilibrium (fictitious skewed gravity)',
                cases=cases, worst_case=worst,
                arb_torque_nm=max(abs(v) for v in w['arb_torque_nm'].values()),
                arb_link_force_n=max(w['arb_link_force_n'].values()),
                force_per_actuator_n=max(w['arb_force_at_actuators_n'].values()),
                airspring_force_at_actuators_n=max(w['airspring_force_at_actuators_n'].values()))


def _scenario1_parallel(p: ParameterSet, ov: dict, a: float, g_z_cases: dict) -> dict:
    """Section 5.2.3: the Figure 5.1 model with the vehicle's inputs, per g_z case."""
    pin = parallel_roll_inputs(p, {k: ov[k] for k in ('actuators_per_side_2d',) if k in ov})
    per_side = pin.pop('actuators_per_side_2d')
    par_cases = {}
    for nm, gz in g_z_cases.items():
        r = parallel_roll_equilibrium(a_mps2=abs(a), g_z_mps2=gz, **pin)
        r['force_per_actuator_n'] = abs(r['F_ar_n']) / per_side
        par_cases[nm] = r
    worst_p = max(par_cases, key=lambda k: par_cases[k]['force_per_actuator_n'])
    return dict(inputs=dict(pin, actuators_per_side_2d=per_side), cases=par_cases,
                worst_case=worst_p,
                force_per_actuator_n=par_cases[worst_p]['force_per_actuator_n'],
                mapping='m = car body + payload; h = cog height - secondary height; e = actuator '
                        '(damper) semi-spacing; d = air-spring semi-spacing; f = primary semi-'
                        'spacing; k_p = 4 axle boxes per side; force per actuator = F_ar / '
                        'actuators_per_side_2d')


def _vehicle_label(ov: dict) -> str:
    """Which vehicle the report is for: ours, ours overridden, or the thesis's inputs."""
    ours = ("our vehicle (Manchester Benchmark Vehicle 1 extended; not the thesis's "
            'Bombardier coach)')
    if all(k in ov for k in THESIS_INPUTS):
        extra = sorted(k for k in ov if ov[k] != THESIS_INPUTS.get(k))
        return 'thesis inputs (read, inferred or fitted: see thesis_input_sources)' + (
            f'; changed: {", ".join(extra)}' if extra else '')
    if ov:
        return ours + '; overridden: ' + ', '.join(sorted(ov))
    return ours
