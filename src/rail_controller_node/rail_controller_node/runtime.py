"""Controller runtime: validation, LTI update, limits, watchdog ramp, statistics (no ROS).

One update of the discrete controller of the controller file
(:mod:`rail_core.control.controller_file`)::

    u[k]      = Cc x_c[k] + Dc y_m[k]
    x_c[k+1]  = Ac x_c[k] + Bc y_m[k]

followed by the controller's safety limits: the rate limit ``|u[k] - u[k-1]| <=
rate_limit_n_per_s * dt`` and the force limit ``|u[k]| <= force_limit_n`` (the actuator
model enforces its own limits again).  The same convention as
:func:`rail_core.sim.simulation.closed_loop`, so a lock-step run equals the offline closed loop
whenever no limit is active.

Inputs are checked at the door (:meth:`ControllerRuntime.accept`): wrong length or
non-finite values are rejected with a reason and counted, never used. A named measurement
(a ``JointState``) is put into the controller's channel order first
(:meth:`ControllerRuntime.in_channel_order`, :class:`ChannelOrder`): reordered names are
taken in order, wrong names or counts rejected.

Defences of the stream (a second publisher, a forged or corrupt message):

- a stamp more than ``max_stamp_lead_s`` ahead of the newest accepted one is rejected
  (``stamp_ahead``), as one older than it is (``out_of_order``): no single message can
  move the stream's clock far ahead and lock the real stream out;
- re-synchronisation: ``resync_samples`` rejected samples in a row that are consistent
  among themselves (stamps advancing by at most :attr:`ControllerRuntime.max_bridge`
  periods), while no sample has been accepted for as many sample periods, are the stream
  now: the runtime forgets the old stamp, restarts the controller from a zero state and
  takes them (``resyncs``). While the accepted stream keeps coming, a burst of other
  stamps cannot take it over;
- plausibility: a value beyond the plausible limit of its channel
  (:func:`plausible_limits`: by the channel's unit) is rejected (``implausible``);
  ``implausible_fault_samples`` of them in a row are a fault (``FAULT``, ERROR): the
  output ramps to zero as after a watchdog trip, and the first plausible sample restarts
  the controller;
- a source fault set by the caller (:meth:`ControllerRuntime.set_source_fault`: a second
  publisher where one source is required) rejects every sample (``source_fault``) and
  holds the output at zero (``FAULT``) until it is cleared.

:meth:`ControllerRuntime.degraded` says whether a run was degraded and why (watchdog trips
with the stream still coming, re-synchronisations, faults, a stream rejected at the end).

Sample clock (:meth:`ControllerRuntime.step_sample`, the measurement-triggered loop): the
measurement stamps are ``k * dt``; in realtime a gap of ``n`` sample periods since the
newest accepted stamp (samples lost in a best-effort transport) is bridged with ``n - 1``
updates on the held measurement (:meth:`ControllerRuntime.bridge`, up to
:attr:`ControllerRuntime.max_bridge`), so the controller's discrete time stays locked to
the plant's.  Watchdog: when the
newest accepted measurement is older than ``stale_timeout_s`` the runtime is ``STALE``
(ERROR): the controller state is reset and the output ramps linearly to zero over
``ramp_time_s`` (a time-based ramp, the same in both clock modes), then stays zero.
A fresh measurement restarts the controller from a zero state (the rate limit makes
the restart bumpless).  Before the first measurement the output is
zero (``WAITING``, WARN).

Commanding on and off (the node's lifecycle): :meth:`ControllerRuntime.halt` stops
the updates (``INACTIVE``: no watchdog trip, no update) while the caller commands a ramp
to zero in sample time (:class:`ZeroRamp`); :meth:`ControllerRuntime.restart` starts
again from the forces being commanded, with a zero controller state, and the rate limit
ramps the forces in.

Speed schedule (a controller file with designs at speed points): :meth:`ControllerRuntime.set_speed`
gives the running speed; the speed the matrices are interpolated for follows it at
:data:`SCHEDULE_SLEW_KMH_PER_S` per second of sample time, one step per update, with the
controller state kept, so a jump of the speed signal (a new source, a parameter set by
hand) changes the forces gradually instead of kicking the car body.  Until a speed is
given the controller runs the file's top-level design.

Limit-cycle guard (the online counterpart of the offline kick check,
:func:`rail_core.control.evaluation.limit_cycle_check`): a loop that holds itself at its
limits is counted over windows of ``limit_cycle_window_s`` of updates (default 1 s); a
window with more than ``limit_cycle_share`` (0.5) of its updates at a force or rate limit
sets :attr:`ControllerRuntime.limit_cycle_reason`. On an ordinary track the limits are
reached in a few per cent of the updates, in short bursts; a limit cycle keeps them there.
The caller (the node) then stops commanding: the forces ramp to zero and stay there until
it is started again (:meth:`ControllerRuntime.restart` clears the guard).

Statistics (:meth:`ControllerRuntime.window_stats`, reset per diagnostics window, and
cumulative counters): loop period, compute time, deadline misses (a period longer than
1.5 nominal periods, or a compute time longer than one period; none in lock-step, which
has no wall-clock deadline: ``deadlines=False``), rejected inputs by
reason, saturations, watchdog trips, stalls of the loop
(:meth:`ControllerRuntime.record_stall`).
"""
from __future__ import annotations

import math
import struct
import sys
from collections import Counter
from operator import mul

import numpy as np

from rail_core import compiled
from rail_core.model.parameters import load_parameters

__all__ = ['ChannelOrder', 'ControllerRuntime', 'WatchdogState', 'ZeroRamp', 'OK', 'WARN', 'ERROR',
           'LOOP_STALL_S', 'plausible_limits', 'PLAUSIBLE_ACC_G', 'STROKE_FACTOR', 'G_M_S2',
           'suspension_stroke_m', 'SCHEDULE_SLEW_KMH_PER_S']

OK, WARN, ERROR = 0, 1, 2          # diagnostic_msgs/DiagnosticStatus levels
LOOP_STALL_S = 0.05                # the loop's callback later than this: a stall (s)

