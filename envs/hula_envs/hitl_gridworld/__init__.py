"""The robot/expert PettingZoo AEC environment; import it as ``hula_envs.hitl_gridworld_v0``."""

from hula_envs.hitl_gridworld.hitl_gridworld import env, raw_env

__all__ = ["env", "raw_env"]
