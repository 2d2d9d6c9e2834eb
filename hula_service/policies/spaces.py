"""Observation spaces as data, and observations checked and flattened against them in numpy.

:class:`ObservationSpace` is what ``policy.json`` stores of a Gymnasium space (``Box``,
``Discrete``, ``MultiDiscrete`` or ``Dict`` of those) and flattens observations as
``gymnasium.spaces.flatten`` does (``Box`` raveled, ``Discrete`` one-hot, ``MultiDiscrete``
one one-hot per entry, ``Dict`` its members in order), without gymnasium or the env's package,
so that a served policy checks what a robot sends: shape, whole numbers where the space holds
integers, and bounds.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hula_service.policies.policy import ObservationError, PolicyError

MAX_FLAT = 1 << 20
"""Most numbers in a flattened observation."""
MAX_MEMBERS = 64
"""Most members of a ``Dict`` space."""
INT_DTYPES = {"int8", "int16", "int32", "int64", "uint8", "uint16", "uint32", "uint64"}
DTYPES = INT_DTYPES | {"float16", "float32", "float64", "bool"}


def _bound(value: Any, shape: tuple[int, ...]) -> Any:
    """A bound as stored: one number when uniform, else nested lists (``inf`` as strings)."""
    arr = np.broadcast_to(np.asarray(value, dtype=np.float64), shape)
    if arr.size and (arr == arr.flat[0]).all():
        return _num(float(arr.flat[0]))
    return [_num(float(x)) for x in arr.ravel()]


def _num(x: float) -> Any:
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return int(x) if x.is_integer() and abs(x) < 2**53 else x


def _read_bound(value: Any, shape: tuple[int, ...], where: str) -> NDArray[np.float64]:
    def one(x: Any) -> float:
        if x in ("inf", "-inf"):
            return float(x)
        if isinstance(x, bool) or not isinstance(x, int | float):
            raise PolicyError(f"{where} must hold numbers, 'inf' or '-inf', got {x!r}")
        try:
            value = float(x)
        except OverflowError:  # a JSON integer of hundreds of digits
            raise PolicyError(f"{where} holds a number too large for a float") from None
        if not math.isfinite(value):
            raise PolicyError(f"{where} must hold numbers, 'inf' or '-inf', got {x!r}")
        return value

    if isinstance(value, list):
        if len(value) != math.prod(shape):
            raise PolicyError(f"{where} must hold {math.prod(shape)} numbers, got {len(value)}")
        return np.array([one(x) for x in value], dtype=np.float64).reshape(shape)
    return np.full(shape, one(value), dtype=np.float64)


def _shape(value: Any, where: str) -> tuple[int, ...]:
    if not isinstance(value, list) or len(value) > 8:
        raise PolicyError(f"{where} must be a list of at most 8 sizes")
    if any(not isinstance(s, int) or isinstance(s, bool) or s < 1 for s in value):
        raise PolicyError(f"{where} must hold positive integers, got {value!r}")
    if math.prod(value) > MAX_FLAT:
        raise PolicyError(f"{where} {value} holds more than {MAX_FLAT} numbers")
    return tuple(value)


@dataclass(frozen=True)
class ObservationSpace:
    """One space: ``type`` is ``Box``, ``Discrete``, ``MultiDiscrete`` or ``Dict``."""

    type: str
    shape: tuple[int, ...] = ()
    """The shape of one observation (``()`` for ``Discrete``; ``Dict`` has none)."""
    dtype: str = "float32"
    low: NDArray[np.float64] | None = None
    """Box: lowest values; Discrete/MultiDiscrete: ``start``."""
    high: NDArray[np.float64] | None = None
    """Box: highest values; Discrete/MultiDiscrete: ``start + n - 1``."""
    members: tuple[tuple[str, ObservationSpace], ...] = ()
    """Dict: the member spaces, in Gymnasium's (flattening) order."""

    # --- from gymnasium and to/from JSON -----------------------------------------------------

    @classmethod
    def from_gym(cls, space: Any) -> ObservationSpace:
        """The data of a Gymnasium space (its attributes only: no import of gymnasium here)."""
        kind = type(space).__name__
        if kind == "Box":
            shape = tuple(int(s) for s in space.shape)
            low = np.asarray(space.low, dtype=np.float64)
            high = np.asarray(space.high, dtype=np.float64)
            return cls("Box", shape, str(space.dtype), low, high)
        if kind == "Discrete":
            first = float(space.start)
            return cls(
                "Discrete", (), str(space.dtype), np.array(first), np.array(first + space.n - 1)
            )
        if kind == "MultiDiscrete":
            start = np.asarray(space.start, dtype=np.float64)
            nvec = np.asarray(space.nvec, dtype=np.float64)
            shape = tuple(int(s) for s in nvec.shape)
            return cls("MultiDiscrete", shape, str(space.dtype), start, start + nvec - 1)
        if kind == "Dict":
            members = tuple((str(k), cls.from_gym(v)) for k, v in space.spaces.items())
            return cls("Dict", (), "float64", members=members)
        raise ValueError(
            f"observation spaces must be Box, Discrete, MultiDiscrete or Dict of them, got {kind}"
        )

    def to_json(self) -> dict[str, Any]:
        if self.type == "Dict":
            return {"type": "Dict", "spaces": [[k, s.to_json()] for k, s in self.members]}
        out: dict[str, Any] = {"type": self.type, "shape": list(self.shape), "dtype": self.dtype}
        if self.low is not None and self.high is not None:
            out["low"], out["high"] = _bound(self.low, self.shape), _bound(self.high, self.shape)
        return out

    @classmethod
    def from_json(
        cls, data: Any, where: str = "observation_space", depth: int = 0
    ) -> ObservationSpace:
        """Read :meth:`to_json`'s object; :class:`PolicyError` naming the field otherwise."""
        if not isinstance(data, Mapping):
            raise PolicyError(f"{where} must be a JSON object")
        kind = data.get("type")
        if kind == "Dict":
            raw = data.get("spaces")
            if depth > 4 or not isinstance(raw, list) or not 0 < len(raw) <= MAX_MEMBERS:
                raise PolicyError(
                    f"{where}.spaces must list 1 to {MAX_MEMBERS} [name, space] pairs"
                )
            members = []
            for i, pair in enumerate(raw):
                if not (isinstance(pair, list) and len(pair) == 2 and isinstance(pair[0], str)):
                    raise PolicyError(f"{where}.spaces[{i}] must be [name, space]")
                members.append((pair[0], cls.from_json(pair[1], f"{where}.{pair[0]}", depth + 1)))
            space = cls("Dict", members=tuple(members))
        elif kind in ("Box", "Discrete", "MultiDiscrete"):
            shape = _shape(data.get("shape"), f"{where}.shape")
            if kind == "Discrete" and shape:
                raise PolicyError(f"{where}.shape of a Discrete space must be []")
            dtype = data.get("dtype")
            if dtype not in DTYPES:
                raise PolicyError(f"{where}.dtype must be one of {sorted(DTYPES)}, got {dtype!r}")
            low = _read_bound(data.get("low"), shape, f"{where}.low")
            high = _read_bound(data.get("high"), shape, f"{where}.high")
            if (low > high).any():
                raise PolicyError(f"{where}: low is above high")
            if kind != "Box" and not (
                np.isfinite(high - low).all() and (high - low < MAX_FLAT).all()
            ):
                raise PolicyError(f"{where}: a {kind} space must have fewer than {MAX_FLAT} values")
            if kind != "Box" and not (
                np.all(low == np.round(low)) and np.all(high == np.round(high))
            ):
                raise PolicyError(f"{where}: a {kind} space's low and high must be whole numbers")
            space = cls(kind, shape, dtype, low, high)
        else:
            raise PolicyError(
                f"{where}.type must be Box, Discrete, MultiDiscrete or Dict, got {kind!r}"
            )
        if space.flat_size > MAX_FLAT:
            raise PolicyError(f"{where} flattens to more than {MAX_FLAT} numbers")
        return space

    # --- sizes --------------------------------------------------------------------------------

    @property
    def flat_size(self) -> int:
        """Numbers in a flattened observation (``gymnasium.spaces.flatdim``)."""
        if self.type == "Dict":
            return sum(s.flat_size for _, s in self.members)
        if self.type == "Box":
            return math.prod(self.shape)
        if self.low is None or self.high is None:
            return 0
        return int(np.sum(self.high - self.low + 1))

    @property
    def numbers(self) -> int:
        """Numbers in one observation as sent (before flattening)."""
        if self.type == "Dict":
            return sum(s.numbers for _, s in self.members)
        return math.prod(self.shape)

    @property
    def integral(self) -> bool:
        return self.type != "Box" or self.dtype in INT_DTYPES or self.dtype == "bool"

    # --- checking and flattening ------------------------------------------------------------

    def flatten(self, obs: Any, *, batch: bool | None = None) -> tuple[NDArray[np.float64], bool]:
        """Observations as a float64 batch ``(n, flat_size)``, and whether one was given.

        ``batch`` as :func:`~hula_service.policies.policy.check_observations` takes it.
        Raises :class:`ObservationError` naming the expected shape, a value that is not a whole
        number where the space holds integers, or one out of bounds.
        """
        if self.type == "Dict":
            return self._flatten_dict(obs, batch)
        arr = self._array(obs, batch)
        single = arr.shape == self.shape and not batch
        if single:
            arr = arr[None]
        elif batch and arr.shape == (0,):
            return np.zeros((0, self.flat_size)), False
        if arr.shape[1:] != self.shape or (batch is False and not single):
            raise ObservationError(f"must have shape {self.want(batch)}, got {list(arr.shape)}")
        self._check_values(arr)
        return self._flat(arr), single

    def _array(self, obs: Any, batch: bool | None) -> NDArray[np.float64]:
        if isinstance(obs, bool) or (isinstance(obs, list | tuple) and _has_bool(obs)):
            raise ObservationError(f"must hold numbers of shape {self.want(batch)}, not booleans")
        try:
            return np.asarray(obs, dtype=np.float64)
        except (TypeError, ValueError):
            raise ObservationError(f"must be a regular array of shape {self.want(batch)}") from None

    def _check_values(self, arr: NDArray[np.float64]) -> None:
        if np.isnan(arr).any():
            raise ObservationError("contains NaN values")
        if self.integral:
            bad = np.flatnonzero(arr != np.round(arr))
            if bad.size:
                raise ObservationError(
                    f"holds whole numbers ({self.dtype}), got {arr.flat[bad[0]]:g}"
                )
        if self.low is not None and self.high is not None:
            low, high = np.broadcast_to(self.low, arr.shape), np.broadcast_to(self.high, arr.shape)
            out = np.flatnonzero((arr < low) | (arr > high))
            if out.size:
                i = out[0]
                raise ObservationError(
                    f"value {arr.flat[i]:g} is outside [{low.flat[i]:g}, {high.flat[i]:g}]"
                )
        if self.type == "Box" and not np.isfinite(arr).all():
            raise ObservationError("contains infinite values")

    def _flat(self, arr: NDArray[np.float64]) -> NDArray[np.float64]:
        n = len(arr)
        if self.type == "Box":
            return arr.reshape(n, -1)
        low = np.broadcast_to(self.low, self.shape).ravel()  # type: ignore[arg-type]
        size = np.broadcast_to(self.high, self.shape).ravel() - low + 1  # type: ignore[arg-type]
        offsets = np.concatenate([[0], np.cumsum(size)[:-1]]).astype(np.int64)
        idx = (arr.reshape(n, -1) - low).astype(np.int64) + offsets
        out = np.zeros((n, int(size.sum())))
        np.put_along_axis(out, idx, 1.0, axis=1)
        return out

    def _flatten_dict(self, obs: Any, batch: bool | None) -> tuple[NDArray[np.float64], bool]:
        names = [k for k, _ in self.members]
        single = isinstance(obs, Mapping) and not batch
        items = [obs] if single else obs
        if not isinstance(items, list | tuple) or (batch is False and not single):
            raise ObservationError(f"must be an object with the fields {names}")
        parts = []
        for j, item in enumerate(items):
            if not isinstance(item, Mapping) or set(item) != set(names):
                got = sorted(item) if isinstance(item, Mapping) else type(item).__name__
                at = "" if single else f"[{j}]"
                raise ObservationError(f"{at} must be an object with the fields {names}, got {got}")
            row = []
            for k, space in self.members:
                try:
                    row.append(space.flatten(item[k], batch=False)[0])
                except ObservationError as exc:
                    raise ObservationError(f"field {k!r} {exc.detail}") from None
            parts.append(np.concatenate(row, axis=1))
        if not parts:
            return np.zeros((0, self.flat_size)), False
        return np.concatenate(parts), single

    def want(self, batch: bool | None) -> str:
        """The shape expected, as messages write it."""
        one = str(list(self.shape))
        many = f"[n, {', '.join(map(str, self.shape))}]" if self.shape else "[n]"
        if batch is None:
            return f"{one} (or {many} for a batch)"
        return many if batch else one


def _has_bool(obs: Any) -> bool:
    """Whether nested lists hold a boolean (numpy would read ``true`` as 1)."""
    stack = [obs]
    while stack:
        x = stack.pop()
        if isinstance(x, bool):
            return True
        if isinstance(x, list | tuple):
            stack.extend(x)
    return False
