"""Version 0 of the robot/expert AEC environment (``make("aec", "hula/hitl_gridworld-v0")``)."""

from hula_envs.hitl_gridworld.hitl_gridworld import env, raw_env

__all__ = ["env", "raw_env"]
