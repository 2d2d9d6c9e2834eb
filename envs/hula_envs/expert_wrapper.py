"""A fifth action that calls the expert, for the penalty baseline.

The penalty baseline (the HULA paper's comparison) lets the agent call the expert whenever it
likes, at a cost: :class:`ExpertCallWrapper` adds action 4, which makes the expert's move (one
cell along a shortest safe path to a goal, never slipping) and subtracts ``call_cost`` from that
step's reward. The paper's penalty ``c`` is ``-call_cost`` (``c = -10`` is ``call_cost=10``; a
negative ``call_cost`` is a bonus, like the paper's ``c = +1``).

Example::

    import gymnasium as gym
    import hula_envs

    env = gym.make("hula/TrapWorld-v0", expert=True, call_cost=10.0, budget=None)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(4)  # the expert moves

The wrapper makes the expert's move itself, on the ``GridWorldEnv`` (with
:meth:`~hula_envs.gridworld.GridWorldEnv.apply_move`), so it must sit right on it, inside the
``TimeLimit`` and any other wrapper that should see the expert's moves as steps:
``gym.make(..., expert=True)`` builds it so, and by hand the order is::

    from gymnasium.wrappers import TimeLimit
    from hula_envs.expert_wrapper import ExpertCallWrapper
    from hula_envs.gridworld import GridWorldEnv

    env = TimeLimit(ExpertCallWrapper(GridWorldEnv("trap"), call_cost=10.0), max_episode_steps=200)

``ExpertCallWrapper(gym.make(...))`` (a ``TimeLimit`` inside, which would not count the expert's
moves) raises ``ValueError``.
"""

from __future__ import annotations

# Defined beside GridWorldEnv, which make_env (the registered ids' entry point) wraps in it.
from hula_envs.cells import CALL_ACTION
from hula_envs.gridworld import TRANSPARENT_WRAPPERS, ExpertCallWrapper, wrappers_between

__all__ = ["CALL_ACTION", "TRANSPARENT_WRAPPERS", "ExpertCallWrapper", "wrappers_between"]
