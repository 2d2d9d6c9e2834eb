"""The request deadline (``HULA_TIMEOUT_REQUEST_S``, ``api/http/deadlines.py``): a connection
that does not deliver its request in time is cut, while a WebSocket stream, a long poll and
server-sent events live past it."""

from __future__ import annotations

import asyncio
import json
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path

import httpx
import pytest
from websockets.sync.client import connect

from hula_service.api.http import deadlines
from tests.support.live_server import LiveServer
from tests.support.loops import LOOPS, Upgrading

DEADLINE_S = 1.0
STREAM_S = 4 * DEADLINE_S + 0.5
"""How long the stream is kept open: several times the deadline."""
BOUND_S = 6.0
"""A generous bound on how long a late request's connection stays open (the deadline is 1 s)."""


@pytest.mark.slow
@pytest.mark.parametrize("new_loop", LOOPS)
@pytest.mark.timeout(60)
def test_the_loop_cuts_late_connections_but_not_upgraded_ones(
    new_loop: Callable[[], asyncio.AbstractEventLoop], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(deadlines, "_seconds", 0.2)

    async def main() -> None:
        server = await asyncio.get_running_loop().create_server(Upgrading, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        try:
            silent_r, _silent_w = await asyncio.open_connection("127.0.0.1", port)
            slow_r, slow_w = await asyncio.open_connection("127.0.0.1", port)
            up_r, up_w = await asyncio.open_connection("127.0.0.1", port)
            up_w.write(b"UPGRADE\r\n")
            assert await asyncio.wait_for(silent_r.read(), BOUND_S) == b""  # closed
            start = time.monotonic()
            while time.monotonic() - start < BOUND_S:  # a byte at a time: closed all the same
                slow_w.write(b"a")
                try:
                    if await asyncio.wait_for(slow_r.read(1), 0.05) == b"":
                        break
                except TimeoutError:
                    continue
            else:
                raise AssertionError("a trickling connection was left open")
            await asyncio.sleep(1.0)  # five times the deadline
            up_w.write(b"ping")
            assert await asyncio.wait_for(up_r.readexactly(4), BOUND_S) == b"ping"
            assert not deadlines._open  # nothing left behind
            for writer in (_silent_w, slow_w, up_w):
                writer.close()
        finally:
            server.close()
            await server.wait_closed()

    loop = new_loop()
    try:
        loop.run_until_complete(main())
    finally:
        loop.close()


def _trickle(port: int, head: bytes, out: list[float]) -> None:
    """Send ``head`` a byte every 0.2 s; put in ``out`` the seconds until the server closed."""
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
                break  # reset by the server: closed
        else:
            return  # sent it all, still open: out stays empty
        out.append(time.monotonic() - start)


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_streams_long_polls_and_events_outlive_the_deadline_slowloris_does_not(
    tmp_path: Path,
) -> None:
    env = {"HULA_TIMEOUT_REQUEST_S": str(DEADLINE_S)}
    with LiveServer(data_dir=tmp_path / "data", env=env) as server:
        http = httpx.Client(base_url=server.url, timeout=10)
        created = http.post("/v1/sessions", json={"policy": "trap", "budget": 1, "threshold": 0})
        assert created.status_code == 201, created.text
        sid = created.json()["id"]

        # headers a byte at a time (slowloris), while the stream below runs in the same worker
        cut: list[float] = []
        head = b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: " + b"a" * 200
        slowloris = threading.Thread(target=_trickle, args=(server.port, head, cut))
        slowloris.start()

        # a robot at 10 Hz, for several times the deadline, every step answered
        url = server.url.replace("http://", "ws://", 1) + f"/v1/sessions/{sid}/stream"
        steps = int(STREAM_S * 10)
        with connect(url, open_timeout=10) as ws:
            start = time.monotonic()
            for i in range(steps):
                ws.send(json.dumps({"index": i, "observation": [2, 1]}))
                answer = json.loads(ws.recv(timeout=10))
                assert answer["index"] == i, answer
                time.sleep(max(0.0, start + (i + 1) / 10 - time.monotonic()))
            held = time.monotonic() - start
        assert held >= STREAM_S - 0.1  # open the whole time, not reconnected
        slowloris.join(timeout=30)
        assert cut and cut[0] < BOUND_S, cut

        # a long poll, held past the deadline, answers
        start = time.monotonic()
        polled = http.get("/v1/help-requests", params={"wait": 2.5})
        assert polled.status_code == 200 and polled.json() == {"requests": []}
        assert time.monotonic() - start > DEADLINE_S

        # server-sent events, idle past the deadline, still deliver
        with http.stream("GET", "/v1/help-requests/events") as events:
            assert events.status_code == 200
            time.sleep(2 * DEADLINE_S)
            asked = http.post(
                "/v1/sessions",
                json={"policy": "trap", "budget": 1, "threshold": 0, "expert": "service"},
            ).json()["id"]
            step = http.post(
                f"/v1/sessions/{asked}/steps", json={"index": 0, "observation": [2, 1]}
            )
            assert step.json()["decision"] == "ask", step.text
            lines = events.iter_lines()
            assert any(line == "event: request" for line in lines)
        http.close()
        time.sleep(0.2)
        log = server.logs()
    assert f"no whole request in {DEADLINE_S:g} s" in log, log[-3000:]
    assert "Traceback" not in log, log[-3000:]


HANDSHAKE = (
    b"GET /v1/sessions/%s/stream HTTP/1.1\r\nHost: %s\r\nUpgrade: websocket\r\n"
    b"Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
    b"Sec-WebSocket-Version: 13\r\n\r\n"
)


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_foreign_host_is_denied_the_stream(tmp_path: Path) -> None:
    # Without keys, the loopback-host check guards the stream's handshake as it does HTTP.
    with LiveServer(data_dir=tmp_path / "data") as server:
        sid = b"e" * 32
        for host, status, code in (
            (b"evil.example", b"400", b'"code":"invalid_host"'),
            (b"127.0.0.1", b"404", b'"code":"unknown_session"'),  # past it: the stream's own
        ):
            with socket.create_connection(("127.0.0.1", server.port), timeout=10) as s:
                s.sendall(HANDSHAKE % (sid, host))
                answer = b""
                while code not in answer and (chunk := s.recv(65536)):
                    answer += chunk
            assert answer.split(b" ", 2)[1] == status, answer
            assert b"application/problem+json" in answer and code in answer, answer
        time.sleep(0.2)
        log = server.logs()
    assert "host refused" in log, log[-3000:]
    assert "Traceback" not in log, log[-3000:]
