"""Trained policies and their artifacts: ``policy.json`` (metadata) + ``weights.safetensors``.

No pickle anywhere: weights are plain tensors in safetensors, everything else is JSON, and
:func:`load_policy` validates both before anything is used.
"""

from __future__ import annotations

import json
import math
import os
import stat
import tempfile
from abc import ABC, abstractmethod
from enum import StrEnum
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray
from safetensors import SafetensorError, safe_open
from safetensors.numpy import load as load_weights
from safetensors.numpy import save_file

from hula_envs.cells import ACTION_NAMES, CALL_ACTION
from hula_envs.world import N_MOVES, World

FORMAT_VERSION = 1
POLICY_FILE = "policy.json"
WEIGHTS_FILE = "weights.safetensors"


class Algo(StrEnum):
    """How a policy calls the expert, and so how many actions it has."""

    HULA = "hula"
    """Four moves; it asks where its variance is at or above a threshold."""
    PENALTY = "penalty"
    """The penalty baseline: a fifth action (:data:`CALL_ACTION`) calls the expert."""

    @property
    def n_actions(self) -> int:
        return N_MOVES + 1 if self is Algo.PENALTY else N_MOVES

    @property
    def action_names(self) -> list[str]:
        return [*ACTION_NAMES, "call"][: self.n_actions]


class Decisions(NamedTuple):
    """A batch's answers from :meth:`Policy.decide`."""

    greedy: NDArray[np.int64]
    """The greedy action (:data:`CALL_ACTION` for a penalty policy that calls)."""
    move: NDArray[np.int64]
    """The best of the four moves."""
    variance: NDArray[np.float64]
    """Estimated return variance at the greedy action, clipped at 0."""
    q: NDArray[np.float64]
    """Q-values ``(n, actions)``."""


class StateDecisions(NamedTuple):
    """:class:`Decisions` of every state of a world, through its observation."""

    greedy: NDArray[np.int64]
    move: NDArray[np.int64]
    variance: NDArray[np.float64]


def asks(
    algo: Algo | str,
    greedy: Any,
    variance: Any,
    threshold: float | None,
    *,
    call_action: int = CALL_ACTION,
) -> Any:
    """Where a policy asks the expert: a penalty policy where its greedy action is the call
    action (``call_action``: the grid worlds' 4 unless given); HULA where the variance is at or
    above ``threshold`` (never without one).

    The one calling rule: evaluation, reproduction, the service and the robot all use it.
    Takes numbers or arrays (and answers in kind).
    """
    if algo == Algo.PENALTY:
        return greedy == call_action
    if threshold is None:
        return np.zeros(np.shape(variance), dtype=np.bool_) if np.ndim(variance) else False
    return variance >= threshold


class ObservationError(ValueError):
    """Observations that are not finite numbers of a world's observation shape.

    The message is ``"observation " + detail``; :attr:`detail` alone reads after a field's name.
    """

    def __init__(self, detail: str) -> None:
        super().__init__(f"observation {detail}")
        self.detail = detail


def check_observations(
    obs: Any, world: World, *, batch: bool | None = None
) -> tuple[NDArray[np.float64], bool]:
    """Observations as a float64 batch ``(n, *shape)`` of ``world``, and whether one was given.

    ``batch``: ``True`` takes only a batch (``[]`` is an empty one), ``False`` only a single
    observation, ``None`` either. Raises :class:`ObservationError` (a ``ValueError``) naming the
    expected shape, or for NaN and infinite values. The one check of observations: every
    :class:`Policy` method and the service's decisions use it.
    """
    shape = world.observation_shape
    try:
        arr = np.asarray(obs, dtype=np.float64)
    except (TypeError, ValueError):
        raise ObservationError(f"must be a regular array of shape {_want(shape, batch)}") from None
    single = arr.shape == shape and not batch
    if single:
        arr = arr[None]
    elif batch and arr.shape == (0,):
        return np.zeros((0, *shape)), False
    if arr.shape[1:] != shape or (batch is False and not single):
        raise ObservationError(
            f"must have shape {_want(shape, batch)} for the {world.name!r} world, "
            f"got {list(arr.shape)}"
        )
    if not np.isfinite(arr).all():
        raise ObservationError("contains NaN or infinite values")
    return arr, single


