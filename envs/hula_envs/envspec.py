"""How to rebuild any Gymnasium environment with a ``Discrete`` or ``Box`` action space: an
:class:`EnvSpec`.

A spec is data (JSON in ``policy.json``): a registered id or an entry point, its kwargs, the
wrappers applied in order, the episode limit, and the unreliability of the actions, applied last
with :mod:`hula_envs.wrappers`: for a ``Discrete`` action space an action subset and a slip
probability (``ActionSubset``, then ``SlipWrapper``, outermost); for a ``Box`` one the
probability that an action is replaced and the scale of Gaussian noise (``ActuatorNoise``,
outermost).

Reading a spec imports nothing. :meth:`EnvSpec.make_env` and :meth:`EnvSpec.make_vec` import the
modules it names (the entry point's, each wrapper's): call them only on a spec you trust, as you
would run its code.
"""

from __future__ import annotations

import importlib
import json
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

TARGET = re.compile(r"^[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*:[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*$")
"""``module.path:Name`` (``Name`` may be dotted: an attribute of an attribute)."""
ENV_ID = re.compile(r"^[\w.:/-]{1,200}$")
MAX_WRAPPERS = 32
MAX_ACTIONS = 1 << 16


class EnvSpecError(ValueError):
    """An env spec that is malformed; the message says which field and why."""


def _json_value(value: Any, where: str, depth: int = 0) -> Any:
    """``value`` if it is plain JSON data (finite numbers, strings, lists, string-keyed dicts)."""
    if depth > 16:
        raise EnvSpecError(f"{where} is nested too deep")
    if value is None or isinstance(value, bool | str | int):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise EnvSpecError(f"{where} holds a non-finite number")
        return value
    if isinstance(value, list | tuple):
        return [_json_value(v, where, depth + 1) for v in value]
    if isinstance(value, Mapping):
        if not all(isinstance(k, str) for k in value):
            raise EnvSpecError(f"{where} must have string keys")
        return {k: _json_value(v, where, depth + 1) for k, v in value.items()}
    raise EnvSpecError(f"{where} must be JSON data, got a {type(value).__name__}")


