# Simulator node parameters (rail_sim_node.params.SCHEMA has the full list with ranges).
# An integer is taken for a float parameter (1000 as 1000.0: rail_msgs_py.node.RailNode);
# a misspelt name is ignored by ROS 2 but warned about by the node.
rail_sim:
  ros__parameters:
    mode: realtime              # realtime | lockstep
    model: full                 # full | path to a continuous reduced model (.npz/.mat)
    fidelity: default
    scenario: passive           # passive (actuators parallel to passive elements) | scenario1 | scenario3
    payload: empty              # empty | full
    rate_hz: 1000.0
    speed_kmh: 200.0
    track_file: ''              # '' = generate
    track_spectrum: erri-high
    track_seed: 1
    track_length_m: 5000.0
    track_scale: 1.0
    actuator_bandwidth_hz: 20.0
    force_limit_n: 37000.0
    rate_limit_n_per_s: 2000000.0
    acc_noise_std: 0.0          # m/s^2 (0: measurements are the truth, so bag Wz at the sensor positions is true comfort; rail evaluate uses 0.02)
    defl_noise_std: 0.0         # m (rail evaluate uses 0.0002)
    noise_seed: 0
    command_timeout_s: 0.05
    duration_s: 0.0             # 0 = until stopped (the launcher sets it)
    publish_preview: false
    publish_comfort: true
    max_catch_up_steps: 50      # realtime: overdue samples computed at once after a late tick
    answer_grace: 0.3           # realtime: a step waits this share of a period for its late answer
    rt_priority: 0              # SCHED_FIFO priority 1..99 on a HIL machine; 0 = normal
    cpu_affinity: ''            # CPUs to pin to, as for taskset -c ('1', '2-3'); '' = any
