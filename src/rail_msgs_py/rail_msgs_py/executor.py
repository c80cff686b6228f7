"""The executor our nodes spin on, and the loop that spins it.

``rclpy.experimental.EventsExecutor`` driven by ``spin_once()`` in a loop (default), or the
classic ``SingleThreadedExecutor`` (``RAIL_EXECUTOR=single`` in the environment, for
comparison). The events executor dispatches a callback at a fraction of the single-threaded
one's cost, which rebuilds its wait set in Python on every spin: a 1 kHz timer and a
two-process round trip cost much less CPU, though the timer's period jitter is no better
(``benchmarks/bench_executor.py`` measures both executors).

Never ``EventsExecutor.spin()`` (Jazzy's rclpy 7.1): it delivers no messages from another
process, burns a whole core and ignores SIGINT/SIGTERM; ``spin_once()`` in a loop delivers
everything and returns to Python often enough for signals and stop conditions.
"""
from __future__ import annotations

import gc
import os
import re
import signal
import sys
import time
from typing import Callable, Optional, Sequence, Tuple, Type

import rclpy
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.signals import SignalHandlerOptions

from .params import ParamsFileError, check_params_files, params_file_args

__all__ = ['EXECUTORS', 'executor_kind', 'make_executor', 'freeze_heap',
           'parse_cpu_list', 'set_cpu_affinity', 'set_niceness', 'set_realtime_priority',
           'spin_until', 'StopRequests', 'run_loop_node', 'init_rclpy']

EXECUTORS = ('events', 'single')
ENV_VAR = 'RAIL_EXECUTOR'


def executor_kind(kind: Optional[str] = None) -> str:
    """The executor kind: ``kind``, else ``$RAIL_EXECUTOR``, else 'events'."""
    kind = kind or os.environ.get(ENV_VAR, '') or 'events'
    if kind not in EXECUTORS:
        raise ValueError(f'{ENV_VAR}={kind!r}: must be one of {list(EXECUTORS)}')
    return kind


def make_executor(kind: Optional[str] = None, context=None) -> Executor:
    """A new executor of :func:`executor_kind` ``kind``."""
    if executor_kind(kind) == 'events':
        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def freeze_heap() -> bool:
    """After start-up: collect once and move every object alive now to the permanent
    generation (``gc.freeze``), so the cyclic collector's passes in the loop only walk
    what the loop allocates. ``RAIL_GC_FREEZE=0`` switches it off (for comparison)."""
    if os.environ.get('RAIL_GC_FREEZE', '1') == '0':
        return False
    gc.collect()
    gc.freeze()
    return True


def set_realtime_priority(priority: int, logger=None) -> bool:
    """Put every thread of this process (the Python loop and the middleware's receive and
    event threads) under ``SCHED_FIFO`` at ``priority`` (1..99), as a HIL set-up does for
    its loop processes; 0 leaves the scheduler alone. Returns whether it was applied; not
    permitted (no CAP_SYS_NICE / rtprio limit) -> a warning through ``logger``, no error."""
    if not priority:
        return False
    if not 1 <= int(priority) <= 99:
        raise ValueError(f'rt_priority must be 0 (off) or 1..99, got {priority!r}')
    tids = _threads()
    try:
        for tid in tids:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (PermissionError, OSError, AttributeError) as exc:
        if logger is not None:
            logger.warning(f'rt_priority {priority}: SCHED_FIFO not permitted here ({exc}); '
                           'running with the normal scheduler')
        return False
    if logger is not None:
        logger.info(f'SCHED_FIFO priority {priority} on {len(tids)} threads')
    return True


