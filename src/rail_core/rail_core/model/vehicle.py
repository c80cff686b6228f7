"""The railway vehicle: car body, two bogies, four wheelsets, suspension, actuators.

Built from physical elements with :mod:`rail_core.model.multibody` and the parameter file
(:mod:`rail_core.model.parameters`), then written as the state-space model of thesis eq. 8.11-8.12

    x' = A x + B u + N w,    y = C x + D u + M w

with ``u`` the four actuator forces (thesis eq. 4.1 order), ``w`` the track inputs of eq. 4.3
(lateral, vertical, roll x position, velocity, acceleration x 4 wheelsets, plus the
quasi-static lateral acceleration ``qs_lateral_acc``) or the Appendix-B form (accelerations
only, with integrator states; both in :mod:`rail_core.model.forms`), and ``y`` the eight measured signals (eq. 4.2 order) followed by
comfort-point accelerations, deflections, roll angles and element forces and velocities.

This is OUR vehicle (Manchester Benchmark Vehicle 1 extended, see the parameter file), not
the thesis's Bombardier coach, whose model is not public.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

import numpy as np

from rail_core.model.forms import check_form, disturbance_names, disturbance_units, to_appendix_b
from rail_core.model.multibody import (Actuator, Assembly, Body, FlexMode, Link, Point,
                                       free_free_beam_shape, free_free_torsion_shape,
                                       mean_square, to_first_order)
from rail_core.model.parameters import ParameterSet, load_parameters
from rail_core.signals import ACTUATOR_CHANNELS as ACTUATOR_INPUTS
from rail_core.signals import COMFORT_POINT_LABELS as COMFORT_POINTS
from rail_core.signals import MEASUREMENT_CHANNELS as MEASURED_OUTPUTS
from rail_core.signals import POSITIONS
from rail_core.statespace import NamedStateSpace

__all__ = ['VehicleConfig', 'build_vehicle_model', 'build_assembly', 'to_appendix_b',
           'MEASURED_OUTPUTS', 'ACTUATOR_INPUTS', 'COMFORT_POINTS', 'SIDES', 'POSITIONS']

# The model's inputs u are the actuator channels, its first outputs the measured channels
# y1..y8 and its comfort outputs are named by the thesis labels of the Appendix D.3 points
# (rail_core.signals); SIDES gives each side's sign of the lateral coordinate.
SIDES = {'right': -1.0, 'left': 1.0}
COMFORT_SIDE_OFFSET_M = 1.2   # lateral offset of the B1_R / B1_L points (seat rows)


@dataclass(frozen=True)
class VehicleConfig:
    """What to build.

    Parameters
    ----------
    fidelity : 'default' | 'high'
        ``high`` adds more car-body modes, bogie-frame modes, ISO 5982 passengers (with full
        payload), track structure under every wheel and uses the Appendix-B form: 300+ states.
    wheelsets : 'contact' | 'track'
        wheelsets as bodies on a linearised contact stiffness, or following the track.
    scenario : 'passive' | 'scenario1' | 'scenario3'
        Section 5.2.1: Scenario 1 removes anti-roll bars and secondary vertical dampers
        (actuators replace them); Scenario 3 adds removing the levelling system, which the
        linear dynamics does not see (quasi-static only), so its model equals Scenario 1.
    payload : 'empty' | 'full'  (full = 10 776 kg, Section 5.2.2)
    passengers : 'rigid' | 'iso5982' | None
        how a full payload is modelled; ``None`` picks iso5982 for high fidelity.
    flex_vertical, flex_torsion, flex_lateral : int
        number of car-body free-free modes (``None`` = per fidelity).
    speed_kmh : float
        sets the wheelset delays (meta ``wheelset_delays_s``).
    form : 'eq43' | 'appendix-b' | None (None = per fidelity)
    """
    fidelity: Literal['default', 'high'] = 'default'
    wheelsets: Literal['contact', 'track'] = 'contact'
    scenario: Literal['passive', 'scenario1', 'scenario3'] = 'passive'
    payload: Literal['empty', 'full'] = 'empty'
    passengers: str | None = None
    flex_vertical: int | None = None
    flex_torsion: int | None = None
    flex_lateral: int | None = None
    bogie_flex: bool | None = None
    track_structure: bool | None = None
    speed_kmh: float = 200.0
    form: str | None = None
    parameter_file: str | None = None

    def resolved(self) -> 'VehicleConfig':
        hi = self.fidelity == 'high'
        if self.fidelity not in ('default', 'high'):
            raise ValueError(f"fidelity must be 'default' or 'high', got {self.fidelity!r}")
        for name, allowed in (('wheelsets', ('contact', 'track')),
                              ('scenario', ('passive', 'scenario1', 'scenario3')),
                              ('payload', ('empty', 'full'))):
            if getattr(self, name) not in allowed:
                raise ValueError(f'{name} must be one of {allowed}, got {getattr(self, name)!r}')
        passengers = self.passengers
        if passengers is None:
            passengers = 'iso5982' if hi else 'rigid'
        if passengers not in ('rigid', 'iso5982'):
            raise ValueError(f"passengers must be 'rigid' or 'iso5982', got {passengers!r}")
        form = check_form(self.form or ('appendix-b' if hi else 'eq43'))
        if not (np.isfinite(self.speed_kmh) and self.speed_kmh > 0):
            raise ValueError(f'speed_kmh must be positive, got {self.speed_kmh!r}')
        payload = self.payload if not (hi and self.payload == 'empty' and self.passengers is None) \
            else 'full'
        return dataclasses.replace(
            self, passengers=passengers, form=form, payload=payload,
            flex_vertical=self.flex_vertical if self.flex_vertical is not None else (8 if hi else 3),
            flex_torsion=self.flex_torsion if self.flex_torsion is not None else (6 if hi else 3),
            flex_lateral=self.flex_lateral if self.flex_lateral is not None else (6 if hi else 2),
            bogie_flex=self.bogie_flex if self.bogie_flex is not None else hi,
            track_structure=(self.track_structure if self.track_structure is not None
                             else (hi and self.wheelsets == 'contact')))


@dataclass
class Geometry:
    """Derived positions (all in the vehicle frame, origin at car centre on rail level)."""
    bogie_x: tuple[float, float]
    axle_x: tuple[float, float, float, float]
    act_y: float
    floor_z: float
    act_z: float


def _geometry(p: ParameterSet) -> Geometry:
    xb = p['bogie.semi_spacing']
    a = p['bogie.semi_wheelbase']
    return Geometry((xb, -xb), (xb + a, xb - a, -xb + a, -xb - a),
                    p['secondary.vertical_damper_semi_spacing'], p['car_body.floor_height'],
                    p['secondary.air_spring_height'])


def build_assembly(config: VehicleConfig | None = None,
                   params: ParameterSet | None = None) -> tuple[Assembly, dict]:
    """Bodies and elements of the vehicle; returns the assembly and a dict of extras.

    The parts are added in a fixed order (it is the order of the coordinates and states):
    car body, bogie frames, wheelsets, then per axle the primary suspension and the
    wheel-rail contact (with the track structure under it), the secondary suspension, the
    actuators and the passengers.
    """
    cfg = (config or VehicleConfig()).resolved()
    p = params or load_parameters(cfg.parameter_file)
    geo = _geometry(p)
    asm = Assembly(n_tracks=4)
    payload = p['car_body.payload_full'] if cfg.payload == 'full' else 0.0
    _add_car_body(asm, p, cfg, payload if cfg.passengers == 'rigid' else 0.0)
    _add_bogies(asm, p, cfg, geo)
    if cfg.wheelsets == 'contact':
        _add_wheelsets(asm, p, cfg, geo)
    for k, xw in enumerate(geo.axle_x, start=1):
        _add_primary_suspension(asm, p, cfg, k, xw)
        if cfg.wheelsets == 'contact':
            _add_contact(asm, p, cfg, k, xw)
    _add_secondary_suspension(asm, p, cfg, geo)
    _add_actuators(asm, geo)
    if payload > 0 and cfg.passengers == 'iso5982':
        pax_bodies = _add_passengers(asm, p, payload, p['car_body.length'], geo.floor_z)
        # the non-vibrating share of the passengers moves with the car body
        rigid_share = sum(share for _, share in pax_bodies)
        cb = asm.bodies['car_body']
        scale = (cb.mass + rigid_share) / cb.mass
        cb.mass += rigid_share
        cb.inertia = tuple(np.array(cb.inertia) * scale)
    extras = dict(config=cfg, params=p, geometry=geo, gravity=p['environment.gravity'])
    return asm, extras


def _add_car_body(asm: Assembly, p: ParameterSet, cfg: VehicleConfig, rigid_payload: float):
    """The car body with its free-free bending and torsion modes; a rigid payload is
    spread like the car body's own mass (mass and inertia scaled alike)."""
    L = p['car_body.length']
    m_cb = p['car_body.mass']
    I_cb = np.array([p['car_body.Ixx'], p['car_body.Iyy'], p['car_body.Izz']])
    if rigid_payload > 0:
        scale = (m_cb + rigid_payload) / m_cb
        m_cb, I_cb = m_cb + rigid_payload, I_cb * scale
    zeta = p['car_body.flex.damping_ratio']
    modes = []
    for i, f in enumerate(p['car_body.flex.vertical_bending_hz'][:cfg.flex_vertical]):
        sh = free_free_beam_shape(i + 1, L)
        modes.append(FlexMode(f'bend_v{i + 1}', f, zeta, m_cb * mean_square(sh, L),
                              lambda r, sh=sh: np.array([0.0, 0.0, sh(r[0])])))
    for i, f in enumerate(p['car_body.flex.torsion_hz'][:cfg.flex_torsion]):
        sh = free_free_torsion_shape(i + 1, L)
        modes.append(FlexMode(f'torsion{i + 1}', f, zeta, I_cb[0] * mean_square(sh, L),
                              lambda r, sh=sh: sh(r[0]) * np.array([0.0, -r[2], r[1]])))
    for i, f in enumerate(p['car_body.flex.lateral_bending_hz'][:cfg.flex_lateral]):
        sh = free_free_beam_shape(i + 1, L)
        modes.append(FlexMode(f'bend_y{i + 1}', f, zeta, m_cb * mean_square(sh, L),
                              lambda r, sh=sh: np.array([0.0, sh(r[0]), 0.0])))
    if cfg.flex_vertical > len(p['car_body.flex.vertical_bending_hz']) or \
            cfg.flex_torsion > len(p['car_body.flex.torsion_hz']) or \
            cfg.flex_lateral > len(p['car_body.flex.lateral_bending_hz']):
        raise ValueError('more car-body modes asked for than the parameter file defines')
    asm.add_body(Body('car_body', m_cb, tuple(I_cb), (0.0, 0.0, p['car_body.cog_height']),
                      ('y', 'z', 'roll', 'pitch', 'yaw'), modes, 'car body'))


