"""Running the tasks: a cache of finished runs in ``DIR/runs/`` and two ways to execute the rest.

- ``local``: a pool of worker processes (``spawn``), or this process when ``jobs`` is 1.
- ``ray``: the same :func:`~hula_service.reproduce.worker.execute` as Ray tasks, on the cluster
  ``ray.init`` finds (or one it starts here); nothing but the return value crosses back.

The driver stores each finished run at once, atomically (a temporary file, then ``os.replace``),
the record last: a run counts as done only when ``record.json`` is there, so a crash or Ctrl-C
loses nothing that had finished and leaves no half-written file. A rerun skips every stored run.
"""

from __future__ import annotations

import importlib
import json
import multiprocessing
import os
import sys
import tempfile
from collections.abc import Callable, Generator, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import closing, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TypeVar

from hula_service.progress import progress_bar
from hula_service.reproduce.plan import RECORD_FORMAT, Backend, Task
from hula_service.reproduce.worker import execute

T = TypeVar("T")
R = TypeVar("R")

RECORD_FILE = "record.json"
TIMING_FILE = "timing.json"
POLICY_DIR = "policy"
RAY_HINT = "install it with: pip install 'hula-service[ray]'"

Outcome = tuple[Task, dict[str, Any] | None, BaseException | None]


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


FILE_MODE = 0o666 & ~_umask()
"""What ``open`` would give a new file (``mkstemp`` makes it private)."""


