"""``hula reproduce``: every experiment of the paper, next to the paper's and the authors' numbers.

Plan (:mod:`.plan`) -> independent runs, cached in ``DIR/runs`` (:mod:`.runner`, executed by
:mod:`.worker` in a process pool or on Ray) -> aggregation over seeds (:mod:`.aggregate`) ->
``results.json``, figures (:mod:`.figures`) and ``report.md`` (:mod:`.report`). The MiniGrid
suite (:mod:`.minigrid_suite`) goes through the same runner: its plan (:mod:`.minigrid_plan`:
trainings and evaluations, keyed), work (:mod:`.minigrid_work`), aggregation
(:mod:`.minigrid_aggregate`) and report (:mod:`.minigrid_report`).

The names below load on first use, so that registering the CLI subcommand stays cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Reproduction": "hula_service.reproduce.core",
    "reproduce": "hula_service.reproduce.core",
    "ReproductionSettings": "hula_service.reproduce.plan",
    "Task": "hula_service.reproduce.plan",
    "build_tasks": "hula_service.reproduce.plan",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