def _add_bogies(asm: Assembly, p: ParameterSet, cfg: VehicleConfig, geo: Geometry):
    """The two bogie frames; with ``bogie_flex`` four frame modes each (two warps, two
    bendings)."""
    zb = p['bogie.cog_height']
    for ib, xb in enumerate(geo.bogie_x, start=1):
        bmodes = []
        if cfg.bogie_flex:
            a = p['bogie.semi_wheelbase']
            f_t, f_b, f_l, f_t2 = p['bogie.flex_hz']
            zf = p['bogie.flex_damping_ratio']
            x = np.linspace(-a, a, 401)
            # simple polynomial shapes over the frame length, orthogonal to its rigid motions
            warp = lambda r, a=a: (r[0] / a) * np.array([0.0, -r[2], r[1]])
            bend_z = lambda r, a=a: np.array([0.0, 0.0, 1.5 * ((r[0] / a) ** 2 - 1.0 / 3.0)])
            bend_y = lambda r, a=a: np.array([0.0, 1.5 * ((r[0] / a) ** 2 - 1.0 / 3.0), 0.0])
            warp2 = lambda r, a=a: (2.5 * (r[0] / a) ** 3 - 1.5 * r[0] / a) * np.array(
                [0.0, -r[2], r[1]])
            ms_b = float(np.mean((1.5 * ((x / a) ** 2 - 1 / 3)) ** 2))
            ms_w2 = float(np.mean((2.5 * (x / a) ** 3 - 1.5 * x / a) ** 2))
            bmodes = [FlexMode('warp', f_t, zf, p['bogie.Ixx'] * float(np.mean((x / a) ** 2)), warp),
                      FlexMode('bend_v', f_b, zf, p['bogie.mass'] * ms_b, bend_z),
                      FlexMode('bend_y', f_l, zf, p['bogie.mass'] * ms_b, bend_y),
                      FlexMode('warp2', f_t2, zf, p['bogie.Ixx'] * ms_w2, warp2)]
        asm.add_body(Body(f'bogie{ib}', p['bogie.mass'],
                          (p['bogie.Ixx'], p['bogie.Iyy'], p['bogie.Izz']), (xb, 0.0, zb),
                          ('y', 'z', 'roll', 'pitch', 'yaw'), bmodes, f'bogie frame {ib}'))


