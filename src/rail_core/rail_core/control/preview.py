"""Preview feed-forward: the trailing wheelsets see the leading wheelset's input later.

Wheelset ``k`` receives the vertical and roll input of wheelset 1 after
``tau_k = (x_1 - x_k) / v`` (vehicle ``meta['wheelset_delays_s']``; 0.046 / 0.342 / 0.388 s
at 200 km/h for our vehicle).  Both designs here use the track model of
:func:`rail_core.control.observer.track_disturbance_model` with ``preview=True``: one pair of ERRI
shaping filters driven by the front wheelset's white noise and a delay line (cascade of
first-order Pade all-pass sections of 10 ms, about 39 sections per channel; a discrete
shift register at 1 kHz would need 388 per channel) carrying that noise to the filters of
wheelsets 2-4.  The delay line is part of the controller state; the H2 criterion of
:mod:`rail_core.control.h2` is minimised on this model, so the state feedback on the delay
line states IS the optimal preview feed-forward, and the Kalman filter estimates the front
wheelset input (and so the coming rear inputs) from the measured signals.

- ``preview`` (realisable): measured signals only (the eight of eq. 4.2).
- ``perfect-ff-bound`` (NOT realisable, an upper bound in the spirit of thesis Section
  9.3.3): the controller additionally reads the true track inputs at the four wheelsets
  (``ws{k}_vert_pos``, ``ws{k}_vert_vel``, ``ws{k}_roll_pos``, ``ws{k}_roll_vel``), i.e. it
  KNOWS the track.  The thesis's own bound (disturbances at the trailing wheelsets set to
  zero) is not a controller; this one is, but needs those channels (:data:`TRACK_CHANNELS`),
  which :func:`rail_core.control.evaluation.evaluate` feeds from the generated track.
"""
from __future__ import annotations

from rail_core.control.controller_file import Controller
from rail_core.control.h2 import design_h2

__all__ = ['TRACK_CHANNELS', 'design_preview', 'design_perfect_ff_bound']

#: the track inputs the perfect-knowledge bound reads (plant disturbance names)
TRACK_CHANNELS = tuple(f'ws{k}_{kind}_{d}' for k in range(1, 5) for kind in ('vert', 'roll')
                       for d in ('pos', 'vel'))

#: options of both preview designs unless given (none beyond
#: :data:`rail_core.control.h2.H2_DEFAULTS`)
PREVIEW_DEFAULTS: dict = {}


def design_preview(options: dict, rate_hz: float) -> Controller:
    """H2 preview controller from the eight measurements (realisable)."""
    return design_h2(dict(PREVIEW_DEFAULTS, **options), rate_hz, preview=True,
                     method='preview',
                     note='H2 on the track model with the wheelset delay line (Pade chain); '
                          'the front wheelset input is estimated by the Kalman filter from '
                          'the measured signals and previewed to the rear')


def design_perfect_ff_bound(options: dict, rate_hz: float) -> Controller:
    """NOT REALISABLE: the preview H2 controller that also reads the true track inputs."""
    c = design_h2(dict(PREVIEW_DEFAULTS, **options), rate_hz, preview=True,
                  extra_measured=TRACK_CHANNELS, method='perfect-ff-bound',
                  note='UPPER BOUND, NOT REALISABLE: reads the true track inputs at every '
                       'wheelset (perfect knowledge of the track, thesis Section 9.3.3)')
    c.provenance.update(bound=True, realisable=False,
                        label='NOT REALISABLE: perfect knowledge of the track inputs')
    return c
