"""Loading a policy directory: ``policy.json`` (metadata) + ``weights.safetensors``.

No pickle anywhere: weights are plain tensors in safetensors, everything else is JSON, and
:func:`load_artifact` validates both before anything is used.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hula_envs.envspec import EnvSpec, EnvSpecError
from hula_envs.world import World
from hula_service.policies.actionbox import ActionBox
from hula_service.policies.continuous import KIND as CONTINUOUS
from hula_service.policies.continuous import ContinuousPolicy
from hula_service.policies.continuous import check_architecture as check_continuous
from hula_service.policies.continuous import tensor_shapes as continuous_shapes
from hula_service.policies.envpolicy import CALL_NAME, KIND, EnvDQNPolicy, check_action_names
from hula_service.policies.mlp import DQNPolicy, check_architecture, check_network, tensor_shapes
from hula_service.policies.policy import (
    FORMAT_VERSION,
    MAX_POLICY_JSON_BYTES,
    POLICY_FILE,
    VARIANCE_TABLES,
    WEIGHTS_FILE,
    Algo,
    MissingFile,
    Policy,
    PolicyBase,
    PolicyError,
    TabularPolicy,
    check_world_size,
    parse_json,
    read_regular_file,
    read_weights,
)
from hula_service.policies.spaces import ObservationSpace


def _tabular_shapes(world: World, algo: str, variance: str) -> dict[str, tuple[int, ...]]:
    n_actions = Algo(algo).n_actions
    shape = (world.n_states, n_actions)
    return {"q": shape, VARIANCE_TABLES[variance]: shape}


@dataclass(frozen=True)
class Artifact:
    """A loaded policy and the SHA-256 of its ``policy.json`` and weights, as read."""

    policy: PolicyBase
    digest: str


Builder = Callable[[dict[str, Any]], PolicyBase]


def load_artifact(path: str | Path) -> Artifact:
    """Load and validate a policy directory, reading each file once.

    Raises :class:`PolicyError` naming the file and the reason.
    """
    root = Path(path)
    if not root.is_dir():
        raise PolicyError(f"no policy directory at {root}")
    meta_file, weights_file = root / POLICY_FILE, root / WEIGHTS_FILE
    try:
        raw_meta = read_regular_file(meta_file, max_bytes=MAX_POLICY_JSON_BYTES)
    except MissingFile as exc:
        msg = f"{root} is not a policy: {POLICY_FILE} {exc.reason}"
        raise MissingFile(meta_file, exc.reason, msg) from None
    meta = parse_json(meta_file, raw_meta)
    try:
        shapes, build = _from_meta(meta)
    except PolicyError as exc:
        raise PolicyError(f"{meta_file}: {exc}") from None
    if not os.path.lexists(weights_file):
        msg = f"{root} is not a policy: {WEIGHTS_FILE} is missing"
        raise MissingFile(weights_file, "is missing", msg)
    tensors, raw_weights = read_weights(weights_file, shapes)
    try:
        policy = build(tensors)
    except PolicyError as exc:
        raise PolicyError(f"{root}: {exc}") from None
    digest = hashlib.sha256(raw_meta + raw_weights).hexdigest()
    return Artifact(policy, digest)


def _from_meta(meta: dict[str, Any]) -> tuple[dict[str, tuple[int, ...]], Builder]:
    """From ``policy.json``: the weights' names and shapes, and what builds the policy."""
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise PolicyError(
            f"format_version {version!r} is not supported (expected {FORMAT_VERSION})"
        )
    if meta.get("kind") == KIND:
        return _env_policy(meta)
    if meta.get("kind") == CONTINUOUS:
        return _continuous_policy(meta)
    for key in ("kind", "algorithm", "world", "settings", "training"):
        if key not in meta:
            raise PolicyError(f"missing field {key!r}")
    for key in ("settings", "training"):
        if not isinstance(meta[key], dict):
            raise PolicyError(f"{key!r} must be a JSON object")
    algo = meta["algorithm"]
    if algo not in ("hula", "penalty"):
        raise PolicyError(f"unknown algorithm {algo!r}")
    kind = meta["kind"]
    if kind not in ("tabular", "dqn"):
        raise PolicyError(f"unknown policy kind {kind!r}")
    check_world_size(meta["world"])
    try:
        world = World.from_spec(meta["world"])
    except (ValueError, TypeError) as exc:
        raise PolicyError(f"invalid world spec: {exc}") from None
    obs_spec = meta.get("observation", {})
    if not isinstance(obs_spec, dict):
        raise PolicyError("'observation' must be a JSON object")
    if obs_spec.get("shape") not in (None, list(world.observation_shape)):
        raise PolicyError(
            f"observation shape {obs_spec.get('shape')} does not match "
            f"the world's {list(world.observation_shape)}"
        )
    names = Algo(algo).action_names
    if meta.get("actions", names) != names:
        raise PolicyError(f"actions {meta.get('actions')!r} should be {names} for {algo}")
    common = {"world": world, "algo": algo, "settings": meta["settings"], "stats": meta["training"]}
    if kind == "tabular":
        if world.observation != "position":
            raise PolicyError("a tabular policy needs a world with position observations")
        variance = meta.get("variance", "moment")
        if variance not in ("moment", "direct"):
            raise PolicyError(f"variance must be 'moment' or 'direct', got {variance!r}")
        shapes = _tabular_shapes(world, algo, variance)

        def tabular(tensors: dict[str, Any]) -> Policy:
            return TabularPolicy(
                q=tensors["q"], m=tensors.get("m"), variance=tensors.get("variance"), **common
            )

        return shapes, tabular
    arch = check_architecture(meta.get("network"), world=world, algo=algo)
    shapes = tensor_shapes(arch)

    def dqn(tensors: dict[str, Any]) -> Policy:
        return DQNPolicy(tensors=tensors, architecture=arch, **common)

    return shapes, dqn


