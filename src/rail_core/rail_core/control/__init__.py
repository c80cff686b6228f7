"""Control design and its evaluation (thesis Chapter 9).

- :mod:`~rail_core.control.controller_file` -- the controller file: a discrete LTI
  controller with its rate, channels, units, limits and provenance.
- :mod:`~rail_core.control.registry` -- the table of design methods behind ``rail design``.
- :mod:`~rail_core.control.lq`, :mod:`~rail_core.control.h2`,
  :mod:`~rail_core.control.preview`, :mod:`~rail_core.control.skyhook` -- the designs.
- :mod:`~rail_core.control.design_model` -- the reduced design model, the track-model
  augmentation, the Kalman filter and the provenance the model-based designs share.
- :mod:`~rail_core.control.observer` -- track disturbance model and Kalman observer.
- :mod:`~rail_core.control.anti_windup` -- the force applied where a limit cuts the
  command, fed back to a controller (model recovery).
- :mod:`~rail_core.control.controller_reduction` -- balanced truncation of a controller
  file (its anti-windup kept, a schedule in one basis).
- :mod:`~rail_core.control.evaluation` -- a controller on the full model against the
  passive vehicle (Table 9.2 criteria).
- :mod:`~rail_core.control.tuning` -- tuning a design's parameters on those criteria.

Importing this package imports none of its modules: the controller node needs only
the controller file.
"""
