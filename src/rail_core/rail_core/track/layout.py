"""Track layout: straights, clothoid transitions and circular curves (thesis Section 5.1.1).

A :class:`Layout` gives, as functions of the distance along the track, the curvature,
the cant and the quasi-static lateral acceleration in the track plane (cant deficiency)
that the vehicle model receives as ``qs_lateral_acc``.

Sign conventions
----------------
* Curvature ``kappa = 1/R`` is positive for a left-hand curve (centre of the curve on
  the +y side, x forward, z up) and negative for a right-hand curve.
* The cant ``h_t >= 0`` is the height by which the *outer* rail is raised.  The signed
  cant ``sign(kappa) h_t`` is what is interpolated along a transition, so reverse
  curves work.
* The cant angle is the roll of the track plane about +x (right-hand rule, positive =
  left rail higher, as the wheelset roll input): ``-sign(kappa) asin(h_t / (2 b0))``,
  so a left-hand curve (outer rail = right rail) has a negative cant angle.
* The quasi-static lateral acceleration in the track plane is positive towards +y:
  ``a_y = v^2 kappa - g sign(kappa) h_t / (2 b0)``.  Relative to the curve,
  ``a_y sign(kappa) = v^2/R - g h_t/(2 b0)``: positive is cant deficiency (the
  vehicle is pushed outwards), negative cant excess.  Small angles, as eq. 5.1.

Beyond either end of the layout the first/last section's values continue (a single
``Curve`` is the thesis's "infinite curve").
"""
from __future__ import annotations

import dataclasses
import math
from typing import Iterable, Mapping, Union

import numpy as np

__all__ = ['G_MPS2', 'Straight', 'Clothoid', 'Curve', 'Layout', 'speed_limit_mps',
           'lateral_acc_mps2', 'thesis_case', 'THESIS_CASES']

#: Acceleration of gravity used by the thesis (m/s^2).
G_MPS2 = 9.81


def _positive(name: str, value) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f'{name} must be positive and finite, got {value!r}')
    return v


def _nonneg(name: str, value) -> float:
    v = float(value)
    if not (math.isfinite(v) and v >= 0):
        raise ValueError(f'{name} must be non-negative and finite, got {value!r}')
    return v


def speed_limit_mps(radius_m, cant_m, a_y_max: float = 0.98, two_b0: float = 1.5,
                    g: float = G_MPS2):
    """Maximum curving speed from the allowed track-plane lateral acceleration (eq. 5.1).

    .. math:: v_{max} = \\sqrt{R \\left(a_{y,max} + g \\frac{h_t}{2 b_0}\\right)}

    Parameters
    ----------
    radius_m : float or array_like
        Curve radius R (m), positive.
    cant_m : float or array_like
        Cant h_t (m), height of the outer rail above the inner, >= 0.
    a_y_max : float
        Maximum allowed lateral acceleration in the track plane (m/s^2); 0.98 m/s^2 for
        category B vehicles in Sweden (thesis Section 5.1.1).
    two_b0 : float
        Distance between the nominal wheel-rail contact points, 2 b0 (m).
    g : float
        Acceleration of gravity (m/s^2).

    Examples
    --------
    >>> round(speed_limit_mps(300.0, 0.150) * 3.6, 1)  # thesis Case 2: 87 km/h
    87.3
    """
    R = np.asarray(radius_m, dtype=float)
    h = np.asarray(cant_m, dtype=float)
    if np.any(~np.isfinite(R)) or np.any(R <= 0):
        raise ValueError(f'radius_m must be positive and finite, got {radius_m!r}')
    if np.any(~np.isfinite(h)) or np.any(h < 0):
        raise ValueError(f'cant_m must be non-negative and finite, got {cant_m!r}')
    _nonneg('a_y_max', a_y_max)
    _positive('two_b0', two_b0)
    _positive('g', g)
    v = np.sqrt(R * (a_y_max + g * h / two_b0))
    return float(v) if v.ndim == 0 else v


def lateral_acc_mps2(speed_mps, radius_m, cant_m, two_b0: float = 1.5, g: float = G_MPS2):
    """Quasi-static lateral acceleration in the track plane, relative to the curve.

    ``a_y = v^2/R - g h_t/(2 b0)``: positive = cant deficiency (outwards), negative =
    cant excess.  Eq. 5.1 is ``a_y(v_max) = a_y,max``.
    """
    v = np.asarray(speed_mps, dtype=float)
    if np.any(~np.isfinite(v)) or np.any(v < 0):
        raise ValueError(f'speed_mps must be non-negative and finite, got {speed_mps!r}')
    R = _positive('radius_m', radius_m)
    h = _nonneg('cant_m', cant_m)
    a = v ** 2 / R - g * h / _positive('two_b0', two_b0)
    return float(a) if np.ndim(a) == 0 else a


