"""``hula-robot``'s argument errors and its terminal prompt, without a server."""

from __future__ import annotations

import io
import sys

import pytest

from hula_client.robot import KEYS, _ask_person, main, refusal
from hula_envs.world import load_world


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["--episodes", "0"], "argument --episodes: must be >= 1, got 0"),
        (["--episodes", "many"], "argument --episodes: expected a whole number, got 'many'"),
        (["--budget", "-1"], "argument --budget: must be >= 0, got -1"),
        (["--threshold", "nan"], "argument --threshold: expected a finite number, got 'nan'"),
        (["--timeout", "0"], "argument --timeout: must be > 0, got 0"),
        (["--threshold", "1", "--target-calls", "2"], "not allowed with argument"),
        (["--no-such-option"], "unrecognized arguments: --no-such-option"),
        (["--expert-timeout", "0.5"], "argument --expert-timeout: must be >= 1, got 0.5"),
        (["--expert", "oracle"], "argument --expert: invalid choice: 'oracle'"),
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
    assert _ask_person(world, 0, 3) == 2
    err = capsys.readouterr().err
    assert "'x' is not a move: type one of w/a/s/d, up/down/left/right or 0-3" in err
    assert "'9' is not a move" in err
    assert err.count("the robot asks for help") == 3
    monkeypatch.setattr(sys, "stdin", io.StringIO("\n"))
    assert _ask_person(world, 0, 3) == 3
