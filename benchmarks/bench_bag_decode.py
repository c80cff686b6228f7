"""Benchmark: bulk bag decoding (rail_core.bag.reader) against mcap-ros2-support's decoder.

Makes a synthetic one-hour 1 kHz run in a temporary directory: ``/rail/measurements``
(JointState, 8 channels), ``/rail/actuator_forces`` (Float64MultiArray, 4) and
``/rail/actuator_forces_stamped`` (JointState, 4) at 1 kHz, ``/diagnostics`` at 2 Hz --
10.8 million messages, zstd chunks of ~1 MB with MessageIndex records (as the recorder's
mcap writer lays them out).  The message bytes are real CDR: one message per topic is
serialised by rclpy (``serialize_message``) and the copies get their own stamps and
values.  The mcap Python writer would take minutes for this bag, so the chunks are
assembled here with numpy (same record layout, no summary section:
readers fall back to streaming, which is what both decoders do anyway).

Then, in the same process:

- bulk: :meth:`rail_core.bag.reader.BagReader.iter_batches` over the whole bag
  (streaming, nothing kept: memory bounded by a chunk) and :func:`read_topics` (keeps the
  decoded arrays);
- generic: ``mcap.reader.make_reader(..., decoder_factories=[mcap_ros2 DecoderFactory])
  .iter_decoded_messages()`` over the first ``--generic-messages`` messages (scaled) of
  a one-minute bag from the same generator (same messages per second; on the one-hour
  file mcap's reader finds no summary and falls back to streaming, slower still, so this
  is the generous baseline);

and prints messages/s, the ratio, the peak RSS, and checks that both decoders agree on
the subset.  No assertions on speed (shared machine); the targets are
>= 1e6 messages/s and >= 20x the generic decoder.

Run:  .venv/bin/python benchmarks/bench_bag_decode.py [--minutes 60] [--generic-messages 60000]
"""
from __future__ import annotations

import argparse
import gc
import os
import resource
import struct
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np
import zstandard
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message

from rail_core.bag.cdr import FixedLayout as _Layout
from rail_core.bag.reader import BagReader, read_topics
from rail_msgs_py import convert
from rail_msgs_py.schemas import schema_for

NS = 1_000_000_000
T0_LOG = 1_700_000_000 * NS

TOPICS = ('/rail/measurements', '/rail/actuator_forces', '/rail/actuator_forces_stamped',
          '/diagnostics')


def _templates():
    meas = serialize_message(convert.measurements_to_msg(np.zeros(8), 0))
    cmd = serialize_message(convert.forces_to_command(np.zeros(4)))
    stamped = serialize_message(convert.forces_to_stamped(np.zeros(4), 0))
    diag = DiagnosticArray()
    st = DiagnosticStatus(name='rail_controller: loop', message='running',
                          hardware_id='rail_controller')
    st.level = bytes([0])
    st.values = [KeyValue(key='deadline_misses_total', value='0'),
                 KeyValue(key='rejected_total', value='0'),
                 KeyValue(key='watchdog_trips', value='0'),
                 KeyValue(key='watchdog', value='running')]
    diag.status = [st]
    return meas, cmd, stamped, serialize_message(diag)


def _str(s: str) -> bytes:
    b = s.encode()
    return struct.pack('<I', len(b)) + b


def _record(op: int, body: bytes) -> bytes:
    return struct.pack('<BQ', op, len(body)) + body


