"""Channel names, order and units of every signal on the wire.

Defined in :mod:`rail_core.signals` (ROS-free, so the offline core uses the same names)
and re-exported here for the nodes; the order is the thesis order (Section 4.1.3) fixed in
the design contract. Nodes and the offline analysis discover the channels from here (and
from the ``name[]`` field every stamped message carries), never from comments.
"""

from rail_core.signals import (ACC_CHANNELS, ACTUATOR_CHANNELS, ACTUATOR_UNITS,  # noqa: F401
                               COMFORT_AXES, COMFORT_CHANNELS, COMFORT_POINT_LABELS,
                               COMFORT_POINTS, COMFORT_UNITS, DEFL_CHANNELS,
                               MEASUREMENT_CHANNELS, MEASUREMENT_UNITS, POINT_LABELS, POSITIONS,
                               SENSOR_POINTS, TRACK_PREVIEW_CHANNELS, TRACK_PREVIEW_UNITS, UNITS,
                               comfort_channels, track_preview_channels, unit_of)

__all__ = [
    'POSITIONS', 'MEASUREMENT_CHANNELS', 'MEASUREMENT_UNITS', 'ACC_CHANNELS', 'DEFL_CHANNELS',
    'ACTUATOR_CHANNELS', 'ACTUATOR_UNITS', 'COMFORT_POINTS', 'COMFORT_POINT_LABELS',
    'SENSOR_POINTS', 'POINT_LABELS', 'COMFORT_AXES', 'comfort_channels', 'COMFORT_CHANNELS',
    'COMFORT_UNITS', 'track_preview_channels', 'TRACK_PREVIEW_CHANNELS', 'TRACK_PREVIEW_UNITS',
    'UNITS', 'unit_of',
]
