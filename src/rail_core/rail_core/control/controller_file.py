"""Versioned controller file: a discrete LTI controller with its channels, limits and origin.

The controller is

    u[k]     = Cc x_c[k] + Dc y_m[k]
    x_c[k+1] = Ac x_c[k] + Bc y_m[k] + Ec (u_a[k] - u[k])

at ``rate_hz``, with ``y_m`` the measured channels named in ``input_names`` (by default the
eight measurements of thesis eq. 4.2) and ``u`` the actuator forces named in
``output_names`` (eq. 4.1).  Observer + state feedback + feed-forward designs are all
written in this form (the observer state is ``x_c``).  Optional extra inputs (e.g. a track
preview channel) are appended to ``input_names``.

``u_a`` is the command as applied, after the runtime's rate and force limits, and ``Ec``
(``nx x nu``, zero by default) the anti-windup: where a limit cuts the command, the
controller's state learns the force the actuators were actually given.  For an observer-
based design ``Ec`` is the observer's input matrix (its model then predicts with the force
that acted, not with the one it asked for: the observer approach to windup, Astrom &
Wittenmark, Computer-Controlled Systems, 3rd ed., ch. 9), and for a design that holds the
command as a state it also resets that state to the applied command.  Where no limit acts,
``u_a = u`` and ``Ec`` changes nothing: the linear loop is the same with or without it.

File format (``.json``, human-readable): ``{"format": "rail-controller", "version": 1,
"rate_hz", "input_names", "input_units", "output_names", "output_units", "Ac", "Bc", "Cc",
"Dc", "limits": {"force_limit_n", "rate_limit_n_per_s"}, "provenance": {...}}``, and
optionally ``"Ec"`` and ``"schedule": [{"speed_kmh", "Ac", "Bc", "Cc", "Dc"[, "Ec"]}, ...]``
(a missing ``Ec`` is zero).  Version 2 adds two ways of giving a design: an
``"observer_form"`` in place of ``Ac .. Ec`` (an observer-based design as its design model
and gains, :mod:`~rail_core.control.observer_form`: a tenth of the size for a large
model), and at the top level ``"design_at_kmh": V`` in place of the matrices, naming the
schedule's design at V as the one used while no speed is known (a schedule's file then
holds each design once).  A file that uses neither is written as version 1.

Speed schedule: a train's speed is known on board, and a wavelength of the track is a
frequency only at a given speed, so a controller may hold designs at speed points (two or
more, speeds increasing, every design of the same shape and structure: states that mean
the same signals, as the filter states of a skyhook do).  At a speed between two points
the matrices are interpolated linearly (:meth:`Controller.matrices_at`; clamped to the
first and last point outside); the state is kept, so a slowly moving speed changes the
forces smoothly.  The top-level matrices are the design used while no speed is known.
Validation checks every design's and a grid of interpolated designs' stability.
:func:`load_controller` validates everything (shapes, finite values, rate, channel names,
the declared units against the channels' units, limits, and -- when a design model is
given -- closed-loop stability; for a node running at a given rate, that the file was
made for it) and raises :class:`ControllerFileError` with a message that says what is
wrong.
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rail_core.control.observer_form import ObserverForm, ObserverFormError
from rail_core.signals import ACTUATOR_CHANNELS, MEASUREMENT_CHANNELS, MEASUREMENT_UNITS, UNITS
from rail_core.sim.simulation import closed_loop, discretize
from rail_core.statespace import NamedStateSpace

__all__ = ['Controller', 'ControllerFileError', 'load_controller', 'save_controller',
           'check_closed_loop_stability', 'FORMAT', 'VERSION', 'zero_controller',
           'static_gain_controller', 'check_rate', 'SchedulePoint', 'scheduled_controller']

FORMAT = 'rail-controller'
#: the version written where a file uses what version 1 lacks (an observer form, the
#: top-level design given as a schedule point's); every file this software writes
#: otherwise is version 1
VERSION = 2
#: the versions read
READS_VERSIONS = (1, 2)
#: A controller reads the measured channels y1..y8 and commands the four actuator forces
#: unless its file says otherwise.
DEFAULT_INPUTS = MEASUREMENT_CHANNELS
DEFAULT_INPUT_UNITS = MEASUREMENT_UNITS
DEFAULT_OUTPUTS = ACTUATOR_CHANNELS


class ControllerFileError(ValueError):
    """A controller file is missing, corrupt, or fails validation."""


#: interpolated designs checked for stability between two schedule points
SCHEDULE_CHECK_POINTS = 8


@dataclass
class SchedulePoint:
    """The controller's matrices designed for one running speed (km/h)."""
    speed_kmh: float
    Ac: np.ndarray
    Bc: np.ndarray
    Cc: np.ndarray
    Dc: np.ndarray
    Ec: np.ndarray | None = None
    observer_form: ObserverForm | None = None

    def to_json(self, dt: float) -> dict:
        return dict(speed_kmh=self.speed_kmh, **_design_json(self, dt))


