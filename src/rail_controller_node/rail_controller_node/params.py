"""Parameter schema of the controller node (no ROS; see :mod:`rail_msgs_py.params`).

The controller file fixes the law, its rate and its limits, and these settings fix how
the node runs it. They are read when the node is configured (a lifecycle transition):
``controller_file``, ``force_limit_n`` and ``rate_limit_n_per_s`` (:data:`RECONFIGURABLE`)
may be set while the controller is not active and take effect at its next configure
(a new controller file without a restart); every other parameter is read-only.
"""
from __future__ import annotations

from rail_msgs_py.params import Param, Schema

__all__ = ['SCHEMA', 'RECONFIGURABLE', 'DEACTIVATE_RAMP_MAX_S', 'MAX_SPEED_KMH']

#: the longest ramp to zero force of a deactivation (s): ``ramp_time_s`` if shorter
DEACTIVATE_RAMP_MAX_S = 0.05
#: parameters a set may change while the controller is not active (read at configure)
RECONFIGURABLE = ('controller_file', 'force_limit_n', 'rate_limit_n_per_s', 'speed_kmh')
#: the largest running speed the node accepts from /rail/vehicle_speed (km/h): above it a
#: reading is a fault of its source, rejected and counted
MAX_SPEED_KMH = 600.0

SCHEMA = Schema(
    Param('controller_file', '', 'controller file (.json, rail-controller format), loaded at '
          'configure; may be set while the controller is not active', read_only=False),
    Param('autostart', True, 'configure and activate at start (a bad controller file then '
          "stops the node, exit code 2); false: start unconfigured, forces zero, and wait for "
          'the lifecycle transitions (the launcher drives them)'),
    Param('mode', 'realtime', "'realtime' (wall clock, see trigger) or 'lockstep' (one update "
          'per measurement)', choices=('realtime', 'lockstep')),
    Param('trigger', 'measurement', "realtime: 'measurement' (update when a sample arrives) "
          "or 'timer' (update on the node's own timer)", choices=('measurement', 'timer')),
    Param('stale_timeout_s', 0.05, 'measurement age that trips the watchdog (s)',
          range=(1e-4, 60.0)),
    Param('lockstep_stale_timeout_s', 2.0, 'lock-step: measurement age (wall) that trips the '
          'watchdog (s); larger than stale_timeout_s since a lock-step run may pause',
          range=(1e-3, 3600.0)),
    Param('ramp_time_s', 0.02, 'ramp to zero force after a trip or a deactivation (s; a '
          'deactivation ramps over 0.05 s at most)', range=(0.0, 60.0)),
    Param('force_limit_n', 0.0, "force limit (N); 0 = the controller file's; read at "
          'configure', range=(0.0, 1e7), read_only=False),
    Param('rate_limit_n_per_s', 0.0, "force rate limit (N/s); 0 = the controller file's; read "
          'at configure', range=(0.0, 1e10), read_only=False),
    Param('speed_kmh', 0.0, 'running speed (km/h) for a speed-scheduled controller file where '
          'no speed is published on /rail/vehicle_speed (a published speed takes precedence); '
          "0 = unknown: the file's top-level design until a speed is published; may be set "
          'while the controller is not active', range=(0.0, 600.0), read_only=False),
    Param('diagnostics_period_s', 0.5, '/diagnostics period (s)', range=(0.05, 60.0)),
    Param('rt_priority', 0, 'SCHED_FIFO priority of all threads of the node (1..99, as for a '
          'HIL loop process; needs CAP_SYS_NICE); 0 = normal scheduler', range=(0, 99)),
    Param('cpu_affinity', '', "CPUs to pin all threads of the node to, as for taskset -c "
          "('1', '2-3'; a HIL machine gives the loop processes cores of their own, "
          "isolcpus); '' = not pinned"),
    Param('timing_log', '', "write loop timing samples (.npz) at exit; '' = none"),
    Param('rate_hz', 0.0, 'the rate the node runs at (Hz): a controller file made for another '
          "rate is refused; 0 = the file's rate (the launcher sets the simulator's)",
          range=(0.0, 100e3)),
    Param('max_stamp_lead_s', 1.0, 'a measurement stamped further ahead of the newest '
          'accepted one than this is rejected and counted (s): one message cannot move the '
          "stream's clock ahead and lock the real stream out", range=(1e-3, 3600.0)),
    Param('resync_samples', 10, 'rejected measurements in a row with consistent stamps (and '
          'as many sample periods without an accepted one) after which the controller '
          're-synchronises on them (a restarted or taken-over stream); a burst of other '
          'stamps cannot take over a stream that keeps coming', range=(1, 100000)),
    Param('plausible_acc_m_s2', 0.0, '|acceleration| above which a measurement in m/s^2 is '
          'implausible and rejected; 0 = 5 g (49.03 m/s^2: beyond it a reading is a sensor '
          'fault, a collision or forged, not ride)', range=(0.0, 1e9)),
    Param('plausible_defl_m', 0.0, '|deflection| above which a measurement in m is '
          'implausible and rejected; 0 = twice the vertical stroke of the secondary '
          'suspension (secondary.vertical_stroke of the vehicle parameter file '
          'rail_core/data/vehicle_default.toml)', range=(0.0, 1e9)),
    Param('implausible_fault_samples', 20, 'implausible measurements in a row that are a '
          'fault: forces ramp to zero (ERROR) until a plausible one comes',
          range=(1, 1000000)),
    Param('limit_cycle_window_s', 1.0, 'limit-cycle guard: a window (s of updates) in which '
          'more than limit_cycle_share of the updates at a force or rate limit is a loop '
          'holding itself at its limits: the controller deactivates itself (forces ramp to '
          'zero, ERROR) until it is activated again; 0 = no guard', range=(0.0, 3600.0)),
    Param('limit_cycle_share', 0.5, 'limit-cycle guard: the share of a window at a limit '
          'that trips it', range=(0.01, 0.99)),
    Param('exclusive_source', False, 'a second publisher on the measurement topic, or another '
          "node's on the command topic, is a fault (forces at zero, ERROR) instead of a "
          'warning'),
    Param('summary_file', '', "write the run's summary (.json: degraded or not and why, the "
          "counters) at exit, for the launcher; '' = none"),
)
