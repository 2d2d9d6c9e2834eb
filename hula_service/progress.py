"""Progress bars on stderr, shown only to a person at a terminal."""

from __future__ import annotations

import sys
from typing import Any

from tqdm import tqdm


def progress_bar(*, total: int, desc: str, enabled: bool = True, unit: str = "ep") -> tqdm[Any]:
    """A tqdm bar on stderr; silent when ``enabled`` is false or stderr is not a terminal."""
    return tqdm(
        total=total,
        desc=desc,
        unit=unit,
        file=sys.stderr,
        disable=not enabled or not sys.stderr.isatty(),
        dynamic_ncols=True,
        leave=False,
        unit_scale=True,
    )
