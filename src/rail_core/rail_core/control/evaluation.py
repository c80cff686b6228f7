"""Closed-loop evaluation of a controller file on the FULL vehicle model (thesis Table 9.2).

The truth plant is the full physical model (not the controller's design model) with the
actuator model (force bandwidth, force and rate limits) and sensor noise.  The passive
reference is the original passive vehicle on the same track with the same seed.  The table
gives, at the actuator positions and the comfort points, the ride index ratio
Wz_active / Wz_passive (thesis eq. 2.1 filters) and the max-deflection ratio, plus force and
power statistics.  Ratios below 1 are improvements.

The closed loop runs with the force and rate limits applied, sample by sample in a compiled
loop (linear wherever no limit is reached; ``limits_applied`` and ``saturated_samples`` in
the result say whether and how often one was).

A stable linear loop can still oscillate for ever once its limits are reached (the phase lag
of a rate limit and the lost gain of a force limit, with a loop of high gain near the
actuator's bandwidth): a limit cycle, which no run on an ordinary track may show and a big
track defect then starts.  Every run is therefore followed by a kick
(:func:`limit_cycle_check`): :data:`KICK_S` of the run's own track (from :data:`KICKS`
stretches spread over the run), scaled so that the unlimited loop's force would reach
:data:`KICK_OVERDRIVE` times the force limit (2, 3 and 5 times), then :data:`REST_S` without
any input.  Without input the state of a stable loop decays, so a limit still active after
:data:`SETTLE_S` of rest, with a force no smaller in the last second than in the one before
(:data:`KICK_SUSTAIN`), is a sustained oscillation; ``limit_cycle`` is the largest share of
a rest's last seconds at a limit (0: the loop came to rest after every kick).  The kicks are
run on the loop as designed and again with the controller's force :data:`KICK_GAINS` times
larger (1.25): a loop that cycles once the gain is a quarter higher is no robust design, for
the force gain of a real actuator varies by that much, and a design at the edge of a limit
cycle on the seeds it was tuned on will meet one on other tracks.
"""
from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field

import numpy as np

from rail_core.comfort import ride_index_wz
from rail_core.control.controller_file import Controller
from rail_core.model.actuator import (ActuatorModel, SensorNoise, with_actuator_dynamics,
                                      with_sensor_noise)
from rail_core.model.parameters import load_parameters
from rail_core.signals import COMFORT_POINT_LABELS as COMFORT_POINTS
from rail_core.signals import POSITIONS
from rail_core.sim.cache import (cached_discretize, cached_run_inputs, cached_vehicle_model,
                                 content_key, file_digest, resolve_cache)
from rail_core.sim.limited import simulate_limited
from rail_core.sim.simulation import closed_loop, simulate
from rail_core.statespace import NamedStateSpace
from rail_core.track.inputs import run_inputs  # noqa: F401  (the uncached inputs, for callers)
from rail_core.track.inputs import RUN_IN_S, run_in_note, run_in_samples
from rail_core.track.layout import thesis_case

__all__ = ['EvalSpec', 'evaluate', 'POSITIONS', 'COMFORT_POINTS', 'TARGETS',
           'passive_run', 'passive_reference', 'reference_statistics', 'criteria_margin',
           'secondary_stroke_m', 'RUN_IN_S', 'limit_cycle_check', 'KICK_S', 'KICK_OVERDRIVE',
           'REST_S', 'SETTLE_S', 'KICKS', 'KICK_GAINS', 'KICK_SUSTAIN', 'kick_gains']

# where the deflection of a comfort point is read
_CP_DEFL = {'B1_C': ('defl_b1_centre',), 'C_C': ('defl_b1_centre', 'defl_b2_centre'),
            'B2_C': ('defl_b2_centre',), 'B1_R': ('defl_airspring_b1_right',),
            'B1_L': ('defl_airspring_b1_left',)}
