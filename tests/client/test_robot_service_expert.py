"""``hula-robot --expert service``: people answer the robot's help requests through the service
(here a thread with an expert key, answering with the world's own expert move)."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import httpx
import pytest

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
            auth = {"Authorization": f"Bearer {EXPERT}"}
            with httpx.Client(base_url=server.url, headers=auth, timeout=10) as http:
                while not stop.is_set():
                    r = http.get("/v1/help-requests", params={"wait": 1})
                    for req in r.json()["requests"]:
                        row, col = (int(x) for x in req["observation"])
                        move = int(world.expert_action[row * world.cols + col])
                        move = move if move >= 0 else req["suggested_action"]
                        done = http.post(
                            f"/v1/help-requests/{req['id']}/answer", json={"action": move}
                        )
                        assert done.status_code == 200, done.text
                        answered.append((req["id"], move))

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
        listed = httpx.get(
            server.url + "/v1/help-requests",
            params={"state": "answered", "limit": 500},
            headers={"Authorization": f"Bearer {EXPERT}"},
        ).json()["requests"]
        assert {r["id"] for r in listed} == {rid for rid, _ in answered}
        assert all(r["answered_by"] == "desk" for r in listed)