def _kwargs(value: Any, where: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise EnvSpecError(f"{where} must be an object of keyword arguments")
    out: dict[str, Any] = _json_value(value, where)
    return out


def _target(value: Any, where: str) -> str:
    if not isinstance(value, str) or not TARGET.match(value):
        raise EnvSpecError(f"{where} must be 'module:Name', got {value!r}")
    return value


def _actions(value: Any, where: str) -> tuple[int, ...] | None:
    if value is None:
        return None
    if isinstance(value, str | bytes) or not isinstance(value, Sequence):
        raise EnvSpecError(f"{where} must be a list of action indices, got {value!r}")
    if not 0 < len(value) <= MAX_ACTIONS:
        raise EnvSpecError(f"{where} must list 1 to {MAX_ACTIONS} actions")
    if any(not isinstance(a, int) or isinstance(a, bool) or a < 0 for a in value):
        raise EnvSpecError(f"{where} must hold non-negative integers, got {list(value)!r}")
    if len(set(value)) != len(value):
        raise EnvSpecError(f"{where} must be distinct actions, got {list(value)!r}")
    return tuple(int(a) for a in value)


def load_target(target: str) -> Any:
    """The object ``module:Name`` names, importing ``module`` (trusts it: it runs its code)."""
    module, _, name = _target(target, "target").partition(":")
    obj: Any = importlib.import_module(module)
    for part in name.split("."):
        obj = getattr(obj, part)
    return obj


@dataclass(frozen=True)
class WrapperSpec:
    """A wrapper ``target(env, **kwargs)``: ``target`` is ``'module:Class'``."""

    target: str
    kwargs: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _target(self.target, "wrapper")
        object.__setattr__(self, "kwargs", _kwargs(self.kwargs, f"kwargs of {self.target}"))

    def to_json(self) -> dict[str, Any]:
        return {"target": self.target, "kwargs": dict(self.kwargs)}


@dataclass(frozen=True)
class EnvSpec:
    """A Gymnasium environment with ``Discrete`` or ``Box`` actions, as data (see the module's
    docstring).

    Give exactly one of ``id`` and ``entry_point``. ``actions`` and ``slip_actions`` apply to a
    ``Discrete`` action space only, ``noise`` to a ``Box`` one only (:meth:`make_env` raises
    :class:`EnvSpecError` otherwise). :meth:`to_json` leaves ``noise`` out where it is ``0``, so
    that a spec without noise has the JSON (and the hash) it had before the field existed.
    """

    id: str | None = None
    """A registered Gymnasium id (``CartPole-v1``; ``module:Id`` imports ``module`` first)."""
    entry_point: str | None = None
    """``module:Callable`` making the environment, instead of a registered id."""
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    """Keyword arguments of the environment (JSON data)."""
    wrappers: tuple[WrapperSpec, ...] = ()
    """Wrappers applied in order, innermost first (before the action subset and slip)."""
    max_episode_steps: int | None = None
    """Episode limit (Gymnasium's ``TimeLimit``); ``None``: the registered one, if any."""
    actions: tuple[int, ...] | None = None
    """Keep only these actions, in this order (``ActionSubset``); ``None``: all."""
    slip: float = 0.0
    """Probability that an action is replaced: by one of ``slip_actions`` for a ``Discrete``
    action space (``SlipWrapper``), by a uniform one within the bounds for a ``Box`` one
    (``ActuatorNoise``'s ``p``)."""
    slip_actions: tuple[int, ...] | None = None
    """What a slip draws from, indices after the subset; ``None``: every action."""
    noise: float = 0.0
    """``Box`` action spaces: the standard deviation of Gaussian noise added to an action that is
    not replaced, as a fraction of half each coordinate's range (``ActuatorNoise``'s ``scale``);
    ``0``: none."""

    def __post_init__(self) -> None:
        if (self.id is None) == (self.entry_point is None):
            raise EnvSpecError("give exactly one of 'id' and 'entry_point'")
        if self.id is not None and (not isinstance(self.id, str) or not ENV_ID.match(self.id)):
            raise EnvSpecError(f"id must be a Gymnasium environment id, got {self.id!r}")
        if self.entry_point is not None:
            _target(self.entry_point, "entry_point")
        object.__setattr__(self, "kwargs", _kwargs(self.kwargs, "kwargs"))
        wrappers = self.wrappers
        if isinstance(wrappers, str | bytes) or not isinstance(wrappers, Sequence):
            raise EnvSpecError("wrappers must be a list")
        if len(wrappers) > MAX_WRAPPERS:
            raise EnvSpecError(f"at most {MAX_WRAPPERS} wrappers")
        if not all(isinstance(w, WrapperSpec) for w in wrappers):
            raise EnvSpecError("wrappers must be WrapperSpec objects")
        object.__setattr__(self, "wrappers", tuple(wrappers))
        limit = self.max_episode_steps
        if limit is not None and (
            not isinstance(limit, int) or isinstance(limit, bool) or limit < 1
        ):
            raise EnvSpecError(f"max_episode_steps must be a positive integer, got {limit!r}")
        object.__setattr__(self, "actions", _actions(self.actions, "actions"))
        object.__setattr__(self, "slip_actions", _actions(self.slip_actions, "slip_actions"))
        slip = self.slip
        if isinstance(slip, bool) or not isinstance(slip, int | float) or not 0.0 <= slip <= 1.0:
            raise EnvSpecError(f"slip must be a number in [0, 1], got {slip!r}")
        object.__setattr__(self, "slip", float(slip))
        noise = self.noise
        if (
            isinstance(noise, bool)
            or not isinstance(noise, int | float)
            or not math.isfinite(noise)
            or noise < 0.0
        ):
            raise EnvSpecError(f"noise must be a finite number >= 0, got {noise!r}")
        object.__setattr__(self, "noise", float(noise))
        kept, slips = self.actions, self.slip_actions
        if slips is not None and kept is not None and max(slips) >= len(kept):
            raise EnvSpecError(
                f"slip_actions {list(slips)} must index the {len(kept)} actions kept"
            )

    @property
    def name(self) -> str:
        """A short name: the id, or the entry point's name."""
        return self.id or str(self.entry_point).rpartition(":")[2]

    # --- JSON ---------------------------------------------------------------------------------

    def to_json(self) -> dict[str, Any]:
        data = {
            "id": self.id,
            "entry_point": self.entry_point,
            "kwargs": dict(self.kwargs),
            "wrappers": [w.to_json() for w in self.wrappers],
            "max_episode_steps": self.max_episode_steps,
            "actions": None if self.actions is None else list(self.actions),
            "slip": self.slip,
            "slip_actions": None if self.slip_actions is None else list(self.slip_actions),
        }
        if self.noise:  # only then: specs without noise keep their JSON (cache keys hash it)
            data["noise"] = self.noise
        return data

    def dumps(self) -> str:
        return json.dumps(self.to_json(), sort_keys=True)

    @classmethod
    def from_json(cls, data: Any) -> EnvSpec:
        """A spec from :meth:`to_json`'s object; :class:`EnvSpecError` naming what is wrong."""
        if not isinstance(data, Mapping):
            raise EnvSpecError("an env spec must be a JSON object")
        known = {
            "id",
            "entry_point",
            "kwargs",
            "wrappers",
            "max_episode_steps",
            "actions",
            "slip",
            "slip_actions",
            "noise",
        }
        unknown = sorted(set(data) - known)
        if unknown:
            raise EnvSpecError(f"unknown env spec fields {unknown}")
        raw = data.get("wrappers") or []
        if not isinstance(raw, list):
            raise EnvSpecError("wrappers must be a list")
        wrappers = []
        for i, w in enumerate(raw):
            if not isinstance(w, Mapping) or set(w) - {"target", "kwargs"}:
                raise EnvSpecError(f"wrappers[{i}] must be an object with 'target' and 'kwargs'")
            wrappers.append(WrapperSpec(w.get("target"), w.get("kwargs") or {}))  # type: ignore[arg-type]
        return cls(
            id=data.get("id"),
            entry_point=data.get("entry_point"),
            kwargs=data.get("kwargs") or {},
            wrappers=tuple(wrappers),
            max_episode_steps=data.get("max_episode_steps"),
            actions=data.get("actions"),
            slip=data.get("slip", 0.0),
            slip_actions=data.get("slip_actions"),
            noise=data.get("noise", 0.0),
        )

    @classmethod
    def loads(cls, text: str) -> EnvSpec:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise EnvSpecError(f"an env spec must be JSON: {exc}") from None
        return cls.from_json(data)

    # --- building (imports the named modules: trusts the spec) --------------------------------

    def _wrap(self, env: Any) -> Any:
        from gymnasium import spaces

        from hula_envs.wrappers import ActionSubset, ActuatorNoise, SlipWrapper

        for w in self.wrappers:
            env = load_target(w.target)(env, **w.kwargs)
        space = env.action_space
        if isinstance(space, spaces.Box):
            if self.actions is not None or self.slip_actions is not None:
                raise EnvSpecError(
                    f"actions and slip_actions apply to a Discrete action space; {self.name} "
                    f"has {space}: give slip (and noise) only"
                )
            if self.slip > 0 or self.noise > 0:
                env = ActuatorNoise(env, self.slip, self.noise)
            return env
        if self.noise > 0:
            raise EnvSpecError(
                f"noise applies to a Box action space; {self.name} has {space}: give slip "
                "(and slip_actions) for a Discrete one"
            )
        if self.actions is not None:
            env = ActionSubset(env, list(self.actions))
        if self.slip > 0 or self.slip_actions is not None:
            actions = None if self.slip_actions is None else list(self.slip_actions)
            env = SlipWrapper(env, self.slip, actions)
        return env

    def _gym_id(self) -> Any:
        """What ``gymnasium.make`` takes: the id, or a registration spec of the entry point."""
        import gymnasium

        for w in self.wrappers:  # a wrapper's package may register the id (minigrid does)
            importlib.import_module(w.target.partition(":")[0])
        if self.id is not None:
            return self.id
        return gymnasium.envs.registration.EnvSpec(
            id=f"hula-entry-point/{self.name}-v0",
            entry_point=load_target(str(self.entry_point)),
        )

    def make_env(
        self,
        *,
        flatten: bool = False,
        wrap: Callable[[Any], Any] | None = None,
        **make_kwargs: Any,
    ) -> Any:
        """The environment, wrapped; ``wrap`` (a wrapper of the trainer's own, such as the
        penalty baseline's call action) goes outside the slip (or noise) wrapper, and
        ``flatten`` adds ``FlattenObservation`` outermost.

        Imports the modules the spec names: only for a spec you trust.
        """
        import gymnasium
        from gymnasium.wrappers import FlattenObservation

        kwargs: dict[str, Any] = {**self.kwargs, **make_kwargs}
        if self.max_episode_steps is not None:
            kwargs["max_episode_steps"] = self.max_episode_steps
        env = gymnasium.make(self._gym_id(), **kwargs)
        env = self._wrap(env)
        if wrap is not None:
            env = wrap(env)
        return FlattenObservation(env) if flatten else env

    def make_vec(
        self,
        num_envs: int,
        seed: int | None = None,
        *,
        flatten: bool = True,
        wrap: Callable[[Any], Any] | None = None,
    ) -> Any:
        """``num_envs`` copies in a ``SyncVectorEnv`` with same-step autoreset, reset with
        ``seed`` (copy ``i`` with ``seed + i``) when given; flattened observations by default.

        Imports the modules the spec names: only for a spec you trust.
        """
        from gymnasium.vector import AutoresetMode, SyncVectorEnv

        if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        thunk: Callable[[], Any] = lambda: self.make_env(flatten=flatten, wrap=wrap)  # noqa: E731
        env = SyncVectorEnv([thunk] * num_envs, autoreset_mode=AutoresetMode.SAME_STEP)
        if seed is not None:
            env.reset(seed=seed)
        return env


DOCUMENTED_ACTIONS: dict[str, tuple[str, ...]] = {
    "gymnasium.envs.toy_text.frozen_lake.FrozenLakeEnv": ("left", "down", "right", "up"),
    "gymnasium.envs.toy_text.cliffwalking.CliffWalkingEnv": ("up", "right", "down", "left"),
    "gymnasium.envs.toy_text.taxi.TaxiEnv": (
        "south",
        "north",
        "east",
        "west",
        "pickup",
        "dropoff",
    ),
    "gymnasium.envs.toy_text.blackjack.BlackjackEnv": ("stick", "hit"),
    # The HULA grid worlds' moves (hula_envs.cells.ACTION_NAMES), through --env hula/...-v0.
    "hula_envs.gridworld.GridWorldEnv": ("up", "down", "left", "right"),
}
"""Action names of environments that have no enum of their actions, as their documentation
gives them, by the unwrapped env's class (``module.QualName``; a subclass has its base's)."""


def _documented(base: Any) -> list[str]:
    for cls in type(base).__mro__:
        names = DOCUMENTED_ACTIONS.get(f"{cls.__module__}.{cls.__qualname__}")
        if names is not None:
            return list(names)
    return []


def action_names(env: Any, spec: EnvSpec) -> list[str]:
    """Names of the actions the agent picks from, restricted to ``spec.actions``: the env's
    ``actions`` enum where it has one (MiniGrid's ``Actions``), else the documented names of
    :data:`DOCUMENTED_ACTIONS` (FrozenLake's left, down, right, up), else ``"0"`` .. ``"n-1"``."""
    n = int(env.action_space.n)
    names: list[str] | None = None
    try:
        enum = env.unwrapped.actions
        base = [m.name for m in sorted(enum, key=lambda m: int(m.value))]
    except (AttributeError, TypeError, ValueError):
        base = []
    base = base or _documented(env.unwrapped)
    if base:
        picked = list(spec.actions) if spec.actions is not None else list(range(n))
        if all(a < len(base) for a in picked) and len(picked) == n:
            names = [str(base[a]) for a in picked]
    return names or [str(i) for i in range(n)]
