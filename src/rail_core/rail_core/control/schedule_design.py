"""A speed schedule designed from a recipe: one design per speed point, as one file.

A schedule recipe is a ``rail design --weights`` file whose object holds ``schedule``, a
mapping from speed points (km/h, as JSON keys) to that point's options, beside the options
every point shares and an optional ``default_kmh`` (the design run while no speed is
known; :func:`rail_core.control.controller_file.scheduled_controller`)::

    {"scenario": "1", "deflection": 0.9,
     "schedule": {"80": {"state_noise": 0.001}, "200": {}},
     "default_kmh": 200}

A point's options are the shared ones updated by its own.  Where the method designs at a
speed (an option ``speed_kmh``) the point's speed is set, and a point that names another
is refused.  The designs are independent, so they run as one sweep
(:class:`rail_core.control.sweep.Executor`: serially, or on a Dask cluster), and the
schedule keeps the recipe in its provenance (``schedule_recipe``) to be designed again.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

from rail_core.control.controller_file import Controller, scheduled_controller
from rail_core.control.registry import check_options, get_method
from rail_core.control.sweep import Call, Executor, Progress

__all__ = ['ScheduleRecipe', 'is_schedule_recipe', 'schedule_recipe', 'design_point',
           'design_schedule']

#: the keys of a recipe that are not method options
RECIPE_KEYS = ('schedule', 'default_kmh')


@dataclass(frozen=True)
class ScheduleRecipe:
    """``points``: ``(speed_kmh, options)`` pairs in increasing speed, each point's full
    options; ``default_kmh``: the design run while no speed is known (None: the highest);
    ``source``: the recipe as given (kept in the schedule's provenance)."""
    method: str
    points: tuple[tuple[float, dict], ...]
    default_kmh: float | None
    source: dict

    @property
    def speeds_kmh(self) -> tuple[float, ...]:
        return tuple(v for v, _ in self.points)


def is_schedule_recipe(options: Mapping) -> bool:
    """Whether a ``--weights`` object is a schedule recipe (holds ``schedule``)."""
    return isinstance(options, Mapping) and 'schedule' in options


def _speed(text, where: str, what: str = 'a speed point') -> float:
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise ValueError(f'{where}: {what} must be a number of km/h, got {text!r}') from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f'{where}: {what} must be a positive number of km/h, got {text!r}')
    return v


def schedule_recipe(method: str, options: Mapping) -> ScheduleRecipe:
    """The checked recipe of ``options`` for design method ``method``: ValueError naming
    the point and the key that is wrong."""
    m = get_method(method)
    options = dict(options)
    points = options.get('schedule')
    if not isinstance(points, Mapping):
        raise ValueError(f'schedule must be an object of speed points (km/h) and their '
                         f'options, got {points!r}')
    if len(points) < 2:
        raise ValueError(f'schedule needs two or more speed points, got {len(points)}')
    shared = {k: v for k, v in options.items() if k not in RECIPE_KEYS}
    default = options.get('default_kmh')
    if default is not None:
        if isinstance(default, bool):
            raise ValueError(f'default_kmh must be a number of km/h, got {default!r}')
        default = _speed(default, 'default_kmh', 'the speed of the default design')
    out = {}
    for key, own in points.items():
        v = _speed(key, f'schedule point {key!r}')
        if v in out:
            raise ValueError(f'schedule point {key!r}: {v:g} km/h is given twice')
        if not isinstance(own, Mapping):
            raise ValueError(f'schedule point {key!r}: its options must be an object, got '
                             f'{own!r}')
        opts = dict(shared, **own)
        if 'speed_kmh' in m.options:
            if 'speed_kmh' in opts and (isinstance(opts['speed_kmh'], bool) or
                                        opts['speed_kmh'] != v):
                raise ValueError(f'schedule point {key!r} sets speed_kmh '
                                 f'{opts["speed_kmh"]!r}: a point is designed at its own '
                                 f'speed')
            opts['speed_kmh'] = v
        try:
            check_options(m, opts)
        except ValueError as exc:
            raise ValueError(f'schedule point {key!r}: {exc}') from None
        out[v] = opts
    return ScheduleRecipe(method, tuple(sorted(out.items())), default, options)


def design_point(method: str, options: dict, rate_hz: float) -> Controller:
    """One design of a schedule (a module-level function: a worker imports it)."""
    ctrl = get_method(method).design(options, rate_hz)
    ctrl.provenance.setdefault('method', method)
    return ctrl


def design_schedule(recipe: ScheduleRecipe, rate_hz: float = 1000.0,
                    executor: Executor | None = None,
                    progress: Progress | None = None) -> Controller:
    """The scheduled controller of ``recipe``: its designs run on ``executor`` (serially in
    this process without one), ``progress`` advancing as each finishes."""
    calls = [Call(design_point, (recipe.method, opts, float(rate_hz)), label=f'{v:g} km/h')
             for v, opts in recipe.points]
    ex = executor or Executor()
    designs = ex.map(calls, progress)
    return scheduled_controller(dict(zip(recipe.speeds_kmh, designs)), recipe.default_kmh,
                                method=recipe.method, schedule_recipe=recipe.source)
