"""``recorder``: record topics as serialized CDR into a rosbag2-compatible MCAP file.

Usage::

    ros2 run rail_recorder recorder --ros-args -p output:=bags/run1.mcap \\
        -p topics:="['/rail/measurements', '/rail/actuator_forces']"

Parameters (:data:`SCHEMA`; all read-only after start; a bad value stops the node with a
reason)
    ``output`` (str, '')            bag file; '' = ``<bag_directory>/<run_name>_<stamp>.mcap``
    ``bag_directory`` (str, '')     '' = ``$RAIL_ROOT/bags`` if set, else ``./bags``
    ``run_name`` (str, 'run')
    ``topics`` (str[])              default :data:`RECORDED_TOPICS`: every rail topic but
                                    ``/clock`` and ``/rail/actuator_forces``, which repeat
                                    the stamps and the stamped commands (name them to record
                                    them; :data:`~rail_msgs_py.topics.ALL_TOPICS` is all),
                                    and the controller's lifecycle transitions
                                    (``/rail_controller/transition_event``)
    ``types`` (str[], [])           optional, parallel to ``topics``; '' = from the graph
    ``flush_period_s`` (0.5)        chunk close + write period; bounds what a SIGKILL loses
    ``chunk_size`` (1048576)        bytes
    ``compression`` ('zstd')        'zstd', 'lz4' or 'none'
    ``queue_depth`` (1000)          history depth of a best-effort subscription (a reliable
                                    one keeps all: see below)
    ``take_period_s`` (0.01)        how often the recorder takes what has arrived (see
                                    below); ``queue_depth`` must hold that long's messages
    ``discovery_period_s`` (0.2)    graph poll period while topics wait for a publisher
    ``drain_timeout_s`` (3.0)       at a stop, the longest time spent writing what is
                                    still queued (see below)
    ``nice`` (10)                   niceness (0..19) set on every thread of the process:
                                    recording yields the CPU to the simulator and controller
                                    (it has a deep queue and only needs throughput on average)

The controller's transition events (:data:`EAGER_TOPICS`) are subscribed at start, with
their known type, reliable and volatile: rcl publishes each transition once, and a reader
made only after the publisher was discovered could miss the first. Other subscriptions
are created once a publisher of the topic is seen in the graph, with the
QoS adapted to all offers (reliable only if every publisher is reliable), the type taken
from the graph (or checked against ``types``), and the publishers' QoS and type hash
written into the channel metadata. Topics whose publisher never appears still get a
channel (when their type is known) so the bag says they were asked for.

SIGINT/SIGTERM: first what has already reached the recorder is written (it runs behind
the loop, so its queues may hold thousands of messages: it keeps taking them until none has
come for 0.25 s, at most ``drain_timeout_s``; a second signal cuts this short), then the
bag is closed cleanly (metadata, summary, footer) and its path printed. SIGKILL: every
chunk flushed so far stays readable (see :mod:`rail_recorder.recover`).

Taking messages: in batches, not one callback per message. The subscriptions are kept out
of the executor (:func:`rail_msgs_py.executor.detach_from_executors`); a timer takes everything each holds every
``take_period_s`` and writes it in receive order, with DDS's receive time stamp as the
message's ``log_time`` (what a callback would have read from the clock, less the wait).
A message taken so costs the recorder process less CPU than a callback per message
(``benchmarks/bench_recorder_take.py`` measures both); at 1 kHz the recorder takes 4-5
messages per sample, on the cores the loop runs on. Messages received after a take began
wait for the next one, so the file stays in time order.

Losses are counted, not silent. A subscription to reliable publishers keeps all: when the
recorder falls behind (a starved process), its full queue holds back the
acknowledgements and the publishers keep and resend what it has not taken (a lock-step
publisher, which keeps all too, loses nothing; a keep-last one drops its oldest). A
best-effort subscription holds ``queue_depth`` messages, and when the recorder falls that
far behind DDS drops the oldest. Every message carries its publisher's sequence number, so
a gap between two taken messages of a topic is that many lost (:meth:`RecorderNode.lost`;
WARN when it happens, the totals printed at the end and written into the bag as the
Metadata record :data:`~rail_recorder.mcap_bag.LOST_METADATA`, which ``rail bag info``
shows). A topic whose numbers go back (several publishers interleaving, a publisher
restarted) cannot be judged so: ``None``, unknown (the first jump between two publishers
may have been warned about as a loss before the numbers went back). The gaps of a sparse
latched topic (:data:`rail_core.signals.SPARSE_TOPICS`, keep-last-1: the vehicle speed)
are values the next one superseded, not losses: counted apart
(:meth:`RecorderNode.superseded`) and said in the summary.

Executor: :func:`rail_msgs_py.executor.make_executor` (the EventsExecutor driven by
``spin_once()`` in a loop; its ``spin()`` does not deliver reliable messages from another
process and ignores signals, see :mod:`rail_msgs_py.executor`).
"""

