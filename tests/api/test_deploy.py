"""deploy/: the compose file (YAML syntax and pins only: no image registry is reachable here)
and the nginx config (nginx's own syntax check where nginx is installed)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"


def test_the_compose_file_parses_and_pins_its_images() -> None:
    yaml = pytest.importorskip("yaml")
    compose = yaml.safe_load((DEPLOY / "compose.yaml").read_text())
    services = compose["services"]
    assert {"postgres", "migrate", "hula-a", "hula-b", "nginx"} <= set(services)
    for name, service in services.items():
        image = service.get("image")
        if image is not None:  # a pinned tag, never latest
            tag = image.rsplit(":", 1)[-1]
            assert ":" in image and tag != "latest" and any(c.isdigit() for c in tag), name
    assert services["migrate"]["command"] == ["hula", "db", "upgrade"]
    for host in ("hula-a", "hula-b"):
        env = services[host]["environment"]
        assert env["HULA_DATABASE_URL"].startswith("postgresql://")


def test_the_nginx_config_retries_steps_on_the_other_host(tmp_path: Path) -> None:
    text = (DEPLOY / "nginx.conf").read_text()
    assert "proxy_next_upstream error timeout non_idempotent;" in text
    assert "server hula-a:8000" in text and "server hula-b:8000" in text
    nginx = shutil.which("nginx") or "/usr/sbin/nginx"
    if not Path(nginx).exists():
        pytest.skip("nginx is not installed: its syntax check is skipped")
    # nginx -t resolves the upstreams' names: check it with addresses instead.
    conf = text.replace("hula-a:8000", "127.0.0.1:1").replace("hula-b:8000", "127.0.0.1:2")
    conf = conf.replace("pid /tmp/hula-nginx.pid;", f"pid {tmp_path}/nginx.pid;")
    (tmp_path / "logs").mkdir()
    (tmp_path / "nginx.conf").write_text(conf)
    done = subprocess.run(
        [nginx, "-t", "-p", str(tmp_path), "-c", str(tmp_path / "nginx.conf")],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert done.returncode == 0, done.stderr