def _env_fields(meta: dict[str, Any], fields: tuple[str, ...]) -> tuple[EnvSpec, ObservationSpace]:
    """An environment policy's common fields checked: its env spec and observation space."""
    for key in ("algorithm", "env", "observation", *fields, "network", "settings", "training"):
        if key not in meta:
            raise PolicyError(f"missing field {key!r}")
    for key in ("settings", "training"):
        if not isinstance(meta[key], dict):
            raise PolicyError(f"{key!r} must be a JSON object")
    if meta["algorithm"] not in ("hula", "penalty"):
        raise PolicyError(f"unknown algorithm {meta['algorithm']!r}")
    try:
        env = EnvSpec.from_json(meta["env"])
    except EnvSpecError as exc:
        raise PolicyError(f"invalid env spec: {exc}") from None
    return env, ObservationSpace.from_json(meta["observation"], "observation")


def _continuous_policy(meta: dict[str, Any]) -> tuple[dict[str, tuple[int, ...]], Builder]:
    """A continuous-action policy's weights and builder: nothing it names is imported."""
    env, space = _env_fields(meta, ("action",))
    action = ActionBox.from_json(meta["action"])
    call_steps = meta.get("call_steps", 1)
    arch = check_continuous(meta["network"], obs_size=space.flat_size, action_size=action.size)

    def build(tensors: dict[str, Any]) -> PolicyBase:
        return ContinuousPolicy(
            env=env,
            space=space,
            action=action,
            algo=meta["algorithm"],
            settings=meta["settings"],
            stats=meta["training"],
            tensors=tensors,
            architecture=arch,
            call_steps=call_steps,
        )

    return continuous_shapes(arch), build


def _env_policy(meta: dict[str, Any]) -> tuple[dict[str, tuple[int, ...]], Builder]:
    """An environment policy's weights and builder: nothing it names is imported."""
    env, space = _env_fields(meta, ("actions",))
    actions = check_action_names(
        meta["actions"], len(meta["actions"]) if isinstance(meta["actions"], list) else -1
    )
    if meta["algorithm"] == "penalty" and actions[-1:] != [CALL_NAME]:
        raise PolicyError(f"a penalty policy's last action is {CALL_NAME!r}, got {actions}")
    arch = check_network(
        meta["network"],
        obs_size=space.flat_size,
        n_actions=len(actions),
        inputs=f"the flattened observation ({space.flat_size} numbers)",
        actions=f"(the {len(actions)} actions)",
    )

    def build(tensors: dict[str, Any]) -> PolicyBase:
        return EnvDQNPolicy(
            env=env,
            space=space,
            actions=actions,
            algo=meta["algorithm"],
            settings=meta["settings"],
            stats=meta["training"],
            tensors=tensors,
            architecture=arch,
        )

    return tensor_shapes(arch), build


def load_policy(path: str | Path) -> PolicyBase:
    """Load and validate a policy directory; raises :class:`PolicyError` with the reason.

    A grid world's policy is a :class:`Policy`, an environment's an :class:`EnvDQNPolicy`
    (``Discrete`` actions) or a :class:`ContinuousPolicy` (``Box`` actions); loading imports
    nothing the artifact names.
    """
    return load_artifact(path).policy


def load_world_policy(path: str | Path) -> Policy:
    """:func:`load_policy` for a grid world's policy; :class:`PolicyError` for another."""
    policy = load_policy(path)
    if not isinstance(policy, Policy):
        raise PolicyError(
            f"{path} holds a policy of the {policy.name!r} environment, not of a world"
        )
    return policy
