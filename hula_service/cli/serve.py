"""``hula serve``: run the service with uvicorn (``--workers N`` for several processes),
``hula keys new``: a fresh API key and its keys-file entry, and ``hula sessions purge``: delete
the ended and expired sessions past the retention.

Wire them into ``hula_service.cli.build_parser`` with ``add_serve_parser(sub)``,
``add_keys_parser(sub)`` and ``add_sessions_parser(sub)``. Options override the ``HULA_``
environment variables; the workers read their settings from those variables.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import tempfile
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

from hula_service.cli.argtypes import non_negative_float, whole

if TYPE_CHECKING:
    from hula_service.api.settings import Settings
    from hula_service.api.store.sessions import Store as SessionStore

APP_FACTORY = "hula_service.api.app:app_from_env"
WS_PROTOCOL = "websockets-sansio"
"""uvicorn's WebSocket implementation (``ws``): since uvicorn 0.35, and what its ``auto``
picks since 0.50; named, so that it does not depend on which packages are installed."""


class ServeError(ValueError):
    """A setting or start-up problem, reported as one line with exit status 2."""


def add_serve_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``serve`` command to an ``add_subparsers()`` object."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "serve",
        help="run the HULA web service",
        description="Serve policies over HTTP. Unset options come from HULA_* environment "
        "variables (HULA_API_KEYS, HULA_DATA_DIR, HULA_SESSION_TTL_S, ...), then defaults.",
    )
    p.add_argument("--host", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=whole(0), metavar="N", help="port (default 8000)")
    p.add_argument("--policies", metavar="DIR", help="policy artifacts to serve (default: bundled)")
    p.add_argument(
        "--allow-unlearned",
        action="store_true",
        default=None,  # unset: HULA_ALLOW_UNLEARNED decides
        help="serve policies whose training did not learn (default HULA_ALLOW_UNLEARNED, off: "
        "refuse to start with one, unless trained with hula train --allow-unlearned)",
    )
    p.add_argument("--workers", type=whole(1), metavar="N", help="worker processes (default 1)")
    p.add_argument(
        "--data-dir",
        metavar="DIR",
        help="where the session database lives (default $XDG_DATA_HOME/hula, else "
        "~/.local/share/hula)",
    )
    p.add_argument(
        "--log-level",
        choices=["debug", "info", "warning", "error"],
        help="the service's and uvicorn's log level (default HULA_LOG_LEVEL, else info)",
    )
    p.set_defaults(func=cmd_serve)
    return p


def load_settings(args: argparse.Namespace) -> Settings:
    """The settings, with those of ``args`` (any of serve's options it has) over HULA_*."""
    from pydantic import ValidationError

    from hula_service.api.settings import Settings

    options = {
        "host": "host",
        "port": "port",
        "policies_dir": "policies",
        "allow_unlearned": "allow_unlearned",
        "workers": "workers",
        "data_dir": "data_dir",
        "log_level": "log_level",
    }
    given = {name: getattr(args, option, None) for name, option in options.items()}
    try:
        return Settings(**{k: v for k, v in given.items() if v is not None})
    except ValidationError as exc:
        raise ServeError(settings_error(exc)) from None


def settings_error(exc: Exception) -> str:
    """A settings error as one line: the setting (its variable) and why; a refusal of the
    settings as a whole (an unknown ``HULA_`` variable, say) says why alone."""
    from pydantic import ValidationError

    if not isinstance(exc, ValidationError) or not exc.errors():
        return " ".join(str(exc).split())
    first = exc.errors()[0]
    why = str(first["msg"])
    if first["type"] == "value_error":  # pydantic's prefix says nothing to a reader
        why = why.removeprefix("Value error, ")
    name = ".".join(map(str, first["loc"]))
    if not name:
        return why
    return f"setting {name} (HULA_{name.upper()}): {why}"


def _export(settings: Settings) -> None:
    """Hand the resolved settings to the worker processes through the environment."""
    os.environ["HULA_HOST"] = settings.host
    os.environ["HULA_PORT"] = str(settings.port)
    os.environ["HULA_WORKERS"] = str(settings.workers)
    os.environ["HULA_DATA_DIR"] = str(settings.data_dir.resolve())
    os.environ["HULA_LOG_LEVEL"] = settings.log_level
    if settings.keys_file is not None:
        os.environ["HULA_KEYS_FILE"] = str(settings.keys_file.resolve())
    if settings.policies_dir is not None:
        os.environ["HULA_POLICIES_DIR"] = str(settings.policies_dir.resolve())
    os.environ["HULA_ALLOW_UNLEARNED"] = "true" if settings.allow_unlearned else "false"


def check(settings: Settings) -> None:
    """Refuse what would fail in every worker: exposure without keys, a bad keys file, bad
    policies, no database."""
    refusal = settings.exposure_error()
    if refusal is not None:
        raise ServeError(refusal)
    from hula_service.api.registry import load_registry
    from hula_service.api.security.keys import KeysError
    from hula_service.policies.policy import PolicyError

    try:
        settings.keyring()
    except KeysError as exc:
        raise ServeError(str(exc)) from None

    try:
        load_registry(settings.policies_dir, allow_unlearned=settings.allow_unlearned)
    except PolicyError as exc:
        raise ServeError(f"cannot serve the policies: {exc}") from None
    with open_database(settings, "open"):
        pass


def bind_address(host: str) -> str:
    """The address uvicorn binds: an IPv6 one without the brackets of a URL (``[::1]``)."""
    if host.startswith("[") and host.endswith("]"):
        return host[1:-1]
    return host


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from hula_service.api.http.deadlines import LOOP
    from hula_service.api.http.logs import logging_config
    from hula_service.api.metrics import MULTIPROC_ENV
    from hula_service.cli.ports import check_port_free

    settings = load_settings(args)
    check(settings)
    check_port_free(bind_address(settings.host), settings.port)  # uvicorn would only log it
    _export(settings)
    metrics_dir = None
    if settings.workers > 1 and not os.environ.get(MULTIPROC_ENV):
        metrics_dir = tempfile.mkdtemp(prefix="hula-metrics-")
        os.environ[MULTIPROC_ENV] = metrics_dir
    # uvicorn handles SIGTERM (a graceful stop), then sends it again to the handler it found:
    # the default one, so that the process ends by the signal, as a supervisor expects.
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        uvicorn.run(
            APP_FACTORY,
            factory=True,
            host=bind_address(settings.host),
            port=settings.port,
            workers=settings.workers,
            log_config=logging_config(settings.log_level),
            access_log=False,
            timeout_graceful_shutdown=5,
            # h11 by default: only h11 caps the request line and headers (httptools reads a
            # 50 MB header whole).
            http=settings.http,
            # uvloop's event loop, whose servers give each request a deadline to arrive whole
            # (api/http/deadlines.py: uvicorn has no header-read timeout of its own)
            loop=LOOP,
            h11_max_incomplete_event_size=settings.max_header_bytes,
            proxy_headers=False,  # app_from_env applies them, inside the deadline middleware
            timeout_keep_alive=settings.timeout_keep_alive_s,
            limit_concurrency=settings.limit_concurrency or None,
            # Step streams (api/routers/stream.py): websockets' Sans-I/O protocol (uvicorn's
            # current one; its legacy "websockets" warns UvicornDeprecationWarning at every
            # start), a message no larger than a request's body, and no per-message deflate: a
            # step is a few hundred bytes, and zlib on each cost a stream a fifth to a quarter
            # of its steps/s (measured A/B).
            ws=WS_PROTOCOL,
            ws_per_message_deflate=False,
            ws_max_size=settings.max_body_bytes,
        )
    finally:
        if metrics_dir is not None:
            shutil.rmtree(metrics_dir, ignore_errors=True)
    return 0


def add_group(
    subparsers: Any, name: str, *, about: str, description: str
) -> tuple[argparse.ArgumentParser, Any]:
    """Add the command ``name``, whose subcommands (one of them required, its name in
    ``args.<name>_command``) go in the ``add_subparsers()`` object returned with it."""
    p: argparse.ArgumentParser = subparsers.add_parser(name, help=about, description=description)
    return p, p.add_subparsers(dest=f"{name}_command", required=True)


def add_keys_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``keys`` command (``keys new``) to an ``add_subparsers()`` object."""
    p, sub = add_group(
        subparsers,
        "keys",
        about="make API keys for the service",
        description="Make API keys. The service keeps only each key's SHA-256, in the keys "
        "file named by HULA_KEYS_FILE.",
    )
    new = sub.add_parser(
        "new",
        help="print a fresh random key and its keys-file entry",
        description="Print a fresh random key (give it to the robot or person; it is not "
        "stored anywhere) and the TOML entry to add to the keys file.",
    )
    new.add_argument("--name", required=True, help="the key's name, in logs and metrics")
    new.add_argument(
        "--role",
        required=True,
        choices=["robot", "expert", "admin"],
        help="robot: its own sessions; expert: answers help requests of every session (of "
        "its tenants' robot keys, with --tenants); admin: everything",
    )
    new.add_argument(
        "--tenant",
        metavar="NAME",
        help="a robot key's tenant: the experts scoped to it answer its help requests",
    )
    new.add_argument(
        "--tenants",
        metavar="A,B",
        help="scope an expert key to these tenants (comma-separated): it sees and answers "
        "only their robot keys' sessions and help requests (default: every tenant's)",
    )
    new.add_argument(
        "--json", action="store_true", help="print the key and entry as one JSON object"
    )
    new.set_defaults(func=cmd_keys_new)
    return p


def cmd_keys_new(args: argparse.Namespace) -> int:
    import json
    import sys

    from hula_service.api.security.keys import (
        check_name,
        check_role,
        entry_fields,
        entry_toml,
        new_token,
    )

    name, role = check_name(args.name), check_role(args.role)
    tenant = getattr(args, "tenant", None)
    given = getattr(args, "tenants", None)
    tenants = None if given is None else [t.strip() for t in given.split(",") if t.strip()]
    token = new_token()
    entry = entry_fields(name, role, token, tenant=tenant, tenants=tenants)  # checked
    if args.json:
        sys.stdout.write(json.dumps({"key": token, "entry": entry}) + "\n")
        return 0
    sys.stdout.write(
        f"key: {token}\n"
        "(shown once: give it to whoever uses it; the service keeps only its SHA-256)\n\n"
        "add to the keys file (HULA_KEYS_FILE, TOML):\n\n"
        f"{entry_toml(name, role, token, tenant=tenant, tenants=tenants)}"
    )
    return 0


def add_sessions_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``sessions`` command (``sessions purge``) to an ``add_subparsers()`` object."""
    p, sub = add_group(
        subparsers,
        "sessions",
        about="manage the session database",
        description="Manage the session database of the service (it may be running).",
    )
    purge = sub.add_parser(
        "purge",
        help="delete ended and expired sessions older than the retention",
        description="Delete the ended and expired sessions (with their steps) last changed "
        "more than N days ago, in small transactions, and print how many were deleted. Safe "
        "while the service runs.",
    )
    purge.add_argument(
        "--older-than-days",
        type=non_negative_float,
        metavar="N",
        help="days kept (default HULA_RETENTION_DAYS, 30); 0 deletes every ended or expired "
        "session",
    )
    purge.add_argument(
        "--data-dir",
        metavar="DIR",
        help="where the session database lives (default HULA_DATA_DIR, else $XDG_DATA_HOME/hula)",
    )
    purge.set_defaults(func=cmd_sessions_purge)
    return p


def cmd_sessions_purge(args: argparse.Namespace) -> int:
    import sys

    from hula_service.api.retention import purge

    settings = load_settings(args)
    days = settings.retention_days if args.older_than_days is None else args.older_than_days
    if settings.database_url is None and not settings.database_path.exists():
        raise ServeError(f"no session database at {settings.database_path}")
    with open_database(settings, "purge") as store:
        deleted = purge(store, older_than_days=days)
    sys.stdout.write(
        f"deleted {deleted} ended or expired sessions last changed over {days:g} days ago "
        f"from {store.where}\n"
    )
    return 0


@contextlib.contextmanager
def open_database(
    settings: Settings, doing: str, *, upgrade: bool = True
) -> Iterator[SessionStore]:
    """The settings' session store, its schema upgraded (unless not ``upgrade``); its errors
    as :class:`ServeError` ("cannot ``doing`` the session database ...")."""
    from hula_service.api.errors import Unavailable
    from hula_service.api.store.factory import open_store
    from hula_service.api.store.schema import SchemaError

    store = open_store(settings, check_free_space=False)
    failed: tuple[type[Exception], ...] = (OSError, *store.db_errors)
    try:
        if upgrade:
            store.initialize()
        yield store
    except SchemaError as exc:
        raise ServeError(str(exc)) from None
    except failed as exc:
        raise ServeError(f"cannot {doing} the session database {store.where}: {exc}") from None
    except Unavailable as exc:
        raise ServeError(
            f"cannot {doing} the session database {store.where}: {exc.detail}"
        ) from None
    finally:
        store.close()
