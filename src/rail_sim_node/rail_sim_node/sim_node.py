"""``sim_node``: the simulated vehicle as an rclpy node (a thin adapter over :class:`Plant`).

Publishes (stamp = the sample's simulation time ``t_k = k dt``)
    ``/rail/measurements`` (y1..y8), ``/rail/comfort_accelerations`` (true, noise-free),
    ``/rail/plant_forces`` (forces the actuator model applies, ``F_k``), ``/clock``,
    ``/rail/track_preview`` (leading wheelset's track input, if ``publish_preview``),
    ``/rail/vehicle_speed`` (the constant ``speed_kmh`` in m/s, latched: at start, stamp 0,
    then at every whole second of simulation time),
    ``/diagnostics`` (~2 Hz: steps, passive steps and why, invalid/late commands,
    ``fresh_answer_share`` (realtime: the share of steps that applied the answer to the
    sample just before them), ``answer_waits`` (realtime: steps that waited for a late
    answer, see ``answer_grace``), ``planned_samples``, ``run_in_s``,
    actuator limit counts, measurement-to-command latency, real-time factor).
    Measurements always; the comfort accelerations, plant forces, ``/clock`` and preview
    only while something subscribes to them (a recorder, a plot, a ``use_sim_time``
    node): a publish nobody hears still costs a sizeable part of the 1 ms step.
Subscribes
    ``/rail/actuator_forces_stamped`` (JointState, stamp = the measurement answered).
    More than one node publishing there is a WARN on ``/diagnostics`` naming them
    (``command_publishers``).

Modes
    ``realtime``: a wall timer at ``rate_hz``; each tick first steps ``k-1 -> k`` with
    the newest valid command (normally the answer to sample ``k-1``, which had a period
    to come back: then the loop is the lock-step one, counted as ``answered_in_time``,
    else ``answered_late``), then publishes sample k. Sample k is due at ``t0 + k dt``
    (wall; ``t0`` = the timer's phase, i.e. its least late tick): a tick late by less than
    a period publishes its one sample; one that finds more samples overdue (a timer late
    by over a period under load) computes and publishes them all (up to
    ``max_catch_up_steps``; counted as ``late_steps``), so simulated time keeps wall time
    on average; further behind, the sample clock is re-aligned (``overruns``).
    A step whose answer is not here at its due time waits for it, while the command stream
    is active, up to ``answer_grace`` of a period past that time (then steps with the
    newest command): a host's scheduling hiccup of a fraction of a period costs that one
    sample's publish time, not a stale command.
    A command older than ``command_timeout_s`` (wall) or none at all -> passive (zero
    command), counted and logged.
    ``lockstep``: after the subscribers appeared, sample 0 is published; sample k+1 is
    computed only when the command stamped ``t_k`` arrives (deterministic: the run equals
    the offline closed loop of :attr:`Plant.dmodel` and the controller). An invalid command
    for step k steps passive (counted); no command within ``lockstep_timeout_s`` ->
    passive free-run at ``rate_hz`` until a command for the current step comes. Sample k
    is re-published (measurements only) every ``resend_period_s`` while its command is
    missing, so a bag may hold a measurement twice (same stamp, same values).

Run-in: the first ``run_in_s`` of simulation time (stamps from 0) are a run-in: the vehicle
starts at rest on an irregular track, so they hold the start-up transient; the node says so
in its log and on ``/diagnostics`` (``run_in_s``), and ``rail bag analyze`` drops them.

The node stops by itself after ``run_in_s + duration_s`` of simulated time (exit code 0).
"""
from __future__ import annotations

import math
import sys
import time
from typing import List, Optional

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.qos import ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from rail_core import compiled
from rail_core.signals import SPEED_CHANNELS
from rail_msgs_py import channels as ch
from rail_msgs_py import topics as tp
from rail_msgs_py.convert import (JointStateParser, JointStateWriter, MessageError,
                                  clock_serialized, stamped_to_forces)
from rail_msgs_py.executor import run_loop_node
from rail_msgs_py.node import RailNode
from rail_msgs_py.qos import publish_waiting, qos_for

from . import params as P

__all__ = ['SimNode', 'main', 'diagnostic_status']

