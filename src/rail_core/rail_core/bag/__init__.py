"""Recorded runs (MCAP bags): reading and offline analysis, without ROS.

Layers, each knowing only the public names of the ones before it:

- :mod:`~rail_core.bag.errors` -- :class:`BagError`.
- :mod:`~rail_core.bag.records` -- MCAP record framing: magic, opcodes, chunks and their
  decompression, message indexes, truncation.
- :mod:`~rail_core.bag.cdr` -- CDR deserialisation of our message types (JointState,
  Float64MultiArray, Clock, DiagnosticArray) and their fixed byte layouts.
- :mod:`~rail_core.bag.reader` -- the streaming bag reader: channels, bulk and generic
  decoding into per-topic series.
- :mod:`~rail_core.bag.info` -- ``bag info``: counts, rates, gaps, lost messages.
- :mod:`~rail_core.bag.analysis` -- comfort, deflection, force and loop-health tables of
  a recorded run, against a passive baseline.

Playback needs ROS and lives in :mod:`rail_recorder.player`.
"""