#: targets: Wz ratio at the actuator positions, at the comfort points, deflection ratio
TARGETS = dict(wz_ratio_positions=0.80, wz_ratio_comfort_points=0.85, deflection_ratio=1.0)
#: The kicks of :func:`limit_cycle_check`: seconds of track per kick, how far past the force
#: limit the unlimited loop would go (each stretch kicks three times, harder each time: which
#: kick reaches a limit cycle depends on the pattern of forces it leaves behind, and no one
#: size reaches them all), seconds of rest after each, of which the first SETTLE_S are left
#: to the decay (the slowest closed-loop modes, the skyhook's leaky integrators at 0.05-0.1
#: Hz, have time constants of 2-3 s, but at a few kN from 2 s on they are far from both
#: limits).
KICK_S, KICK_OVERDRIVE, REST_S, SETTLE_S = 2.0, (2.0, 3.0, 5.0), 4.0, 2.0
#: Stretches of track per run, ending at 1/KICKS, 2/KICKS, ... of the run: like the sizes,
#: several stretches leave several patterns of forces, and a cycle is reached from few.
KICKS = 3
#: Gains on the controller's force under which the kicks run: as designed, and a quarter
#: higher (a gain margin against limit cycles: a real actuator's force gain varies by that
#: much, and a design at the edge of a cycle on some tracks meets it on others).
KICK_GAINS = (1.0, 1.25)
#: A limit cycle sustains itself: the rms force of the last second of a rest is at least
#: this share of the second before's. A stable loop's response dies out: its slowest
#: closed-loop modes (the skyhook's leaky integrators at 0.05-0.1 Hz, time constants of 2-3
#: s) lose a third or more of their amplitude per second. A lightly damped loop (Scenario
#: 1, no passive dampers) kicked many times the track's size can still be ringing down at
#: a limit after SETTLE_S of rest: that is no cycle.
KICK_SUSTAIN = 0.9
SCENARIOS = {'parallel': 'passive', '1': 'scenario1', 'scenario1': 'scenario1'}


def kick_gains(gains) -> tuple[float, ...]:
    """``gains`` as a tuple of floats, or ValueError unless they are positive and finite
    (one at least)."""
    try:
        out = tuple(float(g) for g in gains)
    except (TypeError, ValueError):
        out = ()
    if not out or not all(np.isfinite(g) and g > 0 for g in out):
        raise ValueError(f'kick_gains must be positive finite numbers, got {gains!r}')
    return out


@dataclass(frozen=True)
class EvalSpec:
    """One evaluation run: track, speed, vehicle, actuator and sensor models."""
    speed_kmh: float = 200.0
    spectrum: str = 'erri-high'
    seed: int = 1
    length_m: float = 2000.0
    irregularity_factor: float = 1.0
    payload: str = 'empty'
    scenario: str = 'parallel'
    track_file: str | None = None
    radius_m: float | None = None
    cant_m: float = 0.0
    fidelity: str = 'default'
    actuator: ActuatorModel = field(default_factory=ActuatorModel)
    noise: SensorNoise | None = field(default_factory=SensorNoise)
    noise_seed: int = 7
    #: simulated before t = 0 on the same track (active and passive alike), not evaluated
    run_in_s: float = RUN_IN_S
    #: the gains on the controller's force under which the kicks run (:data:`KICK_GAINS`;
    #: a tuner asks for more margin than the acceptance check: TUNE_KICK_GAINS of tuning)
    kick_gains: tuple = KICK_GAINS

    def __post_init__(self):
        if self.scenario not in SCENARIOS:
            raise ValueError(f"scenario must be 'parallel' or '1', got {self.scenario!r}")
        object.__setattr__(self, 'kick_gains', kick_gains(self.kick_gains))
        if not (np.isfinite(self.speed_kmh) and self.speed_kmh > 0):
            raise ValueError(f'speed_kmh must be positive, got {self.speed_kmh!r}')
        run_in_samples(self.run_in_s, 1.0)

    @classmethod
    def for_case(cls, case: int, **kw) -> 'EvalSpec':
        """The run of thesis case ``case`` (1-5: speed, track quality, payload, curve);
        ``kw`` overrides any field."""
        c = thesis_case(case)
        base = dict(speed_kmh=c['speed_kmh'], irregularity_factor=c['irregularity_factor'],
                    payload='full' if c['payload'] == 'full' else 'empty',
                    radius_m=c['radius_m'], cant_m=c['cant_m'])
        base.update(kw)
        return cls(**base)


def _vehicle(fidelity, scenario, payload, speed_kmh, cache=None):
    """The vehicle model (in memory per process, and through the on-disk ``cache``)."""
    return _vehicle_in(fidelity, scenario, payload, float(speed_kmh), resolve_cache(cache))


