"""``MODULE:CALLABLE`` on the command line: found in the current directory (as with ``python
-m``), and when not, an error that names the option and what to check; an env without a shipped
expert is an error that names ``--expert`` and the shipped experts; a port in use says what to
do."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from hula_envs.experts import SHIPPED_EXPERTS
from hula_service.cli import main
from hula_service.cli.ports import PortUnavailable, check_port_free

MODULE = "hula_first_hour_mod"
SOURCE = """
import gymnasium as gym


def make_env(**kwargs):
    return gym.make("FrozenLake-v1", is_slippery=False, max_episode_steps=8, **kwargs)


def make_cartpole(**kwargs):  # no shipped expert for it
    return gym.make("CartPole-v1", **kwargs)


def expert(env):
    return 2  # right
"""


@pytest.fixture
def here(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A current directory holding ``hula_first_hour_mod.py``, not on ``sys.path``."""
    (tmp_path / f"{MODULE}.py").write_text(SOURCE)
    (tmp_path / "needs_a_dependency.py").write_text("import hula_no_such_dependency_xyz\n")
    monkeypatch.chdir(tmp_path)
    before = list(sys.path)
    assert str(tmp_path) not in sys.path and "" not in sys.path
    yield tmp_path
    for name in (MODULE, "needs_a_dependency"):
        sys.modules.pop(name, None)
    assert sys.path == before  # the command took the directory off the path again


def _err(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    return err


def test_a_module_in_the_current_directory_is_found(
    here: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # --expert names a missing function: the error comes before any training, and it names
    # the file it found, so the module was imported from the current directory.
    argv = ["train", "--entry-point", f"{MODULE}:make_env", "--algo", "penalty", "--quiet"]
    err = _err([*argv, "--expert", f"{MODULE}:expret", "--out", "out"], capsys)
    assert err == (
        f"hula: error: --expert {MODULE}:expret: {here / MODULE}.py has no attribute 'expret': "
        "did you mean 'expert'?"
    )
    err = _err([*argv[:3], "--wrapper", f"{MODULE}:Nope", "--out", "out"], capsys)
    assert err.startswith(f"hula: error: --wrapper {MODULE}:Nope: {here / MODULE}.py has no")


def test_a_module_that_is_not_there_names_the_option_and_what_to_check(
    here: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    err = _err(["train", "--entry-point", "hula_nowhere_mod:make", "--out", "out"], capsys)
    assert err == (
        "hula: error: --entry-point hula_nowhere_mod:make: no module named 'hula_nowhere_mod' "
        f"in the current directory ({here}) or on the Python path: check the name before ':', "
        "and that hula_nowhere_mod.py (or a package hula_nowhere_mod/) is in the current "
        "directory, installed, or in a folder on PYTHONPATH"
    )
    err = _err(["train", "--entry-point", "needs_a_dependency:make", "--out", "out"], capsys)
    assert err == (
        "hula: error: --entry-point needs_a_dependency:make: importing needs_a_dependency "
        "failed: No module named 'hula_no_such_dependency_xyz' (a module it imports is "
        "missing: install it)"
    )
    lake = "gymnasium.envs.toy_text.frozen_lake:FrozenLakeEnv"
    argv = ["train", "--entry-point", lake, "--algo", "penalty", "--out", "out"]
    err = _err([*argv, "--expert", "hula_nowhere_mod:fn"], capsys)
    assert err.startswith("hula: error: --expert hula_nowhere_mod:fn: no module named")


def test_an_env_without_a_shipped_expert_names_the_flag_and_the_shipped_ones(
    here: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["train", "--entry-point", f"{MODULE}:make_cartpole", "--algo", "penalty"]
    err = _err([*argv, "--out", "out"], capsys)
    assert err.startswith(
        "hula: error: no shipped expert for CartPoleEnv: pass --expert MODULE:CALLABLE"
    )
    assert "load_expert" not in err
    assert all(name in err for name in SHIPPED_EXPERTS)
    assert not (here / "out").exists()  # refused before training


@pytest.mark.slow
def test_the_console_script_imports_from_the_current_directory(here: Path) -> None:
    """The issue's case: ``hula`` itself (its path starts with its own folder), no PYTHONPATH."""
    hula = Path(sys.executable).with_name("hula")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    argv = [str(hula), "train", "--entry-point", f"{MODULE}:make_env", "--algo", "penalty"]
    argv += ["--expert", f"{MODULE}:expert", "--steps", "64", "--quiet", "--out", "out"]
    done = subprocess.run(
        [*argv, "--allow-unlearned"],
        cwd=here,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert "trained penalty on make_env" in done.stdout
    assert (here / "out" / "policy.json").is_file()


# --- hula serve on a port in use -------------------------------------------------------------


def test_a_port_in_use_says_what_to_do() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        with pytest.raises(PortUnavailable) as refused:
            check_port_free("127.0.0.1", port)
    assert str(refused.value) == (
        f"port {port} on 127.0.0.1 is already in use, by another `hula serve` or some other "
        f"program: stop it (`ss -ltnp 'sport = :{port}'` shows which it is), or serve on "
        "another port with --port N (or HULA_PORT)"
    )
    check_port_free("127.0.0.1", port)  # free again
    check_port_free("127.0.0.1", 0)  # any free port: nothing to check
