"""``python -m hula_service.service serve ...`` (``keys new ...``, ``sessions purge ...``): the
same commands as ``hula serve`` (``hula keys new``, ``hula sessions purge``)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from hula_service.service.cli import add_keys_parser, add_serve_parser, add_sessions_parser

EXIT_USAGE = 2


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hula_service.service")
    sub = parser.add_subparsers(dest="command", required=True)
    add_serve_parser(sub)
    add_keys_parser(sub)
    add_sessions_parser(sub)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except ValueError as exc:
        print(f"hula: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