@functools.lru_cache(maxsize=16)
def _vehicle_in(fidelity, scenario, payload, speed_kmh, store):
    return cached_vehicle_model(store, fidelity=fidelity, scenario=scenario, payload=payload,
                                speed_kmh=speed_kmh, form='eq43')


def _outputs_of_interest(model) -> list[str]:
    names = ([f'acc_{p}' for p in POSITIONS] + [f'defl_{p}' for p in POSITIONS] +
             [f'acc_z_{c}' for c in COMFORT_POINTS] + [f'acc_y_{c}' for c in COMFORT_POINTS] +
             ['defl_b1_centre', 'defl_b2_centre', 'defl_airspring_b1_right',
              'defl_airspring_b1_left', 'defl_airspring_b2_right', 'defl_airspring_b2_left',
              'roll_b1', 'roll_b2'] + [f'vel_act_{p}' for p in POSITIONS])
    return [n for n in names if n in model.output_names]


def _track_args(spec: EvalSpec, axle_x, fs_hz: float) -> tuple:
    return (spec.spectrum, spec.seed, spec.length_m, spec.irregularity_factor, spec.track_file,
            spec.speed_kmh, spec.radius_m, spec.cant_m, tuple(axle_x), fs_hz, spec.run_in_s)


@functools.lru_cache(maxsize=8)
def _passive_cached(spec: EvalSpec, fs_hz: float):
    return _passive_signals(spec, fs_hz, None)


def _passive_signals(spec: EvalSpec, fs_hz: float, cache) -> dict[str, np.ndarray]:
    model = _vehicle(spec.fidelity, 'passive', spec.payload, spec.speed_kmh, cache)
    t, W, names = cached_run_inputs(cache, *_track_args(spec, model.meta['axle_x_m'], fs_hz))
    outs = _outputs_of_interest(model)
    res = simulate(cached_discretize(cache, model, 1.0 / fs_hz), w=W, outputs=outs)
    k0 = run_in_samples(spec.run_in_s, fs_hz)
    return {n: res.y[k0:, i] for i, n in enumerate(res.output_names)}


def passive_run(spec: EvalSpec, fs_hz: float = 1000.0) -> dict[str, np.ndarray]:
    """Signals of the passive reference vehicle on ``spec``'s track (cached in memory),
    from t = 0: the run-in before it is simulated and dropped."""
    return _passive_cached(spec, float(fs_hz))


@functools.lru_cache(maxsize=16)
def _passive_statistics(spec: EvalSpec, fs_hz: float) -> tuple:
    return tuple(reference_statistics(passive_run(spec, fs_hz), fs_hz).items())


def passive_reference(spec: EvalSpec, fs_hz: float = 1000.0, cache=None) -> dict[str, float]:
    """What the table needs of the passive vehicle on ``spec``'s track at ``fs_hz``
    (:func:`reference_statistics` of :func:`passive_run`), through the on-disk ``cache``
    (:func:`rail_core.sim.cache.resolve_cache`) when one is given."""
    store = resolve_cache(cache)
    if store is None:
        return dict(_passive_statistics(spec, float(fs_hz)))
    model = _vehicle(spec.fidelity, 'passive', spec.payload, spec.speed_kmh, store)
    args = _track_args(spec, model.meta['axle_x_m'], float(fs_hz))
    source = file_digest(spec.track_file) if spec.track_file else None
    key = content_key('passive_reference', model, args[:4], source, args[5:],
                      _outputs_of_interest(model))

    def compute():
        stats = reference_statistics(_passive_signals(spec, float(fs_hz), store), fs_hz)
        return dict(values=np.array(list(stats.values()))), dict(names=list(stats))

    info, arr = store.get_or_compute('passive_reference', key, compute)
    return dict(zip(info['names'], (float(v) for v in arr['values'])))


