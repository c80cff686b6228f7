"""rail_recorder: rosbag2-compatible MCAP writing, recovery, and the recorder node over
real DDS on loopback (recorder as a subprocess, publishers in the test's own context)."""

import re
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.duration import Duration
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosReliability
from rosbags.typesys import Stores, get_typestore

from rail_msgs_py import channels, convert, qos, schemas, topics
from rail_recorder.mcap_bag import Ros2McapWriter, header_stamp_ns, offered_qos_profiles_yaml
from rail_recorder.recover import count_flushed, recover, scan

sys.path.insert(0, str(Path(__file__).parent))
from ros_helpers import (NodeProcess, python_module_cmd, ros_env, ros_node,  # noqa: E402,F401
                         wait_for)

JAZZY = get_typestore(Stores.ROS2_JAZZY)


def _joint_state_cdr(k: int) -> bytes:
    """Exact CDR of measurement sample k (stamp k ms), via rosbags' own serializer."""
    JS, Header, Time = (JAZZY.types[n] for n in (
        'sensor_msgs/msg/JointState', 'std_msgs/msg/Header', 'builtin_interfaces/msg/Time'))
    msg = JS(header=Header(stamp=Time(sec=k // 1000, nanosec=(k % 1000) * 1_000_000),
                           frame_id=''),
             name=list(channels.MEASUREMENT_CHANNELS), position=np.full(8, float(k)),
             velocity=np.zeros(0), effort=np.zeros(0))
    return JAZZY.serialize_cdr(msg, 'sensor_msgs/msg/JointState')


def _read_all(path):
    """Messages per topic via rosbags (AnyReader), deserialized."""
    out = {}
    with AnyReader([Path(path)]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
        conns = {c.topic: c for c in reader.connections}
    return out, conns


# ----------------------------------------------------------------------------- writer
def test_writer_output_reads_with_mcap_mcap_ros2_and_rosbags(tmp_path):
    path = tmp_path / 'w.mcap'
    with Ros2McapWriter(path, chunk_size=4096) as w:
        w.add_topic(topics.MEASUREMENTS, 'sensor_msgs/msg/JointState', [qos.COMMAND_QOS])
        w.add_topic(topics.ACTUATOR_FORCES, 'std_msgs/Float64MultiArray')  # short form
        for k in range(50):
            w.write(topics.MEASUREMENTS, _joint_state_cdr(k), 10_000 + k)
        cmd = JAZZY.serialize_cdr(JAZZY.types['std_msgs/msg/Float64MultiArray'](
            layout=JAZZY.types['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0),
            data=np.array([1.0, 2.0, 3.0, 4.0])), 'std_msgs/msg/Float64MultiArray')
        w.write(topics.ACTUATOR_FORCES, cmd, 20_000)
    with pytest.raises(FileExistsError):
        Ros2McapWriter(path)

    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert summary.statistics.message_count == 51
        assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
        chans = {c.topic: c for c in summary.channels.values()}
        meas = chans[topics.MEASUREMENTS]
        assert meas.message_encoding == 'cdr'
        assert meas.metadata['topic_type_hash'] == schemas.type_hash(topics.JOINT_STATE)
        assert yaml.safe_load(meas.metadata['offered_qos_profiles'])[0]['reliability'] == \
            'reliable'
        assert chans[topics.ACTUATOR_FORCES].metadata['offered_qos_profiles'] == ''
        decoded = [(m.log_time, m.publish_time, list(d.position))
                   for _, _, m, d in reader.iter_decoded_messages(topics=[topics.MEASUREMENTS])]
        assert [d[2][0] for d in decoded] == [float(k) for k in range(50)]
        # publish_time = header stamp (k ms), log_time = what we passed
        assert [d[1] for d in decoded] == [k * 1_000_000 for k in range(50)]
        assert [d[0] for d in decoded] == [10_000 + k for k in range(50)]
        forces = [m.publish_time for _, _, m in reader.iter_messages(
            topics=[topics.ACTUATOR_FORCES])]
        assert forces == [20_000]        # no stamp in Float64MultiArray: receive time
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        bag = yaml.safe_load(meta['rosbag2']['serialized_metadata'])
        assert bag['version'] == 9 and bag['storage_identifier'] == 'mcap'
        assert bag['message_count'] == 51
        assert {t['topic_metadata']['name']: t['message_count']
                for t in bag['topics_with_message_count']} == {
            topics.MEASUREMENTS: 50, topics.ACTUATOR_FORCES: 1}

    msgs, conns = _read_all(path)
    assert conns[topics.MEASUREMENTS].msgtype == 'sensor_msgs/msg/JointState'
    assert conns[topics.MEASUREMENTS].ext.offered_qos_profiles[0].reliability == \
        QosReliability.RELIABLE
    assert [float(m.position[3]) for _, m in msgs[topics.MEASUREMENTS]] == \
        [float(k) for k in range(50)]
    np.testing.assert_array_equal(msgs[topics.ACTUATOR_FORCES][0][1].data, [1, 2, 3, 4])


def test_writer_rejects_bad_use(tmp_path):
    with pytest.raises(ValueError, match='chunk_size'):
        Ros2McapWriter(tmp_path / 'a.mcap', chunk_size=0)
    with pytest.raises(ValueError, match='compression'):
        Ros2McapWriter(tmp_path / 'b.mcap', compression='gzip')
    w = Ros2McapWriter(tmp_path / 'c.mcap')
    with pytest.raises(ValueError, match='fully qualified'):
        w.add_topic('rail/x', 'std_msgs/msg/Float64MultiArray')
    w.add_topic('/x', 'std_msgs/msg/Float64MultiArray')
    with pytest.raises(ValueError, match='already registered'):
        w.add_topic('/x', 'std_msgs/msg/Float64MultiArray')
    with pytest.raises(KeyError, match='/y'):
        w.write('/y', b'\x00\x01\x00\x00')
    w.close()
    with pytest.raises(ValueError, match='closed'):
        w.write('/x', b'\x00\x01\x00\x00')


def test_header_stamp_from_cdr():
    assert header_stamp_ns(_joint_state_cdr(1234)) == 1_234_000_000
    assert header_stamp_ns(b'\x00\x01\x00\x00') is None           # too short
    assert header_stamp_ns(b'\x00\x07' + bytes(10)) is None         # unknown encapsulation
    big = b'\x00\x00\x00\x00' + (5).to_bytes(4, 'big') + (6).to_bytes(4, 'big')
    assert header_stamp_ns(big) == 5_000_000_006
    assert offered_qos_profiles_yaml([]) == ''


def test_scan_and_recover_a_truncated_file_at_every_cut(tmp_path):
    path = tmp_path / 'full.mcap'
    w = Ros2McapWriter(path, chunk_size=10 ** 9)     # chunks only by flush
    w.add_topic(topics.MEASUREMENTS, topics.JOINT_STATE)
    flushed_sizes = []
    for k in range(60):
        w.write(topics.MEASUREMENTS, _joint_state_cdr(k), 1_000 + k)
        if k % 10 == 9:
            w.flush()
            flushed_sizes.append((path.stat().st_size, k + 1))
    w.close()
    data = path.read_bytes()
    assert scan(path).complete and scan(path).counts() == {topics.MEASUREMENTS: 60}

    previous = 0
    for cut in sorted(set(range(9, len(data), max(1, len(data) // 40))) | {len(data) - 1}):
        part = tmp_path / f'cut{cut}.mcap'
        part.write_bytes(data[:cut])
        res = scan(part)
        n = res.counts().get(topics.MEASUREMENTS, 0)
        assert not res.complete and res.stopped_by
        assert n >= previous                               # more bytes, never fewer msgs
        previous = n
        # everything flushed before the cut survives
        assert n >= max([c for size, c in flushed_sizes if size <= cut], default=0)
        values = [int(np.frombuffer(m.data[-72:-8], dtype='<f8')[0]) for m in res.messages]
        assert values == list(range(n))                    # a prefix, in order
        if n:
            rep = recover(part)
            msgs, _ = _read_all(rep.path)
            assert len(msgs[topics.MEASUREMENTS]) == n == rep.message_count
    with pytest.raises(ValueError, match='not an MCAP'):
        bad = tmp_path / 'bad.mcap'
        bad.write_bytes(b'garbage!' * 4)
        scan(bad)


# ----------------------------------------------------------------------------- node
def _recorder(tmp_path, ros_env, name, *extra):
    out = tmp_path / f'{name}.mcap'
    cmd = python_module_cmd(
        'rail_recorder.recorder_node', '-p', f'output:={out}', '-p', 'flush_period_s:=0.2',
        '-p', f'topics:=[{topics.MEASUREMENTS}, {topics.ACTUATOR_FORCES}, '
              f'{topics.DIAGNOSTICS}]', '-r', f'__node:=rec_{name}', *extra)
    return out, NodeProcess(cmd, ros_env, tmp_path / f'{name}.log')


def _reliable(depth=2000):
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture(scope='module')
def publishers(ros_node):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    node = ros_node.node
    pubs = {topics.MEASUREMENTS: node.create_publisher(JointState, topics.MEASUREMENTS,
                                                       _reliable()),
            topics.ACTUATOR_FORCES: node.create_publisher(Float64MultiArray,
                                                          topics.ACTUATOR_FORCES, _reliable()),
            topics.DIAGNOSTICS: node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                                      qos.DIAGNOSTICS_QOS)}
    diag = DiagnosticArray(status=[DiagnosticStatus(level=DiagnosticStatus.OK, name='rail')])
    yield pubs, diag
    for p in pubs.values():
        node.destroy_publisher(p)


def _wait_matched(ros_node, pubs, name, timeout_s=20.0):
    """Wait until recorder ``rec_<name>`` subscribes to every topic (a recorder killed
    earlier can still count as a matched subscriber until its DDS lease expires)."""
    node = ros_node.node

    def subscribed():
        return all(p.get_subscription_count() >= 1 and any(
            i.node_name == f'rec_{name}' for i in node.get_subscriptions_info_by_topic(t))
            for t, p in pubs.items())

    ok = ros_node.spin_until(subscribed, timeout_s)
    ros_node.spin_until(lambda: False, 0.3)        # let the publishers finish matching
    return ok


def _publish(pubs, diag, start, count):
    meas = convert.JointStateWriter(channels.MEASUREMENT_CHANNELS)
    cmd = convert.CommandWriter()
    for k in range(start, start + count):
        pubs[topics.MEASUREMENTS].publish(meas.fill(np.full(8, float(k)), k * 1_000_000))
        pubs[topics.ACTUATOR_FORCES].publish(cmd.fill(np.full(4, float(k))))
        if k % 50 == 0:
            pubs[topics.DIAGNOSTICS].publish(diag)
        if k % 20 == 19:
            time.sleep(0.002)


@pytest.mark.ros
def test_recorder_records_every_message_and_closes_cleanly_on_sigint(
        tmp_path, ros_env, ros_node, publishers):
    pubs, diag = publishers
    out, proc = _recorder(tmp_path, ros_env, 'sigint')
    with proc:
        assert _wait_matched(ros_node, pubs, 'sigint'), proc.output()
        n = 400
        _publish(pubs, diag, 0, n)
        expected = {topics.MEASUREMENTS: n, topics.ACTUATOR_FORCES: n, topics.DIAGNOSTICS: 8}
        assert wait_for(lambda: count_flushed(out) == expected, 20), \
            (count_flushed(out), proc.output())
        assert proc.stop(signal.SIGINT) == 0, proc.output()
    assert f'bag written to {out}' in proc.output()
    assert scan(out).complete

    msgs, conns = _read_all(out)                       # rosbags
    assert {t: len(v) for t, v in msgs.items()} == expected
    assert conns[topics.MEASUREMENTS].ext.offered_qos_profiles[0].reliability == \
        QosReliability.RELIABLE
    meas = msgs[topics.MEASUREMENTS]
    assert [float(m.position[0]) for _, m in meas] == [float(k) for k in range(n)]
    assert list(meas[0][1].name) == list(channels.MEASUREMENT_CHANNELS)
    assert [float(m.data[3]) for _, m in msgs[topics.ACTUATOR_FORCES]] == \
        [float(k) for k in range(n)]

    with open(out, 'rb') as f:                          # mcap + mcap_ros2
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary.statistics.message_count == sum(expected.values())
        for ch in summary.channels.values():
            schema = summary.schemas[ch.schema_id]
            assert ch.metadata['topic_type_hash'] == schemas.type_hash(schema.name)
            assert schema.data == schemas.schema_for(schema.name).data
        rows = [(m.log_time, m.publish_time, m.sequence, list(d.position))
                for _, _, m, d in reader.iter_decoded_messages(topics=[topics.MEASUREMENTS])]
        assert [r[1] for r in rows] == [k * 1_000_000 for k in range(n)]   # header stamps
        assert [r[2] for r in rows] == list(range(1, n + 1))
        log_times = [r[0] for r in rows]
        assert log_times == sorted(log_times) and abs(log_times[0] / 1e9 - time.time()) < 600
        assert rows[-1][3] == [float(n - 1)] * 8
        bag = yaml.safe_load(next(m for m in reader.iter_metadata() if m.name == 'rosbag2')
                             .metadata['serialized_metadata'])
        assert bag['message_count'] == sum(expected.values())


@pytest.mark.ros
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_recorder_stopped_right_after_a_burst_still_writes_every_message(
        tmp_path, ros_env, ros_node, publishers, sig):
    """A stop that comes while received messages are still queued (the recorder runs at
    nice 10, behind the publishers): they are written before the bag is closed."""
    from sensor_msgs.msg import JointState
    pubs, diag = publishers
    name = f'burst{int(sig)}'
    n = 6000
    # a publisher that keeps the whole burst: a sample the transport drops is resent
    burst_pub = ros_node.node.create_publisher(JointState, topics.MEASUREMENTS, _reliable(n))
    out, proc = _recorder(tmp_path, ros_env, name, '-p', 'flush_period_s:=5.0',
                          '-p', f'queue_depth:={n}')
    try:
        with proc:
            assert _wait_matched(ros_node, {**pubs, topics.MEASUREMENTS: burst_pub}, name), \
                proc.output()
            meas = convert.JointStateWriter(channels.MEASUREMENT_CHANNELS)
            for k in range(n):          # ~20 us each: faster than the recorder writes
                burst_pub.publish(meas.fill_serialized(np.full(8, float(k)), k * 1_000_000))
            # every message has reached the recorder (acknowledged), not yet every one written
            assert burst_pub.wait_for_all_acked(Duration(seconds=30))
            assert proc.stop(sig) == 0, proc.output()
    finally:
        ros_node.node.destroy_publisher(burst_pub)
    out_text = proc.output()
    assert scan(out).complete, out_text
    msgs, _ = _read_all(out)
    assert [float(m.position[0]) for _, m in msgs[topics.MEASUREMENTS]] == \
        [float(k) for k in range(n)], out_text
    # how far behind it was depends on the machine (0 to a few thousand messages here;
    # without the drain those were lost): the deterministic case is the test below
    assert re.search(r'drained \d+ queued message', out_text), out_text


@pytest.mark.ros
def test_recorder_drain_takes_everything_queued(tmp_path, ros_node):
    """In process, deterministically: messages queue while the recorder's executor does
    not spin; drain() writes all of them, in order, and stops once none comes."""
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from rail_msgs_py.executor import make_executor
    from rail_recorder.recorder_node import RecorderNode
    topic, n = '/rail_test/drain', 500
    pub = ros_node.node.create_publisher(JointState, topic, _reliable(n))
    out = tmp_path / 'drain.mcap'
    rec = RecorderNode('rec_drain', context=ros_node.context, parameter_overrides=[
        Parameter('output', value=str(out)), Parameter('topics', value=[topic]),
        Parameter('nice', value=0)])
    ex = make_executor(context=ros_node.context)
    ex.add_node(rec)
    try:
        deadline = time.monotonic() + 20
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        assert pub.get_subscription_count() == 1
        meas = convert.JointStateWriter(channels.MEASUREMENT_CHANNELS)
        for k in range(n):
            pub.publish(meas.fill_serialized(np.full(8, float(k)), k * 1_000_000))
        assert pub.wait_for_all_acked(Duration(seconds=20))    # all queued at the recorder
        assert rec.counts()[topic] == 0                         # none taken yet
        t0 = time.monotonic()
        assert rec.drain(ex, timeout_s=30.0, quiet_s=0.25) == n
        assert time.monotonic() - t0 < 25.0                     # ended by the quiet time
        assert rec.drain(ex, timeout_s=5.0, quiet_s=0.1) == 0   # nothing left
        assert rec.drain(ex, timeout_s=5.0, give_up=lambda: True) == 0
        rec.close()
    finally:
        ex.shutdown(timeout_sec=1.0)
        rec.destroy_node()
        ros_node.node.destroy_publisher(pub)
    msgs, _ = _read_all(out)
    assert [float(m.position[0]) for _, m in msgs[topic]] == [float(k) for k in range(n)]


@pytest.mark.ros
@pytest.mark.parametrize('kind', ['events', 'single'])
def test_recorder_takes_in_batches_in_time_order_with_the_receive_time(
        tmp_path, ros_node, kind):
    """The recording subscriptions are out of the executor's reach (no message reaches a
    callback, with either executor), the take timer writes every message, the file is in
    log-time order across topics, and ``log_time`` is DDS's receive time: after the
    publish, and well before the take (the timer's period is 0.1 s here; stamped at
    the take, the median delay would be about half of that)."""
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from rail_msgs_py.executor import make_executor
    from rail_recorder.recorder_node import RecorderNode
    names, n = ['/rail_test/take_a_' + kind, '/rail_test/take_b_' + kind], 300
    pubs = [ros_node.node.create_publisher(JointState, t, _reliable(n)) for t in names]
    out = tmp_path / 'take.mcap'
    rec = RecorderNode('rec_take_' + kind, context=ros_node.context, parameter_overrides=[
        Parameter('output', value=str(out)), Parameter('topics', value=names),
        Parameter('take_period_s', value=0.1), Parameter('nice', value=0)])
    ex = make_executor(kind, context=ros_node.context)
    ex.add_node(rec)
    sent = {}
    try:
        deadline = time.monotonic() + 20
        while min(p.get_subscription_count() for p in pubs) < 1 and \
                time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        assert min(p.get_subscription_count() for p in pubs) == 1
        meas = convert.JointStateWriter(channels.MEASUREMENT_CHANNELS)
        for k in range(n):
            for i, p in enumerate(pubs):
                sent[(i, k)] = time.time_ns()
                p.publish(meas.fill_serialized(np.full(8, float(k)), k * 1_000_000))
            ex.spin_once(timeout_sec=0.001)         # the take timer runs in between
        assert rec.drain(ex, timeout_s=30.0, quiet_s=0.25) >= 0
        assert rec.dispatched == 0                  # no executor callback wrote any
        assert rec.lost() == {t: 0 for t in names}
        rec.close()
    finally:
        ex.shutdown(timeout_sec=1.0)
        rec.destroy_node()
        for p in pubs:
            ros_node.node.destroy_publisher(p)
    from rail_core.bag.info import bag_info
    assert {t['topic']: t['lost'] for t in bag_info(out)['topics']} == {t: 0 for t in names}
    with open(out, 'rb') as f:
        reader = make_reader(f)
        rows = [(ch.topic, msg.log_time, header_stamp_ns(msg.data))
                for _, ch, msg in reader.iter_messages(log_time_order=False)]
    assert len(rows) == 2 * n
    log = np.array([r[1] for r in rows])
    assert np.all(np.diff(log) >= 0), 'the file is not in log-time order'
    delay = np.array([t - sent[(names.index(topic), stamp // 1_000_000)]
                      for topic, t, stamp in rows])
    assert delay.min() >= 0, 'logged before it was published'
    assert np.median(delay) < 20e6, f'median delay {np.median(delay) / 1e6:.1f} ms'


@pytest.mark.ros
def test_recorder_counts_what_its_full_queue_dropped(tmp_path, ros_node):
    """A recorder that falls queue_depth messages behind best-effort publishers loses the
    oldest (DDS drops them from its queue); the gap in the publisher's sequence numbers
    counts them, and a topic with two publishers interleaving is reported as not judged,
    not as losses."""
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from rail_msgs_py.executor import make_executor
    from rail_recorder.recorder_node import RecorderNode, lost_summary
    one, two = '/rail_test/lost_one', '/rail_test/lost_two'
    best_effort = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
    pub = ros_node.node.create_publisher(JointState, one, best_effort)
    pubs2 = [ros_node.node.create_publisher(JointState, two, best_effort)
             for _ in range(2)]
    rec = RecorderNode('rec_lost', context=ros_node.context, parameter_overrides=[
        Parameter('output', value=str(tmp_path / 'lost.mcap')),
        Parameter('topics', value=[one, two]), Parameter('queue_depth', value=5),
        Parameter('nice', value=0)])
    ex = make_executor(context=ros_node.context)
    ex.add_node(rec)
    meas = convert.JointStateWriter(channels.MEASUREMENT_CHANNELS)
    try:
        deadline = time.monotonic() + 20
        while (pub.get_subscription_count() < 1 or
               min(p.get_subscription_count() for p in pubs2) < 1) and \
                time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        data = meas.fill_serialized(np.zeros(8), 0)
        pub.publish(data)                       # the first one is taken: the baseline
        assert pub.wait_for_all_acked(Duration(seconds=20))
        assert rec.drain(ex, timeout_s=10.0, quiet_s=0.1) == 1
        assert rec.lost() == {one: 0, two: 0}
        for _ in range(50):                      # the recorder does not take meanwhile
            pub.publish(data)
        for _ in range(3):                       # two publishers, far apart in numbers
            pubs2[0].publish(data)
        for _ in range(3):
            pubs2[1].publish(data)
            pubs2[0].publish(data)
        for p in (pub, *pubs2):
            assert p.wait_for_all_acked(Duration(seconds=20))
        assert rec.drain(ex, timeout_s=10.0, quiet_s=0.1) == 5 + 5
        assert rec.lost() == {one: 45, two: None}
        text = lost_summary(rec.lost())
        assert text.startswith(f'LOST 45 message(s) before they were taken: {one}: 45')
        assert f'not judged (several publishers or a restart): {two}' in text
    finally:
        ex.shutdown(timeout_sec=1.0)
        rec.destroy_node()
        for p in (pub, *pubs2):
            ros_node.node.destroy_publisher(p)
    # the bag says so too (rail bag info: the 'lost' column and a warning)
    from rail_core.bag.info import bag_info
    info = bag_info(tmp_path / 'lost.mcap')
    assert {t['topic']: t['lost'] for t in info['topics']} == {one: 45, two: 'unknown'}
    assert f'{one}: 45 message(s) lost by the recorder before it took them' in \
        info['warnings']
    assert lost_summary({one: 0}) == 'no message lost (1 topic(s) checked by sequence number)'


@pytest.mark.ros
def test_recorder_holds_what_came_after_the_take_began(tmp_path, ros_node):
    """A message received after a take's cut-off waits for the next take, so one topic's
    late message cannot precede, in the file, an earlier one of another topic."""
    from rclpy.parameter import Parameter
    from rail_recorder.recorder_node import RecorderNode
    out = tmp_path / 'held.mcap'
    rec = RecorderNode('rec_held', context=ros_node.context, parameter_overrides=[
        Parameter('output', value=str(out)), Parameter('topics', value=['/rail_test/held']),
        Parameter('types', value=['sensor_msgs/msg/JointState'])])
    try:
        rec._writer.add_topic('/rail_test/a', 'sensor_msgs/msg/JointState')
        rec._writer.add_topic('/rail_test/b', 'sensor_msgs/msg/JointState')
        # one take: b's message came after the cut-off (25), a's before it
        assert rec._write_batch([(30, '/rail_test/b', _joint_state_cdr(30)),
                                 (10, '/rail_test/a', _joint_state_cdr(10)),
                                 (20, '/rail_test/b', _joint_state_cdr(20))], 25) == 2
        # the next take brings a message of a received at 27, before b's held one
        assert rec._write_batch(rec._held + [(27, '/rail_test/a', _joint_state_cdr(27))],
                                None) == 2
        assert rec._held == []
        rec._held = [(40, '/rail_test/a', _joint_state_cdr(40))]
        assert rec.take_held() == 1
    finally:
        rec.destroy_node()
    with open(out, 'rb') as f:
        got = [(ch.topic, m.log_time) for _, ch, m in
               make_reader(f).iter_messages(log_time_order=False)]
    assert got == [('/rail_test/a', 10), ('/rail_test/b', 20), ('/rail_test/a', 27),
                   ('/rail_test/b', 30), ('/rail_test/a', 40)]


@pytest.mark.ros
def test_recorder_sigterm_also_finishes_the_bag(tmp_path, ros_env, ros_node, publishers):
    pubs, diag = publishers
    out, proc = _recorder(tmp_path, ros_env, 'sigterm')
    with proc:
        assert _wait_matched(ros_node, pubs, 'sigterm'), proc.output()
        _publish(pubs, diag, 0, 20)
        assert wait_for(lambda: count_flushed(out).get(topics.MEASUREMENTS) == 20, 20)
        assert proc.stop(signal.SIGTERM) == 0, proc.output()
    assert scan(out).complete
    msgs, _ = _read_all(out)
    assert len(msgs[topics.MEASUREMENTS]) == 20


@pytest.mark.ros
def test_recorder_killed_with_sigkill_leaves_everything_flushed_readable(
        tmp_path, ros_env, ros_node, publishers):
    pubs, diag = publishers
    out, proc = _recorder(tmp_path, ros_env, 'sigkill', '-p', 'chunk_size:=100000000')
    with proc:
        assert _wait_matched(ros_node, pubs, 'sigkill'), proc.output()
        _publish(pubs, diag, 0, 150)
        assert wait_for(lambda: count_flushed(out).get(topics.MEASUREMENTS) == 150, 20), \
            (count_flushed(out), proc.output())
        _publish(pubs, diag, 150, 150)            # in flight / unflushed when killed
        proc.stop(signal.SIGKILL)
    assert proc.proc.returncode == -signal.SIGKILL

    res = scan(out)                               # streaming read to the truncation point
    assert not res.complete
    n = res.counts()[topics.MEASUREMENTS]
    assert 150 <= n <= 300
    with open(out, 'rb') as f:                    # the seeking reader needs the footer...
        with pytest.raises(Exception):
            list(make_reader(f).iter_messages())
    rep = recover(out)                            # ...so rebuild summary + footer
    msgs, _ = _read_all(rep.path)
    assert [float(m.position[0]) for _, m in msgs[topics.MEASUREMENTS]] == \
        [float(k) for k in range(n)]
    with open(rep.path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_summary().statistics.message_count == rep.message_count
        assert sum(1 for _ in reader.iter_decoded_messages()) == rep.message_count


@pytest.mark.ros
def test_recorder_refuses_bad_parameters_with_a_reason(tmp_path, ros_env):
    for params, reason in ((['-p', 'flush_period_s:=0.0'], 'flush_period_s'),
                           (['-p', 'compression:=gzip'], 'compression'),
                           (['-p', 'nice:=25'], 'nice: must be an integer 0..19'),
                           (['-p', 'take_period_s:=2.0'], 'take_period_s: must be in (0, 1]'),
                           (['-p', 'topics:=[rail/x]'], "topics: 'rail/x' is not a fully"),
                           (['-p', "types:=['std_msgs/msg/String']"], 'types')):
        out = tmp_path / 'bad.mcap'
        proc = NodeProcess(python_module_cmd('rail_recorder.recorder_node', '-p',
                                             f'output:={out}', *params),
                           ros_env, tmp_path / 'bad.log')
        rc = proc.proc.wait(timeout=20)
        proc.stop()
        assert rc == 2, proc.output()
        assert f'recorder: error: {reason}' in proc.output()
        assert not out.exists()


@pytest.mark.ros
def test_typed_topic_without_publisher_still_gets_an_empty_channel(tmp_path, ros_node):
    from rclpy.parameter import Parameter
    from rail_recorder.recorder_node import RecorderNode
    out = tmp_path / 'empty.mcap'
    node = RecorderNode(
        'rec_empty', context=ros_node.context, parameter_overrides=[
            Parameter('output', value=str(out)),
            Parameter('topics', value=['/test_empty/none']),
            Parameter('types', value=['std_msgs/msg/Float64MultiArray'])])
    try:
        assert node.bag_path == out
        ros_node.spin_until(lambda: False, 0.3)
    finally:
        node.destroy_node()                       # closes the bag
    _, conns = _read_all(out)
    assert conns['/test_empty/none'].msgtype == 'std_msgs/msg/Float64MultiArray'
    assert conns['/test_empty/none'].msgcount == 0


@pytest.mark.ros
def test_recorder_declares_exactly_its_schema(tmp_path, ros_node):
    """In process: the recorder declares its schema and nothing else (besides what rclpy
    declares on every node): names, types, descriptions, read-only flags; a set at run
    time is refused (all are read-only), a refused value at start names its reason."""
    from rclpy.parameter import Parameter
    from rail_recorder.recorder_node import SCHEMA, RecorderNode
    kinds = {'bool': 1, 'integer': 2, 'double': 3, 'string': 4, 'string_array': 9}
    overrides = [Parameter('output', value=str(tmp_path / 'schema.mcap')),
                 Parameter('topics', value=['/test_schema/none']), Parameter('nice', value=0)]
    node = RecorderNode('rec_schema', context=ros_node.context, parameter_overrides=overrides)
    try:
        rclpys_own = set(ros_node.node.list_parameters([], 0).names)
        assert set(node.list_parameters([], 0).names) == set(SCHEMA.names) | rclpys_own
        for p in SCHEMA:
            d = node.describe_parameter(p.name)
            assert d.type == kinds[p.kind] and d.read_only == p.read_only, p.name
            assert d.description == p.description != '', p.name
        r = node.set_parameters([Parameter('queue_depth', value=10)])[0]
        assert not r.successful and r.reason == 'Trying to set a read-only parameter: queue_depth.'
    finally:
        node.destroy_node()
    for name, value, reason in (('nice', 25, 'nice: must be an integer 0..19, got 25'),
                                ('compression', 'gzip', "compression must be one of 'lz4', "
                                 "'none' or 'zstd', got 'gzip'"),
                                ('chunk_size', 1.5, 'chunk_size must be an integer, got 1.5'),
                                ('topics', [], 'topics: no topic to record')):
        with pytest.raises(ValueError, match=re.escape(reason)):
            RecorderNode('rec_schema_bad', context=ros_node.context,
                         parameter_overrides=overrides + [Parameter(name, value=value)])


# ----------------------------------------------------------------------------- lock-step
def _busy_loops(n: int, seconds: float) -> list:
    """``n`` processes spinning a core each, each in its own process group, ended by
    ``timeout`` after ``seconds`` at the latest (:func:`_end_busy_loops` ends them)."""
    import subprocess
    return [subprocess.Popen(['timeout', str(int(seconds)), 'sh', '-c', 'while :; do :; done'],
                             start_new_session=True) for _ in range(n)]


def _end_busy_loops(procs: list) -> None:
    """Kill each busy loop's process group (``timeout`` and the shell it runs)."""
    import os
    for p in procs:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        p.wait()


@pytest.mark.ros
def test_lockstep_run_under_load_with_a_stalled_recorder_records_every_sample(
        tmp_path, ros_env):
    """A lock-step run has no deadline: beside two busy loops, and with the recorder
    stopped (SIGSTOP) for longer than a keep-last writer history of the lock-step topics
    lasts (1000 samples at 1 kHz), every stamped topic holds every sample, the last ones
    too (the nodes wait for the recorder's acknowledgements before they exit), and
    ``rail bag info`` says the bag is complete with its duration and rate from the
    stamps."""
    import os
    import subprocess
    from rail_core.bag.info import bag_info
    from rail_bringup.launcher import params_dir
    rate = yaml.safe_load((params_dir() / 'sim.yaml').read_text())[
        'rail_sim']['ros__parameters']['rate_hz']
    duration, stall_s = 4.0, 2.5
    n = int(round(duration * rate))
    bag, log_path = tmp_path / 'loaded.mcap', tmp_path / 'launch.log'
    busy = _busy_loops(2, 240)
    recorder_pid = None
    log = open(log_path, 'w+')
    try:
        launch = subprocess.Popen(
            [sys.executable, '-m', 'rail_bringup.launcher', '--mode', 'lockstep',
             '--duration', str(duration), '--run-in', '0', '--bag', str(bag)], env=ros_env,
            stdout=log,
            stderr=subprocess.STDOUT, start_new_session=True)

        def output():
            log.flush()
            return log_path.read_text()
        assert wait_for(lambda: 'lock-step start' in output() or launch.poll() is not None,
                        180), output()
        m = re.search(r'started recorder \(pid (\d+)\)', output())
        assert m, output()
        recorder_pid = int(m.group(1))
        os.kill(recorder_pid, signal.SIGSTOP)       # the slowest reader there can be
        time.sleep(stall_s)
        os.kill(recorder_pid, signal.SIGCONT)
        assert launch.wait(timeout=600) == 0, output()
    finally:
        if recorder_pid is not None:
            try:
                os.kill(recorder_pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
        _end_busy_loops(busy)
        log.close()
    stamps, copies = {}, {}
    with open(bag, 'rb') as f:
        for _, channel, message in make_reader(f).iter_messages():
            stamp = header_stamp_ns(message.data)
            stamps.setdefault(channel.topic, []).append(stamp)
            copies.setdefault((channel.topic, stamp), set()).add(bytes(message.data))
    grid = [int(round(k * 1e9 / rate)) for k in range(n)]
    for topic in (topics.MEASUREMENTS, topics.ACTUATOR_FORCES_STAMPED, topics.PLANT_FORCES,
                  topics.COMFORT_ACCELERATIONS):
        got = stamps.get(topic, [])
        assert sorted(set(got)) == grid, (topic, len(got), len(set(got)), log_path.read_text())
    # the simulator's own outputs once each; a sample it re-sent (its command late) is in
    # the bag twice, and so is the controller's answer to it when both copies reached the
    # controller: the same message again, never a second, different one
    for topic in (topics.PLANT_FORCES, topics.COMFORT_ACCELERATIONS):
        assert len(stamps[topic]) == n, topic
    for topic in (topics.MEASUREMENTS, topics.ACTUATOR_FORCES_STAMPED):
        differing = [s for s in grid if len(copies[(topic, s)]) > 1]
        assert not differing, (topic, differing[:10])
    info = bag_info(bag)
    assert info['complete'] and info['mode'] == 'lockstep', info['warnings']
    assert info['duration_s'] == pytest.approx((n - 1) / rate)
    assert info['rate_hz'] == pytest.approx(rate)
    assert 'no message lost' in log_path.read_text()


_HOLDING_READER = """
import sys, time, rclpy
from sensor_msgs.msg import JointState
from rail_msgs_py import qos
from rail_msgs_py.executor import make_executor
from rail_recorder.mcap_bag import header_stamp_ns
topic, n = sys.argv[1], int(sys.argv[2])
rclpy.init()
node = rclpy.create_node('holding_reader')
got = []
node.create_subscription(JointState, topic, lambda d: got.append(header_stamp_ns(d)),
                         qos.adapt_request_to_offers([qos.LOCKSTEP_QOS]), raw=True)
ex = make_executor()
ex.add_node(node)
print('ready', flush=True)
sys.stdin.readline()                     # holds back (no spinning) until told to take
t_end = time.monotonic() + 120
while len(got) < n and time.monotonic() < t_end:
    ex.spin_once(timeout_sec=0.05)
ok = got == [k * 1_000_000 for k in range(n)]
print('result', len(got), len(set(got)), ok, flush=True)
"""


@pytest.mark.ros
def test_publish_waiting_holds_a_sample_until_a_full_reader_takes(ros_node, ros_env):
    """A keep-all writer whose reader (another process) holds back refuses a publish once
    the reader's and its own history are full; publish_waiting retries until it is
    accepted (the reader is told to take at the first refusal), and the reader then has
    every sample, in order, none twice."""
    import subprocess
    from sensor_msgs.msg import JointState
    topic, n = '/rail_test/keep_all', 30000
    reader = subprocess.Popen([sys.executable, '-c', _HOLDING_READER, topic, str(n)],
                              env=ros_env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              text=True)
    pub = ros_node.node.create_publisher(JointState, topic, qos.LOCKSTEP_QOS)
    meas = convert.JointStateWriter(channels.MEASUREMENT_CHANNELS)
    refused = []

    def on_refused(i, k):
        if not refused:
            reader.stdin.write('take\n')
            reader.stdin.flush()
        refused.append((k, i))

    try:
        assert reader.stdout.readline() == 'ready\n'
        assert ros_node.spin_until(lambda: pub.get_subscription_count() >= 1, 20)
        ros_node.spin_until(lambda: False, 0.3)
        for k in range(n):
            qos.publish_waiting(pub, meas.fill_serialized(np.zeros(8), k * 1_000_000),
                                on_refused=lambda i, k=k: on_refused(i, k))
        assert refused, 'the writer never refused: the histories are larger than the test'
        out, _ = reader.communicate(timeout=180)
        assert f'result {n} {n} True' in out, out
    finally:
        if reader.poll() is None:
            reader.kill()
            reader.wait()
        ros_node.node.destroy_publisher(pub)
