"""``hula-robot --env Pendulum-v1``: a policy with continuous actions served by a live ``hula
serve``, 20 episodes over HTTP and over the step stream, the expert holding control for the
policy's ``call_steps`` steps per call; and people answering through the service, one command
held for the whole call, each request with the env's render as its image. It runs what
docs/client.md shows for a ``Box`` environment."""

from __future__ import annotations

import json
import re
import threading
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from hula_client import HulaClient
from hula_client.robot import main
from hula_envs.envspec import EnvSpec
from hula_service.policies.actionbox import ActionBox
from tests.support.continuous import pendulum_spec, save_continuous
from tests.support.live_server import LiveServer

pytestmark = pytest.mark.slow  # a real server
pytest.importorskip("gymnasium")

STEPS, CALL_STEPS, BUDGET = 8, 3, 2
ARGS = ["--env", "Pendulum-v1", "--max-episode-steps", str(STEPS), "--policy", "pendulum"]
STAND_IN = "tests.support.continuous:swing_up"
"""The stand-in expert, where hula_envs ships no Pendulum expert."""
NOISE = ["--slip", "0.2", "--noise", "0.1"]
"""Actuator noise (``ActuatorNoise``), which the expert's commands never meet."""


def _shipped() -> bool:
    """Whether hula_envs ships an expert for Pendulum (``default_expert``)."""
    from hula_envs.experts import NoShippedExpert, default_expert

    env = pendulum_spec(STEPS).make_env()
    try:
        default_expert(env)
    except NoShippedExpert:
        return False
    finally:
        env.close()
    return True


@pytest.fixture(scope="module")
def expert() -> list[str]:
    """The shipped expert (the robot's default), else the stand-in."""
    return [] if _shipped() else ["--expert", STAND_IN]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    root = tmp_path_factory.mktemp("policies")
    save_continuous(root / "pendulum", spec=pendulum_spec(STEPS), call_steps=CALL_STEPS)
    twin = ActionBox.of((2,), -2.0, 2.0)  # two torques: not Pendulum's one
    save_continuous(root / "twin", spec=pendulum_spec(STEPS), action=twin)
    noisy = EnvSpec(id="Pendulum-v1", max_episode_steps=STEPS, slip=0.2, noise=0.1)
    save_continuous(root / "noisy", spec=noisy, call_steps=CALL_STEPS)
    with LiveServer(data_dir=tmp_path_factory.mktemp("data"), policies=root) as s:
        yield s


def _reports(server: LiveServer) -> float:
    text = httpx.get(server.url + "/metrics").text
    found = re.search(r'^hula_expert_reports_total\{policy="pendulum"\} (\S+)$', text, re.M)
    return float(found[1]) if found else 0.0


def _run(server: LiveServer, capsys: pytest.CaptureFixture[str], *more: str) -> dict[str, Any]:
    argv = ["--server", server.url, *ARGS, "--threshold", "0", "--budget", str(BUDGET)]
    code = main([*argv, *more, "--json", "--quiet"])
    out = capsys.readouterr()
    assert code == 0, out.err
    summary: dict[str, Any] = json.loads(out.out)
    return summary


@pytest.mark.parametrize("channel", [[], ["--stream"]], ids=["http", "stream"])
def test_twenty_episodes_with_the_expert_in_control(
    server: LiveServer, capsys: pytest.CaptureFixture[str], channel: list[str], expert: list[str]
) -> None:
    before = _reports(server)
    summary = _run(server, capsys, "--episodes", "20", *expert, *channel)
    assert summary["episodes"] == 20 and summary["world"] == "Pendulum-v1"
    assert summary["mean_steps"] == STEPS
    # Asking wherever it may: a call at step 0 and one at step 3, each the expert's for 3 steps.
    assert summary["mean_calls"] == BUDGET
    assert summary["expert_moves"] == 20 * BUDGET * CALL_STEPS
    assert _reports(server) - before == 20 * BUDGET * CALL_STEPS  # each step of each call


def test_the_policy_alone_names_its_env(
    server: LiveServer, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--server", server.url, "--policy", "pendulum", "--threshold", "1e9"]
    assert main([*argv, "--episodes", "2", "--expert", STAND_IN, "--json", "--quiet"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["world"] == "Pendulum-v1" and summary["mean_calls"] == 0


def test_episodes_with_actuator_noise(
    server: LiveServer, capsys: pytest.CaptureFixture[str], expert: list[str]
) -> None:
    argv = ["--server", server.url, *ARGS[:-1], "noisy", *NOISE, "--threshold", "0"]
    assert main([*argv, "--episodes", "3", *expert, "--json", "--quiet"]) == 0
    summary = json.loads(capsys.readouterr().out)
    # The default budget, 3: calls at steps 0, 3 and 6, every step the expert's.
    assert summary["mean_calls"] == 3 and summary["expert_moves"] == 3 * STEPS
    assert summary["policy"] == "noisy" and summary["mean_steps"] == STEPS


def _answer_all(
    url: str, stop: threading.Event, answered: list[Any], seen: list[Any] | None = None
) -> None:
    """A person at the console: answers every pending request with one command; with
    ``seen``, only once its image of the scene came (noted there: its type, size and bytes)."""
    with HulaClient(base_url=url) as client:
        while not stop.is_set():
            for request in client.list_help_requests(wait=0.5):
                assert isinstance(request.suggested_action, tuple)
                if seen is not None:
                    if request.image is None:  # the robot attaches its render after asking
                        time.sleep(0.05)
                        continue
                    data, kind = client.get_help_request_image(request.id)
                    seen.append((kind, request.image.width, request.image.height, data))
                done = client.answer_help_request(request.id, [1.5])
                answered.append(done.answer)


def test_a_person_answers_one_command_held_for_the_call(
    server: LiveServer, capsys: pytest.CaptureFixture[str]
) -> None:
    stop, answered, seen = threading.Event(), [], []
    person = threading.Thread(target=_answer_all, args=(server.url, stop, answered, seen))
    person.start()
    try:
        summary = _run(
            server, capsys, "--episodes", "2", "--expert", "service", "--expert-timeout", "20"
        )
    finally:
        stop.set()
        person.join(timeout=10)
    assert answered == [(1.5,)] * 2 * BUDGET  # one answer a call
    assert summary["mean_calls"] == BUDGET and summary["expired_requests"] == 0
    assert summary["expert_moves"] == 2 * BUDGET * CALL_STEPS  # held for each step of the call
    # Each request came with Pendulum's render (500 by 500 pixels), as a PNG.
    assert len(seen) == 2 * BUDGET
    for kind, width, height, data in seen:
        assert (kind, width, height) == ("image/png", 500, 500)
        assert data.startswith(b"\x89PNG\r\n\x1a\n")


def test_a_policy_of_another_action_shape_is_refused(
    server: LiveServer, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--server", server.url, *ARGS[:-1], "twin", "--threshold", "0", "--episodes", "1"]
    assert main([*argv, "--expert", STAND_IN]) == 2
    assert "answers commands of shape [2]" in capsys.readouterr().err
