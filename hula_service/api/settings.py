"""Service settings: every field can be set by an ``HULA_``-prefixed environment variable.

Each field's docstring is its documentation: ``python -m hula_service.api.settings
--markdown`` prints the table of every setting (name, default, meaning) that docs/settings.md
carries, and a test checks that the two agree.

The settings fail closed: an environment variable starting with ``HULA_`` that is neither a
setting nor one of :data:`NOT_SETTINGS` (the variables that other parts of the project read) is
a start-up error naming the nearest setting (``HULA_KEY_FILE``: did you mean
``HULA_KEYS_FILE``?), rather than a setting silently left at its default; so are a
``HULA_API_KEYS`` that is set but lists no key, and a ``HULA_KEYS_FILE`` that does not exist.
"""

from __future__ import annotations

import argparse
import difflib
import ipaddress
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal
from urllib.parse import urlsplit

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_core import PydanticUndefined
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from hula_service.api.security.keys import Keyring

DATABASE_FILE = "sessions.sqlite3"
ENV_PREFIX = "HULA_"
ROBOT_KEY_VARIABLE = "HULA_API_KEY"
NOT_SETTINGS: dict[str, str] = {
    ROBOT_KEY_VARIABLE: "the robot client's API key (hula-robot, clients/hula_client/robot.py); "
    "a service without keys refuses to start while it is set (exposure_error)",
    "HULA_TEST_DATABASE_URL": "the tests' PostgreSQL server (tests/conftest.py)",
    "HULA_TEST_ENOSPC_DIR": "the disk-full fault test's shim (tests/api/test_service_faults.py)",
    "HULA_TEST_ENOSPC_FLAG": "the disk-full fault test's shim (tests/api/test_service_faults.py)",
    "HULA_UPDATE_SCREENSHOT": "the console test rewrites docs/console.png "
    "(tests/api/test_console_browser.py)",
    "HULA_SETUP_FORCE": "scripts/setup.sh: make the virtual environment again",
    "HULA_REBUILD_BASE": "scripts/container/build_base.sh: build the stand-in base image again",
    "HULA_CHECK_IMAGE": "scripts/container_check.sh: the image to check",
    "HULA_CHECK_PORT": "scripts/container_check.sh: the port to check it on",
    "HULA_CHECK_KEEP_IMAGE": "scripts/container_check.sh: keep the built image",
    "HULA_CHECK_HEALTH_WAIT_S": "scripts/container_check.sh: how long to wait for /healthz",
    "HULA_CHECK_NO_BUILD": "scripts/container_check.sh: check the existing image",
}
"""The ``HULA_`` variables that are not settings, and what reads each: the service accepts
them in its environment (any other ``HULA_`` variable that is not a setting stops it)."""
WEB_SCHEMES = ("http", "https")


def default_data_dir() -> Path:
    """``$XDG_DATA_HOME/hula``, else ``~/.local/share/hula``."""
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "hula"