from __future__ import annotations

import bisect
import importlib
import os
import sys
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional, Tuple

import rclpy
from rclpy.exceptions import InvalidHandle, ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

from rail_core.signals import CONTROLLER_TRANSITION_EVENT, SPARSE_TOPICS, TRANSITION_EVENT_TYPE
from rail_msgs_py import schemas as _schemas
from rail_msgs_py.executor import (StopRequests, detach_from_executors, init_rclpy,
                                   make_executor, set_niceness, spin_until)
from rail_msgs_py.node import RailNode
from rail_msgs_py.params import Param, Schema
from rail_msgs_py.qos import adapt_request_to_offers
from rail_msgs_py.topics import RECORDED_TOPICS

from .mcap_bag import (COMPRESSIONS, LOST_METADATA, Ros2McapWriter, default_bag_path,
                       qos_to_dict)

__all__ = ['RecorderNode', 'SCHEMA', 'lost_summary', 'main']


def _topics_reason(topics) -> Optional[str]:
    if not topics:
        return 'topics: no topic to record'
    if len(set(topics)) != len(topics):
        return f'topics: duplicated entries in {list(topics)}'
    for t in topics:
        if not t.startswith('/'):
            return f'topics: {t!r} is not a fully qualified name (/...)'
    return None


def _more_than_zero(name: str, unit: str = ''):
    return lambda v: None if v > 0 else f'{name}: must be > 0{unit}, got {v}'


SCHEMA = Schema(
    Param('output', '', "bag file (.mcap); '' = <bag_directory>/<run_name>_<stamp>.mcap"),
    Param('bag_directory', '', "directory of the bag when output is ''; '' = $RAIL_ROOT/bags "
          'if RAIL_ROOT is set, else ./bags'),
    Param('run_name', 'run', "start of the bag's file name when output is ''"),
    Param('topics', tuple(RECORDED_TOPICS), 'topics to record (fully qualified names); '
          'default: every rail topic but /clock and /rail/actuator_forces, which repeat the '
          "stamps and the stamped commands, and the controller's lifecycle transitions "
          '(/rail_controller/transition_event)', check=_topics_reason),
    Param('types', (), "message types, one per topic ('' = the type the graph shows); "
          'empty: every type from the graph'),
    Param('flush_period_s', 0.5, 'period of closing the open chunk and writing it out (s): '
          'bounds what a SIGKILL loses', check=_more_than_zero('flush_period_s')),
    Param('chunk_size', 1024 * 1024, 'MCAP chunk size (bytes)',
          check=_more_than_zero('chunk_size', ' bytes')),
    Param('compression', 'zstd', 'chunk compression', choices=tuple(sorted(COMPRESSIONS))),
    Param('queue_depth', 1000, "subscription history depth: holds a take period's messages",
          check=_more_than_zero('queue_depth')),
    Param('take_period_s', 0.01, 'period of taking what the subscriptions hold and writing '
          'it (s)', check=lambda v: None if 0 < v <= 1 else
          f'take_period_s: must be in (0, 1] s, got {v!r}'),
    Param('discovery_period_s', 0.2, 'graph poll period while topics wait for a publisher '
          '(s)', check=_more_than_zero('discovery_period_s')),
    Param('nice', 10, 'niceness of every thread of the process: recording yields the CPU '
          'to the simulator and the controller', range=(0, 19),
          check=lambda v: None if 0 <= v <= 19 else
          f'nice: must be an integer 0..19, got {v!r}'),
    Param('drain_timeout_s', 3.0, 'at a stop, the longest time spent writing what is still '
          'queued (s)', check=lambda v: None if v >= 0 else
          f'drain_timeout_s: must be >= 0 s, got {v!r}'),
)


