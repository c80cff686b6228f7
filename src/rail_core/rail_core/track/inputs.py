"""Per-wheelset disturbance time series for the vehicle model (thesis eq. 4.3, App. B).

The spatial irregularities of a :class:`~rail_core.track.irregularities.TrackRecord` are interpolated by
a quintic spline (``scipy.interpolate.make_interp_spline``, k = 5) and differentiated
analytically, so position, velocity and acceleration are exactly consistent:

.. math::

    w(t) = z(s(t)), \\quad \\dot w = v\\, z'(s), \\quad \\ddot w = v^2 z''(s),
    \\qquad s_k(t) = s_1(0) + v t - (x_1 - x_k)

at constant speed ``v``.  The front wheelset (k = 1) reaches a track point first;
wheelset k lags it by ``(x_1 - x_k) / v`` (the thesis enters the first wheelset's input
delayed, Section 9.4).  Inputs per wheelset: lateral = ``lateral_m``, vertical =
``vertical_m``, roll = ``cross_level_m / (2 b0)``.  The last disturbance,
``qs_lateral_acc``, is the quasi-static track-plane lateral acceleration of a
:class:`~rail_core.track.layout.Layout` at the car centre (mean of the axle positions),
zero without a layout.  The layout's cant enters only there (the model works in the
track-plane frame); the wheelset roll input is the cross-level irregularity alone.

By default the run starts with the rear wheelset at the first sample of the record and
ends when the front wheelset reaches the last one.  Past the end of the record (not
looping) the irregularity inputs are zero.

A run starts with every wheelset already on the irregular track while the vehicle state is
zero, so its first seconds hold a start-up transient that no steady run has.
:func:`run_inputs` therefore puts a run-in of :data:`RUN_IN_S` seconds before t = 0: its
samples (negative times) are simulated and dropped before any statistic.
"""
from __future__ import annotations

import functools
import math
from typing import Sequence

import numpy as np

from rail_core.model.forms import (FORMS, N_WHEELSETS, check_form, disturbance_names,
                                   disturbance_units)
from rail_core.track.irregularities import TWO_B0_M, TrackRecord, generate_track
from rail_core.track.layout import Curve, Layout

__all__ = ['disturbance_names', 'disturbance_units', 'wheelset_inputs', 'run_inputs',
           'WheelsetInputStream', 'FORMS', 'RUN_IN_S', 'run_in_samples', 'run_in_note']

#: Run-in before t = 0 (s), simulated and not evaluated: three time constants of the
#: slowest mode of the default passive vehicle (1.96 s, the 0.61 Hz car-body lower sway),
#: so the start-up transient has decayed by e^-3 in amplitude (e^-6 in the energy the ride
#: index sums).  The shipped controllers' slowest closed-loop modes at 200 km/h
#: (eigenvalues of the discrete closed loops, tests/test_run_in.py's helper): 1.43 s
#: (best-scenario1, 0.08 Hz), 1.51 s (skyhook-scenario1), 1.98 s (skyhook-robust), 2.76 s
#: (skyhook-allspeeds: e^-2.2) and 3.74 s (best-parallel, its track-following high-pass
#: at 200 km/h, non-oscillating: e^-1.6).
RUN_IN_S = 6.0


def run_in_samples(run_in_s: float, fs_hz: float) -> int:
    """Samples of a run-in of ``run_in_s`` seconds at ``fs_hz`` (rounded to the nearest)."""
    r = float(run_in_s)
    if not (math.isfinite(r) and r >= 0):
        raise ValueError(f'run-in must be a non-negative number of seconds, got {run_in_s!r}')
    return int(round(r * float(fs_hz)))


def run_in_note(run_in_s: float, speed_mps: float) -> str:
    """The line every report carries about the run-in."""
    r = float(run_in_s)
    if r <= 0:
        return ('run-in 0 s: no run-in, the figures include the start-up transient (the '
                'vehicle starts at rest on the irregular track)')
    return f'run-in {r:g} s ({r * float(speed_mps):.0f} m) simulated before t = 0, not evaluated'