def _add_wheelsets(asm: Assembly, p: ParameterSet, cfg: VehicleConfig, geo: Geometry):
    """The four wheelsets as bodies (on the contact stiffness); high fidelity adds the
    first symmetric axle bending mode."""
    r0 = p['wheelset.wheel_radius']
    b0 = p['wheelset.contact_semi_distance']
    for k, xw in enumerate(geo.axle_x, start=1):
        wmodes = []
        if cfg.fidelity == 'high':
            # first symmetric axle bending: wheels move against the axle centre
            bend = lambda r, b0=b0: np.array([0.0, 0.0, 1.5 * ((r[1] / b0) ** 2 - 1 / 3)])
            y = np.linspace(-b0, b0, 401)
            wmodes = [FlexMode('axle_bend', p['wheelset.axle_bending_hz'],
                               p['wheelset.axle_bending_damping_ratio'], p['wheelset.mass'] *
                               float(np.mean((1.5 * ((y / b0) ** 2 - 1 / 3)) ** 2)), bend)]
        asm.add_body(Body(f'ws{k}', p['wheelset.mass'],
                          (p['wheelset.Ixx'], p['wheelset.Ixx'], p['wheelset.Izz']),
                          (xw, 0.0, r0), ('y', 'z', 'roll', 'yaw'), wmodes, f'wheelset {k}'))