def _want(shape: tuple[int, ...], batch: bool | None) -> str:
    """The shape :func:`check_observations` expected, as its messages write it."""
    one, many = str(list(shape)), f"[n, {', '.join(map(str, shape))}]"
    if batch is None:
        return f"{one} (or {many} for a batch)"
    return many if batch else one


class PolicyError(ValueError):
    """A policy artifact is missing, malformed or inconsistent."""


class PolicyBase(ABC):
    """A trained agent: Q-values, return variance at the greedy action, and greedy actions.

    Every method takes one observation or a batch (a leading batch axis) and answers in kind.
    :class:`Policy` is one of a grid world; ``EnvDQNPolicy`` (``policies/envpolicy.py``) one of
    any Gymnasium environment.
    """

    kind: str

    def __init__(
        self, *, algo: Algo | str, settings: dict[str, Any], stats: dict[str, Any]
    ) -> None:
        self.algo = Algo(algo)
        self.settings = settings
        self.stats = stats

    @property
    def n_actions(self) -> int:
        return self.algo.n_actions

    @property
    def n_moves(self) -> int:
        """Actions that are moves (the penalty baseline's call action is not)."""
        return N_MOVES

    @property
    def action_names(self) -> list[str]:
        return self.algo.action_names

    @property
    def call_action(self) -> int:
        """The penalty baseline's action that calls the expert."""
        return CALL_ACTION

    @property
    def name(self) -> str:
        """What the policy was trained on: a world's or an environment's name."""
        return ""

    @abstractmethod
    def observation_spec(self) -> dict[str, Any]:
        """The observations it takes, as data."""

    @abstractmethod
    def observations(
        self, obs: Any, *, batch: bool | None = None
    ) -> tuple[NDArray[np.float64], bool]:
        """Checked observations as the float64 batch the networks read, and whether one was
        given; :class:`ObservationError` naming the expected shape otherwise."""

    # --- the answers ------------------------------------------------------------------------

    @abstractmethod
    def _q_and_var(self, batch: NDArray[Any]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Q-values ``(n, actions)`` and variance ``(n, actions)`` of a validated batch."""

    def q_values(self, obs: Any) -> NDArray[np.float64]:
        batch, single = self.observations(obs)
        q, _ = self._q_and_var(batch)
        return q[0] if single else q

    def act(self, obs: Any) -> Any:
        """The greedy action (for the penalty baseline 4 means: call the expert)."""
        batch, single = self.observations(obs)
        q, _ = self._q_and_var(batch)
        a = np.argmax(q, axis=1)
        return int(a[0]) if single else a

    def variance(self, obs: Any) -> Any:
        """Estimated return variance at the greedy action, clipped at 0."""
        batch, single = self.observations(obs)
        q, var = self._q_and_var(batch)
        v = np.maximum(var[np.arange(len(q)), np.argmax(q, axis=1)], 0.0)
        return float(v[0]) if single else v

    def decide(self, obs: Any) -> Decisions:
        """For a batch: greedy action, best move, variance and Q-values in one pass."""
        return self.decide_checked(self.observations(obs)[0])

    def decide_checked(self, batch: NDArray[np.float64]) -> Decisions:
        """:meth:`decide` for a batch that :meth:`observations` gave (not checked again)."""
        q, var = self._q_and_var(batch)
        greedy = np.argmax(q, axis=1)
        move = np.argmax(q[:, : self.n_moves], axis=1)
        v = np.maximum(var[np.arange(len(q)), greedy], 0.0)
        return Decisions(greedy, move, v, q)

    # --- artifacts --------------------------------------------------------------------------

    @abstractmethod
    def tensors(self) -> dict[str, NDArray[Any]]:
        """The weights to store."""

    def metadata(self) -> dict[str, Any]:
        from hula_service import __version__

        return {
            "format_version": FORMAT_VERSION,
            "kind": self.kind,
            "algorithm": self.algo,
            "observation": self.observation_spec(),
            "actions": self.action_names,
            "settings": self.settings,
            "training": {**self.stats, "package_version": __version__},
        }

    def save(self, path: str | Path) -> Path:
        """Write the artifact directory (created if needed); files are replaced atomically."""
        out = Path(path)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise PolicyError(f"cannot create {out}: {exc}") from exc
        _atomic_write(out / WEIGHTS_FILE, lambda p: save_file(self.tensors(), p))
        text = json.dumps(self.metadata(), indent=2, sort_keys=True) + "\n"
        _atomic_write(out / POLICY_FILE, lambda p: Path(p).write_text(text, encoding="utf-8"))
        return out


class Policy(PolicyBase):
    """A policy of a grid :class:`World`, whose observations are the world's."""

    def __init__(
        self,
        *,
        world: World,
        algo: Algo | str,
        settings: dict[str, Any],
        stats: dict[str, Any],
    ) -> None:
        super().__init__(algo=algo, settings=settings, stats=stats)
        self.world = world

    @property
    def name(self) -> str:
        return self.world.name

    def observation_spec(self) -> dict[str, Any]:
        table = self.world.observation_table
        return {
            "kind": self.world.observation,
            "shape": list(self.world.observation_shape),
            "dtype": str(table.dtype),
            "low": float(table.min()),
            "high": float(table.max()),
        }

    def observations(
        self, obs: Any, *, batch: bool | None = None
    ) -> tuple[NDArray[np.float64], bool]:
        """:func:`check_observations` for this policy's world."""
        return check_observations(obs, self.world, batch=batch)

    def per_state(self) -> StateDecisions:
        """Greedy action, best move and variance for every state, through its observation."""
        greedy, move, var, _ = self.decide(self.world.observation_table)
        return StateDecisions(greedy, move, var)

    def metadata(self) -> dict[str, Any]:
        return {**super().metadata(), "world": self.world.spec()}


def _atomic_write(target: Path, write: Any) -> None:
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


VARIANCE_TABLES = {"moment": "m", "direct": "variance"}
"""A tabular policy's second table by its variance kind, named as in ``weights.safetensors``:
M (the return's second moment, the variance being M - Q²) or the variance, learned directly."""


class TabularPolicy(Policy):
    """Q and either M or the variance (learned directly) as ``(states, actions)`` tables.

    Give exactly one of ``m`` and ``variance``; :attr:`variance_kind` says which was learned.
    """

    kind = "tabular"

    def __init__(
        self,
        *,
        world: World,
        q: NDArray[np.float64],
        m: NDArray[np.float64] | None = None,
        variance: NDArray[np.float64] | None = None,
        algo: str,
        settings: dict[str, Any],
        stats: dict[str, Any],
    ) -> None:
        super().__init__(world=world, algo=algo, settings=settings, stats=stats)
        if world.observation != "position":
            raise PolicyError("a tabular policy needs a fully observable world")
        second = m if m is not None else variance
        if second is None or (m is not None and variance is not None):
            raise PolicyError("a tabular policy needs either an m or a variance table")
        self.variance_kind = "moment" if m is not None else "direct"
        expected = (world.n_states, self.n_actions)
        for name, table in (("q", q), (VARIANCE_TABLES[self.variance_kind], second)):
            if table.shape != expected:
                raise PolicyError(
                    f"{name} table has shape {list(table.shape)}, expected {list(expected)}"
                )
            if not np.isfinite(table).all():
                raise PolicyError(f"{name} table contains NaN or infinite values")
        self.q = np.asarray(q, dtype=np.float64)
        self.m = None if m is None else np.asarray(m, dtype=np.float64)
        """M, the second moment of the return, where it was learned (else ``None``)."""
        self.variance_table = (
            self.m - self.q**2 if self.m is not None else np.asarray(second, dtype=np.float64)
        )
        """The return's variance (M - Q², or as learned; not clipped at 0)."""

    def _states(self, batch: NDArray[Any]) -> NDArray[np.int64]:
        rows, cols = batch[:, 0], batch[:, 1]
        if not (np.equal(np.mod(batch, 1), 0).all()):
            raise ValueError("position observations must be whole numbers (row, col)")
        if (
            (rows < 0).any()
            or (rows >= self.world.rows).any()
            or (cols < 0).any()
            or (cols >= self.world.cols).any()
        ):
            raise ValueError(
                f"position is outside the {self.world.rows}x{self.world.cols} map "
                f"(row in 0..{self.world.rows - 1}, col in 0..{self.world.cols - 1})"
            )
        states: NDArray[np.int64] = (rows * self.world.cols + cols).astype(np.int64)
        return states

    def _q_and_var(self, batch: NDArray[Any]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        s = self._states(batch)
        return self.q[s], self.variance_table[s]

    def tensors(self) -> dict[str, NDArray[Any]]:
        second = self.m if self.m is not None else self.variance_table
        return {"q": self.q, VARIANCE_TABLES[self.variance_kind]: second}

    def metadata(self) -> dict[str, Any]:
        return {**super().metadata(), "variance": self.variance_kind}


# --- reading artifacts -----------------------------------------------------------------------

MAX_POLICY_JSON_BYTES = 1 << 20
"""Largest ``policy.json`` read (1 MiB; a trained policy's is a few kB)."""
MAX_WEIGHTS_HEADER_BYTES = 1 << 20
"""Room for the safetensors header on top of the declared tensors' bytes."""
MAX_PARAMETERS = 1 << 22
"""Most numbers in a policy's weights (a DQN's Q and M together; the bundled one has 13k)."""
MAX_WEIGHTS_BYTES = 8 + MAX_WEIGHTS_HEADER_BYTES + 8 * MAX_PARAMETERS
"""The largest weights file of any servable artifact (float64 weights)."""
MAX_WINDOW = 31
"""Widest window observation served (window worlds are trained with 5)."""
MAX_OBSERVATION_TABLE = 1 << 22
"""Most numbers in a world's table of every state's observation (cells x observation size)."""
FLOAT_DTYPES = ("F16", "F32", "F64")
"""The safetensors dtypes a weight may have."""


class UnreadableFile(PolicyError):
    """A file of an artifact cannot be opened, or is not a regular file."""

    def __init__(self, path: Path, reason: str, message: str | None = None) -> None:
        super().__init__(message or f"{path} {reason}")
        self.path = path
        self.reason = reason


class MissingFile(UnreadableFile):
    """A file of an artifact does not exist (a dangling symlink included)."""


def _kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISDIR, "a directory"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return "a special file"


def read_regular_file(path: Path, *, max_bytes: int) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``; :class:`PolicyError` otherwise.

    Opened without blocking (a FIFO cannot hang the caller) and checked with ``fstat`` before
    anything is read: a FIFO, a device (a symlink to ``/dev/zero``), a socket or a directory is
    refused, and so is a file over the limit. Every refusal names the file.
    """
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        reason = "is a symlink to a missing file" if path.is_symlink() else "is missing"
        raise MissingFile(path, reason) from None
    except OSError as exc:
        raise UnreadableFile(path, f"cannot be opened: {exc.strerror or exc}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise UnreadableFile(path, f"is {_kind(info.st_mode)}, not a regular file")
        if info.st_size > max_bytes:
            raise PolicyError(f"{path} is {info.st_size} bytes, more than the {max_bytes} allowed")
        chunks: list[bytes] = []
        size = 0
        while True:
            chunk = os.read(fd, min(1 << 20, max_bytes + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
            if size > max_bytes:
                raise PolicyError(f"{path}: grew past the {max_bytes} bytes allowed while read")
        return b"".join(chunks)
    except OSError as exc:
        raise PolicyError(f"cannot read {path}: {exc.strerror or exc}") from None
    finally:
        os.close(fd)


def parse_json(path: Path, raw: bytes) -> dict[str, Any]:
    try:
        data = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise PolicyError(f"cannot read {path}: {exc}") from None
    if not isinstance(data, dict):
        raise PolicyError(f"{path} must hold a JSON object")
    return data


def _map_cells(map_text: str) -> int:
    """An upper bound of a map's cells, from its text (before the world is built)."""
    rows = [line.rstrip("\r \t") for line in map_text.split("\n")]
    while rows and not rows[0]:
        rows.pop(0)
    while rows and not rows[-1]:
        rows.pop()
    return len(rows) * max((len(r) for r in rows), default=0)


def check_world_size(spec: Any) -> None:
    """Refuse a window or map whose observation table is too large, before it is built."""
    if not isinstance(spec, dict):
        raise PolicyError("the world spec must be a JSON object")
    observation, window = spec.get("observation", "position"), spec.get("window", 5)
    size = 2
    if observation == "window" and isinstance(window, int) and not isinstance(window, bool):
        if window > MAX_WINDOW:
            raise PolicyError(f"world.window {window} is wider than the {MAX_WINDOW} supported")
        size = window * window
    text = spec.get("map_text")
    if isinstance(text, str):
        numbers = _map_cells(text) * size
        if numbers > MAX_OBSERVATION_TABLE:
            raise PolicyError(
                f"the world's observations take {numbers} numbers (cells x observation size), "
                f"more than the {MAX_OBSERVATION_TABLE} supported"
            )


def read_weights(path: Path, shapes: dict[str, tuple[int, ...]]) -> tuple[dict[str, Any], bytes]:
    """The tensors of ``weights.safetensors``, exactly those named in ``shapes``, and its bytes.

    The file's size is capped by the declared shapes, and the header's names, dtypes and
    shapes are checked (``safe_open``) before any tensor is read. Errors name the file.
    """
    numbers = sum(math.prod(s) for s in shapes.values())
    raw = read_regular_file(path, max_bytes=8 + MAX_WEIGHTS_HEADER_BYTES + 8 * numbers)
    try:
        with safe_open(str(path), framework="numpy") as f:
            names = set(f.keys())
            if names != set(shapes):
                raise PolicyError(
                    f"{path}: the weights do not match the architecture in {POLICY_FILE}: "
                    f"expected tensors {sorted(shapes)}, got {sorted(names)}"
                )
            for name, want in shapes.items():
                part = f.get_slice(name)
                dtype, shape = part.get_dtype(), tuple(part.get_shape())
                if dtype not in FLOAT_DTYPES:
                    raise PolicyError(
                        f"{path}: tensor {name!r} is {dtype}, expected one of {list(FLOAT_DTYPES)}"
                    )
                if shape != want:
                    raise PolicyError(
                        f"{path}: tensor {name!r} has shape {list(shape)}, expected {list(want)}"
                    )
        tensors = load_weights(raw)  # the bytes read (and digested), not the file again
    except PolicyError:
        raise
    except (SafetensorError, OSError, ValueError) as exc:
        raise PolicyError(f"cannot read {path}: {exc}") from None
    for name, want in shapes.items():
        t = tensors.get(name)
        if t is None or t.shape != want:  # the file changed since its header was checked
            raise PolicyError(f"{path}: changed while it was read")
        if not np.isfinite(t).all():
            raise PolicyError(f"{path}: tensor {name!r} contains NaN or infinite values")
    return tensors, raw
