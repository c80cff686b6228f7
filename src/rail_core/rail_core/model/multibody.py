"""Linear multibody assembly: bodies, points, force elements -> M, C, K -> state space.

Small-rotation 3-D kinematics.  A body has generalised coordinates (a subset of its rigid
DOFs ``x, y, z, roll, pitch, yaw`` about its centre of gravity, plus optional flexible mode
coordinates).  The displacement of a body-fixed point ``p`` is ``T(p) q_body`` with

    T(p) = [e_x, e_y, e_z, e_x x r, e_y x r, e_z x r, phi_1(p), ...],   r = p - cog

(columns restricted to the body's DOFs).  Coordinates: x forward, y left, z up.

Track inputs: a *track attachment* ``k`` (one per wheelset) moves with the track
irregularity of wheelset ``k``: lateral, vertical and roll position (``w_pos``), so a point
``p`` on it moves by ``G(p) w_pos,k`` with columns ``e_y, e_z, e_x x p``.

Elements act along a unit direction ``e`` between point ``a`` (on body A or a track
attachment) and point ``b`` (on body B or a track attachment); the elongation is
``delta = e . (u_a - u_b)``.  A :class:`Link` has parallel stiffness ``k`` and damping ``c`` and
optionally a series branch (stiffness ``ks`` in series with damping ``cs``: a damper with
end-rubber stiffness, or an air-spring reservoir behind its orifice), whose internal
deflection is a first-order state.  Generalised links (anti-roll bars) use any linear
combination of point-pair elongations.  Actuators are force inputs acting like a link
with force ``+u`` pushing the points apart (a positive vertical actuator force between car
body above and bogie below pushes the car body up).

Equations:

    M q'' + C q' + K q = -Kw w_pos - Cw w_vel - Gs' ks (Gs q + Gsw w_pos - s) + Bq u + fg
    s' = (ks / cs) (Gs q + Gsw w_pos - s)

with state ``x = [q, q', s]``.  Energy: kinetic ``q'Mq'/2``, potential ``q'Kq/2 + ks (d-s)^2/2``,
dissipation ``q'Cq' + cs s'^2`` (used by the energy-balance test).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

__all__ = ['RIGID_DOFS', 'FlexMode', 'Body', 'Point', 'Link', 'Actuator', 'Assembly',
           'LinearSystem2']

RIGID_DOFS = ('x', 'y', 'z', 'roll', 'pitch', 'yaw')
TRACK_CHANNELS = ('lat', 'vert', 'roll')


@dataclass(frozen=True)
class FlexMode:
    """A flexible mode of a body: ``shape(r) -> 3-vector`` at body point ``r`` (relative to cog)."""
    name: str
    freq_hz: float
    damping_ratio: float
    modal_mass: float
    shape: Callable[[np.ndarray], np.ndarray]


@dataclass
class Body:
    name: str
    mass: float
    inertia: tuple[float, float, float]   # Ixx, Iyy, Izz about the cog (principal axes)
    cog: tuple[float, float, float]
    dofs: tuple[str, ...]
    modes: list[FlexMode] = field(default_factory=list)
    description: str = ''

    def __post_init__(self):
        bad = [d for d in self.dofs if d not in RIGID_DOFS]
        if bad:
            raise ValueError(f'body {self.name}: unknown DOFs {bad}; use {RIGID_DOFS}')

    @property
    def coordinate_names(self) -> list[str]:
        return [f'{self.name}.{d}' for d in self.dofs] + [f'{self.name}.{m.name}' for m in self.modes]

    @property
    def n(self) -> int:
        return len(self.dofs) + len(self.modes)

    def T(self, point) -> np.ndarray:
        """3 x n map from this body's coordinates to the displacement of ``point``."""
        r = np.asarray(point, float) - np.asarray(self.cog, float)
        ex, ey, ez = np.eye(3)
        cols = {'x': ex, 'y': ey, 'z': ez, 'roll': np.cross(ex, r), 'pitch': np.cross(ey, r),
                'yaw': np.cross(ez, r)}
        out = [cols[d] for d in self.dofs] + [np.asarray(m.shape(r), float) for m in self.modes]
        return np.array(out).T.reshape(3, self.n)

    def mass_matrix(self) -> np.ndarray:
        diag = {'x': self.mass, 'y': self.mass, 'z': self.mass, 'roll': self.inertia[0],
                'pitch': self.inertia[1], 'yaw': self.inertia[2]}
        return np.diag([diag[d] for d in self.dofs] + [m.modal_mass for m in self.modes])

    def modal_stiffness_damping(self):
        k = [m.modal_mass * (2 * np.pi * m.freq_hz) ** 2 for m in self.modes]
        c = [2 * m.damping_ratio * m.modal_mass * 2 * np.pi * m.freq_hz for m in self.modes]
        return np.array(k), np.array(c)


