"""A real ``hula serve`` process on 127.0.0.1 with the real client: auth, retries, a restart
after SIGKILL, and budgets under concurrent steps across two workers."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from hula_client import (
    AsyncHulaClient,
    Conflict,
    HulaClient,
    NotFound,
    PayloadTooLarge,
    Retry,
    ServiceUnreachable,
    Unauthorized,
    ValidationFailed,
)
from tests.support.live_server import LiveServer

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]  # a live server
KEY = "live-test-key-0123456789"


@pytest.fixture
def server(tmp_path: Path) -> Iterator[LiveServer]:
    env = {"HULA_API_KEYS": KEY, "HULA_MAX_BODY_BYTES": "4096", "HULA_PUBLIC_METRICS": "true"}
    with LiveServer(data_dir=tmp_path / "data", env=env) as s:
        yield s


def test_every_endpoint_with_the_client(server: LiveServer) -> None:
    with HulaClient(base_url=server.url, api_key=KEY, timeout=10) as client:
        assert client.health() and client.ready().ready
        assert [p.name for p in client.list_policies()] == ["partial", "shortcut", "trap"]
        trap = client.get_policy(name="trap")
        assert trap.world_info.rows == 10 and trap.calibration[-1].threshold is None
        d = client.decide(policy="trap", observation=[0, 0], threshold=0.0)
        assert d.decision == "ask" and len(d.q_values) == 4
        batch = client.decide_batch(policy="trap", observations=[[0, 0], [9, 8]])
        assert [x.decision for x in batch] == ["act", "act"]
        session = client.create_session(policy="trap", budget=1, threshold=0.0)
        first = session.step([0, 0])
        assert first.ask and first.budget_left == 0 and session.next_index == 1
        assert session.report_expert(1).action == 1
        second = session.step([1, 0])
        assert not second.ask and second.budget_exhausted
        assert session.step([1, 0], index=1).replayed  # a retry by hand
        with pytest.raises(Conflict) as reused:
            session.step([5, 5], index=1)
        assert reused.value.code == "step_conflict"
        info = session.end(episode_return=-4.0, success=False)
        assert info.status == "ended" and info.outcome is not None and info.outcome.steps == 2
        with pytest.raises(Conflict) as exc:
            session.step([2, 0])
        assert exc.value.code == "session_ended" and exc.value.request_id
        with pytest.raises(NotFound):
            client.get_session(session_id="0" * 32)
        with pytest.raises(PayloadTooLarge):
            client.decide_batch(policy="trap", observations=[[0, 0]] * 1000)
        with pytest.raises(ValidationFailed) as bad:
            client.decide(policy="trap", observation=[0, 99])
        assert bad.value.errors[0]["loc"] == ["body", "observation"]
        metrics = httpx.get(server.url + "/metrics").text  # public: robot keys alone here
        assert 'hula_asks_granted_total{policy="trap"} 1.0' in metrics
        assert 'hula_budget_exhausted_total{policy="trap"} 1.0' in metrics
    with HulaClient(base_url=server.url, timeout=10) as anonymous, pytest.raises(Unauthorized):
        anonymous.list_policies()
    deadline = time.monotonic() + 5  # the log line follows the answer
    while True:
        lines = [json.loads(x) for x in server.logs().splitlines() if x.startswith("{")]
        access = [x for x in lines if x["logger"] == "hula.access"]
        if any(x["status"] == 401 for x in access) or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert access and {"method", "path", "status", "duration_ms", "request_id"} <= set(access[-1])
    assert any(x["status"] == 401 for x in access)


@pytest.mark.slow
def test_a_killed_server_loses_nothing(tmp_path: Path) -> None:
    data = tmp_path / "data"
    server = LiveServer(data_dir=data).start()
    retry = Retry(attempts=60, backoff_s=0.1, max_backoff_s=0.25)
    try:
        with HulaClient(base_url=server.url, timeout=5, retry=retry) as client:
            session = client.create_session(policy="trap", budget=2, threshold=0.0)
            assert session.step([0, 0]).ask
            server.kill()  # SIGKILL, workers and all
            once = HulaClient(base_url=server.url, retry=Retry(attempts=1))
            with once, pytest.raises(ServiceUnreachable):
                once.step(session_id=session.id, index=1, observation=[0, 1])
            server = LiveServer(data_dir=data, port=server.port).start()
            again = session.step([0, 0], index=0)
            assert again.replayed and again.ask and again.budget_left == 1
            assert session.step([0, 1]).ask  # index 1, the last of the budget
            assert not session.step([0, 2]).ask
            resumed = client.resume_session(session_id=session.id)
            assert resumed.next_index == 3 and resumed.info.budget_left == 0
            assert session.end(episode_return=1.0, success=True).status == "ended"
    finally:
        server.kill()


@pytest.mark.slow
def test_the_client_retries_through_a_restart(tmp_path: Path) -> None:
    data = tmp_path / "data"
    server = LiveServer(data_dir=data).start()
    try:
        with HulaClient(base_url=server.url, timeout=5) as client:
            session = client.create_session(policy="trap", budget=3, threshold=0.0)
            server.kill()
            restarted = LiveServer(data_dir=data, port=server.port)

            async def restart_soon() -> None:
                await asyncio.sleep(0.3)
                await asyncio.to_thread(restarted.start)

            async def step_meanwhile() -> bool:
                retry = Retry(attempts=80, backoff_s=0.05, max_backoff_s=0.2)
                async with AsyncHulaClient(base_url=server.url, retry=retry) as aclient:
                    s = await aclient.resume_session(session_id=session.id)
                    return (await s.step([0, 0])).ask

            async def both() -> bool:
                _, asked = await asyncio.gather(restart_soon(), step_meanwhile())
                return asked

            try:
                assert asyncio.run(both())
            finally:
                server = restarted
    finally:
        server.kill()


@pytest.mark.slow
def test_concurrent_steps_across_two_workers_spend_exactly_the_budget(tmp_path: Path) -> None:
    with LiveServer(data_dir=tmp_path / "data", workers=2) as server:
        pids: set[int] = set()

        async def one_session(client: AsyncHulaClient) -> list[str]:
            s = await client.create_session(policy="trap", budget=5, threshold=0.0)
            steps = await asyncio.gather(
                *(client.step(session_id=s.id, index=i, observation=[i % 10, 0]) for i in range(32))
            )
            info = await client.get_session(session_id=s.id)
            assert info.budget_left == 0 and info.asks == 5 and info.steps == 32
            return [x.decision for x in steps]

        async def run() -> None:
            # Until both workers have answered steps, with new connections each time. The
            # second worker may still be starting (importing torch) on a busy machine: a
            # deadline, not a count of tries.
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                transport = httpx.AsyncHTTPTransport(limits=httpx.Limits(max_connections=64))
                async with AsyncHulaClient(base_url=server.url, transport=transport) as client:
                    decisions = await one_session(client)
                assert decisions.count("ask") == 5 and decisions.count("act") == 27
                pids.update(_step_pids(server))
                if len(pids) >= 2:
                    break

        asyncio.run(run())
        assert len(pids) == 2, "both workers answered steps"
        metrics = httpx.get(server.url + "/metrics").text  # summed over the workers
        granted = _metric(metrics, 'hula_asks_granted_total{policy="trap"}')
        exhausted = _metric(metrics, 'hula_budget_exhausted_total{policy="trap"}')
        assert granted % 5 == 0 and exhausted == granted / 5 * 27


def _step_pids(server: LiveServer) -> set[int]:
    out = set()
    for line in server.logs().splitlines():
        if '"hula.access"' in line and "/steps" in line:
            out.add(json.loads(line)["pid"])
    return out


def _metric(text: str, name: str) -> float:
    for line in text.splitlines():
        if line.startswith(name + " "):
            return float(line.split()[-1])
    raise AssertionError(f"{name} not in the metrics")
