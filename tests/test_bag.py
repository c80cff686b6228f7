"""Bag analysis and playback: bulk decoding, indices, robustness, CLI, replay.

Synthetic runs are written with the recorder's :class:`Ros2McapWriter` (real MCAP, real
CDR from rclpy ``serialize_message``; for the rosbags deserialisation check, CDR from
rosbags' own serializer, since rclpy's buffers carry trailing bytes rosbags refuses).
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock

from rail_core import comfort
from rail_core.bag import analysis as bag_analysis
from rail_core.bag import reader as bag_reader
from rail_core.bag.reader import BagError, BagReader, decode_message, read_topics
from rail_core.cli import main as rail_main
from rail_msgs_py import channels, convert, qos, topics
from rail_recorder.mcap_bag import Ros2McapWriter

sys.path.insert(0, str(Path(__file__).parent))
from ros_helpers import ros_env, ros_node  # noqa: E402,F401

FS = 250.0
SECONDS = 8.0
T0_LOG = 1_700_000_000_000_000_000


# ----------------------------------------------------------------------------- bag making
def signals(seconds=SECONDS, fs=FS, seed=0, acc_gain=1.0, defl_gain=1.0):
    """Band-limited random accelerations, sinusoidal deflections, forces."""
    rng = np.random.default_rng(seed)
    n = int(round(seconds * fs))
    t = np.arange(n) / fs
    kernel = np.hanning(9) / np.hanning(9).sum()
    acc = np.column_stack([np.convolve(rng.standard_normal(n), kernel, 'same') * 0.3
                           + 0.2 * np.sin(2 * np.pi * (1.0 + i) * t) for i in range(4)])
    defl = np.column_stack([0.01 * np.sin(2 * np.pi * 1.3 * t + i) + 0.001 * i
                            for i in range(4)])
    y = np.column_stack([acc[:, 0], acc[:, 1], defl[:, 0], defl[:, 1],
                         acc[:, 2], acc[:, 3], defl[:, 2], defl[:, 3]])
    y[:, [0, 1, 4, 5]] *= acc_gain
    y[:, [2, 3, 6, 7]] *= defl_gain
    u = 1000.0 * np.column_stack([np.cos(2 * np.pi * 0.7 * t + i) for i in range(4)])
    cmf = np.column_stack([np.convolve(rng.standard_normal(n), kernel, 'same') * 0.2
                           for _ in channels.COMFORT_CHANNELS]) * acc_gain
    return t, y, u, cmf


def diag_cdr(stamp_ns, values, level=0, name='rail_controller: loop', message='running'):
    st = DiagnosticStatus(name=name, message=message, hardware_id='rail_controller')
    st.level = bytes([level])
    st.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
    arr = DiagnosticArray()
    arr.header.stamp = convert.stamp_from_ns(stamp_ns)
    arr.status = [st]
    return serialize_message(arr)


def write_run(path, seconds=SECONDS, fs=FS, seed=0, acc_gain=1.0, defl_gain=1.0,
              chunk_size=16384, comfort_topic=True, plant=True, diag=True, stamped=True,
              plain=True, clock=True, names=None, topic_names=None, shuffle=False,
              velocity=None):
    """A synthetic run; returns the signals written (t, y, u, comfort).

    ``velocity``: (n, 8) values for the measurements' velocity[] (default none).
    """
    t, y, u, cmf = signals(seconds, fs, seed, acc_gain, defl_gain)
    tn = topic_names or {}
    name = {k: tn.get(k, k) for k in topics.TOPICS}
    rng = np.random.default_rng(seed + 100)
    with Ros2McapWriter(path, chunk_size=chunk_size) as w:
        w.add_topic(name[topics.MEASUREMENTS], topics.JOINT_STATE, [qos.LOCKSTEP_QOS])
        if plain:
            w.add_topic(name[topics.ACTUATOR_FORCES], topics.FLOAT64_MULTI_ARRAY)
        if stamped:
            w.add_topic(name[topics.ACTUATOR_FORCES_STAMPED], topics.JOINT_STATE)
        if comfort_topic:
            w.add_topic(name[topics.COMFORT_ACCELERATIONS], topics.JOINT_STATE)
        if plant:
            w.add_topic(name[topics.PLANT_FORCES], topics.JOINT_STATE)
        if diag:
            w.add_topic(topics.DIAGNOSTICS, topics.DIAGNOSTIC_ARRAY)
        if clock:
            w.add_topic(topics.CLOCK, topics.CLOCK_TYPE)
        for k in range(t.size):
            st = int(round(k * 1e9 / fs))
            lt = T0_LOG + st
            msgs = []
            js = convert.joint_state(y[k], names or channels.MEASUREMENT_CHANNELS, st)
            if velocity is not None:
                js.velocity = [float(v) for v in velocity[k]]
            msgs.append((name[topics.MEASUREMENTS], serialize_message(js)))
            if plain:
                msgs.append((name[topics.ACTUATOR_FORCES],
                             serialize_message(convert.forces_to_command(u[k]))))
            if stamped:
                msgs.append((name[topics.ACTUATOR_FORCES_STAMPED],
                             serialize_message(convert.forces_to_stamped(u[k], st))))
            if comfort_topic:
                msgs.append((name[topics.COMFORT_ACCELERATIONS], serialize_message(
                    convert.joint_state(cmf[k], channels.COMFORT_CHANNELS, st))))
            if plant:
                msgs.append((name[topics.PLANT_FORCES],
                             serialize_message(convert.forces_to_stamped(u[k], st))))
            if clock:
                msgs.append((topics.CLOCK, serialize_message(Clock(clock=convert.stamp_from_ns(
                    st)))))
            if diag and k % int(fs / 2) == 0:
                msgs.append((topics.DIAGNOSTICS, diag_cdr(st, {
                    'deadline_misses_total': k // 100, 'rejected_total': 1 if k > 0 else 0,
                    'watchdog_trips': 0, 'watchdog': 'running', 'window_deadline_misses': 1,
                    'mode': 'realtime'})))
            if shuffle:
                rng.shuffle(msgs)
            for j, (topic, data) in enumerate(msgs):
                w.write(topic, data, lt + 1000 * j)
    return t, y, u, cmf


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp('bags')
    out = {'dir': d}
    out['passive'] = d / 'passive.mcap'
    out['passive_sig'] = write_run(out['passive'], seed=1)
    out['active'] = d / 'active.mcap'
    out['active_sig'] = write_run(out['active'], seed=1, acc_gain=0.5, defl_gain=2.0,
                                  shuffle=True)
    return out


def rail_json(capsys, *argv):
    capsys.readouterr()
    code = rail_main([str(a) for a in argv])
    out = capsys.readouterr()
    assert code == 0, out.err
    return json.loads(out.out), out.err


# ----------------------------------------------------------------------------- decoding
def test_topic_and_channel_names_agree_with_the_message_layer():
    for name in ('MEASUREMENTS', 'ACTUATOR_FORCES', 'ACTUATOR_FORCES_STAMPED',
                 'COMFORT_ACCELERATIONS', 'PLANT_FORCES', 'DIAGNOSTICS'):
        assert getattr(bag_analysis, name) == getattr(topics, name)
    assert bag_analysis.ACTUATOR_CHANNELS == channels.ACTUATOR_CHANNELS
    for t, typ in bag_analysis.EXPECTED_TYPES.items():
        assert topics.TOPICS[t].msg_type == typ
    assert 'rclpy' not in open(bag_reader.__file__).read().split('"""', 2)[2]
    assert 'import rclpy' not in open(bag_analysis.__file__).read()


