"""Track irregularities and layout as inputs of the vehicle model (thesis 4.2, 5.1).

- :mod:`~rail_core.track.irregularities` -- the track record (CSV), irregularity spectra
  (ERRI B176, FRA), generation and Welch PSD.
- :mod:`~rail_core.track.layout` -- the horizontal layout: straights, clothoids, curves
  with cant, the thesis cases.
- :mod:`~rail_core.track.inputs` -- the per-wheelset disturbance inputs w (eq. 4.3 or the
  Appendix B form) that a record and a layout give at a speed.

The names of :mod:`~rail_core.track.irregularities` are re-exported here, so
``rail_core.track.generate_track`` is the same function.
"""
from rail_core.track.irregularities import (CHANNELS, CSV_COLUMNS, TWO_B0_M,  # noqa: F401
                                            TrackFileError, TrackRecord, TrackSpectrum,
                                            generate_track, spectrum, spectrum_channels,
                                            spectrum_fit, spectrum_names, welch_psd)
