"""Storage faults under a real ``hula serve``: a full disk, the database deleted, locked by
another process, corrupted.

Each fault answers 503 problems with ``Retry-After`` (never 500) and makes ``/readyz`` 503;
nothing is acknowledged that is not stored (every step answered 200 is there after a restart);
and the service recovers once space is freed or the lock released. The full disk is a small
tmpfs (mounting needs root), else, or as well, an ``LD_PRELOAD`` shim that fails writes with
ENOSPC (built with gcc here).
"""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient

from hula_service.api.app import create_app
from hula_service.api.registry import load_registry
from hula_service.api.settings import Settings
from tests.support.live_server import LiveServer

pytestmark = pytest.mark.timeout(180)
KEY = "faults-test-key-0123456789"
PROBLEM = "application/problem+json"
FAST_CHECKS = {"HULA_API_KEYS": KEY, "HULA_DB_CHECK_EVERY_S": "0.25"}


def wait_for(what: str, predicate: Callable[[], bool], timeout_s: float = 5.0) -> float:
    """Seconds until ``predicate()`` held; fails after ``timeout_s``."""
    start = time.monotonic()
    while time.monotonic() - start < timeout_s:
        if predicate():
            return time.monotonic() - start
        time.sleep(0.05)
    raise AssertionError(f"not within {timeout_s} s: {what}")


def unavailable(r: httpx.Response, *words: str) -> dict[str, Any]:
    assert r.status_code == 503, r.text
    assert r.headers["content-type"].startswith(PROBLEM)
    assert int(r.headers["retry-after"]) >= 1
    body: dict[str, Any] = r.json()
    assert body["code"] == "unavailable" and body["status"] == 503
    for word in words:
        assert word in body["detail"], body
    return body


@dataclass
class Robot:
    """Steps one session, keeping what the service acknowledged (answered 200)."""

    http: httpx.Client
    sid: str = ""
    acked: dict[int, dict[str, Any]] = field(default_factory=dict)
    statuses: list[int] = field(default_factory=list)

    @classmethod
    def start(cls, url: str, budget: int = 5) -> Robot:
        http = httpx.Client(base_url=url, headers={"X-API-Key": KEY}, timeout=30)
        robot = cls(http)
        r = http.post("/v1/sessions", json={"policy": "trap", "budget": budget, "threshold": 0.0})
        assert r.status_code == 201, r.text
        robot.sid = r.json()["id"]
        return robot

    def step(self, index: int) -> httpx.Response:
        r = self.http.post(
            f"/v1/sessions/{self.sid}/steps",
            json={"index": index, "observation": [index % 10, 0]},
        )
        self.statuses.append(r.status_code)
        if r.status_code == 200:
            self.acked[index] = r.json()
        return r

    def check_all_stored(self, url: str, *, unacknowledged: int = 0) -> None:
        """Every acknowledged step is stored: it replays, the same, and spends nothing
        (``unacknowledged``: stored steps whose answer was refused, known to the caller)."""
        with httpx.Client(base_url=url, headers={"X-API-Key": KEY}, timeout=30) as http:
            info = http.get(f"/v1/sessions/{self.sid}").json()
            assert info["steps"] == len(self.acked) + unacknowledged, info
            for index, answer in self.acked.items():
                again = http.post(
                    f"/v1/sessions/{self.sid}/steps",
                    json={"index": index, "observation": [index % 10, 0]},
                ).json()
                assert again["replayed"], again
                assert (again["decision"], again["budget_left"]) == (
                    answer["decision"],
                    answer["budget_left"],
                )
            assert http.get(f"/v1/sessions/{self.sid}").json()["budget_left"] == info["budget_left"]


def ready(url: str) -> httpx.Response:
    return httpx.get(url + "/readyz", timeout=10)


def not_ready_because(url: str, *words: str) -> Callable[[], bool]:
    def check() -> bool:
        r = ready(url)
        if r.status_code != 503:
            return False
        body = r.json()
        assert body["status"] == "not_ready" and body["database"] is False
        return all(w in body["detail"] for w in words)

    return check


def criticals(server: LiveServer) -> list[dict[str, Any]]:
    lines = [json.loads(x) for x in server.logs().splitlines() if x.startswith("{")]
    return [x for x in lines if x["level"] == "critical"]


# --- a full disk ---------------------------------------------------------------------------------


