from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from hula_fakes import Handler, make_client

from tests.support.live_server import LiveServer


@pytest.fixture(scope="session")
def live_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """One real ``hula serve`` on 127.0.0.1 for the robot's tests."""
    with LiveServer(data_dir=Path(tmp_path_factory.mktemp("robot-server"))) as server:
        yield server


@pytest.fixture(params=["sync", "async"])
def client_of(
    request: pytest.FixtureRequest,
) -> Iterator[Callable[..., tuple[Any, list[float]]]]:
    """Makes clients on a mock handler, and the waits they slept: each test runs with both
    shells (the async one driven to completion call by call)."""
    made: list[Any] = []

    def make(handler: Handler, **options: Any) -> tuple[Any, list[float]]:
        client, sleeps = make_client(request.param, handler, **options)
        made.append(client)
        return client, sleeps

    yield make
    for client in made:
        client.close()
