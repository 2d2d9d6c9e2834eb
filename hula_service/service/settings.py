"""Service settings: every field can be set by an ``HULA_``-prefixed environment variable.

- ``HULA_HOST`` (``127.0.0.1``): address to listen on; a non-loopback one needs API keys.
- ``HULA_PORT`` (``8000``), ``HULA_WORKERS`` (``1``): uvicorn's port and worker processes.
- ``HULA_POLICIES_DIR``: policy artifacts to serve (default: the bundled ones).
- ``HULA_DATA_DIR``: where ``sessions.sqlite3`` lives, ``$XDG_DATA_HOME/hula`` if that is set,
  else ``~/.local/share/hula``.
- ``HULA_API_KEYS``: comma-separated keys for /v1 (none: no authentication).
- ``HULA_SESSION_TTL_S`` (``3600``): idle seconds after which a session expires.
- ``HULA_MAX_BODY_BYTES`` (``1048576``), ``HULA_MAX_BATCH`` (``4096`` observations).
- ``HULA_DB_BUSY_TIMEOUT_MS`` (``5000``): how long a write waits for another process's.
- ``HULA_LOG_LEVEL`` (``info``).
- ``HULA_OPENTELEMETRY`` (``false``): FastAPI's native OpenTelemetry traces, metrics and logs,
  through the globally configured providers (``FASTAPI_OTEL_AUTO_CONFIGURE=true`` and the
  ``OTEL_*`` variables configure them; needs ``pip install fastapi[opentelemetry]``).
"""

from __future__ import annotations

import ipaddress
import os
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

DATABASE_FILE = "sessions.sqlite3"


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


class Settings(BaseSettings):
    """How the service runs. ``HULA_API_KEYS`` is a comma-separated list."""

    model_config = SettingsConfigDict(env_prefix="HULA_", extra="ignore", frozen=True)

    host: str = "127.0.0.1"
    port: Annotated[int, Field(ge=0, le=65535)] = 8000
    workers: Annotated[int, Field(ge=1, le=64)] = 1
    policies_dir: Path | None = None
    """Directory of policy artifacts (or one artifact); ``None`` serves the bundled policies."""
    data_dir: Path = Field(default_factory=default_data_dir)
    """Where the session database lives."""
    api_keys: Annotated[tuple[SecretStr, ...], NoDecode] = ()
    """Keys accepted on /v1; none means no authentication (allowed on loopback only)."""
    session_ttl_s: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 3600.0
    """A session with no step, report or end for this long expires."""
    max_body_bytes: Annotated[int, Field(ge=1)] = 1_048_576
    max_batch: Annotated[int, Field(ge=1)] = 4096
    """Most observations in one decide request."""
    db_busy_timeout_ms: Annotated[int, Field(ge=0)] = 5000
    log_level: Literal["debug", "info", "warning", "error"] = "info"
    opentelemetry: bool = False
    """FastAPI's native OpenTelemetry (on, it looks up the providers on every request)."""

    @field_validator("api_keys", mode="before")
    @classmethod
    def _split_keys(cls, value: Any) -> Any:
        if isinstance(value, str):
            value = value.split(",")
        if isinstance(value, list | tuple):
            keys = [v.get_secret_value() if isinstance(v, SecretStr) else v for v in value]
            return tuple(k.strip() for k in keys if isinstance(k, str) and k.strip())
        return value

    @property
    def database_path(self) -> Path:
        return self.data_dir / DATABASE_FILE

    def exposure_error(self) -> str | None:
        """Why serving with these settings is refused, or ``None``."""
        if self.api_keys or is_loopback(self.host):
            return None
        return (
            f"refusing to serve on {self.host}, which is not a loopback address, without API "
            "keys: set HULA_API_KEYS=key1,key2 or serve on 127.0.0.1"
        )