def parse_cpu_list(spec: str) -> list[int]:
    """The CPUs of a list in the syntax of ``taskset -c`` and the kernel's ``isolcpus``
    (``'1'``, ``'0,2'``, ``'2-3'``, ``'0,2-3'``), sorted; ``''`` -> ``[]`` (no pinning)."""
    if not isinstance(spec, str):
        raise ValueError(f'cpu_affinity must be a string such as "1" or "2-3", got {spec!r}')
    cpus: set = set()
    for part in filter(None, (p.strip() for p in spec.split(','))):
        lo, sep, hi = part.partition('-')
        try:
            a, b = (int(lo), int(hi)) if sep else (int(lo), int(lo))
        except ValueError:
            raise ValueError(f'cpu_affinity {spec!r}: {part!r} is not a CPU number or a '
                             'range such as 2-3') from None
        if a < 0 or b < a:
            raise ValueError(f'cpu_affinity {spec!r}: {part!r} is not a CPU number or a '
                             'range such as 2-3')
        cpus.update(range(a, b + 1))
    if spec.strip() and not cpus:
        raise ValueError(f'cpu_affinity {spec!r} names no CPU')
    return sorted(cpus)


def set_cpu_affinity(spec: str, logger=None) -> list[int]:
    """Pin every thread of this process (threads started later inherit it) to the CPUs of
    ``spec`` (:func:`parse_cpu_list`), as a HIL set-up puts its loop processes on cores of
    their own (``isolcpus``); ``''`` leaves them alone. Returns the CPUs applied.
    ValueError for a bad list or a CPU this process may not run on (the usable ones named)."""
    cpus = parse_cpu_list(spec)
    if not cpus:
        return []
    usable = sorted(os.sched_getaffinity(0))
    missing = sorted(set(cpus) - set(usable))
    if missing:
        raise ValueError(f'cpu_affinity {spec!r}: CPU {", ".join(map(str, missing))} '
                         f'not usable here (usable: {",".join(map(str, usable))})')
    tids = _threads()
    for tid in tids:
        try:
            os.sched_setaffinity(tid, cpus)
        except ProcessLookupError:          # a thread that ended meanwhile
            pass
    if logger is not None:
        logger.info(f'pinned to CPU {",".join(map(str, cpus))} ({len(tids)} threads)')
    return cpus


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir('/proc/self/task')]
    except OSError:
        return [0]


def set_niceness(nice: int, logger=None) -> bool:
    """Set the niceness of every thread of this process (Linux nice is per thread, and the
    middleware's threads exist before a node can read its parameters) to ``nice``."""
    try:
        for tid in _threads():
            os.setpriority(os.PRIO_PROCESS, tid, int(nice))
    except (PermissionError, OSError, AttributeError) as exc:
        if logger is not None:
            logger.warning(f'nice {nice}: not applied ({exc})')
        return False
    return True


def detach_from_executors(node, subscription):
    """Keep ``subscription`` (created by ``node.create_subscription``) out of every
    executor, for a node that takes its messages itself (``take_message`` in a timer):
    executors dispatch what ``node.subscriptions`` lists, so it is taken off that list
    (rclpy has no public call for it; checked with rclpy 7.1.6's EventsExecutor and
    SingleThreadedExecutor, see the recorder tests). It stays the node's in the ROS graph,
    and the node destroys it with itself. Returns ``subscription``."""
    node._subscriptions.remove(subscription)
    return subscription


def spin_until(executor: Executor, stop: Callable[[], bool] = lambda: False,
               timeout_s: float = 0.05, context=None, freeze: bool = True) -> None:
    """Spin ``executor`` (``spin_once`` in a loop) until ``stop()`` or rclpy shuts down;
    :func:`freeze_heap` first unless ``freeze`` is False.

    KeyboardInterrupt and ExternalShutdownException propagate to the caller, as from
    ``Executor.spin()``.
    """
    if freeze:
        freeze_heap()
    while rclpy.ok(context=context) and not stop():
        executor.spin_once(timeout_sec=timeout_s)


