"""HULA's grid worlds: Gymnasium environments and a PettingZoo robot/expert AEC environment.

``import hula_envs`` registers ``hula/TrapWorld-v0``, ``hula/ShortcutWorld-v0``,
``hula/PartialWorld-v0`` and ``hula/GridWorld-v0`` (``map_text=``) with Gymnasium (each takes
``expert=True``, with ``call_cost=`` and ``budget=``, for the expert's action 4:
``gymnasium.make("hula/TrapWorld-v0", expert=True, call_cost=10.0)``), and, where
PettingZoo has a registry (PettingZoo 1.27 and later), ``hula/hitl_gridworld-v0`` with
PettingZoo's ``make("aec", ...)`` and ``make("parallel", ...)``. With older PettingZoo, use
``hula_envs.hitl_gridworld_v0.env()`` and ``parallel_env()`` directly.
"""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium
import pettingzoo

from hula_envs.cells import ACTION_NAMES
from hula_envs.maps import BUILTIN_WORLDS
from hula_envs.world import Rewards, World, builtin_world, load_world, make_world

__all__ = [
    "ACTION_NAMES",
    "BUILTIN_WORLDS",
    "Rewards",
    "World",
    "builtin_world",
    "hitl_gridworld_v0",
    "load_world",
    "make_world",
]
__version__ = "0.1.0"

_GYM_IDS = {
    "hula/TrapWorld-v0": "trap",
    "hula/ShortcutWorld-v0": "shortcut",
    "hula/PartialWorld-v0": "partial",
}
_PZ_ID = "hula/hitl_gridworld-v0"


def _register() -> None:
    for env_id, name in _GYM_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point="hula_envs.gridworld:make_env",
                vector_entry_point="hula_envs.vector:GridWorldVectorEnv",
                max_episode_steps=BUILTIN_WORLDS[name].max_episode_steps,
                kwargs={"world": name},
            )
    if "hula/GridWorld-v0" not in gymnasium.registry:
        gymnasium.register(
            id="hula/GridWorld-v0",
            entry_point="hula_envs.gridworld:make_env",
            vector_entry_point="hula_envs.vector:GridWorldVectorEnv",
            max_episode_steps=200,
        )
    # PettingZoo's public registry (pettingzoo.register, aec_registry, parallel_registry) exists
    # since PettingZoo 1.27; older versions have none to register with.
    register = getattr(pettingzoo, "register", None)
    for env_type, entry in (("aec", "env"), ("parallel", "parallel_env")):
        registry = getattr(pettingzoo, f"{env_type}_registry", None)
        if register is not None and registry is not None and _PZ_ID not in registry:
            register(env_type, _PZ_ID, entry_point=f"hula_envs.hitl_gridworld_v0:{entry}")


_register()


def __getattr__(name: str) -> Any:
    # The AEC module is imported on first use, so Gymnasium users do not pay for it.
    if name == "hitl_gridworld_v0":
        return importlib.import_module("hula_envs.hitl_gridworld_v0")
    raise AttributeError(f"module 'hula_envs' has no attribute {name!r}")


def __dir__() -> list[str]:
    # Only the API: not the names this module imports for itself (annotations, importlib, Any).
    return sorted([*__all__, "__version__"])
