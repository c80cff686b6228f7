"""Drive a managed (lifecycle) node's transitions by hand: the controller's, by default.

Usage::

    python -m rail_bringup.lifecycle [--node /rail_controller] [--timeout S]
        [--wait-subscribers N] [--file FILE] [AT:]COMMAND [[AT:]COMMAND ...]

COMMAND is ``get`` (print the state), ``list`` (the transitions available from it) or a
transition: ``configure``, ``activate``, ``deactivate``, ``cleanup``, ``shutdown``.
Several run in order (``configure activate``), each printed as one line
``/rail_controller: configure: unconfigured -> inactive``; the first that fails ends the
command. ``AT:COMMAND`` waits until the run's simulation time (the stamp of
``/rail/measurements``, from 0, the run-in included) reaches AT seconds first
(``6:deactivate 7.5:activate``: the active suspension off for 1.5 s of the run; the
launcher's ``--transition``); the times may not go back. It talks to the node's
standard services (``<node>/get_state``, ``<node>/change_state``,
``<node>/get_available_transitions``), as ``ros2 lifecycle`` does on a full ROS install.

``configure`` of a node that is inactive (configured) cleans it up first, so that it
loads its controller file again; with ``--file FILE`` the node's ``controller_file``
parameter is set to FILE before (a new controller without restarting the node; refused
while it is active). ``--wait-subscribers N``: before the first transition, wait until N
subscribers listen to ``<node>/transition_event`` (the recorder, so that the bag holds
every transition; the launcher uses it).

A failed transition prints one line ``lifecycle: error: ...`` with the node's reason (from
its ``/diagnostics``, where the controller says why), exit code 1.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import List, Optional, Tuple

__all__ = ['main', 'LifecycleClient', 'LifecycleError', 'TRANSITIONS', 'COMMANDS',
           'EXIT_OK', 'EXIT_FAILED', 'EXIT_BAD_INPUT', 'EXIT_INTERRUPTED',
           'parse_timed_command']

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
TRANSITIONS = ('configure', 'activate', 'deactivate', 'cleanup', 'shutdown')
COMMANDS = ('get', 'list') + TRANSITIONS
PROG = 'lifecycle'
#: seconds given to DDS to match a transition-event reader the graph already shows
SETTLE_S = 0.5
EXIT_CODES = f'''exit codes:
  {EXIT_OK}    every command done
  {EXIT_FAILED}    a transition failed or is not available from the node's state, the node did not
       answer within --timeout, or a parameter set was refused (one line says why)
  {EXIT_BAD_INPUT}    bad input (an option, a command)
  {EXIT_INTERRUPTED}  interrupted (Ctrl-C, SIGTERM)'''


class LifecycleError(Exception):
    """A transition or a request that did not succeed (the message says why)."""


def parse_timed_command(text: str) -> Tuple[Optional[float], str]:
    """``'AT:COMMAND'`` -> ``(AT, COMMAND)``, ``'COMMAND'`` -> ``(None, COMMAND)``;
    ValueError with the reason for an unknown command or a time that is not a finite
    number >= 0."""
    at_text, sep, command = text.rpartition(':')
    at = None
    if sep:
        try:
            at = float(at_text)
        except ValueError:
            raise ValueError(f'{text!r}: the time before the colon must be a number of '
                             'seconds') from None
        if not (math.isfinite(at) and at >= 0):
            raise ValueError(f'{text!r}: the time must be a finite number of seconds >= 0')
    if command not in COMMANDS:
        raise ValueError(f"unknown command {command!r} (one of {', '.join(COMMANDS)})")
    return at, command


class LifecycleClient:
    """The lifecycle services of node ``name`` through a node of our own in a context of
    our own (``rclpy`` imported here: the command's ``--help`` needs no ROS)."""

    def __init__(self, name: str, timeout_s: float):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        self.name = '/' + name.strip('/')
        self.timeout_s = timeout_s
        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(f'lifecycle_client_{int(time.time() * 1e3) % 10 ** 9}',
                                      context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._diag: List[tuple] = []            # (receive time, state, reason) of the node
        self._event_readers: Optional[int] = None   # as the node's own diagnostics say
        self._clients = {}
        self._diag_sub = self._subscribe_diagnostics()
        self._sim_sub = None
        self.sim_time_ns: Optional[int] = None    # the newest measurement's stamp

    def wait_sim_time(self, at_s: float) -> None:
        """Wait (without a time limit: a run may be long) until a measurement stamped at
        or after ``at_s`` seconds of simulation time arrived."""
        if self._sim_sub is None:
            from rclpy.qos import qos_profile_sensor_data
            from sensor_msgs.msg import JointState
            from rail_bringup.netns import stamp_ns_of
            from rail_msgs_py import topics as tp

            def on_measurement(data: bytes) -> None:
                self.sim_time_ns = max(self.sim_time_ns or 0, stamp_ns_of(data))
            # best effort, keep last: a reader that never paces the loop
            self._sim_sub = self.node.create_subscription(
                JointState, tp.MEASUREMENTS, on_measurement, qos_profile_sensor_data,
                raw=True)
        at_ns = int(round(at_s * 1e9))
        self.spin_until(lambda: (self.sim_time_ns or 0) >= at_ns, math.inf)

    def _subscribe_diagnostics(self):
        from diagnostic_msgs.msg import DiagnosticArray
        from rail_msgs_py.qos import DIAGNOSTICS_QOS
        hardware_id = self.name.rsplit('/', 1)[-1]

        def on_diag(msg):
            for st in msg.status:
                if st.hardware_id == hardware_id:
                    kv = {v.key: v.value for v in st.values}
                    if 'lifecycle_state' in kv:
                        self._diag.append((time.monotonic(), kv['lifecycle_state'],
                                           kv.get('lifecycle_reason', '')))
                    if 'transition_event_subscribers' in kv:
                        self._event_readers = int(kv['transition_event_subscribers'])
        return self.node.create_subscription(DiagnosticArray, '/diagnostics', on_diag,
                                             DIAGNOSTICS_QOS)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)

    # ------------------------------------------------------------------ plumbing
    def spin_until(self, done, timeout_s: float) -> bool:
        t_end = time.monotonic() + timeout_s
        while not done() and time.monotonic() < t_end:
            self.executor.spin_once(timeout_sec=0.02)
        return bool(done())

    def _client(self, kind: str):
        if kind not in self._clients:
            import lifecycle_msgs.srv as srv
            types = {'get_state': srv.GetState, 'change_state': srv.ChangeState,
                     'get_available_transitions': srv.GetAvailableTransitions}
            self._clients[kind] = self.node.create_client(types[kind], f'{self.name}/{kind}')
        return self._clients[kind]

    def call(self, kind: str, request):
        client = self._client(kind)
        if not self.spin_until(client.service_is_ready, self.timeout_s):
            raise LifecycleError(f'{self.name}: no lifecycle node answers ({self.name}/{kind} '
                                 f'not available within {self.timeout_s:g} s)')
        future = client.call_async(request)
        if not self.spin_until(future.done, self.timeout_s):
            raise LifecycleError(f'{self.name}/{kind}: no answer within {self.timeout_s:g} s')
        return future.result()

    # ------------------------------------------------------------------ requests
    def state(self) -> str:
        import lifecycle_msgs.srv as srv
        return self.call('get_state', srv.GetState.Request()).current_state.label

    def available(self) -> List[tuple]:
        """``(transition, start state, goal state)`` of each transition from the state now
        (rcl's internal ones left out; the goal is the transition state it passes, e.g.
        'configuring')."""
        import lifecycle_msgs.srv as srv
        resp = self.call('get_available_transitions', srv.GetAvailableTransitions.Request())
        return [(t.transition.label, t.start_state.label, t.goal_state.label)
                for t in resp.available_transitions if t.transition.label in TRANSITIONS]

    def reason(self, since: float, wait_s: float = 2.0) -> str:
        """The node's reason for its state, from the first of its /diagnostics received
        after ``since`` (it publishes one at each transition), '' if none came."""
        self.spin_until(lambda: any(t >= since for t, _, _ in self._diag), wait_s)
        after = [(s, r) for t, s, r in self._diag if t >= since]
        return after[0][1] if after else ''

    def change(self, transition: str) -> str:
        """Run ``transition``; returns ``'<transition>: <from> -> <to>'``, LifecycleError
        with why it is not available or failed."""
        import lifecycle_msgs.msg as msg
        import lifecycle_msgs.srv as srv
        before = self.state()
        options = self.available()
        if transition not in [t for t, _, _ in options]:
            raise LifecycleError(
                f'{self.name}: cannot {transition} from {before} (available: '
                f"{', '.join(t for t, _, _ in options) or 'none'})")
        t0 = time.monotonic()
        req = srv.ChangeState.Request(transition=msg.Transition(label=transition))
        ok = self.call('change_state', req).success
        after = self.state()
        if not ok:
            why = self.reason(t0)
            raise LifecycleError(f'{self.name}: {transition} failed ({before} -> {after})'
                                 + (f': {why}' if why else ''))
        return f'{transition}: {before} -> {after}'

    def set_controller_file(self, path: str) -> None:
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient
        client = AsyncParameterClient(self.node, self.name)
        if not self.spin_until(client.services_are_ready, self.timeout_s):
            raise LifecycleError(f'{self.name}: no parameter services within '
                                 f'{self.timeout_s:g} s')
        future = client.set_parameters([Parameter('controller_file', value=path)])
        if not self.spin_until(future.done, self.timeout_s):
            raise LifecycleError(f'{self.name}: the parameter set was not answered within '
                                 f'{self.timeout_s:g} s')
        result = future.result().results[0]
        if not result.successful:
            raise LifecycleError(f'{self.name}: controller_file not set: {result.reason}')

    def wait_subscribers(self, n: int) -> None:
        """Wait until ``n`` readers take the node's transition events: seen in this
        graph, and in the node's own (its /diagnostics value
        ``transition_event_subscribers``, where it gives one: the events are volatile, a
        reader the node's publisher has not matched yet would miss one)."""
        topic = f'{self.name}/transition_event'
        t_end = time.monotonic() + self.timeout_s
        if not self.spin_until(lambda: self.node.count_subscribers(topic) >= n,
                               self.timeout_s):
            raise LifecycleError(f'{topic}: {self.node.count_subscribers(topic)} of {n} '
                                 f'subscriber(s) within {self.timeout_s:g} s')
        # a node that says nothing within a few of its diagnostics periods says nothing
        since = time.monotonic()
        if not self.spin_until(lambda: (self._event_readers or 0) >= n or (
                self._event_readers is None and time.monotonic() - since > 3.0),
                max(0.0, t_end - time.monotonic())):
            raise LifecycleError(f'{topic}: the node sees {self._event_readers} of {n} '
                                 f'subscriber(s) within {self.timeout_s:g} s')
        # the graph shows a reader before DDS has matched it with the node's event writer
        # (rclpy gives no handle on that writer to ask): a moment for the match, so that
        # the first event is not sent before it
        self.spin_until(lambda: False, SETTLE_S)


def _parse_args(argv):
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split('\n')[0],
                                 epilog=EXIT_CODES,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--node', default='/rail_controller',
                    help='the managed node (default /rail_controller)')
    ap.add_argument('--timeout', type=float, default=20.0,
                    help='seconds to wait for the node and each answer (default 20)')
    ap.add_argument('--wait-subscribers', type=int, default=0, metavar='N',
                    help='before the first transition, wait for N subscribers of '
                    '<node>/transition_event (a recorder)')
    ap.add_argument('--file', help='configure: set controller_file to FILE first')
    ap.add_argument('commands', nargs='+', metavar='[AT:]COMMAND',
                    help=f"one or more of {', '.join(COMMANDS)}; AT: at simulation time "
                    'AT s')
    args = ap.parse_args(argv)
    try:
        args.timed = [parse_timed_command(c) for c in args.commands]
    except ValueError as exc:
        ap.error(str(exc))
    times = [at for at, _ in args.timed if at is not None]
    if times != sorted(times):
        ap.error(f'the times go back ({", ".join(f"{t:g}" for t in times)}): give the '
                 'commands in the order of their times')
    args.commands = [c for _, c in args.timed]
    if not args.timeout > 0:
        ap.error('--timeout must be positive')
    if args.wait_subscribers < 0:
        ap.error('--wait-subscribers must be >= 0')
    if args.file is not None and 'configure' not in args.commands:
        ap.error('--file goes with configure')
    if not args.node.strip('/') or ' ' in args.node:
        ap.error(f'--node {args.node!r} is not a node name')
    return args