@dataclass
class Controller:
    """A discrete LTI controller with its rate, channels, limits and provenance.

    ``u[k] = Cc x_c[k] + Dc y_m[k]``, ``x_c[k+1] = Ac x_c[k] + Bc y_m[k] + Ec (u_a[k] -
    u[k])`` at ``rate_hz``, ``u_a`` the command after the limits (see the module
    docstring).  Construction validates everything (as :func:`load_controller` does for a
    file), converts the matrices to float arrays and the channel lists to tuples.

    Parameters
    ----------
    Ac, Bc, Cc, Dc : array_like
        ``nx x nx``, ``nx x ny``, ``nu x nx``, ``nu x ny``; finite.  ``nx = 0`` is a
        static gain (empty ``Ac``, ``Bc``, ``Cc``).
    rate_hz : float
        Sample rate, 1 Hz .. 100 kHz.
    input_names, input_units : sequence of str
        The ``ny`` measured channels ``y_m`` and their SI units (default: the eight
        measurements of thesis eq. 4.2).
    output_names, output_units : sequence of str
        The ``nu`` actuator force channels ``u`` (default: the four of eq. 4.1, in N).
    force_limit_n, rate_limit_n_per_s : float
        Limits the runtime applies to the command (positive).
    provenance : dict
        How the controller was made (method, options, design model); JSON-able.
        ``allow_unstable_controller: True`` admits an ``Ac`` with spectral radius >= 1.
    schedule : sequence of SchedulePoint, optional
        Designs at two or more running speeds (module docstring); None: one design for
        every speed.
    Ec : array_like, optional
        ``nx x nu`` anti-windup (module docstring); None: zero.
    observer_form : ObserverForm, optional
        The design model and gains the matrices follow from
        (:mod:`~rail_core.control.observer_form`): the file holds it in place of the
        matrices while they are still its own.

    Raises
    ------
    ControllerFileError
        A shape, value, rate, channel name or limit is wrong, or ``Ac`` is unstable
        without ``allow_unstable_controller``.

    See Also
    --------
    load_controller, save_controller : the controller file.
    zero_controller, static_gain_controller : controllers without dynamics.

    Examples
    --------
    >>> c = static_gain_controller(np.zeros((4, 8)))
    >>> c.n_states, c.dt, c.output_names[0]
    (0, 0.001, 'act_front_right')
    """
    Ac: np.ndarray
    Bc: np.ndarray
    Cc: np.ndarray
    Dc: np.ndarray
    rate_hz: float
    input_names: tuple[str, ...] = DEFAULT_INPUTS
    input_units: tuple[str, ...] = DEFAULT_INPUT_UNITS
    output_names: tuple[str, ...] = DEFAULT_OUTPUTS
    output_units: tuple[str, ...] = ('N',) * 4
    force_limit_n: float = 37e3
    rate_limit_n_per_s: float = 2e6
    provenance: dict = field(default_factory=dict)
    schedule: tuple | None = None
    Ec: np.ndarray | None = None
    observer_form: ObserverForm | None = None

    def __post_init__(self):
        _validate(self, 'controller')
        if self.schedule is not None:
            self.schedule = _validate_schedule(self, self.schedule, 'controller')

    @property
    def scheduled(self) -> bool:
        """Whether the controller holds a speed schedule."""
        return self.schedule is not None

    @property
    def schedule_speeds_kmh(self) -> tuple[float, ...]:
        """The speeds of the schedule's designs (empty without a schedule)."""
        return tuple(p.speed_kmh for p in self.schedule) if self.schedule else ()

    def matrices_at(self, speed_kmh: float) -> tuple[np.ndarray, ...]:
        """``(Ac, Bc, Cc, Dc)`` for running at ``speed_kmh``: interpolated linearly
        between the two schedule points around it, the first or last point's outside
        them, the top-level matrices without a schedule."""
        return self._at(speed_kmh, ('Ac', 'Bc', 'Cc', 'Dc'))

    def anti_windup_at(self, speed_kmh: float) -> np.ndarray:
        """``Ec`` for running at ``speed_kmh``, interpolated as :meth:`matrices_at`."""
        return self._at(speed_kmh, ('Ec',))[0]

    def schedule_bracket(self, speed_kmh: float) -> tuple[int, float | None]:
        """``(i, w)``: the design at ``speed_kmh`` is ``(1 - w)`` times schedule point
        ``i`` plus ``w`` times point ``i + 1``; ``w`` is None at or outside the first or
        last point, whose design (point ``i``) holds there.  (Needs a schedule.)"""
        v = float(speed_kmh)
        if not math.isfinite(v):
            raise ValueError(f'speed_kmh must be finite, got {speed_kmh!r}')
        speeds = self.schedule_speeds_kmh
        if v <= speeds[0]:
            return 0, None
        if v >= speeds[-1]:
            return len(speeds) - 1, None
        i = int(np.searchsorted(speeds, v)) - 1
        return i, (v - speeds[i]) / (speeds[i + 1] - speeds[i])

    def _at(self, speed_kmh: float, names: tuple) -> tuple[np.ndarray, ...]:
        if not self.schedule:
            return tuple(getattr(self, m) for m in names)
        i, w = self.schedule_bracket(speed_kmh)
        a = self.schedule[i]
        if w is None:
            return tuple(getattr(a, m) for m in names)
        b = self.schedule[i + 1]
        return tuple((1.0 - w) * getattr(a, m) + w * getattr(b, m) for m in names)

    @property
    def has_anti_windup(self) -> bool:
        """Whether any design's ``Ec`` is nonzero."""
        return bool(np.any(self.Ec) or any(np.any(p.Ec) for p in self.schedule or ()))

    def at_speed(self, speed_kmh: float) -> 'Controller':
        """The unscheduled controller for running at ``speed_kmh`` (:meth:`matrices_at`);
        ``self`` without a schedule."""
        if not self.schedule:
            return self
        Ac, Bc, Cc, Dc = self.matrices_at(speed_kmh)
        return Controller(Ac, Bc, Cc, Dc, self.rate_hz, self.input_names, self.input_units,
                          self.output_names, self.output_units, self.force_limit_n,
                          self.rate_limit_n_per_s,
                          dict(self.provenance, scheduled_at_kmh=float(speed_kmh)),
                          Ec=self.anti_windup_at(speed_kmh))

    @property
    def scenario(self) -> str:
        """The suspension scenario the controller was made for: its provenance's
        ``tuned_for_scenario`` (a tuned skyhook), else its design options' ``scenario`` (a
        model-based design), else ``'parallel'``."""
        prov = self.provenance
        opts = prov.get('options') if isinstance(prov.get('options'), dict) else {}
        return str(prov.get('tuned_for_scenario') or opts.get('scenario') or 'parallel')

    @property
    def n_states(self) -> int:
        """Number of controller states ``nx``."""
        return self.Ac.shape[0]

    @property
    def dt(self) -> float:
        """Sample time (s)."""
        return 1.0 / self.rate_hz

    def to_json(self) -> dict:
        """The file's JSON object (see the module docstring)."""
        top = _top_level_json(self)
        sched = None if self.schedule is None else [p.to_json(self.dt) for p in self.schedule]
        v2 = 'design_at_kmh' in top or 'observer_form' in top or \
            any('observer_form' in p for p in sched or ())
        return dict(format=FORMAT, version=VERSION if v2 else 1, rate_hz=self.rate_hz,
                    input_names=list(self.input_names), input_units=list(self.input_units),
                    output_names=list(self.output_names), output_units=list(self.output_units),
                    **top,
                    limits=dict(force_limit_n=self.force_limit_n,
                                rate_limit_n_per_s=self.rate_limit_n_per_s),
                    provenance=self.provenance, **({} if sched is None else dict(schedule=sched)))

    def as_statespace(self) -> NamedStateSpace:
        """The controller as a discrete :class:`NamedStateSpace` (provenance in ``meta``,
        and ``Ec`` as ``meta['anti_windup']``, which the limited loop applies:
        :func:`rail_core.sim.limited.simulate_limited`)."""
        return NamedStateSpace.build(self.Ac, self.Bc, None, self.Cc, self.Dc, None,
                                     input_names=self.input_names, output_names=self.output_names,
                                     input_units=self.input_units, output_units=self.output_units,
                                     dt=self.dt, meta=dict(provenance=self.provenance,
                                                           anti_windup=self.Ec))