def _add_primary_suspension(asm: Assembly, p: ParameterSet, cfg: VehicleConfig, k: int,
                            xw: float):
    """Primary springs and vertical dampers at both axle boxes of wheelset ``k``, between
    the bogie frame and the wheelset (or the track, for wheelsets following it)."""
    yp = p['primary.semi_spacing']
    r0 = p['wheelset.wheel_radius']
    hi = cfg.fidelity == 'high'
    ib = 1 if k <= 2 else 2
    lower = f'ws{k}' if cfg.wheelsets == 'contact' else f'track:{k}'
    for side, sgn in SIDES.items():
        pt = (xw, sgn * yp, r0)
        a, b = Point(f'bogie{ib}', pt), Point(lower, pt)
        nm = f'prim_ws{k}_{side}'
        asm.add_link(Link(f'{nm}_spring_z', 'primary_spring', [(1.0, a, b)], (0, 0, 1),
                          k=p['primary.vertical_stiffness'],
                          ks=p['primary.rubber_maxwell_stiffness'] if hi else 0.0,
                          cs=p['primary.rubber_maxwell_damping'] if hi else 0.0,
                          group='primary'))
        asm.add_link(Link(f'{nm}_damper_z', 'primary_damper', [(1.0, a, b)], (0, 0, 1),
                          ks=p['primary.damper_series_stiffness'],
                          cs=p['primary.vertical_damping'], group='primary'))
        asm.add_link(Link(f'{nm}_spring_y', 'primary_spring', [(1.0, a, b)], (0, 1, 0),
                          k=p['primary.lateral_stiffness'], group='primary'))
        asm.add_link(Link(f'{nm}_spring_x', 'primary_spring', [(1.0, a, b)], (1, 0, 0),
                          k=p['primary.longitudinal_stiffness'], group='primary'))


def _add_contact(asm: Assembly, p: ParameterSet, cfg: VehicleConfig, k: int, xw: float):
    """Wheel-rail contact of wheelset ``k``: vertical and lateral contact stiffness and
    damping, longitudinal creep damping.  The track input acts at the contact point, or,
    with ``track_structure``, at the ground under rail, sleeper and ballast."""
    b0 = p['wheelset.contact_semi_distance']
    for side, sgn in SIDES.items():
        pt = (xw, sgn * b0, 0.0)
        wheel = Point(f'ws{k}', pt)
        track = Point(f'track:{k}', pt)
        if cfg.track_structure:
            # contact elongation: wheel - rail top - track irregularity
            terms = [(1.0, wheel, Point(f'rail_ws{k}_{side}', pt)),
                     (-1.0, track, Point('ground', pt))]
        else:
            terms = [(1.0, wheel, track)]
        asm.add_link(Link(f'contact_ws{k}_{side}_z', 'contact', list(terms), (0, 0, 1),
                          k=p['contact.vertical_stiffness'],
                          c=p['contact.vertical_damping'], group='contact'))
        asm.add_link(Link(f'contact_ws{k}_{side}_y', 'contact', list(terms), (0, 1, 0),
                          k=p['contact.lateral_stiffness'],
                          c=p['contact.lateral_damping'], group='contact'))
        if cfg.track_structure:
            _add_track_structure(asm, p, k, side, pt)
        asm.add_link(Link(f'creep_ws{k}_{side}_x', 'contact',
                          [(1.0, wheel, Point('ground', pt))], (1, 0, 0),
                          c=p['contact.longitudinal_damping'], group='contact'))


def _add_track_structure(asm: Assembly, p: ParameterSet, k: int, side: str, pt: tuple):
    """Rail share, sleeper share and ballast under one wheel, on pad, sleeper and ballast
    stiffness to the ground; the rail also on a lateral stiffness."""
    xw, yw, _ = pt
    rail, slp, bal = f'rail_ws{k}_{side}', f'sleeper_ws{k}_{side}', f'ballast_ws{k}_{side}'
    asm.add_body(Body(rail, p['track_structure.rail_mass'], (1.0, 1.0, 1.0),
                      pt, ('y', 'z'), [], 'rail share'))
    asm.add_body(Body(slp, p['track_structure.sleeper_mass'], (1.0, 1.0, 1.0),
                      (xw, yw, -0.2), ('z',), [], 'sleeper share'))
    asm.add_body(Body(bal, p['track_structure.ballast_mass'], (1.0, 1.0, 1.0),
                      (xw, yw, -0.5), ('z',), [], 'ballast'))
    top = Point(rail, pt)
    asm.add_link(Link(f'pad_ws{k}_{side}', 'track', [(1.0, top, Point(slp, pt))],
                      (0, 0, 1), k=p['track_structure.pad_stiffness'],
                      c=p['track_structure.pad_damping'], group='track'))
    asm.add_link(Link(f'sleeper_ws{k}_{side}', 'track',
                      [(1.0, Point(slp, pt), Point(bal, pt))], (0, 0, 1),
                      k=p['track_structure.sleeper_stiffness'],
                      c=p['track_structure.sleeper_damping'], group='track'))
    asm.add_link(Link(f'ballast_ws{k}_{side}', 'track',
                      [(1.0, Point(bal, pt), Point('ground', pt))], (0, 0, 1),
                      k=p['track_structure.ballast_stiffness'],
                      c=p['track_structure.ballast_damping'], group='track'))
    asm.add_link(Link(f'rail_lat_ws{k}_{side}', 'track',
                      [(1.0, top, Point('ground', pt))], (0, 1, 0),
                      k=p['track_structure.lateral_stiffness'],
                      c=p['track_structure.lateral_damping'], group='track'))