def _generic_all(path):
    """Every message decoded by mcap + mcap_ros2 (the generic decoder)."""
    out = {}
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, ch, msg, dec in reader.iter_decoded_messages(log_time_order=False):
            out.setdefault(ch.topic, []).append((msg.log_time, dec))
    return out


def test_bulk_decoding_equals_mcap_ros2_message_for_message(bags):
    """Shuffled interleaving (non-uniform offsets) and many chunks: same stamps, names,
    values, diagnostics; the bulk path did the work."""
    path = bags['active']
    reader = BagReader(path)
    data = reader.read()
    assert reader.complete and not reader.warnings
    assert reader.stats['bulk'] > 0.95 * sum(s.n for s in data.values())
    assert reader.stats['chunks'] > 20
    gen = _generic_all(path)
    assert set(gen) == set(data)
    for topic, msgs in gen.items():
        s = data[topic]
        assert s.n == len(msgs), topic
        assert np.array_equal(s.log_time_ns, [m[0] for m in msgs])
        for i, (lt, dec) in enumerate(msgs):
            if s.msg_type == bag_reader.JOINT_STATE:
                assert s.stamp_ns[i] == dec.header.stamp.sec * 10**9 + dec.header.stamp.nanosec
                assert s.names == tuple(dec.name)
                for fld in ('position', 'velocity', 'effort'):
                    got = s.fields[fld][i] if fld in s.fields else np.zeros(0)
                    assert np.array_equal(got, np.asarray(getattr(dec, fld), float)), \
                        (topic, i, fld)
            elif s.msg_type == bag_reader.FLOAT64_MULTI_ARRAY:
                assert np.array_equal(s.fields['data'][i], dec.data)
                assert s.stamp_ns[i] == lt
            elif s.msg_type == bag_reader.CLOCK_TYPE:
                assert s.stamp_ns[i] == dec.clock.sec * 10**9 + dec.clock.nanosec
            else:
                m = s.messages[i]
                assert m['stamp_ns'] == dec.header.stamp.sec * 10**9 + dec.header.stamp.nanosec
                st, dst = m['status'][0], dec.status[0]
                assert (st['name'], st['message'], st['level']) == (dst.name, dst.message,
                                                                    dst.level)
                assert st['values'] == {kv.key: kv.value for kv in dst.values}


def test_generic_decoder_matches_bulk_and_handles_layout_changes(tmp_path):
    """A channel list that changes mid-chunk (same length: a swap) goes to the generic
    decoder, split into segments; read() refuses to glue them with a clear error."""
    path = tmp_path / 'swap.mcap'
    names = list(channels.MEASUREMENT_CHANNELS)
    swapped = names.copy()
    swapped[0], swapped[1] = swapped[1], swapped[0]      # same byte length, other bytes?
    swapped[1], swapped[4] = swapped[4], swapped[1]
    with Ros2McapWriter(path, chunk_size=1 << 20) as w:
        w.add_topic(topics.MEASUREMENTS, topics.JOINT_STATE)
        for k in range(40):
            nm = names if k < 25 else swapped
            w.write(topics.MEASUREMENTS, serialize_message(convert.joint_state(
                np.full(8, float(k)), nm, k * 1000)), T0_LOG + k)
    r = BagReader(path)
    segs = [s for b in r.iter_batches() for s in b.get(topics.MEASUREMENTS, [])]
    assert [s.n for s in segs] == [25, 15]
    assert segs[0].names == tuple(names) and segs[1].names == tuple(swapped)
    assert np.array_equal(segs[1].fields['position'][:, 0], np.arange(25, 40.0))
    assert r.stats['generic'] == 40
    with pytest.raises(BagError, match='layout changes at message 25'):
        read_topics(path)


def test_decode_message_rejects_malformed_cdr():
    good = serialize_message(convert.measurements_to_msg(np.arange(8.0), 5))
    m = decode_message('sensor_msgs/JointState', good)
    assert m['stamp_ns'] == 5 and np.array_equal(m['position'], np.arange(8.0))
    with pytest.raises(BagError, match='truncated'):
        decode_message(topics.JOINT_STATE, good[:100])
    with pytest.raises(BagError, match='encapsulation'):
        decode_message(topics.JOINT_STATE, b'\x07\x07' + good[2:])
    with pytest.raises(BagError, match='no decoder'):
        decode_message('geometry_msgs/msg/Twist', good)


