"""Online stack timing: realtime loop at 1 kHz and lock-step throughput (real rclpy/DDS).

Realtime phase (``--duration`` s, default 60), once per controller trigger
(``measurement``: update when a sample arrives; ``timer``: the controller's own wall
timer): simulator + controller in realtime mode and, in the same run, a third process with
an EMPTY rclpy timer at the same rate on the same executor (the baseline: what rclpy + this
machine give at best). Reported: loop period p50/p99/max and deadline misses (period >
1.5 T), the p99 period error |period - T|, compute time per step (message read, validation
and control law) and publish time (both command topics), the measurement-to-command
latency (simulator publish -> command back at the simulator, p50/p99), the simulator's
real-time factor and late (caught-up) steps, each beside the empty timer's figures.
Just before each realtime phase (``--floor-duration`` s, default a third of
``--duration``) the floor under the latency: an empty round trip paced at 1 kHz
(``bench_executor.py``'s), no computation; ``latency p99 / floor p99`` says how much the
loop adds to what rclpy, DDS and the host give at that time. ``--rt-priority N`` puts the
simulator, the controller and both baselines under SCHED_FIFO N (not the recorder).

Lock-step phase (``--lockstep-duration`` s simulated, default 5): full model, controller
and recorder; steps per second of wall time (and real-time factor), and the CPU time per
step of each process (user + system, between the first and the last sample; a figure the
noise of a shared host moves far less than the wall time).

Quality phase (``--quality SECONDS``): a recorded realtime run and a lock-step run of the
same length on the same track, judged where it matters, as ratios in one run: the latency
measurement -> command as the recorder received them (p99 against the floor measured just
before; target <= 1.5x), samples answered within one period (>= 99 %), plant steps that
applied a fresh answer (the simulator's ``fresh_answer_share``, >= 99 %), and Wz at the four
positions realtime / lock-step over the stamps both bags hold (within 2 %).

The executor is ``$RAIL_EXECUTOR`` (default events, see rail_msgs_py.executor);
``--executor single`` runs everything on the classic SingleThreadedExecutor for
comparison, ``--no-gc-freeze`` without gc.freeze after start-up.

    .venv/bin/python benchmarks/bench_realtime.py [--duration 10] [--controller FILE] [--quality 30]
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from bench_executor import CHILD as ROUND_TRIP, run_child

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
#: --rt-priority N (SCHED_FIFO of the loop's nodes and both baselines; 0 = off) and --pin
#: (the simulator, and the floor's sender, on CPU 0; the controller, and its answerer, on 1);
#: --answer-grace X: the simulator's answer_grace (None = its default)
SCHED = {'rt_priority': 0, 'cpus': {'sim': '', 'ctl': ''}, 'answer_grace': None}

EMPTY_TIMER = r'''
import sys, time, signal, numpy as np, rclpy
from rclpy.executors import ExternalShutdownException
from rail_msgs_py.executor import make_executor, set_realtime_priority, spin_until
rate, out = float(sys.argv[1]), sys.argv[2]
rclpy.init()
node = rclpy.create_node('empty_timer_baseline')
ticks, comp = [], []
def cb():
    t0 = time.perf_counter()
    ticks.append(time.monotonic())
    comp.append(time.perf_counter() - t0)
node.create_timer(1.0 / rate, cb)
ex = make_executor(); ex.add_node(node)
set_realtime_priority(int(sys.argv[3]), node.get_logger())
try:
    spin_until(ex)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
finally:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    np.savez(out, tick_s=np.asarray(ticks), compute_s=np.asarray(comp))
    node.destroy_node(); rclpy.try_shutdown()
'''


def _env():
    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', str(150 + os.getpid() % 50))
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    return env


def _stop(p: subprocess.Popen, timeout=10.0):
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        if p.poll() is not None:
            break
        p.send_signal(sig)
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            pass
    return p.wait()


def _require_logs(logs: dict, process_log: Path) -> None:
    """A clear error when a node wrote no timing log (it did not start or finish in
    time, e.g. on a starved host), with the end of the processes' output."""
    missing = [n for n, f in logs.items() if not Path(f).is_file()]
    if missing:
        try:
            tail = Path(process_log).read_text(errors='replace')[-2000:]
        except OSError:
            tail = '(no output)'
        raise RuntimeError(f"no timing log from {', '.join(missing)} (did not start, or "
                           f'not finish in time); the processes wrote:\n{tail}')