# ============================================================================= sections
@dataclasses.dataclass(frozen=True)
class Straight:
    """Straight track (zero curvature and cant)."""

    length_m: float

    def __post_init__(self):
        object.__setattr__(self, 'length_m', _positive('Straight.length_m', self.length_m))


@dataclasses.dataclass(frozen=True)
class Clothoid:
    """Transition: curvature and cant vary linearly between the neighbouring sections."""

    length_m: float

    def __post_init__(self):
        object.__setattr__(self, 'length_m', _positive('Clothoid.length_m', self.length_m))


@dataclasses.dataclass(frozen=True)
class Curve:
    """Circular curve of radius ``radius_m`` and cant ``cant_m`` (outer rail raised).

    ``direction`` is ``'left'`` (centre on +y, positive curvature) or ``'right'``.
    """

    length_m: float
    radius_m: float
    cant_m: float = 0.0
    direction: str = 'left'

    def __post_init__(self):
        object.__setattr__(self, 'length_m', _positive('Curve.length_m', self.length_m))
        object.__setattr__(self, 'radius_m', _positive('Curve.radius_m', self.radius_m))
        cant = _nonneg('Curve.cant_m', self.cant_m)
        if cant >= 1.5:
            raise ValueError(f'Curve.cant_m must be in metres and below 2 b0, got {cant!r}')
        object.__setattr__(self, 'cant_m', cant)
        if self.direction not in ('left', 'right'):
            raise ValueError(f"Curve.direction must be 'left' or 'right', got {self.direction!r}")

    @property
    def curvature_1pm(self) -> float:
        return (1.0 if self.direction == 'left' else -1.0) / self.radius_m

    @property
    def signed_cant_m(self) -> float:
        return (1.0 if self.direction == 'left' else -1.0) * self.cant_m


Section = Union[Straight, Clothoid, Curve]
_KINDS = {'straight': Straight, 'clothoid': Clothoid, 'transition': Clothoid, 'curve': Curve}


def _section(spec) -> Section:
    if isinstance(spec, (Straight, Clothoid, Curve)):
        return spec
    if isinstance(spec, Mapping):
        spec = dict(spec)
        kind = str(spec.pop('type', '')).lower()
        if kind not in _KINDS:
            raise ValueError(f"section type must be one of {', '.join(_KINDS)}, got {kind!r}")
        try:
            return _KINDS[kind](**spec)
        except TypeError as exc:
            raise ValueError(f'bad {kind} section {spec!r}: {exc}') from None
    raise ValueError(f'a section must be Straight, Clothoid, Curve or a dict with "type", '
                     f'got {spec!r}')