@pytest.fixture
def tmpfs(tmp_path: Path) -> Iterator[Path]:
    """A 4 MiB tmpfs (needs root, or CAP_SYS_ADMIN)."""
    mount = tmp_path / "disk"
    mount.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mount)],
        capture_output=True,
        text=True,
        check=False,
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip() or done.returncode}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False, capture_output=True)


def fill(directory: Path) -> Path:
    """Write a file until the disk is full."""
    filler = directory / "filler"
    with filler.open("wb", buffering=0) as f:
        try:
            while True:
                f.write(b"\0" * 65536)
        except OSError:
            pass
    return filler


@pytest.mark.slow
def test_a_full_tmpfs_answers_503_and_recovers(tmp_path: Path, tmpfs: Path) -> None:
    data = tmpfs / "data"
    env = {**FAST_CHECKS, "HULA_DB_MIN_FREE_BYTES": str(1024 * 1024)}
    server = LiveServer(data_dir=data, env=env, log_path=tmp_path / "server.log").start()
    try:
        robot = Robot.start(server.url)
        for i in range(3):
            assert robot.step(i).status_code == 200
        filler = fill(tmpfs)
        wait_for("readyz says the disk is full", not_ready_because(server.url, "free"))
        for i in range(3, 6):
            unavailable(robot.step(i), "bytes are free")
        unavailable(
            robot.http.post("/v1/sessions", json={"policy": "trap", "budget": 1, "threshold": 0.0})
        )
        assert robot.http.get(f"/v1/sessions/{robot.sid}").status_code == 200  # reads go on
        filler.unlink()
        wait_for("ready once space is freed", lambda: ready(server.url).status_code == 200)
        for i in range(3, 8):
            assert robot.step(i).status_code == 200
        assert 500 not in robot.statuses
        server.kill()  # SIGKILL: what was acknowledged must be on disk
        server = LiveServer(data_dir=data, env=env, log_path=tmp_path / "server.log").start()
        robot.check_all_stored(server.url)
    finally:
        server.kill()


SHIM = r"""
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <limits.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/types.h>
#include <sys/uio.h>
#include <unistd.h>

/* ENOSPC for writes to files under $HULA_TEST_ENOSPC_DIR while $HULA_TEST_ENOSPC_FLAG exists. */
static int full(int fd) {
    const char *flag = getenv("HULA_TEST_ENOSPC_FLAG");
    const char *dir = getenv("HULA_TEST_ENOSPC_DIR");
    if (!flag || !dir || access(flag, F_OK) != 0) return 0;
    char link[64], path[PATH_MAX];
    snprintf(link, sizeof link, "/proc/self/fd/%d", fd);
    ssize_t n = readlink(link, path, sizeof path - 1);
    if (n < 0) return 0;
    path[n] = 0;
    size_t len = strlen(dir);
    return strncmp(path, dir, len) == 0 && (path[len] == '/' || path[len] == 0);
}

#define WRAP(ret, name, params, args)                                   \
    ret name params {                                                  \
        static ret (*real) params;                                     \
        if (!real) real = (ret (*) params) dlsym(RTLD_NEXT, #name);    \
        if (full(fd)) { errno = ENOSPC; return -1; }                   \
        return real args;                                              \
    }

WRAP(ssize_t, write, (int fd, const void *b, size_t n), (fd, b, n))
WRAP(ssize_t, pwrite, (int fd, const void *b, size_t n, off_t o), (fd, b, n, o))
WRAP(ssize_t, pwrite64, (int fd, const void *b, size_t n, off64_t o), (fd, b, n, o))
WRAP(ssize_t, writev, (int fd, const struct iovec *v, int c), (fd, v, c))
"""


@pytest.fixture
def enospc_shim(tmp_path: Path) -> Path:
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is needed to build the ENOSPC shim")
    source = tmp_path / "enospc.c"
    source.write_text(SHIM)
    library = tmp_path / "enospc.so"
    done = subprocess.run(
        [gcc, "-shared", "-fPIC", "-O1", "-o", str(library), str(source), "-ldl"],
        capture_output=True,
        text=True,
        check=False,
    )
    if done.returncode != 0:
        pytest.skip(f"cannot build the ENOSPC shim: {done.stderr.strip()[-500:]}")
    return library