#: topics subscribed at start with their known type, not once a publisher is seen: their
#: publisher sends a few volatile messages as soon as it is there (the controller's
#: lifecycle transitions, the first moments after the node appears), which a reader made
#: after its discovery could miss
EAGER_TOPICS = {CONTROLLER_TRANSITION_EVENT: TRANSITION_EVENT_TYPE}


def _receive_time(item) -> int:
    return item[0]


def _import_message(type_name: str):
    pkg, _, name = _schemas.normalise_type(type_name).split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


def _types_for(topics: List[str], types: List[str]) -> List[Optional[str]]:
    """The type of each topic (None: from the graph), each one's .msg files installed."""
    if types and len(types) != len(topics):
        raise ValueError(f'types: {len(types)} entries for {len(topics)} topics '
                         "(give one per topic, '' to discover)")
    types = [(_schemas.normalise_type(t) if t else None)
             for t in (types or [''] * len(topics))]
    for t in types:
        if t is not None:
            _schemas.schema_for(t)          # its .msg files must be installed
    return types


class RecorderNode(RailNode):
    """Subscribe to topics with ``raw=True`` and write every message into an MCAP bag.

    Raises
    ------
    ValueError
        A parameter is invalid (the message names it).
    """

    def __init__(self, node_name: str = 'rail_recorder', **kwargs):
        super().__init__(node_name, **kwargs)
        p = self.declare_schema(SCHEMA)
        topics = list(p['topics'])
        types = _types_for(topics, list(p['types']))
        self.drain_timeout_s = float(p['drain_timeout_s'])
        if p['output']:
            path = Path(p['output'])
        else:
            directory = p['bag_directory'] or (
                Path(os.environ['RAIL_ROOT']) / 'bags' if os.environ.get('RAIL_ROOT')
                else Path('bags'))
            path = default_bag_path(directory, p['run_name'] or 'run')
        self._writer = Ros2McapWriter(path, chunk_size=p['chunk_size'],
                                      compression=p['compression'])
        self.bag_path = self._writer.path
        self._queue_depth = int(p['queue_depth'])
        if p['nice']:
            set_niceness(int(p['nice']), self.get_logger())
        self._pending: Dict[str, Optional[str]] = dict(zip(topics, types))
        self._recording_subs: Dict[str, object] = {}
        self._held: List[Tuple[int, str, bytes]] = []   # received after a take began
        # per topic: the last publication sequence number taken, and the messages lost
        # between taken ones (None: not judged, see the module docstring)
        self._last_seq: Dict[str, int] = {}
        self._lost: Dict[str, Optional[int]] = {}
        self._superseded: Dict[str, int] = {}
        #: messages a callback wrote (the executor dispatched a subscription: 0 unless
        #: :func:`~rail_msgs_py.executor.detach_from_executors` stopped working with an rclpy version)
        self.dispatched = 0
        self._started = time.monotonic()
        self._warned_waiting = False
        self._discovery_timer = self.create_timer(p['discovery_period_s'], self._discover)
        self._take_timer = self.create_timer(p['take_period_s'], self.take)
        self._flush_timer = self.create_timer(p['flush_period_s'], self._writer.flush)
        self.get_logger().info(f'recording {len(topics)} topics to {self.bag_path}')
        for topic, msg_type in EAGER_TOPICS.items():
            if topic in self._pending and self._pending[topic] in (None, msg_type):
                self._subscribe(topic, msg_type, [])     # reliable, volatile: matches rcl's
                del self._pending[topic]
        self._discover()

    # ------------------------------------------------------------------ discovery
    def _discover(self) -> None:
        for topic, wanted in list(self._pending.items()):
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            types = sorted({i.topic_type for i in infos})
            msg_type = wanted or types[0]
            matching = [i for i in infos if i.topic_type == msg_type]
            if not matching:
                self.get_logger().error(
                    f'{topic}: publishers offer {types}, not the requested {msg_type}; '
                    'still waiting')
                continue
            if len(types) > 1:
                self.get_logger().warning(f'{topic}: several types {types}; '
                                          f'recording {msg_type}')
            self._subscribe(topic, msg_type, matching)
            del self._pending[topic]
        if not self._pending:
            self._discovery_timer.cancel()
        elif not self._warned_waiting and time.monotonic() - self._started > 2.0:
            self._warned_waiting = True
            self.get_logger().info(f'waiting for publishers on {sorted(self._pending)}')

    def _subscribe(self, topic: str, msg_type: str, infos) -> None:
        offered = [i.qos_profile for i in infos]
        graph_hash = str(infos[0].topic_type_hash) if infos else ''
        local_hash = _schemas.type_hash(msg_type)
        if graph_hash.startswith('RIHS') and graph_hash != local_hash:
            self.get_logger().warning(f'{topic}: publisher type hash {graph_hash} differs '
                                      f'from the installed {local_hash}')
        type_hash = graph_hash if graph_hash.startswith('RIHS') else local_hash
        self._writer.add_topic(topic, msg_type, [qos_to_dict(q) for q in offered], type_hash)

        def on_message(data: bytes, _topic=topic) -> None:
            # only if an executor dispatches the subscription after all (see detach_from_executors)
            self.dispatched += 1
            self._writer.write(_topic, data, time.time_ns())

        qos = adapt_request_to_offers(offered, depth=self._queue_depth)
        self._recording_subs[topic] = detach_from_executors(self, self.create_subscription(
            _import_message(msg_type), topic, on_message, qos, raw=True))
        self.get_logger().info(f'{topic} [{msg_type}] subscribed '
                               f'({qos.reliability.name.lower()}, '
                               f'{qos.history.name.lower().replace("_", " ")}, '
                               f'{len(infos)} publisher(s))')

    # ------------------------------------------------------------------ taking
    def take(self, final: bool = False) -> int:
        """Take everything the subscriptions hold and write it in receive order; returns
        how many messages were written.

        A message received after this take began waits for the next one (``final``: none
        waits), so a message taken from one topic late in a take cannot precede, in the
        file, one taken from another topic at the next."""
        cutoff = time.time_ns()
        batch = self._held
        lost_now = 0
        for topic, sub in self._recording_subs.items():
            handle, msg_type = sub.handle, sub.msg_type
            last, lost = self._last_seq.get(topic), self._lost.get(topic, 0)
            with handle:
                while (got := handle.take_message(msg_type, True)) is not None:
                    data, info = got
                    batch.append((info.get('received_timestamp') or time.time_ns(),
                                  topic, data))
                    seq = info.get('publication_sequence_number')
                    if seq is None:
                        continue
                    if last is not None and lost is not None:
                        if seq > last + 1 and topic in SPARSE_TOPICS:
                            self._superseded[topic] = \
                                self._superseded.get(topic, 0) + seq - last - 1
                        elif seq > last + 1:
                            lost += seq - last - 1
                            lost_now += seq - last - 1
                        elif seq <= last:
                            lost = None          # another publisher, or a restarted one
                    last = seq
            if last is not None:
                self._last_seq[topic], self._lost[topic] = last, lost
        if lost_now:
            self.get_logger().warning(
                f'{lost_now} message(s) lost before they were taken (so far: '
                + ', '.join(f'{t}: {n}' for t, n in self._lost.items() if n)
                + f'): a publisher dropped them, or a best-effort queue of queue_depth='
                f'{self._queue_depth} overflowed (raise queue_depth or lower take_period_s)',
                throttle_duration_sec=1.0)
        return self._write_batch(batch, None if final else cutoff)

    def superseded(self) -> Dict[str, int]:
        """Values of sparse latched topics the recorder did not take before the next one
        replaced them in the publisher's keep-last-1 history, per topic."""
        return {t: n for t, n in self._superseded.items() if n}

    def lost(self) -> Dict[str, Optional[int]]:
        """Messages lost per recorded topic so far, by the gaps in its publisher's
        sequence numbers between taken messages (None: not judged, numbers went back)."""
        return {t: self._lost.get(t, 0) for t in self._recording_subs}

    def take_held(self) -> int:
        """Write what an earlier take held back (nothing new is taken)."""
        return self._write_batch(self._held, None)

    def _write_batch(self, batch: list, cutoff_ns: Optional[int]) -> int:
        if not batch:
            return 0
        batch.sort(key=_receive_time)
        n = len(batch) if cutoff_ns is None or batch[-1][0] <= cutoff_ns else \
            bisect.bisect_right(batch, cutoff_ns, key=_receive_time)
        write = self._writer.write
        for t_ns, topic, data in batch[:n]:
            write(topic, data, t_ns)
        self._held = batch[n:]
        return n

    # ------------------------------------------------------------------ stopping
    def drain(self, executor, timeout_s: float, quiet_s: float = 0.25,
              give_up: Callable[[], bool] = lambda: False) -> int:
        """Write what is still on its way when a stop is asked for: keep taking messages
        until none has come for ``quiet_s`` (the publishers have stopped and the queues
        are empty), at most ``timeout_s``, or ``give_up()``; returns how many were written.

        The recorder runs behind the loop on purpose (nice 10, deep queues): at a stop the
        subscriptions may still hold thousands of received, acknowledged messages, which
        closing at once would lose."""
        n0 = last = self._writer.message_count
        t0 = t_last = time.monotonic()
        while not give_up() and time.monotonic() - t0 < timeout_s:
            executor.spin_once(timeout_sec=quiet_s / 5)
            self.take()
            n = self._writer.message_count
            if n != last:
                last, t_last = n, time.monotonic()
            elif time.monotonic() - t_last >= quiet_s:
                break
        self.take(final=True)
        return self._writer.message_count - n0

    # ------------------------------------------------------------------ results
    def counts(self) -> Dict[str, int]:
        """Messages written per topic so far."""
        return self._writer.counts()

    def close(self) -> Path:
        """Finish the bag (idempotent); topics never seen but typed get an empty channel."""
        if not self._writer.closed:
            try:
                self.take(final=True)
            except (InvalidHandle, _rclpy.RCLError):   # subscriptions gone: what is held
                self.take_held()
            self._writer.add_metadata(LOST_METADATA, {
                t: 'unknown' if n is None else n for t, n in self.lost().items()})
            for topic, msg_type in self._pending.items():
                if msg_type is not None:
                    self._writer.add_topic(topic, msg_type)
            self._pending = {}
            self._writer.close()
        return self.bag_path

    def destroy_node(self) -> None:
        self.close()
        for sub in self._recording_subs.values():
            sub.destroy()
        self._recording_subs = {}
        super().destroy_node()


