"""The session database from the event loop: group commits, a writer thread, reader threads.

SQLite calls can wait: for another process's write lock (up to the busy timeout), for a slow
or failing disk. On the event loop such a wait froze the whole worker, ``/healthz`` included.
But a second thread that writes costs every request too: each time the event loop lets go of
the GIL (a socket send, a log line), the writer thread takes it, and on a busy core the loop
then waits to be scheduled again (profiled: 0.3 ms a log line, a third of a step). So:

- :class:`Writer`: the steps that arrive during a turn of the event loop (and the next) are
  committed together in one transaction at the end of the next turn (group commit; each
  write in a savepoint of its own, so that a refused step does not undo the others), on the
  event loop itself, when
  the store can do so without waiting (:meth:`Store.try_group`: SQLite's
  write lock free at once, on a connection whose busy timeout is 0). Where it cannot
  (the lock is held by another worker process or by the background check; PostgreSQL, whose
  every statement is a network round trip), the group goes to this worker's writer thread,
  which waits for the lock as before. Either way each request is answered only once its
  transaction has committed.
- :class:`Storage`: the handlers' face of the store: ``await storage.write(op)`` for a change,
  ``await storage.read(fn)`` for a read (run by a small pool of reader threads), and
  :meth:`Storage.config`, which answers from the cache without a thread hop.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, TypeVar

from hula_service.api.errors import Unavailable
from hula_service.api.store.connections import Outcome, WriteOp
from hula_service.api.store.rows import SessionConfig
from hula_service.api.store.sessions import Store

T = TypeVar("T")
MAX_GROUP = 256
"""Most writes committed in one transaction."""
READERS = 2
"""Reader threads (each with its own connection)."""


@dataclass
class _Job:
    op: WriteOp[Any]
    loop: asyncio.AbstractEventLoop
    future: asyncio.Future[Any]


def _settle(future: asyncio.Future[Any], outcome: Outcome[Any]) -> None:
    if future.done():  # the request was cancelled (the client went away)
        return
    if outcome.error is not None:
        future.set_exception(outcome.error)
    else:
        future.set_result(outcome.value)


class Writer:
    """This worker's one writing thread; started on the first write, stopped by :meth:`close`."""

    def __init__(self, store: Store, *, max_group: int = MAX_GROUP) -> None:
        self.store = store
        self.max_group = max_group
        self._jobs: deque[_Job] = deque()
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self._closing = False
        self._turn: dict[asyncio.AbstractEventLoop, list[_Job]] = {}
        """Writes arrived during the current turn of each event loop, committed at its end."""
        self.groups = 0
        """Transactions committed (or tried): fewer than the writes under load."""
        self.handed_off = 0
        """Groups the event loop could not commit at once and gave to the writer thread."""

    def start(self, *, reopen: bool = False) -> None:
        """Start the thread (``reopen``: also after :meth:`close`, as an app's next lifespan)."""
        with self._cond:
            if reopen and self._closing:
                if self._thread is not None and self._thread.is_alive():
                    return  # still finishing the last close
                self._closing, self._thread = False, None
            if self._thread is None and not self._closing:
                self._thread = threading.Thread(
                    target=self._run, name="hula-db-writer", daemon=True
                )
                self._thread.start()

    async def run(self, op: WriteOp[T]) -> T:
        """Commit ``op`` (with whatever else is waiting) and give its result or raise its error."""
        loop = asyncio.get_running_loop()
        future: asyncio.Future[T] = loop.create_future()
        if self._closing:
            raise Unavailable("the service is shutting down; try again", retry_after_s=1)
        turn = self._turn.setdefault(loop, [])
        turn.append(_Job(op, loop, future))
        if len(turn) == 1:  # the first write of this turn: commit them all once it ends
            loop.call_soon(self._next_turn, loop)
        return await future

    def _next_turn(self, loop: asyncio.AbstractEventLoop) -> None:
        # One turn more: the sockets polled at its start add the steps that arrived meanwhile.
        # Under load that makes a commit serve several (16 streams: 4300 steps/s against 3700
        # committing after the first turn); idle, a turn costs microseconds.
        loop.call_soon(self._commit_turn, loop)

    def _commit_turn(self, loop: asyncio.AbstractEventLoop) -> None:
        jobs = self._turn.pop(loop, [])
        for start in range(0, len(jobs), self.max_group):
            group = jobs[start : start + self.max_group]
            try:
                outcomes = self.store.try_group([job.op for job in group])
            except BaseException as exc:  # a bug in the store: answer 500
                outcomes = [Outcome(error=exc) for _ in group]
            if outcomes is None:  # it would have to wait: the thread waits instead
                self.handed_off += 1
                self._hand_off(group)
                continue
            self.groups += 1
            for job, outcome in zip(group, outcomes, strict=True):
                _settle(job.future, outcome)

    def _hand_off(self, jobs: list[_Job]) -> None:
        with self._cond:
            if self._closing:
                error = Unavailable("the service is shutting down; try again", retry_after_s=1)
                for job in jobs:
                    _settle(job.future, Outcome(error=error))
                return
            self._jobs.extend(jobs)
            self._cond.notify()
            started = self._thread is not None
        if not started:
            self.start()

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._jobs and not self._closing:
                    self._cond.wait()
                if not self._jobs:
                    return  # closing, and everything is answered
                count = min(len(self._jobs), self.max_group)
                jobs = [self._jobs.popleft() for _ in range(count)]
            try:
                outcomes = self.store.run_group([job.op for job in jobs])
            except BaseException as exc:  # a bug in the store: answer 500, keep the thread
                outcomes = [Outcome(error=exc) for _ in jobs]
            self.groups += 1
            for job, outcome in zip(jobs, outcomes, strict=True):
                with contextlib.suppress(RuntimeError):  # that event loop is closed
                    job.loop.call_soon_threadsafe(_settle, job.future, outcome)

    def close(self, timeout_s: float = 10.0) -> None:
        """Refuse new writes, commit those waiting, and stop the thread."""
        waiting = [job for jobs in self._turn.values() for job in jobs]
        self._turn.clear()
        if waiting:  # a turn that has not ended yet: the thread commits it before it stops
            self._hand_off(waiting)
        with self._cond:
            self._closing = True
            self._cond.notify_all()
            thread = self._thread
        if thread is not None:
            thread.join(timeout=timeout_s)


class Storage:
    """How the handlers use the session store without blocking the event loop."""

    def __init__(self, store: Store, *, readers: int = READERS) -> None:
        self.store = store
        self.writer = Writer(store)
        self._reader_count = readers
        self._readers = self._new_readers()
        self._readers_open = True

    def _new_readers(self) -> ThreadPoolExecutor:
        return ThreadPoolExecutor(max_workers=self._reader_count, thread_name_prefix="hula-db-read")

    async def write(self, op: WriteOp[T]) -> T:
        return await self.writer.run(op)

    async def read(self, fn: Callable[[], T]) -> T:
        """Run ``fn`` (e.g. ``functools.partial(store.get_session, ...)``) on a reader thread."""
        return await asyncio.get_running_loop().run_in_executor(self._readers, fn)

    async def config(self, session_id: str) -> SessionConfig:
        cached = self.store.cached_config(session_id)
        if cached is not None:
            return cached
        return await self.read(lambda: self.store.session_config(session_id))

    def start(self) -> None:
        """Start the writer (again, after a :meth:`close`: an app can have several lifespans)."""
        self.writer.start(reopen=True)
        if not self._readers_open:
            self._readers, self._readers_open = self._new_readers(), True

    def close(self) -> None:
        self.writer.close()
        self._readers_open = False
        self._readers.shutdown(wait=True)