@pytest.mark.slow
def test_enospc_from_every_write_answers_503_and_recovers(
    tmp_path: Path, enospc_shim: Path
) -> None:
    data, flag = tmp_path / "data", tmp_path / "disk-is-full"
    env = {
        **FAST_CHECKS,
        "HULA_DB_MIN_FREE_BYTES": "0",
        "LD_PRELOAD": str(enospc_shim),
        "HULA_TEST_ENOSPC_DIR": str(data),
        "HULA_TEST_ENOSPC_FLAG": str(flag),
    }
    server = LiveServer(data_dir=data, env=env, log_path=tmp_path / "server.log").start()
    try:
        robot = Robot.start(server.url)
        for i in range(3):
            assert robot.step(i).status_code == 200
        flag.touch()
        for i in range(3, 6):
            unavailable(robot.step(i), "full")
        wait_for("readyz says the disk is full", not_ready_because(server.url, "full"))
        flag.unlink()
        wait_for("ready once writes succeed", lambda: ready(server.url).status_code == 200)
        for i in range(3, 8):
            assert robot.step(i).status_code == 200
        assert 500 not in robot.statuses
        server.kill()
        server = LiveServer(data_dir=data, env=env, log_path=tmp_path / "server.log").start()
        robot.check_all_stored(server.url)
    finally:
        server.kill()


# --- the database deleted while the service runs ------------------------------------------------


@pytest.mark.slow
def test_a_deleted_database_acknowledges_nothing_more(tmp_path: Path) -> None:
    data = tmp_path / "data"
    server = LiveServer(data_dir=data, env=FAST_CHECKS).start()
    try:
        robot = Robot.start(server.url)
        stop = threading.Event()

        def step_on() -> None:  # steps all along, before, during and after the deletion
            i = 0
            while not stop.is_set():
                robot.step(i)
                i += 1

        stepping = threading.Thread(target=step_on)
        stepping.start()
        try:
            wait_for("a few steps", lambda: len(robot.acked) >= 10)
            for p in data.glob("sessions.sqlite3*"):
                p.unlink()
            wait_for("readyz 503", not_ready_because(server.url, "deleted"), 30)
            time.sleep(0.5)
        finally:
            stop.set()
            stepping.join(timeout=30)
        after = len(robot.acked)
        unavailable(robot.step(after + 100), "deleted")
        unavailable(robot.http.get(f"/v1/sessions/{robot.sid}"), "deleted")
        assert 500 not in robot.statuses and robot.statuses[-1] == 503
        assert list(robot.acked) == list(range(after)), "no step acknowledged after a refusal"
        logged = criticals(server)
        assert any("was deleted" in x["msg"] for x in logged), logged
        rescued = [x["rescued"] for x in logged if "rescued" in x]
        assert rescued, logged
    finally:
        server.kill()
    # The rescued copy holds every acknowledged step: moved back, the service goes on with it.
    conn = sqlite3.connect(rescued[0])
    stored = {
        i for (i,) in conn.execute("SELECT idx FROM steps WHERE session_id = ?", (robot.sid,))
    }
    conn.close()
    # Every acknowledged step is there. So may be the first refused one: its group committed
    # just before the file went and was refused by the check after the commit (a retry of that
    # index gets the stored decision), but none after it.
    assert stored in (set(robot.acked), set(robot.acked) | {after})
    for suffix in ("", "-wal", "-shm"):  # the new, empty database of no use
        (data / f"sessions.sqlite3{suffix}").unlink(missing_ok=True)
    os.replace(rescued[0], data / "sessions.sqlite3")
    with LiveServer(data_dir=data, env=FAST_CHECKS) as again:
        robot.check_all_stored(again.url, unacknowledged=len(stored - set(robot.acked)))


# --- locked by another process ------------------------------------------------------------------


@pytest.mark.slow
def test_a_lock_held_by_another_process_blocks_no_one_else(tmp_path: Path) -> None:
    data = tmp_path / "data"
    env = {**FAST_CHECKS, "HULA_DB_BUSY_TIMEOUT_MS": "5000"}
    server = LiveServer(data_dir=data, env=env).start()
    try:
        robot = Robot.start(server.url)
        for i in range(3):
            assert robot.step(i).status_code == 200
        blocker = sqlite3.connect(data / "sessions.sqlite3", isolation_level=None)
        blocker.execute("BEGIN IMMEDIATE")  # this test process holds the write lock for 7 s
        held = time.monotonic()
        waited: dict[str, Any] = {}

        def step_3() -> None:
            start = time.monotonic()
            waited["response"] = robot.step(3)
            waited["s"] = time.monotonic() - start

        stepping = threading.Thread(target=step_3)
        stepping.start()
        try:
            time.sleep(0.3)
            health = 0  # answers to /healthz while that step still waits for the lock
            while stepping.is_alive() and health < 5:
                assert httpx.get(server.url + "/healthz", timeout=10).status_code == 200
                health += stepping.is_alive()
                time.sleep(0.2)
            assert health >= 1, "no /healthz answer while the step waited"
            wait_for("readyz 503", not_ready_because(server.url, "locked"), 3.0)
            stepping.join(timeout=30)
        finally:
            time.sleep(max(0.0, 7.0 - (time.monotonic() - held)))
            blocker.execute("ROLLBACK")
            blocker.close()
        unavailable(waited["response"], "locked")
        assert waited["response"].headers["retry-after"] == "1"
        assert 4.0 < waited["s"] < 15.0, waited  # the busy timeout, not forever
        wait_for("ready once the lock is released", lambda: ready(server.url).status_code == 200)
        for i in range(3, 6):
            assert robot.step(i).status_code == 200
        assert 500 not in robot.statuses
        server.kill()
        server = LiveServer(data_dir=data, env=env).start()
        robot.check_all_stored(server.url)
    finally:
        server.kill()