def _top_level_json(c: 'Controller') -> dict:
    """The top-level design's fields: ``design_at_kmh`` where it is one of the schedule's
    designs (as it is in a schedule made by :func:`scheduled_controller`), so that the
    file holds it once, else its own (:func:`_design_json`)."""
    for p in c.schedule or ():
        if all(np.array_equal(getattr(p, m), getattr(c, m))
               for m in ('Ac', 'Bc', 'Cc', 'Dc', 'Ec')):
            return dict(design_at_kmh=p.speed_kmh)
    return _design_json(c, c.dt)


def _design_json(d, dt: float) -> dict:
    """A design's fields of the file (``d``: a Controller or SchedulePoint): its observer
    form where the matrices are still the form's, else the matrices."""
    form = d.observer_form
    if form is not None and form.gives(dt, d.Ac, d.Bc, d.Cc, d.Dc, d.Ec):
        return dict(observer_form=form.to_json())
    return dict(Ac=d.Ac.tolist(), Bc=d.Bc.tolist(), Cc=d.Cc.tolist(), Dc=d.Dc.tolist(),
                **_ec_json(d.Ec))


def _from_form(d: dict, rate_hz, where: str) -> dict:
    """``d`` with a design's ``observer_form`` replaced by its matrices and the form kept
    under ``observer_form`` as an :class:`ObserverForm` (``d`` itself without one, or where
    that is done already)."""
    if 'observer_form' not in d or isinstance(d['observer_form'], ObserverForm):
        return d
    clash = [k for k in ('Ac', 'Bc', 'Cc', 'Dc', 'Ec') if k in d]
    if clash:
        raise ControllerFileError(f'{where}: a design gives either its observer_form or its '
                                  f'matrices, this one gives both (observer_form and {clash})')
    if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz)
            and 1.0 <= rate_hz <= 100e3):
        raise ControllerFileError(f'{where}: rate_hz must be in 1 Hz .. 100 kHz, got '
                                  f'{rate_hz!r}')
    try:
        form = ObserverForm.from_json(d['observer_form'])
    except ObserverFormError as exc:
        raise ControllerFileError(f'{where}: {exc}') from None
    Ac, Bc, Cc, Dc, Ec = form.matrices(1.0 / rate_hz)
    return dict(d, Ac=Ac, Bc=Bc, Cc=Cc, Dc=Dc, Ec=Ec, observer_form=form)