def test_bags_open_with_rosbags_and_mcap(tmp_path, bags):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    # our bag (rclpy CDR): rosbags opens it and lists the same topics and counts
    data, _ = read_topics(bags['passive'])
    with AnyReader([Path(bags['passive'])]) as reader:
        counts = {}
        for conn, _, _ in reader.messages():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
    assert counts == {t: s.n for t, s in data.items()}
    with open(bags['passive'], 'rb') as f:
        assert make_reader(f).get_summary().statistics.message_count == sum(counts.values())
    # exact CDR from rosbags' serializer: rosbags deserialises, our reader agrees
    ts = get_typestore(Stores.ROS2_JAZZY)
    JS, Header, Time = (ts.types[n] for n in ('sensor_msgs/msg/JointState',
                                              'std_msgs/msg/Header',
                                              'builtin_interfaces/msg/Time'))
    path = tmp_path / 'rosbags_cdr.mcap'
    with Ros2McapWriter(path) as w:
        w.add_topic(topics.MEASUREMENTS, topics.JOINT_STATE)
        for k in range(30):
            w.write(topics.MEASUREMENTS, ts.serialize_cdr(JS(
                header=Header(stamp=Time(sec=0, nanosec=k * 4_000_000), frame_id=''),
                name=list(channels.MEASUREMENT_CHANNELS), position=np.full(8, k * 0.5),
                velocity=np.zeros(0), effort=np.zeros(0)), topics.JOINT_STATE), T0_LOG + k)
    s = read_topics(path)[0][topics.MEASUREMENTS]
    with AnyReader([path]) as reader:
        msgs = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()]
    assert len(msgs) == s.n == 30
    for i, m in enumerate(msgs):
        assert np.array_equal(m.position, s.fields['position'][i])
        assert m.header.stamp.nanosec == s.stamp_ns[i]


# ----------------------------------------------------------------------------- analysis
def test_wz_from_bag_equals_comfort_of_the_signal_written(bags):
    # the whole synthetic run (it has no run-in: it does not start at rest)
    result, run, _ = bag_analysis.analyze(bags['passive'], run_in_s=0.0)
    t, y, u, cmf = bags['passive_sig']
    r = result['run']
    assert r['fs_hz'] == pytest.approx(FS) and r['samples'] == t.size
    rows = {c['channel']: c for c in r['comfort']}
    assert len(rows) == 4 + len(channels.COMFORT_CHANNELS)
    for j, name in enumerate(channels.MEASUREMENT_CHANNELS):
        if name.startswith('acc_'):
            assert rows[name]['wz'] == pytest.approx(comfort.ride_index_wz(y[:, j], FS, 'z'),
                                                     rel=1e-12)
            assert rows[name]['crest_factor'] == pytest.approx(
                comfort.crest_factor(y[:, j], FS, 'z'), rel=1e-12)
            assert rows[name]['a_w_iso'] == pytest.approx(comfort.a_w_iso(y[:, j], FS, 'z'),
                                                          rel=1e-12)
    for j, name in enumerate(channels.COMFORT_CHANNELS):
        d = 'y' if '_lat_' in name else 'z'
        assert rows[name]['direction'] == d
        assert rows[name]['wz'] == pytest.approx(comfort.ride_index_wz(cmf[:, j], FS, d),
                                                 rel=1e-12)
    nmv = {c['point']: c for c in r['n_mv']}
    c = list(channels.COMFORT_CHANNELS)
    ref = comfort.n_mv(FS, az=cmf[:, c.index('acc_vert_car_centre')],
                       ay=cmf[:, c.index('acc_lat_car_centre')])
    assert nmv['car_centre']['n_mv'] == pytest.approx(ref, rel=1e-12)
    assert nmv['car_centre']['label'] == 'C_C'
    defl = {d['channel']: d for d in r['deflection']}
    assert defl['defl_rear_left']['max_abs_m'] == np.max(np.abs(y[:, 7]))
    fp = r['force_power']
    assert fp['source'] == topics.PLANT_FORCES
    assert 'differentiated' in fp['deflection_rate_source']
    f = {a['channel']: a for a in fp['actuators']}
    assert f['act_front_right']['max_abs_n'] == pytest.approx(np.max(np.abs(u[:, 0])))
    p_ref = u[:, 0] * np.gradient(y[:, 2], t)
    assert f['act_front_right']['power_mean_w'] == pytest.approx(np.mean(p_ref), rel=1e-9,
                                                                abs=1e-9)
    assert f['act_front_right']['power_max_abs_w'] == pytest.approx(np.max(np.abs(p_ref)))


def test_ratios_in_table_9_2_layout(bags, capsys):
    res, err = rail_json(capsys, 'bag', 'analyze', bags['active'], '--baseline',
                         bags['passive'], '--json')
    rt = res['ratios']
    assert rt['columns'][:4] == list(bag_analysis.POSITIONS)
    assert 'car_centre (z)' in rt['columns'] and 'bogie1_right (y)' in rt['columns']
    # acc halved -> Wz ratio 0.5^0.3 exactly (Wz is homogeneous of degree 0.3)
    for v in rt['rows']['wz_ratio']:
        assert v == pytest.approx(0.5 ** 0.3, rel=1e-9)
    assert rt['rows']['defl_ratio'][:4] == pytest.approx([2.0] * 4, rel=1e-12)
    assert rt['rows']['defl_ratio'][4:] == [None] * (len(rt['columns']) - 4)
    u = bags['active_sig'][2]
    assert rt['rows']['control_signal_n'][:4] == pytest.approx(np.max(np.abs(u), axis=0))
    # human table
    assert rail_main(['bag', 'analyze', str(bags['active']), '--baseline',
                      str(bags['passive'])]) == 0
    out = capsys.readouterr().out
    assert 'Wz_active/Wz_passive' in out and 'Defl_active/Defl_passive' in out
    assert 'Control signal [N]' in out


