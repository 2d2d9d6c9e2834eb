"""The session database off the event loop: one writer thread per worker, and reader threads.

SQLite calls can wait: for another process's write lock (up to the busy timeout), for a slow
or failing disk. On the event loop such a wait froze the whole worker, ``/healthz`` included.
Here the handlers await the store instead:

- :class:`Writer`: one thread owns this worker's write connection. It takes every write
  waiting at that moment and commits them in one transaction (group commit; each write in a
  savepoint of its own, so that a refused step does not undo the others), then answers each
  request, through ``loop.call_soon_threadsafe``, only once that transaction has committed:
  durability is as before, and under load one commit serves many steps.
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

from hula_service.api.db import Outcome, SessionConfig, SessionStore, WriteOp
from hula_service.api.errors import Unavailable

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

    def __init__(self, store: SessionStore, *, max_group: int = MAX_GROUP) -> None:
        self.store = store
        self.max_group = max_group
        self._jobs: deque[_Job] = deque()
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self._closing = False
        self.groups = 0
        """Transactions committed (or tried): fewer than the writes under load."""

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
        with self._cond:
            if self._closing:
                raise Unavailable("the service is shutting down; try again", retry_after_s=1)
            self._jobs.append(_Job(op, loop, future))
            self._cond.notify()
            started = self._thread is not None
        if not started:
            self.start()
        return await future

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
        with self._cond:
            self._closing = True
            self._cond.notify_all()
            thread = self._thread
        if thread is not None:
            thread.join(timeout=timeout_s)


class Storage:
    """How the handlers use the session store without blocking the event loop."""

    def __init__(self, store: SessionStore, *, readers: int = READERS) -> None:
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
