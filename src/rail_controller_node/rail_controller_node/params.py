"""Parameter schema of the controller node (no ROS; see :mod:`rail_msgs_py.params`).

Every parameter is read-only: the controller file fixes the law, its rate and its limits,
and these settings fix how the node runs it; a change means a restart.
"""
from __future__ import annotations

from rail_msgs_py.params import Param, Schema

__all__ = ['SCHEMA']

SCHEMA = Schema(
    Param('controller_file', '', 'controller file (.json, rail-controller format)'),
    Param('mode', 'realtime', "'realtime' (wall clock, see trigger) or 'lockstep' (one update "
          'per measurement)', choices=('realtime', 'lockstep')),
    Param('trigger', 'measurement', "realtime: 'measurement' (update when a sample arrives) "
          "or 'timer' (update on the node's own timer)", choices=('measurement', 'timer')),
    Param('stale_timeout_s', 0.05, 'measurement age that trips the watchdog (s)',
          range=(1e-4, 60.0)),
    Param('lockstep_stale_timeout_s', 2.0, 'lock-step: measurement age (wall) that trips the '
          'watchdog (s); larger than stale_timeout_s since a lock-step run may pause',
          range=(1e-3, 3600.0)),
    Param('ramp_time_s', 0.02, 'ramp to zero force after a trip (s)', range=(0.0, 60.0)),
    Param('force_limit_n', 0.0, "force limit (N); 0 = the controller file's",
          range=(0.0, 1e7)),
    Param('rate_limit_n_per_s', 0.0, "force rate limit (N/s); 0 = the controller file's",
          range=(0.0, 1e10)),
    Param('diagnostics_period_s', 0.5, '/diagnostics period (s)', range=(0.05, 60.0)),
    Param('rt_priority', 0, 'SCHED_FIFO priority of all threads of the node (1..99, as for a '
          'HIL loop process; needs CAP_SYS_NICE); 0 = normal scheduler', range=(0, 99)),
    Param('cpu_affinity', '', "CPUs to pin all threads of the node to, as for taskset -c "
          "('1', '2-3'; a HIL machine gives the loop processes cores of their own, "
          "isolcpus); '' = not pinned"),
    Param('timing_log', '', "write loop timing samples (.npz) at exit; '' = none"),
)
