"""``hula db``: the session database's schema (``hula db upgrade``, ``hula db version``)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from hula_service.cli.serve import add_group

ABOUT = "the session database's schema"
"""What ``hula --help`` says ``hula db`` is for."""
DESCRIPTION = (
    "The session database of HULA_DATABASE_URL (PostgreSQL), else of HULA_DATA_DIR (SQLite). "
    "The service also upgrades it as it starts."
)
"""``hula db --help``'s description."""
COMMANDS = (
    ("upgrade", "create the schema, or upgrade it to this release's version"),
    ("version", "print the schema's version and this release's"),
)
"""``hula db``'s subcommands, and what each does."""
DATA_DIR_HELP = "where the SQLite database lives (default HULA_DATA_DIR)"


def add_db_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``db`` command to an ``add_subparsers()`` object."""
    p, sub = add_group(subparsers, "db", about=ABOUT, description=DESCRIPTION)
    for name, about in COMMANDS:
        cmd = sub.add_parser(name, help=about, description=about[0].upper() + about[1:] + ".")
        cmd.add_argument("--data-dir", metavar="DIR", help=DATA_DIR_HELP)
        cmd.set_defaults(func=cmd_db)
    return p


def cmd_db(args: argparse.Namespace) -> int:
    from hula_service.api.store.schema import SCHEMA_VERSION
    from hula_service.cli.serve import load_settings, open_database

    upgrade = args.db_command == "upgrade"
    with open_database(load_settings(args), args.db_command, upgrade=False) as store:
        before = store.schema_version()
        if not upgrade:
            sys.stdout.write(
                f"{store.where}: schema version {before}; this release's {SCHEMA_VERSION}\n"
            )
            return 0
        store.initialize()
        after = store.schema_version()
    done = f" (was {before})" if before != after else " (up to date)"
    sys.stdout.write(f"{store.where}: schema version {after}{done}\n")
    return 0