def _cpu_s(pid: int) -> float:
    """CPU time (user + system, s) a live process has used so far (0 if gone)."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            fields = f.read().rsplit(')', 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


class _CpuSampler(threading.Thread):
    """Samples the CPU time of some processes every ``period_s`` (monotonic clock), so the
    CPU used between two instants (the first and last sample of a run, start-up and
    shut-down left out) can be read off by :meth:`used_s`."""

    def __init__(self, pids: dict, period_s: float = 0.05):
        super().__init__(daemon=True)
        self.pids, self.period_s = pids, period_s
        self.rows: list = []
        self._stop_event = threading.Event()

    def run(self) -> None:
        while not self._stop_event.is_set():
            self.rows.append((time.monotonic(), *(_cpu_s(p) for p in self.pids.values())))
            self._stop_event.wait(self.period_s)

    def stop(self) -> None:
        self._stop_event.set()
        self.join()

    def used_s(self, t0: float, t1: float) -> dict:
        r = np.asarray(self.rows)
        out = {}
        for i, name in enumerate(self.pids, start=1):
            alive = r[r[:, i] > 0]          # a process that has exited reads 0
            out[name] = float(np.interp(t1, alive[:, 0], alive[:, i])
                              - np.interp(t0, alive[:, 0], alive[:, i])) if len(alive) else 0.0
        return out


def _controller_file(tmp: Path, path: str | None) -> str:
    if path:
        return str(Path(path).resolve())
    from rail_core.control.controller_file import save_controller, static_gain_controller
    Dc = np.zeros((4, 8))
    for j, (ia, idf) in enumerate([(0, 2), (1, 3), (4, 6), (5, 7)]):
        Dc[j, ia], Dc[j, idf] = -1500.0, -1e4
    return str(save_controller(static_gain_controller(Dc), tmp / 'static_gain.json'))


def _period_stats(ticks, T, skip_s=1.0):
    ticks = np.asarray(ticks)
    if ticks.size < 3:
        return None
    ticks = ticks[ticks > ticks[0] + skip_s]          # drop start-up
    p = np.diff(ticks)
    return {'n': int(p.size), 'p50_us': float(np.percentile(p, 50) * 1e6),
            'p99_us': float(np.percentile(p, 99) * 1e6), 'max_us': float(p.max() * 1e6),
            'misses': int(np.sum(p > 1.5 * T)), 'achieved_hz': float(1.0 / p.mean()),
            'p99_error_us': float(np.percentile(np.abs(p - T), 99) * 1e6)}


def _pct(a, scale=1e6):
    a = np.asarray(a)
    if a.size == 0:
        return None
    return {'p50_us': float(np.percentile(a, 50) * scale),
            'p99_us': float(np.percentile(a, 99) * scale), 'max_us': float(a.max() * scale)}


def _read_split(c) -> dict:
    """Compute split into the read of the CDR bytes and the rest, over the updates that
    read the message on their own (read time NaN: read inside the compiled update,
    ``frame_lti_limits``; their share is ``controller_frame_share``)."""
    if 'read_s' not in c or len(c['read_s']) != len(c['compute_s']):
        return {'controller_read': None, 'controller_law': None}
    read, comp = c['read_s'][1000:], c['compute_s'][1000:]
    own = np.isfinite(read)
    return {'controller_read': _pct(read[own]), 'controller_law': _pct((comp - read)[own]),
            'controller_frame_share': float(1.0 - own.mean()) if own.size else None}


def _latency_legs(sim, c, rate: float) -> dict:
    """The latency split by stamp (both logs use CLOCK_MONOTONIC, one clock per host)."""
    if 'pub_log' not in sim or 'answer_log' not in c or not len(c['answer_log']):
        return {}
    pub = dict(zip(sim['pub_log'][:, 0].astype(int), sim['pub_log'][:, 1]))
    back = dict(zip(sim['cmd_log'][:, 0].astype(int), sim['cmd_log'][:, 1]))
    k_of = np.round(c['answer_log'][:, 0] * rate / 1e9).astype(int)   # stamps k / rate
    rows = [(pub[k], a, d, back[k]) for k, a, d in
            zip(k_of, c['answer_log'][:, 1], c['answer_log'][:, 2]) if k in pub and k in back]
    if len(rows) < 10:
        return {}
    r = np.asarray(rows[1000:] if len(rows) > 2000 else rows)
    return {'leg_to_controller': _pct(r[:, 1] - r[:, 0]),
            'leg_in_controller': _pct(r[:, 2] - r[:, 1]),
            'leg_back': _pct(r[:, 3] - r[:, 2])}


def _sched_args(role: str) -> list:
    """The ``--ros-args`` of the loop's node ``role`` ('sim', 'ctl') for :data:`SCHED`."""
    grace = SCHED['answer_grace']
    return ['-p', f"rt_priority:={SCHED['rt_priority']}",
            '-p', f"cpu_affinity:='{SCHED['cpus'][role]}'"] + (
        ['-p', f'answer_grace:={float(grace)}'] if role == 'sim' and grace is not None
        else [])