def test_loop_health_reads_the_controller_keys(bags):
    result, _, _ = bag_analysis.analyze(bags['passive'])
    lh = result['run']['loop_health']
    n_reports = int(SECONDS * FS) // int(FS / 2)
    last_k = (n_reports - 1) * int(FS / 2)
    s = lh['summary']
    assert s['reports'] == n_reports
    assert s['deadline_misses'] == last_k // 100        # cumulative key: last value
    assert s['rejects'] == 1 and s['watchdog_events'] == 0
    st = lh['statuses'][0]
    assert st['numeric']['window_deadline_misses']['sum'] == n_reports
    assert 'mode' not in st['numeric']                   # non-numeric keys are skipped
    # any publisher's numeric keys; stale watchdog reports counted
    msgs = [{'status': [{'name': 'x', 'level': 2, 'message': 'stale', 'hardware_id': '',
                         'values': {'foo': '3.5', 'watchdog': 'stale',
                                    'window_rejected': '2'}}]}] * 3
    lh = bag_analysis.loop_health(msgs)
    assert lh['summary']['watchdog_stale_reports'] == 3
    assert lh['summary']['rejects'] == 6 and lh['summary']['deadline_misses'] is None
    assert lh['statuses'][0]['numeric']['foo'] == {'last': 3.5, 'max': 3.5, 'sum': 10.5}
    assert lh['statuses'][0]['levels'] == {'ERROR': 3}


def test_recorded_velocity_is_used_for_power(tmp_path):
    t, y, u, _ = signals(4.0, FS, 3)
    path = tmp_path / 'vel.mcap'
    write_run(path, 4.0, FS, 3, comfort_topic=False, plant=False, diag=False, clock=False,
              stamped=False, velocity=np.full_like(y, 0.25))
    res, run, _ = bag_analysis.analyze(path, run_in_s=0.0)      # the whole run
    fp = res['run']['force_power']
    assert fp['source'] == topics.ACTUATOR_FORCES           # plain commands, no stamp
    assert fp['deflection_rate_source'] == 'recorded velocity[]'
    a = fp['actuators'][1]
    # commands are logged 1 us after the measurement: the mapped forces lag by 1 us
    assert a['power_mean_w'] == pytest.approx(np.mean(u[:, 1]) * 0.25, rel=1e-4)
    assert any('no stamp' in n for n in res['run']['notes'])
    assert res['run']['loop_health'] is None


def test_report_files(bags, tmp_path, capsys):
    out = tmp_path / 'report'
    assert rail_main(['bag', 'analyze', str(bags['active']), '--baseline',
                      str(bags['passive']), '--report', str(out)]) == 0
    md = (out / 'report.md').read_text()
    assert 'Table 9.2' in md and '![' in md and 'Loop health' in md
    for png in ('timeseries.png', 'psd_weighted.png', 'deflection_hist.png'):
        assert (out / png).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
        assert png in md
    assert '<table' in (out / 'report.html').read_text()
    js = json.loads((out / 'analysis.json').read_text())
    assert js['ratios']['columns'][0] == 'front_right'


def test_topic_map(tmp_path, capsys):
    path = tmp_path / 'renamed.mcap'
    write_run(path, 6.0, FS, 2, comfort_topic=False, plant=False, diag=False, clock=False,
              plain=False, topic_names={topics.MEASUREMENTS: '/rig/meas',
                                        topics.ACTUATOR_FORCES_STAMPED: '/rig/cmd'})
    assert rail_main(['bag', 'analyze', str(path), '--json']) == 2
    err = capsys.readouterr().err
    assert 'missing topic(s) /rail/measurements' in err and '/rig/meas' in err
    res, _ = rail_json(capsys, 'bag', 'analyze', path, '--json', '--topic-map',
                       '/rig/meas=/rail/measurements,/rig/cmd=/rail/actuator_forces_stamped')
    assert res['run']['force_power']['source'] == topics.ACTUATOR_FORCES_STAMPED
    assert rail_main(['bag', 'analyze', str(path), '--topic-map', 'nonsense']) == 2
    assert '--topic-map' in capsys.readouterr().err


# ----------------------------------------------------------------------------- robustness
def test_truncated_bag_is_analysed_up_to_the_last_complete_chunk(tmp_path, capsys):
    path = tmp_path / 'killed.mcap'
    t, y, u, cmf = signals(8.0, FS, 4)
    w = Ros2McapWriter(path, chunk_size=1 << 30)
    w.add_topic(topics.MEASUREMENTS, topics.JOINT_STATE)
    sizes = []
    for k in range(t.size):
        w.write(topics.MEASUREMENTS, serialize_message(convert.measurements_to_msg(
            y[k], int(k * 4e6))), T0_LOG + k)
        if (k + 1) % 500 == 0:
            w.flush()
            sizes.append(path.stat().st_size)
    w.flush()
    w._file.close()                                     # killed: no summary, no footer
    data = path.read_bytes()
    cut = sizes[2] + (sizes[3] - sizes[2]) // 2         # mid-way through the 4th chunk
    path.write_bytes(data[:cut])
    res, err = rail_json(capsys, 'bag', 'analyze', path, '--json', '--run-in', '0')
    assert 'truncated' in err and 'last complete chunk' in err
    assert res['run']['complete'] is False and res['run']['samples'] == 1500
    rows = {c['channel']: c for c in res['run']['comfort']}
    assert rows['acc_front_right']['wz'] == pytest.approx(
        comfort.ride_index_wz(y[:1500, 0], FS), rel=1e-12)
    info, err = rail_json(capsys, 'bag', 'info', path, '--json')
    assert info['complete'] is False and info['topics'][0]['count'] == 1500
    # cut right after a complete chunk (no MessageIndex yet is not even needed)
    path.write_bytes(data[:sizes[1]])
    info, _ = rail_json(capsys, 'bag', 'info', path, '--json')
    assert info['topics'][0]['count'] == 1000