def make_bag(path: Path, seconds: float, rate_hz: float = 1000.0,
             chunk_bytes: int = 1 << 20, seed: int = 0) -> int:
    """Write the synthetic bag; returns the number of messages."""
    meas, cmd, stamped, diag = _templates()
    types = ('sensor_msgs/msg/JointState', 'std_msgs/msg/Float64MultiArray',
             'sensor_msgs/msg/JointState', 'diagnostic_msgs/msg/DiagnosticArray')
    n_steps = int(round(seconds * rate_hz))
    dt_ns = int(round(NS / rate_hz))
    rng = np.random.default_rng(seed)
    zc = zstandard.ZstdCompressor(level=1)
    with open(path, 'wb') as f:
        f.write(b'\x89MCAP0\r\n')
        f.write(_record(1, _str('ros2') + _str('bench_bag_decode (numpy chunks)')))
        sids = {}
        for t in dict.fromkeys(types):
            sc = schema_for(t)
            sids[t] = len(sids) + 1
            f.write(_record(3, struct.pack('<H', sids[t]) + _str(sc.name) + _str('ros2msg')
                            + struct.pack('<I', len(sc.data)) + sc.data))
        for cid, (topic, t) in enumerate(zip(TOPICS, types), start=1):
            meta = _str('offered_qos_profiles') + _str('')
            f.write(_record(4, struct.pack('<HH', cid, sids[t]) + _str(topic) + _str('cdr')
                            + struct.pack('<I', len(meta)) + meta))
        # where the float64 values sit in each template (the reader's layout parser)
        field_off = [next(iter(_Layout(t, m).fields.values()))[0]
                     for t, m in zip(types, (meas, cmd, stamped))]
        lens = [31 + len(m) for m in (meas, cmd, stamped)]
        P = sum(lens)
        starts = np.cumsum([0] + lens[:-1])
        tmpl = np.frombuffer(b''.join(
            struct.pack('<BQHIQQ', 5, L - 9, cid, 0, 0, 0) + m
            for cid, (L, m) in enumerate(zip(lens, (meas, cmd, stamped)), start=1)), np.uint8)
        steps_per_chunk = max(1, chunk_bytes // P)
        diag_every = int(round(rate_hz / 2.0))
        total = 0
        for k0 in range(0, n_steps, steps_per_chunk):
            k = np.arange(k0, min(n_steps, k0 + steps_per_chunk), dtype=np.int64)
            n = k.size
            buf = np.tile(tmpl, n)
            stamp = k * dt_ns
            logt = T0_LOG + stamp + 20_000

            def put(off, dtype, vals, shape=None):
                v = np.ndarray(shape or (n,), dtype=dtype, buffer=buf, offset=int(off),
                               strides=(P,) if shape is None else (P, 8))
                v[...] = vals
            values = {0: rng.standard_normal((n, 8)), 1: rng.standard_normal((n, 4)) * 1e3}
            for j, (s, m) in enumerate(zip(starts, (meas, cmd, stamped))):
                put(s + 11, '<u4', k + 1)
                put(s + 15, '<u8', logt + 1000 * j)
                put(s + 23, '<u8', stamp if j != 1 else logt + 1000 * j)
                if j != 1:
                    put(s + 31 + 4, '<i4', stamp // NS)
                    put(s + 31 + 8, '<u4', stamp % NS)
                fld_off = field_off[j]
                put(s + 31 + fld_off, '<f8', values[0 if j == 0 else 1],
                    shape=(n, 8 if j == 0 else 4))
            raw = buf.tobytes()
            extra = b''
            dk = k[k % diag_every == 0]
            diag_off = []
            for kk in dk.tolist():       # a few loose diagnostics in the same chunk
                diag_off.append(len(raw) + len(extra))
                extra += struct.pack('<BQHIQQ', 5, 22 + len(diag), 4, kk, T0_LOG + kk * dt_ns,
                                     T0_LOG + kk * dt_ns) + diag
            raw += extra
            comp = zc.compress(raw)
            body = (struct.pack('<QQQI', int(logt[0]), int(logt[-1]) + 3000, len(raw),
                                zlib.crc32(raw))
                    + _str('zstd') + struct.pack('<Q', len(comp)) + comp)
            f.write(_record(6, body))
            for j in range(3):
                off = starts[j] + np.arange(n, dtype=np.uint64) * P
                ent = np.empty((n, 2), '<u8')
                ent[:, 0] = logt + 1000 * j
                ent[:, 1] = off
                f.write(_record(7, struct.pack('<HI', j + 1, 16 * n) + ent.tobytes()))
            if diag_off:
                ent = np.empty((len(diag_off), 2), '<u8')
                ent[:, 0] = T0_LOG + dk * dt_ns
                ent[:, 1] = diag_off
                f.write(_record(7, struct.pack('<HI', 4, 16 * len(diag_off)) + ent.tobytes()))
            total += 3 * n + len(diag_off)
        f.write(_record(15, struct.pack('<I', 0)))
        f.write(_record(2, struct.pack('<QQI', 0, 0, 0)))
        f.write(b'\x89MCAP0\r\n')
    return total


def generic_rate(path: Path, limit: int):
    """mcap + mcap_ros2 decoding of the first ``limit`` messages: (count, s, decoded)."""
    out = []
    t0 = time.perf_counter()
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for i, (_, ch, msg, dec) in enumerate(reader.iter_decoded_messages()):
            if ch.topic == '/rail/measurements':
                out.append((dec.header.stamp.sec * NS + dec.header.stamp.nanosec,
                            list(dec.position)))
            if i + 1 >= limit:
                break
    return i + 1, time.perf_counter() - t0, out


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--minutes', type=float, default=60.0, help='bag length (default 60)')
    ap.add_argument('--generic-messages', type=int, default=60000,
                    help='messages decoded by the generic decoder (scaled)')
    ap.add_argument('--repeat', type=int, default=2, help='best of N bulk passes')
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix='bench_bag_') as tmp:
        path = Path(tmp) / 'run_1h_1khz.mcap'
        t0 = time.perf_counter()
        n_msgs = make_bag(path, args.minutes * 60.0)
        t_make = time.perf_counter() - t0
        size_mb = path.stat().st_size / 1e6
        print(f'bag: {args.minutes:g} min at 1 kHz, {n_msgs} messages, {size_mb:.1f} MB '
              f'(zstd), written in {t_make:.1f} s')
        gc.collect()
        rss0 = rss_mb()
        best = None
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            r = BagReader(path)
            count = 0
            for batch in r.iter_batches():
                for segs in batch.values():
                    count += sum(s.n for s in segs)
            dt = time.perf_counter() - t0
            best = dt if best is None else min(best, dt)
        rss_stream = rss_mb()
        print(f'bulk streaming (iter_batches): {count} messages in {best:.2f} s = '
              f'{count / best / 1e6:.2f} M msg/s  [bulk {r.stats["bulk"]}, generic '
              f'{r.stats["generic"]} (the diagnostics), chunks {r.stats["chunks"]}]; '
              f'peak RSS {rss_stream:.0f} MB (before {rss0:.0f} MB)')
        t0 = time.perf_counter()
        series, _ = read_topics(path, ['/rail/measurements'])
        dt_read = time.perf_counter() - t0
        m = series['/rail/measurements']
        print(f'read_topics(/rail/measurements): {m.n} messages -> {m.fields["position"].shape} '
              f'array in {dt_read:.2f} s = {m.n / dt_read / 1e6:.2f} M msg/s (selected topic, '
              f'other channels skipped); peak RSS {rss_mb():.0f} MB')
        # the generic decoder on a 1-minute bag from the same generator (same messages;
        # mcap's reader on the big summary-less file streams far slower still)
        small = Path(tmp) / 'run_1min.mcap'
        make_bag(small, 60.0)
        series_small, _ = read_topics(small, ['/rail/measurements'])
        m = series_small['/rail/measurements']
        ng, tg, dec = generic_rate(small, args.generic_messages)
        g_rate = ng / tg
        print(f'generic (mcap_ros2 DecoderFactory): {ng} messages in {tg:.2f} s = '
              f'{g_rate / 1e3:.1f} k msg/s -> whole bag ~{n_msgs / g_rate:.0f} s (scaled)')
        ok = all(s == m.stamp_ns[i] and np.array_equal(v, m.fields['position'][i])
                 for i, (s, v) in enumerate(dec))
        print(f'bulk == generic on the {len(dec)} measurement messages of the subset: {ok}')
        print(f'RATIO bulk/generic: {count / best / g_rate:.1f}x  (target >= 20x); '
              f'bulk rate {count / best / 1e6:.2f} M msg/s (target >= 1)')


if __name__ == '__main__':
    os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
    main()