def _ec_json(Ec) -> dict:
    """``{'Ec': ...}`` for a nonzero anti-windup, else nothing (a file without it reads as
    zero, and a design without it writes the file it always wrote)."""
    return dict(Ec=Ec.tolist()) if Ec is not None and np.any(Ec) else {}


def _matrix(name, value, where) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ControllerFileError(f'{where}: {name} is not a numeric matrix ({exc})') from None
    if arr.ndim == 1 and arr.size == 0:
        arr = arr.reshape(0, 0)
    if arr.ndim != 2:
        raise ControllerFileError(f'{where}: {name} must be a 2-D matrix, got {arr.ndim}-D')
    if not np.all(np.isfinite(arr)):
        raise ControllerFileError(f'{where}: {name} contains non-finite values (NaN or inf)')
    return arr


def _validate(c: Controller, where: str) -> None:
    for nm in ('Ac', 'Bc', 'Cc', 'Dc'):
        setattr(c, nm, _matrix(nm, getattr(c, nm), where))
    nx = c.Ac.shape[0]
    ny, nu = len(c.input_names), len(c.output_names)
    if c.Ac.shape != (nx, nx):
        raise ControllerFileError(f'{where}: Ac must be square, got {c.Ac.shape}')
    # allow empty state (static gain): Bc (0, ny), Cc (nu, 0)
    if c.Bc.size == 0:
        c.Bc = c.Bc.reshape(nx, ny)
    if c.Cc.size == 0:
        c.Cc = c.Cc.reshape(nu, nx)
    for nm, shape in (('Bc', (nx, ny)), ('Cc', (nu, nx)), ('Dc', (nu, ny))):
        if getattr(c, nm).shape != shape:
            raise ControllerFileError(f'{where}: {nm} has shape {getattr(c, nm).shape}, expected '
                                      f'{shape} for {nx} states, {ny} inputs, {nu} outputs')
    if not (isinstance(c.rate_hz, (int, float)) and math.isfinite(c.rate_hz)
            and 1.0 <= c.rate_hz <= 100e3):
        raise ControllerFileError(f'{where}: rate_hz must be in 1 Hz .. 100 kHz, got {c.rate_hz!r}')
    if len(c.input_units) != ny or len(c.output_units) != nu:
        raise ControllerFileError(f'{where}: one unit per channel needed')
    if len(set(c.input_names)) != ny or len(set(c.output_names)) != nu:
        raise ControllerFileError(f'{where}: channel names must be unique')
    _check_units(c, where)
    for nm in ('force_limit_n', 'rate_limit_n_per_s'):
        v = getattr(c, nm)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ControllerFileError(f'{where}: limits.{nm} must be a positive number, got {v!r}')
    if nx and np.max(np.abs(np.linalg.eigvals(c.Ac))) >= 1.0 + 1e-9 and \
            not c.provenance.get('allow_unstable_controller', False):
        rho = float(np.max(np.abs(np.linalg.eigvals(c.Ac))))
        raise ControllerFileError(f'{where}: controller is unstable on its own (spectral radius '
                                  f'{rho:.6f} >= 1); set provenance.allow_unstable_controller '
                                  f'if that is intended')
    c.input_names, c.output_names = tuple(c.input_names), tuple(c.output_names)
    c.input_units, c.output_units = tuple(c.input_units), tuple(c.output_units)
    c.rate_hz = float(c.rate_hz)
    c.Ec = _anti_windup(c.Ec, (nx, nu), where)


