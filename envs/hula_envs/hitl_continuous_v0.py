"""Version 0 of the robot/expert environment over a continuous-control Gymnasium base
(``hitl_continuous_v0.env(base=...)``; ``hitl_v0.env`` builds it for a ``Box`` base too).

``env()`` is the AEC environment with PettingZoo's wrappers, ``parallel_env()`` its turn-based
Parallel API version and ``raw_env`` the unwrapped environment; see
:mod:`hula_envs.hitl.continuous`.
"""

from hula_envs.hitl.continuous import env, parallel_env, raw_env

__all__ = ["env", "parallel_env", "raw_env"]