def test_healthz_answers_while_a_step_waits_for_the_lock_in_process(tmp_path: Path) -> None:
    """The same through FastAPI's TestClient (no server process): quick enough for every run.

    Told by the order of events, not by the clock: the lock is held until ``/healthz`` has
    answered while the step, handed to the writer thread, still waits for it."""
    app = create_app(
        # a busy timeout far beyond the test: the step waits until the lock is released
        Settings(data_dir=tmp_path / "data", db_busy_timeout_ms=120_000, db_check_every_s=0.25),
        registry=load_registry(),
    )
    with TestClient(app) as client:
        sid = client.post("/v1/sessions", json={"policy": "trap", "budget": 1, "threshold": 0.0})
        service = app.state.service
        blocker = sqlite3.connect(service.store.path, isolation_level=None, check_same_thread=False)
        blocker.execute("BEGIN IMMEDIATE")  # another writer holds the lock until released below
        answer: dict[str, Any] = {}
        answered = threading.Event()

        def step() -> None:
            answer["r"] = client.post(
                f"/v1/sessions/{sid.json()['id']}/steps", json={"index": 0, "observation": [0, 0]}
            )
            answered.set()

        stepping = threading.Thread(target=step)
        stepping.start()
        try:
            # the event loop could not commit it at once: the writer thread waits for the lock
            wait_for(
                "the step waits for the lock", lambda: service.storage.writer.handed_off >= 1, 30
            )
            for _ in range(3):
                assert client.get("/healthz").status_code == 200
                assert not answered.is_set(), answer  # answered while the step still waits
        finally:
            blocker.execute("ROLLBACK")
            stepping.join(timeout=60)
            blocker.close()
        assert answer["r"].status_code == 200 and answer["r"].json()["decision"] == "ask"
        # /readyz while locked (the probe waits over a second): the live-server test above.
        wait_for("ready again", lambda: client.get("/readyz").status_code == 200, 30)


# --- corrupted ----------------------------------------------------------------------------------


@pytest.mark.slow
def test_a_corrupted_database_is_noticed(tmp_path: Path) -> None:
    data = tmp_path / "data"
    env = {**FAST_CHECKS, "HULA_DB_INTEGRITY_CHECK_S": "1"}
    server = LiveServer(data_dir=data, env=env).start()
    try:
        robot = Robot.start(server.url)
        for i in range(30):
            assert robot.step(i).status_code == 200
        time.sleep(1.0)  # checkpointed into the file
        path = data / "sessions.sqlite3"
        size = path.stat().st_size
        with path.open("r+b") as f:  # every page but the first: garbage, in place
            f.seek(1024)
            f.write(b"\xa5" * (size - 1024))
        # Noticed without any request: by the write probe or the integrity check.
        wait_for("readyz 503", not_ready_because(server.url, "corrupt"), 5.0)
        unavailable(robot.step(30), "corrupt")
        unavailable(robot.http.get(f"/v1/sessions/{robot.sid}"), "corrupt")
        unavailable(
            robot.http.post("/v1/sessions", json={"policy": "trap", "budget": 1, "threshold": 0.0})
        )
        assert 500 not in robot.statuses and 30 not in robot.acked
        assert any(x.get("storage") == "corrupt" for x in criticals(server))
    finally:
        server.kill()
    # Nothing is served from it after a restart either: refused at start, with the reason.
    with pytest.raises(RuntimeError, match=r"malformed|not a database"):
        LiveServer(data_dir=data, env=env, start_timeout_s=60).start()