def _anti_windup(Ec, shape: tuple, where: str) -> np.ndarray:
    """``Ec`` checked against ``shape`` (``nx x nu``); None is zero."""
    if Ec is None:
        return np.zeros(shape)
    arr = _matrix('Ec', Ec, where)
    if arr.size == 0 and shape[0] == 0:
        arr = arr.reshape(shape)
    if arr.shape != shape:
        raise ControllerFileError(f'{where}: Ec has shape {arr.shape}, expected {shape} for '
                                  f'{shape[0]} states, {shape[1]} outputs')
    return arr


def _validate_schedule(c: Controller, schedule, where: str) -> tuple:
    """The schedule as a tuple of :class:`SchedulePoint`, checked against ``c``."""
    pts = []
    for i, p in enumerate(schedule):
        if isinstance(p, dict):
            p = _from_form(p, c.rate_hz, f'{where}: schedule point {i}')
            missing = [k for k in ('speed_kmh', 'Ac', 'Bc', 'Cc', 'Dc') if k not in p]
            if missing:
                raise ControllerFileError(f'{where}: schedule point {i} lacks {missing}')
            p = SchedulePoint(p['speed_kmh'], p['Ac'], p['Bc'], p['Cc'], p['Dc'], p.get('Ec'),
                              p.get('observer_form'))
        if not isinstance(p, SchedulePoint):
            raise ControllerFileError(f'{where}: schedule point {i} is not a design')
        v = p.speed_kmh
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or v <= 0:
            raise ControllerFileError(f'{where}: schedule point {i}: speed_kmh must be a '
                                      f'positive number, got {v!r}')
        here = f'{where}: schedule point {i} ({v:g} km/h)'
        mats = []
        for m, ref in zip(('Ac', 'Bc', 'Cc', 'Dc'), (c.Ac, c.Bc, c.Cc, c.Dc)):
            arr = _matrix(m, getattr(p, m), here)
            if arr.size == 0 and ref.size == 0:
                arr = arr.reshape(ref.shape)        # a static gain's empty matrices
            mats.append(arr)
            if arr.shape != ref.shape:
                raise ControllerFileError(f'{here}: {m} has shape {arr.shape}, the '
                                          f'controller\'s is {ref.shape}: every design of '
                                          f'a schedule has the same shape')
        pts.append(SchedulePoint(float(v), *mats, _anti_windup(p.Ec, c.Ec.shape, here),
                                 p.observer_form))
    if len(pts) < 2:
        raise ControllerFileError(f'{where}: a schedule needs two or more speed points, '
                                  f'got {len(pts)}')
    speeds = [p.speed_kmh for p in pts]
    if any(b <= a for a, b in zip(speeds, speeds[1:])):
        raise ControllerFileError(f'{where}: schedule speeds must increase, got {speeds}')
    if c.n_states and not c.provenance.get('allow_unstable_controller', False):
        for a, b in zip(pts, pts[1:]):
            for w in np.linspace(0.0, 1.0, SCHEDULE_CHECK_POINTS + 1):
                A = (1.0 - w) * a.Ac + w * b.Ac
                rho = float(np.max(np.abs(np.linalg.eigvals(A))))
                if rho >= 1.0 + 1e-9:
                    at = (1.0 - w) * a.speed_kmh + w * b.speed_kmh
                    raise ControllerFileError(
                        f'{where}: the scheduled controller is unstable on its own at '
                        f'{at:g} km/h (spectral radius {rho:.6f} >= 1): its designs do not '
                        f'interpolate')
    return tuple(pts)


