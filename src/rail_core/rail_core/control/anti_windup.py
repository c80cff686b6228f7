"""Anti-windup constructions on a controller file's ``Ec`` (:mod:`.controller_file`).

Where the runtime's force or rate limit cuts the command, ``cut = u_applied - u_asked`` is
fed to the controller's state through ``Ec``.  Two ways of using it:

- **observer** (written by the observer designs themselves): ``Ec`` is the observer's input
  matrix, so the filter predicts with the force that acted.  Its estimate then stays right,
  but the loop at the limits is the state feedback ``u = sat(-K x)``, which a high-gain
  design can hold in a limit cycle.
- **model recovery** (:func:`model_recovery`; the MRAW scheme, with a zero stabiliser, of
  Zaccarian & Teel, *Modern Anti-windup Synthesis*, Princeton 2011): a copy of the
  plant driven by the cut, ``x_aw+ = A_p x_aw + B_p cut``, whose output is taken off the
  measurements the controller reads.  The controller then sees the plant as if every force
  it asked for had acted, and runs linear; the loop is the unlimited one plus the copy's
  response to the cut.  With a stable plant and a copy that is the plant, the loop cannot
  be held at the limits (the linear loop decays, and so does the copy driven by a bounded
  cut); the price is that while a limit acts the controller does not react to what the
  limit did.

The controller keeps its inputs, outputs, limits and provenance: a file made this way runs
on the node unchanged.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from rail_core.control.controller_file import Controller
from rail_core.sim.simulation import discretize
from rail_core.statespace import NamedStateSpace

__all__ = ['model_recovery']


def model_recovery(controller: Controller, plant: NamedStateSpace) -> Controller:
    """``controller`` with model-recovery anti-windup on ``plant`` (module docstring).

    Parameters
    ----------
    controller : Controller
        Unscheduled; its own ``Ec`` is replaced (the controller runs linear).
    plant : NamedStateSpace
        The plant from the controller's outputs (its inputs, by name) to the channels the
        controller reads (among its outputs, by name); continuous (sampled here, ZOH, at the
        controller's rate) or discrete at that rate; stable, strictly proper (a force acting
        at sample ``k`` shows in the measurements from ``k + 1`` on: with an actuator lag).

    Returns
    -------
    Controller
        States ``[x_c; x_aw]``: ``u = Cc x_c + Dc (y - C_p x_aw)``, ``x_c+ = Ac x_c + Bc (y -
        C_p x_aw)``, ``x_aw+ = A_p x_aw + B_p cut``; provenance ``anti_windup`` says so.

    Raises
    ------
    ValueError
        A scheduled controller, a plant without the controller's channels, of another
        rate, unstable, or with feed-through from the forces to the measurements.
    """
    if controller.scheduled:
        raise ValueError('model_recovery takes one design: apply it to each schedule point '
                         'and schedule the results')
    missing = [n for n in controller.output_names if n not in plant.input_names]
    missing += [n for n in controller.input_names if n not in plant.output_names]
    if missing:
        raise ValueError(f'the plant lacks the controller channel(s) {missing}')
    d = plant if plant.is_discrete else discretize(plant, controller.dt)
    if abs(d.dt - controller.dt) > 1e-12 * controller.dt:
        raise ValueError(f'the plant is sampled at {d.dt:g} s, the controller runs at '
                         f'{controller.dt:g} s')
    iu = [list(d.input_names).index(n) for n in controller.output_names]
    iy = d.output_index(list(controller.input_names))
    Ap, Bp, Cp, Dp = d.A, d.B[:, iu], d.C[iy], d.D[np.ix_(iy, iu)]
    if np.any(Dp != 0.0):
        raise ValueError('the plant feeds the forces through to the measurements (D != 0): '
                         'the copy\'s output would depend on the cut it is computing')
    rho = float(np.max(np.abs(np.linalg.eigvals(Ap)))) if Ap.size else 0.0
    if rho >= 1.0:
        raise ValueError(f'the plant is not stable (spectral radius {rho:.6f} >= 1 at the '
                         f'controller rate): model recovery needs a stable plant')
    n, q, nu = controller.n_states, Ap.shape[0], len(controller.output_names)
    Ac = np.block([[controller.Ac, -controller.Bc @ Cp], [np.zeros((q, n)), Ap]])
    Bc = np.vstack([controller.Bc, np.zeros((q, controller.Bc.shape[1]))])
    Cc = np.hstack([controller.Cc, -controller.Dc @ Cp])
    Ec = np.vstack([np.zeros((n, nu)), Bp])
    prov = dict(controller.provenance,
                anti_windup=dict(kind='model recovery', plant_states=q,
                                 plant_spectral_radius=rho))
    return dataclasses.replace(controller, Ac=Ac, Bc=Bc, Cc=Cc, provenance=prov, Ec=Ec)
