"""The controller design methods behind ``rail design`` and ``rail tune``, as one table.

A design method is a function ``design(options: dict, rate_hz: float) -> Controller`` that
uses measured signals only (the eight outputs of thesis eq. 4.2, plus the track preview
channel where the method says so).  Methods marked ``bound=True`` are not realisable (e.g.
perfect feed-forward, Section 9.3.3) and are labelled so wherever they are reported.

The table :data:`METHODS` names every method; the design modules know nothing of it.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from types import MappingProxyType
from typing import Callable, Mapping

from rail_core.control.controller_file import Controller
from rail_core.control.h2 import design_h2
from rail_core.control.lq import design_lq_kalman, design_lq_thesis
from rail_core.control.preview import design_perfect_ff_bound, design_preview
from rail_core.control.skyhook import design_skyhook_from_options

__all__ = ['DesignMethod', 'METHODS', 'get_method', 'method_names']


@dataclass(frozen=True)
class DesignMethod:
    """One row of the table: a design method under its ``rail design --method`` name.

    Attributes
    ----------
    name : str
        The name ``rail design --method`` takes.
    design : callable
        ``design(options: dict, rate_hz: float) -> Controller``.
    description : str
        One line on what the method does.
    bound : bool
        True for an upper bound that no controller can realise; ``rail design`` marks its
        file and output so.
    """
    name: str
    design: Callable[[dict, float], Controller]
    description: str
    bound: bool = False


_TABLE = (
    DesignMethod('skyhook', design_skyhook_from_options,
                 'modal skyhook (bounce, pitch, roll, warp) with high-pass, damper '
                 'cancellation and a bending band-pass; measured signals only'),
    DesignMethod('lq-thesis', design_lq_thesis,
                 'thesis LQ (eq. 9.12-9.13, Table 9.1 weights, delta penalty) on the reduced '
                 'design model; state from a Kalman filter'),
    DesignMethod('lq-thesis-3act', partial(design_lq_thesis, actuators=(0, 1, 2),
                                           method='lq-thesis-3act'),
                 'thesis LQ with the rear-left actuator removed (Section 9.3.1, Table 9.4 '
                 'weights); state from a Kalman filter'),
    DesignMethod('lq-kalman', design_lq_kalman,
                 'thesis LQ criterion on the design model + track shaping filters with a '
                 'Kalman filter on the 8 measurements (realisable)'),
    DesignMethod('h2', design_h2,
                 'H2/LQG: comfort-filtered accelerations, band-pass deflections, force '
                 'penalty; reduced model with actuator lag + track model; Kalman filter on '
                 'the 8 measurements (realisable)'),
    DesignMethod('preview', design_preview,
                 'H2 with preview: front wheelset input estimated from the 8 measurements, '
                 'fed forward to the trailing wheelsets after (x1-xk)/v through a Pade delay '
                 'line in the controller state (realisable)'),
    DesignMethod('perfect-ff-bound', design_perfect_ff_bound,
                 'NOT REALISABLE upper bound: preview H2 that reads the TRUE track inputs at '
                 'every wheelset (thesis Section 9.3.3)', bound=True),
)

#: every design method by name
METHODS: Mapping[str, DesignMethod] = MappingProxyType({m.name: m for m in _TABLE})


def get_method(name: str) -> DesignMethod:
    """The design method registered under ``name``.

    Parameters
    ----------
    name : str
        A ``rail design --method`` name, e.g. ``'skyhook'`` or ``'h2'``.

    Returns
    -------
    DesignMethod
        Call ``get_method(name).design(options, rate_hz)`` for the controller.

    Raises
    ------
    KeyError
        ``name`` is not in the table; the message lists the known names.

    See Also
    --------
    method_names : the names the table holds.

    Examples
    --------
    >>> m = get_method('skyhook')
    >>> m.bound
    False
    >>> m.design({}, 1000.0).n_states
    14
    """
    if name not in METHODS:
        raise KeyError(f'unknown design method {name!r}; known: {sorted(METHODS)}')
    return METHODS[name]


def method_names() -> list[str]:
    """The names of every design method, sorted.

    Returns
    -------
    list of str
        The names :func:`get_method` accepts.

    See Also
    --------
    get_method : a method by name.

    Examples
    --------
    >>> 'lq-kalman' in method_names()
    True
    """
    return sorted(METHODS)