def _add_secondary_suspension(asm: Assembly, p: ParameterSet, cfg: VehicleConfig,
                              geo: Geometry):
    """Air springs, yaw and lateral dampers of both bogies; in the passive scenario also
    the secondary vertical dampers and the anti-roll bars (Scenario 1 removes them,
    Section 5.2.1)."""
    ya = p['secondary.air_spring_semi_spacing']
    za = geo.act_z
    passive = cfg.scenario == 'passive'
    hi = cfg.fidelity == 'high'
    for ib, xb in enumerate(geo.bogie_x, start=1):
        cb, bg = 'car_body', f'bogie{ib}'
        for side, sgn in SIDES.items():
            pt = (xb, sgn * ya, za)
            a, b = Point(cb, pt), Point(bg, pt)
            nm = f'airspring_b{ib}_{side}'
            asm.add_link(Link(f'{nm}_z', 'air_spring', [(1.0, a, b)], (0, 0, 1),
                              k=p['secondary.air_spring_vertical_stiffness'],
                              ks=p['secondary.air_spring_volume_stiffness'],
                              cs=p['secondary.air_spring_orifice_damping'], group='secondary'))
            if hi:
                asm.add_link(Link(f'{nm}_z_relax', 'air_spring', [(1.0, a, b)], (0, 0, 1),
                                  ks=p['secondary.air_spring_relaxation_stiffness'],
                                  cs=p['secondary.air_spring_relaxation_damping'],
                                  group='secondary'))
            asm.add_link(Link(f'{nm}_y', 'air_spring', [(1.0, a, b)], (0, 1, 0),
                              k=p['secondary.air_spring_lateral_stiffness'],
                              ks=p['secondary.air_spring_lateral_maxwell_stiffness'] if hi else 0.0,
                              cs=p['secondary.air_spring_lateral_maxwell_damping'] if hi else 0.0,
                              group='secondary'))
            asm.add_link(Link(f'{nm}_x', 'air_spring', [(1.0, a, b)], (1, 0, 0),
                              k=p['secondary.air_spring_longitudinal_stiffness'],
                              group='secondary'))
            pd = (xb, sgn * geo.act_y, za)
            if passive:
                asm.add_link(Link(f'vdamper_b{ib}_{side}', 'vertical_damper',
                                  [(1.0, Point(cb, pd), Point(bg, pd))], (0, 0, 1),
                                  ks=p['secondary.vertical_damper_series_stiffness'],
                                  cs=p['secondary.vertical_damping'], group='secondary'))
            py = (xb, sgn * p['secondary.yaw_damper_semi_spacing'], 0.8)
            asm.add_link(Link(f'yawdamper_b{ib}_{side}', 'yaw_damper',
                              [(1.0, Point(cb, py), Point(bg, py))], (1, 0, 0),
                              ks=p['secondary.yaw_damper_series_stiffness'],
                              cs=p['secondary.yaw_damping'], group='secondary'))
        pl = (xb, 0.0, 0.8)
        asm.add_link(Link(f'latdamper_b{ib}', 'lateral_damper', [(1.0, Point(cb, pl), Point(bg, pl))],
                          (0, 1, 0), ks=p['secondary.lateral_damper_series_stiffness'],
                          cs=p['secondary.lateral_damping'], group='secondary'))
        if passive:
            bl = p['secondary.anti_roll_bar_link_semi_spacing']
            left, right = (xb, bl, za), (xb, -bl, za)
            # elongation = relative roll angle car body - bogie (rad), (d_L - d_R) / (2 bl)
            terms = [(1 / (2 * bl), Point(cb, left), Point(bg, left)),
                     (-1 / (2 * bl), Point(cb, right), Point(bg, right))]
            asm.add_link(Link(f'arb_b{ib}', 'anti_roll_bar', terms, (0, 0, 1),
                              k=p['secondary.anti_roll_bar_stiffness'], force_unit='N m',
                              group='secondary'))


def _add_actuators(asm: Assembly, geo: Geometry):
    """The four actuators at the secondary vertical damper positions (Section 4.1.2), in
    the u order of eq. 4.1."""
    for name, pos in zip(ACTUATOR_INPUTS, POSITIONS):
        front, side = pos.split('_')
        xb = geo.bogie_x[0 if front == 'front' else 1]
        pt = (xb, SIDES[side] * geo.act_y, geo.act_z)
        asm.add_actuator(Actuator(name, Point('car_body', pt),
                                  Point(f'bogie{1 if front == "front" else 2}', pt), (0, 0, 1)))