def reference_statistics(signals: dict[str, np.ndarray], fs: float) -> dict[str, float]:
    """The figures of a run the table compares: ride index Wz (``'wz:<signal>'``, lateral
    ``'wzy:<signal>'``) of the accelerations and the largest |deflection| (``'max:<signal>'``)
    at the actuator positions and comfort points."""
    stats = {}
    for p in POSITIONS:
        stats[f'wz:acc_{p}'] = ride_index_wz(signals[f'acc_{p}'], fs, 'z')
        stats[f'max:defl_{p}'] = float(np.abs(signals[f'defl_{p}']).max())
    for c in COMFORT_POINTS:
        stats[f'wz:acc_z_{c}'] = ride_index_wz(signals[f'acc_z_{c}'], fs, 'z')
        stats[f'wzy:acc_y_{c}'] = ride_index_wz(signals[f'acc_y_{c}'], fs, 'y')
        for d in _CP_DEFL[c]:
            stats[f'max:{d}'] = float(np.abs(signals[d]).max())
    return {k: float(v) for k, v in stats.items()}


def active_plant(spec: EvalSpec, controller: Controller, cache=None) -> NamedStateSpace:
    """Continuous truth plant from force commands (actuator lag) with noise inputs (the
    vehicle model through the on-disk ``cache`` when one is given)."""
    vehicle = _vehicle(spec.fidelity, SCENARIOS[spec.scenario], spec.payload, spec.speed_kmh,
                       cache)
    plant = with_actuator_dynamics(vehicle, spec.actuator)
    measured = [n for n in controller.input_names if n in plant.output_names]
    if spec.noise is not None:
        plant = with_sensor_noise(plant, measured)
    return plant


def _noise(spec: EvalSpec, names, n_samples) -> np.ndarray:
    rng = np.random.default_rng(spec.noise_seed)
    std = np.array([spec.noise.std_of(n) for n in names])
    return rng.normal(size=(n_samples, len(names))) * std


