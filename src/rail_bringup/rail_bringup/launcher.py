"""Start the online stack (simulator, controller, recorder) as separate processes.

Usage (``ros2_ws/launch.sh`` calls this)::

    python -m rail_bringup.launcher [--mode realtime|lockstep] [--duration S] [--run-in S]
        [--params FILE] [--controller FILE] [--passive] [--bag PATH] [--no-record]
        [--live [--live-port PORT]] [--transition AT:TRANSITION ...]
        [--netns [--link-down AT:SECONDS ...]]

Each node runs as ``<venv python> -m <module> --ros-args --params-file ... -p ...``; the
params files are ROS 2 YAML with one section per node (``rail_sim``, ``rail_controller``,
``rail_recorder``), default ``sim.yaml`` and ``controller.yaml`` of this package's
``params/`` (:func:`params_dir`); a ``--params`` file is applied after them (it may hold
any of the sections).  The run lasts
the simulator's run-in (``--run-in``, else its ``run_in_s``: the start-up transient, which
``rail bag analyze`` drops) plus ``--duration`` evaluated seconds of simulated time (the
simulator stops itself); then the
controller and the recorder get SIGINT (SIGTERM, then SIGKILL after a timeout) and the bag
path is printed.  Ctrl-C stops everything the same way.

Before any node starts, the parameter files are checked (one line and exit code 2 for
the first fault): valid YAML, node sections ``rail_sim``, ``rail_controller``,
``rail_recorder`` (or a wildcard) only, every value accepted by its node's schema. The
controller is told the simulator's ``rate_hz`` (a controller file made for another rate
is refused) and writes a summary of its run, from which the last line says whether the
run was degraded.

The controller is a managed (lifecycle) node started with ``autostart:=false``: once it
runs (and, when recording, once the recorder listens to its transition events, so the
bag holds them), the launcher configures and activates it (``python -m
rail_bringup.lifecycle configure activate``), then starts the simulator. A controller
file the controller refuses fails the run there, with the controller's reason.

``--netns`` runs the simulator and the recorder in one network namespace and the
controller in another, joined by a veth pair (the two computers of a HIL bench; DDS over
UDP between them): :mod:`rail_bringup.netns`. It needs root and iproute2's ``ip``.
``--link-down AT:SECONDS`` takes that link down at simulation time AT for SECONDS.

``--transition AT:TRANSITION`` (``deactivate`` or ``activate``, repeatable) drives the
controller's lifecycle at simulation time AT (``python -m rail_bringup.lifecycle
AT:TRANSITION ...`` on the controller's host, started with the simulator): the active
suspension switched off and on again while the train runs. A transition that fails ends
the run (exit 1).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

from ament_index_python.packages import get_package_share_directory

from rail_controller_node.controller_node import EXIT_DEGRADED
from rail_controller_node.params import SCHEMA as CONTROLLER_SCHEMA
from rail_core.control.controller_file import save_controller, zero_controller
from rail_core.signals import CONTROLLER_TRANSITION_EVENT
from rail_bringup import dds_profile, live
from rail_bringup import netns
from rail_bringup.lifecycle import parse_timed_command
from rail_msgs_py.params import ParamsFileError, check_params_files
from rail_recorder.recorder_node import SCHEMA as RECORDER_SCHEMA
from rail_sim_node.params import SCHEMA as SIM_SCHEMA

__all__ = ['main', 'build_commands', 'params_dir', 'stop_process', 'catches_stop_requests',
           'params_files', 'check_params', 'EXIT_OK', 'EXIT_FAILED', 'EXIT_BAD_INPUT',
           'EXIT_DEGRADED', 'EXIT_INTERRUPTED', 'verdict']

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
#: what ``--transition`` may schedule (the others end the controller's run)
SCHEDULED_TRANSITIONS = ('deactivate', 'activate')
SCHEMAS = {'rail_sim': SIM_SCHEMA, 'rail_controller': CONTROLLER_SCHEMA,
           'rail_recorder': RECORDER_SCHEMA}
EXIT_CODES = f'''exit codes (the last line says the same: "[launch] result: ..."):
  {EXIT_OK}    the run completed and was not degraded
  {EXIT_FAILED}    the run failed: a node exited early, the run overran its time limit, the
       simulator failed, or the bag was not written
  {EXIT_BAD_INPUT}    bad input, before any node started (an option, a parameter file, a value)
  {EXIT_DEGRADED}    DEGRADED: the run completed, but the controller was locked out, faulted or
       its measurement stream interrupted or taken over for part of it, or it never
       ran (no measurement taken); the line says why
  {EXIT_INTERRUPTED}  interrupted (Ctrl-C, SIGTERM)'''

ROOT = Path(os.environ.get('RAIL_ROOT', Path(__file__).resolve().parents[3]))


def params_dir() -> Path:
    """The directory of the default parameter files: ``params/`` beside the package
    (the source tree, which an editable install runs from), else the installed
    ``share/rail_bringup/params``: found through the ament index (a colcon install), or
    under this Python's prefix (a pip install, which sets no ``AMENT_PREFIX_PATH``)."""
    source = Path(__file__).resolve().parent.parent / 'params'
    if source.is_dir():
        return source
    try:
        return Path(get_package_share_directory('rail_bringup', print_warning=False)) / 'params'
    except (LookupError, OSError):
        return Path(sys.prefix) / 'share' / 'rail_bringup' / 'params'


