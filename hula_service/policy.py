"""Trained policies and their artifacts: ``policy.json`` (metadata) + ``weights.safetensors``.

No pickle anywhere: weights are plain tensors in safetensors, everything else is JSON, and
:func:`load_policy` validates both before anything is used.
"""

from __future__ import annotations

import json
import os
import tempfile
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from safetensors import SafetensorError
from safetensors.numpy import load_file, save_file

from hula_envs.cells import ACTION_NAMES
from hula_envs.world import World

FORMAT_VERSION = 1
POLICY_FILE = "policy.json"
WEIGHTS_FILE = "weights.safetensors"
CALL_ACTION = 4


class PolicyError(ValueError):
    """A policy artifact is missing, malformed or inconsistent."""


class Policy(ABC):
    """A trained agent: Q-values, return variance at the greedy action, and greedy actions.

    Every method takes one observation or a batch (a leading batch axis) and answers in kind.
    """

    kind: str

    def __init__(
        self,
        *,
        world: World,
        algo: str,
        settings: dict[str, Any],
        stats: dict[str, Any],
    ) -> None:
        self.world = world
        self.algo = algo
        self.settings = settings
        self.stats = stats

    @property
    def n_actions(self) -> int:
        return 5 if self.algo == "penalty" else 4

    @property
    def action_names(self) -> list[str]:
        return [*ACTION_NAMES, "call"][: self.n_actions]

    def observation_spec(self) -> dict[str, Any]:
        table = self.world.observation_table
        return {
            "kind": self.world.observation,
            "shape": list(self.world.observation_shape),
            "dtype": str(table.dtype),
            "low": float(table.min()),
            "high": float(table.max()),
        }

    # --- batch checking ---------------------------------------------------------------------

    def _batch(self, obs: Any) -> tuple[NDArray[Any], bool]:
        """Observations as a validated batch, and whether a single one was given."""
        try:
            arr = np.asarray(obs, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"observation must be an array of numbers: {exc}") from exc
        shape = self.world.observation_shape
        single = arr.shape == shape
        if single:
            arr = arr[None]
        if arr.shape[1:] != shape:
            raise ValueError(
                f"observation must have shape {list(shape)} (or [n, {', '.join(map(str, shape))}]"
                f" for a batch), got {list(arr.shape)}"
            )
        if not np.isfinite(arr).all():
            raise ValueError("observation contains NaN or infinite values")
        return arr, single

    # --- the answers ------------------------------------------------------------------------

    @abstractmethod
    def _q_and_var(self, batch: NDArray[Any]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Q-values ``(n, actions)`` and variance ``(n, actions)`` of a validated batch."""

    def q_values(self, obs: Any) -> NDArray[np.float64]:
        batch, single = self._batch(obs)
        q, _ = self._q_and_var(batch)
        return q[0] if single else q

    def act(self, obs: Any) -> Any:
        """The greedy action (for the penalty baseline 4 means: call the expert)."""
        batch, single = self._batch(obs)
        q, _ = self._q_and_var(batch)
        a = np.argmax(q, axis=1)
        return int(a[0]) if single else a

    def variance(self, obs: Any) -> Any:
        """Estimated return variance at the greedy action, clipped at 0."""
        batch, single = self._batch(obs)
        q, var = self._q_and_var(batch)
        v = np.maximum(var[np.arange(len(q)), np.argmax(q, axis=1)], 0.0)
        return float(v[0]) if single else v

    def decide(
        self, obs: Any
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
        """For a batch: greedy action, best move (0-3), variance and Q-values in one pass."""
        batch, _ = self._batch(obs)
        q, var = self._q_and_var(batch)
        greedy = np.argmax(q, axis=1)
        move = np.argmax(q[:, :4], axis=1)
        v = np.maximum(var[np.arange(len(q)), greedy], 0.0)
        return greedy, move, v, q

    def per_state(self) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
        """Greedy action, best move and variance for every state, through its observation."""
        greedy, move, var, _ = self.decide(self.world.observation_table)
        return greedy, move, var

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
            "world": self.world.spec(),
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


def _atomic_write(target: Path, write: Any) -> None:
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class TabularPolicy(Policy):
    """Q and M (or the variance, when learned directly) as ``(states, actions)`` tables."""

    kind = "tabular"

    def __init__(
        self,
        *,
        world: World,
        q: NDArray[np.float64],
        second: NDArray[np.float64],
        variance_kind: str,
        algo: str,
        settings: dict[str, Any],
        stats: dict[str, Any],
    ) -> None:
        super().__init__(world=world, algo=algo, settings=settings, stats=stats)
        if world.observation != "position":
            raise PolicyError("a tabular policy needs a fully observable world")
        expected = (world.n_states, self.n_actions)
        for name, table in (("q", q), ("second", second)):
            if table.shape != expected:
                raise PolicyError(
                    f"{name} table has shape {list(table.shape)}, expected {list(expected)}"
                )
            if not np.isfinite(table).all():
                raise PolicyError(f"{name} table contains NaN or infinite values")
        if variance_kind not in ("moment", "direct"):
            raise PolicyError(f"variance must be 'moment' or 'direct', got {variance_kind!r}")
        self.q = np.asarray(q, dtype=np.float64)
        self.second = np.asarray(second, dtype=np.float64)
        self.variance_kind = variance_kind
        var = self.second - self.q**2 if variance_kind == "moment" else self.second
        self._var = var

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
        return self.q[s], self._var[s]

    def tensors(self) -> dict[str, NDArray[Any]]:
        name = "m" if self.variance_kind == "moment" else "variance"
        return {"q": self.q, name: self.second}

    def metadata(self) -> dict[str, Any]:
        return {**super().metadata(), "variance": self.variance_kind}


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise PolicyError(f"{path.parent} is not a policy: {path.name} is missing") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PolicyError(f"cannot read {path}: {exc}") from exc
    if not isinstance(data, dict):
        raise PolicyError(f"{path} must hold a JSON object")
    return data


def _read_weights(path: Path) -> dict[str, NDArray[Any]]:
    if not path.is_file():
        raise PolicyError(f"{path.parent} is not a policy: {path.name} is missing")
    try:
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise PolicyError(f"cannot read {path}: {exc}") from exc
    for name, t in tensors.items():
        if np.issubdtype(t.dtype, np.floating) and not np.isfinite(t).all():
            raise PolicyError(f"{path.name}: tensor {name!r} contains NaN or infinite values")
    return tensors


def load_policy(path: str | Path) -> Policy:
    """Load and validate a policy directory; raises :class:`PolicyError` with the reason."""
    root = Path(path)
    if not root.is_dir():
        raise PolicyError(f"no policy directory at {root}")
    meta = _read_json(root / POLICY_FILE)
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise PolicyError(
            f"{root / POLICY_FILE}: format_version {version!r} is not supported "
            f"(expected {FORMAT_VERSION})"
        )
    for key in ("kind", "algorithm", "world", "settings", "training"):
        if key not in meta:
            raise PolicyError(f"{root / POLICY_FILE}: missing field {key!r}")
    try:
        world = World.from_spec(meta["world"])
    except (ValueError, TypeError) as exc:
        raise PolicyError(f"{root / POLICY_FILE}: invalid world spec: {exc}") from exc
    algo = meta["algorithm"]
    if algo not in ("hula", "penalty"):
        raise PolicyError(f"{root / POLICY_FILE}: unknown algorithm {algo!r}")
    obs_spec = meta.get("observation", {})
    if isinstance(obs_spec, dict) and obs_spec.get("shape") not in (
        None,
        list(world.observation_shape),
    ):
        raise PolicyError(
            f"{root / POLICY_FILE}: observation shape {obs_spec.get('shape')} does not match "
            f"the world's {list(world.observation_shape)}"
        )
    tensors = _read_weights(root / WEIGHTS_FILE)
    common = {"world": world, "algo": algo, "settings": meta["settings"], "stats": meta["training"]}
    kind = meta["kind"]
    if kind == "tabular":
        variance_kind = meta.get("variance", "moment")
        name = "m" if variance_kind == "moment" else "variance"
        if set(tensors) != {"q", name}:
            raise PolicyError(
                f"{root / WEIGHTS_FILE}: expected tensors ['q', {name!r}], got {sorted(tensors)}"
            )
        return TabularPolicy(
            q=tensors["q"].astype(np.float64),
            second=tensors[name].astype(np.float64),
            variance_kind=variance_kind,
            **common,
        )
    if kind == "dqn":
        from hula_service.dqn_policy import DQNPolicy

        policy: Policy = DQNPolicy.from_artifact(meta, tensors, **common)
        return policy
    raise PolicyError(f"{root / POLICY_FILE}: unknown policy kind {kind!r}")
