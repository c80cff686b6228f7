"""Message layer of the active car-body suspension stack.

- :mod:`rail_msgs_py.topics`: topic names, wire types (common_interfaces only), specs.
- :mod:`rail_msgs_py.channels`: channel names, order and units.
- :mod:`rail_msgs_py.qos`: QoS profiles per topic and clock mode.
- :mod:`rail_msgs_py.convert`: validated, fast numpy <-> message conversions.
- :mod:`rail_msgs_py.cdr`: where a serialized message ends and which bytes are padding.
- :mod:`rail_msgs_py.schemas`: ros2msg schema text and RIHS01 type hashes for MCAP.

No physics here: nodes read a message into arrays, call the core, write arrays back.

Importing the package imports no ROS module: ``channels`` and ``topics`` are plain data
(re-exported from :mod:`rail_core.signals`); the rclpy parts load when first used.
"""

from .channels import (ACTUATOR_CHANNELS, ACTUATOR_UNITS, COMFORT_CHANNELS,  # noqa: F401
                       MEASUREMENT_CHANNELS, MEASUREMENT_UNITS, TRACK_PREVIEW_CHANNELS,
                       UNITS, comfort_channels, track_preview_channels, unit_of)
from .topics import (ACTUATOR_FORCES, ACTUATOR_FORCES_STAMPED, ALL_TOPICS, CLOCK,  # noqa: F401
                     COMFORT_ACCELERATIONS, DIAGNOSTICS, MEASUREMENTS, PLANT_FORCES,
                     RECORDED_TOPICS, TOPICS, TRACK_PREVIEW, TopicSpec, topic_spec)

__version__ = '0.1.0'


def __getattr__(name):
    # MessageError lives beside the rclpy message conversions; load them on first use only.
    if name == 'MessageError':
        from .convert import MessageError
        return MessageError
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
