"""Version 0 of the robot/expert environment (``make("aec", "hula/hitl_gridworld-v0")``).

``env()`` is the AEC environment with PettingZoo's wrappers, ``parallel_env()`` its turn-based
Parallel API version and ``raw_env`` the unwrapped environment.
"""

from hula_envs.hitl_gridworld.hitl_gridworld import env, parallel_env, raw_env

__all__ = ["env", "parallel_env", "raw_env"]
