# Controller node parameters; the controller itself (matrices, rate, limits) is the file.
# The controller is a lifecycle node: the launcher starts it with autostart:=false and
# configures and activates it (python -m rail_bringup.lifecycle drives it by hand).
rail_controller:
  ros__parameters:
    mode: realtime              # realtime | lockstep (must match rail_sim)
    trigger: measurement        # realtime: measurement (update on each sample) | timer
    rt_priority: 0              # SCHED_FIFO priority 1..99 on a HIL machine; 0 = normal
    cpu_affinity: ''            # CPUs to pin to, as for taskset -c ('1', '2-3'); '' = any
    stale_timeout_s: 0.05       # realtime watchdog: measurement age that trips it
    lockstep_stale_timeout_s: 2.0
    ramp_time_s: 0.02           # ramp to zero force after a trip or a deactivation (<= 0.05 s)
    force_limit_n: 0.0          # 0 = the controller file's limit (may only tighten)
    rate_limit_n_per_s: 0.0
    limit_cycle_window_s: 1.0   # guard: more than limit_cycle_share of a window at a limit
    limit_cycle_share: 0.5      #   deactivates the controller (forces to zero); 0 s = off
    diagnostics_period_s: 0.5
