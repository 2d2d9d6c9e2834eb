"""The experts' console's page and files (``GET /console``, ``/console/static/{name}``) through
an in-process client: served from the package, with their content types, nothing from another
host, no key needed to load them, and nothing but the listed files under ``/console/static``.
The page in a browser: tests/api/test_console_browser.py."""

from __future__ import annotations

import re
from collections.abc import Callable
from html.parser import HTMLParser

import httpx
import pytest
from fastapi.testclient import TestClient
from pydantic import SecretStr

from hula_service.api.routers.console import STATIC_TYPES

Make = Callable[..., TestClient]
KEY = "console-page-key"
EXTERNAL = re.compile(r"\b(?:https?|wss?|ftp):|(?:src|href|action)\s*=\s*[\"']?//|@import|url\(")
"""A URL of another host (or a scheme-relative one), an import or a ``url()`` of the CSS."""


class _Page(HTMLParser):
    """The tags and attributes of a page, in order."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, dict(attrs)))

    def find(self, tag: str, **attrs: str) -> list[dict[str, str | None]]:
        return [
            a
            for t, a in self.tags
            if t == tag and all(a.get(k.rstrip("_")) == v for k, v in attrs.items())
        ]


def _parse(html: str) -> _Page:
    page = _Page()
    page.feed(html)
    return page


def _assets(client: TestClient) -> tuple[httpx.Response, dict[str, httpx.Response]]:
    page = client.get("/console")
    assert page.status_code == 200, page.text
    parsed = _parse(page.text)
    urls = [a["src"] for a in parsed.find("script")] + [
        a["href"] for a in parsed.find("link", rel="stylesheet")
    ]
    return page, {str(url): client.get(str(url)) for url in urls}


def test_page_and_files_are_served_from_the_package(make: Make) -> None:
    client = make()
    page, assets = _assets(client)
    assert page.headers["content-type"] == "text/html; charset=utf-8"
    assert page.headers["cache-control"] == "no-store"
    assert len(assets) == 2
    for url, response in assets.items():
        assert url.startswith("/console/static/"), url
        assert response.status_code == 200, url
        name = url.removeprefix("/console/static/").partition("?")[0]
        assert response.headers["content-type"] == STATIC_TYPES[name]
        assert response.headers["x-content-type-options"] == "nosniff"
        assert response.content
    assert set(STATIC_TYPES) == {"console.js", "console.css"}


def test_nothing_comes_from_another_host(make: Make) -> None:
    client = make()
    page, assets = _assets(client)
    for where, text in {"/console": page.text, **{u: r.text for u, r in assets.items()}}.items():
        found = EXTERNAL.findall(text)
        assert not found, f"{where} names another host or resource: {found}"
    csp = page.headers["content-security-policy"]
    for directive in ("default-src 'none'", "script-src 'self'", "connect-src 'self'"):
        assert directive in csp
    assert "unsafe-inline" not in csp
    # No inline script or style, which the policy would block anyway.
    parsed = _parse(page.text)
    assert all(a.get("src") for a in parsed.find("script"))
    assert not [t for t, a in parsed.tags if t == "style" or "style" in a]


def test_page_is_accessible_by_construction(make: Make) -> None:
    """What axe-core checks in the browser test, checked here without a browser."""
    parsed = _parse(make().get("/console").text)
    assert parsed.find("html", lang="en")
    assert parsed.find("h1") and parsed.find("h2")
    assert parsed.find("main")
    assert parsed.find("p", id="status", role="status")[0]["aria-live"] == "polite"
    (key,) = parsed.find("input", id="api-key")
    assert key["type"] == "password"
    assert parsed.find("label", for_="api-key")
    # Without the script, the form is not sent anywhere (the CSP forbids it), nor by GET.
    assert parsed.find("form", id="login-form", method="post")
    ids = [a["id"] for _, a in parsed.tags if a.get("id")]
    assert len(ids) == len(set(ids))
    assert all(a.get("type") for a in parsed.find("button"))


def test_the_page_needs_no_key_but_the_api_does(make: Make) -> None:
    client = make(api_keys=(SecretStr(KEY),))
    page, assets = _assets(client)
    assert page.status_code == 200
    assert all(r.status_code == 200 for r in assets.values())
    assert client.get("/v1/policies").status_code == 401


@pytest.mark.parametrize(
    "name",
    [
        "nope.js",
        "console.html",
        "console.JS",
        "..%2Ftemplates%2Fconsole.html",
        "%2E%2E%2Fstatic%2Fconsole.js",
        "__init__.py",
    ],
)
def test_unknown_static_names_answer_404(make: Make, name: str) -> None:
    response = make().get(f"/console/static/{name}")
    assert response.status_code == 404
    assert response.headers["content-type"].startswith("application/problem+json")
    assert "console" in response.json()["detail"] or response.json()["code"] == "not_found"


def test_files_revalidate_by_etag(make: Make) -> None:
    client = make()
    first = client.get("/console/static/console.js")
    etag = first.headers["etag"]
    again = client.get("/console/static/console.js", headers={"If-None-Match": etag})
    assert again.status_code == 304 and not again.content
    assert first.headers["cache-control"] == "no-cache"
    # The page names each file with a digest of its content: a new file, a new URL.
    assert f"console.js?v={etag.strip(chr(34))[:12]}" in client.get("/console").text


def test_urls_follow_the_root_path(make: Make) -> None:
    app = make().app
    with TestClient(app, root_path="/hula") as client:
        html = client.get("/console").text
    parsed = _parse(html)
    assert parsed.find("body")[0]["data-api-root"] == "/hula/v1"
    (script,) = parsed.find("script")
    assert str(script["src"]).startswith("/hula/console/static/console.js?v=")


def test_console_is_not_in_the_schema(make: Make) -> None:
    paths = make().get("/openapi.json").json()["paths"]
    assert not [p for p in paths if p.startswith("/console")]


def test_without_keys_the_page_asks_for_none(make: Make) -> None:
    """No keys: the script connects at once (``data-auth="none"``), the sign-in form is hidden
    (shown only if the service answers 401 after all) and the page says why."""
    parsed = _parse(make().get("/console").text)
    assert parsed.find("body")[0]["data-auth"] == "none"
    assert "hidden" in parsed.find("section", id="login")[0]
    assert parsed.find("p", id="keyless-help")


def test_with_keys_the_page_asks_for_one(make: Make) -> None:
    parsed = _parse(make(api_keys=(SecretStr(KEY),)).get("/console").text)
    assert parsed.find("body")[0]["data-auth"] == "key"
    assert "hidden" not in parsed.find("section", id="login")[0]
    assert not parsed.find("p", id="keyless-help")
    assert parsed.find("input", id="api-key")
