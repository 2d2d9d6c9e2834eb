"""Version 0 of the robot/expert environment over any Gymnasium base (``hitl_v0.env(base=...)``).

``env()`` is the AEC environment with PettingZoo's wrappers, ``parallel_env()`` its turn-based
Parallel API version and ``raw_env`` the unwrapped environment; see :mod:`hula_envs.hitl.hitl`.
"""

from hula_envs.hitl.hitl import env, parallel_env, raw_env

__all__ = ["env", "parallel_env", "raw_env"]
