"""The ``hula`` command: each subcommand imports what it needs when it runs."""

from hula_service.cli.commands import main

__all__ = ["main"]