def is_loopback(host: str) -> bool:
    """Whether ``host`` only accepts connections from this machine."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def normal_origin(origin: str) -> str | None:
    """``scheme://host[:port]`` in lower case, or ``None`` where ``origin`` is no web origin
    (``null``, a path, another scheme)."""
    try:
        parts = urlsplit(origin.strip())
        _ = parts.port  # a port that is not a number raises
    except ValueError:
        return None
    if parts.scheme.lower() not in WEB_SCHEMES or not parts.netloc or parts.path not in ("", "/"):
        return None
    if parts.query or parts.fragment or "@" in parts.netloc:
        return None
    return f"{parts.scheme.lower()}://{parts.netloc.lower()}"


def check_origins(origins: Sequence[str]) -> tuple[str, ...]:
    """``origins`` in their normal form (raises ``ValueError`` naming one that is none)."""
    normal: list[str] = []
    for origin in origins:
        found = normal_origin(origin)
        if found is None:
            raise ValueError(
                f"{origin!r} is not a web origin: write scheme://host[:port], such as "
                "https://console.example.org (no path)"
            )
        normal.append(found)
    return tuple(dict.fromkeys(normal))


def setting_variables() -> tuple[str, ...]:
    """The variable of every setting: ``HULA_HOST``, ``HULA_PORT``, ..."""
    return tuple(ENV_PREFIX + name.upper() for name in Settings.model_fields)


def unknown_variables(environ: Mapping[str, str]) -> str | None:
    """Why the ``HULA_`` variables of ``environ`` that are neither settings nor
    :data:`NOT_SETTINGS` stop the service (each with the nearest setting), or ``None``."""
    known = setting_variables()
    unknown = sorted(
        name
        for name in environ
        if name.upper().startswith(ENV_PREFIX)
        and name.upper() not in known
        and name.upper() not in NOT_SETTINGS
    )
    if not unknown:
        return None
    said = []
    suffixes = {v[len(ENV_PREFIX) :]: v for v in known}  # HULA_ alike in all: compare the rest
    for name in unknown:
        near = difflib.get_close_matches(name.upper()[len(ENV_PREFIX) :], suffixes, n=1)
        said.append(f"{name} (did you mean {suffixes[near[0]]}?)" if near else name)
    which = (
        "is not a setting: fix or unset it"
        if len(said) == 1
        else "are not settings: fix or unset them"
    )
    return f"{', '.join(said)} {which} (python -m hula_service.api.settings lists the settings)"


class Settings(BaseSettings):
    """How the service runs. ``HULA_API_KEYS`` is a comma-separated list."""

    model_config = SettingsConfigDict(
        env_prefix=ENV_PREFIX, extra="ignore", frozen=True, use_attribute_docstrings=True
    )

    host: str = "127.0.0.1"
    """Address to listen on; a non-loopback one is refused without keys (`HULA_API_KEYS` or
    `HULA_KEYS_FILE`)."""
    port: Annotated[int, Field(ge=0, le=65535)] = 8000
    """Port to listen on (0-65535)."""
    workers: Annotated[int, Field(ge=1, le=64)] = 1
    """uvicorn worker processes (1-64); they share the session database."""
    policies_dir: Path | None = None
    """Directory of policy artifacts (or one artifact) to serve; unset serves the bundled
    policies (trap, shortcut, partial)."""
    policies_check_s: Annotated[float, Field(ge=0, le=3600, allow_inf_nan=False)] = 2.0
    """Seconds between each worker's looks at `HULA_POLICIES_DIR` (a few `stat` calls): a
    policy copied in is served once its files have stayed the same for one look, one changed is
    reloaded, one removed is no longer served (its sessions' steps answer 410
    `policy_removed`), with no restart; 0: only at start. Never for the bundled policies."""
    allow_unlearned: bool = False
    """Serve policies whose training did not learn (`hula train` listed why in their
    `policy.json`); off, the service refuses to start with one, unless its artifact allows it
    (`hula train --allow-unlearned`)."""
    data_dir: Path = Field(default_factory=default_data_dir)
    """Where the session database (`sessions.sqlite3`) lives."""
    database_url: SecretStr | None = None
    """A PostgreSQL database for the sessions (`postgresql://user:password@host:5432/db`;
    libpq's URL), which several service hosts may share; unset: SQLite in `HULA_DATA_DIR`. See
    the deployment page (several hosts with PostgreSQL)."""
    api_keys: Annotated[tuple[SecretStr, ...], NoDecode] = ()
    """Comma-separated keys accepted on /v1, sent as `Authorization: Bearer KEY` or
    `X-API-Key: KEY`, each a `robot` key named `key-1`, `key-2`, ... in order; with no keys
    here or in `HULA_KEYS_FILE`, no authentication (a single-user service), allowed on a
    loopback address only. Set but listing no key (empty, or only commas and blanks): the
    service refuses to start (unset it for no keys)."""
    keys_file: Path | None = None
    """A TOML or JSON file of named keys with roles (`robot`, `expert`, `admin`), each kept
    as the SHA-256 of the key (`hula keys new` makes one); expert keys may be scoped to
    tenants. One that does not exist stops the start; see the security page."""
    allowed_origins: Annotated[tuple[str, ...], NoDecode] = ()
    """Comma-separated web origins (`https://host[:port]`) whose pages may open step streams,
    besides the service's own: a WebSocket handshake with another `Origin` header answers 403
    `forbidden_origin` (one with no `Origin`, as robots send, is never refused)."""
    session_ttl_s: Annotated[float, Field(gt=0, le=31_536_000, allow_inf_nan=False)] = 3600.0
    """Seconds after which a session with no step, report or end expires (answers 410); at
    most 31536000 (a year)."""
    max_body_bytes: Annotated[int, Field(ge=1, le=67_108_864)] = 1_048_576
    """Largest request body in bytes (at most 67108864, 64 MiB); a larger one answers 413."""
    max_image_bytes: Annotated[int, Field(ge=1024, le=67_108_864)] = 2_097_152
    """Largest image of the scene a robot may attach to a help request (`PUT
    /v1/help-requests/{id}/image`, PNG or JPEG), in bytes (1024 to 67108864); a larger one
    answers 413 `image_too_large`. It replaces `HULA_MAX_BODY_BYTES` for that upload alone."""
    max_image_side: Annotated[int, Field(ge=1, le=65_535)] = 4096
    """Most pixels on each side of an attached image (its width and its height, as its PNG or
    JPEG header gives them; at most 65535); a larger one answers 422 `invalid_image`."""
    max_batch: Annotated[int, Field(ge=1, le=65_536)] = 1024
    """Most observations in one decide request (at most 65536). Parsing a batch holds the
    worker's other requests: up to about 10 ms for 1024 window observations, 50 ms for 4096."""
    db_busy_timeout_ms: Annotated[int, Field(ge=0, le=600_000)] = 5000
    """Milliseconds a database write waits for another process's to finish (at most 600000)."""
    db_min_free_bytes: Annotated[int, Field(ge=0, le=2**50)] = 32 * 1024 * 1024
    """Free bytes kept on the database's disk (at most 2**50): with less, writes answer 503 and
    `/readyz` is not ready (0: no limit)."""
    db_check_every_s: Annotated[float, Field(gt=0, le=60, allow_inf_nan=False)] = 1.0
    """Seconds between the background storage checks (file still there, free space, a write
    probe), which `/readyz` reports."""
    db_integrity_check_s: Annotated[float, Field(ge=0, le=86_400, allow_inf_nan=False)] = 60.0
    """Seconds between `PRAGMA quick_check` runs of the database (reads all of it; 0: never;
    at most 86400); a corrupted file answers 503 until restored."""
    log_level: Literal["debug", "info", "warning", "error"] = "info"
    """Least severe log level written (`debug`, `info`, `warning` or `error`); logs are JSON
    lines on stderr."""
    opentelemetry: bool = False
    """FastAPI's native OpenTelemetry traces, metrics and logs through the globally configured
    providers (`FASTAPI_OTEL_AUTO_CONFIGURE=true` and the `OTEL_*` variables configure them;
    needs `pip install fastapi[opentelemetry]`); on, it looks up the providers on every
    request."""
    public_metrics: bool = False
    """`/metrics` answers without a key even when there are keys (off: it needs an admin key,
    another role's answers 403; without keys it is open)."""
    public_docs: bool = True
    """`/docs` and `/openapi.json` answer without a key even when there are keys (off: they
    need a key, which a browser opening `/docs` does not send)."""
    max_open_sessions_per_key: Annotated[int, Field(ge=0, le=10_000_000)] = 1000
    """Most open (active, unexpired) sessions one key may have; one more answers 429
    `too_many_sessions` with `Retry-After` (0: no limit). See Limits."""
    max_steps_per_session: Annotated[int, Field(ge=0, le=2**62)] = 1_000_000
    """Most steps one session may take (a 50 Hz robot for 5.5 hours); one more answers 409
    `session_full` (0: no limit)."""
    rate_limit_per_s: Annotated[float, Field(ge=0, le=1_000_000, allow_inf_nan=False)] = 200.0
    """Requests a second each key may send that create, step, report to or end sessions, and
    decide requests; beyond it they answer 429 `rate_limited` with `Retry-After` (0: no
    limit). Reads are not limited; see the security page (limits)."""
    rate_limit_burst: Annotated[float, Field(ge=1, le=10_000_000, allow_inf_nan=False)] = 400.0
    """Requests a key may send at once above its rate (the token bucket's size)."""
    retention_days: Annotated[float, Field(ge=0, le=36_500, allow_inf_nan=False)] = 30.0
    """Days an ended or expired session (with its steps) is kept after its last change before
    it is deleted (0: kept forever)."""
    purge_every_s: Annotated[float, Field(gt=0, le=86_400, allow_inf_nan=False)] = 3600.0
    """Seconds between the background purges of sessions past `HULA_RETENTION_DAYS`."""
    long_poll_max_s: Annotated[float, Field(ge=0, le=30, allow_inf_nan=False)] = 30.0
    """Longest a long poll (`GET /v1/help-requests?wait=S`, a robot waiting for an expert's
    answer) holds its answer back; a longer `wait` is cut to it. Keep it below the idle
    timeout of any proxy in front."""
    timeout_keep_alive_s: Annotated[int, Field(ge=1, le=3600)] = 5
    """Seconds an idle keep-alive connection stays open after its last response."""
    timeout_request_s: Annotated[float, Field(ge=0, le=3600, allow_inf_nan=False)] = 15.0
    """Seconds a request may take to arrive whole (its line, headers and body), counted from
    its first byte or from the connection's opening; slower connections are closed (0: no
    limit). The time taken to answer is not counted (long polls, server-sent events), and a
    WebSocket stream, once its handshake is in, lives as long as its client."""
    max_header_bytes: Annotated[int, Field(ge=1024, le=1_048_576)] = 65_536
    """Largest request line and headers in bytes (with `HULA_HTTP=h11`; at most 1048576): a
    larger request answers 400 and its connection is closed."""
    http: Literal["h11", "httptools"] = "h11"
    """uvicorn's HTTP parser: `h11` caps headers at `HULA_MAX_HEADER_BYTES`; `httptools` has
    no cap but serves about 1.6 times the requests per second (only behind a proxy that caps
    headers, such as nginx)."""
    limit_concurrency: Annotated[int, Field(ge=0, le=1_000_000)] = 1024
    """Most connections and requests each worker takes at once; more answer 503 (0: no
    limit). Leave room for long-lived clients. Idle connections never fill it: a worker closes
    its longest-idle connection first."""
    max_connections_per_client: Annotated[int, Field(ge=0, le=1_000_000)] = 256
    """Most connections one client address holds open in each worker (0: no cap): one more
    closes the address's longest-idle connection (no request on its way in or in flight, not a
    step stream), or is refused (closed at once) where none is idle. Keep it under
    `HULA_LIMIT_CONCURRENCY`; behind a proxy every client has the proxy's address: set 0 there
    and cap at the proxy (`limit_conn`)."""

    @model_validator(mode="before")
    @classmethod
    def _no_unknown_variables(cls, data: Any) -> Any:
        refusal = unknown_variables(os.environ)
        if refusal is not None:
            raise ValueError(refusal)
        return data

    @field_validator("api_keys", mode="before")
    @classmethod
    def _split_keys(cls, value: Any) -> Any:
        given = isinstance(value, str)
        if given:
            value = value.split(",")
        if isinstance(value, list | tuple):
            keys = [v.get_secret_value() if isinstance(v, SecretStr) else v for v in value]
            found = tuple(k.strip() for k in keys if isinstance(k, str) and k.strip())
            if given and not found:
                raise ValueError(
                    "it is set but lists no key (it is empty, or only commas and blanks): "
                    "give the keys (HULA_API_KEYS=key1,key2), or unset it to serve without keys"
                )
            return found
        return value

    @field_validator("keys_file")
    @classmethod
    def _keys_file_exists(cls, value: Path | None) -> Path | None:
        if value is not None and not value.is_file():
            why = "is not a file" if value.exists() else "does not exist"
            raise ValueError(f"cannot read the keys file {value}: it {why}")
        return value

    @field_validator("allowed_origins", mode="before")
    @classmethod
    def _split_origins(cls, value: Any) -> Any:
        if isinstance(value, str):
            value = [v for v in value.split(",") if v.strip()]
        if isinstance(value, list | tuple):
            return check_origins([str(v) for v in value])
        return value

    @property
    def database_path(self) -> Path:
        return self.data_dir / DATABASE_FILE

    @field_validator("database_url")
    @classmethod
    def _postgresql_url(cls, value: SecretStr | None) -> SecretStr | None:
        if value is None or not value.get_secret_value():
            return None
        scheme = value.get_secret_value().split(":", 1)[0].lower()
        if scheme not in ("postgresql", "postgres"):
            raise ValueError(
                f"a database URL starts with postgresql:// (got {scheme}://...); unset it to "
                "keep the sessions in SQLite"
            )
        return value

    def exposure_error(self) -> str | None:
        """Why serving with these settings is refused, or ``None``: a non-loopback address
        without keys, or no keys while the robot client's ``HULA_API_KEY`` is set (the
        variable of the service's keys misspelled, most likely)."""
        keys = bool(self.api_keys) or self.keys_file is not None
        if not keys and ROBOT_KEY_VARIABLE in os.environ:
            return (
                f"refusing to serve without API keys while {ROBOT_KEY_VARIABLE} is set: that is "
                "the robot client's key (hula-robot); the service reads HULA_API_KEYS (did you "
                f"mean HULA_API_KEYS?) or HULA_KEYS_FILE; unset {ROBOT_KEY_VARIABLE} to serve "
                "without keys"
            )
        if keys or is_loopback(self.host):
            return None
        return (
            f"refusing to serve on {self.host}, which is not a loopback address, without API "
            "keys: set HULA_KEYS_FILE or HULA_API_KEYS=key1,key2, or serve on 127.0.0.1"
        )

    def keyring(self) -> Keyring:
        """The accepted keys (raises :class:`~hula_service.api.security.keys.KeysError`)."""
        return Keyring.build(self.api_keys, self.keys_file)


SHOWN_DEFAULTS = {"data_dir": "`$XDG_DATA_HOME/hula`, else `~/.local/share/hula`"}
"""How the table shows the defaults that are computed when the settings are read."""


def _shown_default(value: Any) -> str:
    if value is None or value == ():
        return "none"
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    return f"`{value}`"


def settings_table() -> str:
    """Every setting as a markdown table: variable, default, meaning (from the docstrings)."""
    lines = ["| setting | default | meaning |", "|---|---|---|"]
    for name, field in Settings.model_fields.items():
        if field.description is None:
            raise ValueError(f"setting {name} has no docstring to document it")
        if name in SHOWN_DEFAULTS:
            default = SHOWN_DEFAULTS[name]
        elif field.default is PydanticUndefined:
            raise ValueError(f"setting {name} has a computed default: add it to SHOWN_DEFAULTS")
        else:
            default = _shown_default(field.default)
        meaning = " ".join(field.description.split()).replace("|", "\\|")
        lines.append(f"| `{ENV_PREFIX}{name.upper()}` | {default} | {meaning} |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m hula_service.api.settings",
        description="Print the service's HULA_ settings.",
    )
    parser.add_argument(
        "--markdown",
        action="store_true",
        help="as the markdown table in docs/settings.md (the default)",
    )
    parser.parse_args(argv)
    sys.stdout.write(settings_table())
    return 0


if __name__ == "__main__":
    sys.exit(main())
