from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from hula_service.service.testing import LiveServer


@pytest.fixture(scope="session")
def live_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """One real ``hula serve`` on 127.0.0.1 for the robot's tests."""
    with LiveServer(data_dir=Path(tmp_path_factory.mktemp("robot-server"))) as server:
        yield server