@dataclass(frozen=True)
class Point:
    """A point on a body (``owner`` = body name), on track attachment ``track:k`` (k = 1..4,
    moving with the irregularity under wheelset k) or on the fixed ``ground``."""
    owner: str
    xyz: tuple[float, float, float]


@dataclass
class Link:
    """Spring-damper (optionally with a series spring-damper branch) along ``direction``.

    ``terms`` is a list of ``(coefficient, point_a, point_b)``: the elongation is
    ``sum coef * e . (u_a - u_b)``.  A simple element has one term with coefficient 1.
    """
    name: str
    kind: str
    terms: list[tuple[float, Point, Point]]
    direction: tuple[float, float, float]
    k: float = 0.0
    c: float = 0.0
    ks: float = 0.0
    cs: float = 0.0
    force_unit: str = 'N'
    group: str = ''

    @property
    def has_series(self) -> bool:
        return self.ks > 0 and self.cs > 0


@dataclass
class Actuator:
    name: str
    a: Point
    b: Point
    direction: tuple[float, float, float]


@dataclass
class LinearSystem2:
    """Second-order system with first-order internal states, before the state-space step."""
    coordinate_names: list[str]
    series_names: list[str]
    M: np.ndarray
    C: np.ndarray
    K: np.ndarray
    Kw: np.ndarray      # n x (3*n_tracks): generalised force per unit track position
    Cw: np.ndarray      # n x (3*n_tracks): per unit track velocity
    Gs: np.ndarray      # n_s x n   series-branch elongation from q
    Gsw: np.ndarray     # n_s x 3*n_tracks
    ks: np.ndarray
    cs: np.ndarray
    Bq: np.ndarray      # n x n_u
    fg: np.ndarray      # n, generalised gravity force per unit g (i.e. times 1 m/s^2)


