"""``hula-robot --expert service``: people answer the robot's help requests through the service
(here a thread with an expert key and the client's expert calls, answering with the world's
own expert move)."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from hula_client import HulaClient
from hula_envs.world import make_world
from tests.support.http import key_entry
from tests.support.live_server import LiveServer

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]
ROBOT, EXPERT = "robot-key-for-help", "expert-key-for-help"


def test_the_robot_waits_for_the_people_and_makes_their_moves(tmp_path: Path) -> None:
    keys = tmp_path / "keys.toml"
    keys.write_text(key_entry("robot-1", "robot", ROBOT) + key_entry("desk", "expert", EXPERT))
    world = make_world("trap")
    answered: list[tuple[str, int]] = []
    stop = threading.Event()

    with LiveServer(data_dir=tmp_path / "data", env={"HULA_KEYS_FILE": str(keys)}) as server:

        def expert_desk() -> None:
            with HulaClient(base_url=server.url, api_key=EXPERT) as desk:
                while not stop.is_set():
                    for req in desk.list_help_requests(wait=1):
                        mine = desk.claim_help_request(req.id, lease_s=10)
                        assert mine.claimed_by == "desk" and mine.state == "claimed"
                        row, col = (int(x) for x in req.observation)
                        move = int(world.expert_action[row * world.cols + col])
                        move = move if move >= 0 else req.suggested_action
                        done = desk.answer_help_request(req.id, move)
                        assert done.state == "answered" and done.answer == move
                        answered.append((req.id, move))

        desk = threading.Thread(target=expert_desk, daemon=True)
        desk.start()
        try:
            robot = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "hula_client.robot",
                    "--server",
                    server.url,
                    "--api-key",
                    ROBOT,
                    "--world",
                    "trap",
                    "--episodes",
                    "3",
                    "--budget",
                    "2",
                    "--expert",
                    "service",
                    "--seed",
                    "3",
                    "--json",
                    "--quiet",
                ],
                capture_output=True,
                text=True,
                timeout=120,
            )
        finally:
            stop.set()
            desk.join(timeout=10)
        assert robot.returncode == 0, robot.stderr
        summary = json.loads(robot.stdout)
        assert summary["episodes"] == 3 and summary["expert"] == "service"
        assert summary["expert_moves"] == len(answered) > 0
        assert summary["expired_requests"] == 0
        with HulaClient(base_url=server.url, api_key=EXPERT) as desk:
            listed = desk.list_help_requests("answered", limit=500)
        assert {r.id for r in listed} == {rid for rid, _ in answered}
        assert all(r.answered_by == "desk" for r in listed)