G_M_S2 = 9.80665                   # standard gravity (m/s^2)
#: plausible car-body acceleration, in g: beyond it a reading is a sensor fault, a
#: collision or a forged message, not ride
PLAUSIBLE_ACC_G = 5.0
#: plausible deflection, in strokes of the secondary suspension: the suspension cannot
#: deflect further than its stroke; twice it leaves room for a sensor offset
STROKE_FACTOR = 2.0
#: rejected samples in a row at the end of a run that make it degraded (the stream was
#: still coming, and none of it was taken)
REJECTED_RUN_DEGRADED = 10
#: how fast the scheduled controller's speed follows the running speed (km/h per second):
#: above the 3.6 km/h/s of a train's 1 m/s^2, so a real acceleration is followed, and a
#: step of the signal (120 -> 200 km/h) is spread over 8 s
SCHEDULE_SLEW_KMH_PER_S = 10.0


_F64 = np.dtype(np.float64)
_LITTLE_ENDIAN = sys.byteorder == 'little'     # step_frame copies the value bytes as they are


class ChannelOrder:
    """A named measurement's values in the order of ``channels``.

    :meth:`__call__` gives ``(values, None, None)`` in channel order, or ``(None, kind,
    reason)`` for a message that cannot be put in it (``'wrong_length'``: not one value per
    channel, ``'wrong_channels'``: other names). A name tuple found equal to ``channels``
    is remembered and known again by identity (:meth:`in_order`): a message parser hands
    out one name tuple per stream, so the steady stream costs no comparison.
    """

    def __init__(self, channels):
        self.channels = tuple(channels)
        self._sorted = sorted(self.channels)
        self._names_ok: tuple | None = None     # a name tuple known to be ``channels``

    def in_order(self, names) -> bool:
        """Whether ``names`` is the name tuple last found to be ``channels`` as they are."""
        return names is self._names_ok

    def __call__(self, names, values):
        if names is self._names_ok:
            return values, None, None
        if names == self.channels:
            self._names_ok = names
            return values, None, None
        n = len(self.channels)
        if len(values) != n or len(names) != n:
            return None, 'wrong_length', (f'measurement has {len(values)} values for '
                                          f'{len(names)} names, expected {n}')
        if sorted(names) == self._sorted:
            names = list(names)
            return np.asarray(values)[[names.index(c) for c in self.channels]], None, None
        return None, 'wrong_channels', f'measurement channels {list(names)}'


def suspension_stroke_m(parameter_file=None) -> float:
    """The vertical stroke of the secondary suspension (m): ``secondary.vertical_stroke``
    of the vehicle parameter file (the default one when ``parameter_file`` is None)."""
    return float(load_parameters(parameter_file)['secondary.vertical_stroke'])


def plausible_limits(units, acc_m_s2: float = 0.0, defl_m: float = 0.0) -> np.ndarray:
    """The largest plausible ``|value|`` of each channel, by its unit: ``m/s^2``
    ``acc_m_s2`` (0: ``PLAUSIBLE_ACC_G`` g), ``m`` ``defl_m`` (0: ``STROKE_FACTOR`` times
    the secondary suspension's stroke, :func:`suspension_stroke_m`); other units none
    (inf)."""
    acc = float(acc_m_s2) or PLAUSIBLE_ACC_G * G_M_S2
    defl = float(defl_m) or STROKE_FACTOR * suspension_stroke_m()
    by_unit = {'m/s^2': acc, 'm': defl}
    for nm, v in (('acc_m_s2', acc), ('defl_m', defl)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f'plausible {nm} must be a positive number, got {v!r}')
    return np.array([by_unit.get(u, math.inf) for u in units])


class WatchdogState:
    WAITING = 'waiting'      # no measurement yet: zero output
    RUNNING = 'running'
    STALE = 'stale'          # measurement stream stale: ramp to zero / zero
    FAULT = 'fault'          # implausible measurements / source fault: ramp to zero / zero
    INACTIVE = 'inactive'    # not commanding (a lifecycle deactivation): the caller ramps


