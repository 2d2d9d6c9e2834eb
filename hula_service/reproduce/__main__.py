"""``python -m hula_service.reproduce``: the same as ``hula reproduce``."""

from __future__ import annotations

import sys

from hula_service.reproduce.cli import main

if __name__ == "__main__":
    sys.exit(main())
