"""The help of ``hula`` and ``hula-robot`` is complete: every command has a description, every
option a help text that shows its default; and a mistyped option or command is answered with the
subcommand's usage and what it most likely meant."""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from typing import Any

import pytest

from hula_client import robot
from hula_service.cli import main
from hula_service.cli.commands import build_parser

PENDING: set[tuple[str, str]] = set()
"""Options whose help is still to be written (none)."""


def _parsers() -> Iterator[tuple[str, argparse.ArgumentParser]]:
    def walk(name: str, parser: Any) -> Iterator[tuple[str, argparse.ArgumentParser]]:
        yield name, parser
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub, subparser in action.choices.items():
                    yield from walk(f"{name} {sub}", subparser)

    yield from walk("hula", build_parser())
    yield "hula-robot", robot._parser()


def _shown_default(action: argparse.Action) -> bool:
    """Whether the option has a default worth showing (not unset, off or empty)."""
    default = action.default
    return not (default is None or default is False or default == [] or default == ())


PARSERS = dict(_parsers())


@pytest.mark.parametrize("name", sorted(PARSERS))
def test_every_command_has_a_description_and_every_option_a_help(name: str) -> None:
    parser = PARSERS[name]
    assert parser.description and parser.description.strip(), f"{name} has no description"
    assert parser.description.rstrip().endswith((".", ")")), f"{name}'s description is cut short"
    formatter = parser._get_formatter()
    missing = set()
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction) or action.help is argparse.SUPPRESS:
            continue  # -h, and a deprecated name kept working but not advertised
        if isinstance(action, argparse._SubParsersAction):
            listed = {c.dest: c.help for c in action._choices_actions}
            assert all(listed.get(sub) for sub in action.choices), f"{name}: {listed}"
            continue
        flag = action.option_strings[0] if action.option_strings else action.dest
        if not (action.help and action.help.strip()):
            missing.add((name, flag))
            continue
        shown = formatter._expand_help(action)
        if _shown_default(action):
            assert "default" in shown.lower(), f"{name} {flag}: no default shown in {shown!r}"
    assert missing <= PENDING, f"options without a help text: {sorted(missing - PENDING)}"


def test_the_walk_reaches_every_command() -> None:
    expected = {"hula train", "hula demo", "hula keys new", "hula db upgrade", "hula-robot"}
    assert expected <= set(PARSERS)


def test_train_help_shows_its_description_and_defaults(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        main(["train", "--help"])
    assert done.value.code == 0
    shown = " ".join(capsys.readouterr().out.split())  # the lines as one
    assert "Train a policy and write its artifact directory." in shown
    assert "(default: hula)" in shown and "(default: 0)" in shown  # --algo, --seed
    assert "(default: 8 for Discrete actions, 1 for a Box)" in shown  # --num-envs, in words


def test_demo_options_have_help(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["demo", "--help"])
    shown = " ".join(capsys.readouterr().out.split())
    assert "One episode of the PettingZoo robot/expert environment" in shown
    assert "or a map file (default: trap)" in shown
    assert "expert calls the robot may make (default: 3)" in shown


def test_robot_help_is_whole_and_keeps_the_api_key_out(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("HULA_API_KEY", "secret-key-1234")
    with pytest.raises(SystemExit) as done:
        robot.main(["--help"])
    assert done.value.code == 0
    shown = " ".join(capsys.readouterr().out.split())
    assert robot.DESCRIPTION in shown  # whole, not its first line cut mid-sentence
    assert "(default: http://127.0.0.1:8000)" in shown and "(default: 20)" in shown
    assert "(default: $HULA_API_KEY" in shown and "secret-key-1234" not in shown


# --- mistyped options and commands -------------------------------------------------------------


def _error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> list[str]:
    with pytest.raises(SystemExit) as done:
        main(argv)
    assert done.value.code == 2
    return capsys.readouterr().err.strip().splitlines()


def test_a_mistyped_option_gets_the_subcommands_usage_and_a_suggestion(
    capsys: pytest.CaptureFixture[str],
) -> None:
    err = _error(["train", "--epsiodes", "5"], capsys)  # --out is missing too: the typo first
    assert err[0].startswith("usage: hula train ") and "--episodes EPISODES" in "".join(err)
    assert err[-1] == (
        "hula train: error: unrecognized arguments: --epsiodes: did you mean `--episodes`? "
        "(see 'hula train --help')"
    )
    err = _error(["train", "--world", "trap", "--out", "x", "--sede", "1", "--epsiodes=3"], capsys)
    assert err[-1] == (
        "hula train: error: unrecognized arguments: --sede 1 --epsiodes=3: did you mean "
        "`--seed` for --sede, `--episodes` for --epsiodes? (see 'hula train --help')"
    )
    err = _error(["keys", "new", "--nmae", "robot-1", "--role", "robot"], capsys)
    assert err[0].startswith("usage: hula keys new ")
    assert err[-1].startswith("hula keys new: error: unrecognized arguments: --nmae")
    assert "did you mean `--name`?" in err[-1]


def test_what_is_not_close_to_any_option_gets_no_suggestion(
    capsys: pytest.CaptureFixture[str],
) -> None:
    err = _error(["worlds", "--zzzzzz"], capsys)
    assert err == [
        "usage: hula worlds [-h] [--maps]",
        "hula worlds: error: unrecognized arguments: --zzzzzz (see 'hula worlds --help')",
    ]
    err = _error(["evaluate", "x", "--callz", "3"], capsys)  # --calls is hidden: not suggested
    assert "--calls`" not in err[-1]


def test_a_mistyped_command_or_choice_gets_a_suggestion(
    capsys: pytest.CaptureFixture[str],
) -> None:
    err = _error(["trian"], capsys)
    assert len(err) == 1 and err[0].startswith("hula: error: argument COMMAND: invalid choice")
    assert err[0].endswith(": did you mean `train`? (see 'hula --help')")
    err = _error(["train", "--world", "trap", "--algo", "hulaa", "--out", "x"], capsys)
    assert err == [
        "hula train: error: argument --algo: invalid choice: 'hulaa' (choose from 'hula', "
        "'penalty'): did you mean `hula`? (see 'hula train --help')"
    ]


def test_abbreviations_argparse_takes_are_not_mistakes() -> None:
    args = build_parser().parse_args(["train", "--world", "trap", "--epi", "7", "--out", "x"])
    assert args.episodes == 7