class ControllerRuntime:
    """The controller's numerics and safety logic, independent of ROS.

    Parameters
    ----------
    controller : rail_core.control.controller_file.Controller
        Validated controller (matrices, rate, channel names, limits).
    stale_timeout_s : float
        Age of the newest measurement above which the stream counts as stale (s).
    ramp_time_s : float
        Time to ramp the output from its value at the trip to zero (s); 0 = immediately.
    force_limit_n, rate_limit_n_per_s : float, optional
        Override the file's limits (must not exceed them: a limit can only be tightened).
    compiled_kernels : bool
        Run the update as one compiled call (:mod:`rail_core.compiled`, the default when
        numba is available); False = its numpy twin (the same arithmetic, for comparison).
    max_stamp_lead_s : float
        A stamp further ahead of the newest accepted one than this is rejected (s).
    resync_samples : int
        Consistent rejected samples in a row (and as many sample periods without an
        accepted one) after which the runtime re-synchronises on them.
    plausible : sequence of float, optional
        Largest plausible ``|value|`` per input channel (:func:`plausible_limits`); None:
        no limit.
    implausible_fault_samples : int
        Implausible samples in a row that are a fault (forces to zero).
    """

    def __init__(self, controller, *, stale_timeout_s: float = 0.05, ramp_time_s: float = 0.02,
                 force_limit_n: float | None = None, rate_limit_n_per_s: float | None = None,
                 compiled_kernels: bool = True, deadlines: bool = True,
                 max_stamp_lead_s: float = 1.0, resync_samples: int = 10,
                 plausible=None, implausible_fault_samples: int = 20,
                 limit_cycle_window_s: float = 1.0, limit_cycle_share: float = 0.5):
        for nm, v, lo in (('stale_timeout_s', stale_timeout_s, 0.0),
                          ('ramp_time_s', ramp_time_s, -1.0),
                          ('max_stamp_lead_s', max_stamp_lead_s, 0.0)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > lo):
                raise ValueError(f'{nm} must be a {"positive" if lo == 0 else "non-negative"} '
                                 f'number of seconds, got {v!r}')
        self.c = controller
        self.dt = controller.dt
        self.n_in = len(controller.input_names)
        self.n_out = len(controller.output_names)
        self.stale_timeout_s = float(stale_timeout_s)
        for nm, v in (('resync_samples', resync_samples),
                      ('implausible_fault_samples', implausible_fault_samples)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f'{nm} must be a positive integer, got {v!r}')
        self.max_lead_ns = int(round(max_stamp_lead_s * 1e9))
        self.resync_samples = resync_samples
        self.implausible_fault_samples = implausible_fault_samples
        self.plausible = np.full(self.n_in, math.inf) if plausible is None else \
            np.array(plausible, dtype=float).reshape(self.n_in)
        if not np.all(self.plausible > 0):
            raise ValueError(f'plausible limits must be positive, got {self.plausible}')
        self._check_plausible = bool(np.isfinite(self.plausible).any())
        self._inv_plausible = tuple(1.0 / self.plausible)
        self._unpack = struct.Struct(f'<{self.n_in}d').unpack_from
        self.ramp_time_s = float(ramp_time_s)
        if not (isinstance(limit_cycle_window_s, (int, float)) and
                math.isfinite(limit_cycle_window_s) and limit_cycle_window_s >= 0):
            raise ValueError(f'limit_cycle_window_s must be a number of seconds >= 0 (0: no '
                             f'guard), got {limit_cycle_window_s!r}')
        if not (isinstance(limit_cycle_share, (int, float)) and 0 < limit_cycle_share < 1):
            raise ValueError(f'limit_cycle_share must lie between 0 and 1, got '
                             f'{limit_cycle_share!r}')
        # the limit-cycle guard (module docstring): updates per window (0: off), the share
        # of them at a limit that trips it, and the current window's counts
        self._lc_len = int(round(limit_cycle_window_s / self.dt)) if limit_cycle_window_s else 0
        self.limit_cycle_share = float(limit_cycle_share)
        self._lc_n = self._lc_sat = 0
        self.limit_cycles = 0
        self.limit_cycle_reason = ''
        self.force_limit_n = self._limit('force_limit_n', force_limit_n, controller.force_limit_n)
        self.rate_limit_n_per_s = self._limit('rate_limit_n_per_s', rate_limit_n_per_s,
                                              controller.rate_limit_n_per_s)
        # one fused product per update: [u_raw; x_c+] = [[Cc, Dc], [Ac, Bc]] @ [x_c; y]
        nx = controller.n_states
        self._nx = nx
        self._M = np.ascontiguousarray(np.block([[controller.Cc, controller.Dc],
                                                 [controller.Ac, controller.Bc]]))
        self._z = np.zeros(nx + self.n_in)     # [x_c; y], x_c is a view into it
        # the anti-windup: where a limit cuts the command, x_c+ += Ec (u - u_raw)
        self._E = np.ascontiguousarray(controller.Ec, dtype=float)
        self._init_schedule(controller)
        # the update and the finiteness check are compiled kernels (numpy twins when numba
        # is missing or RAIL_NUMBA=0), compiled or loaded from the cache here, not at the
        # first sample
        self._k_lti = compiled.get('lti_limits', compiled_kernels)
        self._k_finite = compiled.get('all_finite', compiled_kernels)
        self._k_step = compiled.get('checked_lti_limits', compiled_kernels)
        self._k_frame = compiled.get('frame_lti_limits', compiled_kernels)
        self.channel_order = ChannelOrder(controller.input_names)
        self.dt_ns = int(round(self.dt * 1e9))          # the sample period of the stamps
        self._du = self.rate_limit_n_per_s * self.dt   # largest force change per update (N)
        self.u = np.zeros(self.n_out)          # last output (after limits)
        self.y = np.zeros(self.n_in)           # newest accepted measurement
        self._y_shape = (self.n_in,)
        self.y_stamp_ns: int | None = None
        self.y_time_s: float | None = None     # wall time it was accepted
        self._new = False
        self.state = WatchdogState.WAITING
        self._ramp_from = np.zeros(self.n_out)
        self._ramp_t0 = 0.0
        # counters
        self.updates = 0
        self.rejected = Counter()
        self.last_reject_reason = ''
        self.saturations = 0          # updates where a force or rate limit was active
        self.watchdog_trips = 0
        # age of the newest measurement when the forces reached zero after the last trip
        # (the controller's own clock: what a report received late still tells right)
        self.stale_to_zero_s: float | None = None
        self.zero_reached = 0         # times the ramp after a trip reached zero
        self._zero_pending = False
        self.deadline_misses = 0
        # wall-clock deadlines apply (realtime); lock-step has none: the plant waits for
        # the answer, so a long compute (the host preempting us) is no miss there
        self.deadlines = bool(deadlines)
        self.held_samples = 0         # updates on a held measurement (none new / lost)
        self.frame_steps = 0          # updates by step_frame (read from the bytes in one call)
        # stalls of the loop longer than LOOP_STALL_S: its periodic callback came that much
        # late, the watchdog could not run meanwhile (see record_stall)
        self.loop_stalls = 0
        self.loop_stall_max_s = 0.0
        self.loop_stall_total_s = 0.0
        self._last_tick: float | None = None
        # defences of the stream (module docstring)
        self.resyncs = 0
        self._cand_stamp: int | None = None   # newest rejected stamp of another stream
        self._cand_n = 0                       # its consistent samples in a row
        self.implausible_run = 0               # implausible samples in a row
        self.implausible_faults = 0
        self.source_fault = ''                 # set_source_fault's reason while it holds
        self.source_faults = 0
        self.fault_reason = ''                 # why the state is FAULT
        self.interruptions = 0                 # watchdog trips with the stream still coming
        self._trip_open = False                # a trip no sample has come after yet
        self.rejected_run = 0                  # rejected samples since the last accepted
        self._periods: list[float] = []
        self._computes: list[float] = []
        self._win = Counter()

    @staticmethod
    def _limit(name, value, file_value):
        if value is None or value == 0:
            return float(file_value)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f'{name} must be a positive number, got {value!r}')
        if value > file_value:
            raise ValueError(f'{name} = {value:g} exceeds the controller file limit '
                             f'{file_value:g}: limits can only be tightened')
        return float(value)

    # ------------------------------------------------------------------ inputs
    def accept(self, y, stamp_ns: int | None, now_s: float) -> str | None:
        """Take a measurement; returns None, or the reason it was rejected (counted)."""
        v, reason = self._check(y, stamp_ns, now_s)
        if reason is None and not self._k_finite(v):
            reason = self._reject_non_finite(v)
        if reason is not None:
            return reason
        if self.state != WatchdogState.RUNNING:
            self.xc[:] = 0.0                    # fresh start
        self._take(v.copy(), stamp_ns, now_s)
        self._new = True
        return None

    def _check(self, y, stamp_ns: int | None, now_s: float):
        """``(array, None)``, or ``(None, reason)`` counted: all checks but finiteness
        (and the non-finite values found by the plausibility check)."""
        if self._trip_open:                     # a sample after a watchdog trip
            self._trip_open = False
            self.interruptions += 1
        try:
            v = y if type(y) is np.ndarray and y.dtype is _F64 else np.asarray(y, dtype=float)
        except (TypeError, ValueError):
            return None, self.reject('not_numeric',
                                     f'measurement is not numeric ({type(y).__name__})')
        if v.shape != self._y_shape:
            return None, self.reject('wrong_length',
                                     f'measurement has {v.size} values, expected {self.n_in}')
        if self.source_fault:
            return None, self.reject('source_fault', self.source_fault)
        if self._check_plausible and not self._plausible(v):
            if not self._k_finite(v):
                return None, self._reject_non_finite(v)
            return None, self._implausible(v, now_s)
        prev = self.y_stamp_ns
        if stamp_ns is not None and prev is not None and \
                (stamp_ns < prev or stamp_ns - prev > self.max_lead_ns):
            if self._resync_due(stamp_ns, now_s):
                self._resync()
            elif stamp_ns < prev:
                return None, self.reject('out_of_order', f'measurement stamp {stamp_ns} ns is '
                                         f'older than the last {prev} ns')
            else:
                return None, self.reject(
                    'stamp_ahead', f'measurement stamp {stamp_ns} ns is '
                    f'{(stamp_ns - prev) / 1e9:.6g} s ahead of the last {prev} ns (more than '
                    f'max_stamp_lead_s {self.max_lead_ns / 1e9:g} s)')
        return v, None

    def _plausible(self, v: np.ndarray) -> bool:
        """Whether every value is within its plausible limit (NaN counts as within: the
        finiteness check rejects it)."""
        return not (np.abs(v) > self.plausible).any()

    def _implausible(self, v: np.ndarray, now_s: float) -> str:
        """Count and reject an implausible sample; a run of ``implausible_fault_samples``
        trips the FAULT state."""
        i = int(np.argmax(np.abs(v) > self.plausible))
        name, unit = self.c.input_names[i], self.c.input_units[i]
        reason = self.reject('implausible', f'measurement {name} = {v[i]:.6g} {unit} is '
                             f'beyond the plausible {self.plausible[i]:g} {unit}')
        self.implausible_run += 1
        if self.implausible_run >= self.implausible_fault_samples and \
                self.state != WatchdogState.FAULT:
            self.implausible_faults += 1
            self._trip(now_s, WatchdogState.FAULT,
                       f'{self.implausible_run} implausible measurements in a row ({reason})')
        return reason

    def _resync_due(self, stamp_ns: int, now_s: float) -> bool:
        """Track the rejected stamps as another stream; True when it has been consistent
        for ``resync_samples`` samples and no sample was accepted for as many periods."""
        c = self._cand_stamp
        if c is not None and 0 <= stamp_ns - c <= self.max_bridge * self.dt_ns:
            if stamp_ns > c:                    # a repeat (a resend) neither counts nor breaks
                self._cand_n += 1
        else:
            self._cand_n = 1
        self._cand_stamp = stamp_ns
        quiet = self.y_time_s is None or now_s - self.y_time_s >= self.resync_samples * self.dt
        return self._cand_n >= self.resync_samples and quiet

    def _resync(self) -> None:
        """Forget the old stream's stamp and restart from a zero state on the new one."""
        self.resyncs += 1
        self._win['resyncs'] += 1
        self.y_stamp_ns = None
        self._cand_stamp, self._cand_n = None, 0
        self.xc[:] = 0.0
        self._last_tick = None

    def _reject_non_finite(self, v) -> str:
        bad = [int(i) for i in np.flatnonzero(~np.isfinite(v))]
        return self.reject('non_finite', f'measurement has non-finite values at {bad}')

    def _take(self, y_own: np.ndarray, stamp_ns: int | None, now_s: float) -> None:
        self.y = y_own                          # an array of its own, never a caller's
        self.y_stamp_ns = stamp_ns
        self.y_time_s = now_s
        self.state = WatchdogState.RUNNING
        self.implausible_run = self.rejected_run = self._cand_n = 0
        self._cand_stamp = None

    def in_channel_order(self, names, values):
        """``values`` (one per name of ``names``) in the controller's input order, or None
        after counting why they cannot be (:class:`ChannelOrder`; the values themselves
        are checked when they are accepted)."""
        y, kind, reason = self.channel_order(names, values)
        if kind is not None:
            self.reject(kind, reason)
        return y

    def reject(self, kind: str, reason: str) -> str:
        """Count a rejected input of ``kind`` (message-layer errors come here too)."""
        self.rejected[kind] += 1
        self._win['rejected'] += 1
        self.rejected_run += 1
        self.last_reject_reason = reason
        return reason

    # ------------------------------------------------------------------ update
    def is_stale(self, now_s: float) -> bool:
        return self.y_time_s is not None and now_s - self.y_time_s > self.stale_timeout_s

    @property
    def tripped(self) -> bool:
        """Whether the output ramps to / stays at zero (STALE or FAULT)."""
        return self.state in (WatchdogState.STALE, WatchdogState.FAULT)

    def check_watchdog(self, now_s: float) -> None:
        if self.state == WatchdogState.RUNNING and self.is_stale(now_s):
            self.watchdog_trips += 1
            self._trip(now_s, WatchdogState.STALE, '')
            self._trip_open = True

    def _trip(self, now_s: float, state: str, reason: str) -> None:
        """Enter ``state`` (STALE or FAULT): the output ramps from its value now to zero."""
        if not self.tripped:
            # the age of the newest measurement at zero force: a watchdog trip's figure
            self._zero_pending = state == WatchdogState.STALE
            self._ramp_from = self.u.copy()
            self._ramp_t0 = now_s
        self.state = state
        self.fault_reason = reason
        self.xc[:] = 0.0

    def halt(self) -> None:
        """Stop commanding (the node deactivated): state ``INACTIVE``, the controller
        state zeroed; the watchdog no longer trips and no update runs until
        :meth:`restart`. What is commanded meanwhile (a ramp to zero from :attr:`u`) is
        the caller's (:class:`ZeroRamp`)."""
        self.state = WatchdogState.INACTIVE
        self.xc[:] = 0.0
        self._new = False
        self._trip_open = self._zero_pending = False
        self.fault_reason = ''

    def restart(self, u_now) -> None:
        """Start commanding again from the forces ``u_now`` being commanded (the node
        activated): a fresh start on the next accepted sample, whatever its stamp (the
        stream went on while inactive), from a zero controller state, and the rate limit
        ramps the forces from ``u_now``: no kick."""
        self.state = WatchdogState.WAITING
        self._lc_n = self._lc_sat = 0
        self.limit_cycle_reason = ''
        self.u = np.array(u_now, dtype=float).reshape(self.n_out)
        self.xc[:] = 0.0
        self.y_stamp_ns = self.y_time_s = None
        self._new = self._trip_open = self._zero_pending = False
        self._cand_stamp, self._cand_n = None, 0
        self.implausible_run = self.rejected_run = 0
        self._last_tick = None

    def set_source_fault(self, reason: str, now_s: float) -> None:
        """A fault of the source (e.g. a second publisher where one is required): while
        ``reason`` is set every sample is rejected and the output is held at zero; ''
        clears it: the stream's stamps moved on while its samples were rejected, so the
        stamp reference is forgotten and the next sample restarts the controller (it is not
        a stream taken over: no re-synchronisation is due)."""
        if reason and not self.source_fault:
            self.source_faults += 1
            self._trip(now_s, WatchdogState.FAULT, reason)
        elif not reason and self.source_fault:
            if self.state == WatchdogState.FAULT:
                self.fault_reason = ''
            self.y_stamp_ns = None
            self._cand_stamp, self._cand_n = None, 0
        self.source_fault = reason

    def update(self, now_s: float) -> np.ndarray:
        """One fixed-rate tick (realtime): LTI update with the newest measurement, or the
        watchdog's ramp; returns the limited forces (N)."""
        self.tick(now_s)
        self.check_watchdog(now_s)
        if self.state in (WatchdogState.WAITING, WatchdogState.INACTIVE):
            self.u = np.zeros(self.n_out)
        elif self.tripped:
            if self.ramp_time_s <= 0:
                frac = 0.0
            else:
                frac = max(0.0, 1.0 - (now_s - self._ramp_t0) / self.ramp_time_s)
            self.u = self._ramp_from * frac
            if frac == 0.0 and self._zero_pending:
                self._zero_pending = False
                self.stale_to_zero_s = now_s - self.y_time_s
                self.zero_reached += 1
        else:
            if not self._new:
                self.held_samples += 1
            self._new = False
            self._lti()
        self.updates += 1
        return self.u

    def step(self, y, stamp_ns: int | None, now_s: float) -> np.ndarray | None:
        """Accept one measurement and run exactly one update with it (lock-step, and the
        measurement-triggered loop): :meth:`accept` then :meth:`update_once`, with the
        finiteness check, the copy and the update in one compiled call.

        Returns the forces, or None when the measurement was rejected (nothing to answer;
        the reason is counted and in ``last_reject_reason``).
        """
        v, reason = self._check(y, stamp_ns, now_s)
        if reason is not None:
            return None
        if self.state != WatchdogState.RUNNING:
            # fresh start; harmless if y is then rejected: the state is already zero while
            # waiting (no update ran) and after a trip (zeroed by check_watchdog)
            self.xc[:] = 0.0
        y_own, u = np.empty(self.n_in), np.empty(self.n_out)
        sat = self._k_step(self._M, self._E, self._z, v, self._nx, self.u, self._du,
                           self.force_limit_n, u, y_own)
        if sat < 0:
            self._reject_non_finite(v)
            return None
        return self._stepped(y_own, stamp_ns, now_s, u, sat)

    def set_speed(self, speed_kmh: float) -> None:
        """The running speed (km/h, finite, >= 0). A scheduled controller's matrices
        follow it (module docstring): at once while no update has run since a (re)start,
        otherwise :data:`SCHEDULE_SLEW_KMH_PER_S` per second of sample time."""
        v = float(speed_kmh)
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f'speed must be a finite number >= 0 km/h, got {speed_kmh!r}')
        self.speed_kmh = v
        if not self.c.scheduled or v == self.schedule_speed_kmh:
            return
        if self.schedule_speed_kmh is None or self.state != WatchdogState.RUNNING:
            self._schedule_to(v)        # the state is zero: nothing to kick
        else:
            self._sched_pending = True

    def _init_schedule(self, controller) -> None:
        """The speed schedule: the speed the matrices in ``_M`` are for and the one it
        moves to; each point's fused matrix and Ec, so that a step of a speed slew
        interpolates into ``_M`` and ``_E`` in place (no temporaries: a 300-state design's
        five matrices interpolated and copied cost more than the update itself)."""
        self.speed_kmh: float | None = None
        self.schedule_speed_kmh: float | None = (
            controller.provenance.get('schedule_default_kmh') if controller.scheduled else None)
        self._sched_pending = False
        self._sched_step = SCHEDULE_SLEW_KMH_PER_S * controller.dt
        pts = controller.schedule or ()
        self._sched_M = [np.ascontiguousarray(np.block([[p.Cc, p.Dc], [p.Ac, p.Bc]]))
                         for p in pts]
        self._sched_E = [np.ascontiguousarray(p.Ec, dtype=float) for p in pts]
        self._sched_scratch = (np.empty_like(self._M), np.empty_like(self._E)) if pts else None

    def _schedule_to(self, v: float) -> None:
        """The design for ``v`` into ``_M`` and ``_E``: the interpolation of
        :meth:`Controller.matrices_at` (the same arithmetic, so the same numbers), done in
        place on the fused matrices."""
        i, w = self.c.schedule_bracket(v)
        if w is None:
            np.copyto(self._M, self._sched_M[i])
            np.copyto(self._E, self._sched_E[i])
        else:
            for out, pts, tmp in ((self._M, self._sched_M, self._sched_scratch[0]),
                                  (self._E, self._sched_E, self._sched_scratch[1])):
                np.multiply(pts[i], 1.0 - w, out=out)
                np.multiply(pts[i + 1], w, out=tmp)
                out += tmp
        self.schedule_speed_kmh = v
        self._sched_pending = v != self.speed_kmh

    def _advance_schedule(self) -> None:
        cur, want = self.schedule_speed_kmh, self.speed_kmh
        self._schedule_to(want if abs(want - cur) <= self._sched_step else
                          cur + math.copysign(self._sched_step, want - cur))

    def _stepped(self, y_own, stamp_ns, now_s, u, sat: int) -> np.ndarray:
        """The bookkeeping after a compiled step took ``y_own`` and gave ``u``."""
        if self._sched_pending:
            self._advance_schedule()
        self._take(y_own, stamp_ns, now_s)
        self._new = False
        if sat:
            self.saturations += 1
            self._win['saturations'] += 1
        if self._lc_len:
            self._guard(sat)
        self.u = u
        self.updates += 1
        return u

    def _guard(self, limited) -> None:
        """Count one update of the limit-cycle guard (``limited``: a limit was active);
        at the end of a window, trip when more than :attr:`limit_cycle_share` of its
        updates were limited: :attr:`limit_cycle_reason` says so until :meth:`restart`."""
        self._lc_n += 1
        if limited:
            self._lc_sat += 1
        if self._lc_n < self._lc_len:
            return
        if self._lc_sat > self.limit_cycle_share * self._lc_len and not self.limit_cycle_reason:
            self.limit_cycles += 1
            self.limit_cycle_reason = (
                f'limit cycle: a force or rate limit was active in {self._lc_sat} of the '
                f'last {self._lc_len} updates ({100 * self._lc_sat / self._lc_len:.0f} %, '
                f'more than {100 * self.limit_cycle_share:.0f} %)')
        self._lc_n = self._lc_sat = 0

    def step_frame(self, data, template: np.ndarray, at: int, now_s: float
                   ) -> np.ndarray | None:
        """:meth:`step` for the steady stream, its measurement still in the message bytes:
        when ``data`` is ``template`` (uint8) but for the stamp (bytes 4-12, ROS time) and
        ``n_in`` float64 values at byte ``at``, its stamp is the next sample's (the newest
        accepted + ``dt``), the values are finite and the controller is running, the read,
        the checks and the update are one compiled call and the forces are returned.
        Otherwise None with nothing changed or counted: the caller reads the message the
        general way and calls :meth:`step` (which then tells why it is rejected, if it is).
        """
        if self.state != WatchdogState.RUNNING or self.y_stamp_ns is None or not _LITTLE_ENDIAN:
            return None
        if self._check_plausible:
            # the values against their limits as Python floats: a fraction of the numpy
            # calls' overhead on 8 values (NaN passes: the compiled call rejects it)
            if len(data) < at + 8 * self.n_in or max(map(
                    abs, map(mul, self._unpack(data, at), self._inv_plausible))) > 1.0:
                return None                     # step() tells why
        stamp_ns = self.y_stamp_ns + self.dt_ns
        y_own, u = np.empty(self.n_in), np.empty(self.n_out)
        sat = self._k_frame(data, template, at, stamp_ns, self._M, self._E, self._z, self._nx,
                            self.u, self._du, self.force_limit_n, u, y_own)
        if sat < 0:
            return None
        self.frame_steps += 1
        return self._stepped(y_own, stamp_ns, now_s, u, sat)

    #: longest run of lost samples :meth:`bridge` fills in (longer gaps: watchdog / restart)
    max_bridge = 20

    def sample_gap(self, stamp_ns: int) -> int:
        """Sample periods from the newest accepted stamp to ``stamp_ns``, rounded (1: the
        next sample, or no sample accepted yet)."""
        prev = self.y_stamp_ns
        if prev is None or stamp_ns - prev == self.dt_ns:
            return 1
        return int(round((stamp_ns - prev) / self.dt_ns))

    def off_grid(self, stamp_ns: int) -> bool:
        """Whether ``stamp_ns`` is later than the newest accepted stamp by no whole number
        of controller periods (the measurements come at another rate)."""
        prev = self.y_stamp_ns
        if prev is None or stamp_ns - prev == self.dt_ns:
            return False
        if stamp_ns - prev > self.max_lead_ns:
            return False                        # rejected as too far ahead
        gap = (stamp_ns - prev) / self.dt_ns
        return gap > 0 and abs(gap - round(gap)) > 1e-3

    def step_sample(self, y, stamp_ns: int, now_s: float, realtime: bool = True
                    ) -> np.ndarray | None:
        """The measurement-triggered loop's update for the sample stamped ``stamp_ns``:
        :meth:`step`; in realtime, while running, a gap of ``1 < n <= max_bridge`` sample
        periods first takes the sample (:meth:`accept`) and bridges the lost ones with
        ``n - 1`` updates on the held measurement (:meth:`bridge`); a longer gap is a
        watchdog matter (the fresh start after it has no gap to bridge). In realtime an
        accepted sample ends a loop period (:meth:`tick`).

        Returns the forces, or None when the measurement was rejected (the reason counted
        and in ``last_reject_reason``).
        """
        gap = self.sample_gap(stamp_ns)
        if realtime and 1 < gap <= self.max_bridge and self.state == WatchdogState.RUNNING:
            y_held = self.y                 # accept() binds a new array: this one stays
            if self.accept(y, stamp_ns, now_s) is not None:
                return None
            self.tick(now_s)
            self.bridge(y_held, gap - 1)
            return self.update_once()
        u = self.step(y, stamp_ns, now_s)      # checks, copy and update in one call
        if u is not None and realtime:
            self.tick(now_s)                # a loop period: between accepted samples
        return u

    def bridge(self, y_held, n: int) -> np.ndarray:
        """``n`` updates on the held measurement ``y_held`` (samples lost in transport), so
        the controller's discrete time stays locked to the sample clock; counted in
        ``held_samples``. The newest measurement stays the one last accepted."""
        y_new = self.y
        self.y = np.asarray(y_held, dtype=float)
        try:
            for _ in range(int(n)):
                self._lti()
                self.updates += 1
        finally:
            self.y = y_new
        self.held_samples += int(n)
        return self.u

    def update_once(self) -> np.ndarray:
        """One LTI update with the measurement just accepted (lock-step; no period stats)."""
        self._new = False
        self._lti()
        self.updates += 1
        return self.u

    @property
    def xc(self) -> np.ndarray:
        """Controller state ``x_c[k]`` (a view: assigning to its elements sets it)."""
        return self._z[:self._nx]

    @xc.setter
    def xc(self, value) -> None:
        self._z[:self._nx] = value

    def _lti(self) -> None:
        # hot path (1 kHz): one compiled call (product [u_raw; x+] = M [x; y], then the rate
        # band within the force limit); u is a new array each update, so an answer a
        # caller keeps is never overwritten
        if self._sched_pending:
            self._advance_schedule()
        u = np.empty(self.n_out)
        sat = self._k_lti(self._M, self._E, self._z, self.y, self._nx, self.u, self._du,
                          self.force_limit_n, u)
        if sat:
            self.saturations += 1
            self._win['saturations'] += 1
        if self._lc_len:
            self._guard(sat)
        self.u = u

    # ------------------------------------------------------------------ statistics
    def tick(self, now_s: float) -> None:
        """Count one loop period ending at ``now_s`` (deadline miss if > 1.5 periods)."""
        if self._last_tick is not None:
            period = now_s - self._last_tick
            self._periods.append(period)
            if period > 1.5 * self.dt:
                self.deadline_misses += 1
                self._win['deadline_misses'] += 1
        self._last_tick = now_s

    def record_compute(self, seconds: float) -> None:
        """Compute time of the last update, measured by the caller: reading and validating
        the measurement and the control law with its limits (publishing is not included)."""
        self._computes.append(seconds)
        if seconds > self.dt and self.deadlines:
            self.deadline_misses += 1
            self._win['deadline_misses'] += 1

    def record_stall(self, late_s: float) -> bool:
        """How late the loop's periodic callback came (s, measured by the caller); True
        and counted if the loop stalled (later than ``LOOP_STALL_S``). Fast DDS's
        shared-memory transport waits 1 s (its compiled-in interprocess lock timeout) on a
        lock left held by a peer that died, so after a SIGKILLed simulator the
        controller's loop can stall for a second or more (in its publish, or elsewhere in
        rclpy)."""
        if not late_s > LOOP_STALL_S:
            return False
        self.loop_stalls += 1
        self.loop_stall_total_s += late_s
        self.loop_stall_max_s = max(self.loop_stall_max_s, late_s)
        self._win['loop_stalls'] += 1
        return True

    def reset_timing(self) -> None:
        """Forget the last tick time (e.g. after a pause), so no bogus period is counted."""
        self._last_tick = None

    def window_stats(self, reset: bool = True) -> dict:
        """Period and compute-time statistics of the window since the last reset (us)."""
        def pct(a, q):
            return float(np.percentile(a, q)) * 1e6 if len(a) else float('nan')
        p, c = np.asarray(self._periods), np.asarray(self._computes)
        s = {'n_periods': int(p.size),
             'period_mean_us': float(p.mean()) * 1e6 if p.size else float('nan'),
             'period_p50_us': pct(p, 50), 'period_p99_us': pct(p, 99),
             'period_max_us': float(p.max()) * 1e6 if p.size else float('nan'),
             'jitter_std_us': float(p.std()) * 1e6 if p.size else float('nan'),
             'compute_p50_us': pct(c, 50), 'compute_p99_us': pct(c, 99),
             'compute_max_us': float(c.max()) * 1e6 if c.size else float('nan'),
             'window_rejected': self._win['rejected'],
             'window_saturations': self._win['saturations'],
             'window_deadline_misses': self._win['deadline_misses'],
             'window_loop_stalls': self._win['loop_stalls'],
             'window_resyncs': self._win['resyncs']}
        if reset:
            self._periods, self._computes, self._win = [], [], Counter()
        return s

    def status(self, now_s: float) -> tuple[int, str, dict]:
        """``(level, message, values)`` for /diagnostics; resets the window statistics."""
        self.check_watchdog(now_s)
        win = self.window_stats(reset=True)
        age = None if self.y_time_s is None else now_s - self.y_time_s
        if self.state == WatchdogState.STALE:
            level = ERROR
            msg = (f'measurement stream stale ({age:.3f} s > {self.stale_timeout_s:g} s): '
                   f'forces {"ramping to" if np.any(self.u) else "at"} zero')
        elif self.state == WatchdogState.FAULT:
            level = ERROR
            msg = (f'{self.fault_reason}: forces '
                   f'{"ramping to" if np.any(self.u) else "at"} zero')
        elif self.state == WatchdogState.WAITING:
            level, msg = WARN, 'waiting for measurements (output zero)'
        elif self.state == WatchdogState.INACTIVE and self.limit_cycle_reason:
            level, msg = ERROR, (f'{self.limit_cycle_reason}: deactivated, forces '
                                 f'{"ramping to" if np.any(self.u) else "at"} zero')
        elif self.state == WatchdogState.INACTIVE:
            level, msg = WARN, 'inactive: not commanding'
        elif win['window_resyncs']:
            level, msg = WARN, (f're-synchronised on another stamp stream ({self.resyncs} '
                                f'times so far)')
        elif win['window_loop_stalls']:
            level, msg = WARN, f'the loop stalled ({self.loop_stall_max_s:.3f} s at most)'
        elif win['window_rejected']:
            level, msg = WARN, f'rejected inputs: {self.last_reject_reason}'
        elif win['window_deadline_misses']:
            level, msg = WARN, f"{win['window_deadline_misses']} deadline misses"
        elif win['window_saturations']:
            level, msg = WARN, f"force/rate limit active in {win['window_saturations']} updates"
        else:
            level, msg = OK, 'running'
        values = dict(win)
        values.update(watchdog=self.state, measurement_age_s=age, updates=self.updates,
                      rejected_total=sum(self.rejected.values()),
                      **{f'rejected_{k}': v for k, v in sorted(self.rejected.items())},
                      last_reject_reason=self.last_reject_reason,
                      saturations_total=self.saturations, deadline_misses_total=
                      self.deadline_misses, watchdog_trips=self.watchdog_trips,
                      held_samples=self.held_samples, frame_steps=self.frame_steps,
                      stale_to_zero_s=self.stale_to_zero_s,
                      loop_stalls=self.loop_stalls, loop_stall_max_s=self.loop_stall_max_s,
                      loop_stall_total_s=self.loop_stall_total_s,
                      force_max_abs_n=float(np.max(np.abs(self.u))) if self.n_out else 0.0,
                      force_limit_n=self.force_limit_n,
                      rate_limit_n_per_s=self.rate_limit_n_per_s,
                      **self.defence_counters(),
                      fault_reason=self.fault_reason,
                      max_stamp_lead_s=self.max_lead_ns / 1e9,
                      speed_kmh=self.speed_kmh,
                      scheduled=self.c.scheduled,
                      schedule_speed_kmh=self.schedule_speed_kmh,
                      plausible_limits=', '.join(
                          f'{u}: {lim:g}' for u, lim in sorted(dict(
                              zip(self.c.input_units, self.plausible)).items())))
        return level, msg, values

    def defence_counters(self) -> dict:
        """The counters of the stream's defences (module docstring)."""
        return dict(resyncs=self.resyncs, implausible_faults=self.implausible_faults,
                    source_faults=self.source_faults, interruptions=self.interruptions,
                    limit_cycles=self.limit_cycles, rejected_in_a_row=self.rejected_run)

    def degraded(self) -> list[str]:
        """Why the run so far was degraded (empty: it was not): watchdog trips with the
        stream still coming (the forces at zero meanwhile), re-synchronisations on
        another stamp stream, implausible-measurement and source faults, and
        ``REJECTED_RUN_DEGRADED`` or more rejected samples in a row at the end. A trip
        that no sample followed (the stream ended) is none."""
        out = []
        for n, what in ((self.interruptions, 'watchdog trip(s) with the stream still '
                         'coming (forces at zero meanwhile)'),
                        (self.resyncs, 're-synchronisation(s) on another stamp stream '
                         '(the stream was taken over or lost)'),
                        (self.implausible_faults, 'fault(s) on implausible measurements'),
                        (self.source_faults, 'source fault(s) (a second publisher)'),
                        (self.limit_cycles, 'limit cycle(s): the forces held at their '
                         'limits (the law stopped, forces ramped to zero)')):
            if n:
                out.append(f'{n} {what}')
        if self.rejected_run >= REJECTED_RUN_DEGRADED:
            out.append(f'{self.rejected_run} samples rejected in a row at the end '
                       f'({self.last_reject_reason})')
        return out


