"""The robot/expert PettingZoo environment; import it as ``hula_envs.hitl_gridworld_v0``."""

from hula_envs.hitl_gridworld.hitl_gridworld import env, parallel_env, raw_env

__all__ = ["env", "parallel_env", "raw_env"]
