"""rail_msgs_py: channels, QoS, numpy <-> message conversions, MCAP schemas and hashes."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from rclpy.qos import QoSCompatibility, ReliabilityPolicy, qos_check_compatible
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from rail_msgs_py import cdr, channels, convert, qos, schemas, topics
from rail_msgs_py.convert import MessageError

sys.path.insert(0, str(Path(__file__).parent))
from ros_helpers import ros_env, ros_node  # noqa: E402,F401  (fixtures)


# ----------------------------------------------------------------------------- channels
def test_measurement_channels_follow_thesis_order():
    assert channels.MEASUREMENT_CHANNELS == (
        'acc_front_right', 'acc_front_left', 'defl_front_right', 'defl_front_left',
        'acc_rear_right', 'acc_rear_left', 'defl_rear_right', 'defl_rear_left')
    assert channels.MEASUREMENT_UNITS == ('m/s^2', 'm/s^2', 'm', 'm') * 2
    assert channels.ACTUATOR_CHANNELS == (
        'act_front_right', 'act_front_left', 'act_rear_right', 'act_rear_left')


def test_every_topic_channel_has_a_unit_and_names_are_unique():
    for spec in topics.TOPICS.values():
        if spec.channels is None:
            continue
        assert len(set(spec.channels)) == len(spec.channels), spec.name
        for name in spec.channels:
            assert channels.unit_of(name) in {'m', 'm/s', 'm/s^2', 'rad', 'rad/s',
                                              'rad/s^2', 'N'}
    with pytest.raises(KeyError, match='nope'):
        channels.unit_of('nope')


def test_comfort_channel_builder():
    assert len(channels.COMFORT_CHANNELS) == 10
    assert channels.COMFORT_CHANNELS[:2] == ('acc_lat_bogie1_centre', 'acc_vert_bogie1_centre')
    extra = channels.comfort_channels(channels.COMFORT_POINTS + channels.SENSOR_POINTS,
                                      axes=('vert',))
    assert len(extra) == 9 and extra[-1] == 'acc_vert_rear_left'
    assert all(channels.unit_of(n) == 'm/s^2' for n in extra)
    with pytest.raises(ValueError, match='axes'):
        channels.comfort_channels(axes=('long',))
    with pytest.raises(ValueError, match='repeated'):
        channels.comfort_channels(['car_centre', 'car_centre'])


def test_track_preview_channels():
    names = channels.track_preview_channels(1)
    assert names[:3] == ('ws1_lat_pos', 'ws1_lat_vel', 'ws1_lat_acc')
    assert names[-1] == 'qs_lateral_acc' and len(names) == 10
    assert channels.unit_of('ws1_roll_vel') == 'rad/s'
    with pytest.raises(ValueError, match='wheelset'):
        channels.track_preview_channels(5)


# ----------------------------------------------------------------------------- QoS
def test_qos_profiles_per_topic_and_mode():
    meas = qos.qos_for(topics.MEASUREMENTS)
    assert meas.reliability == ReliabilityPolicy.BEST_EFFORT and meas.depth <= 10
    assert qos.qos_for(topics.ACTUATOR_FORCES).reliability == ReliabilityPolicy.RELIABLE
    for name in topics.TOPICS:
        if name not in (topics.CLOCK, topics.DIAGNOSTICS):
            assert qos.qos_for(name, 'lockstep').reliability == ReliabilityPolicy.RELIABLE
    with pytest.raises(ValueError, match='mode'):
        qos.qos_for(topics.MEASUREMENTS, 'fast')
    with pytest.raises(ValueError, match='not a rail topic'):
        qos.qos_for('/other')


def test_mixing_modes_is_incompatible_as_documented():
    # a reliable (lockstep) subscriber does not match a best-effort (realtime) publisher
    compat, _ = qos_check_compatible(qos.SENSOR_QOS, qos.LOCKSTEP_QOS)
    assert compat == QoSCompatibility.ERROR
    compat, _ = qos_check_compatible(qos.LOCKSTEP_QOS, qos.SENSOR_QOS)
    assert compat != QoSCompatibility.ERROR   # (WARNING only: system_default liveliness)


def test_adapt_request_to_offers():
    assert qos.adapt_request_to_offers([qos.COMMAND_QOS]).reliability == \
        ReliabilityPolicy.RELIABLE
    mixed = qos.adapt_request_to_offers([qos.COMMAND_QOS, qos.SENSOR_QOS], depth=7)
    assert mixed.reliability == ReliabilityPolicy.BEST_EFFORT and mixed.depth == 7
    with pytest.raises(ValueError, match='depth'):
        qos.adapt_request_to_offers([], depth=0)


# ----------------------------------------------------------------------------- convert
def test_stamp_round_trip():
    for ns in (0, 1, 999_999_999, 1_000_000_000, 123_456_789_012, 2 ** 31 * 10 ** 9 - 1):
        assert convert.ns_from_stamp(convert.stamp_from_ns(ns)) == ns
    assert convert.ns_from_stamp(convert.stamp_from_seconds(0.001 * 1234)) == 1_234_000_000
    for bad in (-1, 2 ** 31 * 10 ** 9, 1.5):
        with pytest.raises(MessageError, match='stamp'):
            convert.stamp_from_ns(bad)
    with pytest.raises(MessageError, match='not finite'):
        convert.stamp_from_seconds(math.nan)


def test_measurements_round_trip_through_cdr():
    y = np.array([0.1, -0.2, 1e-3, -2e-3, 3.5, -4.5, 0.0, 7e-4])
    msg = convert.measurements_to_msg(y, 5_000_001)
    assert list(msg.name) == list(channels.MEASUREMENT_CHANNELS)
    assert len(msg.velocity) == 0 and len(msg.effort) == 0
    back = deserialize_message(serialize_message(msg), JointState)
    stamp, y2 = convert.msg_to_measurements(back)
    assert stamp == 5_000_001
    np.testing.assert_array_equal(y2, y)


def test_read_reorders_by_name_and_rejects_unknown_names():
    names = list(channels.ACTUATOR_CHANNELS)
    msg = convert.joint_state([1.0, 2.0, 3.0, 4.0], names[::-1], 7, field='effort')
    _, u = convert.stamped_to_forces(msg)
    np.testing.assert_array_equal(u, [4.0, 3.0, 2.0, 1.0])
    bad = convert.joint_state([1.0, 2.0, 3.0, 4.0], names[:3] + ['x'], 7, field='effort')
    with pytest.raises(MessageError, match='name'):
        convert.stamped_to_forces(bad)


@pytest.mark.parametrize('values, reason', [
    ([0.0] * 7, 'expected 8 values'),
    ([0.0] * 9, 'expected 8 values'),
    ([0.0] * 7 + [math.nan], r'non-finite value at index \[7\]'),
    ([math.inf] + [0.0] * 7, r'non-finite value at index \[0\]'),
    ([[0.0] * 8], 'shape'),
    (['a'] * 8, 'float64'),
])
def test_measurement_validation_errors(values, reason):
    with pytest.raises(MessageError, match=reason):
        convert.measurements_to_msg(values, 0)
    assert issubclass(MessageError, ValueError)


def test_incoming_malformed_measurements_are_rejected():
    msg = convert.measurements_to_msg(np.zeros(8), 0)
    msg.position = [0.0] * 7
    with pytest.raises(MessageError, match='7 values for 8 channel names'):
        convert.msg_to_measurements(msg)
    msg.position = [0.0] * 7 + [math.nan]
    with pytest.raises(MessageError, match='non-finite'):
        convert.msg_to_measurements(msg)


def test_command_follows_forward_command_convention():
    u = np.array([100.0, -200.0, 300.0, -400.0])
    msg = deserialize_message(serialize_message(convert.forces_to_command(u)),
                              Float64MultiArray)
    assert msg.layout.data_offset == 0
    assert [(d.label, d.size, d.stride) for d in msg.layout.dim] == [('actuators', 4, 4)]
    np.testing.assert_array_equal(convert.command_to_forces(msg), u)
    bare = Float64MultiArray(data=[1.0, 2.0, 3.0, 4.0])     # ros2_control accepts no layout
    np.testing.assert_array_equal(convert.command_to_forces(bare), [1, 2, 3, 4])


def test_command_validation_errors():
    with pytest.raises(MessageError, match='expected 4'):
        convert.forces_to_command([1.0, 2.0, 3.0])
    with pytest.raises(MessageError, match='non-finite'):
        convert.command_to_forces(Float64MultiArray(data=[1.0, math.nan, 0.0, 0.0]))
    with pytest.raises(MessageError, match='expected 4 forces, got 5'):
        convert.command_to_forces(Float64MultiArray(data=[0.0] * 5))
    msg = convert.forces_to_command(np.zeros(4))
    msg.layout.data_offset = 1
    with pytest.raises(MessageError, match='data_offset'):
        convert.command_to_forces(msg)
    msg = convert.forces_to_command(np.zeros(4))
    msg.layout.dim = [MultiArrayDimension(label='joints', size=4, stride=4)]
    with pytest.raises(MessageError, match='layout.dim'):
        convert.command_to_forces(msg)


def test_preallocated_writers_reuse_one_message_and_keep_it_on_rejection():
    w = convert.JointStateWriter(channels.MEASUREMENT_CHANNELS)
    first = w.fill(np.arange(8.0), 1_000_000)
    data_1 = serialize_message(first)
    second = w.fill(np.arange(8.0) * 2, 2_000_000)
    assert second is first
    with pytest.raises(MessageError, match='non-finite'):
        w.fill(np.full(8, math.nan), 3_000_000)
    with pytest.raises(MessageError, match='expected 8'):
        w.fill(np.zeros(3), 3_000_000)
    with pytest.raises(MessageError, match='stamp'):
        w.fill(np.zeros(8), -5)
    stamp, y = convert.msg_to_measurements(deserialize_message(serialize_message(second),
                                                               JointState))
    assert stamp == 2_000_000
    np.testing.assert_array_equal(y, np.arange(8.0) * 2)
    stamp1, y1 = convert.msg_to_measurements(deserialize_message(data_1, JointState))
    assert stamp1 == 1_000_000 and y1[7] == 7.0
    c = convert.CommandWriter()
    m = c.fill([1.0, 2.0, 3.0, 4.0])
    assert c.fill(np.ones(4)) is m
    np.testing.assert_array_equal(convert.command_to_forces(m), np.ones(4))
    with pytest.raises(MessageError):
        c.fill([1.0, 2.0, math.inf, 4.0])
    np.testing.assert_array_equal(convert.command_to_forces(m), np.ones(4))


def _assert_rclpys_bytes_padding_zeroed(raw, full, msg_type):
    """``raw`` (a writer's bytes) is rclpy's ``full`` serialization cut at the end of the
    last field, with zeros where rclpy leaves its alignment padding uninitialised."""
    extent = cdr.cdr_extent(full, msg_type)
    assert len(raw) == extent.end and cdr.cdr_extent(raw, msg_type) == extent
    masked = bytearray(full[:extent.end])
    for a, b in extent.padding:          # rclpy's alignment padding: whatever was there
        assert raw[a:b] == bytes(b - a)
        masked[a:b] = bytes(b - a)
    assert masked == raw


def _random_joint_state(rng):
    m = JointState()
    m.header.stamp.sec = int(rng.integers(0, 2 ** 31 - 1))
    m.header.frame_id = 'f' * int(rng.integers(0, 9))
    m.name = ['n' * int(rng.integers(0, 7)) for _ in range(int(rng.integers(0, 5)))]
    for field in ('position', 'velocity', 'effort'):
        setattr(m, field, rng.standard_normal(int(rng.integers(0, 4))).tolist())
    return m


def test_cdr_extent_walks_any_message_type():
    """The generic walk (by the type's SLOT_TYPES) against an independent one (the
    JointState parser's), against the strict rosbags reader (which takes exactly the
    bytes up to the extent's end, and no more), and on nested sequences of messages."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rosbags.serde import SerdeError
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    rng = np.random.default_rng(11)
    parser = convert.JointStateParser()
    for _ in range(100):
        m = _random_joint_state(rng)
        full = serialize_message(m)
        ext = cdr.cdr_extent(full, JointState)
        parser(full)
        assert ext.end == parser._end
        # every gap aligns the next field: its end is a multiple of 4 or 8 past the header
        assert all(b > a and (b - 4) % 4 == 0 and b - a < 8 for a, b in ext.padding)
        back = store.deserialize_cdr(bytes(full[:ext.end]), 'sensor_msgs/msg/JointState')
        assert list(back.name) == list(m.name)
    arr = DiagnosticArray(status=[DiagnosticStatus(
        level=b'\x01', name='n' * k, message='m' * (k + 1),
        values=[KeyValue(key='k' * j, value='v' * (k + j)) for j in range(k)])
        for k in range(4)])
    full = serialize_message(arr)
    ext = cdr.cdr_extent(full, DiagnosticArray)
    back = store.deserialize_cdr(bytes(full[:ext.end]), 'diagnostic_msgs/msg/DiagnosticArray')
    assert [s.values[-1].value for s in back.status[1:]] == ['v', 'vvv', 'vvvvv']
    if ext.end < len(full):
        with pytest.raises(SerdeError):
            store.deserialize_cdr(full, 'diagnostic_msgs/msg/DiagnosticArray')
    with pytest.raises(cdr.CdrError, match='end inside a field'):
        cdr.cdr_extent(full[:ext.end - 1], DiagnosticArray)
    js = bytearray(serialize_message(_random_joint_state(rng)))
    at = 16 + js[12]               # header: stamp (8), frame_id length and bytes, aligned
    at += -(at - 4) % 4
    js[at:at + 4] = (10 ** 6).to_bytes(4, 'little')      # a million names in a few bytes
    with pytest.raises(cdr.CdrError, match='end inside a field'):
        cdr.cdr_extent(js, JointState)
    with pytest.raises(cdr.CdrError, match='little-endian'):
        cdr.cdr_extent(b'\x00\x00\x00\x00' + bytes(full[4:]), DiagnosticArray)


@pytest.mark.parametrize('names,field', [(channels.MEASUREMENT_CHANNELS, 'position'),
                                         (channels.ACTUATOR_CHANNELS, 'effort'),
                                         (channels.COMFORT_CHANNELS, 'position'),
                                         (('one',), 'velocity')])
def test_serialized_writers_give_exactly_rclpys_bytes(names, field):
    """fill_serialized patches a template: it must equal serialize_message of the same
    message for any values and stamps (odd channel counts move the float alignment), minus
    the padding rclpy leaves after the last field, so that the strict rosbags reader takes
    it as it is (it refuses rclpy's own buffer)."""
    from rosbags.serde import SerdeError
    from rosbags.typesys import Stores, get_typestore
    from rosgraph_msgs.msg import Clock
    store = get_typestore(Stores.ROS2_JAZZY)
    rng = np.random.default_rng(3)
    w = convert.JointStateWriter(names, field, frame_id='car_body')
    for stamp in (0, 1, 999_999_999, 1_000_000_000, 123 * 10 ** 9 + 456, 2 ** 31 * 10 ** 9 - 1):
        v = rng.standard_normal(len(names)) * 10.0 ** rng.integers(-8, 8)
        raw = w.fill_serialized(v, stamp)
        full = serialize_message(w.fill(v, stamp))
        assert raw == w.last_serialized and len(raw) == cdr.cdr_extent(full, JointState).end
        assert 0 < len(full) - len(raw) <= 8                # trailing padding, not zeros
        _assert_rclpys_bytes_padding_zeroed(raw, full, JointState)
        back = deserialize_message(raw, JointState)
        assert list(back.name) == list(names) and back.header.frame_id == 'car_body'
        np.testing.assert_array_equal(getattr(back, field), v)
        strict = store.deserialize_cdr(raw, 'sensor_msgs/msg/JointState')
        assert strict.header.stamp.sec * 10 ** 9 + strict.header.stamp.nanosec == stamp
        np.testing.assert_array_equal(getattr(strict, field), v)
        with pytest.raises(SerdeError):                  # why the padding is cut
            store.deserialize_cdr(full, 'sensor_msgs/msg/JointState')
    with pytest.raises(MessageError, match='non-finite'):
        w.fill_serialized(np.full(len(names), math.nan), 0)
    assert w.last_serialized == raw                 # a rejected sample changes nothing
    c = convert.CommandWriter()
    for u in (np.zeros(4), np.array([1.5, -2.0, 3e4, -37e3])):
        raw = c.fill_serialized(u)
        _assert_rclpys_bytes_padding_zeroed(raw, serialize_message(c.fill(u)),
                                            Float64MultiArray)
        strict = store.deserialize_cdr(raw, 'std_msgs/msg/Float64MultiArray')
        np.testing.assert_array_equal(strict.data, u)
        assert strict.layout.dim[0].label == convert.ACTUATOR_DIM_LABEL
    with pytest.raises(MessageError):
        c.fill_serialized([1.0, 2.0, 3.0])
    for t in (0, 5, 7 * 10 ** 9 + 3):
        clk = deserialize_message(convert.clock_serialized(t), Clock)
        assert clk.clock.sec * 10 ** 9 + clk.clock.nanosec == t


# ----------------------------------------------------------------------------- schemas
def _sample(type_name):
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rosgraph_msgs.msg import Clock
    if type_name == 'sensor_msgs/msg/JointState':
        return convert.measurements_to_msg(np.linspace(-1, 1, 8), 42_000_000)
    if type_name == 'std_msgs/msg/Float64MultiArray':
        return convert.forces_to_command([1.0, 2.0, 3.0, 4.0])
    if type_name == 'rosgraph_msgs/msg/Clock':
        return Clock(clock=Time(sec=3, nanosec=4))
    status = DiagnosticStatus(level=DiagnosticStatus.WARN, name='rail/controller',
                              message='stale', values=[KeyValue(key='dropped', value='3')])
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = Time(sec=1, nanosec=2)
    return msg


def _plain(obj):
    """Field values of an rclpy / mcap_ros2 / rosbags message as plain Python."""
    if hasattr(obj, 'get_fields_and_field_types'):
        return {k: _plain(getattr(obj, k)) for k in obj.get_fields_and_field_types()}
    if hasattr(obj, '__slots__') and not isinstance(obj, (str, bytes)):
        return {k.lstrip('_'): _plain(getattr(obj, k)) for k in obj.__slots__
                if k.lstrip('_') != 'msgtype'}
    if hasattr(obj, '__dataclass_fields__'):
        return {k: _plain(getattr(obj, k)) for k in obj.__dataclass_fields__
                if k != '__msgtype__' and not k.isupper()}      # rosbags keeps constants
    if isinstance(obj, (list, tuple)) or type(obj).__name__ in ('array', 'ndarray'):
        return [_plain(x) for x in obj]
    if isinstance(obj, (bytes, bytearray)):
        return obj[0] if len(obj) == 1 else list(obj)     # rclpy's `byte` is bytes(1)
    return obj.item() if hasattr(obj, 'item') else obj


def test_cdr_parser_reads_what_rclpy_serializes_for_any_layout():
    """Every frame id / name length (all CDR padding cases), empty and full sequences."""
    rng = np.random.default_rng(0)
    parse = convert.JointStateParser()
    for k in range(300):
        m = JointState()
        m.header.stamp.sec = int(rng.integers(0, 2 ** 31 - 1))
        m.header.stamp.nanosec = int(rng.integers(0, 10 ** 9))
        m.header.frame_id = 'f' * int(rng.integers(0, 9))
        names = [('ch%d' % i) + 'x' * int(rng.integers(0, 7))
                 for i in range(int(rng.integers(0, 10)))]
        if k % 5 == 0:
            names = list(channels.MEASUREMENT_CHANNELS)      # repeated: the cached path
        m.name = names
        for field in ('position', 'velocity', 'effort'):
            if rng.random() < 0.7:
                setattr(m, field, rng.standard_normal(int(rng.integers(0, 10))).tolist())
        data = serialize_message(m)
        v = parse(data)
        assert v.stamp_ns == m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec
        assert v.frame_id == m.header.frame_id and v.name == tuple(m.name)
        for field in ('position', 'velocity', 'effort'):
            np.testing.assert_array_equal(getattr(v, field), np.asarray(getattr(m, field)))
        if names and len(m.position) == len(names):
            # the same reading as from the rclpy message (validation included)
            assert convert.read_joint_state(v, names)[0] == \
                convert.read_joint_state(m, names)[0]
            np.testing.assert_array_equal(convert.read_joint_state(v, names)[1],
                                          np.asarray(m.position))


def test_cdr_parser_layout_fast_path_reads_a_stream_and_notices_any_layout_change():
    """A stream of one layout is read through the remembered layout (stamp and values
    only); a message that differs anywhere else (frame id, a name, an array length, one
    more array, trailing bytes) is read afresh, each as rclpy wrote it."""
    parse = convert.JointStateParser()
    rng = np.random.default_rng(1)

    def msg(frame='base', names=channels.ACTUATOR_CHANNELS, effort=4, position=0):
        m = JointState()
        m.header.stamp.sec = int(rng.integers(0, 2 ** 31 - 1))
        m.header.stamp.nanosec = int(rng.integers(0, 10 ** 9))
        m.header.frame_id, m.name = frame, list(names)
        m.effort = rng.standard_normal(effort).tolist()
        m.position = rng.standard_normal(position).tolist()
        return m

    def exact(m):                  # what the nodes publish: rclpy's bytes minus the padding
        data = bytearray(serialize_message(m))      # at the end, and with zeros as padding
        ext = cdr.cdr_extent(data, JointState)      # inside (rclpy leaves garbage)
        for a, b in ext.padding:
            data[a:b] = bytes(b - a)
        return bytes(data[:ext.end])

    def check(m, data=None):
        v = parse(exact(m) if data is None else data)
        assert v.stamp_ns == m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec
        assert (v.frame_id, v.name) == (m.header.frame_id, tuple(m.name))
        for field in ('position', 'velocity', 'effort'):
            np.testing.assert_array_equal(getattr(v, field), np.asarray(getattr(m, field)))
        return v

    first = check(msg())
    assert parse._layout is not None                    # one non-empty array: remembered
    for _ in range(20):
        layout = parse._layout
        v = check(msg())
        assert parse._layout is layout and v.frame_id is first.frame_id    # fast path
    renamed = list(channels.ACTUATOR_CHANNELS)
    renamed[2] = renamed[2][:-1] + 'X'                  # same length, one byte differs
    for m in (msg(frame='bash'), msg(names=renamed), msg(effort=3), msg(position=2),
              msg(), msg(effort=0, position=4)):
        check(m)
    m = msg()
    check(m)
    check(m, exact(m) + b'\x00' * 8)                    # trailing bytes: general path
    bad = bytearray(exact(msg()))
    check(msg())                                        # the layout is bad's own
    bad[8:12] = (2 * 10 ** 9).to_bytes(4, 'little')
    with pytest.raises(MessageError, match='nanosec'):   # a bad stamp on the fast path
        parse(bytes(bad))
    # validation of a fast-path view is the general one's
    w = convert.JointStateWriter(channels.ACTUATOR_CHANNELS, 'effort')
    parse(w.fill_serialized(np.ones(4), 0))
    m = JointState(name=list(channels.ACTUATOR_CHANNELS), effort=[1.0, np.nan, 3.0, np.inf])
    m.header.frame_id = w.msg.header.frame_id
    layout = parse._layout
    v = parse(exact(m))
    assert parse._layout is layout          # fast path (the general one makes a new layout)
    with pytest.raises(MessageError, match=r'non-finite value at index \[1, 3\]'):
        convert.stamped_to_forces(v)
    with pytest.raises(MessageError, match='name: expected channels'):
        convert.read_joint_state(v, channels.MEASUREMENT_CHANNELS[:4], 'effort')
    v = parse(w.fill_serialized(np.arange(4.0), 2 * 10 ** 6))
    stamp, u = convert.stamped_to_forces(v)
    assert stamp == 2 * 10 ** 6 and u.flags.writeable and list(u) == [0, 1, 2, 3]


def test_cdr_parser_rejects_truncated_and_foreign_bytes():
    parse = convert.JointStateParser()
    w = convert.JointStateWriter(channels.MEASUREMENT_CHANNELS, 'position')
    data = w.fill_serialized(np.arange(8.0), 5 * 10 ** 6)
    assert parse(data).stamp_ns == 5 * 10 ** 6
    # rclpy's bytes end with 8 bytes of padding after the last count (never read): cut
    # into the effort count at the latest
    for cut in (0, 3, 7, 13, 20, 60, 150, len(data) - 10):
        with pytest.raises(MessageError, match='JointState|stamp'):
            convert.JointStateParser()(data[:cut])
        with pytest.raises(MessageError):
            parse(data[:cut])                       # also after a good one (cached names)
    with pytest.raises(MessageError, match='little-endian'):
        parse(b'\x00\x00\x00\x00' + data[4:])
    bad = bytearray(data)
    bad[8:12] = (2 * 10 ** 9).to_bytes(4, 'little')            # nanosec out of range
    with pytest.raises(MessageError, match='nanosec'):
        parse(bytes(bad))
    bad = bytearray(data)
    bad[12:16] = (10 ** 6).to_bytes(4, 'little')               # frame id length
    with pytest.raises(MessageError, match='frame_id'):
        parse(bytes(bad))


@pytest.mark.parametrize('type_name', schemas.RECORDED_TYPES)
def test_schema_text_parses_and_decodes_real_cdr(type_name):
    from mcap_ros2._dynamic import generate_dynamic
    from rosbags.typesys import Stores, get_typestore
    from rosbags.typesys.msg import get_types_from_msg

    schema = schemas.schema_for(type_name)
    text = schema.data.decode()
    assert schema.encoding == 'ros2msg' and schema.name == type_name
    root = schemas.msg_file(type_name).read_text()
    assert text.startswith(root)
    sections = text.split('\n' + schemas.SEPARATOR + '\nMSG: ')[1:]
    dep_names = [s.split('\n', 1)[0] for s in sections]
    assert len(dep_names) == len(set(dep_names))
    expected_deps = {
        'sensor_msgs/msg/JointState': ['std_msgs/Header', 'builtin_interfaces/Time'],
        'std_msgs/msg/Float64MultiArray': ['std_msgs/MultiArrayLayout',
                                           'std_msgs/MultiArrayDimension'],
        'rosgraph_msgs/msg/Clock': ['builtin_interfaces/Time'],
        'diagnostic_msgs/msg/DiagnosticArray': [
            'diagnostic_msgs/DiagnosticStatus', 'diagnostic_msgs/KeyValue',
            'std_msgs/Header', 'builtin_interfaces/Time'],
    }[type_name]
    assert dep_names == expected_deps     # depth first, sorted per file, each once

    msg = _sample(type_name)
    cdr = serialize_message(msg)
    decoded = generate_dynamic(type_name, text)[type_name](cdr)
    expected = _plain(msg)
    assert _plain(decoded) == expected

    # rosbags parses the same text into exactly its own built-in Jazzy definitions (the
    # bytes of rclpy's serialize_message carry up to 8 trailing bytes that rosbags'
    # strict size check refuses, so rosbags decodes real DDS payloads in test_recorder)
    ours = get_types_from_msg(text, type_name)
    assert sorted(ours) == sorted(['/'.join((d.split('/')[0], 'msg', d.split('/')[1]))
                                   for d in dep_names] + [type_name])
    reference = get_typestore(Stores.ROS2_JAZZY)
    for name, fielddef in ours.items():
        assert fielddef == reference.fielddefs[name], name


def test_type_names_and_missing_types():
    assert schemas.normalise_type('std_msgs/Header') == 'std_msgs/msg/Header'
    with pytest.raises(ValueError, match='pkg/msg/Type'):
        schemas.normalise_type('JointState')
    with pytest.raises(FileNotFoundError, match='no_such_pkg'):
        schemas.schema_for('no_such_pkg/msg/Foo')
    assert schemas.has_leading_stamp('sensor_msgs/msg/JointState')
    assert schemas.has_leading_stamp('rosgraph_msgs/msg/Clock')
    assert not schemas.has_leading_stamp('std_msgs/msg/Float64MultiArray')


@pytest.mark.ros
def test_type_hash_matches_what_rclpy_reports_on_the_graph(ros_node):
    from diagnostic_msgs.msg import DiagnosticArray
    from rosgraph_msgs.msg import Clock
    node = ros_node.node
    classes = {'sensor_msgs/msg/JointState': JointState,
               'std_msgs/msg/Float64MultiArray': Float64MultiArray,
               'rosgraph_msgs/msg/Clock': Clock,
               'diagnostic_msgs/msg/DiagnosticArray': DiagnosticArray}
    pubs = [node.create_publisher(cls, f'/test_hash/t{i}', 10)
            for i, cls in enumerate(classes.values())]
    try:
        for i, type_name in enumerate(classes):
            topic = f'/test_hash/t{i}'
            assert ros_node.spin_until(lambda: node.get_publishers_info_by_topic(topic), 10)
            info = node.get_publishers_info_by_topic(topic)[0]
            assert info.topic_type == type_name
            assert str(info.topic_type_hash) == schemas.type_hash(type_name)
    finally:
        for p in pubs:
            node.destroy_publisher(p)


# ----------------------------------------------------------------------------- RailNode
@pytest.mark.ros
def test_rail_node_takes_integers_for_double_parameters_and_nothing_else(ros_node, tmp_path):
    """`-p x:=2`, `y: 3` in a parameter file and a set to 7 give doubles 2.0, 3.0, 7.0 (a
    plain rclpy Node refuses the first, checked beside it); `-p s:=4` for a string gives
    '4' (`cpu_affinity:=1`; refused by the plain Node too); a string or a bool for a
    double, a float for an integer, a float or a bool for a string stay refused."""
    from rclpy.exceptions import InvalidParameterTypeException
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rail_msgs_py.node import RailNode
    params = tmp_path / 'p.yaml'
    params.write_text('t_rail_node:\n  ros__parameters:\n    y: 3\n')
    args = ['--ros-args', '-p', 'x:=2', '-p', 'n:=3', '-p', 's:=4', '--params-file',
            str(params)]
    plain = Node('t_rail_node', context=ros_node.context, cli_args=args)
    try:
        with pytest.raises(InvalidParameterTypeException):
            plain.declare_parameter('x', 0.5)
        with pytest.raises(InvalidParameterTypeException):
            plain.declare_parameter('s', 'text')
    finally:
        plain.destroy_node()
    node = RailNode('t_rail_node', context=ros_node.context, cli_args=args)
    try:
        for name, default, want in (('x', 0.5, 2.0), ('y', 0.5, 3.0), ('n', 1, 3),
                                    ('z', 0.25, 0.25)):
            p = node.declare_parameter(name, default)
            assert p.value == want and type(p.value) is type(default), (name, p.value)
        s_ = node.declare_parameter('s', 'text')                # an integer for a string
        assert s_.value == '4' and s_.type_ == Parameter.Type.STRING
        assert node.set_parameters([Parameter('x', value=7)])[0].successful
        x = node.get_parameter('x')
        assert x.value == 7.0 and x.type_ == Parameter.Type.DOUBLE
        assert node.set_parameters([Parameter('s', value=12)])[0].successful
        assert node.get_parameter('s').value == '12'
        for name, value in (('x', 'seven'), ('x', True), ('n', 2.5), ('s', 2.5),
                            ('s', True)):
            assert not node.set_parameters([Parameter(name, value=value)])[0].successful
        assert node.get_parameter('x').value == 7.0 and node.get_parameter('n').value == 3
        assert node.get_parameter('s').value == '12'
    finally:
        node.destroy_node()


@pytest.mark.ros
def test_rail_node_warns_about_a_parameter_it_does_not_declare(ros_node):
    """ROS 2 ignores a value for an undeclared parameter; RailNode names it and the
    closest declared name (a misspelt speed would otherwise run at the default)."""
    from rail_msgs_py.node import RailNode
    node = RailNode('t_rail_node_typo', context=ros_node.context,
                    cli_args=['--ros-args', '-p', 'speed_km:=160', '-p', 'zzz:=1',
                              '-p', 'speed_kmh:=120'])
    try:
        node.declare_parameter('speed_kmh', 200.0)
        node.declare_parameter('rate_hz', 1000.0)
        assert node.get_parameter('speed_kmh').value == 120.0
        warned = []
        node.get_logger().warning = lambda msg, **kw: warned.append(msg)
        assert node.warn_undeclared_overrides() == ['speed_km', 'zzz']
        assert warned == ["parameter 'speed_km' is given but t_rail_node_typo has no such "
                          "parameter: ignored (did you mean 'speed_kmh'?)",
                          "parameter 'zzz' is given but t_rail_node_typo has no such "
                          'parameter: ignored']
    finally:
        node.destroy_node()
