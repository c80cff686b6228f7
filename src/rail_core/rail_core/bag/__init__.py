"""Recorded runs (MCAP bags): reading and offline analysis.

- :mod:`~rail_core.bag.reader` -- MCAP records, CDR decoding of our message types, the
  bag reader and ``bag info``.
- :mod:`~rail_core.bag.analysis` -- comfort, deflection, force and loop-health tables of
  a recorded run, against a passive baseline.
"""
