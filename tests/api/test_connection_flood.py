"""The cap on connections per client address (issue 28, ``api/http/connections.py``): a flood of
idle connections from one address closes its own longest-idle ones, never a stream or a request
on its way, and ``/healthz`` keeps answering 200, to that address too."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import resource
import selectors
import socket
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import cast

import httpx
import pytest
from websockets.sync.client import connect

from hula_service.api.http import connections, deadlines
from tests.support.live_server import LiveServer
from tests.support.loops import LOOPS, Upgrading

Streams = tuple[asyncio.StreamReader, asyncio.StreamWriter]


@pytest.fixture(autouse=True)
def _fresh_book(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    monkeypatch.setattr(deadlines, "_seconds", 0.0)  # no deadline: only the cap closes
    # The watches of connections a test's loop closed with them still open: this test's only.
    monkeypatch.setattr(deadlines, "_open", {})
    connections.reset()
    yield
    connections.reset()
    connections.configure()


def _run(new_loop: Callable[[], asyncio.AbstractEventLoop], main: Callable[[int], object]) -> None:
    async def serving() -> None:
        server = await asyncio.get_running_loop().create_server(Upgrading, "127.0.0.1", 0)
        try:
            await cast(asyncio.Future[None], main(server.sockets[0].getsockname()[1]))
        finally:
            server.close()

    loop = new_loop()
    try:
        loop.run_until_complete(serving())
    finally:
        loop.close()


async def _open(port: int, source: str = "127.0.0.1") -> Streams:
    streams = await asyncio.open_connection("127.0.0.1", port, local_addr=(source, 0))
    await asyncio.sleep(0.02)  # accepted, and watched
    return streams


async def _closed(*conns: Streams) -> list[bool]:
    """Whether the server has closed each of ``conns`` (an end of file within a moment)."""

    async def closed(conn: Streams) -> bool:
        try:
            return await asyncio.wait_for(conn[0].read(1), 0.2) == b""
        except TimeoutError:
            return False
        except ConnectionError:
            return True

    return list(await asyncio.gather(*map(closed, conns)))


def _watch(conn: Streams) -> deadlines._Watch:
    """The server's watch of ``conn``, found as the middleware finds it."""
    mine, theirs = conn[1].get_extra_info("sockname"), conn[1].get_extra_info("peername")
    return deadlines._open[((mine[0], mine[1]), (theirs[0], theirs[1]))]


@pytest.mark.parametrize("new_loop", LOOPS)
@pytest.mark.timeout(60)
def test_an_address_over_its_cap_loses_its_longest_idle_connection_or_is_refused(
    new_loop: Callable[[], asyncio.AbstractEventLoop], caplog: pytest.LogCaptureFixture
) -> None:
    connections.configure(3)

    async def main(port: int) -> None:
        stream = await _open(port)
        stream[1].write(b"UPGRADE\r\n")
        await asyncio.sleep(0.05)
        first, second = await _open(port), await _open(port)
        other = [await _open(port, "127.0.0.2") for _ in range(3)]  # its own cap
        fourth = await _open(port)  # one over: the longest idle goes
        assert await _closed(first, stream, second, fourth, *other) == [True] + [False] * 6
        _watch(second).request_started()  # a request in flight
        fourth[1].write(b"GET / HTTP/1.1\r\n")  # and one on its way in
        await asyncio.sleep(0.05)
        refused = await _open(port)  # none idle: refused at once
        assert await _closed(refused) == [True]
        _watch(second).request_done()  # idle again: the next one takes its place
        fifth = await _open(port)
        assert await _closed(second, fifth) == [True, False]
        stream[1].write(b"ping")  # the stream, never closed for room, echoes
        assert await asyncio.wait_for(stream[0].readexactly(4), 5) == b"ping"
        assert await _closed(*other) == [False] * 3
        for conn in (stream, fourth, fifth, *other):
            conn[1].close()

    with caplog.at_level(logging.WARNING, logger="hula.connections"):
        _run(new_loop, main)
    warned = [r for r in caplog.records if r.name == "hula.connections"]
    assert len(warned) == 1, warned  # once a minute per address at most
    fields = getattr(warned[0], "fields", {})
    assert fields["client"] == "127.0.0.1" and fields["closed"] == 1, fields
    assert fields["per_client"] == 3 and "closed 1 idle" in warned[0].getMessage()


