"""Simulation (thesis Chapter 5).

- :mod:`~rail_core.sim.simulation` -- exact discretisation, the fast open-loop run plan
  and the closed loop of a discrete plant and controller.
- :mod:`~rail_core.sim.limited` -- the closed loop with the command's force and rate
  limits, sample by sample (compiled, on the plant's real modal form where it exists).
- :mod:`~rail_core.sim.cases` -- the thesis's passive run cases and the Appendix D tables.
- :mod:`~rail_core.sim.requirements` -- actuator force and power requirements (5.2).
"""