class StopRequests:
    """Our nodes' SIGINT/SIGTERM handler (``rclpy.init(...,
    signal_handler_options=SignalHandlerOptions.NO)``): it counts the requests and the
    loop polls :attr:`count`, so a stop is never an exception inside library code.

    rclpy's own handlers shut the context down from the signal: a stop during start-up
    would break whatever the constructor is creating (an ``RCLError`` traceback and exit
    code 1, numba's "no compiled object yet" when a compilation is cut, "rcl_shutdown
    already called" at clean-up). With this one the node finishes starting, sees the
    request and stops cleanly. ``raise_on`` (e.g. 2): that request raises
    ``KeyboardInterrupt`` instead, so an impatient second Ctrl-C still breaks off a long
    start-up; None: only counted (the recorder's second request ends its draining).
    """

    def __init__(self, raise_on: Optional[int] = None):
        self.count = 0
        self.raise_on = raise_on

    def __call__(self, signum, frame) -> None:
        self.count += 1
        if self.raise_on is not None and self.count >= self.raise_on:
            raise KeyboardInterrupt

    def __bool__(self) -> bool:
        return self.count > 0

    @classmethod
    def install(cls, raise_on: Optional[int] = None) -> 'StopRequests':
        """A new handler, installed for SIGINT and SIGTERM."""
        stops = cls(raise_on)
        signal.signal(signal.SIGINT, stops)
        signal.signal(signal.SIGTERM, stops)
        return stops

    def ignore_further(self) -> None:
        """From now on (clean-up) further requests are counted, never raised."""
        self.raise_on = None


def init_rclpy(prog: str, args: Optional[Sequence[str]] = None) -> Optional[int]:
    """``rclpy.init`` with our signal handling, after checking the parameter files of the
    arguments (:func:`rail_msgs_py.params.check_params_files`); a bad file or argument
    prints one line ``<prog>: error: ...`` (rcl's own error without its source
    locations when rcl refuses what the check let pass) and returns 2, else None."""
    try:
        check_params_files(params_file_args(sys.argv if args is None else args))
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except ParamsFileError as exc:
        print(f'{prog}: error: {exc}', file=sys.stderr)
        return 2
    except _rclpy.RCLError as exc:
        text = re.sub(r',? at \S+:\d+', '', str(exc)).strip()
        print(f'{prog}: error: {text}', file=sys.stderr)
        return 2
    return None


def run_loop_node(prog: str, make_node: Callable[[], object],
                  bad_input: Tuple[Type[BaseException], ...],
                  args: Optional[Sequence[str]] = None) -> int:
    """The ``main`` of a loop node (simulator, controller): start, spin, stop cleanly.

    ``make_node()`` builds the node; it has ``rt_priority`` and ``cpu_affinity``
    parameters (:func:`set_realtime_priority`, :func:`set_cpu_affinity`), a
    ``write_timing_log()`` method, and may have ``done`` (the run ended by itself: spinning
    stops, and the last messages get 0.2 s to leave) and ``exit_code``. Returns 2 after
    printing ``<prog>: error: ...`` when ``make_node`` raises one of ``bad_input`` (a bad
    parameter or file, a malformed parameter file: :func:`init_rclpy`), 0 after a stop
    (SIGINT/SIGTERM through :class:`StopRequests`, also during start-up: ``<prog>: stopped
    during start-up``; a second request breaks a long start-up off), else the node's
    ``exit_code`` (0 if it has none). A node's ``at_exit()``, if it has one, runs once its
    loop has ended (a summary of the run).
    """
    bad = init_rclpy(prog, args)
    if bad is not None:
        return bad
    stops = StopRequests.install(raise_on=2)
    node = None
    code = 0
    try:
        try:
            node = make_node()
            set_cpu_affinity(node.get_parameter('cpu_affinity').value, node.get_logger())
        except bad_input as exc:
            print(f'{prog}: error: {exc}', file=sys.stderr)
            return 2
        if stops:
            print(f'{prog}: stopped during start-up', file=sys.stderr)
            return 0
        executor = make_executor()
        executor.add_node(node)
        set_realtime_priority(node.get_parameter('rt_priority').value, node.get_logger())
        spin_until(executor, lambda: getattr(node, 'done', False) or bool(stops))
        code = getattr(node, 'exit_code', 0)
        if getattr(node, 'done', False) and not stops:      # let the last messages leave
            t_end = time.monotonic() + 0.2
            while time.monotonic() < t_end:
                executor.spin_once(timeout_sec=0.02)
    except (KeyboardInterrupt, ExternalShutdownException):
        if node is None:
            print(f'{prog}: start-up broken off', file=sys.stderr)
    finally:
        stops.ignore_further()           # a further request must not cut clean-up
        if node is not None:
            if hasattr(node, 'at_exit'):
                node.at_exit()
            node.write_timing_log()
            node.destroy_node()
        rclpy.try_shutdown()
    return code
