"""What the store's operations need of a database connection: both backends' connections have it.

Every operation (:meth:`~hula_service.api.store.sessions.Store.step_op`, the help requests, the
rate buckets, retention) is written once against :class:`Connection`, in SQL that SQLite and
PostgreSQL both accept (``?`` placeholders, which the PostgreSQL adapter turns into ``%s``;
``ON CONFLICT``, ``RETURNING``, ``IS NOT DISTINCT FROM``, savepoints). A ``sqlite3.Connection``
is one as it is; :class:`hula_service.api.store.postgres.PgConnection` makes a psycopg
connection one.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol


class Cursor(Protocol):
    @property
    def rowcount(self) -> int: ...

    def fetchone(self) -> Any: ...

    def fetchall(self) -> list[Any]: ...


class Connection(Protocol):
    def execute(self, sql: str, parameters: Sequence[Any] = ..., /) -> Cursor: ...

    @property
    def in_transaction(self) -> bool: ...
