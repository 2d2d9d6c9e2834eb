"""``session.stream()`` against a real ``hula serve``: both shells, errors, and a server killed
mid-stream (every decision the client got is stored, none twice)."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from websockets.sync.client import connect

from hula_client import AsyncHulaClient, Conflict, HulaClient, Retry, Unauthorized
from hula_client.client import Session
from tests.support.live_server import LiveServer

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]
KEY = "stream-test-key"


@pytest.fixture
def server(tmp_path: Path) -> Iterator[LiveServer]:
    with LiveServer(data_dir=tmp_path / "data", env={"HULA_API_KEYS": KEY}) as s:
        yield s


def test_both_shells_stream_a_session(server: LiveServer) -> None:
    with HulaClient(base_url=server.url, api_key=KEY) as client:
        session = client.create_session("trap", budget=2, threshold=0.0)
        with session.stream() as stream:
            results = [stream.step([2, 1]) for _ in range(20)]
        assert [r.index for r in results] == list(range(20))
        assert [r.ask for r in results[:3]] == [True, True, False]
        assert session.next_index == 20 and session.budget_left == 0
        assert session.refresh().steps == 20

    async def run() -> list[int]:
        async with AsyncHulaClient(base_url=server.url, api_key=KEY) as client:
            session = await client.create_session("trap", budget=1, threshold=0.0)
            async with session.stream() as stream:
                return [(await stream.step([2, 1])).index for _ in range(10)]

    assert asyncio.run(run()) == list(range(10))


def test_the_server_declines_per_message_deflate(server: LiveServer) -> None:
    # Steps are a few hundred bytes: zlib on each cost the streams a fifth of their steps/s.
    with HulaClient(base_url=server.url, api_key=KEY) as client:
        sid = client.create_session("trap", budget=1, threshold=0.0).id
    url = server.url.replace("http://", "ws://", 1) + f"/v1/sessions/{sid}/stream"
    with connect(url, additional_headers={"Authorization": f"Bearer {KEY}"}) as ws:  # offers it
        assert "Sec-WebSocket-Extensions" not in ws.response.headers
        ws.send('{"index": 0, "observation": [2, 1]}')
        assert '"decision":"ask"' in str(ws.recv())


def test_stream_errors_are_the_clients_errors(server: LiveServer) -> None:
    with HulaClient(base_url=server.url, api_key=KEY) as client:
        session = client.create_session("trap", budget=1, threshold=0.0)
        with session.stream() as stream:
            stream.step([2, 1])
            with pytest.raises(Conflict, match="different observation"):
                stream.step([3, 1], index=0)
            assert stream.step([3, 1]).index == 1  # still open
        session.end(episode_return=0.0, success=False)
        with session.stream() as stream, pytest.raises(Conflict, match="ended"):
            stream.step([2, 1])
    with HulaClient(base_url=server.url, api_key=KEY) as client:
        fresh = client.create_session("trap", budget=1, threshold=0.0)
    with HulaClient(base_url=server.url, api_key="wrong-key") as stranger:
        stream = Session(stranger, fresh.info).stream()
        with stream, pytest.raises(Unauthorized, match="not valid"):
            stream.step([2, 1])


def test_a_server_killed_mid_stream_loses_nothing(tmp_path: Path) -> None:
    data = tmp_path / "data"
    env = {"HULA_API_KEYS": KEY}
    server = LiveServer(data_dir=data, env=env).start()
    port = server.port
    received = []
    steps = 1500
    killed: list[float] = []
    retry = Retry(attempts=60, backoff_s=0.1, max_backoff_s=0.25)
    try:
        with HulaClient(base_url=server.url, api_key=KEY, retry=retry, timeout=5) as client:
            session = client.create_session("trap", budget=50, threshold=0.0)
            killer = threading.Timer(0.15, lambda: (server.kill(), killed.append(time.monotonic())))
            killer.start()
            restarted: list[LiveServer] = []

            def restart() -> None:
                killer.join()
                restarted.append(LiveServer(data_dir=data, env=env, port=port).start())

            again = threading.Thread(target=restart)
            again.start()
            with session.stream() as stream:
                start = time.monotonic()
                while len(received) < steps and time.monotonic() - start < 60:
                    received.append(stream.step([2, 1] if len(received) % 2 else [3, 1]))
                finished = time.monotonic()
            again.join()
            info = session.refresh()
    finally:
        server.stop()
        for s in restarted:
            s.stop()
    assert [r.index for r in received] == list(range(len(received)))
    assert len(received) == steps
    assert killed and killed[0] < finished, "the server was not killed mid-stream"
    asks = sum(r.ask for r in received)
    # Stored: each decision the client got, once (a step resent after the kill was answered
    # from what had been committed, or decided then, never both).
    assert info.steps == len(received) and info.asks == asks == 50
    assert info.budget_left == 0
