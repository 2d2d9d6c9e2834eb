"""A ``Box`` action space as data: its shape and finite bounds, the checks of a command against
them, and the map from the actor's squashed output in ``[-1, 1]`` to the bounds.

The one check of a continuous command: the policy's answers, the expert's reported action and a
help request's answer all go through :meth:`ActionBox.check`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hula_service.policies.policy import PolicyError

MAX_ACTION_SIZE = 1 << 12
"""Most numbers of a command."""


class ActionError(ValueError):
    """A command that is not finite numbers of the space's shape within its bounds; the message
    names the expected shape or the bound crossed."""


@dataclass(frozen=True)
class ActionBox:
    """A ``Box`` action space of any shape (flattened: :attr:`size` numbers), finite bounds."""

    shape: tuple[int, ...]
    low: NDArray[np.float64]
    """Lower bounds, flattened."""
    high: NDArray[np.float64]
    """Upper bounds, flattened."""
    safe: NDArray[np.float64]
    """What the robot holds while it waits for an expert: zero, clipped to the bounds."""

    @property
    def size(self) -> int:
        return int(self.low.size)

    @classmethod
    def of(cls, shape: tuple[int, ...], low: Any, high: Any, safe: Any | None = None) -> ActionBox:
        """Checked bounds (``PolicyError`` for infinite or crossed ones)."""
        if not all(isinstance(n, int) and n > 0 for n in shape):
            raise PolicyError(f"action shape must be positive sizes, got {list(shape)}")
        size = math.prod(shape)
        if size > MAX_ACTION_SIZE:
            raise PolicyError(f"an action of {size} numbers is more than {MAX_ACTION_SIZE}")
        lo = np.broadcast_to(np.asarray(low, dtype=np.float64), shape).ravel().copy()
        hi = np.broadcast_to(np.asarray(high, dtype=np.float64), shape).ravel().copy()
        if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
            raise PolicyError(
                "HULA for continuous actions needs finite action bounds (the actor's squashed "
                f"output is rescaled to them), got low {lo.tolist()} and high {hi.tolist()}"
            )
        if not (lo < hi).all():
            raise PolicyError(f"action bounds must have low < high, got {lo} and {hi}")
        base = np.zeros(size) if safe is None else np.asarray(safe, dtype=np.float64).ravel()
        if base.shape != (size,) or not np.isfinite(base).all():
            raise PolicyError(f"the safe action must be {size} finite numbers")
        return cls(tuple(shape), lo, hi, np.clip(base, lo, hi))

    @classmethod
    def from_gym(cls, space: Any) -> ActionBox:
        from gymnasium import spaces

        if not isinstance(space, spaces.Box):
            raise PolicyError(f"a continuous policy needs a Box action space, got {space}")
        return cls.of(tuple(int(n) for n in space.shape), space.low, space.high)

    def to_json(self) -> dict[str, Any]:
        return {
            "kind": "Box",
            "shape": list(self.shape),
            "low": self.low.tolist(),
            "high": self.high.tolist(),
            "safe": self.safe.tolist(),
        }

    @classmethod
    def from_json(cls, data: Any) -> ActionBox:
        if not isinstance(data, dict) or data.get("kind") != "Box":
            raise PolicyError("'action' must be an object with kind 'Box'")
        shape = data.get("shape")
        if not isinstance(shape, list) or len(shape) > 8:
            raise PolicyError("action.shape must list at most 8 sizes ([] for one number)")
        if any(not isinstance(n, int) or isinstance(n, bool) for n in shape):
            raise PolicyError(f"action.shape must hold integers, got {shape}")
        size = math.prod(shape)
        for key in ("low", "high"):
            value = data.get(key)
            if not isinstance(value, list) or len(value) != size:
                raise PolicyError(f"action.{key} must list {size} numbers")
            if any(not isinstance(v, int | float) or isinstance(v, bool) for v in value):
                raise PolicyError(f"action.{key} must hold numbers")
        return cls.of(tuple(shape), data["low"], data["high"], data.get("safe"))

    # --- commands --------------------------------------------------------------------------

    def check(self, value: Any, *, what: str = "action") -> NDArray[np.float64]:
        """``value`` as the flat float64 command, if it is :attr:`size` finite numbers (of the
        shape, or flat) within the bounds; :class:`ActionError` naming the shape or bound."""
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise ActionError(f"{what} must be {self._want()}") from None
        if arr.shape not in (self.shape, (self.size,)):
            raise ActionError(f"{what} must be {self._want()}, got shape {list(arr.shape)}")
        flat = arr.ravel()
        if not np.isfinite(flat).all():
            raise ActionError(f"{what} holds NaN or infinite numbers")
        for i in range(self.size):
            if flat[i] < self.low[i]:
                raise ActionError(f"{what}[{i}] = {flat[i]:g} is below its bound {self.low[i]:g}")
            if flat[i] > self.high[i]:
                raise ActionError(f"{what}[{i}] = {flat[i]:g} is above its bound {self.high[i]:g}")
        return flat

    def _want(self) -> str:
        shape = list(self.shape)
        if len(shape) == 1:
            return f"a list of {self.size} numbers"
        return f"{self.size} numbers of shape {shape}"

    def from_unit(self, u: NDArray[Any]) -> NDArray[np.float64]:
        """The actor's squashed output ``u`` in ``[-1, 1]`` (last axis) as commands."""
        out: NDArray[np.float64] = self.low + (np.asarray(u, np.float64) + 1.0) * 0.5 * (
            self.high - self.low
        )
        return np.clip(out, self.low, self.high)

    def to_unit(self, a: NDArray[Any]) -> NDArray[np.float64]:
        """Commands as the critics read them: mapped into ``[-1, 1]``."""
        out: NDArray[np.float64] = (np.asarray(a, np.float64) - self.low) / (
            self.high - self.low
        ) * 2.0 - 1.0
        return out
