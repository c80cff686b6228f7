"""Run independent calls in series or on a Dask cluster, with a progress display.

A sweep is a list of :class:`Call` (a module-level function, its arguments, a label).
:class:`Executor` runs them:

- serially in this process (no ``workers``, no ``scheduler``): the calls in order, as a
  plain loop; dask is not imported;
- on a local cluster of ``workers`` processes (one thread each), started and stopped with
  the executor;
- on an existing cluster (``scheduler='tcp://host:port'``, started with ``dask scheduler``
  and ``dask worker`` on machines with the project installed).

The results come back in the order of the calls, whatever the order they finish in, so a
table is the same as the serial one.  A call that raises fails the sweep with its own
exception (the first one, others cancelled).  A worker lost mid-call is the scheduler's to
handle: it runs the call again on another worker (up to dask's
``distributed.scheduler.allowed-failures`` times); a call that still has no result (lost
too often, or no worker left for :data:`NO_WORKER_TIMEOUT_S`) fails the sweep with
:class:`SweepError` naming every missing call, never a result list with a hole.

:class:`Progress` shows the count and an estimate of the time left on stderr: a tqdm bar
on a terminal, one plain line per finished call otherwise, nothing when quiet.
"""
from __future__ import annotations

import logging
import os
import sys
import time
import uuid
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

__all__ = ['Call', 'Executor', 'Progress', 'SweepError', 'NO_WORKER_TIMEOUT_S']

#: How long a sweep on an existing cluster waits with no worker connected before it fails.
NO_WORKER_TIMEOUT_S = 120.0
#: Interval at which a running sweep looks at its calls and the cluster (s).
_POLL_S = 0.5
#: The dask setting of the environment a nanny gives the worker processes it starts.
_SPAWN_ENV = 'distributed.nanny.pre-spawn-environ'


class SweepError(RuntimeError):
    """Calls of a sweep that have no result (their workers were lost); ``missing`` holds
    their labels."""

    def __init__(self, message: str, missing: Sequence[str]):
        super().__init__(message)
        self.missing = list(missing)


@dataclass(frozen=True)
class Call:
    """``fn(*args, **kwargs)``; ``fn`` is a module-level function (a worker imports it)."""
    fn: Callable
    args: tuple = ()
    kwargs: dict = field(default_factory=dict)
    label: str = ''


def _run_call(call: Call):
    return call.fn(*call.args, **call.kwargs)


def _run_parts(fn: Callable, args: list, kwargs: dict):
    """A call as a worker gets it: ``args`` with the scattered ones resolved by dask."""
    return fn(*args, **kwargs)


#: argument types sent with each call (small): anything else shared by calls is sent once
_INLINE = (bool, int, float, str, bytes, type(None))


def _scatter_shared(client, calls: list[Call]) -> dict:
    """``{id(arg): future}`` for the positional arguments that several calls share (one
    controller over all the runs of a sweep), each sent to the cluster once instead of
    with every call: a 314-state schedule pickles to ~10 MB."""
    seen: dict[int, Any] = {}
    count: dict[int, int] = {}
    for c in calls:
        for a in c.args:
            if not isinstance(a, _INLINE):
                seen[id(a)] = a
                count[id(a)] = count.get(id(a), 0) + 1
    # on every worker: a worker lost mid-sweep does not take the only copy with it
    return {k: client.scatter(seen[k], hash=False, broadcast=True)
            for k, n in count.items() if n > 1}


def _is_terminal(stream) -> bool:
    """A terminal with a size (a pseudo-terminal of size 0 x 0, as ``script`` makes,
    cannot show a bar: tqdm draws nothing there)."""
    try:
        return stream.isatty() and os.get_terminal_size(stream.fileno()).columns > 0
    except (OSError, ValueError, AttributeError):
        return False


