"""Tabular HULA (paper Alg. 1, corrected second moment) and the tabular penalty baseline.

One readable loop over a vectorized world. Each batch holds one transition of every copy; copies
that land on the same table cell have their targets averaged before one update of that cell
(summing every copy's step into the cell, as ``np.add.at`` would, diverges).

HULA learns, without any expert, Q by Q-learning and the second moment of the return by

    M(s, a) <- r^2 + 2 gamma r Q(s', a') + gamma^2 M(s', a'),   a' = argmax_b Q(s', b),

with targets ``r`` and ``r^2`` at terminal transitions; the variance is ``max(M - Q^2, 0)``.
``variance="direct"`` instead learns the variance itself by TD with reward ``delta^2`` and
discount ``gamma^2`` (Sherstan et al. 2018). The penalty baseline is Q-learning over five actions
whose fifth calls the scripted expert at a cost; it learns M too, so its variance can be read.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from hula_envs.world import World
from hula_service.learn.common import check_settings, training_env, training_world
from hula_service.policies.policy import Algo, TabularPolicy
from hula_service.progress import progress_bar


@dataclass(frozen=True)
class TabularConfig:
    """Settings of a tabular run; the defaults train the built-in worlds in seconds."""

    world: str = "trap"
    """A built-in world name, a map file's path, or map text."""
    algo: Literal["hula", "penalty"] = "hula"
    """``hula``: 4 actions, no expert. ``penalty``: a fifth action calls the expert at a cost."""
    variance: Literal["moment", "direct"] = "moment"
    """``moment``: learn M and read M - Q^2 (the paper). ``direct``: learn the variance by TD."""
    gamma: float = 0.9
    """Discount factor."""
    episodes: int = 150_000
    """Training stops once this many episodes have ended, over all copies."""
    num_envs: int = 2048
    """Copies of the world stepped at once."""
    step_size: float | None = None
    """Constant step size for Q and M; ``None`` uses the visit-count schedule below."""
    step_size_power: float = 0.75
    """Schedule ``alpha = n ** -power`` after ``n`` visits of a cell (1.0 is a running mean)."""
    eps_start: float = 0.4
    """Exploration rate at the first episode."""
    eps_end: float = 0.01
    """Exploration rate after ``eps_decay_episodes``: eps = eps_start * exp(-lambda * episode)."""
    eps_decay_episodes: int | None = None
    """Episodes over which epsilon decays from start to end; ``None``: half of ``episodes``."""
    call_cost: float = 3.0
    """Penalty baseline only: subtracted from the reward of each expert call at training."""
    slip: float | None = None
    """Overrides the world's slip probability."""
    seed: int = 0
    """Seeds the world and the exploration; equal seeds reproduce bit for bit."""

    def __post_init__(self) -> None:
        check_settings(self, positive=("episodes", "num_envs"))
        if self.variance not in ("moment", "direct"):
            raise ValueError(f"variance must be 'moment' or 'direct', got {self.variance!r}")
        if self.step_size is not None and not 0.0 < self.step_size <= 1.0:
            raise ValueError(f"step_size must be in (0, 1], got {self.step_size!r}")
        if not 0.5 < self.step_size_power <= 1.0:
            raise ValueError(f"step_size_power must be in (0.5, 1], got {self.step_size_power!r}")
        if self.eps_decay_episodes is not None and self.eps_decay_episodes < 1:
            raise ValueError("eps_decay_episodes must be a positive integer")

    def epsilon(self, episode: int) -> float:
        decay = self.eps_decay_episodes or max(1, self.episodes // 2)
        lam = math.log(self.eps_start / self.eps_end) / decay
        return self.eps_start * math.exp(-lam * episode)


def position_world(config: TabularConfig) -> World:
    """The world of ``config``; ``ValueError`` where it is seen through a window."""
    world = training_world(config)
    if world.observation != "position":
        raise ValueError(
            f"world {world.name!r} is partially observable: tabular learning needs positions "
            "(train it with DQN)"
        )
    return world


def _state_index(obs: NDArray[np.int64], cols: int) -> NDArray[np.int64]:
    return obs[:, 0] * cols + obs[:, 1]


def train(config: TabularConfig, *, progress: bool = True) -> TabularPolicy:
    """Train a tabular HULA or penalty agent and return its policy."""
    world = position_world(config)
    n_actions = Algo(config.algo).n_actions
    env = training_env(config, world)
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, 1]))
    n_cells = world.n_states * n_actions
    q = np.zeros((world.n_states, n_actions))
    second = np.zeros((world.n_states, n_actions))  # M, or the variance when direct
    q_flat, second_flat = q.reshape(-1), second.reshape(-1)
    greedy = np.zeros(world.n_states, dtype=np.int64)  # argmax of Q, kept up to date per state
    visits = np.zeros(n_cells)
    obs, _ = env.reset(seed=config.seed)
    states = _state_index(obs, world.cols)
    episodes = steps = 0
    g, g2 = config.gamma, config.gamma**2
    start = time.perf_counter()
    with progress_bar(
        total=config.episodes, desc=f"{config.algo} {world.name}", enabled=progress
    ) as bar:
        while episodes < config.episodes:
            actions = greedy[states]
            explore = np.flatnonzero(rng.random(config.num_envs) < config.epsilon(episodes))
            actions[explore] = rng.integers(0, n_actions, size=len(explore))
            obs, reward, terminated, truncated, infos = env.step(actions)
            nxt_states = _state_index(obs, world.cols)
            if "final_info" in infos:  # copies that ended were reset: bootstrap from the end
                ended = infos["_final_info"]
                nxt_states[ended] = infos["final_info"]["state"][ended]
            nxt_cells = nxt_states * n_actions + greedy[nxt_states]
            live = ~terminated
            q_next = q_flat[nxt_cells] * live
            m_next = second_flat[nxt_cells] * live
            q_target = reward + g * q_next
            cells = states * n_actions + actions
            if config.variance == "moment":
                m_target = reward * reward + 2.0 * g * reward * q_next + g2 * m_next
            else:
                delta = q_target - q_flat[cells]
                m_target = delta * delta + g2 * m_next
            counts = np.bincount(cells, minlength=n_cells)
            hit = np.flatnonzero(counts)
            n_hit = counts[hit]
            visits[hit] += n_hit
            if config.step_size is None:
                alpha = np.minimum(1.0, n_hit * visits[hit] ** -config.step_size_power)
            else:
                alpha = 1.0 - (1.0 - config.step_size) ** n_hit
            for flat, target in ((q_flat, q_target), (second_flat, m_target)):
                mean = np.bincount(cells, weights=target, minlength=n_cells)[hit] / n_hit
                flat[hit] += alpha * (mean - flat[hit])
            touched = hit // n_actions
            greedy[touched] = np.argmax(q[touched], axis=1)
            states = _state_index(obs, world.cols)
            done = int(np.count_nonzero(terminated | truncated))
            episodes += done
            steps += config.num_envs
            bar.update(min(done, max(0, config.episodes - bar.n)))
    wall = time.perf_counter() - start
    stats = {
        "env_steps": steps,
        "episodes": episodes,
        "wall_time_s": round(wall, 3),
        "expert_calls": int(getattr(env, "total_calls", 0)),
    }
    return TabularPolicy(
        world=world,
        q=q,
        m=second if config.variance == "moment" else None,
        variance=second if config.variance == "direct" else None,
        algo=config.algo,
        settings=asdict(config),
        stats=stats,
    )
