"""``hula-robot``'s argument errors and its terminal prompt, without a server."""

from __future__ import annotations

import io
import sys
from collections.abc import Iterator
from functools import partial
from pathlib import Path

import pytest

from hula_client import robot
from hula_client.episodes import KEYS, ask_person, refusal
from hula_client.robot import main
from hula_envs.world import load_world
from tests.support.live_server import free_port


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["--episodes", "0"], "argument --episodes: must be >= 1, got 0"),
        (["--episodes", "many"], "argument --episodes: expected a whole number, got 'many'"),
        (["--budget", "-1"], "argument --budget: must be >= 0, got -1"),
        (["--threshold", "nan"], "argument --threshold: expected a finite number, got 'nan'"),
        (["--timeout", "0"], "argument --timeout: must be > 0, got 0"),
        (["--threshold", "1", "--target-calls", "2"], "not allowed with argument"),
        (["--expert-timeout", "0.5"], "argument --expert-timeout: must be >= 1, got 0.5"),
        (["--expert", "oracle"], "argument --expert: invalid choice: 'oracle'"),
        (["--expert", "biultin"], "'biultin' (choose from builtin, human, service, or "),
    ],
)
def test_argument_errors_read_like_hulas(
    argv: list[str], says: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("hula-robot: error: ") and says in err
    assert err.rstrip().endswith("(see 'hula-robot --help')")
    assert len(err.strip().splitlines()) == 1  # one line, no usage dump or traceback


@pytest.mark.parametrize(
    ("argv", "last"),
    [
        (
            ["--epsiodes", "5"],
            "unrecognized arguments: --epsiodes 5: did you mean `--episodes`?",
        ),
        (["--episodes", "2", "--no-such-option"], "unrecognized arguments: --no-such-option"),
        (["--sede", "1", "--serevr=x"], "did you mean `--seed` for --sede, `--server` for"),
    ],
)
def test_an_unknown_option_gets_the_usage_and_a_suggestion(
    argv: list[str], last: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0].startswith("usage: hula-robot [-h] [--server SERVER]")
    assert err[-1].startswith("hula-robot: error: ") and last in err[-1]
    assert err[-1].endswith("(see 'hula-robot --help')")


@pytest.fixture
def dead_server(monkeypatch: pytest.MonkeyPatch) -> str:
    """The URL of a port nothing listens on; the client's retries do not sleep."""
    monkeypatch.setattr(robot, "HulaClient", partial(robot.HulaClient, sleep=lambda s: None))
    return f"http://127.0.0.1:{free_port()}"


def test_a_dead_server_says_what_to_do(
    capsys: pytest.CaptureFixture[str], dead_server: str
) -> None:
    url = dead_server
    assert main(["--server", url, "--episodes", "1", "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"hula-robot: error: no answer from the service at {url} (GET ")
    assert "Connection refused" in err and len(err.splitlines()) == 1
    assert err.endswith(
        "is it running? Start it with `hula serve` (it listens on http://127.0.0.1:8000 unless "
        "given --host/--port), or point --server at the one that runs"
    )


MODULE = "hula_robot_first_hour_mod"


@pytest.fixture
def here(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A current directory (not on ``sys.path``) holding an env and an expert of one's own."""
    (tmp_path / f"{MODULE}.py").write_text(
        "import gymnasium as gym\n\n"
        "def make_env(**kwargs):\n"
        "    return gym.make('FrozenLake-v1', max_episode_steps=8, **kwargs)\n\n"
        "def make_cartpole(**kwargs):\n"
        "    return gym.make('CartPole-v1', **kwargs)\n\n"
        "def expert(env):\n"
        "    return 2\n"
    )
    monkeypatch.chdir(tmp_path)
    before = list(sys.path)
    yield tmp_path
    sys.modules.pop(MODULE, None)
    assert sys.path == before


def test_env_and_expert_from_the_current_directory(
    here: Path, dead_server: str, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--server", dead_server, "--entry-point", f"{MODULE}:make_env", "--policy", "lake"]
    # Built and imported from here: the run gets as far as the service, which is not there.
    assert main([*argv, "--expert", f"{MODULE}:expert", "--quiet"]) == 1
    assert "no answer from the service" in capsys.readouterr().err
    assert main([*argv, "--expert", f"{MODULE}:exprt"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"hula-robot: error: --expert {MODULE}:exprt: {here / MODULE}.py has no attribute "
        "'exprt': did you mean 'expert'?"
    )
    assert main([*argv[:2], "--entry-point", "hula_nowhere_mod:make", "--policy", "x"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(
        "hula-robot: error: --entry-point hula_nowhere_mod:make: no module named "
        f"'hula_nowhere_mod' in the current directory ({here})"
    )
    cartpole = ["--server", dead_server, "--entry-point", f"{MODULE}:make_cartpole"]
    assert main([*cartpole, "--policy", "pole"]) == 2  # --expert builtin: none for CartPole
    err = capsys.readouterr().err.strip()
    assert err.startswith(
        "hula-robot: error: no shipped expert for CartPoleEnv: pass --expert MODULE:CALLABLE"
    )
    assert "--expert service" in err and "hula_envs.experts:MiniGridPlanner" in err
    assert "load_expert" not in err


def test_unknown_world_is_an_argument_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--world", "no/such/map.txt"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hula-robot: error: unknown world 'no/such/map.txt'")


@pytest.mark.parametrize(
    ("answer", "why"),
    [
        ("x", "'x' is not a move: type one of w/a/s/d, up/down/left/right or 0-3"),
        ("4", "'4' is not a move"),
        ("upp", "'upp' is not a move"),
    ],
)
def test_a_refused_answer_says_why(answer: str, why: str) -> None:
    message = refusal(answer, suggested=1)
    assert message is not None and message.startswith(why)


def test_accepted_answers() -> None:
    for answer in ("w", "up", "0", "d", "right", "3"):
        assert refusal(answer, suggested=-1) is None
    assert refusal("", suggested=2) is None  # Enter takes the suggested move
    no_default = refusal("", suggested=-1)
    assert no_default is not None and "type a move" in no_default
    assert [KEYS[k] for k in ("up", "down", "left", "right")] == [0, 1, 2, 3]


def test_the_prompt_repeats_with_the_reason(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(sys, "stdin", io.StringIO("x\n9\nleft\n"))
    world = load_world("trap")
    assert ask_person(world, 0, 3) == 2
    err = capsys.readouterr().err
    assert "'x' is not a move: type one of w/a/s/d, up/down/left/right or 0-3" in err
    assert "'9' is not a move" in err
    assert err.count("the robot asks for help") == 3
    monkeypatch.setattr(sys, "stdin", io.StringIO("\n"))
    assert ask_person(world, 0, 3) == 3