def floor_phase(seconds: float) -> dict:
    """The floor under the loop's latency, measured just before a realtime phase: the
    1 kHz paced round trip of ``bench_executor.py`` (a timer publishes pre-serialized
    bytes, a second process answers from a raw subscription at once, no computation),
    on the same executor and scheduler as the loop. Its round-trip time is what rclpy,
    DDS and this host give a measurement -> command latency at best, minute by minute."""
    from rail_msgs_py.executor import executor_kind
    env, kind, prio, cpus = _env(), executor_kind(), SCHED['rt_priority'], SCHED['cpus']
    pong = subprocess.Popen([PY, '-c', ROUND_TRIP, 'pong_raw', kind, str(seconds + 60),
                             str(prio), cpus['ctl']],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        r = run_child('ping_paced', kind, seconds, env, seconds * 3 + 90, prio, cpus['sim'])
    finally:
        _stop(pong)
    return {'p50_us': r['paced_rtt_p50_us'], 'p99_us': r['paced_rtt_p99_us'],
            'max_us': r['paced_rtt_max_us'], 'n': r['paced_round_trips']}


def realtime_phase(tmp: Path, duration: float, ctl: str, rate: float,
                   trigger: str = 'measurement') -> dict:
    env = _env()
    logs = {n: tmp / f'{n}_{trigger}_timing.npz' for n in ('sim', 'ctl', 'empty')}
    out = open(tmp / f'realtime_{trigger}.log', 'w')
    ps = [subprocess.Popen([PY, '-c', EMPTY_TIMER, str(rate), str(logs['empty']),
                            str(SCHED['rt_priority'])], env=env, stdout=out,
                           stderr=subprocess.STDOUT),
          subprocess.Popen([PY, '-m', 'rail_controller_node.controller_node', '--ros-args',
                            *_sched_args('ctl'),
                            '-p', f'controller_file:={ctl}', '-p', 'mode:=realtime',
                            '-p', f'trigger:={trigger}',
                            '-p', f'timing_log:={logs["ctl"]}'], env=env, stdout=out,
                           stderr=subprocess.STDOUT),
          subprocess.Popen([PY, '-m', 'rail_sim_node.sim_node', '--ros-args',
                            *_sched_args('sim'),
                            '-p', 'mode:=realtime', '-p', f'rate_hz:={float(rate)}',
                            # the loop's timing is measured here, not comfort: no run-in
                            '-p', f'duration_s:={duration + 2.0}', '-p', 'run_in_s:=0.0',
                            '-p', f'timing_log:={logs["sim"]}'], env=env, stdout=out,
                           stderr=subprocess.STDOUT)]
    try:
        ps[2].wait(duration * 3 + 60)
    except subprocess.TimeoutExpired:
        pass
    for p in ps:
        _stop(p)
    out.close()
    _require_logs(logs, Path(out.name))
    T = 1.0 / rate
    sim, c, e = (np.load(logs[n]) for n in ('sim', 'ctl', 'empty'))
    return {'controller_period': _period_stats(c['tick_s'], T),
            'empty_timer_period': _period_stats(e['tick_s'], T),
            'sim_period': _period_stats(sim['tick_s'], T),
            'controller_compute': _pct(c['compute_s'][1000:]),
            'controller_publish': _pct(c['publish_s'][1000:]),
            **_read_split(c),
            'empty_timer_compute': _pct(e['compute_s'][1000:]),
            'latency': _pct(sim['latency_s'][1000:]),
            **_latency_legs(sim, c, rate),
            'sim_realtime_factor': float(sim['steps'] / rate / sim['wall_s']),
            'sim_late_steps': int(sim['late_steps']) if 'late_steps' in sim else None,
            'trigger': trigger}


def _recorded_run(tmp: Path, name: str, mode: str, duration: float, ctl: str,
                  rate: float) -> Path:
    """One recorded run (recorder, controller, simulator in ``mode``) on the default track;
    the bag's path."""
    env, bag = _env(), tmp / f'{name}.mcap'
    out = open(tmp / f'{name}.log', 'w')
    ps = [subprocess.Popen([PY, '-m', 'rail_recorder.recorder_node', '--ros-args',
                            '-p', f'output:={bag}'], env=env, stdout=out,
                           stderr=subprocess.STDOUT),
          subprocess.Popen([PY, '-m', 'rail_controller_node.controller_node', '--ros-args',
                            *_sched_args('ctl'), '-p', f'controller_file:={ctl}',
                            '-p', f'mode:={mode}'], env=env, stdout=out,
                           stderr=subprocess.STDOUT)]
    if mode == 'realtime':      # the simulator starts at once: give the others a start
        time.sleep(3.0)
    sim = subprocess.Popen([PY, '-m', 'rail_sim_node.sim_node', '--ros-args',
                            *_sched_args('sim'), '-p', f'mode:={mode}',
                            '-p', f'rate_hz:={float(rate)}', '-p', f'duration_s:={duration}',
                            '-p', 'run_in_s:=0.0',
                            '-p', 'min_subscribers:=2'], env=env, stdout=out,
                           stderr=subprocess.STDOUT)
    try:
        sim.wait(duration * 50 + 120)
    except subprocess.TimeoutExpired:
        _stop(sim)
    for p in reversed(ps):
        _stop(p, timeout=30.0)
    out.close()
    if not bag.exists():
        raise SystemExit(f'bench_realtime: the {name} run wrote no bag:\n'
                         + Path(out.name).read_text()[-3000:])
    return bag


def _wz_on_common_stamps(a: Path, b: Path, rate: float) -> dict:
    """Wz (eq. 2.1) at the four actuator positions of two bags over the measurement stamps
    both hold (a realtime recording may miss its first samples or a few inside)."""
    from rail_core.bag.reader import read_topics
    from rail_core.comfort import ride_indices_wz
    from rail_msgs_py.channels import ACC_CHANNELS
    from rail_msgs_py.topics import MEASUREMENTS
    cols = []
    for path in (a, b):
        m = read_topics(path, [MEASUREMENTS])[0][MEASUREMENTS]
        idx = [m.names.index(c) for c in ACC_CHANNELS]
        cols.append(dict(zip(m.stamp_ns.tolist(), m.values('position')[:, idx])))
    common = sorted(set(cols[0]) & set(cols[1]))
    wz = [ride_indices_wz(np.array([c[k] for k in common]), rate) for c in cols]
    return {'samples': len(common), 'wz_a': dict(zip(ACC_CHANNELS, wz[0].tolist())),
            'wz_b': dict(zip(ACC_CHANNELS, wz[1].tolist())),
            'max_rel_diff': float(np.max(np.abs(wz[0] / wz[1] - 1.0)))}


def quality_phase(tmp: Path, duration: float, ctl: str, rate: float, floor_s: float
                  ) -> dict:
    """The realtime loop's quality where it matters, as ratios in one run: the latency
    measurement -> command as the recorder received them (its p99 against the floor, an
    empty paced round trip measured just before), the share of samples answered within one
    period, the share of plant steps that applied a fresh answer (the simulator's
    ``fresh_answer_share``), and the realtime run's Wz at the four positions against a
    lock-step run on the same track (the offline closed loop's numbers)."""
    from rail_core.bag import analysis as bag_analysis
    floor = floor_phase(floor_s)
    rt_bag = _recorded_run(tmp, 'quality_realtime', 'realtime', duration, ctl, rate)
    ls_bag = _recorded_run(tmp, 'quality_lockstep', 'lockstep', duration, ctl, rate)
    run = bag_analysis.load_run(rt_bag)
    fresh = [float(st['values']['fresh_answer_share']) for msg in run.diagnostics
             for st in msg.get('status', []) if st['name'].endswith(': plant') and
             bag_analysis._number(st['values'].get('fresh_answer_share')) is not None]
    return {'floor': floor, 'answer_timing': run.answer_timing,
            'fresh_answer_share': fresh[-1] if fresh else None,
            'wz': _wz_on_common_stamps(rt_bag, ls_bag, rate)}


def lockstep_phase(tmp: Path, duration: float, ctl: str, record: bool) -> dict:
    env = _env()
    log = tmp / f'lockstep_{int(record)}.npz'
    out = open(tmp / f'lockstep_{int(record)}.log', 'w')
    ps = []
    if record:
        ps.append(subprocess.Popen([PY, '-m', 'rail_recorder.recorder_node', '--ros-args',
                                    '-p', f'output:={tmp / "bench.mcap"}'], env=env,
                                   stdout=out, stderr=subprocess.STDOUT))
    ps.append(subprocess.Popen([PY, '-m', 'rail_controller_node.controller_node',
                                '--ros-args', *_sched_args('ctl'),
                                '-p', f'controller_file:={ctl}',
                                '-p', 'mode:=lockstep'], env=env, stdout=out,
                               stderr=subprocess.STDOUT))
    sim = subprocess.Popen([PY, '-m', 'rail_sim_node.sim_node', '--ros-args',
                            *_sched_args('sim'),
                            '-p', 'mode:=lockstep', '-p', f'duration_s:={duration}',
                            '-p', 'run_in_s:=0.0',
                            '-p', f'min_subscribers:={2 if record else 1}',
                            '-p', f'timing_log:={log}'], env=env, stdout=out,
                           stderr=subprocess.STDOUT)
    pids = {'simulator': sim.pid, 'controller': ps[-1].pid}
    if record:
        pids['recorder'] = ps[0].pid
    sampler = _CpuSampler(pids)
    sampler.start()
    try:
        sim.wait(duration * 50 + 120)
    except subprocess.TimeoutExpired:
        _stop(sim)
    sampler.stop()
    for p in ps:
        _stop(p)
    _require_logs({'sim': log}, Path(out.name))
    d = np.load(log)
    sps = float(d['steps'] / d['wall_s'])
    # CPU per step between the first and the last sample: far less sensitive than the
    # wall time to what else the shared host runs
    pub = d['pub_log']
    used = sampler.used_s(pub[0, 1], pub[-1, 1])
    per = 1e6 / max(int(pub[-1, 0] - pub[0, 0]), 1)
    return {'steps': int(d['steps']), 'wall_s': float(d['wall_s']), 'steps_per_s': sps,
            'realtime_factor_at_1kHz': sps / 1000.0, 'recorder': record,
            'cpu_us_per_step': sum(used.values()) * per,
            'cpu_us_per_step_by_process': {k: v * per for k, v in used.items()}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--duration', type=float, default=60.0, help='realtime phase (s)')
    ap.add_argument('--lockstep-duration', type=float, default=5.0,
                    help='lock-step phase, simulated seconds')
    ap.add_argument('--rate', type=float, default=1000.0)
    ap.add_argument('--controller', help='controller file (default: a static gain)')
    ap.add_argument('--skip-realtime', action='store_true')
    ap.add_argument('--skip-lockstep', action='store_true')
    ap.add_argument('--triggers', default='measurement,timer',
                    help='controller triggers to run the realtime phase with')
    ap.add_argument('--executor', choices=('events', 'single'), default=None,
                    help='executor of every node (default: $RAIL_EXECUTOR or events)')
    ap.add_argument('--no-gc-freeze', action='store_true')
    ap.add_argument('--rt-priority', type=int, default=0,
                    help='SCHED_FIFO priority of simulator, controller and the baselines '
                         '(0 = normal)')
    ap.add_argument('--pin', action='store_true',
                    help='simulator (and the floor\'s sender) on CPU 0, controller (and '
                         'the floor\'s answerer) on CPU 1; baselines otherwise not pinned')
    ap.add_argument('--floor-duration', type=float, default=None,
                    help='the round-trip floor measured before each realtime phase (s; '
                         'default a third of --duration, 0 = none)')
    ap.add_argument('--quality', type=float, default=0.0, metavar='SECONDS',
                    help='also the quality phase: a recorded realtime run of SECONDS and a '
                         'lock-step run on the same track (recorder-side latency against '
                         'the floor, answers within a period, fresh answers, Wz)')
    ap.add_argument('--answer-grace', type=float, default=None, metavar='X',
                    help="the simulator's answer_grace: a step waits up to X of a period "
                         'for its late answer (default: the parameter\'s, 0 = never)')
    ap.add_argument('--json', action='store_true')
    args = ap.parse_args(argv)
    if args.executor:
        os.environ['RAIL_EXECUTOR'] = args.executor
    if args.no_gc_freeze:
        os.environ['RAIL_GC_FREEZE'] = '0'
    SCHED['rt_priority'] = args.rt_priority
    SCHED['answer_grace'] = args.answer_grace
    if args.pin:
        SCHED['cpus'] = {'sim': '0', 'ctl': '1'}
    floor_s = args.duration / 3 if args.floor_duration is None else args.floor_duration
    res = {}
    with tempfile.TemporaryDirectory(prefix='rail_bench_') as td:
        tmp = Path(td)
        ctl = _controller_file(tmp, args.controller)
        if not args.skip_realtime:
            for trig in args.triggers.split(','):
                floor = floor_phase(floor_s) if floor_s > 0 else None
                res[f'realtime_{trig}'] = realtime_phase(tmp, args.duration, ctl, args.rate,
                                                         trig)
                res[f'realtime_{trig}']['round_trip_floor'] = floor
        if not args.skip_lockstep:
            res['lockstep_recorded'] = lockstep_phase(tmp, args.lockstep_duration, ctl, True)
            res['lockstep_no_recorder'] = lockstep_phase(tmp, args.lockstep_duration, ctl,
                                                         False)
        if args.quality > 0:
            res['quality'] = quality_phase(
                tmp, args.quality, ctl, args.rate,
                args.quality / 3 if args.floor_duration is None else args.floor_duration)
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    from rail_msgs_py.executor import executor_kind
    print(f'online stack timing ({os.cpu_count()} cores, shared); rate {args.rate:g} Hz; '
          f"executor {executor_kind()}; gc.freeze {'off' if args.no_gc_freeze else 'on'}; "
          f"SCHED_FIFO {args.rt_priority or 'off'} (simulator, controller, baselines); "
          f"pinned: {'simulator CPU 0, controller CPU 1' if args.pin else 'no'}; answer "
          f"grace {'default' if args.answer_grace is None else f'{args.answer_grace:g}'}")
    for name, r in res.items():
        if not name.startswith('realtime_'):
            continue
        print(f"realtime phase, {args.duration:g} s, controller trigger {r['trigger']}:")
        print(f"{'':28s}{'p50 us':>10s}{'p99 us':>10s}{'max us':>10s}{'misses':>8s}"
              f"{'Hz':>8s}{'p99 err':>9s}")
        for lbl, key in (('controller period', 'controller_period'),
                         ('empty rclpy timer period', 'empty_timer_period'),
                         ('simulator period', 'sim_period')):
            s = r[key]
            if s:
                print(f"{lbl:28s}{s['p50_us']:10.0f}{s['p99_us']:10.0f}{s['max_us']:10.0f}"
                      f"{s['misses']:8d}{s['achieved_hz']:8.0f}{s['p99_error_us']:9.0f}")
        for lbl, key in (('controller compute/step', 'controller_compute'),
                         ('  read apart: the read', 'controller_read'),
                         ('  read apart: the rest', 'controller_law'),
                         ('controller publish/step', 'controller_publish'),
                         ('empty timer callback', 'empty_timer_compute'),
                         ('meas -> command latency', 'latency'),
                         ('  floor: empty round trip', 'round_trip_floor'),
                         ('  sim -> controller callback', 'leg_to_controller'),
                         ('  in the controller', 'leg_in_controller'),
                         ('  controller -> sim callback', 'leg_back')):
            s = r.get(key)
            if s:
                print(f"{lbl:28s}{s['p50_us']:10.1f}{s['p99_us']:10.1f}{s['max_us']:10.1f}")
        if r.get('controller_frame_share') is not None:
            print(f"updates reading the bytes in the compiled call (frame_lti_limits) "
                  f"{100 * r['controller_frame_share']:.1f} %")
        lat, fl = r.get('latency'), r.get('round_trip_floor')
        if lat and fl and fl['p99_us']:
            print(f"latency p99 / floor p99 {lat['p99_us'] / fl['p99_us']:.2f} (floor: "
                  f"{fl['n']} paced 1 kHz round trips just before the phase)")
        ce, ee = r['controller_period'], r['empty_timer_period']
        if ce and ee:
            print(f"p99 period error ratio controller/empty timer "
                  f"{ce['p99_error_us'] / ee['p99_error_us']:.2f}")
        print(f"simulator real-time factor {r['sim_realtime_factor']:.3f}, late (caught-up) "
              f"steps {r['sim_late_steps']}")
    for key, lbl in (('lockstep_recorded', 'with recorder'),
                     ('lockstep_no_recorder', 'without recorder')):
        s = res.get(key)
        if s is None:
            continue
        print(f"lock-step ({lbl}): {s['steps']} steps in {s['wall_s']:.2f} s = "
              f"{s['steps_per_s']:.0f} steps/s ({s['realtime_factor_at_1kHz']:.2f} x real "
              'time at 1 kHz)')
        by = s['cpu_us_per_step_by_process']
        print(f"  CPU per step {s['cpu_us_per_step']:.0f} us: "
              + ', '.join(f'{k} {v:.0f}' for k, v in by.items() if v))
    q = res.get('quality')
    if q:
        _print_quality(q, args.quality)
    return 0


def _print_quality(q: dict, seconds: float) -> None:
    at, fl, wz = q['answer_timing'], q['floor'], q['wz']
    print(f'quality phase: a recorded realtime run of {seconds:g} s and a lock-step run on '
          'the same track (targets in brackets)')
    if at:
        print(f"  meas -> command at the recorder: p50 {at['p50_us']:.0f} us, p99 "
              f"{at['p99_us']:.0f} us; floor p99 {fl['p99_us']:.0f} us: ratio "
              f"{at['p99_us'] / fl['p99_us']:.2f} (<= 1.5)")
        print(f"  samples answered within one period {at['within_period_share']:.2%} "
              f"(>= 99 %), answered at all {at['answered_share']:.2%}")
    fr = q['fresh_answer_share']
    print('  plant steps with a fresh answer '
          + (f'{fr:.2%} (>= 99 %)' if fr is not None else 'not reported'))
    print(f"  Wz realtime / lock-step over {wz['samples']} common samples: "
          + ', '.join(f"{c.replace('acc_', '')} {wz['wz_a'][c] / wz['wz_b'][c]:.4f}"
                      for c in wz['wz_a'])
          + f"; max difference {wz['max_rel_diff']:.2%} (<= 2 %)")


if __name__ == '__main__':
    sys.exit(main())
