"""ROS-free numerical core of the active car-body suspension stack.

Modules (one job each):

- :mod:`rail_core.statespace` -- :class:`NamedStateSpace`, the state-space model with
  named states, inputs, disturbances and outputs that every other part passes along.
- :mod:`rail_core.model.parameters` -- the vehicle parameter file (value, unit, source).
- :mod:`rail_core.model.multibody` -- rigid/flexible bodies and force elements, assembled into
  mass, damping and stiffness matrices and first-order internal states.
- :mod:`rail_core.model.vehicle` -- the railway vehicle built from those elements.
- :mod:`rail_core.model.modes` -- modal analysis and static deflection.
- :mod:`rail_core.cli` -- the ``rail`` command line.
"""

__version__ = '0.1.0'
