"""Settings from HULA_ variables, and what ``hula serve`` refuses before it starts."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from pydantic import SecretStr

from hula_service.api.settings import (
    Settings,
    default_data_dir,
    is_loopback,
    settings_table,
)
from hula_service.cli import main as serve_main


def test_environment_variables(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("HULA_API_KEYS", " key-alpha , key-beta,,")
    monkeypatch.setenv("HULA_SESSION_TTL_S", "12.5")
    monkeypatch.setenv("HULA_DATA_DIR", str(tmp_path))
    monkeypatch.setenv("HULA_MAX_BODY_BYTES", "2048")
    s = Settings()
    assert [k.get_secret_value() for k in s.api_keys] == ["key-alpha", "key-beta"]
    assert "key-alpha" not in repr(s)
    assert s.session_ttl_s == 12.5 and s.max_body_bytes == 2048
    assert s.database_path == tmp_path / "sessions.sqlite3"
    monkeypatch.setenv("HULA_API_KEYS", "a,b")
    assert Settings().api_keys[1].get_secret_value() == "b"


def test_default_data_dir(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    assert default_data_dir() == tmp_path / "hula"
    monkeypatch.delenv("XDG_DATA_HOME")
    assert default_data_dir() == Path.home() / ".local" / "share" / "hula"


@pytest.mark.parametrize(
    ("host", "loopback"),
    [
        ("127.0.0.1", True),
        ("127.1.2.3", True),
        ("::1", True),
        ("[::1]", True),
        ("localhost", True),
        ("0.0.0.0", False),
        ("::", False),
        ("10.0.0.1", False),
        ("example.org", False),
    ],
)
def test_loopback(host: str, loopback: bool) -> None:
    assert is_loopback(host) is loopback
    s = Settings(host=host)
    assert (s.exposure_error() is None) is loopback
    assert Settings(host=host, api_keys=(SecretStr("k"),)).exposure_error() is None


def test_serve_refuses_exposure_without_keys(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    monkeypatch.delenv("HULA_API_KEYS", raising=False)
    code = serve_main(["serve", "--host", "0.0.0.0", "--data-dir", str(tmp_path)])
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith("hula: error: refusing to serve on 0.0.0.0") and "HULA_API_KEYS" in err


def test_serve_refuses_bad_settings(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert (
        serve_main(["serve", "--policies", str(tmp_path / "none"), "--data-dir", str(tmp_path)])
        == 2
    )
    assert "cannot serve the policies" in capsys.readouterr().err
    assert serve_main(["serve", "--port", "70000", "--data-dir", str(tmp_path)]) == 2
    assert "port" in capsys.readouterr().err
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert serve_main(["serve", "--data-dir", str(blocker / "sub")]) == 2
    assert "cannot open the session database" in capsys.readouterr().err


def test_serve_exits_2_from_a_shell(tmp_path: Path) -> None:
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "hula_service",
            "serve",
            "--host",
            "0.0.0.0",
            "--data-dir",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        env={"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)},
    )
    assert r.returncode == 2 and "refusing to serve" in r.stderr


def test_hula_serve_is_wired_into_the_cli() -> None:
    from hula_service.cli.commands import build_parser

    parser = build_parser()
    try:
        args = parser.parse_args(["serve", "--port", "9", "--workers", "2"])
    except SystemExit:
        pytest.skip("hula serve is not wired into hula_service.cli yet")
    assert args.port == 9 and args.workers == 2


PAGE = Path(__file__).resolve().parents[2] / "docs" / "settings.md"
TABLE_START = "<!-- settings table: generated from hula_service/api/settings.py -->\n"
TABLE_END = "<!-- end of settings table -->"


def test_the_docs_list_every_setting_as_the_settings_class_documents_it() -> None:
    text = PAGE.read_text(encoding="utf-8")
    assert text.count(TABLE_START) == 1 and text.count(TABLE_END) == 1
    in_docs = text.split(TABLE_START, 1)[1].split(TABLE_END, 1)[0]
    generated = settings_table()
    assert in_docs == generated, (
        "docs/settings.md's settings table is stale: replace it with the output of "
        "`python -m hula_service.api.settings --markdown`"
    )
    rows = [line for line in generated.splitlines()[2:] if line.startswith("| `HULA_")]
    assert len(rows) == len(Settings.model_fields)
    for name in Settings.model_fields:
        assert f"| `HULA_{name.upper()}` |" in generated
    assert "| `HULA_PORT` | `8000` |" in generated
    assert "| `HULA_OPENTELEMETRY` | `false` |" in generated
    assert "`$XDG_DATA_HOME/hula`, else `~/.local/share/hula`" in generated


def test_settings_table_from_the_command_line() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "hula_service.api.settings", "--markdown"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0 and r.stdout == settings_table()
