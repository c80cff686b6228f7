"""Topic names and wire types of the online stack (common_interfaces only).

Why these types
---------------
Stamped signal vectors (measurements, comfort accelerations, track preview, plant forces,
stamped commands) are ``sensor_msgs/msg/JointState``: it is the one standard message that
carries a time stamp (``header.stamp`` = the sample's *simulation* time), the channel
names (``name[]``, so a bag or a subscriber discovers the order and a reordering is
detected, not silently misread) and float64 arrays, and every ROS tool (rqt_plot, Foxglove,
PlotJuggler, rosbags) plots it by name. ``std_msgs/msg/Float64MultiArray`` has no stamp
and ``diagnostic_msgs`` carries strings. Values go into ``position[]`` for kinematic
signals and into ``effort[]`` for forces (the JointState field documented as force); the
other arrays stay empty. The unit of each channel is in :data:`rail_msgs_py.channels.UNITS`.

Commands: ``/rail/actuator_forces`` is ``std_msgs/msg/Float64MultiArray`` of the 4 forces
in N, exactly the ros2_control forward-command convention (``layout.dim[0].label =
'actuators'``, ``size = stride = 4``, ``data_offset = 0``), so real hardware behind a
``forward_command_controller`` can replace the simulator. That message has no stamp, and
encoding one in the layout would break the convention for every other consumer. So the
controller publishes the same forces, in the same callback, on the parallel topic
``/rail/actuator_forces_stamped`` (JointState, ``name = ACTUATOR_CHANNELS``,
``effort = forces``, ``header.stamp`` = the stamp of the measurement sample the command
answers). The lock-step simulator consumes the stamped topic and matches the stamp to
its step k (``k = round(stamp / dt)``); real hardware consumes the plain one.
"""

from __future__ import annotations

from typing import NamedTuple, Optional, Tuple

from . import channels as _ch

__all__ = ['MEASUREMENTS', 'ACTUATOR_FORCES', 'ACTUATOR_FORCES_STAMPED',
           'COMFORT_ACCELERATIONS', 'TRACK_PREVIEW', 'PLANT_FORCES', 'CLOCK', 'DIAGNOSTICS',
           'JOINT_STATE', 'FLOAT64_MULTI_ARRAY', 'CLOCK_TYPE', 'DIAGNOSTIC_ARRAY',
           'TopicSpec', 'TOPICS', 'ALL_TOPICS', 'RECORDED_TOPICS', 'topic_spec']

MEASUREMENTS = '/rail/measurements'
ACTUATOR_FORCES = '/rail/actuator_forces'
ACTUATOR_FORCES_STAMPED = '/rail/actuator_forces_stamped'
COMFORT_ACCELERATIONS = '/rail/comfort_accelerations'
TRACK_PREVIEW = '/rail/track_preview'
PLANT_FORCES = '/rail/plant_forces'
CLOCK = '/clock'
DIAGNOSTICS = '/diagnostics'

JOINT_STATE = 'sensor_msgs/msg/JointState'
FLOAT64_MULTI_ARRAY = 'std_msgs/msg/Float64MultiArray'
CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'
DIAGNOSTIC_ARRAY = 'diagnostic_msgs/msg/DiagnosticArray'


class TopicSpec(NamedTuple):
    """What flows on one topic."""

    name: str
    msg_type: str                           #: ROS type name, ``pkg/msg/Type``
    channels: Optional[Tuple[str, ...]]     #: default channel order (None: not a vector)
    field: Optional[str]                    #: message field holding the values
    description: str


TOPICS = {spec.name: spec for spec in (
    TopicSpec(MEASUREMENTS, JOINT_STATE, _ch.MEASUREMENT_CHANNELS, 'position',
              'measured y1..y8 (4 acc m/s^2 + 4 defl m), stamp = sample time'),
    TopicSpec(ACTUATOR_FORCES, FLOAT64_MULTI_ARRAY, _ch.ACTUATOR_CHANNELS, 'data',
              'force commands u1..u4 (N), ros2_control forward-command convention'),
    TopicSpec(ACTUATOR_FORCES_STAMPED, JOINT_STATE, _ch.ACTUATOR_CHANNELS, 'effort',
              'the same commands, stamp = stamp of the measurement they answer'),
    TopicSpec(COMFORT_ACCELERATIONS, JOINT_STATE, _ch.COMFORT_CHANNELS, 'position',
              'true car-body accelerations at the comfort points (m/s^2)'),
    TopicSpec(TRACK_PREVIEW, JOINT_STATE, _ch.TRACK_PREVIEW_CHANNELS, 'position',
              "leading wheelset's measured track input (eq. 4.3 form) for preview"),
    TopicSpec(PLANT_FORCES, JOINT_STATE, _ch.ACTUATOR_CHANNELS, 'effort',
              'forces the actuator model actually applies (N)'),
    TopicSpec(CLOCK, CLOCK_TYPE, None, None, 'simulation clock'),
    TopicSpec(DIAGNOSTICS, DIAGNOSTIC_ARRAY, None, None, 'faults and counters'),
)}

#: Every rail topic.
ALL_TOPICS: Tuple[str, ...] = tuple(TOPICS)

#: What the recorder records by default: every rail topic but the two that repeat what
#: another carries, ``/rail/actuator_forces`` (the same values as the stamped copy, minus
#: the stamp) and ``/clock`` (the stamps of every message; ``ros2 bag play --clock``
#: regenerates it). Not recording them spares the loop two messages per sample (the
#: publishers skip topics nobody subscribes to); ``topics:=[...]`` records them if wanted.
RECORDED_TOPICS: Tuple[str, ...] = tuple(t for t in TOPICS
                                         if t not in (ACTUATOR_FORCES, CLOCK))


def topic_spec(name: str) -> TopicSpec:
    """The :class:`TopicSpec` of a rail topic (``ValueError`` naming it if unknown)."""
    try:
        return TOPICS[name]
    except KeyError:
        raise ValueError(f'topic: {name!r} is not a rail topic (known: {sorted(TOPICS)})') \
            from None
