"""What the browser tests share: Debian's chromium, and a page that may reach 127.0.0.1 only.

They need ``chromium`` (``apt-get install -y chromium``) and the ``playwright`` package (dev
extra); Playwright's own browser download is not used; the accessibility checks need axe-core,
which ``npm`` installs into ``build/npm`` once. Where one is missing they are skipped, except
under ``CI=true``, where that is a failure.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn
from urllib.parse import urlsplit

import pytest

LOCAL_HOSTS = {"127.0.0.1"}
AXE = (
    Path(__file__).resolve().parents[2]
    / "build"
    / "npm"
    / "node_modules"
    / "axe-core"
    / "axe.min.js"
)


def unavailable(why: str) -> NoReturn:
    if os.environ.get("CI") == "true":
        pytest.fail(f"{why}: CI must run the browser tests")
    pytest.skip(why)


def find_chromium() -> str:
    path = shutil.which("chromium")
    if path is None:
        unavailable("no chromium on PATH (apt-get install -y chromium)")
    return path


def find_axe() -> Path:
    """axe-core's script, installed from the npm registry into build/npm (git-ignored) once."""
    if not AXE.is_file():
        npm = shutil.which("npm")
        if npm is None:
            unavailable("no npm on PATH to install axe-core")
        cmd = [npm, "install", "--no-audit", "--no-fund", "--prefix", str(AXE.parents[2])]
        done = subprocess.run(
            [*cmd, "axe-core@4"], capture_output=True, text=True, timeout=180, check=False
        )
        if done.returncode != 0 or not AXE.is_file():
            unavailable(f"npm could not install axe-core: {done.stderr[-2000:]}")
    return AXE


def only_local(refused: list[str]) -> Callable[[Any], None]:
    """A route handler that lets requests for 127.0.0.1 through and refuses (and notes) others."""

    def route(route: Any) -> None:
        if urlsplit(route.request.url).hostname in LOCAL_HOSTS:
            route.continue_()
        else:
            refused.append(route.request.url)
            route.abort()

    return route


def open_page(
    pw: Any,
    chromium_path: str,
    refused: list[str],
    errors: list[str],
    *,
    viewport: dict[str, int] | None = None,
    init_script: Path | None = None,
) -> tuple[Any, Any, Any]:
    """Headless chromium (``pw`` is a started Playwright), a context that may reach 127.0.0.1
    only (the others are noted in ``refused``) and a page whose script errors go to
    ``errors``: ``(browser, context, page)``. Close the browser when done."""
    browser = pw.chromium.launch(
        executable_path=chromium_path, headless=True, args=["--no-sandbox"]
    )
    context = browser.new_context(**({"viewport": viewport} if viewport else {}))
    context.route("**/*", only_local(refused))
    if init_script is not None:
        context.add_init_script(path=init_script)
    page = context.new_page()
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    return browser, context, page