@pytest.mark.parametrize("new_loop", LOOPS)
@pytest.mark.timeout(60)
def test_the_worker_limit_closes_the_longest_idle_connection_of_any_address(
    new_loop: Callable[[], asyncio.AbstractEventLoop],
) -> None:
    # At most 3 held while one is idle: two below the limit, as a connection closed to make
    # room still counts in uvicorn's until its loss is seen.
    connections.configure(0, worker_limit=5)

    async def main(port: int) -> None:
        conns = [await _open(port, f"127.0.0.{n}") for n in (2, 3, 4)]
        _watch(conns[0]).request_started()  # busy: not to be closed
        newest = await _open(port, "127.0.0.5")
        assert await _closed(*conns, newest) == [False, True, False, False]
        _watch(conns[2]).request_started()
        _watch(newest).request_started()
        busy = await _open(port, "127.0.0.6")  # none idle: left to uvicorn's limit
        assert await _closed(conns[0], conns[2], newest, busy) == [False] * 4
        for conn in (conns[0], conns[2], newest, busy):
            conn[1].close()
        await asyncio.sleep(0.05)
        assert connections._held == 0 and not connections._clients  # all forgotten

    _run(new_loop, main)


def test_the_caps_are_whole_numbers_or_zero() -> None:
    with pytest.raises(ValueError, match="0 \\(none\\) or more"):
        connections.configure(-1)
    connections.configure(0)
    assert not connections.active()


# -- a real `hula serve`, flooded ------------------------------------------------------------

FLOOD = 2100
"""Idle connections from 127.0.0.1: over twice uvicorn's default limit_concurrency (1024)."""
PROBES = 40
DEADLINE_S = 3.0
BOUND_S = 10.0


def _raise_open_files(wanted: int) -> int:
    """Raise this process's open-file limit (inherited by the server it starts) towards
    ``wanted``; how many it allows."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft != resource.RLIM_INFINITY and soft < wanted:
        top = wanted if hard == resource.RLIM_INFINITY else min(wanted, hard)
        with contextlib.suppress(ValueError, OSError):
            resource.setrlimit(resource.RLIMIT_NOFILE, (top, hard))
    return resource.getrlimit(resource.RLIMIT_NOFILE)[0]


class _Flood:
    """``count`` idle connections to ``port``, each reopened (a few at a time) once the server
    closes it, on a thread, until :meth:`stop`."""

    def __init__(self, port: int, count: int) -> None:
        self.port, self.count = port, count
        self.opened = self.closed_by_server = 0
        self.selector = selectors.DefaultSelector()
        self.stopping, self.refilling = threading.Event(), threading.Event()
        self.refilling.set()
        self.thread = threading.Thread(target=self._hold, daemon=True)

    def _open(self) -> None:
        s = socket.create_connection(("127.0.0.1", self.port), timeout=5)
        s.setblocking(False)
        self.selector.register(s, selectors.EVENT_READ)
        self.opened += 1

    def start(self) -> None:
        for _ in range(self.count):
            self._open()
        self.thread.start()

    def open_now(self) -> int:
        return len(self.selector.get_map())

    def _hold(self) -> None:
        while not self.stopping.is_set():
            sweep = time.monotonic()
            self._drain()
            if self.refilling.is_set():  # 25 every 0.1 s at most
                for _ in range(min(25, self.count - self.open_now())):
                    with contextlib.suppress(OSError):
                        self._open()
            time.sleep(max(0.0, sweep + 0.1 - time.monotonic()))

    def _drain(self) -> None:
        for key, _ in self.selector.select(timeout=0):  # readable: closed by the server
            self.selector.unregister(key.fileobj)
            cast(socket.socket, key.fileobj).close()
            self.closed_by_server += 1

    def settle(self) -> int:
        """Stop reopening; how many stay open once the server's closes are all seen."""
        self.refilling.clear()
        time.sleep(1.0)
        return self.open_now()

    def stop(self) -> None:
        self.stopping.set()
        self.thread.join(timeout=10)
        for key in list(self.selector.get_map().values()):
            cast(socket.socket, key.fileobj).close()
        self.selector.close()