_RING = 8192
_DUE_TOLERANCE = 0.02      # of a period: a sample due this much later counts as due now
#: at the end of a run, the longest wait for the readers to acknowledge the last samples
#: (a reliable reader that has gone without unmatching holds it that long)
ACK_TIMEOUT_S = 10.0


def diagnostic_status(name: str, level: int, message: str, values: dict,
                      hardware_id: str) -> DiagnosticStatus:
    """A DiagnosticStatus with every value as text (None -> '')."""
    st = DiagnosticStatus(name=name, message=message, hardware_id=hardware_id)
    st.level = bytes([int(level)])
    st.values = [KeyValue(key=str(k), value='' if v is None else
                          (f'{v:.6g}' if isinstance(v, float) else str(v)))
                 for k, v in values.items()]
    return st


class SimNode(RailNode):
    """Simulator node; see the module docstring. Raises ValueError on a bad set-up."""

    def __init__(self, node_name: str = 'rail_sim', **kwargs):
        super().__init__(node_name, **kwargs)
        self.p = self.declare_schema(P.SCHEMA, on_change=self._apply_parameters)
        self._command_reason = ''
        t0 = time.monotonic()
        self.plant, self.feed, info = P.build_plant(self.p)
        self.get_logger().info(
            f"plant: {info['n_states']} states ({self.p['model']}, {self.p['scenario']}, "
            f"{self.p['payload']}), {self.p['rate_hz']:g} Hz, mode {self.p['mode']}, "
            f"speed {self.p['speed_kmh']:g} km/h, built in {time.monotonic() - t0:.2f} s, "
            f'kernels {compiled.status()}')
        self.mode = self.p['mode']
        self.dt_ns = int(round(1e9 / self.p['rate_hz']))
        self.run_in_steps = int(round(self.p['run_in_s'] * self.p['rate_hz']))
        self.n_steps = (self.run_in_steps + int(round(self.p['duration_s'] * self.p['rate_hz'])
                                                  ) if self.p['duration_s'] > 0 else None)
        v = self.p['speed_kmh'] / 3.6
        self.get_logger().info(
            f"run-in: the first {self.p['run_in_s']:g} s of simulation time "
            f"({self.p['run_in_s'] * v:.0f} m) are the run-in (start-up transient, not for "
            'evaluation), then ' + (f"{self.p['duration_s']:g} s evaluated" if self.n_steps
                                    else 'until stopped'))
        # every whole second of simulation time (and at start): the latched vehicle speed
        self.speed_every = max(1, int(round(self.p['rate_hz'])))
        q = lambda t: qos_for(t, self.mode)  # noqa: E731
        self.pub_y = self.create_publisher(JointState, tp.MEASUREMENTS, q(tp.MEASUREMENTS))
        self.pub_cf = self.create_publisher(JointState, tp.COMFORT_ACCELERATIONS,
                                            q(tp.COMFORT_ACCELERATIONS))
        self.pub_f = self.create_publisher(JointState, tp.PLANT_FORCES, q(tp.PLANT_FORCES))
        self.pub_pv = self.create_publisher(JointState, tp.TRACK_PREVIEW, q(tp.TRACK_PREVIEW))
        self.pub_clock = self.create_publisher(Clock, tp.CLOCK, q(tp.CLOCK))
        self.pub_diag = self.create_publisher(DiagnosticArray, tp.DIAGNOSTICS,
                                              q(tp.DIAGNOSTICS))
        self.pub_speed = self.create_publisher(JointState, tp.VEHICLE_SPEED,
                                               qos_for(tp.VEHICLE_SPEED))
        self.w_speed = JointStateWriter(SPEED_CHANNELS, 'velocity')
        self._publish_speed(0)
        # raw: the CDR bytes are read by JointStateParser (a fraction of rclpy's
        # deserialization: rail_msgs_py.convert, benchmarks/bench_cdr_read.py)
        self._parse = JointStateParser()
        self.create_subscription(JointState, tp.ACTUATOR_FORCES_STAMPED, self._on_command,
                                 q(tp.ACTUATOR_FORCES_STAMPED), raw=True)
        self.w_y = JointStateWriter(ch.MEASUREMENT_CHANNELS, 'position')
        self.w_cf = JointStateWriter(ch.COMFORT_CHANNELS, 'position')
        self.w_f = JointStateWriter(ch.ACTUATOR_CHANNELS, 'effort')
        self.w_pv = JointStateWriter(ch.TRACK_PREVIEW_CHANNELS, 'position')
        self._comfort_ok = len(self.plant.extra_outputs) == len(ch.COMFORT_CHANNELS)
        if not self._comfort_ok:
            self.get_logger().warning('model lacks some comfort-point outputs: '
                                      '/rail/comfort_accelerations not published')
        # command state
        self.cmd_u: Optional[np.ndarray] = None
        self.cmd_time = -math.inf
        self.passive_reason = 'waiting for the first command'
        self.counts = {'steps': 0, 'passive_steps': 0, 'invalid_commands': 0,
                       'late_commands': 0, 'stale_events': 0, 'resends': 0,
                       'lockstep_timeouts': 0, 'late_steps': 0, 'overruns': 0,
                       'answered_in_time': 0, 'answered_late': 0, 'publish_waits': 0,
                       'answer_waits': 0}
        self.last_invalid_reason = ''
        self._pub_time = np.full(_RING, np.nan)
        self._pub_log: List[tuple] = []          # (k, monotonic time) of each sample
        self._cmd_log: List[tuple] = []          # (k, monotonic time) of its first answer
        self._latency: List[float] = []
        self._latency_win: List[float] = []
        self._ticks: List[float] = []
        self._timing = bool(self.p['timing_log'])
        self.done = False
        self.t_start_wall = time.monotonic()
        self.freerun = False
        self._clock_t0: Optional[float] = None      # realtime: wall time of sample 0
        self._published_k: Optional[int] = None     # newest sample published
        self.cmd_stamp_ns: Optional[int] = None
        # lock-step state
        self.started = self.mode == 'realtime'
        self._ready_since: Optional[float] = None
        self._k_wait_since = 0.0
        self._wait_started = self._last_send = time.monotonic()
        self.exit_code = 0
        self.timer = self.create_timer(1.0 / self.p['rate_hz'], self._tick)
        # realtime: a step waits for its answer up to answer_grace of a period past its
        # due time (see _run_due); the grace timer ends the wait
        self._grace = float(self.p['answer_grace']) if self.mode == 'realtime' else 0.0
        self._due = 0                               # samples due, not yet published
        self._waiting = False
        self.grace_timer = None
        if self._grace:
            self.grace_timer = self.create_timer(self._grace / self.p['rate_hz'],
                                                 self._grace_over)
            self.grace_timer.cancel()
        if self.mode == 'lockstep':
            self.timer.cancel()
            self.create_timer(0.02, self._supervise)
        self.create_timer(0.5, self._publish_diagnostics)

    # ------------------------------------------------------------------ parameters
    def _apply_parameters(self, changes: dict) -> None:
        """A set at run time, checked against the schema: the plant takes new noise and
        limits (a ValueError from it refuses the set with its reason)."""
        if not hasattr(self, 'plant'):        # still starting: nothing runs yet
            return
        if 'acc_noise_std' in changes or 'defl_noise_std' in changes:
            self.plant.set_noise(changes.get('acc_noise_std', self.p['acc_noise_std']),
                                 changes.get('defl_noise_std', self.p['defl_noise_std']))
        if 'force_limit_n' in changes or 'rate_limit_n_per_s' in changes:
            self.plant.set_limits(changes.get('force_limit_n'),
                                  changes.get('rate_limit_n_per_s'))
        self.p.update(changes)

    # ------------------------------------------------------------------ publishing
    def _publish_speed(self, stamp_ns: int) -> None:
        """The vehicle speed (m/s), stamped with simulation time (latched: a late reader
        gets the last one at once)."""
        self.pub_speed.publish(self.w_speed.fill_serialized(
            np.array([self.p['speed_kmh'] / 3.6]), stamp_ns))

    def _publish_sample(self) -> None:
        k = self.plant.k
        w = self.feed.w(k)
        y, extra = self.plant.measure(w)
        stamp_ns = k * self.dt_ns
        if k and k % self.speed_every == 0:
            self._publish_speed(stamp_ns)
        # lock-step: the measurements first, the controller works while the rest goes out;
        # realtime: last, so the controller's answer finds this node idle
        y_first = self.mode == 'lockstep' and not self.freerun
        if y_first:
            self._publish_measurements(k, y, stamp_ns)
        # the side topics only when subscribed (a recorder, a plot, a use_sim_time node):
        # asking is cheap, a publish nobody receives costs a sizeable part of the step
        if self.pub_clock.get_subscription_count():
            self.pub_clock.publish(clock_serialized(stamp_ns))
        if self.pub_f.get_subscription_count():
            self._send(self.pub_f, self.w_f.fill_serialized(self.plant.applied_forces,
                                                            stamp_ns))
        if self._comfort_ok and self.p['publish_comfort'] and \
                self.pub_cf.get_subscription_count():
            self._send(self.pub_cf, self.w_cf.fill_serialized(extra, stamp_ns))
        if self.p['publish_preview'] and self.pub_pv.get_subscription_count():
            self._send(self.pub_pv, self.w_pv.fill_serialized(self.feed.preview(k), stamp_ns))
        if not y_first:
            self._publish_measurements(k, y, stamp_ns)
        self._published_k = k

    def _send(self, pub, data: bytes) -> None:
        """Publish a data sample; in lock-step wait while a reader is too far behind to
        take it (:func:`~rail_msgs_py.qos.publish_waiting`: the loop paces itself on its
        slowest reliable reader, every sample reaches every reader)."""
        if self.mode != 'lockstep':
            pub.publish(data)
            return
        refused = publish_waiting(pub, data, on_refused=lambda n: self.get_logger().warning(
            f'{pub.topic_name}: a reader is a full writer history behind: waiting for it '
            f'({n} refused)', throttle_duration_sec=1.0))
        if refused:
            self.counts['publish_waits'] += 1

    def _publish_measurements(self, k: int, y: np.ndarray, stamp_ns: int) -> None:
        self._send(self.pub_y, self.w_y.fill_serialized(y, stamp_ns))
        self._pub_time[k % _RING] = self._last_send = t = time.monotonic()
        if self._timing:
            self._pub_log.append((k, t))

    def _advance(self, u: Optional[np.ndarray]) -> None:
        k = self.plant.k
        self.plant.step(u, self.feed.w(k))
        self.counts['steps'] += 1
        if u is None:
            self.counts['passive_steps'] += 1
        if self.plant.k == self.run_in_steps and self.run_in_steps:
            self.get_logger().info(f'run-in over at t = {self.plant.time_s:g} s: the '
                                   'evaluated part of the run starts')
        if self.n_steps is not None and self.plant.k >= self.n_steps:
            self._finish()

    def _finish(self) -> None:
        if self.done:
            return
        self.done = True
        self.timer.cancel()
        wall = time.monotonic() - self.t_start_wall
        self.get_logger().info(
            f'done: {self.plant.k} steps = {self.plant.time_s:g} s simulated in {wall:.2f} s '
            f'wall ({self.plant.k / max(wall, 1e-9):.0f} steps/s), passive steps '
            f"{self.counts['passive_steps']}, invalid commands "
            f"{self.counts['invalid_commands']}")
        self._publish_diagnostics()

    # ------------------------------------------------------------------ commands
    def _on_command(self, data: bytes) -> None:
        now = time.monotonic()
        msg = None
        try:
            msg = self._parse(data)
            stamp_ns, u = stamped_to_forces(msg)
            reason = None
        except MessageError as exc:
            stamp_ns, u, reason = None, None, str(exc)
            if msg is not None:                 # readable, but not a valid command
                stamp_ns = msg.stamp_ns
        if reason is not None:
            self.counts['invalid_commands'] += 1
            self.last_invalid_reason = reason
            self.get_logger().warning(f'invalid command rejected: {reason}',
                                      throttle_duration_sec=1.0)
        if stamp_ns is not None and stamp_ns % self.dt_ns == 0:
            kc = stamp_ns // self.dt_ns
            t_pub = self._pub_time[kc % _RING]
            if kc <= self.plant.k and np.isfinite(t_pub):
                lat = now - t_pub
                self._pub_time[kc % _RING] = np.nan     # first answer only
                self._latency_win.append(lat)
                if self._timing:
                    self._latency.append(lat)
                    self._cmd_log.append((kc, now))
        if self.done:
            return
        if self.mode == 'realtime' or self.freerun:
            if reason is None:
                self.cmd_u, self.cmd_time, self.cmd_stamp_ns = u, now, stamp_ns
                if self._waiting and stamp_ns == self.plant.k * self.dt_ns:
                    self._run_due(now)          # the answer a step was waiting for
                    return
            if self.freerun and stamp_ns == self.plant.k * self.dt_ns:
                self.get_logger().info(f'command for step {self.plant.k} arrived: '
                                       'resuming lock-step')
                self.freerun = False
                self.timer.cancel()
                self._lockstep_answer(u if reason is None else None)
            return
        if not self.started:
            return
        if stamp_ns != self.plant.k * self.dt_ns:
            self.counts['late_commands'] += 1        # duplicate answer to a resend
            return
        self._lockstep_answer(u if reason is None else None)

    def _lockstep_answer(self, u: Optional[np.ndarray]) -> None:
        if u is None:
            self.passive_reason = f'invalid command for step {self.plant.k}'
        elif self.passive_reason:
            self.passive_reason = ''                  # a valid command: actuators active
        self._advance(u)
        if not self.done:
            self._k_wait_since = time.monotonic()
            self._publish_sample()

    def _realtime_command(self, now: float) -> Optional[np.ndarray]:
        if self.cmd_u is None:
            return None
        if now - self.cmd_time > self.p['command_timeout_s']:
            if self.passive_reason != 'stale':
                self.passive_reason = 'stale'
                self.counts['stale_events'] += 1
                self.get_logger().error(
                    f"command stream stale (> {self.p['command_timeout_s']:g} s): "
                    'actuators passive')
            return None
        if self.passive_reason:
            self.get_logger().info('command stream (re)established: actuators active')
            self.passive_reason = ''
        return self.cmd_u

    # ------------------------------------------------------------------ loops
    def _tick(self) -> None:
        """Realtime step(s) (and lock-step passive free-run)."""
        if self.done:
            return
        now = time.monotonic()
        if self._timing:
            self._ticks.append(now)
        if self.freerun:
            if self._published_k == self.plant.k:
                self._advance(None)
            if not self.done:
                self._publish_sample()
            return
        dt = self.dt_ns * 1e-9
        k_pub = self._published_k if self._published_k == self.plant.k else \
            self.plant.k - 1                       # newest sample already out
        # sample k is due at t0 + k dt, t0 = the timer's phase: its least late tick so far
        # (a tick never comes early, so one that finds the next sample not yet due shows the
        # phase was later than assumed). Publish every sample due by now: a tick late by
        # less than a period publishes its one sample (late), and only one late by more
        # catches up overdue ones (rounding would make every tick late by over half a
        # period publish two at once, a period apart from the next)
        offset = now - (k_pub + 1) * dt
        if self._clock_t0 is None or offset < self._clock_t0:
            self._clock_t0 = offset
        n = math.floor((now - self._clock_t0) / dt + _DUE_TOLERANCE) - k_pub
        if n > self.p['max_catch_up_steps']:
            self.counts['overruns'] += 1
            self.get_logger().warning(
                f'sample clock {n - 1} samples behind wall time: re-aligned',
                throttle_duration_sec=1.0)
            self._clock_t0 = offset
            n = 1
        self.counts['late_steps'] += n - 1         # n >= 1: t0 <= offset
        self._due = n
        self._run_due(now)

    def _run_due(self, now: float, waited: bool = False) -> None:
        """Step and publish the ``self._due`` samples due by ``now``. A step whose command
        (the answer to the sample before it) is not here yet, while the command stream is
        active, waits for it until ``answer_grace`` of a period past its due time (the
        answer arriving, or the grace timer, calls this again); ``waited``: the wait is
        over, step with what there is."""
        if self._waiting:
            self._waiting = False
            self.grace_timer.cancel()
        while self._due > 0:
            if self._published_k == self.plant.k:
                # sample k is out: step k -> k+1 with the newest command (the answer to
                # sample k itself when it came back in time)
                fresh = self.cmd_stamp_ns == self.plant.k * self.dt_ns
                if self._grace and not (fresh or waited or self.passive_reason or
                                        self.cmd_u is None) and \
                        now < self._clock_t0 + (self.plant.k + 1 + self._grace) * \
                        self.dt_ns * 1e-9:
                    self._waiting = True
                    self.counts['answer_waits'] += 1
                    self.grace_timer.reset()
                    return
                waited = False
                u = self._realtime_command(now)
                if u is not None:
                    self.counts['answered_in_time' if self.cmd_stamp_ns ==
                                self.plant.k * self.dt_ns else 'answered_late'] += 1
                self._advance(u)
                if self.done:
                    return
            self._publish_sample()
            self._due -= 1

    def _grace_over(self) -> None:
        if self._waiting and not self.done:
            self._run_due(time.monotonic(), waited=True)      # cancels the timer
        else:
            self.grace_timer.cancel()

    def _absent_readers(self) -> list:
        """Of ``lockstep_readers``, those with no subscription to the measurements in the
        ROS graph yet."""
        if not self.p['lockstep_readers']:
            return []
        there = set(self.subscribers_of(tp.MEASUREMENTS))
        return [n for n in self.p['lockstep_readers'] if n not in there]

    def _supervise(self) -> None:
        """Lock-step start-up, resend and timeout (20 ms wall timer)."""
        if self.done or self.freerun:
            return
        now = time.monotonic()
        if not self.started:
            n_sub = self.pub_y.get_subscription_count()
            n_cmd = self.count_publishers(tp.ACTUATOR_FORCES_STAMPED)
            need = self.p['min_subscribers']
            absent = self._absent_readers()
            if n_sub >= need and (need == 0 or n_cmd >= 1) and not absent:
                if self._ready_since is None:
                    self._ready_since = now
                if now - self._ready_since >= self.p['start_settle_s']:
                    self.started = True
                    self.t_start_wall = now
                    self.get_logger().info(f'lock-step start: {n_sub} measurement '
                                           f'subscriber(s), {n_cmd} command publisher(s)')
                    self._k_wait_since = now
                    self._publish_sample()
            elif now - self._wait_started > self.p['start_timeout_s']:
                self.get_logger().error(
                    f'lock-step: only {n_sub} of {need} measurement subscribers and {n_cmd} '
                    f"command publishers after {self.p['start_timeout_s']:g} s"
                    + (f" ({', '.join(absent)} not subscribed)" if absent else '')
                    + ': giving up')
                self.exit_code = 1
                self.done = True
            return
        waited = now - self._k_wait_since
        if waited > self.p['lockstep_timeout_s']:
            self.counts['lockstep_timeouts'] += 1
            self.passive_reason = 'lockstep timeout'
            self.get_logger().error(
                f'no command for step {self.plant.k} within '
                f"{self.p['lockstep_timeout_s']:g} s: actuators passive, free-running at "
                f"{self.p['rate_hz']:g} Hz until a command for the current step arrives")
            self.freerun = True
            self.timer.reset()
        elif now - self._last_send > self.p['resend_period_s']:
            self.counts['resends'] += 1
            self._send(self.pub_y, self.w_y.last_serialized)      # the same sample again
            self._last_send = now

    # ------------------------------------------------------------------ diagnostics
    def _command_sources(self) -> tuple:
        """The nodes publishing on the command topic and, when there is more than one, the
        reason to report (a second source of forces, e.g. a forgotten test publisher or a
        second controller, would have its commands applied between the real ones); logged
        once per change."""
        pubs = self.publishers_of(tp.ACTUATOR_FORCES_STAMPED)
        reason = (f"{len(pubs)} publishers on {tp.ACTUATOR_FORCES_STAMPED} "
                  f"({', '.join(pubs)})" if len(pubs) > 1 else '')
        if reason != self._command_reason:
            if reason:
                self.get_logger().warning(f'second command source: {reason}')
            elif self._command_reason:
                self.get_logger().info('a single command source again')
            self._command_reason = reason
        return pubs, reason

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        command_publishers, second_source = self._command_sources()
        lat = np.asarray(self._latency_win)
        self._latency_win = []
        wall = now - self.t_start_wall
        active = self.started and not self.done
        if self.freerun or (self.mode == 'realtime' and self.passive_reason == 'stale'):
            level = 2
            msg = f'actuators passive: {self.passive_reason}'
        elif self.passive_reason and active:
            level, msg = 1, f'actuators passive: {self.passive_reason}'
        elif self.counts['invalid_commands'] and self.last_invalid_reason:
            level, msg = 1, f'invalid commands rejected: {self.last_invalid_reason}'
        elif second_source:
            level, msg = 1, f'second command source: {second_source}'
        else:
            level, msg = 0, 'done' if self.done else ('running' if self.started else
                                                      'waiting for subscribers')
        values = dict(self.counts)
        values.update(mode=self.mode, sample=self.plant.k, sim_time_s=self.plant.time_s,
                      realtime_factor=self.plant.time_s / wall if self.started and wall > 0
                      else None,
                      force_limited_steps=self.plant.counters['force_limited'],
                      rate_limited_steps=self.plant.counters['rate_limited'],
                      latency_p50_us=float(np.percentile(lat, 50)) * 1e6 if lat.size else None,
                      latency_p99_us=float(np.percentile(lat, 99)) * 1e6 if lat.size else None,
                      last_invalid_reason=self.last_invalid_reason,
                      passive_reason=self.passive_reason,
                      command_publishers=', '.join(command_publishers),
                      planned_samples=self.n_steps, run_in_s=float(self.p['run_in_s']),
                      run_in_samples=self.run_in_steps,
                      fresh_answer_share=(self.counts['answered_in_time'] /
                                          self.counts['steps'] if self.counts['steps']
                                          else None))
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [diagnostic_status(f'{self.get_name()}: plant', level, msg, values,
                                        self.get_name())]
        self.pub_diag.publish(arr)

    def wait_for_readers(self, timeout_s: float = ACK_TIMEOUT_S) -> List[str]:
        """Wait until every matched reliable reader has acknowledged every sample
        published (the end of a run: samples still on their way to a slow reader, the
        recorder, are lost when the node goes first); returns the topics not acknowledged
        within ``timeout_s`` overall (each logged)."""
        t_end = time.monotonic() + timeout_s
        late = []
        for pub in (self.pub_y, self.pub_cf, self.pub_f, self.pub_pv, self.pub_diag):
            if pub.qos_profile.reliability != ReliabilityPolicy.RELIABLE or \
                    not pub.get_subscription_count():
                continue
            left = max(t_end - time.monotonic(), 0.0)
            if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                late.append(pub.topic_name)
        if late:
            self.get_logger().error(f'{", ".join(late)}: not acknowledged by every reader '
                                    f'within {timeout_s:g} s: a reader may lack the last '
                                    'samples')
        return late

    def destroy_node(self) -> None:
        self.wait_for_readers()
        super().destroy_node()

    def write_timing_log(self) -> None:
        if self._timing:
            np.savez(self.p['timing_log'], tick_s=np.asarray(self._ticks),
                     latency_s=np.asarray(self._latency),
                     pub_log=np.asarray(self._pub_log, dtype=float).reshape(-1, 2),
                     cmd_log=np.asarray(self._cmd_log, dtype=float).reshape(-1, 2),
                     steps=self.plant.k,
                     late_steps=self.counts['late_steps'],
                     clock_t0=np.nan if self._clock_t0 is None else self._clock_t0,
                     wall_s=time.monotonic() - self.t_start_wall)


def main(args: Optional[List[str]] = None) -> int:
    """Console entry point; 0 after the run or a stop (SIGINT/SIGTERM, also during
    start-up), 2 on bad parameters, the node's ``exit_code`` otherwise."""
    return run_loop_node('sim_node', SimNode,
                         (ValueError, KeyError, OSError, ParameterException), args)


if __name__ == '__main__':
    sys.exit(main())