def evaluate(controller: Controller, spec: EvalSpec | None = None, *,
             progress=None, keep_signals: bool = False, cache=None) -> dict:
    """Active run of ``controller`` on the full model against the passive reference.

    The truth plant (:func:`active_plant`: full vehicle, actuator model, sensor noise) in
    closed loop with ``controller`` at its rate, on the track of ``spec``; the passive
    vehicle on the same track is the reference (:func:`passive_run`).  The force and rate
    limits (the smaller of the actuator's and the controller's) are applied at every
    sample (the compiled limited loop: the linear closed loop where none is reached).

    Parameters
    ----------
    controller : Controller
        A speed-scheduled one runs its design for ``spec.speed_kmh``
        (:meth:`Controller.at_speed`).
        Its inputs are measured outputs of the plant or, for a perfect-knowledge bound,
        track inputs (fed from the generated track).
    spec : EvalSpec, optional
        The run (default ``EvalSpec()``: 200 km/h, ERRI high, 2 km, seed 1).
    progress : callable, optional
        Called with a short text at each stage.
    keep_signals : bool
        Add ``signals = {'active': {...}, 'passive': {...}, 'forces': U, 'fs_hz': fs}``
        (arrays, not JSON-able) for plots and diagnosis.
    cache : bool, path or DiskCache, optional
        On-disk cache of the passive reference, the track inputs and the discretised
        plant (:mod:`rail_core.sim.cache`; ``True``: the default directory).  The numbers
        are the same with and without it.

    Returns
    -------
    dict
        JSON-able: ``positions`` (per actuator position and comfort point: Wz active,
        passive and ratio, max deflections and their ratio; lateral Wz ratio at the comfort
        points), force and power statistics, ``criteria`` (:func:`criteria_margin`),
        ``limits_applied``, ``saturated_samples``, ``kick`` (:func:`limit_cycle_check`)
        and its ``limit_cycle``, ``spec``, ``controller``, ``notes``.

    Raises
    ------
    ValueError
        A controller input is neither a plant output nor a track input, the closed loop is
        unstable on the full model, or a controller reading track inputs reaches the limits
        (the step-by-step run does not feed them).

    See Also
    --------
    criteria_margin : the targets and their margins.
    rail_core.control.tuning.tune : a search on these criteria.

    Examples
    --------
    The passive vehicle against itself (ratios 1 to rounding)::

        from rail_core.control.controller_file import zero_controller
        r = evaluate(zero_controller(), EvalSpec(length_m=500.0))
        r['positions']['front_right']['wz_ratio']      # 1.0000000000003
    """
    spec = spec or EvalSpec()
    scheduled_at = None
    if controller.scheduled:
        # a speed-scheduled controller runs the design for the run's speed
        controller, scheduled_at = controller.at_speed(spec.speed_kmh), spec.speed_kmh
    fs = controller.rate_hz
    say = progress or (lambda msg: None)
    say('passive reference')
    ref = passive_reference(spec, fs, cache)
    plant = active_plant(spec, controller, cache)
    measured, preview = _controller_channels(controller, plant)
    t, W, names = cached_run_inputs(cache, *_track_args(spec, plant.meta['axle_x_m'], fs))
    W_track = W
    if spec.noise is not None:
        W = np.hstack([W, _noise(spec, measured, W.shape[0])])
    say('discretising the truth plant')
    dplant = cached_discretize(cache, plant, 1.0 / fs)
    dctrl = _controller_statespace(controller, measured, preview)
    outs = _outputs_of_interest(plant)
    say('closed loop')
    seen = [f'noisy_{n}' for n in measured] if spec.noise is not None else measured
    lim, rlim = min(spec.actuator.force_limit_n, controller.force_limit_n), \
        min(spec.actuator.rate_limit_n_per_s, controller.rate_limit_n_per_s)
    Y, U, limited, n_sat = _closed_loop_run(dplant, dctrl, seen, W, outs, fs, lim, rlim,
                                            bool(preview), say)
    say('kick: does the limited loop come to rest?')
    kick = (limit_cycle_check(dplant, dctrl, seen, W_track, lim, rlim, spec.kick_gains)
            if not preview else
            dict(limit_cycle=0.0, note='a controller fed track inputs runs linear: no kick'))
    k0 = run_in_samples(spec.run_in_s, fs)          # the run-in: simulated, not evaluated
    t, Y, U = t[k0:], Y[k0:], U[k0:]
    act = {n: Y[:, i] for i, n in enumerate(outs)}
    positions = _positions_table(reference_statistics(act, fs), ref, secondary_stroke_m())
    P = U * np.column_stack([act[f'vel_act_{p}'] for p in POSITIONS])
    result = dict(
        controller=dict(method=controller.provenance.get('method'),
                        rate_hz=controller.rate_hz, states=controller.n_states,
                        scheduled_at_kmh=scheduled_at,
                        anti_windup=controller.has_anti_windup),
        spec=dataclasses.asdict(spec), plant_states=plant.n_states,
        design_model_states=controller.provenance.get('design_model_states'),
        positions=positions,
        max_force_n=float(np.abs(U).max()), rms_force_n=float(np.sqrt(np.mean(U ** 2))),
        mean_power_w=float(np.mean(np.abs(P))), max_power_w=float(np.abs(P).max()),
        mean_net_power_w=float(np.mean(P.sum(axis=1))),
        force_limit_n=lim, limits_applied=limited, saturated_samples=n_sat,
        duration_s=float(t[-1] - t[0] + 1 / fs), kick=kick,
        limit_cycle=float(kick['limit_cycle']))
    result['criteria'] = criteria_margin(result)
    if keep_signals:
        result['signals'] = dict(active=act, passive=passive_run(spec, fs), forces=U, fs_hz=fs)
    result['notes'] = [
        "Truth plant: our full vehicle model (MBV1 extended), not the thesis's coach.",
        f"Track: generated {spec.spectrum} (seed {spec.seed}) unless a file was given.",
        'Passive reference: the original passive vehicle on the same track and seed.',
        run_in_note(spec.run_in_s, spec.speed_kmh / 3.6) + ' (active and passive alike).',
        f'Stroke share: largest deflection / the secondary vertical stroke to the bump stop '
        f'({secondary_stroke_m() * 1e3:.0f} mm per side, vehicle_default.toml).']
    return result


