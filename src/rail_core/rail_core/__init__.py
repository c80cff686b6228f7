"""ROS-free numerical core of the active car-body suspension stack.

Sub-packages by subject, in layers: a module imports only from its own layer's package
and from lower layers (``tests/test_architecture.py`` holds it so).

==== ==================================== =================================================
0    :mod:`~rail_core.statespace`         :class:`NamedStateSpace`, the state-space model
                                          with named states, inputs, disturbances and
                                          outputs that every other part passes along
0    :mod:`~rail_core.signals`            the signal vocabulary: positions, channels,
                                          units, comfort points, topic names and types
0    :mod:`~rail_core.report`,            tables and JSON for people and scripts; the
     :mod:`~rail_core.plotting`,          figures; the compiled loop kernels
     :mod:`~rail_core.compiled`
1    :mod:`~rail_core.comfort`            comfort filters and ride indices (Chapter 2.3)
1    :mod:`rail_core.model`               the vehicle model (Chapters 4, 6)
2    :mod:`rail_core.track`               track irregularities, layout and the
                                          per-wheelset inputs (Chapters 4.2, 5.1)
3    :mod:`rail_core.sim`                 discretisation, simulation, the thesis cases,
                                          actuator requirements (Chapter 5)
3    :mod:`~rail_core.coupling`           coupling, RGA, decoupling (Chapter 7)
3    :mod:`rail_core.reduction`           model reduction (Chapter 8)
3    :mod:`rail_core.bag`                 recorded runs: MCAP reading and analysis
4    :mod:`rail_core.control`             control design and evaluation (Chapter 9)
5    :mod:`rail_core.cli`                 the ``rail`` command line
==== ==================================== =================================================
"""

__version__ = '0.1.0'
