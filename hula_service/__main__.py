"""``python -m hula_service ...``: the ``hula`` command (``serve``, ``keys``, ``reproduce``...)."""

from __future__ import annotations

import sys

from hula_service.cli import main

if __name__ == "__main__":
    sys.exit(main())
