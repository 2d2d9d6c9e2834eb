"""The store the settings choose: :func:`open_store`."""

from __future__ import annotations

from hula_service.api.security.limits import OFF, Limits
from hula_service.api.settings import Settings
from hula_service.api.store.sessions import Store
from hula_service.api.store.sqlite import SqliteStore


def open_store(settings: Settings, *, limits: Limits = OFF, check_free_space: bool = True) -> Store:
    """PostgreSQL at ``HULA_DATABASE_URL``, else SQLite in ``HULA_DATA_DIR`` (not opened yet:
    :meth:`~hula_service.api.store.connections.Transactions.initialize` does)."""
    if settings.database_url is not None:
        # psycopg only where it is used
        from hula_service.api.store.postgres import PgSessionStore

        return PgSessionStore(
            settings.database_url.get_secret_value(),
            busy_timeout_ms=settings.db_busy_timeout_ms,
            limits=limits,
        )
    return SqliteStore(
        settings.database_path,
        busy_timeout_ms=settings.db_busy_timeout_ms,
        min_free_bytes=settings.db_min_free_bytes if check_free_space else 0,
        limits=limits,
    )