def _log(msg: str) -> None:
    print(f'[launch] {msg}', flush=True)


def catches_stop_requests(pid: int) -> bool:
    """Whether process ``pid`` has its stop handler installed, i.e. catches SIGTERM
    (Python's default leaves SIGTERM uncaught; the nodes' ``StopRequests`` catch it from
    the start of ``main``), by the ``SigCgt`` mask of ``/proc/PID/status``. Before that,
    a SIGINT meets Python still importing (a ``KeyboardInterrupt`` traceback, even "Fatal
    Python error: init_import_site"). True where there is no ``/proc`` to tell."""
    try:
        with open(f'/proc/{pid}/status') as f:
            for line in f:
                if line.startswith('SigCgt:'):
                    return bool(int(line.split()[1], 16) >> (signal.SIGTERM - 1) & 1)
    except (OSError, ValueError, IndexError):
        pass
    return True


def stop_process(proc: subprocess.Popen, name: str, timeout_s: float = 5.0,
                 first_timeout_s: float = 20.0) -> int:
    """SIGINT, then SIGTERM, then SIGKILL; returns the exit code. SIGINT waits until the
    process takes stop requests (:func:`catches_stop_requests`), and then gets
    ``first_timeout_s``: a node stopped while it still starts finishes its start-up first
    (building the full plant takes seconds), and a SIGTERM then would only break it off;
    the others ``timeout_s`` each."""
    t_end = time.monotonic() + first_timeout_s
    while proc.poll() is None and not catches_stop_requests(proc.pid) and \
            time.monotonic() < t_end:
        time.sleep(0.05)
    for sig, wait_s in ((signal.SIGINT, max(t_end - time.monotonic(), timeout_s)),
                        (signal.SIGTERM, timeout_s), (signal.SIGKILL, timeout_s)):
        if proc.poll() is not None:
            break
        try:
            proc.send_signal(sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(wait_s)
        except subprocess.TimeoutExpired:
            _log(f'{name} did not stop on {signal.Signals(sig).name}')
    return proc.wait()


def params_files(args) -> list[str]:
    """The parameter files applied, in order: the defaults, then ``--params``."""
    files = [str(params_dir() / 'sim.yaml'), str(params_dir() / 'controller.yaml')]
    files = [f for f in files if Path(f).is_file()]
    if args.params:
        files.append(str(Path(args.params).resolve()))
    return files


def check_params(args) -> dict[str, dict]:
    """The merged sections of the parameter files, every one checked against its node's
    schema (ParamsFileError with one line)."""
    return check_params_files(params_files(args), SCHEMAS)


def sim_run_in_s(args, sections: dict) -> float:
    """The simulator's run-in: ``--run-in``, else its parameter files', else its default."""
    if getattr(args, 'run_in', None) is not None:
        return float(args.run_in)
    return float(sections.get('rail_sim', {}).get('run_in_s', SIM_SCHEMA['run_in_s'].default))


def sim_rate_hz(sections: dict) -> float:
    """The simulator's rate as its parameter files set it (else its default)."""
    rate = sections.get('rail_sim', {}).get('rate_hz', SIM_SCHEMA['rate_hz'].default)
    return float(rate)


def build_commands(args, controller_file: str, bag: str | None,
                   summary_file: str | None = None,
                   sections: dict | None = None) -> dict[str, list[str]]:
    py = sys.executable
    files = params_files(args)
    pf = [a for f in files for a in ('--params-file', f)]
    sections = check_params_files(files, SCHEMAS) if sections is None else sections
    cmds = {}
    sim = [py, '-m', 'rail_sim_node.sim_node', '--ros-args', *pf]
    if args.mode:
        sim += ['-p', f'mode:={args.mode}']
    if args.duration is not None:
        sim += ['-p', f'duration_s:={float(args.duration)}']
    if getattr(args, 'run_in', None) is not None:
        sim += ['-p', f'run_in_s:={float(args.run_in)}']
    if args.mode == 'lockstep':
        # by name: a count of readers is met by any other reader of the domain before the
        # recorder subscribed (its bag would then lack samples)
        readers = ['/rail_controller'] + (['/rail_recorder'] if bag else []) + \
            live.lockstep_readers(args)
        sim += ['-p', f'min_subscribers:={len(readers)}',
                '-p', f'lockstep_readers:={readers!r}']
    cmds['sim'] = sim
    ctl = [py, '-m', 'rail_controller_node.controller_node', '--ros-args', *pf,
           '-p', f'controller_file:={controller_file}']
    if 'rate_hz' not in sections.get('rail_controller', {}):
        ctl += ['-p', f'rate_hz:={sim_rate_hz(sections)}']
    if summary_file:
        ctl += ['-p', f'summary_file:={summary_file}']
    if args.mode:
        ctl += ['-p', f'mode:={args.mode}']
    cmds['controller'] = ctl + ['-p', 'autostart:=false']
    # the launcher drives the controller's transitions (before the simulator starts), once
    # the recorder takes them if it records them
    events = bag and CONTROLLER_TRANSITION_EVENT in sections.get('rail_recorder', {}).get(
        'topics', RECORDER_SCHEMA['topics'].default)
    cmds['lifecycle'] = [py, '-m', 'rail_bringup.lifecycle', '--node', '/rail_controller',
                         '--timeout', '60', '--wait-subscribers', '1' if events else '0',
                         'configure', 'activate']
    if bag:
        cmds['recorder'] = [py, '-m', 'rail_recorder.recorder_node', '--ros-args', *pf,
                            '-p', f'output:={bag}']
    if getattr(args, 'transition', None):
        # --transition: scheduled by simulation time, from the controller's host
        cmds['transitions'] = [py, '-m', 'rail_bringup.lifecycle', '--node',
                               '/rail_controller', '--timeout', '60', *args.transition]
    live_cmd = live.command(args, sim_rate_hz(sections))      # --live: the live view
    if live_cmd:
        cmds['live'] = live_cmd
    return cmds


def _parse_args(argv):
    ap = argparse.ArgumentParser(prog='launch.sh', description=__doc__.split('\n')[0],
                                 epilog=EXIT_CODES,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--mode', choices=('realtime', 'lockstep'), default=None,
                    help='clock mode (default: the params files, else realtime)')
    ap.add_argument('--duration', type=float, default=10.0,
                    help='simulated seconds to run after the run-in: the evaluated part '
                         '(default 10)')
    ap.add_argument('--run-in', type=float, default=None, metavar='SECONDS',
                    help='simulated seconds before them, the start-up transient (default: '
                         "the simulator's run_in_s, "
                         f"{SIM_SCHEMA['run_in_s'].default:g} s; 0: none)")
    ap.add_argument('--params', help='extra ROS 2 params YAML (sections rail_sim, '
                    'rail_controller, rail_recorder)')
    ap.add_argument('--controller', help='controller file (.json); default: passive')
    ap.add_argument('--passive', action='store_true',
                    help='run the zero-force (passive) controller')
    ap.add_argument('--bag', help='bag file to write (default bags/run_<mode>_<time>.mcap)')
    ap.add_argument('--no-record', action='store_true', help='do not start the recorder')
    live.add_arguments(ap)
    ap.add_argument('--netns', action='store_true', help='two hosts on one machine: the '
                    'simulator and the recorder in one network namespace, the controller in '
                    'another, joined by a veth pair (needs root and ip)')
    ap.add_argument('--link-down', action='append', default=[], metavar='AT:SECONDS',
                    help='with --netns: the link down at simulation time AT (from 0, the '
                    'run-in included) for SECONDS (repeatable)')
    ap.add_argument('--transition', action='append', default=[],
                    metavar='AT:TRANSITION',
                    help="the controller's lifecycle transition TRANSITION (deactivate, "
                    'activate) at simulation time AT (from 0, the run-in included; '
                    'repeatable, in the order of their times)')
    args = ap.parse_args(argv)
    if args.link_down and not args.netns:
        ap.error('--link-down needs --netns')
    if args.run_in is not None and not (args.run_in >= 0 and args.run_in < float('inf')):
        ap.error(f'--run-in must be a finite number >= 0, got {args.run_in}')
    # AT is simulation time (stamps from 0): the run lasts the run-in plus --duration
    end_s = args.duration + (SIM_SCHEMA['run_in_s'].default if args.run_in is None
                             else args.run_in)
    try:
        args.outages = netns.check_outages(
            [netns.parse_outage(t) for t in args.link_down], end_s)
    except ValueError as exc:
        ap.error(str(exc))
    if args.duration <= 0:
        ap.error('--duration must be positive')
    check_transitions(ap, args.transition, end_s)
    if args.params and not Path(args.params).is_file():
        ap.error(f'--params {args.params}: no such file')
    if args.controller and not Path(args.controller).is_file():
        ap.error(f'--controller {args.controller}: no such file')
    live.check_arguments(ap, args)
    return args


def check_transitions(ap: argparse.ArgumentParser, items: list, end_s: float) -> None:
    """``ap.error`` (one line, exit 2) unless every ``--transition`` is AT:TRANSITION
    with a deactivate or activate, at times that do not go back, before the run's end
    ``end_s`` (simulation time)."""
    times = []
    for item in items:
        try:
            at, what = parse_timed_command(item)
        except ValueError as exc:
            ap.error(f'--transition {exc}')
        if at is None or what not in SCHEDULED_TRANSITIONS:
            ap.error(f'--transition {item!r}: give AT:TRANSITION, TRANSITION one of '
                     f"{', '.join(SCHEDULED_TRANSITIONS)} (e.g. 6:deactivate)")
        if at >= end_s:
            ap.error(f'--transition {item}: at or after the end of the run ({end_s:g} s '
                     'of simulation time, the run-in included)')
        times.append(at)
    if times != sorted(times):
        ap.error('--transition: give them in the order of their times')


def _controller_file(args, directory: str, rate_hz: float = 1000.0) -> str:
    """The controller file to run: ``--controller``, else a zero-force one at ``rate_hz``
    in ``directory``."""
    if args.passive or not args.controller:
        controller_file = str(save_controller(zero_controller(rate_hz),
                                              Path(directory) / 'passive.json'))
        _log('controller: passive (zero force)' + ('' if args.passive else
                                                    ' -- no --controller given'))
        return controller_file
    controller_file = str(Path(args.controller).resolve())
    _log(f'controller: {controller_file}')
    return controller_file


def _bag_path(args) -> str | None:
    """The bag to record (its directory created), None with ``--no-record``."""
    if args.no_record:
        return None
    stamp = time.strftime('%Y%m%d-%H%M%S')
    bag = str(Path(args.bag).resolve()) if args.bag else \
        str(ROOT / 'bags' / f'run_{args.mode or "realtime"}_{stamp}.mcap')
    Path(bag).parent.mkdir(parents=True, exist_ok=True)
    return bag


def _wait_for_run(procs: dict[str, subprocess.Popen], args,
                  interrupted: Callable[[], bool]) -> int:
    """Wait until the simulator ends the run (0), another node exits early or the run
    overruns its time limit (1), or ``interrupted()``."""
    mode = args.mode or 'realtime'
    limit = (args.duration + getattr(args, 'run_in_total', 0.0)) * \
        (3.0 if mode == 'realtime' else 20.0) + 60.0
    t0 = time.monotonic()
    while not interrupted():
        if procs['sim'].poll() is not None:
            return 0
        # the scheduled transitions end when done; only a failed one ends the run
        dead = [n for n, p in procs.items() if n != 'sim' and p.poll() is not None
                and not (n == 'transitions' and p.returncode == 0)]
        if dead:
            _log(f'{", ".join(dead)} exited early (code '
                 f'{[procs[n].returncode for n in dead]}): stopping the run')
            return 1
        if time.monotonic() - t0 > limit:
            _log(f'the run did not finish within {limit:.0f} s: stopping it')
            return 1
        time.sleep(0.1)
    return 0


def _bring_up(cmd: list[str], env: dict, controller: subprocess.Popen,
              interrupted: Callable[[], bool]) -> int:
    """Configure and activate the controller (the lifecycle command ``cmd``): 0 when
    done, 1 when it failed or the controller exited meanwhile (said why), or when
    ``interrupted()`` (the command stopped)."""
    proc = subprocess.Popen(cmd, env=env, start_new_session=True)
    while proc.poll() is None:
        if interrupted() or controller.poll() is not None:
            stop_process(proc, 'lifecycle', 2.0, 2.0)
            if not interrupted():
                _log(f'controller exited (code {controller.returncode}) before it was active')
            return 1
        time.sleep(0.05)
    if proc.returncode:
        _log(f'the controller was not brought up (lifecycle exit code {proc.returncode}): '
             'stopping the run')
        return 1
    return 0


def verdict(code: int, summary: dict | None) -> tuple[int, str]:
    """The exit code and the last line's text of a run that ended with ``code`` (0, 1 or
    130 so far), given the controller's summary (None: none written)."""
    if code == EXIT_INTERRUPTED:
        return code, 'INTERRUPTED'
    if code:
        return code, 'FAILED (see above)'
    if summary is None:
        return EXIT_FAILED, 'FAILED: the controller wrote no summary of its run'
    rejected = summary.get('rejected') or {}
    why = list(summary.get('degraded') or [])
    if not summary.get('updates'):
        why.insert(0, 'no update in the whole run (no measurement taken: ' + (
            f"{sum(rejected.values())} rejected, {summary.get('last_reject_reason')})"
            if rejected else 'none received)'))
    if why:
        return EXIT_DEGRADED, 'DEGRADED: controller: ' + '; '.join(why)
    note = (' (controller rejected ' + ', '.join(f'{n} {k}' for k, n in rejected.items())
            + ')') if rejected else ''
    return EXIT_OK, 'OK' + note


def _read_summary(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def main(argv=None) -> int:
    args = _parse_args(argv)
    try:
        sections = check_params(args)
    except ParamsFileError as exc:
        print(f'launch.sh: error: {exc}', file=sys.stderr)
        _log(f'result: BAD INPUT (exit code {EXIT_BAD_INPUT})')
        return EXIT_BAD_INPUT
    why = netns.unavailable_reason() if args.netns else None
    if why:
        print(f'launch.sh: error: {why}', file=sys.stderr)
        return EXIT_BAD_INPUT
    tmp = tempfile.TemporaryDirectory(prefix='rail_launch_')
    try:
        code, text = _run(args, sections, Path(tmp.name))
    finally:
        tmp.cleanup()
    _log(f'result: {text} (exit code {code})')
    return code


def _run(args, sections: dict, tmp: Path) -> tuple[int, str]:
    """Run the stack; ``(exit code, verdict text)``."""
    controller_file = _controller_file(args, str(tmp), sim_rate_hz(sections))
    args.run_in_total = sim_run_in_s(args, sections)
    _log(f'run: {args.run_in_total:g} s run-in (the start-up transient, dropped by rail bag '
         f'analyze) + {args.duration:g} s evaluated, simulated time')
    summary_file = tmp / 'controller_summary.json'
    bag = _bag_path(args)
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    env['PYTHONUNBUFFERED'] = '1'
    cmds = build_commands(args, controller_file, bag, str(summary_file), sections)
    procs: dict[str, subprocess.Popen] = {}
    hosts = netns.Hosts(args.netns, args.outages, tmp, _log)
    interrupted = False

    def on_signal(signum, frame):
        nonlocal interrupted
        interrupted = True
    old = signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    code = 0
    try:
        hosts.open()
        hosts.start_faults(env)
        # recorder and controller first, so the simulator finds its subscribers, and the
        # controller active before the simulator's first sample
        for name in ('live', 'recorder', 'controller', 'lifecycle', 'sim', 'transitions'):
            if name == 'lifecycle':
                cmd, penv = hosts.wrap('controller', cmds[name], env)
                code = _bring_up(cmd, penv, procs['controller'], lambda: interrupted)
                if code or interrupted:
                    break
                _log('controller configured and active')
            elif name in cmds:
                cmd, penv = hosts.wrap(name, cmds[name], env)
                if name in ('live', 'recorder') and not hosts.enabled:
                    # the readers that may stall (a recorder stopped by SIGSTOP lost the
                    # controller's commands from then on over shared memory)
                    penv = dds_profile.local_udp_env(penv, tmp)
                procs[name] = subprocess.Popen(cmd, env=penv, start_new_session=True)
                _log(f'started {name} (pid {procs[name].pid})')
        if 'sim' in procs:
            code = _wait_for_run(procs, args, lambda: interrupted)
        if interrupted:
            _log('interrupted: stopping')
        results = {}
        for name in ('sim', 'controller', 'recorder', 'live', 'transitions'):
            if name in procs:
                results[name] = stop_process(procs[name], name)
        _log('exit codes: ' + ', '.join(f'{n} {c}' for n, c in results.items()))
        if results.get('sim', 0) not in (0, -signal.SIGINT):
            code = code or 1
    except netns.NetnsError as exc:
        _log(f'--netns: {exc}')
        code = 1
    finally:
        for name, p in procs.items():
            if p.poll() is None:
                stop_process(p, name, 2.0, 2.0)
        hosts.close()
        signal.signal(signal.SIGINT, old)
    if bag:
        if Path(bag).is_file():
            _log(f'bag: {bag} ({Path(bag).stat().st_size / 1e6:.2f} MB)')
        else:
            _log(f'bag: {bag} was not written')
            code = code or 1
    code = EXIT_INTERRUPTED if interrupted and not code else code
    return verdict(code, _read_summary(summary_file))


if __name__ == '__main__':
    sys.exit(main())
