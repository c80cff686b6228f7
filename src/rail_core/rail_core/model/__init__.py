"""The vehicle model (thesis Chapters 4 and 6).

- :mod:`~rail_core.model.parameters` -- the vehicle parameter file (value, unit, source).
- :mod:`~rail_core.model.multibody` -- rigid and flexible bodies, force elements, their
  assembly into mass, damping and stiffness matrices and first-order internal states.
- :mod:`~rail_core.model.vehicle` -- the railway vehicle built from those elements.
- :mod:`~rail_core.model.forms` -- the track inputs w in the eq. 4.3 and Appendix B forms.
- :mod:`~rail_core.model.modes` -- modal analysis and static deflection.
- :mod:`~rail_core.model.actuator` -- actuator lag and sensor noise added to a model.
- :mod:`~rail_core.model.validity` -- the frequency band in which the model is
  self-consistent (Chapter 6).
"""
