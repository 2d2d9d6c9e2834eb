"""/docs in a real browser: headless chromium renders Swagger UI from a live ``hula serve`` with
every request to another host refused, so the page works without internet access.

Needs Debian's ``chromium`` (``apt-get install -y chromium``) and the ``playwright`` package
(dev extra); Playwright's own browser download is not used. Skipped where chromium is missing,
except under ``CI=true``, where that is a failure.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import httpx
import pytest

from tests.support.browser import open_page, unavailable
from tests.support.live_server import LiveServer

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]  # a server and a browser
KEY = "docs-browser-test-key-0123"


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    data = tmp_path_factory.mktemp("docs-browser")
    with LiveServer(data_dir=Path(data), env={"HULA_API_KEYS": KEY}) as s:
        yield s


def test_swagger_ui_renders_offline(chromium_path: str, server: LiveServer) -> None:
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        unavailable("the playwright package is not installed (pip install -e '.[dev]')")
    schema = httpx.get(server.url + "/openapi.json", timeout=10).json()
    operations = sum(len(item) for item in schema["paths"].values())
    refused: list[str] = []
    errors: list[str] = []

    with sync_playwright() as pw:
        browser, _, page = open_page(pw, chromium_path, refused, errors)
        try:
            responses: list[Any] = []
            page.on("response", responses.append)
            page.goto(server.url + "/docs", wait_until="load")
            page.wait_for_selector(".opblock", timeout=30_000)
            title = page.locator(".info .title").inner_text()
            shown = page.locator(".opblock").count()
            # Try one operation from the page: GET /healthz, through the live server.
            health = page.locator(".opblock-get", has_text="/healthz").first
            health.locator(".opblock-summary").click()
            page.get_by_role("button", name="Try it out").click()
            page.get_by_role("button", name="Execute").click()
            page.wait_for_selector(
                ".live-responses-table .response .response-col_status", timeout=30_000
            )
            status = page.locator(
                ".live-responses-table .response .response-col_status"
            ).first.inner_text()
        finally:
            browser.close()
    assert "HULA service" in title
    assert shown == operations, (shown, operations)
    assert status.strip() == "200"
    assert not refused, f"the docs asked other hosts for {refused}"
    assert not errors, errors
    loaded = {urlsplit(r.url).path: r.status for r in responses}
    assert loaded.get("/docs/static/swagger-ui-bundle.js") == 200
    assert loaded.get("/docs/static/swagger-ui.css") == 200
    assert loaded.get("/openapi.json") == 200