def scheduled_controller(designs, default_kmh: float | None = None, **provenance
                         ) -> Controller:
    """A speed-scheduled controller from designs at speed points.

    ``designs``: ``{speed_kmh: Controller}`` (or pairs), two or more, all of one rate,
    channels, limits and shape.  The top-level matrices (used while no speed is known) are
    the design nearest to ``default_kmh`` (default: the highest speed).  ``provenance``
    adds to that design's provenance, with the speeds and each design's own.  Where a
    design is unstable on its own by intent (its ``allow_unstable_controller``, e.g. an
    LQG whose loop, not whose controller, is stable) the schedule allows it too: its
    interpolated designs are then not checked for stability on their own.
    """
    items = sorted(dict(designs).items())
    if len(items) < 2:
        raise ControllerFileError(f'a schedule needs two or more designs, got {len(items)}')
    first = items[0][1]
    for v, d in items:
        for attr in ('rate_hz', 'input_names', 'output_names', 'force_limit_n',
                     'rate_limit_n_per_s'):
            if getattr(d, attr) != getattr(first, attr):
                raise ControllerFileError(f'the design at {v:g} km/h differs from the one at '
                                          f'{items[0][0]:g} km/h in {attr}')
    speeds = [float(v) for v, _ in items]
    if default_kmh is None:
        default_kmh = speeds[-1]
    top = min(items, key=lambda it: abs(it[0] - default_kmh))[1]
    # the top-level provenance is the top-level design's, as its matrices are
    prov = dict(top.provenance, scheduled=True, schedule_speeds_kmh=speeds,
                schedule_default_kmh=float(default_kmh),
                schedule_designs=[d.provenance for _, d in items], **provenance)
    if any(d.provenance.get('allow_unstable_controller', False) for _, d in items):
        prov['allow_unstable_controller'] = True
    return Controller(top.Ac, top.Bc, top.Cc, top.Dc, first.rate_hz, first.input_names,
                      first.input_units, first.output_names, first.output_units,
                      first.force_limit_n, first.rate_limit_n_per_s, prov,
                      schedule=tuple(SchedulePoint(float(v), d.Ac, d.Bc, d.Cc, d.Dc, d.Ec,
                                                   d.observer_form)
                                     for v, d in items), Ec=top.Ec,
                      observer_form=top.observer_form)


def _check_units(c: Controller, where: str) -> None:
    """Every declared unit of a known channel (:data:`rail_core.signals.UNITS`) is that
    channel's unit; an undeclared one (``''``) is taken as the channel's."""
    for side in ('input', 'output'):
        names, units = getattr(c, f'{side}_names'), list(getattr(c, f'{side}_units'))
        for i, (name, unit) in enumerate(zip(names, units)):
            want = UNITS.get(name)
            if want is None:
                continue
            if unit == '':
                units[i] = want
            elif unit != want:
                raise ControllerFileError(
                    f'{where}: {side} {name} is declared in {unit!r}, but the channel is in '
                    f'{want!r}: the controller was made for other units')
        setattr(c, f'{side}_units', tuple(units))


def check_rate(c: Controller, rate_hz: float, where: str = 'controller') -> None:
    """ControllerFileError unless ``c`` was made for ``rate_hz`` (a discrete controller
    run at another rate than its own is another controller: its poles and gains move)."""
    if not math.isclose(c.rate_hz, rate_hz, rel_tol=1e-9):
        raise ControllerFileError(
            f'{where}: the controller was made for {c.rate_hz:g} Hz, but it would run at '
            f'{rate_hz:g} Hz: design it (or resample it) for {rate_hz:g} Hz')