def test_not_mcap_missing_topics_wrong_types_corrupt(tmp_path, bags, capsys):
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'this is not a bag at all' * 10)
    assert rail_main(['bag', 'analyze', str(junk)]) == 2
    assert 'not an MCAP file' in capsys.readouterr().err
    assert rail_main(['bag', 'info', str(tmp_path / 'nope.mcap')]) == 2
    assert 'cannot open' in capsys.readouterr().err
    # missing measurements
    p = tmp_path / 'nomeas.mcap'
    with Ros2McapWriter(p) as w:
        w.add_topic(topics.CLOCK, topics.CLOCK_TYPE)
        w.write(topics.CLOCK, serialize_message(Clock()), T0_LOG)
    assert rail_main(['bag', 'analyze', str(p)]) == 2
    err = capsys.readouterr().err
    assert 'missing topic(s) /rail/measurements' in err and '/clock' in err
    # wrong type on the measurement topic
    p = tmp_path / 'wrongtype.mcap'
    with Ros2McapWriter(p) as w:
        w.add_topic(topics.MEASUREMENTS, topics.FLOAT64_MULTI_ARRAY)
        w.write(topics.MEASUREMENTS, serialize_message(convert.forces_to_command(
            np.zeros(4))), T0_LOG)
    assert rail_main(['bag', 'analyze', str(p)]) == 2
    err = capsys.readouterr().err
    assert "std_msgs/msg/Float64MultiArray" in err and "expected 'sensor_msgs/msg/JointState'" \
        in err
    # corrupt chunk contents: a clear error, not a crash
    data = bytearray(Path(bags['passive']).read_bytes())
    comp = data.find(b'\x04\x00\x00\x00zstd', len(data) // 3)   # a chunk's compression
    assert comp > 0 and data[comp - 28 - 9] == 6                      # Chunk opcode
    i = comp + 8 + 8 + 40                    # inside the compressed records
    data[i:i + 64] = bytes(range(64))
    p = tmp_path / 'corrupt.mcap'
    p.write_bytes(bytes(data))
    assert rail_main(['bag', 'analyze', str(p)]) == 2
    err = capsys.readouterr().err
    assert 'rail: error:' in err and str(p) in err and 'corrupt' in err


def test_info_counts_rates_and_gaps(tmp_path, capsys):
    p = tmp_path / 'gappy.mcap'
    with Ros2McapWriter(p) as w:
        w.add_topic(topics.MEASUREMENTS, topics.JOINT_STATE)
        for k in list(range(100)) + list(range(150, 300)):
            w.write(topics.MEASUREMENTS, serialize_message(convert.measurements_to_msg(
                np.full(8, 0.1 * np.sin(k / 5)), k * 10_000_000)), T0_LOG + k * 10_000_000)
    info, _ = rail_json(capsys, 'bag', 'info', p, '--json')
    t = info['topics'][0]
    assert t['count'] == 250 and t['type'] == topics.JOINT_STATE
    assert t['duration_s'] == pytest.approx(2.99)
    assert t['period_median_s'] == pytest.approx(0.01)
    assert t['gaps']['count'] == 1 and t['gaps']['longest_s'] == pytest.approx(0.51)
    assert t['gaps']['at_s'] == pytest.approx(0.99)
    assert rail_main(['bag', 'info', str(p)]) == 0
    assert '/rail/measurements' in capsys.readouterr().out
    # analysis fills the gap by interpolation, and says so
    res, err = rail_json(capsys, 'bag', 'analyze', p, '--json', '--run-in', '0')
    assert res['run']['samples'] == 300 and 'gaps' in err


def test_compare_commands(tmp_path, bags, capsys):
    p = tmp_path / 'replayed.mcap'
    t, y, u, _ = signals(2.0, FS, 1)
    off = np.zeros(4)
    off[2] = 3.0
    with Ros2McapWriter(p) as w:
        w.add_topic(topics.ACTUATOR_FORCES_STAMPED, topics.JOINT_STATE)
        for k in range(10, t.size):       # the replay starts later: fewer samples
            w.write(topics.ACTUATOR_FORCES_STAMPED, serialize_message(
                convert.forces_to_stamped(u[k] + off, int(round(k * 1e9 / FS)))), T0_LOG + k)
    res, _ = rail_json(capsys, 'bag', 'compare', p, bags['passive'], '--json')
    assert res['aligned_by'] == 'stamp' and res['matched'] == t.size - 10
    assert res['only_in_run'] == 0 and res['only_in_other'] == int(SECONDS * FS) - t.size + 10
    a = {x['channel']: x for x in res['actuators']}
    assert a['act_rear_right']['max_abs_diff_n'] == pytest.approx(3.0)
    assert a['act_rear_right']['rms_diff_n'] == pytest.approx(3.0)
    assert a['act_front_right']['max_abs_diff_n'] == 0.0
    assert rail_main(['bag', 'compare', str(p), str(bags['passive']), '--tol', '1']) == 1
    assert rail_main(['bag', 'compare', str(p), str(bags['passive']), '--tol', '5']) == 0
    capsys.readouterr()


# ----------------------------------------------------------------------------- playback
PLAY_RATE = 2.0
N_PLAY = 400          # 2 s at 200 Hz, played in 1 s
#: Stated tolerance of playback timing, judged on the time each message was written by the
#: player (its DDS source timestamp, which this subscriber receives with the message): the
#: rate against the schedule within 1 % (robust line fit, Theil-Sen: a wrong rate or a
#: drift fails it), the median distance from that line 20 ms (no batches), and the
#: player's own median lateness (publish time against its deadline) 2 ms. Checked to fail
#: with the player's rate off by 1.5 % or 3 % and with a player sending in batches of 0.1
#: s. Receive times are not judged: a stall of this test's process on a loaded host
#: (hundreds of ms) delays what it receives, not what the player sent.
PLAY_RATE_TOL, PLAY_SPREAD_S, PLAY_LATE_MS = 0.01, 0.02, 2.0


def test_play_republishes_with_original_timing(tmp_path, ros_env, ros_node):
    from sensor_msgs.msg import JointState
    p = tmp_path / 'play.mcap'
    with Ros2McapWriter(p) as w:
        w.add_topic(topics.MEASUREMENTS, topics.JOINT_STATE, [qos.LOCKSTEP_QOS])
        w.add_topic(topics.ACTUATOR_FORCES, topics.FLOAT64_MULTI_ARRAY, [qos.COMMAND_QOS])
        for k in range(N_PLAY):
            w.write(topics.MEASUREMENTS, serialize_message(convert.measurements_to_msg(
                np.full(8, float(k)), k * 5_000_000)), T0_LOG + k * 5_000_000)
            if k % 10 == 0:
                w.write(topics.ACTUATOR_FORCES, serialize_message(convert.forces_to_command(
                    np.full(4, float(k)))), T0_LOG + k * 5_000_000 + 1000)
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    got = []
    # a node of its own with rclpy's standard executor: it hands a callback of two
    # arguments the message info (the source timestamp), which the events executor does not
    node = rclpy.create_node('play_probe', context=ros_node.context)
    executor = SingleThreadedExecutor(context=ros_node.context)
    executor.add_node(node)
    node.create_subscription(
        JointState, topics.MEASUREMENTS,
        lambda m, info: got.append((info['source_timestamp'] * 1e-9,
                                    convert.msg_to_measurements(m))),
        qos.LOCKSTEP_QOS)

    def spin_until(cond, timeout_s):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not cond():
            executor.spin_once(timeout_sec=0.02)
    proc = subprocess.Popen([sys.executable, '-m', 'rail_core.cli', 'bag', 'play', str(p),
                             '--rate', str(PLAY_RATE), '--topics', topics.MEASUREMENTS,
                             '--wait-subscribers', '1', '--json'],
                            env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        spin_until(lambda: len(got) >= N_PLAY or proc.poll() is not None, 30.0)
        spin_until(lambda: len(got) >= N_PLAY, 2.0)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
    assert proc.returncode == 0, err.decode()
    stats = json.loads(out)
    assert stats['published'] == {topics.MEASUREMENTS: N_PLAY}
    assert len(got) == N_PLAY
    stamps = np.array([g[1][0] for g in got])
    assert np.array_equal(stamps, np.arange(N_PLAY) * 5_000_000)          # order, content
    assert np.array_equal([g[1][1][0] for g in got], np.arange(N_PLAY, dtype=float))
    sent = np.array([g[0] for g in got])              # when the player wrote each one
    assert np.all(sent > 0)
    expected = stamps / 1e9 / PLAY_RATE
    from scipy.stats import theilslopes
    slope, offset, _, _ = theilslopes(sent - sent[0], expected)
    resid = (sent - sent[0]) - (offset + slope * expected)
    why = (slope, np.percentile(np.abs(resid), [50, 99, 100]), stats['lateness_ms'])
    assert abs(slope - 1.0) < PLAY_RATE_TOL, why                     # rate, no drift
    assert np.median(np.abs(resid)) < PLAY_SPREAD_S, why             # no batches
    assert 0.0 <= stats['lateness_ms']['median'] < PLAY_LATE_MS, why  # the player's own


def test_play_rejects_bad_arguments(bags, capsys):
    assert rail_main(['bag', 'play', str(bags['passive']), '--rate', '0']) == 2
    assert '--rate' in capsys.readouterr().err


@pytest.mark.parametrize('layout', ['none', 'lz4', 'unchunked'])
def test_other_compressions_and_unchunked_messages(tmp_path, layout):
    from mcap.writer import Writer
    from rail_msgs_py.schemas import schema_for
    p = tmp_path / f'{layout}.mcap'
    y = np.arange(64.0).reshape(8, 8)
    cdr = [serialize_message(convert.measurements_to_msg(y[k], k)) for k in range(8)]
    if layout == 'unchunked':
        with open(p, 'wb') as f:
            w = Writer(f, use_chunking=False)
            w.start(profile='ros2')
            sc = schema_for(topics.JOINT_STATE)
            sid = w.register_schema(sc.name, sc.encoding, sc.data)
            cid = w.register_channel(topics.MEASUREMENTS, 'cdr', sid)
            for k, d in enumerate(cdr):
                w.add_message(cid, T0_LOG + k, d, T0_LOG + k)
            w.finish()
    else:
        with Ros2McapWriter(p, compression=layout, chunk_size=600) as w:
            w.add_topic(topics.MEASUREMENTS, topics.JOINT_STATE)
            for k, d in enumerate(cdr):
                w.write(topics.MEASUREMENTS, d, T0_LOG + k)
    s = read_topics(p)[0][topics.MEASUREMENTS]
    assert np.array_equal(s.fields['position'], y)
    assert np.array_equal(s.stamp_ns, np.arange(8))


def test_channel_defined_in_a_chunk_without_its_messages(tmp_path):
    """The recorder may register a channel just before a chunk closes; its messages then
    start in a later chunk (seen in a real demo bag)."""
    path = tmp_path / 'late_channel.mcap'
    names = list(channels.MEASUREMENT_CHANNELS)
    with Ros2McapWriter(path, chunk_size=1 << 20) as w:
        w.add_topic(topics.CLOCK, 'rosgraph_msgs/msg/Clock')
        from rosgraph_msgs.msg import Clock
        w.write(topics.CLOCK, serialize_message(Clock()), T0_LOG)
        w.add_topic(topics.MEASUREMENTS, topics.JOINT_STATE)     # defined in chunk 1 ...
        w.flush()
        for k in range(30):                                      # ... messages in chunk 2
            w.write(topics.MEASUREMENTS, serialize_message(convert.joint_state(
                np.full(8, float(k)), names, k * 1000)), T0_LOG + 1 + k)
    series, _ = read_topics(path, [topics.MEASUREMENTS])
    assert series[topics.MEASUREMENTS].fields['position'].shape == (30, 8)


# ----------------------------------------------------------------------------- completeness
def write_lockstep_run(path, seconds=4.0, fs=FS, drop=None, bad_stamp=None, seed=3):
    """A lock-step run (measurements offered with the lock-step profile) of measurements,
    stamped commands, comfort accelerations and plant forces; ``drop[topic]``: the sample
    indices left out of that topic, ``bad_stamp``: ``(topic, k, stamp_ns)`` written for
    sample k instead of its own."""
    t, y, u, cmf = signals(seconds, fs, seed)
    drop = {k: set(v) for k, v in (drop or {}).items()}
    with Ros2McapWriter(path, chunk_size=16384) as w:
        w.add_topic(topics.MEASUREMENTS, topics.JOINT_STATE, [qos.LOCKSTEP_QOS])
        for topic in (topics.ACTUATOR_FORCES_STAMPED, topics.COMFORT_ACCELERATIONS,
                      topics.PLANT_FORCES):
            w.add_topic(topic, topics.JOINT_STATE, [qos.LOCKSTEP_QOS])
        for k in range(t.size):
            st = int(round(k * 1e9 / fs))
            msgs = {topics.MEASUREMENTS: lambda s: convert.joint_state(
                        y[k], channels.MEASUREMENT_CHANNELS, s),
                    topics.ACTUATOR_FORCES_STAMPED: lambda s: convert.forces_to_stamped(u[k], s),
                    topics.COMFORT_ACCELERATIONS: lambda s: convert.joint_state(
                        cmf[k], channels.COMFORT_CHANNELS, s),
                    topics.PLANT_FORCES: lambda s: convert.forces_to_stamped(u[k], s)}
            for j, (topic, make) in enumerate(msgs.items()):
                if k in drop.get(topic, ()):
                    continue
                s = bad_stamp[2] if bad_stamp and bad_stamp[:2] == (topic, k) else st
                w.write(topic, serialize_message(make(s)), T0_LOG + st + 1000 * j)
    return t.size


def _samples(info, topic):
    return next(e for e in info['topics'] if e['topic'] == topic)['samples']


def test_complete_lockstep_bag_says_so_with_duration_and_rate_from_the_stamps(
        tmp_path, capsys):
    p = tmp_path / 'whole.mcap'
    n = write_lockstep_run(p)
    info, err = rail_json(capsys, 'bag', 'info', p, '--json')
    assert info['complete'] is True and info['mode'] == 'lockstep' and not err
    assert info['duration_s'] == pytest.approx((n - 1) / FS) and info['rate_hz'] == FS
    assert _samples(info, topics.PLANT_FORCES)['missing'] == 0
    res, _ = rail_json(capsys, 'bag', 'analyze', p, '--json')
    assert res['run']['complete'] is True


@pytest.mark.parametrize('case', ['gap', 'end', 'start'])
def test_lockstep_bag_lacking_samples_is_incomplete_naming_topic_and_count(
        tmp_path, capsys, case):
    p = tmp_path / f'{case}.mcap'
    n = int(4.0 * FS)
    lacks = {'gap': range(300, 318), 'end': range(n - 42, n), 'start': range(0, 7)}[case]
    write_lockstep_run(p, drop={topics.COMFORT_ACCELERATIONS: lacks})
    info, err = rail_json(capsys, 'bag', 'info', p, '--json')
    assert info['complete'] is False
    e = _samples(info, topics.COMFORT_ACCELERATIONS)
    assert e['expected'] == n and e['missing'] == len(lacks)
    assert (e['gaps'], e['missing_end'], e['missing_start']) == {
        'gap': (1, 0, 0), 'end': (0, 42, 0), 'start': (0, 0, 7)}[case]
    line = f'{topics.COMFORT_ACCELERATIONS}: {len(lacks)} of {n} samples missing'
    assert line in err and _samples(info, topics.MEASUREMENTS)['missing'] == 0
    res, err = rail_json(capsys, 'bag', 'analyze', p, '--json')
    assert res['run']['complete'] is False and line in err
    assert any(line in w for w in res['run']['warnings'])
    capsys.readouterr()
    assert rail_main(['bag', 'info', str(p)]) == 0
    assert 'INCOMPLETE' in capsys.readouterr().out


def test_one_bad_stamp_is_dropped_and_reported_not_interpolated(tmp_path, capsys):
    p = tmp_path / 'bad.mcap'
    n = write_lockstep_run(p, bad_stamp=(topics.MEASUREMENTS, 500, 93 * 10 ** 9))
    info, err = rail_json(capsys, 'bag', 'info', p, '--json')
    assert info['complete'] is False
    e = _samples(info, topics.MEASUREMENTS)
    assert e['bad_stamps'] == 1 and e['missing'] == 1 and e['expected'] == n
    assert info['duration_s'] == pytest.approx((n - 1) / FS)      # not 93 s
    assert f'{topics.MEASUREMENTS}: 1 sample(s) with a stamp out of sequence' in err
    res, err = rail_json(capsys, 'bag', 'analyze', p, '--json', '--run-in', '0')
    assert res['run']['complete'] is False
    assert res['run']['duration_s'] == pytest.approx((n - 1) / FS)
    assert res['run']['samples'] == n
    assert f'{topics.MEASUREMENTS}: 1 sample(s) with a bad stamp dropped' in err


def test_compare_with_half_the_commands_missing_fails(tmp_path, capsys):
    full, half, odd = (tmp_path / f'{n}.mcap' for n in ('full', 'half', 'odd'))
    n = write_lockstep_run(full)
    write_lockstep_run(half, drop={topics.ACTUATOR_FORCES_STAMPED: range(n // 2, n)})
    write_lockstep_run(odd, drop={topics.ACTUATOR_FORCES_STAMPED: range(1, n, 2)})
    for other in (half, odd):
        capsys.readouterr()
        assert rail_main(['bag', 'compare', str(full), str(other), '--tol', '1']) == 1
        err = capsys.readouterr().err
        assert 'the comparison is incomplete' in err
        assert rail_main(['bag', 'compare', str(other), str(full)]) == 1
    res = bag_analysis.compare_commands(full, half)
    assert res['complete'] is False and res['only_in_run'] == n - n // 2
    assert bag_analysis.compare_commands(full, full)['complete'] is True


def test_baseline_of_another_length_is_refused(tmp_path, capsys):
    long_, short = tmp_path / 'long.mcap', tmp_path / 'short.mcap'
    write_lockstep_run(long_, seconds=4.0)
    write_lockstep_run(short, seconds=2.0)
    capsys.readouterr()
    assert rail_main(['bag', 'analyze', str(long_), '--baseline', str(short)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('rail: error: baseline') and \
        'the quotients need runs of the same length' in err[0], err


def _joint_state_bag(path, names, n_values, n=2000, bad_at=None):
    """Measurements at 1 kHz with ``names`` and ``n_values`` position values (message
    ``bad_at`` only, when given; the others carry all eight)."""
    from sensor_msgs.msg import JointState
    with Ros2McapWriter(path) as w:
        w.add_topic(topics.MEASUREMENTS, topics.JOINT_STATE)
        for k in range(n):
            odd = bad_at is None or k == bad_at
            m = JointState()
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(k * 1_000_000, 10 ** 9)
            m.name = list(names if odd else channels.MEASUREMENT_CHANNELS)
            m.position = [0.01 * np.sin(0.1 * k)] * (n_values if odd else 8)
            w.write(topics.MEASUREMENTS, serialize_message(m), 10 ** 9 + k * 1_000_000)
    return path


def test_a_joint_state_whose_names_and_values_differ_is_refused(tmp_path):
    """Eight names over seven values (throughout, or in one message between good ones):
    which value is which channel is unknown, so the reader refuses the topic with the
    counts instead of reading columns under wrong names (it raised IndexError)."""
    for where, bad_at in (('all', None), ('one', 1000)):
        bag = _joint_state_bag(tmp_path / f'{where}.mcap', channels.MEASUREMENT_CHANNELS, 7,
                               bad_at=bad_at)
        with pytest.raises(BagError, match='8 names but 7 position values'):
            bag_analysis.load_run(bag)


def test_a_measured_channel_missing_from_the_bag_is_named(tmp_path):
    """Seven named channels of seven values (defl_rear_left not recorded): the run is
    analysed with what is there and the warning names the channel that is not."""
    bag = _joint_state_bag(tmp_path / 'seven.mcap', channels.MEASUREMENT_CHANNELS[:7], 7)
    run = bag_analysis.load_run(bag)
    assert 'defl_rear_left' not in run.defl and len(run.acc) == 4
    assert any('7 of the 8 measured channels' in w and 'defl_rear_left missing' in w
               for w in run.warnings), run.warnings


def _cut_run_bag(path, n, planned, last_message):
    """A lock-step bag of ``n`` measurement samples with the simulator's reports every
    500 samples (``planned_samples`` = ``planned``), the last one saying
    ``last_message``."""
    with Ros2McapWriter(path) as w:
        w.add_topic(topics.MEASUREMENTS, topics.JOINT_STATE, [qos.LOCKSTEP_QOS])
        w.add_topic(topics.DIAGNOSTICS, topics.DIAGNOSTIC_ARRAY)
        for k in range(n):
            t = k * 1_000_000
            w.write(topics.MEASUREMENTS, serialize_message(convert.measurements_to_msg(
                np.full(8, 1e-3 * np.sin(0.01 * k)), t)), 10 ** 9 + t)
            if k % 500 == 499 or k == n - 1:
                w.write(topics.DIAGNOSTICS, diag_cdr(
                    t, {'sample': k, 'planned_samples': planned}, name='rail_sim: plant',
                    message=last_message if k == n - 1 else 'running'), 10 ** 9 + t)
    return path


def test_a_bag_that_lost_the_runs_end_on_every_topic_is_incomplete(tmp_path):
    """Every topic stops at the same sample (the recording ended before the run): the
    stamps alone look complete; the simulator's planned_samples and the missing
    end-of-run report make the run incomplete, with the counts. A run that ended (its
    'done' report in the bag) or holds every planned sample is complete."""
    cut = bag_analysis.load_run(_cut_run_bag(tmp_path / 'cut.mcap', 2000, 3000, 'running'))
    assert not cut.complete
    assert any('2000 of the 3000 samples the simulator planned' in w for w in cut.warnings), \
        cut.warnings
    for name, n, planned, last in (('done', 2000, 3000, 'done'), ('all', 2000, 2000, 'running')):
        run = bag_analysis.load_run(_cut_run_bag(tmp_path / f'{name}.mcap', n, planned, last))
        assert run.complete and not any('planned' in w for w in run.warnings), run.warnings


def test_answer_timing_at_the_recorder_from_receive_times(tmp_path):
    """Commands logged 200 us after their sample, k = 1 mod 10 late (1100 us) and the next
    one 300 us after its sample (still after the late one, as a controller answering in
    order gives), samples k = 3 mod 10 never answered: 90 % answered, 80 % within one
    period (1 ms), p50 200 us, max 1100 us."""
    path = tmp_path / 'timing.mcap'
    n, T = 1000, 1_000_000
    with Ros2McapWriter(path) as w:
        w.add_topic(topics.MEASUREMENTS, topics.JOINT_STATE)
        w.add_topic(topics.ACTUATOR_FORCES_STAMPED, topics.JOINT_STATE)
        rows = []
        for k in range(n):
            rows.append((10 ** 9 + k * T, topics.MEASUREMENTS, convert.measurements_to_msg(
                np.full(8, 1e-3), k * T)))
            if k % 10 == 3:
                continue
            lat = {1: 1_100_000, 2: 300_000}.get(k % 10, 200_000)
            cmd = convert.forces_to_stamped(np.full(4, 10.0), k * T)
            rows.append((10 ** 9 + k * T + lat, topics.ACTUATOR_FORCES_STAMPED, cmd))
        for t, topic, m in sorted(rows, key=lambda r: r[0]):
            w.write(topic, serialize_message(m), t)
    at = bag_analysis.load_run(path, run_in_s=0.0).answer_timing
    assert at['samples'] == n and at['answered'] == 900
    assert at['answered_share'] == 0.9 and at['within_period_share'] == 0.8
    assert at['p50_us'] == 200.0 and at['max_us'] == 1100.0 and at['period_us'] == 1000.0