def atomic_write(target: Path, data: bytes) -> None:
    """Write ``data`` to ``target`` through a temporary file in the same folder."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def dumps(obj: Any) -> bytes:
    return (json.dumps(obj, indent=1, sort_keys=True, allow_nan=False) + "\n").encode()


def clean_json(obj: Any) -> Any:
    """Non-finite floats become ``None`` (JSON has no NaN); tuples become lists."""
    if isinstance(obj, float):
        return obj if obj == obj and abs(obj) != float("inf") else None
    if isinstance(obj, dict):
        return {str(k): clean_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [clean_json(v) for v in obj]
    return obj


def run_dir(out: Path, task: Task) -> Path:
    return out / "runs" / task.key


def read_record(path: Path, key: str, fmt: int, spec: dict[str, Any]) -> dict[str, Any] | None:
    """The record stored at ``path`` if it is that of run ``key`` (its format and spec the
    same), else ``None`` (none there, unreadable, or another's)."""
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("key") != key:
        return None
    if record.get("format") != fmt or record.get("spec") != spec:
        return None
    return record


def load_record(out: Path, task: Task) -> dict[str, Any] | None:
    """The stored record of ``task``, or ``None`` if it has not finished (or is unreadable)."""
    record = read_record(run_dir(out, task) / RECORD_FILE, task.key, RECORD_FORMAT, task.spec())
    if record is None or not (run_dir(out, task) / POLICY_DIR).is_dir():
        return None
    return record


def load_timing(out: Path, task: Task) -> dict[str, Any]:
    try:
        data = json.loads((run_dir(out, task) / TIMING_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def store(out: Path, task: Task, result: dict[str, Any]) -> dict[str, Any]:
    """Write a finished run (policy, timing, then the record) and return the record as stored."""
    folder = run_dir(out, task)
    for name, data in result["files"].items():
        atomic_write(folder / POLICY_DIR / name, data)
    atomic_write(folder / TIMING_FILE, dumps(clean_json(result["timing"])))
    record_bytes = dumps(clean_json(result["record"]))
    atomic_write(folder / RECORD_FILE, record_bytes)
    stored: dict[str, Any] = json.loads(record_bytes)
    return stored


def _by_cost(tasks: list[Task]) -> list[Task]:
    """Longest first, so that a pool ends together: DQN runs, then the tabular ones."""
    return sorted(tasks, key=lambda t: 0 if t.learner == "dqn" else 1)


# --- backends ------------------------------------------------------------------------------


def _serial(tasks: list[Task]) -> Generator[Outcome, None, None]:
    yield from serially(execute, tasks, lambda t: (t.spec(),))


_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextmanager
def worker_pool(workers: int) -> Iterator[ProcessPoolExecutor]:
    """A pool of ``workers`` spawned processes, each with one BLAS thread (the thread
    variables, unless set, while the pool lives: children read them when they start). Left by
    an error (or Ctrl-C), its queued tasks are cancelled and its running workers terminated."""
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    for k in _THREAD_VARS:
        os.environ.setdefault(k, "1")
    others = set(multiprocessing.active_children())  # whatever ran before: not the pool's
    ctx = multiprocessing.get_context("spawn")
    completed = False
    try:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
        try:
            yield pool
            completed = True
        finally:
            pool.shutdown(wait=completed, cancel_futures=not completed)
            if not completed:  # stop what is running (a training's temp folder is dropped)
                left = [p for p in multiprocessing.active_children() if p not in others]
                for proc in left:
                    proc.terminate()
                for proc in left:
                    proc.join(timeout=5)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def pooled(
    fn: Callable[..., R], items: Sequence[T], args: Callable[[T], tuple[Any, ...]], jobs: int
) -> Generator[tuple[T, R | None, BaseException | None], None, None]:
    """``(item, fn(*args(item)), None)``, or ``(item, None, error)``, for each item as it
    finishes in a :func:`worker_pool` of ``jobs`` workers. Closing the generator early (or an
    error in the consumer with :func:`contextlib.closing`) stops the pool's workers."""
    with worker_pool(jobs) as pool:
        futures: dict[Future[R], T] = {pool.submit(fn, *args(item)): item for item in items}
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                exc = fut.exception()
                yield futures[fut], None if exc else fut.result(), exc


def locally(
    fn: Callable[..., R], items: Sequence[T], args: Callable[[T], tuple[Any, ...]], jobs: int
) -> Generator[tuple[T, R | None, BaseException | None], None, None]:
    """The local backend of every plan: :func:`serially` in this process (``jobs`` 1, or one
    item), else :func:`pooled` in a pool of at most ``jobs`` workers (no more than items)."""
    if jobs <= 1 or len(items) <= 1:
        return serially(fn, items, args)
    return pooled(fn, items, args, min(jobs, len(items)))


def import_ray() -> Any:
    try:
        return importlib.import_module("ray")
    except ImportError as exc:
        raise ValueError(f"--backend ray needs Ray, which is not installed ({RAY_HINT})") from exc


def _ray(
    tasks: list[Task], jobs: int | None, address: str | None
) -> Generator[Outcome, None, None]:
    ray = import_ray()
    started = False
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(execute)
        limit = jobs or max(1, int(ray.cluster_resources().get("CPU", 1)))
        queue = list(reversed(tasks))
        running: dict[Any, Task] = {}
        try:
            while queue or running:
                while queue and len(running) < limit:
                    t = queue.pop()
                    running[remote.remote(t.spec())] = t
                ready, _ = ray.wait(list(running), num_returns=1)
                for ref in ready:
                    task = running.pop(ref)
                    try:
                        yield task, ray.get(ref), None
                    except Exception as exc:
                        yield task, None, exc
        except BaseException:
            for ref in running:
                ray.cancel(ref, force=True)
            raise
    finally:
        if started:
            ray.shutdown()


# --- the loop ------------------------------------------------------------------------------


class Keyed(Protocol):
    """A run of a plan: its cache key and its name in messages."""

    @property
    def key(self) -> str: ...

    @property
    def label(self) -> str: ...


K = TypeVar("K", bound=Keyed)


@dataclass
class RunSummary:
    records: dict[str, dict[str, Any]] = field(default_factory=dict)
    computed: list[str] = field(default_factory=list)
    cached: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    timings: dict[str, dict[str, Any]] = field(default_factory=dict)


def serially(
    fn: Callable[..., R], items: Sequence[T], args: Callable[[T], tuple[Any, ...]]
) -> Generator[tuple[T, R | None, BaseException | None], None, None]:
    """:func:`pooled`'s outcomes, computed one after the other in this process."""
    for item in items:
        try:
            yield item, fn(*args(item)), None
        except Exception as exc:
            yield item, None, exc


def cache_or_run(
    runs: Sequence[K],
    load: Callable[[K], dict[str, Any] | None],
    execute_all: Callable[[list[K]], Generator[tuple[K, Any, BaseException | None], None, None]],
    *,
    name: str,
    note: str = "",
    keep: Callable[[K, Any], dict[str, Any]] | None = None,
    progress: bool = True,
    unit: str = "run",
    say: Callable[[str], None],
) -> RunSummary:
    """The one cache-or-run loop: the record ``load`` finds of each run (cached), and the rest
    through ``execute_all`` (:func:`serially`, :func:`pooled`, Ray), each result kept as
    ``keep`` stores it (as it comes, where ``None``); failures are collected, not raised
    (unless ``execute_all`` raises them). ``unit``: what a run is called in messages."""
    summary = RunSummary()
    todo: list[K] = []
    for run in runs:
        record = load(run)
        if record is None:
            todo.append(run)
        else:
            summary.records[run.key] = record
            summary.cached.append(run.key)
    done, left = len(summary.cached), len(todo)
    say(f"{name}: {len(runs)} {unit}s, {done} already done, {left} to run{note}")
    stream = execute_all(todo)
    with (
        closing(stream),
        progress_bar(total=len(runs), desc=f"{unit}s", enabled=progress, unit=unit) as bar,
    ):
        bar.update(len(summary.cached))
        for run, result, exc in stream:
            bar.update(1)
            if exc is not None or result is None:
                summary.failed[run.key] = f"{type(exc).__name__}: {exc}"
                say(f"{name}: run {run.label} failed: {type(exc).__name__}: {exc}")
                continue
            summary.records[run.key] = result if keep is None else keep(run, result)
            summary.computed.append(run.key)
    return summary


def run_tasks(
    tasks: list[Task],
    out: Path,
    *,
    backend: Backend = "local",
    jobs: int | None = None,
    ray_address: str | None = None,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> RunSummary:
    """Execute every task not yet stored in ``out``; failures are collected, not raised."""
    say = log or (lambda msg: print(msg, file=sys.stderr))
    timings: dict[str, dict[str, Any]] = {}

    def execute_all(todo: list[Task]) -> Generator[Outcome, None, None]:
        if backend == "ray":
            if todo:
                import_ray()  # fail before anything starts, with the way to install it
            return _ray(_by_cost(todo), jobs, ray_address) if todo else _serial([])
        if backend == "local":
            n = jobs or 1  # a pool runs the longest first; this process, in the plan's order
            order = todo if n == 1 else _by_cost(todo)
            return locally(execute, order, lambda t: (t.spec(),), n)
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")

    def keep(task: Task, result: dict[str, Any]) -> dict[str, Any]:
        timings[task.key] = {**result["timing"], "cached": False}
        return store(out, task, result)

    summary = cache_or_run(
        tasks,
        lambda task: load_record(out, task),
        execute_all,
        name="reproduce",
        note=f" ({backend} backend)",
        keep=keep,
        progress=progress,
        say=say,
    )
    for key, task in ((t.key, t) for t in tasks if t.key in summary.cached):
        summary.timings[key] = {**load_timing(out, task), "cached": True}
    summary.timings.update(timings)
    return summary
