"""hula_envs.envargs: the env options that ``hula train`` and ``hula-robot`` share, parsed into
an EnvSpec, and their errors."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from hula_envs.envargs import add_env_arguments, env_given, env_spec, expert_for
from hula_envs.envspec import EnvSpec, EnvSpecError, WrapperSpec


class _Raising(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise ValueError(message)


def parse(*argv: str) -> argparse.Namespace:
    parser = _Raising(prog="t")
    add_env_arguments(parser, parser.add_mutually_exclusive_group())
    return parser.parse_args(list(argv))


def test_the_options_make_a_spec() -> None:
    args = parse(
        "--env", "MiniGrid-LavaGapS7-v0",
        "--wrapper", "minigrid.wrappers:ImgObsWrapper",
        "--wrapper", "m:W={\"k\": 1}",
        "--actions", "0,1,2",
        "--slip", "0.2",
        "--slip-actions", "0,1",
        "--max-episode-steps", "30",
    )  # fmt: skip
    assert env_given(args)
    assert env_spec(args) == EnvSpec(
        id="MiniGrid-LavaGapS7-v0",
        wrappers=(WrapperSpec("minigrid.wrappers:ImgObsWrapper", {}), WrapperSpec("m:W", {"k": 1})),
        actions=(0, 1, 2),
        slip=0.2,
        slip_actions=(0, 1),
        max_episode_steps=30,
    )
    assert args.env_options_given == ["--wrapper", "--wrapper", "--actions", "--slip-actions",
                                      "--max-episode-steps"]  # fmt: skip
    assert not env_given(parse())


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["--actions", "0,x"], "comma-separated action indices"),
        (["--actions", "-1"], "non-negative"),
        (["--slip", "1.5"], r"probability in \[0, 1\]"),
        (["--slip", "nan"], r"probability in \[0, 1\]"),
        (["--env-kwargs", "[1]"], "a JSON object"),
        (["--max-episode-steps", "0"], "must be >= 1"),
        (["--env", "A", "--entry-point", "m:f"], "not allowed with argument"),
    ],
)
def test_bad_options_say_why(argv: list[str], says: str) -> None:
    with pytest.raises(ValueError, match=says):
        parse(*argv)


def test_an_env_spec_file_is_the_whole_spec(tmp_path: Path) -> None:
    spec = EnvSpec(id="FrozenLake-v1", slip=0.1)
    path = tmp_path / "spec.json"
    path.write_text(json.dumps(spec.to_json()))
    assert env_spec(parse("--env-spec", str(path))) == spec
    with pytest.raises(EnvSpecError, match="give no other env option"):
        env_spec(parse("--env-spec", str(path), "--slip", "0.2"))
    with pytest.raises(EnvSpecError, match=r"missing\.json"):
        env_spec(parse("--env-spec", str(tmp_path / "missing.json")))
    path.write_text('{"id": 3}')
    with pytest.raises(EnvSpecError, match=r"--env-spec .*spec\.json"):
        env_spec(parse("--env-spec", str(path)))


def test_the_expert_named_or_shipped() -> None:
    lake, pole = EnvSpec(id="FrozenLake-v1"), EnvSpec(id="CartPole-v1")
    assert type(expert_for(None, lake.make_env)).__name__ == "TransitionTablePlanner"
    with pytest.raises(ValueError, match="--expert MODULE:CALLABLE"):
        expert_for(None, pole.make_env)  # CartPole has no shipped expert
    with pytest.raises(ValueError, match="--expert"):
        expert_for("no_such_module_here:fn", lake.make_env)
    assert callable(expert_for("hula_envs.experts:default_expert", lake.make_env))
