"""The session store, in parts (each module's docstring says more):

- :mod:`~hula_service.api.store.schema`: the tables and the one ordered list of migrations,
  each statement in SQLite's and PostgreSQL's SQL side by side.
- :mod:`~hula_service.api.store.connections`: transactions and group commit (a savepoint per
  operation), the same for both backends.
- :mod:`~hula_service.api.store.health`: what a storage error means (503 and its
  ``Retry-After``), readiness, and the background check's thread.
- :mod:`~hula_service.api.store.rows` and :mod:`~hula_service.api.store.sessions`: the session
  operations (create, step, the expert's report, end), written once, rows read by name.
- :mod:`~hula_service.api.store.sqlite` and :mod:`~hula_service.api.store.postgres`: the two
  backends (connections, schema, storage check; SQLite's rescue of a lost file).
- :mod:`~hula_service.api.store.factory`: :func:`~hula_service.api.store.factory.open_store`
  picks the backend from the settings.
- :mod:`~hula_service.api.store.writer`: the event loop's face of the store (group commits at
  the end of a turn, a writer thread, reader threads).

This package's own ``__init__`` imports nothing: the modules the store needs (the limits, the
problems) import :mod:`~hula_service.api.store.health` themselves.
"""
