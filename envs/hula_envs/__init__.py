"""HULA's grid worlds: Gymnasium environments and a PettingZoo robot/expert AEC environment.

``import hula_envs`` registers ``hula/TrapWorld-v0``, ``hula/ShortcutWorld-v0``,
``hula/PartialWorld-v0`` and ``hula/GridWorld-v0`` (``map_text=``) with Gymnasium, and
``hula/hitl_gridworld-v0`` with PettingZoo's ``make("aec", ...)``.
"""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium
import pettingzoo

from hula_envs.cells import ACTION_NAMES
from hula_envs.maps import BUILTIN_WORLDS
from hula_envs.world import Rewards, World, builtin_world, load_world

__all__ = [
    "ACTION_NAMES",
    "BUILTIN_WORLDS",
    "Rewards",
    "World",
    "builtin_world",
    "hitl_gridworld_v0",
    "load_world",
]
__version__ = "0.1.0"

_GYM_IDS = {
    "hula/TrapWorld-v0": "trap",
    "hula/ShortcutWorld-v0": "shortcut",
    "hula/PartialWorld-v0": "partial",
}


def _register() -> None:
    for env_id, name in _GYM_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point="hula_envs.gridworld:GridWorldEnv",
                vector_entry_point="hula_envs.vector:GridWorldVectorEnv",
                max_episode_steps=BUILTIN_WORLDS[name].max_episode_steps,
                kwargs={"world": name},
            )
    if "hula/GridWorld-v0" not in gymnasium.registry:
        gymnasium.register(
            id="hula/GridWorld-v0",
            entry_point="hula_envs.gridworld:GridWorldEnv",
            vector_entry_point="hula_envs.vector:GridWorldVectorEnv",
            max_episode_steps=200,
        )
    if "hula/hitl_gridworld-v0" not in pettingzoo.aec_registry:
        pettingzoo.register(
            "aec", "hula/hitl_gridworld-v0", entry_point="hula_envs.hitl_gridworld_v0:env"
        )


_register()


def __getattr__(name: str) -> Any:
    # The AEC module is imported on first use, so Gymnasium users do not pay for it.
    if name == "hitl_gridworld_v0":
        return importlib.import_module("hula_envs.hitl_gridworld_v0")
    raise AttributeError(f"module 'hula_envs' has no attribute {name!r}")
