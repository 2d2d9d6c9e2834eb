"""Checks of constructor arguments shared by the environments; each raises ``ValueError``."""

from __future__ import annotations

import math
from typing import Any, Literal, overload

import numpy as np


def is_int(value: object) -> bool:
    """Whether ``value`` is a Python or numpy integer (booleans are not)."""
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)


def is_number(value: object) -> bool:
    """Whether ``value`` is a finite Python or numpy number (booleans are not)."""
    return (
        isinstance(value, int | float | np.integer | np.floating)
        and not isinstance(value, bool | np.bool_)
        and math.isfinite(value)
    )


@overload
def check_budget(budget: Any, *, allow_none: Literal[False]) -> int: ...
@overload
def check_budget(budget: Any, *, allow_none: bool) -> int | None: ...
def check_budget(budget: Any, *, allow_none: bool) -> int | None:
    """``budget`` (expert calls an episode) as an int; ``None`` (unlimited) if ``allow_none``."""
    if budget is None and allow_none:
        return None
    if not is_int(budget) or budget < 0:
        accepted = "None (unlimited) or an integer >= 0" if allow_none else "an integer >= 0"
        raise ValueError(f"budget must be {accepted}, got {budget!r}")
    return int(budget)


def check_call_cost(call_cost: Any) -> float:
    """``call_cost`` (subtracted from the reward of each expert call) as a float."""
    if not is_number(call_cost):
        raise ValueError(f"call_cost must be a finite number, got {call_cost!r}")
    return float(call_cost)