def _file_for_node(path: str) -> str:
    """``path`` absolute when it exists here (the node may run in another directory);
    as given otherwise (a path on the node's host)."""
    p = Path(path)
    return str(p.resolve()) if p.exists() else path


def _run(client: LifecycleClient, args) -> None:
    if args.wait_subscribers:
        client.wait_subscribers(args.wait_subscribers)
    for at, command in args.timed:
        head = f'{client.name}: '
        if at is not None:
            client.wait_sim_time(at)
            head += f'at t = {client.sim_time_ns / 1e9:g} s: '
        if command == 'get':
            print(f'{head}{client.state()}', flush=True)
        elif command == 'list':
            state = client.state()
            options = client.available()
            print(f'{head}{state}; available: ' +
                  (', '.join(t for t, _, _ in options) or 'none'), flush=True)
        else:
            if command == 'configure':
                if client.state() == 'inactive':
                    print(f'{head}{client.change("cleanup")}', flush=True)
                if args.file is not None:
                    state = client.state()
                    if state != 'unconfigured':
                        hint = ' (deactivate first)' if state == 'active' else ''
                        raise LifecycleError(f'{client.name}: cannot configure from {state}'
                                             + hint)
                    client.set_controller_file(_file_for_node(args.file))
                    print(f'{head}controller_file := {args.file}', flush=True)
            print(f'{head}{client.change(command)}', flush=True)


def main(argv: Optional[List[str]] = None) -> int:
    args = _parse_args(argv)
    client = None
    try:
        client = LifecycleClient(args.node, args.timeout)
        _run(client, args)
    except LifecycleError as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted', file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        if client is not None:
            client.close()
    return EXIT_OK


if __name__ == '__main__':
    sys.exit(main())
