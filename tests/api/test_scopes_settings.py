"""The settings fail closed (issue 28): a ``HULA_API_KEYS`` that lists no key, a keys file that
does not exist, and an unknown ``HULA_`` variable stop the start with one clear line, where
they used to leave the service without keys or a setting at its default."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from pydantic import ValidationError

from hula_service.api.settings import NOT_SETTINGS, Settings, setting_variables, unknown_variables

ROOT = Path(__file__).resolve().parents[2]
SETTINGS_MODULE = ROOT / "hula_service" / "api" / "settings.py"


@pytest.fixture(autouse=True)
def no_hula_variables(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in list(os.environ):
        if name.upper().startswith("HULA_"):
            monkeypatch.delenv(name)


def refusal(**env: str) -> str:
    """Why ``Settings()`` refuses the environment ``env``."""
    with pytest.MonkeyPatch.context() as mp:
        for name, value in env.items():
            mp.setenv(name, value)
        with pytest.raises(ValidationError) as exc:
            Settings()
    return str(exc.value)


def serve(tmp_path: Path, **env: str) -> subprocess.CompletedProcess[str]:
    """``hula serve`` in a process of its own, with ``env`` its only HULA_ variables."""
    environ = {k: v for k, v in os.environ.items() if not k.upper().startswith("HULA_")}
    return subprocess.run(
        [sys.executable, "-m", "hula_service", "serve", "--data-dir", str(tmp_path / "data")],
        env={**environ, **env},
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


@pytest.mark.parametrize("value", [",,,", "", "  ", " , ,"])
def test_api_keys_that_list_no_key_are_an_error(value: str) -> None:
    assert "HULA_API_KEYS" not in os.environ
    assert Settings().api_keys == ()  # unset: no keys, a loopback-only service
    message = refusal(HULA_API_KEYS=value)
    assert "api_keys" in message and "it is set but lists no key" in message


def test_api_keys_with_blanks_among_them_still_count(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HULA_API_KEYS", " a ,, b,")
    assert [k.get_secret_value() for k in Settings().api_keys] == ["a", "b"]


@pytest.mark.slow
def test_serve_stops_on_api_keys_that_list_no_key(tmp_path: Path) -> None:
    done = serve(tmp_path, HULA_API_KEYS=",,,")
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith(
        "hula: error: setting api_keys (HULA_API_KEYS): it is set but lists no key"
    ), done.stderr
    assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr


@pytest.mark.parametrize(
    ("name", "nearest"),
    [
        ("HULA_KEY_FILE", "HULA_KEYS_FILE"),
        ("HULA_WORKER", "HULA_WORKERS"),
        ("HULA_DATABASE", "HULA_DATABASE_URL"),
        ("HULA_LOGLEVEL", "HULA_LOG_LEVEL"),
        ("HULA_PUBLIC_METRIC", "HULA_PUBLIC_METRICS"),
        ("HULA_ALLOWED_ORIGIN", "HULA_ALLOWED_ORIGINS"),
        ("hula_key_file", "HULA_KEYS_FILE"),  # pydantic-settings reads any case
    ],
)
def test_an_unknown_variable_names_the_nearest_setting(name: str, nearest: str) -> None:
    assert f"{name} (did you mean {nearest}?) is not a setting" in refusal(**{name: "x"})


def test_unknown_variables_without_a_near_setting() -> None:
    assert "HULA_NONSENSE is not a setting: fix or unset it" in refusal(HULA_NONSENSE="1")
    both = unknown_variables({"HULA_WORKER": "2", "HULA_ZZZ": "1", "PATH": "/bin"})
    assert both is not None
    assert both.startswith("HULA_WORKER (did you mean HULA_WORKERS?), HULA_ZZZ are not settings")


def test_the_robot_clients_key_alone_stops_a_service_without_keys(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("HULA_API_KEY", "k")
    refused = Settings().exposure_error()
    assert refused is not None
    assert "while HULA_API_KEY is set: that is the robot client's key" in refused
    assert "did you mean HULA_API_KEYS?" in refused
    monkeypatch.setenv("HULA_API_KEYS", "k1")  # beside the service's keys: the client's, fine
    assert Settings().exposure_error() is None


@pytest.mark.slow
def test_serve_stops_on_the_robot_clients_key_alone(tmp_path: Path) -> None:
    done = serve(tmp_path, HULA_API_KEY="k")
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert "hula: error: refusing to serve without API keys while HULA_API_KEY" in done.stderr


def test_the_allow_listed_variables_are_accepted(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HULA_API_KEYS", "k1")
    for name in NOT_SETTINGS:
        monkeypatch.setenv(name, "1")
    assert unknown_variables(os.environ) is None
    Settings()
    assert not set(NOT_SETTINGS) & set(setting_variables())


ENV_NAME = re.compile(r"\bHULA_[A-Z0-9_]*[A-Z0-9]\b")
NOT_VARIABLES = {"HULA_RULES"}
"""``HULA_`` names in the code that are no environment variables (a Python constant)."""


def test_every_hula_variable_the_project_reads_is_known() -> None:
    """Each ``HULA_`` name in the code, scripts and images is a setting or allow-listed: a new
    one must join :data:`NOT_SETTINGS`, or the service refuses to start beside it."""
    where = ["hula_service", "clients/hula_client", "envs", "scripts", "tests", "deploy", "bench"]
    files = [ROOT / "Dockerfile"]
    for folder in where:
        files += [p for p in (ROOT / folder).rglob("*") if p.suffix in (".py", ".sh", ".yaml", "")]
    found: dict[str, Path] = {}
    for path in files:
        if path in (Path(__file__).resolve(), SETTINGS_MODULE):  # misspelled names, on purpose
            continue
        if path.is_file() and "build" not in path.parts and "__pycache__" not in path.parts:
            for name in ENV_NAME.findall(path.read_text(encoding="utf-8", errors="replace")):
                found.setdefault(name, path)
    known = {*setting_variables(), *NOT_SETTINGS, *NOT_VARIABLES}
    stray = {name: str(path.relative_to(ROOT)) for name, path in found.items() if name not in known}
    assert "HULA_API_KEY" in found and "HULA_TEST_DATABASE_URL" in found
    assert not stray, f"HULA_ names that are neither settings nor in NOT_SETTINGS: {stray}"


@pytest.mark.slow
def test_serve_stops_on_an_unknown_variable(tmp_path: Path) -> None:
    done = serve(tmp_path, HULA_KEY_FILE=str(tmp_path / "keys.toml"))
    assert done.returncode == 2, done.stderr
    assert done.stderr == (
        "hula: error: HULA_KEY_FILE (did you mean HULA_KEYS_FILE?) is not a setting: fix or "
        "unset it (python -m hula_service.api.settings lists the settings)\n"
    )


def test_a_keys_file_that_does_not_exist_is_an_error(tmp_path: Path) -> None:
    message = refusal(HULA_KEYS_FILE=str(tmp_path / "kyes.toml"))
    assert "keys_file" in message and "cannot read the keys file" in message
    assert "does not exist" in message
    assert "is not a file" in refusal(HULA_KEYS_FILE=str(tmp_path))


def test_allowed_origins(monkeypatch: pytest.MonkeyPatch) -> None:
    assert Settings().allowed_origins == ()
    monkeypatch.setenv("HULA_ALLOWED_ORIGINS", " https://Console.Example.org , http://lab:8080,")
    assert Settings().allowed_origins == ("https://console.example.org", "http://lab:8080")
    for bad in ("https://example.org/console", "null", "ftp://example.org", "example.org"):
        monkeypatch.setenv("HULA_ALLOWED_ORIGINS", bad)
        with pytest.raises(ValidationError, match="is not a web origin"):
            Settings()
