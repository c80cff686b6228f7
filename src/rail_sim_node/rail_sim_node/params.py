"""Parameter schema of the simulator node, and building the plant from it (no ROS).

:data:`SCHEMA` (name, default, description, range or choices, read-only; see
:mod:`rail_msgs_py.params`) is what the node declares and checks every value against;
:func:`validate` and :func:`validate_all` are its checks for code without a node;
:func:`build_plant` turns a complete parameter dict into the
:class:`~rail_sim_node.plant.Plant` and the :class:`~rail_sim_node.plant.TrackFeed` -- the
same function an offline reference run (the lock-step test) calls, so both see the
identical discrete system.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from rail_core.model.vehicle import build_vehicle_model
from rail_core.statespace import NamedStateSpace
from rail_core.track.inputs import RUN_IN_S, WheelsetInputStream
from rail_core.track.irregularities import TrackRecord, generate_track
from rail_msgs_py.channels import TRACK_PREVIEW_CHANNELS
from rail_msgs_py.params import Param, Schema

from .plant import ActuatorConfig, Plant, TrackFeed

__all__ = ['Param', 'SCHEMA', 'defaults', 'validate', 'validate_all', 'build_plant',
           'build_model']


def _model_reason(value: str) -> str | None:
    if value == 'full':
        return None
    path = Path(value)
    if path.suffix not in ('.npz', '.mat'):
        return f"model must be 'full' or a .npz/.mat file, got {value!r}"
    if not path.is_file():
        return f'model file {value!r} does not exist'
    return None


def _track_file_reason(value: str) -> str | None:
    if value and not Path(value).is_file():
        return f'track_file {value!r} does not exist'
    return None


def _node_names(value) -> str | None:
    bad = [n for n in value if not (isinstance(n, str) and n.startswith('/') and len(n) > 1
                                    and ' ' not in n)]
    if bad:
        return ('lockstep_readers: fully qualified node names (/name or /namespace/name) '
                f'expected, got {bad!r}')
    return None


SCHEMA = Schema(
    Param('mode', 'realtime', "clock mode: 'realtime' (wall timer) or 'lockstep' (one step "
          'per command, deterministic)', choices=('realtime', 'lockstep')),
    Param('model', 'full', "'full' (the physical vehicle model built from the parameters "
          "below) or a path to a continuous reduced NamedStateSpace (.npz/.mat)",
          check=_model_reason),
    Param('fidelity', 'default', "full model fidelity ('default' ~100 states, 'high' 300+)",
          choices=('default', 'high')),
    Param('scenario', 'scenario1', 'vehicle scenario (thesis Section 5.2.1)',
          choices=('passive', 'scenario1', 'scenario3')),
    Param('payload', 'empty', "'empty' or 'full' (10 776 kg, Section 5.2.2)",
          choices=('empty', 'full')),
    Param('rate_hz', 1000.0, 'simulation step rate (Hz)', range=(10.0, 20000.0)),
    Param('speed_kmh', 200.0, 'vehicle speed (km/h)', range=(1.0, 500.0)),
    Param('track_file', '', "track irregularity CSV (distance_m, vertical_m, lateral_m, "
          "cross_level_m, gauge_m); '' = generate from track_spectrum",
          check=_track_file_reason),
    Param('track_spectrum', 'erri-low', 'spectrum of the generated track',
          choices=('erri-low', 'erri-high', 'fra-1', 'fra-2', 'fra-3', 'fra-4', 'fra-5',
                   'fra-6')),
    Param('track_seed', 0, 'seed of the generated track', range=(0, 2 ** 31 - 1)),
    Param('track_length_m', 5000.0, 'length of the generated (periodic, looped) track (m)',
          range=(100.0, 1e6)),
    Param('track_scale', 1.0, 'factor on the track irregularities (0 = perfect track)',
          range=(0.0, 100.0)),
    Param('actuator_bandwidth_hz', 20.0, 'first-order actuator lag corner frequency (Hz)',
          range=(0.1, 1000.0)),
    Param('force_limit_n', 37e3, 'actuator force limit |F| (N)', range=(1.0, 1e7),
          read_only=False),
    Param('rate_limit_n_per_s', 2e6, 'actuator force rate limit |dF/dt| (N/s)',
          range=(1.0, 1e10), read_only=False),
    Param('acc_noise_std', 0.0, 'acceleration sensor noise std (m/s^2)', range=(0.0, 100.0),
          read_only=False),
    Param('defl_noise_std', 0.0, 'deflection sensor noise std (m)', range=(0.0, 1.0),
          read_only=False),
    Param('noise_seed', 0, 'sensor noise seed', range=(0, 2 ** 31 - 1)),
    Param('command_timeout_s', 0.05, 'a command older than this (wall time) makes the '
          'actuators passive (s)', range=(0.001, 60.0), read_only=False),
    Param('run_in_s', RUN_IN_S, 'the first run_in_s of simulation time are the run-in: the '
          'vehicle starts at rest on the irregular track, so they hold the start-up '
          'transient and an analysis drops them (rail bag analyze reads this value from '
          '/diagnostics); stamps still start at 0 (s)', range=(0.0, 3600.0)),
    Param('duration_s', 0.0, 'simulated time after the run-in after which the node stops '
          '(s; the run lasts run_in_s + duration_s); 0 = run until stopped', range=(0.0, 1e7)),
    Param('publish_preview', False, "publish the leading wheelset's track input on "
          '/rail/track_preview', read_only=False),
    Param('publish_comfort', True, 'publish the true comfort-point accelerations',
          read_only=False),
    Param('min_subscribers', 1, 'lockstep: measurement subscribers to wait for before the '
          'first step (controller, plus the recorder if recording)', range=(0, 100)),
    Param('lockstep_readers', (), 'lockstep: the nodes (fully qualified names, e.g. '
          '/rail_recorder) whose subscriptions to /rail/measurements must be in the ROS graph '
          'before the first step, besides min_subscribers: a count alone is met by any other '
          "reader (a second viewer, a test tool) before the recorder subscribed, and the bag "
          'then lacks the first samples or all of them', check=_node_names),
    Param('start_timeout_s', 60.0, 'lockstep: give up waiting for subscribers after this (s)',
          range=(0.1, 3600.0)),
    Param('start_settle_s', 0.5, 'lockstep: pause after the subscribers appeared (s), so '
          'late-matching readers (the recorder) get sample 0', range=(0.0, 60.0)),
    Param('lockstep_timeout_s', 5.0, 'lockstep: no command for the current step after this '
          '(wall s) -> actuators passive and the simulation free-runs at rate_hz until a '
          'command for the current step arrives', range=(0.01, 3600.0)),
    Param('max_catch_up_steps', 50, 'realtime: a tick that finds the sample clock behind '
          'wall time computes and publishes the overdue samples, up to this many at once; '
          'further behind, the sample clock is re-aligned (counted as overruns)',
          range=(1, 10000)),
    Param('answer_grace', 0.3, 'realtime: a step whose command (the answer to the sample '
          'just before it) has not come by its due time waits for it up to this share of a '
          'period past that time, then steps with the newest command it has; the sample it '
          'publishes is that much later. Only while the command stream is active (not at '
          'start, not when stale). 0 = never wait (a strict fixed-rate plant)',
          range=(0.0, 0.9)),
    Param('rt_priority', 0, 'SCHED_FIFO priority of all threads of the node (1..99, as for '
          'a HIL loop process; needs CAP_SYS_NICE); 0 = normal scheduler', range=(0, 99)),
    Param('cpu_affinity', '', "CPUs to pin all threads of the node to, as for taskset -c "
          "('1', '2-3'; a HIL machine gives the loop processes cores of their own, "
          "isolcpus); '' = not pinned"),
    Param('timing_log', '', "file (.npz) to write the loop timing samples to at exit "
          "(benchmarks); '' = none"),
    Param('resend_period_s', 0.25, 'lockstep: re-publish measurement k when its command has '
          'not come after this (s)', range=(0.001, 60.0)),
)

defaults = SCHEMA.defaults
validate = SCHEMA.validate
validate_all = SCHEMA.validate_all


def build_model(params: dict[str, Any]):
    """The continuous vehicle model named by the parameters."""
    if params['model'] == 'full':
        return build_vehicle_model(fidelity=params['fidelity'], scenario=params['scenario'],
                                   payload=params['payload'], speed_kmh=params['speed_kmh'])
    model = NamedStateSpace.load(params['model'])
    if model.is_discrete:
        raise ValueError(f"model {params['model']!r} is discrete (dt = {model.dt}); the "
                         'simulator needs a continuous model (it adds the actuator lag and '
                         'discretises exactly)')
    return model


def build_plant(params: dict[str, Any], model=None):
    """``(plant, feed, info)`` for a complete, validated parameter dict.

    ``model`` skips :func:`build_model` (the caller already has it).
    """
    p = validate_all(params)
    model = build_model(p) if model is None else model
    plant = Plant(model, 1.0 / p['rate_hz'],
                  ActuatorConfig(p['actuator_bandwidth_hz'], p['force_limit_n'],
                                 p['rate_limit_n_per_s']),
                  acc_noise_std=p['acc_noise_std'], defl_noise_std=p['defl_noise_std'],
                  seed=int(p['noise_seed']))
    if p['track_file']:
        track = TrackRecord.from_csv(p['track_file'])
        loop = bool(track.meta.get('periodic', False))
    else:
        track = generate_track(p['track_spectrum'], p['track_length_m'],
                               seed=int(p['track_seed']))
        loop = True
    if p['track_scale'] != 1.0:
        track = track.scaled(p['track_scale'])
    axle_x = model.meta.get('axle_x_m')
    if axle_x is None:
        axle_x = model.meta.get('closed_loop', {}).get('plant_meta', {}).get('axle_x_m')
    if axle_x is None:
        raise ValueError("the model's meta has no 'axle_x_m' (wheelset positions) needed for "
                         'the track input delays')
    stream = WheelsetInputStream(track, p['speed_kmh'] / 3.6, axle_x, p['rate_hz'],
                                 form='eq43', loop=loop)
    feed = TrackFeed(stream, plant.dmodel.disturbance_names, TRACK_PREVIEW_CHANNELS)
    info = {'n_states': plant.dmodel.n_states, 'loop': loop,
            'track_samples': None if loop else stream.total_samples,
            'track_rms_m': {k: float(v) for k, v in track.rms().items()},
            'axle_x_m': [float(v) for v in np.asarray(axle_x, float)]}
    return plant, feed, info