class _ProfileSplines:
    """Quintic splines of (lateral, vertical, roll) along the track and their derivatives."""

    def __init__(self, track: TrackRecord, two_b0_m: float, periodic: bool):
        d = np.asarray(track.distance_m)
        y = np.column_stack([track.lateral_m, track.vertical_m,
                             np.asarray(track.cross_level_m) / two_b0_m])
        self.d0, self.d1 = float(d[0]), float(d[-1])
        self.periodic = periodic
        # imported here: scipy.interpolate (and the scipy.optimize it loads) costs a
        # process ~0.3 s, and a run whose inputs come from the cache needs no spline
        from scipy.interpolate import make_interp_spline
        if periodic:
            d = np.append(d, d[-1] + track.dx_m)
            y = np.vstack([y, y[:1]])
            self.period = float(d[-1] - d[0])
            spl = make_interp_spline(d, y, k=5, bc_type='periodic')
        else:
            self.period = math.inf
            spl = make_interp_spline(d, y, k=5)
        self.spl = (spl, spl.derivative(1), spl.derivative(2))

    def __call__(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(z, dz/ds, d2z/ds2), each of shape (len(s), 3); zero outside the record."""
        if self.periodic:
            s = self.d0 + np.mod(s - self.d0, self.period)
            return tuple(f(s) for f in self.spl)
        inside = (s >= self.d0) & (s <= self.d1)
        out = []
        for f in self.spl:
            v = np.zeros((s.size, 3))
            if inside.any():
                v[inside] = f(s[inside])
            out.append(v)
        return tuple(out)


class WheelsetInputStream:
    """Block-wise disturbance samples for long runs (memory bounded by the block size).

    Parameters
    ----------
    track : TrackRecord
        Irregularities along the track.
    speed_mps : float
        Constant vehicle speed (m/s), > 0.
    axle_x_m : sequence of 4 floats
        Longitudinal positions of the wheelsets on the car (m), front first, x forward
        (strictly decreasing).
    fs_hz : float
        Sample rate (Hz).
    form : {'eq43', 'appendix-b'}
        37 disturbances (pos, vel, acc per wheelset and direction, then
        ``qs_lateral_acc``) or 13 (accelerations only, then ``qs_lateral_acc``).
    layout : Layout, optional
        Curves and cant for ``qs_lateral_acc`` (zero if None), on the record's distance axis.
    start_m : float, optional
        Front wheelset position at t = 0; default puts the rear wheelset on the first sample.
    loop : bool
        Wrap around a periodic record (generated ones are, ``meta['periodic']``) for runs
        of any length.
    two_b0_m : float
        Contact point distance for roll = cross_level / (2 b0).

    Examples
    --------
    >>> stream = WheelsetInputStream(track, 200 / 3.6, [8.75, 6.25, -6.25, -8.75], 500.0)
    >>> W = stream.next_block(1000)            # (1000, 37), t = 0 .. 1.998 s
    >>> W = stream.next_block(1000)            # continues at t = 2.0 s
    """

    def __init__(self, track: TrackRecord, speed_mps: float, axle_x_m: Sequence[float],
                 fs_hz: float, *, form: str = 'eq43', layout: Layout | None = None,
                 start_m: float | None = None, loop: bool = False,
                 two_b0_m: float = TWO_B0_M):
        if not isinstance(track, TrackRecord):
            raise ValueError(f'track must be a TrackRecord, got {type(track).__name__}')
        v = float(speed_mps)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f'speed_mps must be positive and finite, got {speed_mps!r}')
        fs = float(fs_hz)
        if not (math.isfinite(fs) and fs > 0):
            raise ValueError(f'fs_hz must be positive and finite, got {fs_hz!r}')
        x = np.asarray(axle_x_m, dtype=float)
        if x.shape != (N_WHEELSETS,):
            raise ValueError(f'axle_x_m must hold the {N_WHEELSETS} wheelset positions, '
                             f'got shape {x.shape}')
        if np.any(~np.isfinite(x)) or np.any(np.diff(x) >= 0):
            raise ValueError(f'axle_x_m must be finite and strictly decreasing (front '
                             f'wheelset first, x forward), got {x.tolist()}')
        tb = float(two_b0_m)
        if not (math.isfinite(tb) and tb > 0):
            raise ValueError(f'two_b0_m must be positive, got {two_b0_m!r}')
        if layout is not None and not isinstance(layout, Layout):
            raise ValueError(f'layout must be a Layout or None, got {type(layout).__name__}')
        if loop and not track.meta.get('periodic', False):
            raise ValueError("loop=True needs a periodic record (meta['periodic'], as "
                             "generate_track makes); this one would jump at the seam")
        self.form = check_form(form)
        self.names = disturbance_names(form)
        self.speed_mps, self.fs_hz, self.loop, self.layout = v, fs, bool(loop), layout
        self._lag = x[0] - x                      # distance each wheelset trails ws1
        self._centre_lag = x[0] - float(np.mean(x))
        self._spl = _ProfileSplines(track, tb, self.loop)
        d0, d1 = float(track.distance_m[0]), float(track.distance_m[-1])
        self.start_m = d0 + self._lag[-1] if start_m is None else float(start_m)
        if not math.isfinite(self.start_m):
            raise ValueError(f'start_m must be finite, got {start_m!r}')
        self._end_m = d1
        self._k = 0

    # ----------------------------------------------------------------- state
    @property
    def n_disturbances(self) -> int:
        return len(self.names)

    @property
    def total_samples(self) -> int | None:
        """Samples from t = 0 until the front wheelset passes the record end (None if looping)."""
        if self.loop:
            return None
        span = self._end_m - self.start_m
        return max(0, int(math.floor(span * self.fs_hz / self.speed_mps * (1 + 1e-12))) + 1)

    @property
    def remaining_samples(self) -> int | None:
        """Samples left with every wheelset on the record (None if looping)."""
        total = self.total_samples
        return None if total is None else max(0, total - self._k)

    # ----------------------------------------------------------------- samples
    def samples(self, k0: int, n: int) -> np.ndarray:
        """Disturbances of samples ``k0 .. k0+n-1``, shape (n, n_disturbances)."""
        n = int(n)
        if n < 0:
            raise ValueError(f'n must be non-negative, got {n}')
        t = (k0 + np.arange(n)) / self.fs_hz
        s1 = self.start_m + self.speed_mps * t
        v = self.speed_mps
        eq43 = self.form == 'eq43'
        per_ws = 9 if eq43 else 3
        W = np.zeros((n, self.n_disturbances))
        for j, lag in enumerate(self._lag):
            z, dz, ddz = self._spl(s1 - lag)
            col = j * per_ws
            for c in range(3):                    # lat, vert, roll
                if eq43:
                    W[:, col + 3 * c] = z[:, c]
                    W[:, col + 3 * c + 1] = v * dz[:, c]
                    W[:, col + 3 * c + 2] = v * v * ddz[:, c]
                else:
                    W[:, col + c] = v * v * ddz[:, c]
        if self.layout is not None:
            W[:, -1] = self.layout.lateral_acc_mps2(s1 - self._centre_lag, v)
        return W

    def next_block(self, n: int) -> np.ndarray:
        """The next ``n`` samples, shape (n, n_disturbances); advances the stream."""
        W = self.samples(self._k, n)
        self._k += int(n)
        return W


def wheelset_inputs(track: TrackRecord, speed_mps: float, axle_x_m: Sequence[float],
                    fs_hz: float, duration_s: float | None = None, form: str = 'eq43',
                    layout: Layout | None = None, *, start_m: float | None = None,
                    two_b0_m: float = TWO_B0_M):
    """Disturbance time series for the 4 wheelsets (thesis eq. 4.3 or Appendix B form).

    Parameters
    ----------
    track, speed_mps, axle_x_m, fs_hz, form, layout, start_m, two_b0_m
        As :class:`WheelsetInputStream`.
    duration_s : float, optional
        Length of the run (s); default and maximum: until the front wheelset reaches the
        last sample of the record.

    Returns
    -------
    t : ndarray, shape (n_samples,)
        Time (s), ``k / fs_hz``.
    W : ndarray, shape (n_samples, 37) or (n_samples, 13)
        Disturbances in the order of ``names``.
    names : tuple of str
        :func:`disturbance_names` of ``form``.
    """
    stream = WheelsetInputStream(track, speed_mps, axle_x_m, fs_hz, form=form,
                                 layout=layout, start_m=start_m, two_b0_m=two_b0_m)
    total = stream.total_samples
    if total == 0:
        raise ValueError('the record is shorter than the wheelset spacing: no sample has '
                         'every wheelset on the track')
    t_max = (total - 1) / stream.fs_hz
    if duration_s is None:
        n = total
    else:
        dur = float(duration_s)
        if not (math.isfinite(dur) and dur >= 0):
            raise ValueError(f'duration_s must be non-negative, got {duration_s!r}')
        if dur > t_max * (1 + 1e-12) + 1e-12:
            raise ValueError(f'duration_s={dur:g} s runs past the end of the track: at '
                             f'{stream.speed_mps:g} m/s the record allows at most '
                             f'{t_max:g} s')
        n = int(math.floor(dur * stream.fs_hz * (1 + 1e-12))) + 1
    W = stream.next_block(n)
    return np.arange(n) / stream.fs_hz, W, stream.names


@functools.lru_cache(maxsize=16)
def run_inputs(spectrum, seed, length_m, factor, track_file, speed_kmh, radius_m, cant_m,
               axle_x, fs_hz, run_in_s=0.0):
    """Track inputs of a run (eq. 4.3 form), cached: ``(t, W, names)``, W read-only.

    A generated track (``spectrum``, ``seed``, ``dx`` 0.25 m, the run-in distance plus the
    run plus 30 m) or a track file, scaled by ``factor``; a steady curve when ``radius_m``
    is given.  The first :func:`run_in_samples` ``(run_in_s, fs_hz)`` samples are the
    run-in: their times are negative (``t[n_run_in] == 0``), and a caller simulates them and
    drops them before any statistic.  A track file holds the run-in too (its evaluated part
    is shorter by the run-in distance).
    """
    v = speed_kmh / 3.6
    n_in = run_in_samples(run_in_s, fs_hz)
    run_in_m = n_in / fs_hz * v
    if track_file:
        track = TrackRecord.from_csv(track_file)
    else:
        track = generate_track(spectrum, length_m + run_in_m + 30.0, dx_m=0.25, seed=seed)
    track = track.scaled(factor)
    layout = Layout((Curve(1e9, radius_m, cant_m),)) if radius_m else None
    t, W, names = wheelset_inputs(track, v, list(axle_x), fs_hz, form='eq43', layout=layout)
    if n_in >= t.size - 1:
        raise ValueError(f'the track holds {t.size / fs_hz:.3g} s at {speed_kmh:g} km/h: no '
                         f'room after a run-in of {float(run_in_s):g} s ({run_in_m:.0f} m); '
                         f'give a longer track or a shorter run-in')
    t = t - n_in / fs_hz
    W.setflags(write=False)
    return t, W, tuple(names)