class Assembly:
    """Collects bodies and elements and assembles :class:`LinearSystem2`."""

    def __init__(self, n_tracks: int = 4):
        self.bodies: dict[str, Body] = {}
        self.links: list[Link] = []
        self.actuators: list[Actuator] = []
        self.n_tracks = n_tracks

    # ------------------------------------------------------------------ building
    def add_body(self, body: Body) -> Body:
        if body.name in self.bodies:
            raise ValueError(f'duplicate body {body.name!r}')
        self.bodies[body.name] = body
        return body

    def add_link(self, link: Link) -> Link:
        if any(l.name == link.name for l in self.links):
            raise ValueError(f'duplicate element {link.name!r}')
        self.links.append(link)
        return link

    def add_actuator(self, act: Actuator) -> Actuator:
        self.actuators.append(act)
        return act

    # ------------------------------------------------------------------ kinematics
    @property
    def coordinate_names(self) -> list[str]:
        return [n for b in self.bodies.values() for n in b.coordinate_names]

    def _offsets(self) -> dict[str, int]:
        off, i = {}, 0
        for b in self.bodies.values():
            off[b.name] = i
            i += b.n
        return off

    @property
    def n(self) -> int:
        return sum(b.n for b in self.bodies.values())

    def point_map(self, point: Point) -> tuple[np.ndarray, np.ndarray]:
        """``(Tq, Tw)``: displacement of ``point`` = Tq q + Tw w_pos (3 x n, 3 x 3 n_tracks)."""
        Tq = np.zeros((3, self.n))
        Tw = np.zeros((3, 3 * self.n_tracks))
        if point.owner == 'ground':
            return Tq, Tw
        if point.owner.startswith('track:'):
            k = int(point.owner.split(':')[1])
            if not 1 <= k <= self.n_tracks:
                raise ValueError(f'track attachment {k} out of range 1..{self.n_tracks}')
            p = np.asarray(point.xyz, float)
            # lateral, vertical, roll of the track under wheelset k (roll about the track
            # centre line at rail level, x of the point ignored: rigid cross-section)
            r = np.array([0.0, p[1], p[2]])
            Tw[:, 3 * (k - 1):3 * k] = np.column_stack([[0, 1, 0], [0, 0, 1],
                                                        np.cross([1, 0, 0], r)])
            return Tq, Tw
        body = self.bodies.get(point.owner)
        if body is None:
            raise KeyError(f'point on unknown body {point.owner!r}')
        off = self._offsets()[body.name]
        Tq[:, off:off + body.n] = body.T(point.xyz)
        return Tq, Tw

    def elongation_map(self, terms, direction) -> tuple[np.ndarray, np.ndarray]:
        """Row vectors ``(g, gw)``: elongation = g q + gw w_pos."""
        e = np.asarray(direction, float)
        e = e / np.linalg.norm(e)
        g = np.zeros(self.n)
        gw = np.zeros(3 * self.n_tracks)
        for coef, a, b in terms:
            Ta, Taw = self.point_map(a)
            Tb, Tbw = self.point_map(b)
            g += coef * e @ (Ta - Tb)
            gw += coef * e @ (Taw - Tbw)
        return g, gw

    # ------------------------------------------------------------------ assembly
    def assemble(self) -> LinearSystem2:
        n, nw = self.n, 3 * self.n_tracks
        M = np.zeros((n, n))
        C = np.zeros((n, n))
        K = np.zeros((n, n))
        Kw = np.zeros((n, nw))
        Cw = np.zeros((n, nw))
        fg = np.zeros(n)
        off = self._offsets()
        for b in self.bodies.values():
            sl = slice(off[b.name], off[b.name] + b.n)
            M[sl, sl] = b.mass_matrix()
            km, cm = b.modal_stiffness_damping()
            nr = len(b.dofs)
            idx = np.arange(off[b.name] + nr, off[b.name] + b.n)
            K[idx, idx] += km
            C[idx, idx] += cm
            # gravity: -m g e_z at the cog; flexible modes get -g * integral(rho phi_z)
            fg[sl] += b.T(b.cog).T @ np.array([0.0, 0.0, -b.mass])
            if b.modes:
                fg[idx] = 0.0  # free-free modes are orthogonal to uniform translation
        Gs, Gsw, ks, cs, series_names = [], [], [], [], []
        for link in self.links:
            g, gw = self.elongation_map(link.terms, link.direction)
            K += link.k * np.outer(g, g)
            C += link.c * np.outer(g, g)
            Kw += link.k * np.outer(g, gw)
            Cw += link.c * np.outer(g, gw)
            if link.has_series:
                Gs.append(g)
                Gsw.append(gw)
                ks.append(link.ks)
                cs.append(link.cs)
                series_names.append(f'{link.name}.series_defl')
        Bq = np.zeros((n, len(self.actuators)))
        for j, act in enumerate(self.actuators):
            g, gw = self.elongation_map([(1.0, act.a, act.b)], act.direction)
            if np.any(gw):
                raise ValueError(f'actuator {act.name} attached to the track: not supported')
            Bq[:, j] = g
        ns = len(ks)
        return LinearSystem2(self.coordinate_names, series_names, M, C, K, Kw, Cw,
                             np.array(Gs).reshape(ns, n), np.array(Gsw).reshape(ns, nw),
                             np.array(ks), np.array(cs), Bq, fg)


