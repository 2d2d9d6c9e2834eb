"""The experts' web console: ``GET /console`` and its script and stylesheet.

The page loads without a key; everything it does afterwards goes through the /v1 API. Where the
service has keys, the page asks for the expert's key, which the script keeps in memory only
(never in the URL, storage or a cookie); without keys (a single-user service on a loopback
address) it asks for none and connects at once.
It asks nothing of any other host: the template, the script and the stylesheet ship in the
package (``hula_service/api/console/``) and the Content-Security-Policy allows this origin only.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cache, lru_cache
from importlib.resources import files
from typing import Annotated

import jinja2
from fastapi import APIRouter, Path, Request, Response
from fastapi.responses import HTMLResponse

from hula_service import __version__
from hula_service.api.deps import service_of
from hula_service.api.errors import NotFound

router = APIRouter(include_in_schema=False)

CONSOLE_URL = "/console"
STATIC_URL = CONSOLE_URL + "/static"
STATIC_TYPES: dict[str, str] = {
    "console.js": "text/javascript; charset=utf-8",
    "console.css": "text/css; charset=utf-8",
}
"""The only files ``/console/static/{name}`` serves, with their content types: a fixed list, so
no name a caller sends can reach another file of the package."""
CSP = "; ".join(
    (
        "default-src 'none'",
        "script-src 'self'",
        "style-src 'self'",
        "connect-src 'self'",
        # The scene's images, fetched with the key and shown as blob: URLs (an <img> cannot
        # send an Authorization header).
        "img-src 'self' blob:",
        "base-uri 'none'",
        # No form is ever submitted: without the script, the key must not land in a URL.
        "form-action 'none'",
        "frame-ancestors 'none'",
    )
)
SECURITY_HEADERS: dict[str, str] = {
    "Content-Security-Policy": CSP,
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "X-Frame-Options": "DENY",
}
StaticName = Annotated[str, Path(description="One of the console's files")]


@dataclass(frozen=True)
class Asset:
    """A static file of the console: its bytes and an ETag from their digest."""

    body: bytes
    etag: str

    @property
    def version(self) -> str:
        """A short form of the digest, for the page's URLs (a new file, a new URL)."""
        return self.etag.strip('"')[:12]


def _template_source(name: str) -> str | None:
    """A template's text from the package: read through importlib, so it works from a wheel."""
    resource = files("hula_service.api").joinpath("console", "templates", name)
    return resource.read_text(encoding="utf-8") if resource.is_file() else None


@cache
def _environment() -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.FunctionLoader(_template_source),
        autoescape=True,
        undefined=jinja2.StrictUndefined,  # a missing variable is a bug, not an empty string
        trim_blocks=True,
        lstrip_blocks=True,
    )


@cache
def asset(name: str) -> Asset:
    """The file ``name`` of ``STATIC_TYPES``, read once from the package."""
    if name not in STATIC_TYPES:
        raise KeyError(name)
    body = files("hula_service.api").joinpath("console", "static", name).read_bytes()
    return Asset(body=body, etag=f'"{hashlib.sha256(body).hexdigest()}"')


@lru_cache(maxsize=8)  # one page per root path and keys or not, and a deployment has one
def render_console(root_path: str = "", *, keys: bool = True) -> str:
    """The console's HTML; ``root_path``: where the application is mounted (a proxy's prefix);
    ``keys``: whether the service has keys (the page asks for one), else it connects at once."""
    template = _environment().get_template("console.html")
    return template.render(
        version=__version__,
        keys=keys,
        api_root=root_path + "/v1",
        script_url=f"{root_path}{STATIC_URL}/console.js?v={asset('console.js').version}",
        style_url=f"{root_path}{STATIC_URL}/console.css?v={asset('console.css').version}",
    )


@router.get(CONSOLE_URL, response_class=HTMLResponse)
async def console_page(request: Request) -> HTMLResponse:
    """The console page; it needs no key (where the service has keys, the page asks for one)."""
    keys = bool(service_of(request).keyring)
    html = render_console(str(request.scope.get("root_path", "")), keys=keys)
    # no-store: nothing of a signed-in session should outlive it in the cache.
    headers = {**SECURITY_HEADERS, "Cache-Control": "no-store"}
    return HTMLResponse(html, headers=headers)


@router.get(STATIC_URL + "/{name}")
async def console_static(name: StaticName, request: Request) -> Response:
    """``console.js`` or ``console.css``; any other name answers 404."""
    if name not in STATIC_TYPES:
        raise NotFound(f"the console has no file named {name!r}")
    found = asset(name)
    # The page names each file with its digest, so a revalidation is all a new version needs.
    headers = {"ETag": found.etag, "Cache-Control": "no-cache", "X-Content-Type-Options": "nosniff"}
    if request.headers.get("if-none-match") == found.etag:
        return Response(status_code=304, headers=headers)
    return Response(found.body, media_type=STATIC_TYPES[name], headers=headers)
