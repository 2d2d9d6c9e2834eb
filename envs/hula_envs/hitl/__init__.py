"""The robot/expert PettingZoo environment over any base; import it as ``hula_envs.hitl_v0``."""

from hula_envs.hitl.hitl import env, parallel_env, raw_env

__all__ = ["env", "parallel_env", "raw_env"]