def free_free_beam_shape(n_mode: int, length: float) -> Callable[[float], float]:
    """Mode ``n_mode`` (1 = first) of a free-free uniform Euler-Bernoulli beam, max |phi| = 1.

    ``phi(x)`` for ``x`` measured from the beam centre, ``-L/2 <= x <= L/2``; odd ``n_mode``
    are symmetric (1st bending), even antisymmetric.
    """
    beta_l = {1: 4.730040745, 2: 7.853204624, 3: 10.99560784, 4: 14.13716549,
              5: 17.27875966, 6: 20.42035225, 7: 23.56194490, 8: 26.70353756}
    if n_mode not in beta_l:
        raise ValueError(f'free-free beam modes 1..{len(beta_l)} supported, got {n_mode}')
    bl = beta_l[n_mode]
    sigma = (np.cosh(bl) - np.cos(bl)) / (np.sinh(bl) - np.sin(bl))

    def raw(x):
        s = bl * (np.asarray(x, float) / length + 0.5)
        return np.cosh(s) + np.cos(s) - sigma * (np.sinh(s) + np.sin(s))

    scale = float(np.max(np.abs(raw(np.linspace(-length / 2, length / 2, 2001)))))
    return lambda x: raw(x) / scale


def free_free_torsion_shape(n_mode: int, length: float) -> Callable[[float], float]:
    """Mode ``n_mode`` of a free-free uniform shaft: ``cos(n pi (x/L + 1/2))``, max 1."""
    if n_mode < 1:
        raise ValueError('torsion modes start at 1')
    return lambda x: np.cos(n_mode * np.pi * (np.asarray(x, float) / length + 0.5))


def mean_square(shape: Callable[[float], float], length: float) -> float:
    x = np.linspace(-length / 2, length / 2, 4001)
    return float(np.trapezoid(shape(x) ** 2, x) / length)


def to_first_order(sys2: LinearSystem2):
    """Matrices of ``x = [q, q', s]``: returns (A, Bu, Bw_pos, Bw_vel, Bg, Minv) blocks."""
    n, ns = sys2.M.shape[0], len(sys2.ks)
    Minv = np.linalg.inv(sys2.M)
    KsGs = sys2.Gs.T * sys2.ks          # n x ns
    Ktot = sys2.K + KsGs @ sys2.Gs
    A = np.zeros((2 * n + ns, 2 * n + ns))
    A[:n, n:2 * n] = np.eye(n)
    A[n:2 * n, :n] = -Minv @ Ktot
    A[n:2 * n, n:2 * n] = -Minv @ sys2.C
    A[n:2 * n, 2 * n:] = Minv @ KsGs
    rate = sys2.ks / sys2.cs if ns else np.zeros(0)
    A[2 * n:, :n] = rate[:, None] * sys2.Gs
    A[2 * n:, 2 * n:] = -np.diag(rate)
    Bu = np.zeros((2 * n + ns, sys2.Bq.shape[1]))
    Bu[n:2 * n] = Minv @ sys2.Bq
    nw = sys2.Kw.shape[1]
    Bpos = np.zeros((2 * n + ns, nw))
    Bpos[n:2 * n] = -Minv @ (sys2.Kw + KsGs @ sys2.Gsw)
    Bpos[2 * n:] = rate[:, None] * sys2.Gsw
    Bvel = np.zeros((2 * n + ns, nw))
    Bvel[n:2 * n] = -Minv @ sys2.Cw
    Bg = np.zeros(2 * n + ns)
    Bg[n:2 * n] = Minv @ sys2.fg
    return A, Bu, Bpos, Bvel, Bg, Minv