def lost_summary(lost: Dict[str, Optional[int]],
                 superseded: Optional[Dict[str, int]] = None) -> str:
    """One line on what :meth:`RecorderNode.lost` (and :meth:`RecorderNode.superseded`)
    found."""
    n = sum(v for v in lost.values() if v)
    unknown = sorted(t for t, v in lost.items() if v is None)
    text = (f'LOST {n} message(s) before they were taken: '
            + ', '.join(f'{t}: {v}' for t, v in sorted(lost.items()) if v)) if n else \
        f'no message lost ({len(lost) - len(unknown)} topic(s) checked by sequence number)'
    if unknown:
        text += f"; not judged (several publishers or a restart): {', '.join(unknown)}"
    if superseded:
        text += ('; superseded before taken (latched keep-last-1, not a loss): '
                 + ', '.join(f'{t}: {n}' for t, n in sorted(superseded.items())))
    return text


def main(args: Optional[List[str]] = None) -> int:
    """Console entry point ``recorder``; returns 0 on a clean stop, 2 on bad parameters."""
    # our own signal handlers: rclpy's would raise KeyboardInterrupt anywhere (inside a
    # write) and shut the context down before the queues are drained
    bad = init_rclpy('recorder', args)      # a malformed parameter file: one line, 2
    if bad is not None:
        return bad
    stops = StopRequests.install()   # the first ends recording, a second the draining
    node = None
    rc = 0
    try:
        node = RecorderNode()
        executor = make_executor()
        executor.add_node(node)
        spin_until(executor, stop=lambda: stops.count > 0)
        if stops.count:
            t0 = time.monotonic()
            n = node.drain(executor, node.drain_timeout_s, give_up=lambda: stops.count > 1)
            print(f'recorder: stop: drained {n} queued message(s) in '
                  f'{time.monotonic() - t0:.2f} s'
                  + (' (cut short by a second signal)' if stops.count > 1 else ''),
                  flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, FileExistsError, FileNotFoundError, ParameterException) as exc:
        print(f'recorder: error: {exc}', file=sys.stderr)
        rc = 2
    finally:
        if node is not None:
            path = node.close()
            counts = node.counts()
            summary = ', '.join(f'{t}: {n}' for t, n in sorted(counts.items())) or 'none'
            print(f'recorder: {sum(counts.values())} messages ({summary})', flush=True)
            print(f'recorder: {lost_summary(node.lost(), node.superseded())}', flush=True)
            print(f'recorder: bag written to {path}', flush=True)
            node.destroy_node()
        rclpy.try_shutdown()
    return rc


if __name__ == '__main__':
    sys.exit(main())