class Progress:
    """Count and time left of ``total`` items on stderr.

    ``mode``: ``'bar'`` (tqdm), ``'lines'`` (a line per item: ``[desc] k/n label (ETA)``),
    ``None`` (quiet); :meth:`auto` picks the bar on a terminal and lines otherwise.
    """

    def __init__(self, total: int, desc: str, mode: str | None = 'lines', stream=None):
        self.total, self.desc, self.mode = int(total), desc, mode
        self.stream = stream or sys.stderr
        self.done = 0
        self.t0 = time.monotonic()
        self._bar = None
        if mode == 'bar':
            from tqdm import tqdm
            self._bar = tqdm(total=self.total, desc=desc, file=self.stream, unit='run',
                             dynamic_ncols=True, leave=True)

    @classmethod
    def auto(cls, total: int, desc: str, quiet: bool = False) -> 'Progress':
        if quiet:
            return cls(total, desc, None)
        return cls(total, desc, 'bar' if _is_terminal(sys.stderr) else 'lines')

    def set_total(self, total: int) -> None:
        self.total = int(total)
        if self._bar is not None:
            self._bar.total = self.total
            self._bar.refresh()

    def note(self, text: str) -> None:
        """A line of text that is not an item (e.g. a new best point)."""
        if self.mode == 'bar':
            self._bar.write(f'[{self.desc}] {text}', file=self.stream)
        elif self.mode == 'lines':
            print(f'[{self.desc}] {text}', file=self.stream, flush=True)

    def advance(self, label: str = '', n: int = 1, postfix: str | None = None) -> None:
        self.done += n
        if self.mode == 'bar':
            if postfix is not None:
                self._bar.set_postfix_str(postfix, refresh=False)
            self._bar.update(n)
        elif self.mode == 'lines':
            elapsed = time.monotonic() - self.t0
            left = self.total - self.done
            eta = f', ETA {elapsed / self.done * left:.0f} s' if left > 0 else ''
            extra = f'; {postfix}' if postfix else ''
            print(f'[{self.desc}] {self.done}/{self.total} {label} done '
                  f'({elapsed:.1f} s{eta}){extra}', file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class Executor:
    """Where the calls of a sweep run (see the module docstring); a context manager.

    Parameters
    ----------
    workers : int, optional
        Start a local cluster of this many worker processes (one thread each).
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:port``).
    """

    def __init__(self, workers: int | None = None, scheduler: str | None = None):
        if workers is not None and scheduler is not None:
            raise ValueError('give workers or scheduler, not both')
        if workers is not None and int(workers) < 1:
            raise ValueError(f'workers must be >= 1, got {workers}')
        self.workers, self.scheduler = workers, scheduler
        self.client = None
        self._cluster = None

    @property
    def parallel(self) -> bool:
        return self.workers is not None or self.scheduler is not None

    def __enter__(self) -> 'Executor':
        if self.parallel:
            self._start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _start(self) -> None:
        import dask.config
        from distributed import Client, LocalCluster
        if self.scheduler is not None:
            try:
                self.client = Client(self.scheduler, timeout='30s')
            except (OSError, TimeoutError, ValueError) as exc:
                raise SweepError(f'cannot reach the Dask scheduler {self.scheduler} '
                                 f'({type(exc).__name__}: {exc})', []) from None
            return
        # dask's nannies start workers with MALLOC_TRIM_THRESHOLD_=65536, which switches
        # off glibc's adaptive mmap threshold: every large array of a run is then mapped
        # and unmapped afresh, and a run in a worker takes much more CPU time than the
        # same run in this process.
        # None unsets it (dask's documented way); the worker's malloc is then the default.
        # The scheduler's HTTP server (no dashboard) binds 127.0.0.1:8787, or another free
        # port when that one is taken, with a warning that is not the user's business.
        # The cluster's own logs are silenced below CRITICAL: what goes wrong in a sweep
        # reaches the user from here (a call's exception, or a SweepError naming the calls
        # a lost worker left without a result), and at close a worker whose heartbeat meets
        # the closing scheduler can log an ERROR with a traceback after a sweep that
        # succeeded (more often on a loaded host; retiring the workers first does not
        # prevent it).
        with dask.config.set({f'{_SPAWN_ENV}.MALLOC_TRIM_THRESHOLD_': None}), \
                warnings.catch_warnings():
            warnings.filterwarnings('ignore', message=r'Port \d+ is already in use')
            self._cluster = LocalCluster(n_workers=int(self.workers), threads_per_worker=1,
                                         processes=True, host='127.0.0.1',
                                         dashboard_address=None,
                                         silence_logs=logging.CRITICAL)
        self.client = Client(self._cluster)

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def map(self, calls: Sequence[Call], progress: Progress | None = None,
            on_result: Callable[[int, Any], None] | None = None) -> list:
        """The results of ``calls`` in their order; ``progress`` advances and
        ``on_result(index, result)`` is called as each finishes."""
        calls = list(calls)
        if not self.parallel:
            out = []
            for i, c in enumerate(calls):
                out.append(_run_call(c))
                if on_result:
                    on_result(i, out[-1])
                if progress:
                    progress.advance(c.label)
            return out
        if self.client is None:
            self._start()
        return _dask_map(self.client, calls, progress, on_result,
                         watch_workers=self._cluster is None)


def _dask_map(client, calls: list[Call], progress, on_result, watch_workers: bool) -> list:
    """Submit ``calls`` and gather them in order (see :meth:`Executor.map`)."""
    from distributed import KilledWorker, wait
    from distributed.client import FutureCancelledError

    tag = uuid.uuid4().hex[:8]
    shared = _scatter_shared(client, calls)
    futures = [client.submit(_run_parts, c.fn, [shared.get(id(a), a) for a in c.args],
                             c.kwargs, key=f'rail-{tag}-{i}', pure=False)
               for i, c in enumerate(calls)]
    index = {f.key: i for i, f in enumerate(futures)}
    results: dict[int, Any] = {}
    lost: list[int] = []
    pending = set(futures)
    idle_since = None
    try:
        while pending:
            try:
                done, pending = wait(pending, timeout=_POLL_S, return_when='FIRST_COMPLETED')
            except TimeoutError:
                done = set()
            for f in sorted(done, key=lambda f: index[f.key]):
                i = index[f.key]
                if f.status == 'finished':
                    results[i] = f.result()
                    if on_result:
                        on_result(i, results[i])
                    if progress:
                        progress.advance(calls[i].label)
                    continue
                try:
                    exc = f.exception()
                except FutureCancelledError:
                    exc = KilledWorker(f.key, None)
                if isinstance(exc, KilledWorker):
                    lost.append(i)
                else:
                    raise exc
            if watch_workers and pending:
                if client.scheduler_info().get('workers'):
                    idle_since = None
                elif idle_since is None:
                    idle_since = time.monotonic()
                elif time.monotonic() - idle_since > NO_WORKER_TIMEOUT_S:
                    lost += [index[f.key] for f in pending]
                    pending = set()
    finally:
        unfinished = [f for f in futures if index[f.key] not in results]
        if unfinished:
            client.cancel(unfinished)
    if lost:
        names = [calls[i].label or f'call {i}' for i in sorted(lost)]
        raise SweepError(f'{len(names)} of {len(calls)} runs have no result (their workers '
                         f'were lost): {"; ".join(names)}', names)
    return [results[i] for i in range(len(calls))]