def _add_passengers(asm: Assembly, p: ParameterSet, payload: float, L: float, floor_z: float):
    """Appendix A: four seated and two standing lumps, 2-DOF (vertical, lateral) each."""
    pm = p['passengers.person_mass']
    n_seated = p['passengers.seated_count']
    n_standing = max(0.0, (payload - n_seated * pm) / pm)   # 43.68 for the AW3 payload
    Lr = p['passengers.length_fraction'] * L
    lumps = []
    for xs in (Lr / 4, -Lr / 4):
        for ys in (0.8, -0.8):
            lumps.append(('seated', (xs, ys), n_seated / 4))
    for xs in (Lr / 2 - 1.0, -(Lr / 2 - 1.0)):
        lumps.append(('standing', (xs, 0.0), n_standing / 2))
    lat = p['passengers.lateral_factor']
    out = []
    for i, (kind, (x, y), count) in enumerate(lumps, start=1):
        frac = p[f'passengers.{kind}_mass_fraction']
        fz = p[f'passengers.{kind}_stage_hz']
        zt = p[f'passengers.{kind}_damping_ratio']
        if kind == 'seated':
            z_attach = floor_z + p['passengers.seated_attach_height']
            z_cog = z_attach + p['passengers.seated_cog_above_attach']
        else:
            z_attach = floor_z
            z_cog = floor_z + p['passengers.standing_cog_height']
        m_total = count * pm
        masses = [m_total * f for f in frac]
        names = [f'pax{i}_{kind}_m1', f'pax{i}_{kind}_m2']
        zs = [z_attach + 0.5 * (z_cog - z_attach), z_cog]
        for nm, m, z in zip(names, masses, zs):
            asm.add_body(Body(nm, m, (1.0, 1.0, 1.0), (x, y, z), ('y', 'z'), [],
                              f'{kind} passengers lump {i}'))
        chain = [Point('car_body', (x, y, z_attach)), Point(names[0], (x, y, zs[0])),
                 Point(names[1], (x, y, zs[1]))]
        for st in range(2):
            w = 2 * np.pi * fz[st]
            k = masses[st] * w ** 2
            c = 2 * zt[st] * masses[st] * w
            a, b = chain[st + 1], chain[st]
            asm.add_link(Link(f'pax{i}_stage{st + 1}_z', 'passenger', [(1.0, a, b)], (0, 0, 1),
                              k=k, c=c, group='passengers'))
            asm.add_link(Link(f'pax{i}_stage{st + 1}_y', 'passenger', [(1.0, a, b)], (0, 1, 0),
                              k=lat * k, c=lat * c, group='passengers'))
        out.append((i, m_total * (1 - sum(frac))))
    return out


def build_vehicle_model(config: VehicleConfig | None = None,
                        params: ParameterSet | None = None, **kwargs) -> NamedStateSpace:
    """The vehicle as a :class:`NamedStateSpace` (continuous time).

    ``kwargs`` are :class:`VehicleConfig` fields (``build_vehicle_model(scenario='scenario1')``).
    """
    if kwargs:
        config = dataclasses.replace(config or VehicleConfig(), **kwargs)
    asm, extras = build_assembly(config, params)
    cfg: VehicleConfig = extras['config']
    geo: Geometry = extras['geometry']
    p: ParameterSet = extras['params']
    sys2 = asm.assemble()
    A, Bu, Bpos, Bvel, Bg, Minv = to_first_order(sys2)
    n, ns = sys2.M.shape[0], len(sys2.ks)
    state_names = ([f'{c}.pos' for c in sys2.coordinate_names] +
                   [f'{c}.vel' for c in sys2.coordinate_names] + sys2.series_names)
    wn, wu = disturbance_names('eq43'), disturbance_units('eq43')
    N = _disturbance_matrix(asm, Bpos, Bvel, Minv, 2 * n + ns, len(wn))

    rows = _OutputRows(asm, A, Bu, N, n)
    _measured_outputs(rows, geo)
    _comfort_outputs(rows, geo)
    _deflection_outputs(rows, geo, p)
    _element_outputs(rows, asm, sys2.series_names, geo)
    C, D, M = rows.matrices()
    meta = dict(
        description='Railway vehicle (Manchester Benchmark Vehicle 1 extended; not the '
                    "thesis's Bombardier coach)",
        config=dataclasses.asdict(cfg), parameter_origin=p.origin,
        axle_x_m=list(geo.axle_x), bogie_x_m=list(geo.bogie_x),
        speed_mps=cfg.speed_kmh / 3.6,
        wheelset_delays_s=[(geo.axle_x[0] - x) / (cfg.speed_kmh / 3.6) for x in geo.axle_x],
        n_coordinates=n, n_series_states=ns, gravity_state_input=Bg.tolist(),
        gravity=extras['gravity'], form='eq43',
        bodies={b.name: b.description for b in asm.bodies.values()})
    model = NamedStateSpace.build(A, Bu, N, C, D, M, state_names=state_names,
                                  input_names=ACTUATOR_INPUTS, disturbance_names=wn,
                                  output_names=rows.names, input_units=['N'] * 4,
                                  disturbance_units=wu, output_units=rows.units, meta=meta)
    if cfg.form == 'appendix-b':
        model = to_appendix_b(model)
    return model