class ZeroRamp:
    """Forces ramped linearly to zero over ``ramp_s`` of *sample* time: the output of a
    deactivated controller, answer by answer.

    :meth:`start` takes the forces commanded last and the stamp they answered; each
    :meth:`output` for a later stamp gives ``u0 * max(0, 1 - (stamp - stamp0) / ramp_s)``
    (never larger than the one before, so a stamp out of order cannot raise it), and
    zeros from then on. Time is the stamps', so the ramp lasts ``ramp_s`` of simulation
    time in lock-step as in realtime; ``output(None)`` (no sample to answer, the stream
    stale) ends it at once.
    """

    def __init__(self, n_out: int):
        self.u = np.zeros(n_out)
        self._zeros = self.u
        self._from = self.u
        self._t0: int | None = None
        self._ramp_ns = 0
        self._frac = 0.0

    def start(self, u, stamp_ns: int | None, ramp_s: float) -> None:
        self._from = np.array(u, dtype=float).reshape(self.u.shape)
        self.u = self._from.copy()
        self._t0 = stamp_ns
        self._ramp_ns = int(round(max(0.0, float(ramp_s)) * 1e9))
        self._frac = 1.0 if np.any(self._from) else 0.0
        if not self._frac:
            self.u = self._zeros

    @property
    def done(self) -> bool:
        """Whether the forces are zero."""
        return self._frac == 0.0

    def output(self, stamp_ns: int | None) -> np.ndarray:
        """The forces for the sample stamped ``stamp_ns`` (a new array while ramping)."""
        if self._frac > 0.0:
            if stamp_ns is None or self._t0 is None or self._ramp_ns <= 0:
                frac = 0.0
            else:
                frac = min(self._frac, max(0.0, 1.0 - (stamp_ns - self._t0) / self._ramp_ns))
            self._frac = frac
            self.u = self._from * frac if frac > 0.0 else self._zeros
        return self.u
