"""Both clients against a real ``hula serve``: the service's JSON reads into the models."""

from __future__ import annotations

import asyncio

import pytest

from hula_client import AsyncHulaClient, HulaClient, NotFound, ValidationFailed
from tests.support.live_server import LiveServer

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]  # a real server


def test_the_sync_client(live_server: LiveServer) -> None:
    with HulaClient(base_url=live_server.url) as client:
        assert client.ready().ready
        trap = client.get_policy("trap")
        assert trap.world_info.rows == 10 and trap.calibration[-1].threshold is None
        session = client.create_session("trap", budget=1, threshold=0.0)
        assert session.step([0, 0]).ask and session.report_expert(1).index == 0
        assert repr(session).endswith("budget_left=0, budget=1, next_index=1, last_ask=0)")
        with pytest.raises(ValidationFailed) as bad:
            session.step([0, 99])
        assert bad.value.errors and bad.value.request_id and session.next_index == 1
        assert session.end(episode_return=-2.0, success=False).outcome is not None


def test_the_async_client(live_server: LiveServer) -> None:
    async def run() -> None:
        async with AsyncHulaClient(base_url=live_server.url, seed=0) as client:
            decision = await client.decide("trap", [5, 7], threshold=0.0)
            assert decision.ask and len(decision.q_values) == 4
            session = await client.create_session("trap", budget=2, target_calls=1)
            steps = await asyncio.gather(*(session.step([i, 0], index=i) for i in range(3)))
            assert [s.index for s in steps] == [0, 1, 2] and session.next_index == 3
            assert (await session.refresh()).steps == 3
            with pytest.raises(NotFound):
                await client.get_session("0" * 32)

    asyncio.run(run())