def _disturbance_matrix(asm: Assembly, Bpos: np.ndarray, Bvel: np.ndarray, Minv: np.ndarray,
                        nx: int, nw: int) -> np.ndarray:
    """N of the eq. 4.3 form: per wheelset (lat, vert, roll) x (pos, vel, acc), then the
    quasi-static lateral acceleration."""
    n = Minv.shape[0]
    N = np.zeros((nx, nw))
    for k in range(4):
        for c in range(3):
            col = 9 * k + 3 * c
            N[:, col] = Bpos[:, 3 * k + c]
            N[:, col + 1] = Bvel[:, 3 * k + c]
            # acceleration columns: no inertial coupling of the track into the vehicle body
            # equations (zero), but kept so the form matches eq. 4.3 / Appendix B
    # quasi-static lateral acceleration: apparent body force m * a_y on every body (+y)
    f_lat = np.zeros(n)
    off = 0
    for b in asm.bodies.values():
        f_lat[off:off + b.n] += b.T(b.cog).T @ np.array([0.0, b.mass, 0.0])
        if b.modes:
            f_lat[off + len(b.dofs):off + b.n] = 0.0
        off += b.n
    N[n:2 * n, nw - 1] = Minv @ f_lat
    return N


class _OutputRows:
    """The output equation ``y = C x + D u + M w``, built one named row (with unit) at a time.

    Rows come from the kinematics of the assembly: the acceleration of a point (the
    acceleration rows of ``A, B, N`` projected on a direction), and the elongation of a set
    of point pairs or its rate (position or velocity coordinates, with the track inputs'
    position or velocity columns of ``M``).
    """

    def __init__(self, asm: Assembly, A: np.ndarray, Bu: np.ndarray, N: np.ndarray, n: int):
        self.asm, self.A, self.Bu, self.N, self.n = asm, A, Bu, N, n
        self.nx, self.nu, self.nw = A.shape[0], Bu.shape[1], N.shape[1]
        self._C, self._D, self._M = [], [], []
        self.names: list[str] = []
        self.units: list[str] = []

    def add(self, name: str, unit: str, Crow, Drow=None, Mrow=None) -> None:
        self._C.append(Crow)
        self._D.append(np.zeros(self.nu) if Drow is None else Drow)
        self._M.append(np.zeros(self.nw) if Mrow is None else Mrow)
        self.names.append(name)
        self.units.append(unit)

    def acceleration(self, point: Point, direction) -> tuple[np.ndarray, ...]:
        """Rows (C, D, M) of the acceleration of ``point`` along ``direction``."""
        Tq, _ = self.asm.point_map(point)
        t = np.asarray(direction, float) @ Tq
        acc_rows = slice(self.n, 2 * self.n)
        return t @ self.A[acc_rows], t @ self.Bu[acc_rows], t @ self.N[acc_rows]

    def relative(self, pa, pb, direction=(0, 0, 1), terms=None,
                 derivative: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Rows (C, M) of an elongation (derivative 0) or its rate (derivative 1)."""
        n = self.n
        gq, gw = self.asm.elongation_map(terms or [(1.0, pa, pb)], direction)
        Crow = np.zeros(self.nx)
        Crow[derivative * n:(derivative + 1) * n] = gq
        Mrow = np.zeros(self.nw)
        for k in range(4):
            for c in range(3):
                Mrow[9 * k + 3 * c + derivative] = gw[3 * k + c]
        return Crow, Mrow

    def deflection(self, pa, pb, direction=(0, 0, 1), terms=None):
        return self.relative(pa, pb, direction, terms, 0)

    def rate(self, pa, pb, direction=(0, 0, 1), terms=None):
        return self.relative(pa, pb, direction, terms, 1)

    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.array(self._C), np.array(self._D), np.array(self._M)


def _actuator_points(geo: Geometry, pos: str) -> tuple[Point, Point]:
    """Car-body and bogie-frame points of the actuator (and sensors) at ``pos``."""
    front, side = pos.split('_')
    ib = 1 if front == 'front' else 2
    pt = (geo.bogie_x[ib - 1], SIDES[side] * geo.act_y, geo.act_z)
    return Point('car_body', pt), Point(f'bogie{ib}', pt)


def _measured_outputs(rows: _OutputRows, geo: Geometry) -> None:
    """y1..y8 (eq. 4.2), then the car-body vertical displacement and velocity at the
    sensor points (the Chapter 6 checks)."""
    for name in MEASURED_OUTPUTS:
        kind, pos = name.split('_', 1)
        a, b = _actuator_points(geo, pos)
        if kind == 'acc':
            rows.add(name, 'm/s^2', *rows.acceleration(a, (0, 0, 1)))
        else:
            Crow, Mrow = rows.deflection(a, b)
            rows.add(name, 'm', Crow, None, Mrow)
    n, nx = rows.n, rows.nx
    for pos in POSITIONS:
        a, _ = _actuator_points(geo, pos)
        Tq, _ = rows.asm.point_map(a)
        tz = Tq[2]
        Crow = np.zeros(nx)
        Crow[:n] = tz
        rows.add(f'disp_{pos}', 'm', Crow)
        Crow = np.zeros(nx)
        Crow[n:2 * n] = tz
        rows.add(f'velz_{pos}', 'm/s', Crow)


def _comfort_outputs(rows: _OutputRows, geo: Geometry) -> None:
    """Vertical and lateral floor accelerations at the comfort points (Appendix D.3)."""
    cp_xy = {'B1_C': (geo.bogie_x[0], 0.0), 'C_C': (0.0, 0.0), 'B2_C': (geo.bogie_x[1], 0.0),
             'B1_R': (geo.bogie_x[0], -COMFORT_SIDE_OFFSET_M),
             'B1_L': (geo.bogie_x[0], COMFORT_SIDE_OFFSET_M)}
    for cp in COMFORT_POINTS:
        x, y = cp_xy[cp]
        pt = Point('car_body', (x, y, geo.floor_z))
        rows.add(f'acc_z_{cp}', 'm/s^2', *rows.acceleration(pt, (0, 0, 1)))
        rows.add(f'acc_y_{cp}', 'm/s^2', *rows.acceleration(pt, (0, 1, 0)))


def _deflection_outputs(rows: _OutputRows, geo: Geometry, p: ParameterSet) -> None:
    """Secondary deflections at the bogie centres and every air spring, and the roll angle
    car body - bogie over the air springs (Appendix D.4, D.5)."""
    for ib, xb in enumerate(geo.bogie_x, start=1):
        pc = (xb, 0.0, geo.act_z)
        Crow, Mrow = rows.deflection(Point('car_body', pc), Point(f'bogie{ib}', pc))
        rows.add(f'defl_b{ib}_centre', 'm', Crow, None, Mrow)
        for side, sgn in SIDES.items():
            pt = (xb, sgn * p['secondary.air_spring_semi_spacing'], geo.act_z)
            Crow, Mrow = rows.deflection(Point('car_body', pt), Point(f'bogie{ib}', pt))
            rows.add(f'defl_airspring_b{ib}_{side}', 'm', Crow, None, Mrow)
        bl = p['secondary.air_spring_semi_spacing']
        lp, rp = (xb, bl, geo.act_z), (xb, -bl, geo.act_z)
        terms = [(1 / (2 * bl), Point('car_body', lp), Point(f'bogie{ib}', lp)),
                 (-1 / (2 * bl), Point('car_body', rp), Point(f'bogie{ib}', rp))]
        Crow, Mrow = rows.deflection(None, None, terms=terms)
        rows.add(f'roll_b{ib}', 'rad', Crow, None, Mrow)


def _element_outputs(rows: _OutputRows, asm: Assembly, series_names: list[str],
                     geo: Geometry) -> None:
    """Force and relative velocity of every secondary element (except the air springs'
    lateral and longitudinal parts) and of the actuators: force and power, Chapter 5 /
    Appendix D."""
    n = rows.n
    series_index = {nm: i for i, nm in enumerate(series_names)}
    for link in asm.links:
        if link.group not in ('secondary',) or link.kind == 'air_spring' and link.direction != (0, 0, 1):
            continue
        Cd, Md = rows.deflection(None, None, link.direction, terms=link.terms)
        Cv, Mv = rows.rate(None, None, link.direction, terms=link.terms)
        Cf = link.k * Cd + link.c * Cv
        Mf = link.k * Md + link.c * Mv
        if link.has_series:
            i = series_index[f'{link.name}.series_defl']
            Cs = Cd.copy()
            Cs[2 * n + i] -= 1.0
            Cf = Cf + link.ks * Cs
            Mf = Mf + link.ks * Md
        rows.add(f'force_{link.name}', link.force_unit, Cf, None, Mf)
        rows.add(f'vel_{link.name}', 'rad/s' if link.force_unit == 'N m' else 'm/s', Cv, None, Mv)
    for j, (name, pos) in enumerate(zip(ACTUATOR_INPUTS, POSITIONS)):
        a, b = _actuator_points(geo, pos)
        Drow = np.zeros(rows.nu)
        Drow[j] = 1.0
        rows.add(f'force_{name}', 'N', np.zeros(rows.nx), Drow, None)
        Cv, Mv = rows.rate(a, b)
        rows.add(f'vel_{name}', 'm/s', Cv, None, Mv)