@dataclasses.dataclass(frozen=True, eq=False)
class Layout:
    """A sequence of sections starting at ``start_m`` along the track.

    Build with :meth:`from_sections`, e.g.::

        Layout.from_sections([
            {'type': 'straight', 'length_m': 200},
            {'type': 'clothoid', 'length_m': 100},
            {'type': 'curve', 'length_m': 400, 'radius_m': 300, 'cant_m': 0.15},
            {'type': 'clothoid', 'length_m': 100},
            {'type': 'straight', 'length_m': 200}])
    """

    sections: tuple
    start_m: float = 0.0

    def __post_init__(self):
        secs = tuple(_section(s) for s in self.sections)
        if not secs:
            raise ValueError('a layout needs at least one section')
        for a, b in zip(secs[:-1], secs[1:]):
            if isinstance(a, Clothoid) and isinstance(b, Clothoid):
                raise ValueError('two consecutive clothoids: the curvature between them is '
                                 'undefined; merge them or put a section in between')
        start = float(self.start_m)
        if not math.isfinite(start):
            raise ValueError(f'start_m must be finite, got {self.start_m!r}')
        object.__setattr__(self, 'sections', secs)
        object.__setattr__(self, 'start_m', start)
        # Per section: start, length, and (kappa, signed cant) at its start and end.
        ends = [(0.0, 0.0) if isinstance(s, Straight) else
                (s.curvature_1pm, s.signed_cant_m) if isinstance(s, Curve) else None
                for s in secs]
        k0, k1, h0, h1 = [], [], [], []
        for i, s in enumerate(secs):
            if ends[i] is not None:
                (ka, ha) = (kb, hb) = ends[i]
            else:
                ka, ha = ends[i - 1] if i > 0 else (0.0, 0.0)
                kb, hb = ends[i + 1] if i + 1 < len(secs) else (0.0, 0.0)
            k0.append(ka), k1.append(kb), h0.append(ha), h1.append(hb)
        lengths = np.array([s.length_m for s in secs])
        object.__setattr__(self, '_starts', start + np.concatenate([[0.0], np.cumsum(lengths)[:-1]]))
        object.__setattr__(self, '_lengths', lengths)
        object.__setattr__(self, '_k', (np.array(k0), np.array(k1)))
        object.__setattr__(self, '_h', (np.array(h0), np.array(h1)))

    @classmethod
    def from_sections(cls, sections: Iterable, start_m: float = 0.0) -> 'Layout':
        """Layout from ``Straight``/``Clothoid``/``Curve`` objects or dicts with ``type``."""
        return cls(tuple(sections), start_m)

    @classmethod
    def straight(cls, length_m: float = 1e9) -> 'Layout':
        """Straight track everywhere."""
        return cls((Straight(length_m),))

    @property
    def length_m(self) -> float:
        return float(self._lengths.sum())

    def _eval(self, s, pair) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        if np.any(~np.isfinite(s)):
            raise ValueError('distance must be finite')
        i = np.clip(np.searchsorted(self._starts, s, side='right') - 1, 0, len(self.sections) - 1)
        frac = np.clip((s - self._starts[i]) / self._lengths[i], 0.0, 1.0)
        a, b = pair
        return a[i] + (b[i] - a[i]) * frac

    def curvature_1pm(self, s_m):
        """Signed curvature 1/R (1/m) at distance ``s_m`` (positive = left-hand curve)."""
        return self._eval(s_m, self._k)

    def signed_cant_m(self, s_m):
        """Cant with the sign of the curvature (m)."""
        return self._eval(s_m, self._h)

    def cant_m(self, s_m):
        """Cant h_t (m), >= 0: height of the outer rail above the inner."""
        return np.abs(self.signed_cant_m(s_m))

    def cant_angle_rad(self, s_m, two_b0: float = 1.5):
        """Roll of the track plane about +x (rad), positive = left rail higher."""
        return -np.arcsin(np.clip(self.signed_cant_m(s_m) / _positive('two_b0', two_b0), -1, 1))

    def lateral_acc_mps2(self, s_m, speed_mps: float, two_b0: float = 1.5,
                         g: float = G_MPS2):
        """Quasi-static lateral acceleration in the track plane, +y positive (m/s^2).

        ``a_y = v^2 kappa - g sign(kappa) h_t / (2 b0)`` (module sign conventions);
        in a steady curve ``a_y sign(kappa) = v^2/R - g h_t/(2 b0)``.
        """
        v = float(speed_mps)
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f'speed_mps must be non-negative and finite, got {speed_mps!r}')
        return v ** 2 * self.curvature_1pm(s_m) - g * self.signed_cant_m(s_m) / _positive(
            'two_b0', two_b0)

    def speed_limit_mps(self, a_y_max: float = 0.98, two_b0: float = 1.5) -> float:
        """Lowest eq. 5.1 speed limit over the layout's curves (inf if there are none)."""
        lims = [speed_limit_mps(s.radius_m, s.cant_m, a_y_max, two_b0)
                for s in self.sections if isinstance(s, Curve)]
        return min(lims) if lims else math.inf

    def to_dict(self) -> dict:
        out = []
        for s in self.sections:
            d = dataclasses.asdict(s)
            d['type'] = type(s).__name__.lower()
            out.append(d)
        return {'start_m': self.start_m, 'sections': out}


# ============================================================= thesis Section 5.3.1 cases
#: Running cases of thesis Section 5.3.1 (payload and friction are for the vehicle model).
THESIS_CASES = {
    1: {'description': 'straight track', 'speed_kmh': 200.0, 'irregularity_factor': 1.5,
        'payload': 'none', 'friction': 0.5, 'radius_m': None, 'cant_m': 0.0},
    2: {'description': 'tight curve', 'speed_kmh': 87.0, 'irregularity_factor': 2.0,
        'payload': 'none', 'friction': 0.1, 'radius_m': 300.0, 'cant_m': 0.150},
    3: {'description': 'tight curve, full payload', 'speed_kmh': 87.0,
        'irregularity_factor': 2.0, 'payload': 'full', 'friction': 0.1, 'radius_m': 300.0,
        'cant_m': 0.150},
    4: {'description': 'measured track', 'speed_kmh': 200.0, 'irregularity_factor': 1.0,
        'payload': 'none', 'friction': 0.3, 'radius_m': None, 'cant_m': 0.0},
    5: {'description': 'measured track, full payload', 'speed_kmh': 200.0,
        'irregularity_factor': 1.0, 'payload': 'full', 'friction': 0.3, 'radius_m': None,
        'cant_m': 0.0},
}


def thesis_case(case: int) -> dict:
    """Speed, irregularity factor and layout of a thesis Section 5.3.1 case.

    Returns a dict with the table entries plus ``speed_mps`` and ``layout`` (a steady
    left-hand curve for cases 2 and 3, straight otherwise).  The thesis's "measured
    track" (cases 4, 5) is not public: use a generated record in its place.
    """
    if case not in THESIS_CASES:
        raise ValueError(f'case must be one of {sorted(THESIS_CASES)}, got {case!r}')
    c = dict(THESIS_CASES[case])
    c['speed_mps'] = c['speed_kmh'] / 3.6
    c['layout'] = (Layout((Curve(1e9, c['radius_m'], c['cant_m']),)) if c['radius_m']
                   else Layout.straight())
    return c