def _closed_loop_run(dplant, dctrl, seen, W, outs, fs, lim, rlim, preview: bool, say):
    """``(Y, U, limited, n_saturated)``: the outputs ``outs`` and the forces of the closed
    loop at ``fs`` with the force limit ``lim`` and the rate limit ``rlim`` applied.

    The limited loop (:func:`simulate_limited`, compiled) is the run: where no limit is
    reached it is the linear closed loop itself (the clip changes nothing), so a separate
    linear run first would only be repeated. A controller fed track inputs (a perfect-
    knowledge bound) runs linear, and is refused where that run exceeds a limit."""
    cl = closed_loop(dplant, dctrl, seen)
    rho = float(np.max(np.abs(np.linalg.eigvals(cl.A))))
    if rho >= 1.0:
        raise ValueError(f'the closed loop is unstable on the full model (spectral radius '
                         f'{rho:.6f} >= 1 at {fs:g} Hz): the controller cannot be evaluated')
    if not preview:
        Y, U, n_sat = simulate_limited(dplant, dctrl, seen, W, lim, rlim, outs)
        if n_sat:
            say(f'limits reached in {n_sat} samples: force and rate limits applied')
        return Y, U, n_sat > 0, n_sat
    res = simulate(cl, w=W, outputs=outs + list(dplant.input_names))
    Y = res.y[:, :len(outs)]
    U = res.y[:, len(outs):]
    if np.abs(U).max() > lim or np.abs(np.diff(U, axis=0)).max() * fs > rlim:
        raise ValueError('the linear run exceeds the force/rate limits and the step-by-step '
                         'limited simulation does not feed track inputs to a controller')
    return Y, U, False, 0


