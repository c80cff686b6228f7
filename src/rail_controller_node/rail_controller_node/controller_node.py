"""``controller_node``: a controller file run as an rclpy managed (lifecycle) node, an
adapter over ControllerRuntime.

Subscribes ``/rail/measurements`` (JointState, y1..y8); publishes the forces on
``/rail/actuator_forces_stamped`` (JointState, stamp = the measurement answered) and, when
it has a subscriber (real hardware behind a ``forward_command_controller``, a recorder
asked for it), on ``/rail/actuator_forces`` (Float64MultiArray, ros2_control forward
command); ``/diagnostics`` (~2 Hz, see :meth:`ControllerRuntime.status`).

Lifecycle (``rclpy.lifecycle``, the convention ros2_control's controllers follow). The node
is always a managed node, with the standard services ``/rail_controller/get_state``,
``change_state``, ``get_available_states``, ``get_available_transitions`` and the
``lifecycle_msgs/msg/TransitionEvent`` topic ``/rail_controller/transition_event``, so any
ROS tool drives it (here: ``python -m rail_bringup.lifecycle``). It answers every
measurement in every state: with zeros unless it is active.

- ``configure`` (unconfigured -> inactive) reads the parameters, loads and checks the
  controller file and compiles (or loads from the cache) its kernels; a bad file fails
  the transition, the node stays unconfigured and the reason is logged and on
  ``/diagnostics`` (ERROR), the forces stay zero.
- ``activate`` starts commanding from a zero controller state, the rate limit ramping the
  forces in from what is commanded (no kick).
- ``deactivate`` stops the law: the answers ramp linearly to zero over ``ramp_time_s``
  (0.05 s at most) of sample time, then stay zero (:class:`~.runtime.ZeroRamp`).
- ``cleanup`` (inactive -> unconfigured) drops the controller; with a new
  ``controller_file`` set (it may be set whenever the node is not active) the next
  ``configure`` loads it: a new law without restarting the process.
- ``shutdown`` (from any state, to finalized) and an error in a transition (error
  processing, back to unconfigured) ramp the forces to zero like a deactivation.

Every transition is logged, published at once on ``/diagnostics`` (values
``lifecycle_state``, ``lifecycle_reason``, ``lifecycle_transitions``) and by rclpy on the
transition-event topic, which the recorder records.

Start-up: with ``autostart`` (default true) the node configures and activates itself
before it spins, so a direct start (scripts, tests) runs at once as a plain node would,
and a bad controller file stops it with the reason on stderr and exit code 2. The
launcher starts it with ``autostart:=false`` and drives configure and activate itself,
before the simulator starts (and, when recording, once the recorder listens to the
transition events).

Parameters (:data:`rail_controller_node.params.SCHEMA`; read-only but for
:data:`~rail_controller_node.params.RECONFIGURABLE`)
    ``controller_file`` (str, required for configure): the controller
    (:func:`load_controller`), loaded at configure.
    ``autostart`` (bool, true): see above.
    ``mode`` ('realtime' | 'lockstep'): lockstep = exactly one update per measurement (a
    repeated stamp, i.e. the simulator re-sending, is answered with the same forces
    without a new update).
    ``trigger`` (realtime only; 'measurement' | 'timer'): 'measurement' (default) runs the
    update when a sample arrives, as a sampled-data controller triggered by its ADC: the
    fixed rate is the sample clock (stamps ``k * dt``), and a gap of ``n`` sample periods
    in the stamps is bridged with ``n - 1`` updates on the held measurement (counted as
    ``held_samples``), so the controller's discrete time stays locked to the plant's;
    the answer leaves within the compute time. 'timer' runs the update on the node's own
    wall timer at ``rate_hz`` with the newest measurement (free-running clocks: the
    latency then includes up to one period of phase between the two clocks).
    ``stale_timeout_s`` (0.05), ``ramp_time_s`` (0.02): watchdog (ERROR when tripped;
    ``stale_to_zero_s`` on ``/diagnostics``: how long after the last measurement the
    forces were zero, measured by the controller itself).
    ``force_limit_n``, ``rate_limit_n_per_s`` (0 = the file's; may only tighten; read at
    configure, like ``controller_file`` settable while the node is not active).
    ``diagnostics_period_s`` (0.5), ``timing_log`` ('' or .npz path for benchmarks).
    ``rt_priority`` (SCHED_FIFO), ``cpu_affinity`` (CPUs, as for ``taskset -c``): a HIL
    machine's settings for its loop processes.
    ``rate_hz`` (0 = the file's): a controller file made for another rate is refused.
    ``limit_cycle_window_s`` (1.0; 0 = off), ``limit_cycle_share`` (0.5): the limit-cycle
    guard (:mod:`rail_controller_node.runtime`): a window with more of its updates at a
    force or rate limit deactivates the controller (a lifecycle transition, ERROR in the
    log, ``limit_cycles`` on ``/diagnostics``, the run DEGRADED); activate to resume.
    ``speed_kmh`` (0 = unknown): the running speed for a speed-scheduled controller file
    where none is published; the speed on ``/rail/vehicle_speed`` takes precedence
    (``speed_source``, ``speed_kmh``, ``schedule_speed_kmh`` on ``/diagnostics``).
    Defences of the stream (:mod:`rail_controller_node.runtime`): ``max_stamp_lead_s``,
    ``resync_samples``, ``plausible_acc_m_s2``, ``plausible_defl_m``,
    ``implausible_fault_samples``; the ROS graph is watched: every publisher on the
    measurement topic and every other node's on the command topic is named on
    ``/diagnostics`` (``measurement_publishers``, ``command_publishers``), more than one
    source is a WARN, and with ``exclusive_source`` a fault (forces at zero, ERROR).
    ``summary_file``: the run's summary (degraded and why, counters) written at exit.

Exit code after a stop: 0, or :data:`EXIT_DEGRADED` when the run was degraded
(:meth:`ControllerRuntime.degraded`, of every controller configured in the run: the
stream interrupted or taken over, faults), with one line ``controller_node: DEGRADED:
...`` on stderr; 2 for bad parameters, or (``autostart``) a bad controller file. A
deliberate deactivation does not make a run degraded.
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path
from typing import List, Optional

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.lifecycle import LifecycleNodeMixin, LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from rail_core import compiled
from rail_core.control.controller_file import Controller, ControllerFileError, load_controller
from rail_msgs_py import channels as ch
from rail_msgs_py import topics as tp
from rail_msgs_py.convert import (CommandWriter, JointStateParser, JointStateWriter,
                                  MessageError)
from rail_msgs_py.executor import run_loop_node
from rail_msgs_py.node import RailNode
from rail_msgs_py.qos import publish_waiting, qos_for

from .params import DEACTIVATE_RAMP_MAX_S, MAX_SPEED_KMH, RECONFIGURABLE, SCHEMA
from .runtime import (ERROR, WARN, LOOP_STALL_S, ControllerRuntime, WatchdogState, ZeroRamp,
                      plausible_limits)

__all__ = ['ControllerNode', 'load_node_controller', 'main', 'EXIT_DEGRADED']

#: exit code of a run that was degraded (the launcher's too)
EXIT_DEGRADED = 3


def load_node_controller(path: str, rate_hz: float = 0.0) -> Controller:
    """The controller file ``path``, checked to be wired as the node wires it: the 8
    measurements in, the 4 actuator forces out, and (``rate_hz`` > 0) made for that rate
    (ControllerFileError with the reason)."""
    if not path:
        raise ControllerFileError('no controller_file parameter given (use -p '
                                  'controller_file:=<file.json>)')
    c = load_controller(path, rate_hz=rate_hz or None)
    if tuple(c.input_names) != ch.MEASUREMENT_CHANNELS:
        raise ControllerFileError(
            f'{path}: controller inputs {list(c.input_names)} are not the 8 measurements '
            f'{list(ch.MEASUREMENT_CHANNELS)} (preview inputs are not wired online)')
    if tuple(c.output_names) != ch.ACTUATOR_CHANNELS:
        raise ControllerFileError(f'{path}: controller outputs {list(c.output_names)} are '
                                  f'not the actuators {list(ch.ACTUATOR_CHANNELS)}')
    return c


class ControllerNode(LifecycleNodeMixin, RailNode):
    """Controller node (module docstring); with ``autostart`` the constructor raises
    ControllerFileError / ValueError for a bad set-up."""

    def __init__(self, node_name: str = 'rail_controller', **kwargs):
        RailNode.__init__(self, node_name, **kwargs)
        LifecycleNodeMixin.__init__(self, enable_communication_interface=True)
        p = self.declare_schema(SCHEMA, on_change=self._on_parameter_change)
        self.mode = p['mode']
        self.trigger = p['trigger'] if self.mode == 'realtime' else 'measurement'
        self.controller: Optional[Controller] = None
        self.rt: Optional[ControllerRuntime] = None
        self._init_state(p)
        self._create_interfaces(p)
        if p['autostart']:
            self._autostarting = True       # a failure is the one error line of main()
            for transition in (self.trigger_configure, self.trigger_activate):
                if transition() != TransitionCallbackReturn.SUCCESS:
                    raise ControllerFileError(self._lc['reason'])
            self._autostarting = False

    # ------------------------------------------------------------------ lifecycle
    def _params(self) -> dict:
        """Every parameter's value now (a configure reads them anew)."""
        return {prm.name: self.get_parameter(prm.name).value for prm in SCHEMA}

    def _on_parameter_change(self, changes: dict) -> None:
        if self._lc['state'] == 'active':
            names = sorted(set(changes) & set(RECONFIGURABLE))
            if names:
                raise ValueError(f"{', '.join(names)}: the controller is active; deactivate "
                                 'it first (the value is read at configure)')

    def _transitioned(self, transition: str, state: str, reason: str = '',
                      failed: bool = False) -> TransitionCallbackReturn:
        """Record a transition's result (the state it leads to and why), log it and
        publish it on /diagnostics at once."""
        self._lc.update(state=state, reason=reason, failed=failed,
                        transitions=self._lc['transitions'] + 1, last=transition)
        text = f'lifecycle: {transition} ' + ('FAILED' if failed else 'done') + \
            f' -> {state}' + (f': {reason}' if reason else '')
        if not failed:
            self.get_logger().info(text)
        elif not self._autostarting:
            self.get_logger().error(text)
        self._publish_diagnostics()
        return TransitionCallbackReturn.FAILURE if failed else TransitionCallbackReturn.SUCCESS

    def _configure(self) -> TransitionCallbackReturn:
        p = self._params()
        try:
            self.controller = load_node_controller(p['controller_file'], p['rate_hz'])
            self.rt = self._make_runtime(p)
            self._speed_param_kmh = p['speed_kmh']
            self._apply_speed()
        except (ControllerFileError, ValueError, OSError) as exc:
            self.controller = self.rt = None
            return self._transitioned('configure', 'unconfigured', str(exc), failed=True)
        self._loaded_file = p['controller_file']
        self._logged = {'resyncs': 0, 'implausible_faults': 0}
        self._zero_logged = 0
        self._stamp_warned = False
        self._ramp_time_s = min(p['ramp_time_s'], DEACTIVATE_RAMP_MAX_S)
        if self.trigger == 'timer':
            self._period = self.controller.dt
            self._tick_timer = self.create_timer(self._period, self._tick)
        else:
            self._period = 0.01
        c = self.controller
        self.get_logger().info(
            f"controller {p['controller_file']}: {c.n_states} states, {c.rate_hz:g} Hz, "
            f"method {c.provenance.get('method', '?')}"
            + (', anti-windup' if c.has_anti_windup else '')
            + f', limits {self.rt.force_limit_n:g} N / '
            f'{self.rt.rate_limit_n_per_s:g} N/s, mode {self.mode}'
            + (f', trigger {self.trigger}' if self.mode == 'realtime' else '')
            + f', kernels {compiled.status()}')
        return self._transitioned('configure', 'inactive', f"loaded {p['controller_file']}")

    def _stop_commanding(self) -> None:
        """Leave the active state: the law stops, the answers ramp to zero."""
        if self._active:
            self._active = False
            self._frame = None
            last = self._last_answer[0] if self._last_answer is not None else None
            self._ramp.start(self.rt.u, last, self._ramp_time_s)
            self.rt.halt()

    def _release(self) -> None:
        """Drop the controller (cleanup, error): its counters go into the run's."""
        if self.rt is not None:
            self._past.append(self._runtime_summary(self.rt, self._loaded_file))
        if self._tick_timer is not None:
            self.destroy_timer(self._tick_timer)
            self._tick_timer = None
        self.controller = self.rt = None
        self._loaded_file = ''

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._guarded('configure', self._configure)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        def activate():
            self.rt.restart(self._ramp.u)
            self._frame = None
            self._last_periodic = None
            self._active = True
            return self._transitioned('activate', 'active', 'commanding')
        return self._guarded('activate', activate)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        def deactivate():
            why = self.rt.limit_cycle_reason if self.rt is not None else ''
            self._stop_commanding()
            return self._transitioned('deactivate', 'inactive',
                                      (f'{why}; ' if why else '') +
                                      f'forces ramp to zero over {self._ramp_time_s:g} s'
                                      + ('; activate to command again' if why else ''))
        return self._guarded('deactivate', deactivate)

    def _limit_cycle_trip(self) -> None:
        """The runtime's limit-cycle guard tripped: the controller deactivates itself
        (a lifecycle transition, so its state and /diagnostics say so), the forces ramp to
        zero, and it commands nothing until it is activated again."""
        self.get_logger().error(f'{self.rt.limit_cycle_reason}: deactivating the '
                                f'controller (forces ramp to zero; activate to resume)')
        self.trigger_deactivate()

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        def cleanup():
            self._release()
            return self._transitioned('cleanup', 'unconfigured', 'controller released')
        return self._guarded('cleanup', cleanup)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        def shutdown():
            self._stop_commanding()
            return self._transitioned('shutdown', 'finalized',
                                      f'shut down from {state.label}: forces ramp to zero')
        return self._guarded('shutdown', shutdown)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_commanding()
        self._release()
        reason = self._lc['reason'] or 'an error in a transition'
        self._transitioned('error processing', 'unconfigured', reason, failed=True)
        return TransitionCallbackReturn.SUCCESS

    def _guarded(self, transition: str, run) -> TransitionCallbackReturn:
        """``run()``, an unforeseen exception turned into ERROR (error processing next)
        with its reason recorded: rclpy would swallow it without a word."""
        try:
            return run()
        except Exception as exc:        # noqa: BLE001  (reported, then error processing)
            self._lc['reason'] = f'{transition}: {type(exc).__name__}: {exc}'
            self.get_logger().error(f'lifecycle: {self._lc["reason"]}')
            return TransitionCallbackReturn.ERROR

    def _make_runtime(self, p: dict) -> ControllerRuntime:
        """The runtime of the loaded controller with the node's watchdog and limits (the
        realtime or the lock-step watchdog timeout; deadlines in realtime only)."""
        realtime = self.mode == 'realtime'
        return ControllerRuntime(
            self.controller,
            stale_timeout_s=p['stale_timeout_s'] if realtime else p['lockstep_stale_timeout_s'],
            ramp_time_s=p['ramp_time_s'], force_limit_n=p['force_limit_n'],
            rate_limit_n_per_s=p['rate_limit_n_per_s'], deadlines=realtime,
            max_stamp_lead_s=p['max_stamp_lead_s'], resync_samples=p['resync_samples'],
            plausible=plausible_limits(self.controller.input_units, p['plausible_acc_m_s2'],
                                       p['plausible_defl_m']),
            implausible_fault_samples=p['implausible_fault_samples'],
            limit_cycle_window_s=p['limit_cycle_window_s'],
            limit_cycle_share=p['limit_cycle_share'])

    def _init_state(self, p: dict) -> None:
        self._lc = {'state': 'unconfigured', 'reason': 'not configured yet', 'failed': False,
                    'transitions': 0, 'last': ''}
        self._active = False
        self._autostarting = False
        self._ramp = ZeroRamp(len(ch.ACTUATOR_CHANNELS))   # what a not active node commands
        self._ramp_time_s = min(p['ramp_time_s'], DEACTIVATE_RAMP_MAX_S)
        self._loaded_file = ''
        self._tick_timer = None
        self._period = 0.01
        self._past: List[dict] = []            # the summaries of released runtimes
        self._last_seen: Optional[float] = None  # wall time of the newest measurement
        self._last_answer: Optional[tuple] = None
        self._timing_log = p['timing_log']
        self._tick_log: List[float] = []
        self._compute_log: List[float] = []
        self._read_log: List[float] = []       # of compute: reading the CDR bytes
        self._publish_log: List[float] = []
        self._answer_log: List[tuple] = []     # (stamp, arrival, answer sent) monotonic
        self._stamp_warned = False
        # the layout of the stream's last accepted message, its names exactly the channels
        # in position (measurement trigger): the next sample in it takes rt.step_frame
        self._frame = None
        self._last_periodic: Optional[float] = None
        self._zero_logged = 0
        self._exclusive = p['exclusive_source']
        self._summary_file = p['summary_file']
        self._logged = {'resyncs': 0, 'implausible_faults': 0}
        self._sources = {'measurement_publishers': '', 'command_publishers': '',
                         'reason': ''}
        self._speed_param_kmh = p['speed_kmh']
        self._speed_topic_kmh: Optional[float] = None   # last plausible published speed
        self._speed_rejected = 0
        self._speed_waits = 0          # samples not answered for want of a speed

    def _create_interfaces(self, p: dict) -> None:
        """Publishers, the measurement subscription, the loop's and the diagnostics'
        timers."""
        q = lambda t: qos_for(t, self.mode)  # noqa: E731
        self.pub_cmd = self.create_publisher(Float64MultiArray, tp.ACTUATOR_FORCES,
                                             q(tp.ACTUATOR_FORCES))
        self.pub_st = self.create_publisher(JointState, tp.ACTUATOR_FORCES_STAMPED,
                                            q(tp.ACTUATOR_FORCES_STAMPED))
        self.pub_diag = self.create_publisher(DiagnosticArray, tp.DIAGNOSTICS,
                                              q(tp.DIAGNOSTICS))
        self.w_cmd = CommandWriter()
        self.w_st = JointStateWriter(ch.ACTUATOR_CHANNELS, 'effort')
        # raw: the CDR bytes are read by JointStateParser (a fraction of rclpy's
        # deserialization: rail_msgs_py.convert, benchmarks/bench_cdr_read.py); a malformed
        # message is rejected as 'malformed'
        self._parse = JointStateParser()
        self.create_subscription(JointState, tp.MEASUREMENTS, self._on_measurement,
                                 q(tp.MEASUREMENTS), raw=True)
        self.create_subscription(JointState, tp.VEHICLE_SPEED, self._on_speed,
                                 q(tp.VEHICLE_SPEED))
        # the tick timer (trigger 'timer') is the configured controller's
        self.create_timer(0.01, self._watchdog)
        self.create_timer(p['diagnostics_period_s'], self._publish_diagnostics)

    # ------------------------------------------------------------------ speed
    def _on_speed(self, msg) -> None:
        """The running speed from /rail/vehicle_speed (m/s): a plausible value schedules
        the controller (:meth:`ControllerRuntime.set_speed`), anything else is rejected,
        counted and logged once."""
        vals = list(msg.velocity)
        v = vals[0] * 3.6 if len(vals) == 1 and list(msg.name) == ['vehicle_speed'] else None
        if v is None or not (math.isfinite(v) and 0.0 <= v <= MAX_SPEED_KMH):
            self._reject_speed(msg)
            return
        self._speed_topic_kmh = v
        try:
            self._apply_speed()
        except ValueError as exc:          # the runtime refuses it: a reason, not a crash
            self._speed_topic_kmh = None
            self._reject_speed(msg, str(exc))

    def _reject_speed(self, msg, why: str = '') -> None:
        self._speed_rejected += 1
        if self._speed_rejected == 1:
            vals = list(msg.velocity)
            self.get_logger().warning(
                f'vehicle speed rejected: names {list(msg.name)}, values {vals} (one '
                f'vehicle_speed in m/s, 0..{MAX_SPEED_KMH / 3.6:.0f} m/s expected)'
                + (f': {why}' if why else ''))

    def _apply_speed(self) -> None:
        """Give the runtime the published speed, else the ``speed_kmh`` parameter's."""
        v = self._speed_topic_kmh if self._speed_topic_kmh is not None else \
            (self._speed_param_kmh or None)
        if self.rt is not None and v is not None:
            self.rt.set_speed(v)

    def _speed_source(self) -> str:
        if self._speed_topic_kmh is not None:
            return tp.VEHICLE_SPEED
        return 'parameter speed_kmh' if self._speed_param_kmh else 'none'

    # ------------------------------------------------------------------ io
    def _values(self, msg):
        """The measurement's values in channel order, or None after counting why the
        message was rejected (the runtime checks the values themselves)."""
        y = self.rt.in_channel_order(msg.name, msg.position)
        if y is None:
            self._rejected(self.rt.last_reject_reason)
        return y

    def _rejected(self, reason: str) -> None:
        self.get_logger().warning(f'measurement rejected: {reason}', throttle_duration_sec=1.0)

    def _publish(self, u: np.ndarray, stamp_ns: int) -> None:
        t0 = time.perf_counter()
        try:
            # lock-step (keep all): waits while a reader is a full history behind
            publish_waiting(self.pub_st, self.w_st.fill_serialized(u, stamp_ns))
            # the unstamped forward command only when something subscribes to it (real
            # hardware, a recorder told to record it): asking is cheap, a publish nobody
            # receives is not (the simulator reads the stamped copy)
            if self.pub_cmd.get_subscription_count():
                publish_waiting(self.pub_cmd, self.w_cmd.fill_serialized(u))
        except MessageError as exc:          # cannot happen with finite u; never publish junk
            self.get_logger().error(f'command not published: {exc}')
        blocked = time.perf_counter() - t0
        if blocked > LOOP_STALL_S:             # the cause of a stall _periodic will count
            self.get_logger().warning(
                f'publishing the command blocked the loop for {blocked:.3f} s in the DDS '
                f'transport (Fast DDS shared memory waits 1 s on a lock left by a process '
                f'that died: look for a crashed or killed node)')

    def _periodic(self, now: float) -> None:
        """At the start of the loop's periodic callback: count a stall of the loop (the
        callback later than LOOP_STALL_S: nothing ran, the watchdog included). The
        actuator side's own command timeout is what keeps the actuators safe then."""
        last, self._last_periodic = self._last_periodic, now
        if last is not None and self.rt.record_stall(now - last - self._period):
            self.get_logger().warning(
                f'the loop stalled: its {self._period * 1e3:g} ms timer ran '
                f'{now - last:.3f} s after the last run')

    def _log_defences(self) -> None:
        """One line per re-synchronisation and per fault on implausible measurements."""
        rt = self.rt
        if rt.resyncs != self._logged['resyncs']:
            self._logged['resyncs'] = rt.resyncs
            self.get_logger().warning(
                f're-synchronised on another stamp stream at {rt.y_stamp_ns} ns '
                f'({rt.resyncs} times so far): the controller restarts from a zero state')
        if rt.implausible_faults != self._logged['implausible_faults']:
            self._logged['implausible_faults'] = rt.implausible_faults
            self.get_logger().error(f'{rt.fault_reason}: forces ramp to zero')

    def _watch_sources(self, now: float) -> None:
        """The ROS graph: every publisher on the measurement topic and every other node's
        on the command topic, by node name; more than one source is a WARN on
        /diagnostics, with ``exclusive_source`` a fault of the runtime."""
        meas = self.publishers_of(tp.MEASUREMENTS)
        cmd = self.publishers_of(tp.ACTUATOR_FORCES_STAMPED, others_only=True)
        extra = []
        if len(meas) > 1:
            extra.append(f"{len(meas)} publishers on {tp.MEASUREMENTS} ({', '.join(meas)})")
        if cmd:
            extra.append(f"another node publishes on {tp.ACTUATOR_FORCES_STAMPED} "
                         f"({', '.join(cmd)})")
        reason = '; '.join(extra)
        if reason != self._sources['reason']:
            if reason:
                self.get_logger().error(f'second source: {reason}' + (
                    ': forces at zero (exclusive_source)' if self._exclusive else ''))
            else:
                self.get_logger().info('a single source again')
        self._sources = {'measurement_publishers': ', '.join(meas),
                         'command_publishers': ', '.join(cmd), 'reason': reason}
        if self._exclusive and self.rt is not None:
            self.rt.set_source_fault(f'second source: {reason}' if reason else '', now)

    def _log_zero(self) -> None:
        """Once per watchdog trip, when the ramp reached zero: the log line says how long
        after the newest measurement (the controller's clock), with the loop's stalls."""
        if self.rt.zero_reached != self._zero_logged:
            self._zero_logged = self.rt.zero_reached
            self.get_logger().warning(
                f'forces at zero {self.rt.stale_to_zero_s:.3f} s after the newest '
                f'measurement (loop stalls so far: {self.rt.loop_stalls}, '
                f'{self.rt.loop_stall_total_s:.3f} s)')

    # ------------------------------------------------------------------ loops
    def _on_measurement(self, data: bytes) -> None:
        now = time.monotonic()
        t0 = time.perf_counter()
        self._last_seen = now
        if not self._active:
            self._answer_inactive(data)
            return
        if self.controller.scheduled and self.rt.speed_kmh is None:
            # a speed-scheduled controller does not run without the running speed: the
            # sample is not answered (the lock-step plant sends it again; in realtime the
            # forces stay zero) until /rail/vehicle_speed or speed_kmh gives one
            self._speed_waits += 1
            return
        fr = self._frame
        if fr is not None:
            # the steady stream (the next sample, the same layout, finite values): the
            # read, the checks and the update in one compiled call; anything else (or
            # nothing while not running) None, and the general way below
            u = self.rt.step_frame(data, fr.template, fr.at, now)
            if u is not None:
                if self.mode == 'realtime':
                    self.rt.tick(now)
                self._answer(u, self.rt.y_stamp_ns, now, t0, math.nan)
                if self.rt.limit_cycle_reason:
                    self._limit_cycle_trip()
                return
        try:
            msg = self._parse(data)
            t_read = time.perf_counter()
        except MessageError as exc:
            self._rejected(self.rt.reject('malformed', str(exc)))
            return
        stamp_ns = msg.stamp_ns
        if self.trigger == 'timer':
            y = self._values(msg)
            if y is not None:
                reason = self.rt.accept(y, stamp_ns, now)
                if reason is not None:
                    self._rejected(reason)
            return
        if self._last_answer is not None and stamp_ns == self._last_answer[0]:
            self._publish(self._last_answer[1], stamp_ns)      # sample k again: same answer
            return
        y = self._values(msg)
        if y is None:
            return
        if not self._stamp_warned and self.rt.off_grid(stamp_ns):
            self._stamp_warned = True
            self.get_logger().warning(
                f'measurement period {(stamp_ns - self.rt.y_stamp_ns) / 1e9:g} s is not a '
                f'multiple of the controller period {self.controller.dt:g} s')
        u = self.rt.step_sample(y, stamp_ns, now, realtime=self.mode == 'realtime')
        self._log_defences()
        if u is None:
            self._rejected(self.rt.last_reject_reason)
            return
        # the layout for the next samples: only one whose names were taken as they are (a
        # reordered stream is read through the reordering); the message was accepted, so
        # its position holds n_in values, and a frame (one non-empty array) is that array
        self._frame = self._parse.frame if self.rt.channel_order.in_order(msg.name) else None
        self._answer(u, stamp_ns, now, t0, t_read)
        if self.rt.limit_cycle_reason:
            self._limit_cycle_trip()

    def _answer_inactive(self, data: bytes) -> None:
        """Not active: answer the sample with the ramp to zero, then zeros (the same
        answer again to a repeated stamp); the law does not run."""
        try:
            stamp_ns = self._parse(data).stamp_ns
        except MessageError as exc:
            self._rejected(f'malformed ({exc})')
            return
        if self._last_answer is not None and stamp_ns == self._last_answer[0]:
            self._publish(self._last_answer[1], stamp_ns)
            return
        u = self._ramp.output(stamp_ns)
        self._publish(u, stamp_ns)
        self._last_answer = (stamp_ns, u)

    def _answer(self, u: np.ndarray, stamp_ns: int, now: float, t0: float,
                t_read: float) -> None:
        """Publish the forces computed for sample ``stamp_ns`` and account for the time
        (``t_read``: when the read ended, NaN when it was part of the compiled call)."""
        t1 = time.perf_counter()
        self._publish(u, stamp_ns)          # u: a new array each update, safe to keep
        self._last_answer = (stamp_ns, u)
        t2 = time.perf_counter()
        self.rt.record_compute(t1 - t0)
        if self._timing_log:
            self._tick_log.append(now)
            self._compute_log.append(t1 - t0)
            self._read_log.append(t_read - t0)
            self._publish_log.append(t2 - t1)
            self._answer_log.append((stamp_ns, now, time.monotonic()))

    def _tick(self) -> None:
        if not self._active:
            return                  # the measurements are answered (zeros) as they come
        now = time.monotonic()
        self._periodic(now)
        t0 = time.perf_counter()
        u = self.rt.update(now)
        t1 = time.perf_counter()
        self._publish(u, self.rt.y_stamp_ns or 0)
        t2 = time.perf_counter()
        if self.rt.tripped:
            self._log_zero()
        elif self.rt.limit_cycle_reason:
            self._limit_cycle_trip()
        self.rt.record_compute(t1 - t0)
        if self._timing_log:
            self._tick_log.append(now)
            self._compute_log.append(t1 - t0)
            self._publish_log.append(t2 - t1)

    def _watchdog(self) -> None:
        """Measurement-triggered (lock-step or realtime): the stream may stop between
        updates; ramp to zero in wall time. Not active (realtime): a ramp to zero that
        the stream stopped answering ends at zero at once."""
        now = time.monotonic()
        if not self._active:
            stale = self.rt.stale_timeout_s if self.rt is not None else 0.05
            if self.mode == 'realtime' and not self._ramp.done and \
                    self._last_seen is not None and now - self._last_seen > stale:
                u = self._ramp.output(None)
                stamp = self._last_answer[0] if self._last_answer is not None else 0
                self._publish(u, stamp)
                self._last_answer = (stamp, u)
            return
        if self.trigger == 'timer':
            return                  # the tick timer runs the loop and its watchdog
        self._periodic(now)
        was = self.rt.state
        self.rt.check_watchdog(now)
        if self.rt.tripped:
            if was != WatchdogState.STALE and self.rt.state == WatchdogState.STALE:
                self.get_logger().warning('measurement stream stale: forces ramp to zero')
            u = self.rt.update(now)
            self.rt.reset_timing()
            # lock-step: the simulator takes only the answer to its current sample (and
            # runs passive by itself when none comes); a ramp restamped with an answered
            # sample would only reach a recorder as a second, different answer to it
            if self.mode != 'lockstep':
                self._publish(u, self.rt.y_stamp_ns or 0)
            self._log_zero()

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        self._watch_sources(now)
        level, message, values = self.rt.status(now) if self.rt is not None else \
            (WARN, '', {})
        reason = self._sources['reason']
        lc = self._lc
        if lc['state'] != 'active':
            level = ERROR if lc['failed'] else WARN
            message = (f"{lc['state']}: {lc['reason']}; forces "
                       f"{'at' if self._ramp.done else 'ramping to'} zero")
        elif reason and level < 2:
            level, message = 1, f'second source: {reason}'
        values.update(lifecycle_state=lc['state'], lifecycle_reason=lc['reason'],
                      lifecycle_transitions=lc['transitions'],
                      lifecycle_last_transition=lc['last'], controller_file=self._loaded_file,
                      # what this node's graph knows of the readers of its transition
                      # events (the lifecycle command waits for the recorder's here)
                      transition_event_subscribers=self.count_subscribers(
                          self.get_fully_qualified_name() + '/transition_event'))
        values['mode'] = self.mode
        values['speed_source'] = self._speed_source()
        values['speed_rejected'] = self._speed_rejected
        values['samples_waiting_for_speed'] = self._speed_waits
        if lc['state'] == 'active' and self.controller is not None and \
                self.controller.scheduled and self.rt.speed_kmh is None:
            level, message = WARN, ('waiting for the vehicle speed (a speed-scheduled '
                                    f'controller): {tp.VEHICLE_SPEED} or speed_kmh; output zero')
        values['measurement_publishers'] = self._sources['measurement_publishers']
        values['command_publishers'] = self._sources['command_publishers']
        values['exclusive_source'] = self._exclusive
        # 0: the unstamped forward command is not being published (nobody subscribes)
        values['forward_command_subscribers'] = self.pub_cmd.get_subscription_count()
        st = DiagnosticStatus(name=f'{self.get_name()}: loop', message=message,
                              hardware_id=self.get_name())
        st.level = bytes([level])
        st.values = [KeyValue(key=k, value='' if v is None else
                              (f'{v:.6g}' if isinstance(v, float) else str(v)))
                     for k, v in values.items()]
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [st]
        self.pub_diag.publish(arr)

    def destroy_node(self) -> None:
        # lock-step: the last commands may still be on their way to a slow reader (the
        # recorder); going first would lose them
        if self.mode == 'lockstep' and self.pub_st.get_subscription_count() and \
                not self.pub_st.wait_for_all_acked(Duration(seconds=10.0)):
            self.get_logger().error('the last commands were not acknowledged by every '
                                    'reader within 10 s')
        super().destroy_node()

    @property
    def exit_code(self) -> int:
        """:data:`EXIT_DEGRADED` when the run was degraded, else 0."""
        return EXIT_DEGRADED if self.summary()['degraded'] else 0

    @staticmethod
    def _runtime_summary(rt: ControllerRuntime, controller_file: str) -> dict:
        return {'file': controller_file, 'degraded': rt.degraded(), 'updates': rt.updates,
                'rejected': dict(rt.rejected),
                'watchdog_trips': rt.watchdog_trips, **rt.defence_counters(),
                'last_reject_reason': rt.last_reject_reason}

    def summary(self) -> dict:
        """The run's summary: degraded and why, the counters of the runtime (summed over
        every controller configured in the run), the lifecycle state."""
        parts = self._past + ([self._runtime_summary(self.rt, self._loaded_file)]
                              if self.rt is not None else [])
        # several controllers in one run (configured one after another): each named
        s = {'degraded': [(f"{part['file']}: {d}" if len(parts) > 1 else d)
                          for part in parts for d in part['degraded']],
             'updates': sum(part['updates'] for part in parts)}
        rejected: dict = {}
        for part in parts:
            for k, n in part['rejected'].items():
                rejected[k] = rejected.get(k, 0) + n
        s['rejected'] = dict(sorted(rejected.items()))
        for key in ('watchdog_trips', 'resyncs', 'implausible_faults', 'source_faults',
                    'interruptions', 'limit_cycles'):
            s[key] = sum(part[key] for part in parts)
        s['rejected_in_a_row'] = parts[-1]['rejected_in_a_row'] if parts else 0
        s['last_reject_reason'] = next((part['last_reject_reason'] for part in reversed(parts)
                                        if part['last_reject_reason']), '')
        s.update(measurement_publishers=self._sources['measurement_publishers'],
                 command_publishers=self._sources['command_publishers'],
                 lifecycle_state=self._lc['state'],
                 lifecycle_transitions=self._lc['transitions'])
        return s

    def at_exit(self) -> None:
        """At the end of the run: the summary file, and one DEGRADED line on stderr."""
        s = self.summary()
        if self._summary_file:
            try:
                Path(self._summary_file).write_text(json.dumps(s, indent=1))
            except OSError as exc:
                print(f'controller_node: summary not written: {exc}', file=sys.stderr)
        if s['degraded']:
            print(f"controller_node: DEGRADED: {'; '.join(s['degraded'])}", file=sys.stderr,
                  flush=True)

    def write_timing_log(self) -> None:
        if self._timing_log:
            np.savez(self._timing_log, tick_s=np.asarray(self._tick_log),
                     compute_s=np.asarray(self._compute_log),
                     read_s=np.asarray(self._read_log),
                     publish_s=np.asarray(self._publish_log),
                     answer_log=np.asarray(self._answer_log, dtype=float).reshape(-1, 3))


def main(args: Optional[List[str]] = None) -> int:
    """Console entry point; 0 after a stop (SIGINT/SIGTERM, also during start-up),
    :data:`EXIT_DEGRADED` after a degraded run, 2 on a bad controller file or parameters."""
    return run_loop_node('controller_node', ControllerNode,
                         (ControllerFileError, ValueError, OSError, ParameterException), args)


if __name__ == '__main__':
    sys.exit(main())