def _trickle(port: int, out: list[float]) -> None:
    """Headers a byte every 0.2 s (slowloris); put in ``out`` the seconds until cut."""
    head = b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: " + b"a" * 200
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.settimeout(0.2)
        start = time.monotonic()
        for byte in head:
            try:
                s.sendall(bytes([byte]))
                if s.recv(65536) == b"":
                    break
            except TimeoutError:
                continue
            except OSError:
                break
        else:
            return
        out.append(time.monotonic() - start)


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_flood_of_idle_connections_leaves_health_streams_and_deadlines_working(
    tmp_path: Path,
) -> None:
    flood = min(FLOOD, _raise_open_files(FLOOD + 1000) - 500)
    if flood <= 1100:  # not enough to pass uvicorn's limit: nothing would be shown
        pytest.skip(f"the open-file limit allows only {flood + 500} files")
    env = {"HULA_TIMEOUT_REQUEST_S": str(DEADLINE_S)}  # the cap at its default, 256
    with LiveServer(data_dir=tmp_path / "data", env=env) as server:
        http = httpx.Client(base_url=server.url, timeout=10)
        created = http.post("/v1/sessions", json={"policy": "trap", "budget": 1, "threshold": 0})
        assert created.status_code == 201, created.text
        url = server.url.replace("http://", "ws://", 1) + f"/v1/sessions/{created.json()['id']}"
        with connect(url + "/stream", open_timeout=10) as ws:  # opened before the flood
            flooding = _Flood(server.port, flood)
            started = time.monotonic()
            flooding.start()
            opened_s = time.monotonic() - started
            cut: list[float] = []
            slowloris = threading.Thread(target=_trickle, args=(server.port, cut))
            slowloris.start()
            try:
                statuses, slowest, steps = [], 0.0, 0
                for i in range(PROBES):
                    path = "/healthz" if i % 4 else "/readyz"
                    asked = time.monotonic()
                    # odd ones on a fresh connection, which closes one of the flood's for room
                    answer = httpx.get(server.url + path, timeout=10) if i % 2 else http.get(path)
                    slowest = max(slowest, time.monotonic() - asked)
                    statuses.append(answer.status_code)
                    if i % 4 == 0:  # the stream, through the flood
                        ws.send(json.dumps({"index": steps, "observation": [2, 1]}))
                        assert json.loads(ws.recv(timeout=10))["index"] == steps
                        steps += 1
                    time.sleep(0.1)
                held_s = time.monotonic() - started
                open_now = flooding.settle()
                slowloris.join(timeout=30)
            finally:
                flooding.stop()
        http.close()
        time.sleep(0.3)
        log = server.logs()
    report = (
        f"{flood} idle connections opened in {opened_s:.2f} s, {flooding.opened} in all, "
        f"{flooding.closed_by_server} closed by the server, {open_now} open at the end; "
        f"{statuses.count(200)}/{PROBES} probes 200 in {held_s:.1f} s (slowest {slowest:.3f} s); "
        f"{steps} stream steps; slowloris cut after {cut}"
    )
    print(report)
    assert statuses == [200] * PROBES, report
    assert steps == PROBES // 4, report
    assert open_now <= connections.PER_CLIENT, report  # the rest were closed for room
    assert flooding.closed_by_server >= flood - connections.PER_CLIENT, report
    assert cut and cut[0] < BOUND_S, report
    warned = [json.loads(line) for line in log.splitlines() if '"hula.connections"' in line]
    assert len(warned) == 1, warned  # one line a minute for the address
    assert warned[0]["level"] == "warning" and warned[0]["client"] == "127.0.0.1", warned
    assert warned[0]["closed"] >= 1, warned
    assert f"no whole request in {DEADLINE_S:g} s" in log, log[-3000:]
    assert "Traceback" not in log, log[-3000:]


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_idle_connections_of_many_addresses_never_reach_the_worker_limit(tmp_path: Path) -> None:
    # 6 addresses x 300: within the cap each holds 256, 1536 in all, over limit_concurrency
    # (1024): only the worker limit (app_from_env's connections.configure) keeps /healthz up.
    if _raise_open_files(2500) < 2400:
        pytest.skip("the open-file limit is too low for 1800 connections")
    env = {"HULA_TIMEOUT_REQUEST_S": "30"}  # idle the whole test: only the caps close them
    with LiveServer(data_dir=tmp_path / "data", env=env) as server:
        flood = []
        try:
            for n in range(2, 8):
                for _ in range(300):
                    s = socket.socket()
                    flood.append(s)
                    s.bind((f"127.0.0.{n}", 0))
                    s.connect(("127.0.0.1", server.port))
            time.sleep(0.5)
            statuses = [
                httpx.get(server.url + "/healthz", timeout=10).status_code for _ in range(20)
            ]
        finally:
            for s in flood:
                s.close()
    assert statuses == [200] * 20, statuses