def limit_cycle_check(dplant: NamedStateSpace, dcontroller: NamedStateSpace, measured,
                      W_track: np.ndarray, limit: float, rate_limit: float,
                      gains=KICK_GAINS) -> dict:
    """Kick the limited closed loop hard, then let it rest: does it come to rest?

    From each of :data:`KICKS` stretches of the track disturbances ``W_track`` (rows of the
    plant's track inputs; its further disturbances, the sensor noise, stay zero), of
    :data:`KICK_S` each and ending at ``1/KICKS, 2/KICKS, ..., 1`` of the run, the loop is
    kicked from rest once per size of :data:`KICK_OVERDRIVE` (the stretch scaled so that
    the unlimited loop's largest force is that many times ``limit``), each kick followed by
    :data:`REST_S` of no input at all, with the force limit ``limit`` and the rate limit
    ``rate_limit`` (N/s) applied at every sample.  The kicks of a stretch run one after the
    other in one simulation: a loop that came to rest starts the next one nearly at rest
    (its slowest modes still decaying), a loop in a limit cycle is caught by the first.
    All of it once per gain of ``gains`` on the controller's force (:func:`_with_gain`; the
    limits stay).

    Returns ``limit_cycle``: the largest share, over the kicks, of the samples after
    :data:`SETTLE_S` of rest at which a limit is active, where the oscillation sustains
    itself (``sustain``, the rms force of the second half of those samples over the
    first's, at least :data:`KICK_SUSTAIN`; a response dying out counts 0) (0: the loop came
    to rest every time; a sustained oscillation at the limits gives about 1), with that
    kick's ``gain``, ``sustain``, ``at_limit`` (the share whether sustained or not),
    ``tail_rms_force_n`` (over the same samples), ``kick_scale`` (the factor on the track)
    and ``kick_max_force_n``; ``kicks``, how many there were, and ``limit_cycle_by_gain``,
    the largest share per gain (``{gain: share}``); ``spectral_radius_by_gain``, the
    spectral radius of the LINEAR closed loop under each gain whose kicks cycled (>= 1:
    that gain is past the loop's gain margin, and what the kicks find there is that
    instability held by the limits, not a cycle of the limits themselves).
    """
    fs = 1.0 / dplant.dt
    nk, nr, ns = (int(round(v * fs)) for v in (KICK_S, REST_S, SETTLE_S))
    W_track = np.asarray(W_track, dtype=float)
    n = W_track.shape[0]
    ends = sorted({max(n * j // KICKS, nk) for j in range(1, KICKS + 1)})
    kicks, rho = [], {}
    for g in kick_gains(gains):
        dc = dcontroller if g == 1.0 else _with_gain(dcontroller, g)
        mine = [dict(k, gain=g) for e in ends
                for k in _kicks(dplant, dc, measured, W_track[e - nk:e], nk, nr, ns,
                                limit, rate_limit)]
        if max(k['limit_cycle'] for k in mine) > 0:
            # only where the kicks cycled: is it the linear loop's own instability?
            rho[g] = float(np.max(np.abs(np.linalg.eigvals(
                closed_loop(dplant, dc, measured).A))))
        kicks += mine
    # the worst kick; of equal shares the one at the lowest gain (a cycle as designed first),
    # then the one longest at a limit
    worst = max(kicks, key=lambda k: (k['limit_cycle'], -k['gain'], k['at_limit'],
                                      k['tail_rms_force_n']))
    by_gain = {g: max(k['limit_cycle'] for k in kicks if k['gain'] == g)
               for g in kick_gains(gains)}
    return dict(worst, kicks=len(kicks), limit_cycle_by_gain=by_gain,
                spectral_radius_by_gain=rho)


def _with_gain(dcontroller: NamedStateSpace, g: float) -> NamedStateSpace:
    """The controller with its force ``g`` times larger: an actuator of gain ``g`` behind
    the controller as designed.  Its output matrices scale by ``g``; its anti-windup by
    ``1/g``, so that its state learns the applied force in its own units (the applied over
    ``g``) as the design's does."""
    meta = dict(dcontroller.meta)
    if meta.get('anti_windup') is not None:
        meta['anti_windup'] = np.asarray(meta['anti_windup'], dtype=float) / g
    return dcontroller.with_(C=dcontroller.C * g, D=dcontroller.D * g, M=dcontroller.M * g,
                             meta=meta)


def _kicks(dplant, dcontroller, measured, seg, nk, nr, ns, limit, rate_limit) -> list[dict]:
    """The kicks of :func:`limit_cycle_check` from the track rows ``seg``, one per size."""
    n_one = nk + nr
    one = np.zeros((nk, dplant.n_disturbances))
    one[:len(seg), :seg.shape[1]] = seg
    _, U_lin, _ = simulate_limited(dplant, dcontroller, measured, one, np.inf, np.inf,
                                   measured[:1])
    peak = float(np.abs(U_lin).max())
    if not np.isfinite(peak):
        raise ValueError('the kick of the limit-cycle check diverged in the unlimited loop')
    if peak == 0.0:      # a controller that never pushes cannot be kicked into its limits
        return [dict(limit_cycle=0.0, at_limit=0.0, tail_rms_force_n=0.0, sustain=0.0,
                     kick_scale=0.0, kick_max_force_n=0.0)]
    scales = [od * limit / peak for od in KICK_OVERDRIVE]
    rows = np.zeros((n_one * len(scales), dplant.n_disturbances))
    for i, sc in enumerate(scales):
        rows[i * n_one:i * n_one + nk] = sc * one
    _, U, _ = simulate_limited(dplant, dcontroller, measured, rows, limit, rate_limit,
                               measured[:1])
    du = np.abs(np.diff(U, axis=0, prepend=0.0))
    out = []
    half = (nr - ns) // 2
    for i, sc in enumerate(scales):
        tail = slice(i * n_one + nk + ns, (i + 1) * n_one)
        Ut = U[tail]
        # a limit is active where the force is at it or its step is the rate limit's (to the
        # rounding of the clip: exact equality in the kernel, 1e-9 relative here)
        at_force = (np.abs(Ut) >= limit * (1.0 - 1e-12)).any(axis=1)
        at_rate = (du[tail] >= rate_limit * dplant.dt * (1.0 - 1e-9)).any(axis=1)
        # sustained or dying out: the rms force of the tail's second half over its first's
        first = float(np.sqrt(np.mean(Ut[:half] ** 2)))
        second = float(np.sqrt(np.mean(Ut[half:] ** 2)))
        sustain = second / first if first > 0 else 0.0
        at_limit = float(np.mean(at_force | at_rate))
        out.append(dict(limit_cycle=at_limit if sustain >= KICK_SUSTAIN else 0.0,
                        at_limit=at_limit, tail_rms_force_n=float(np.sqrt(np.mean(Ut ** 2))),
                        sustain=sustain, kick_scale=float(sc),
                        kick_max_force_n=float(np.abs(U[i * n_one:i * n_one + nk]).max())))
    return out


def _controller_channels(controller: Controller, plant: NamedStateSpace):
    """``(measured, preview)``: the controller inputs that are plant outputs, and those
    that are track inputs (perfect feed-forward bounds: fed as controller disturbances)."""
    measured = [n for n in controller.input_names if n in plant.output_names]
    preview = [n for n in controller.input_names
               if n not in plant.output_names and n in plant.disturbance_names]
    missing = [n for n in controller.input_names if n not in measured and n not in preview]
    if missing:
        raise ValueError(f'controller inputs {missing} are neither outputs nor track inputs '
                         f'of the vehicle model')
    return measured, preview


def _controller_statespace(controller: Controller, measured, preview) -> NamedStateSpace:
    """The controller as a discrete model, its track-input channels as disturbances."""
    if not preview:
        return controller.as_statespace()
    im = [controller.input_names.index(n) for n in measured]
    ip = [controller.input_names.index(n) for n in preview]
    return NamedStateSpace.build(controller.Ac, controller.Bc[:, im], controller.Bc[:, ip],
                                 controller.Cc, controller.Dc[:, im], controller.Dc[:, ip],
                                 input_names=measured, disturbance_names=preview,
                                 output_names=controller.output_names, dt=controller.dt)


@functools.lru_cache(maxsize=1)
def secondary_stroke_m() -> float:
    """The secondary vertical stroke to the bump stop, per side (m), of the default vehicle
    (``secondary.air_spring_bump_stop_stroke`` of vehicle_default.toml), read once per
    process: every evaluated run asks for it."""
    return float(load_parameters()['secondary.air_spring_bump_stop_stroke'])


def _positions_table(act: dict, ref: dict, stroke_m: float) -> dict:
    """Wz and max deflection, active against passive (:func:`reference_statistics` of
    each), per actuator position and comfort point (Table 9.2 layout); ``stroke_share`` is
    the active run's largest deflection as a share of the stroke ``stroke_m``
    (``stroke_share_passive`` the passive run's)."""
    positions = {}
    for p in POSITIONS:
        wa, wp = act[f'wz:acc_{p}'], ref[f'wz:acc_{p}']
        da, dp = act[f'max:defl_{p}'], ref[f'max:defl_{p}']
        positions[p] = dict(wz_active=wa, wz_passive=wp, wz_ratio=wa / wp,
                            defl_max_active_m=da, defl_max_passive_m=dp,
                            deflection_ratio=da / dp, stroke_share=da / stroke_m,
                            stroke_share_passive=dp / stroke_m, kind='actuator position')
    for c in COMFORT_POINTS:
        wa, wp = act[f'wz:acc_z_{c}'], ref[f'wz:acc_z_{c}']
        ya, yp = act[f'wzy:acc_y_{c}'], ref[f'wzy:acc_y_{c}']
        da = max(act[f'max:{d}'] for d in _CP_DEFL[c])
        dp = max(ref[f'max:{d}'] for d in _CP_DEFL[c])
        positions[c] = dict(wz_active=wa, wz_passive=wp, wz_ratio=wa / wp,
                            wz_y_ratio=ya / yp, defl_max_active_m=da, defl_max_passive_m=dp,
                            deflection_ratio=da / dp, stroke_share=da / stroke_m,
                            stroke_share_passive=dp / stroke_m, kind='comfort point')
    return positions


def criteria_margin(result: dict) -> dict:
    """The :data:`TARGETS`, the force limit and no limit cycle after the kick (a
    ``limit_cycle`` share of 0; a result without one counts as 0), and how far each is met.

    ``margins`` holds, per criterion, the worst value minus its target (<= 0: met);
    ``all_met`` is True when every margin is.
    """
    pos = result['positions']
    wz_pos = max(pos[p]['wz_ratio'] for p in POSITIONS)
    wz_cp = max(pos[c]['wz_ratio'] for c in COMFORT_POINTS)
    defl = max(v['deflection_ratio'] for v in pos.values())
    force = result['max_force_n'] / result['force_limit_n']
    cycle = float(result.get('limit_cycle', 0.0))
    margins = dict(wz_positions=wz_pos - TARGETS['wz_ratio_positions'],
                   wz_comfort_points=wz_cp - TARGETS['wz_ratio_comfort_points'],
                   deflection=defl - TARGETS['deflection_ratio'], force=force - 1.0,
                   limit_cycle=cycle)
    return dict(max_wz_ratio_positions=wz_pos, max_wz_ratio_comfort_points=wz_cp,
                max_deflection_ratio=defl, force_utilisation=force, limit_cycle=cycle,
                margins=margins, all_met=bool(all(v <= 0 for v in margins.values())))