def save_controller(controller: Controller, path: str | Path) -> Path:
    """Write a controller file atomically.

    Parameters
    ----------
    controller : Controller
    path : str or Path
        Destination; missing parent directories are created.  The file is written beside
        it and renamed into place, so a reader never sees half a file.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OSError
        The file cannot be written.
    TypeError
        ``controller.provenance`` holds a value JSON cannot represent.

    See Also
    --------
    load_controller : read it back.

    Examples
    --------
    >>> import tempfile
    >>> p = save_controller(zero_controller(), Path(tempfile.mkdtemp()) / 'zero.json')
    >>> load_controller(p).provenance['method']
    'zero'
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + '.tmp')
    tmp.write_text(_dumps(controller.to_json()))
    tmp.replace(path)          # atomic: a reader never sees half a file
    return path


#: a list of numbers as ``json.dumps(indent=1)`` writes it: one number per line
_NUMBER = r'-?[0-9][0-9.eE+-]*'
_NUMBER_LIST = re.compile(r'\[\n\s*(' + _NUMBER + r'(?:,\n\s*' + _NUMBER + r')*)\n\s*\]')


def _dumps(obj) -> str:
    """Indented JSON with each list of numbers (a matrix's row) on one line: readable, and
    a third of the size of a number per line.  (A string cannot hold the newline the
    pattern starts with, so only the structure's lists are joined.)"""
    return _NUMBER_LIST.sub(lambda m: '[' + ', '.join(re.split(r',\n\s*', m.group(1))) + ']',
                            json.dumps(obj, indent=1))


def load_controller(path: str | Path, design_model=None,
                    rate_hz: float | None = None) -> Controller:
    """Read and validate a controller file.

    Parameters
    ----------
    path : str or Path
        A ``rail-controller`` JSON file of version :data:`VERSION`.
    design_model : NamedStateSpace, optional
        Continuous or discrete, with the controller's input names among its outputs and its
        output names as its inputs: adds the check that the closed loop on it is stable
        (:func:`check_closed_loop_stability`).
    rate_hz : float, optional
        The rate the controller is to run at: a file made for another rate is refused
        (:func:`check_rate`).

    Returns
    -------
    Controller
        Missing ``input_units`` default to the channels' units (``''`` for an unknown
        channel), ``output_units`` to ``'N'``, limits to 37 kN and 2 MN/s.

    Raises
    ------
    ControllerFileError
        The file is missing, unreadable, not JSON, not a controller file, of another
        version, lacks a field, fails the validation of :class:`Controller`, or (with
        ``design_model``) closes an unstable loop, declares a unit other than its
        channel's, or (with ``rate_hz``) was made for another rate; the message names the
        file and the fault.

    See Also
    --------
    save_controller : write one.
    Controller : the fields and their checks.

    Examples
    --------
    >>> load_controller('/nonexistent.json')
    Traceback (most recent call last):
    ...
    rail_core.control.controller_file.ControllerFileError: /nonexistent.json: no such controller file
    """
    path = Path(path)
    where = str(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ControllerFileError(f'{where}: no such controller file') from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ControllerFileError(f'{where}: cannot read ({exc})') from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ControllerFileError(f'{where}: not valid JSON, the file is corrupt or truncated '
                                  f'({exc.msg} at line {exc.lineno})') from None
    if not isinstance(d, dict) or d.get('format') != FORMAT:
        raise ControllerFileError(f'{where}: not a {FORMAT} file (missing "format": "{FORMAT}")')
    if d.get('version') not in READS_VERSIONS:
        raise ControllerFileError(f'{where}: file version {d.get("version")!r} is not supported '
                                  f'(this software reads versions '
                                  f'{", ".join(map(str, READS_VERSIONS))})')
    if 'rate_hz' not in d:
        raise ControllerFileError(f'{where}: missing field(s) [\'rate_hz\']')
    if isinstance(d.get('schedule'), list):
        # each point's form computed once: the top-level design may be one of them
        d = dict(d, schedule=[_from_form(p, d['rate_hz'], f'{where}: schedule point {i}')
                              if isinstance(p, dict) else p
                              for i, p in enumerate(d['schedule'])])
    top, here = _top_level_design(d, where)
    d = _from_form(top, d['rate_hz'], here)
    missing = [k for k in ('rate_hz', 'Ac', 'Bc', 'Cc', 'Dc', 'input_names', 'output_names')
               if k not in d]
    if missing:
        raise ControllerFileError(f'{where}: missing field(s) {missing}')
    limits = d.get('limits', {})
    try:
        c = Controller(d['Ac'], d['Bc'], d['Cc'], d['Dc'], d['rate_hz'],
                       tuple(d['input_names']),
                       tuple(d.get('input_units', ('',) * len(d['input_names']))),
                       tuple(d['output_names']),
                       tuple(d.get('output_units', ('N',) * len(d['output_names']))),
                       limits.get('force_limit_n', 37e3), limits.get('rate_limit_n_per_s', 2e6),
                       d.get('provenance', {}), _schedule_field(d.get('schedule'), where),
                       d.get('Ec'), d.get('observer_form'))
    except ControllerFileError as exc:
        raise ControllerFileError(str(exc).replace('controller:', f'{where}:', 1)) from None
    if rate_hz is not None:
        check_rate(c, rate_hz, where)
    if design_model is not None:
        check_closed_loop_stability(c, design_model, where)
    return c


def _top_level_design(d: dict, where: str) -> tuple[dict, str]:
    """``d`` with a top-level ``design_at_kmh`` replaced by that schedule point's design,
    and where its faults are (that point's name)."""
    if 'design_at_kmh' not in d:
        return d, where
    v = d['design_at_kmh']
    schedule = _schedule_field(d.get('schedule'), where) or []
    if len(schedule) < 2:
        raise ControllerFileError(f'{where}: design_at_kmh needs a schedule of two or more '
                                  f'speed points, got {len(schedule)}')
    clash = [k for k in ('Ac', 'Bc', 'Cc', 'Dc', 'Ec', 'observer_form') if k in d]
    if clash:
        raise ControllerFileError(f'{where}: the top-level design is given twice '
                                  f'(design_at_kmh and {clash})')
    points = [i for i, p in enumerate(schedule) if isinstance(p, dict)
              and isinstance(p.get('speed_kmh'), (int, float))
              and not isinstance(v, bool) and p['speed_kmh'] == v]
    if not points:
        raise ControllerFileError(f'{where}: design_at_kmh {v!r} names no point of the '
                                  f'schedule')
    i = points[0]
    fields = {k: d['schedule'][i][k] for k in ('Ac', 'Bc', 'Cc', 'Dc', 'Ec', 'observer_form')
              if k in d['schedule'][i]}
    return (dict({k: x for k, x in d.items() if k != 'design_at_kmh'}, **fields),
            f'{where}: schedule point {i}')


def _schedule_field(value, where: str):
    if value is None:
        return None
    if not isinstance(value, list):
        raise ControllerFileError(f'{where}: schedule must be a list of designs, got '
                                  f'{type(value).__name__}')
    return value


def check_closed_loop_stability(c: Controller, model, where: str = 'controller') -> float:
    """Spectral radius of the sampled closed loop on ``model``; raises if >= 1.

    A continuous ``model`` is sampled (ZOH) at the controller's rate; a discrete one must
    have the controller's sample time.  ``ControllerFileError`` (prefixed ``where``) when
    the rates differ, ``model`` lacks an output the controller reads, or the loop is
    unstable.
    """
    dmodel = model if model.is_discrete else discretize(model, c.dt)
    if abs(dmodel.dt - c.dt) > 1e-12:
        raise ControllerFileError(f'{where}: controller rate {c.rate_hz} Hz does not match the '
                                  f'design model sample time {dmodel.dt} s')
    missing = [n for n in c.input_names if n not in dmodel.output_names]
    if missing:
        raise ControllerFileError(f'{where}: design model has no output(s) {missing}')
    cl = closed_loop(dmodel, c.as_statespace(), list(c.input_names))
    rho = float(np.max(np.abs(np.linalg.eigvals(cl.A))))
    if rho >= 1.0:
        raise ControllerFileError(f'{where}: closed loop is unstable on the design model '
                                  f'(spectral radius {rho:.6f})')
    return rho


def zero_controller(rate_hz: float = 1000.0, **kw) -> Controller:
    """The passive reference: always zero force."""
    return Controller(np.zeros((0, 0)), np.zeros((0, 8)), np.zeros((4, 0)), np.zeros((4, 8)),
                      rate_hz, provenance=dict(method='zero', note='passive reference'), **kw)


def static_gain_controller(Dc, rate_hz: float = 1000.0, **kw) -> Controller:
    """u = Dc y_m (4 x 8), no dynamics: for tests and simple output feedback."""
    return Controller(np.zeros((0, 0)), np.zeros((0, 8)), np.zeros((4, 0)), np.asarray(Dc, float),
                      rate_hz, provenance=dict(method='static-gain'), **kw)
