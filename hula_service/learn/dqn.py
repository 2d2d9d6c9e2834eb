"""DQN HULA and the DQN penalty baseline, for worlds seen through a window and for any Gymnasium
environment with ``Discrete`` actions (``DQNConfig.env``: an
:class:`~hula_envs.envspec.EnvSpec`, observations flattened). Read top to bottom.

Two networks (a world's default) or one trunk with two heads (an environment's) estimate Q and
the second moment M of the return, in units of a fixed ``return_scale`` so that M (of the order
of the squared return, tens of thousands in a world) trains as stably as Q. Targets are
lambda-returns computed when an episode ends, with the target networks and
``a' = argmax Q(s', .)``:

    B_{t+1} = (1 - lam) Q'(s_{t+1}, a') + lam G_{t+1}         G_t = r_t + gamma B_{t+1}
    C_{t+1} = (1 - lam) M'(s_{t+1}, a') + lam H_{t+1}         H_t = r_t^2 + 2 gamma r_t B_{t+1}
                                                                    + gamma^2 C_{t+1}

``lam = 0`` is the one-step corrected update of the tabular learner; ``lam = 1`` is Monte Carlo
(``H_t = G_t^2``). Under aliasing one-step targets bootstrap through pooled windows and converge
to something other than the pooled variance of the return, which multi-step targets estimate.
Nothing bootstraps past a terminal step.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, Generic, Literal, TypeVar, cast, overload

import numpy as np
import torch
from gymnasium.wrappers.vector import RecordEpisodeStatistics
from torch import nn
from torch.optim.swa_utils import AveragedModel

from hula_envs.envspec import EnvSpec
from hula_envs.world import World
from hula_service.learn.common import (
    TrainingSettings,
    check_settings,
    training_env,
    training_world,
)
from hula_service.learn.network import (
    Network,
    TrainedNetwork,
    env_policy_from_network,
    policy_from_network,
)
from hula_service.policies.envpolicy import EnvDQNPolicy
from hula_service.policies.mlp import DQNPolicy
from hula_service.policies.policy import Algo
from hula_service.progress import progress_bar

_EITHER: dict[str, Any] = {
    "hidden": (128, 128),
    "shared_trunk": False,
    "eps_end": 0.05,
    "lr_final": 0.1,
    "learning_starts": 1_000,
}
"""The defaults a world and an environment share."""

WORLD_DEFAULTS: dict[str, Any] = {
    **_EITHER,
    "average": 0.0,
    "gamma": 0.9,
    "buffer_size": 5_000,
    "episodes": 6_000,
    "return_scale": 100.0,
    "eps_start": 0.7,
    "eps_decay_fraction": 0.6,
    "bootstrap_truncated": False,
    "variance": "moment",
}
"""What the settings left ``None`` are for a world: the partial world in one to two minutes.
Its windows' variances differ by small steps between neighbouring windows; with 64 units and a
constant step size the learned map blurred them (tie-aware top-5 0.4 on seeds 3 and 4 of 0-4),
with 128 and a step size falling to a tenth it is at least 0.8 on each."""

ENV_DEFAULTS: dict[str, Any] = {
    **_EITHER,
    "average": 0.3,
    "gamma": 0.99,
    "eps_start": 1.0,
    "eps_decay_fraction": 0.3,
    "buffer_size": 100_000,
    "n_step": 3,
    "double_q": True,
    "bootstrap_truncated": True,
    "normalize": True,
    "variance": "moment",
}
"""... and for any Gymnasium environment, one set for all (:mod:`hula_service.learn.dqn_env`),
in line with SB3's, CleanRL's and the RL Zoo's DQN: gamma 0.99, 1,000 random steps first,
epsilon from 1 to 0.05 over the first 30% of the budget, 100,000 transitions of replay, two
networks of 128 and 128 units, 3-step double-Q targets, truncations bootstrapped, observations
scaled, the return scale picked from the warm-up, the second moment M learned (as the paper
does; ``variance="direct"`` learns the variance itself) and the weights averaged over the last
30% of the budget (the learned variance's noise, which a ranking of states feels most,
averages out). The budget is :data:`ENV_STEPS` env steps unless ``steps`` or ``episodes`` says
otherwise."""

ENV_STEPS = 200_000
"""An environment's budget in env steps when neither ``steps`` nor ``episodes`` is given."""


_T = TypeVar("_T")


class _Resolved(Generic[_T]):
    """A read-only attribute of :class:`DQNConfig`: its optional ``field``, resolved in
    ``__post_init__``, as a ``kind``."""

    def __init__(self, field: str, kind: Callable[[Any], _T]) -> None:
        self.field, self.kind = field, kind

    @overload
    def __get__(self, config: None, owner: type[DQNConfig]) -> _Resolved[_T]: ...
    @overload
    def __get__(self, config: DQNConfig, owner: type[DQNConfig] | None = None) -> _T: ...
    def __get__(
        self, config: DQNConfig | None, owner: type[DQNConfig] | None = None
    ) -> _T | _Resolved[_T]:
        return self if config is None else self.kind(config._resolved(self.field))


@dataclass(frozen=True)
class DQNConfig:
    """Settings of a DQN run. Those left ``None`` take :data:`WORLD_DEFAULTS` for a world
    and :data:`ENV_DEFAULTS` for ``env``; the stored config holds the values used."""

    world: str = "partial"
    """A built-in world name, a map file's path, or map text; seen through a window."""
    env: EnvSpec | None = None
    """A Gymnasium environment to train on instead of ``world`` (:func:`train_env`); its
    observations are flattened, and its own episode limit applies
    (``EnvSpec.max_episode_steps``). Building it imports the modules it names."""
    window: int = 5
    """Side of the square window the agent sees."""
    slip: float | None = None
    """Overrides the world's slip probability (the partial world has none)."""
    algo: Literal["hula", "penalty"] = "hula"
    """``hula``: 4 actions, no expert. ``penalty``: a fifth action calls the expert at a cost."""
    hidden: tuple[int, ...] | None = None
    """Hidden layer widths of each network, or of the one trunk ((128, 128))."""
    shared_trunk: bool | None = None
    """One trunk with a Q head and an M head instead of two separate networks (two for a world,
    one for an environment: M - Q^2 then reads two heads of the same features, whose errors
    partly cancel)."""
    lam: float = 0.8
    """A world's lambda of the multi-step targets: 0 is one-step TD, 1 is Monte Carlo."""
    n_step: int | None = None
    """An environment's targets: n-step returns with the n-step M target
    (:mod:`hula_service.learn.nstep`; 3; a world uses ``lam``)."""
    double_q: bool | None = None
    """An environment's bootstrap action: the online network's greedy action, valued by the
    target networks (double Q; True; a world's targets use the target network's)."""
    variance: Literal["direct", "moment"] | None = None
    """What the second network or head learns: ``moment``, the paper's M, the variance
    being ``M - Q^2`` (the default, and the only one a world takes); ``direct``, for an
    environment, the variance itself, with the law of total variance's target
    (:mod:`hula_service.learn.nstep`): no difference of two large learned numbers, though on
    the toy-text environments it ranked states no better (``docs/learning.md``)."""
    normalize: bool | None = None
    """An environment's observations scaled to [-1, 1] over the warm-up's range (True)."""
    gamma: float | None = None
    """Discount factor (0.9 for a world, 0.99 for an environment)."""
    lr: float = 1e-3
    """Adam step size."""
    lr_final: float | None = None
    """The step size falls linearly from ``lr`` to ``lr * lr_final`` over the budget (0.1): the
    last updates average out the noise of the earlier ones, which the variance magnifies."""
    average: float | None = None
    """Share of the budget, at the end, over which the weights are averaged (every 10th
    update, equally) into the trained network (0 for a world: the last weights; 0.3 for an
    environment)."""
    batch_size: int = 128
    """Transitions per gradient update."""
    buffer_size: int | None = None
    """Replay buffer capacity, in transitions (5,000 for a world, 100,000 for an environment)."""
    learning_starts: int | None = None
    """Transitions collected before the first update (1,000)."""
    updates_per_step: int = 2
    """Gradient updates after each vector step (of ``num_envs`` transitions)."""
    target_sync: int = 250
    """Gradient updates between target network syncs."""
    episodes: int | None = None
    """Training stops once this many episodes have ended, over all copies (a world's budget:
    6,000; an environment's alternative to ``steps``)."""
    steps: int | None = None
    """An environment's budget in env steps, over all copies (:data:`ENV_STEPS` when neither
    this nor ``episodes`` is given)."""
    num_envs: int = 8
    """Copies of the world stepped at once."""
    max_episode_steps: int = 25
    """Episode limit of ``world`` in training; the default matches the authors' evaluation
    limit."""
    bootstrap_truncated: bool | None = None
    """Bootstrap at the episode limit (an environment's: True, the limit is no terminal). A
    world's is off: its targets are the truncated returns-to-go that the ground truth pools (a
    bootstrap there would read the aliased, pooled values)."""
    eps_start: float | None = None
    """Exploration rate at the start (0.7 for a world; 1 for an environment, whose first
    ``learning_starts`` steps are uniformly random)."""
    eps_end: float | None = None
    """Final exploration rate (0.05). A world's eps = max(eps_start * exp(-k * episode),
    eps_end); an environment's falls linearly."""
    eps_decay_fraction: float | None = None
    """Share of the budget after which epsilon reaches ``eps_end`` (0.6 for a world, 0.3 for
    an environment)."""
    return_scale: float | None = None
    """Q is learned in units of this return and M in its square; about the largest return
    (100 for a world, whose returns reach about 100). ``None`` for an environment: the 90th
    percentile of the absolute returns-to-go of the warm-up's random steps (1 where they saw no
    reward), stored in the policy's settings."""
    call_cost: float = 1.0
    """Penalty baseline only: subtracted from the reward of each expert call at training."""
    expert: str | None = None
    """Penalty baseline on ``env`` only: the expert, ``module:callable`` (imported); ``None``:
    ``hula_envs.experts.default_expert`` (MiniGrid's planner for MiniGrid)."""
    seed: int = 0
    """Seeds the world, the exploration, the initial weights and the minibatches."""

    def __post_init__(self) -> None:
        for name, value in (WORLD_DEFAULTS if self.env is None else ENV_DEFAULTS).items():
            if getattr(self, name) is None:  # frozen: the resolved default is stored
                object.__setattr__(self, name, value)
        positive = ["batch_size", "buffer_size", "updates_per_step", "target_sync", "num_envs"]
        if self.env is None:
            given = [f for f in ("steps", "n_step", "double_q", "normalize") if getattr(self, f)]
            if given:
                raise ValueError(f"{given[0]} applies to an env; a world trains by episodes")
            if self.variance != "moment":
                raise ValueError("a world learns the second moment: variance='moment'")
            positive += ["episodes", "max_episode_steps"]
        else:
            if self.steps is not None and self.episodes is not None:
                raise ValueError("give steps or episodes, not both")
            if self.steps is None and self.episodes is None:
                object.__setattr__(self, "steps", ENV_STEPS)
            positive += ["n_step", "steps" if self.episodes is None else "episodes"]
            if self.variance not in ("direct", "moment"):
                raise ValueError(f"variance must be 'direct' or 'moment', got {self.variance!r}")
            for flag in ("double_q", "normalize", "bootstrap_truncated"):
                if not isinstance(getattr(self, flag), bool):
                    raise ValueError(f"{flag} must be True or False, got {getattr(self, flag)!r}")
        check_settings(self.settings, positive=positive)
        if not isinstance(self.shared_trunk, bool):
            raise ValueError(f"shared_trunk must be True or False, got {self.shared_trunk!r}")
        if not 0.0 <= self.lam <= 1.0:
            raise ValueError(f"lam must be in [0, 1], got {self.lam!r}")
        hidden = self.hidden
        if (
            not isinstance(hidden, (tuple, list))
            or not hidden
            or any(not isinstance(h, int) or h < 1 for h in hidden)
        ):
            raise ValueError(f"hidden must be positive layer widths, got {self.hidden!r}")
        if not 0.0 < self.step_size_final <= 1.0:
            raise ValueError(f"lr_final must be in (0, 1], got {self.lr_final!r}")
        scale = self.return_scale
        if self.lr <= 0 or (scale is not None and not (math.isfinite(scale) and scale > 0)):
            raise ValueError("lr and return_scale must be positive")
        if not 0.0 <= self.average_share < 1.0:
            raise ValueError(f"average must be in [0, 1), got {self.average!r}")
        if not 0.0 < float(self._resolved("eps_decay_fraction")) <= 1.0:
            raise ValueError("eps_decay_fraction must be in (0, 1]")
        if self.env is not None and not isinstance(self.env, EnvSpec):
            raise ValueError(f"env must be an EnvSpec, got {type(self.env).__name__}")
        if self.expert is not None and (self.env is None or self.algo != "penalty"):
            raise ValueError("expert applies to the penalty baseline on an env")
        if self.env is not None and self.slip is not None:
            raise ValueError("set the slip of an env in its EnvSpec (EnvSpec.slip)")

    def _resolved(self, name: str) -> Any:
        value = getattr(self, name)
        if value is None:
            raise ValueError(f"{name} is resolved in __post_init__")
        return value

    @property
    def settings(self) -> TrainingSettings:
        """This config as the trainers' common settings (every default resolved)."""
        return cast(TrainingSettings, self)

    # The resolved fields, converted (``ValueError`` before ``__post_init__`` resolves them).
    layers = _Resolved[tuple[int, ...]]("hidden", tuple)
    one_trunk = _Resolved("shared_trunk", bool)
    scale = _Resolved("return_scale", float)
    """:attr:`return_scale`, resolved (a world's; an environment's is picked in training)."""
    discount = _Resolved("gamma", float)
    step_size_final = _Resolved("lr_final", float)
    average_share = _Resolved("average", float)
    n_episodes = _Resolved("episodes", int)

    def epsilon(self, episode: int) -> float:
        """A world's exploration rate at ``episode``: falling exponentially to its floor."""
        decay = max(1.0, float(self._resolved("eps_decay_fraction")) * self.n_episodes)
        floor, first = float(self._resolved("eps_end")), float(self._resolved("eps_start"))
        k = math.log(first / floor) / decay
        return max(first * math.exp(-k * episode), floor)

    def epsilon_at(self, done: float) -> float:
        """An environment's exploration rate with ``done`` of the budget spent: falling
        linearly from ``eps_start`` to ``eps_end`` over ``eps_decay_fraction`` of it."""
        floor, first = float(self._resolved("eps_end")), float(self._resolved("eps_start"))
        share = min(done / float(self._resolved("eps_decay_fraction")), 1.0)
        return first + (floor - first) * share


class ReplayBuffer:
    """A ring of (observation, action, Q target, M target), sampled with a torch.Generator."""

    def __init__(self, capacity: int, obs_size: int) -> None:
        self.obs = torch.zeros((capacity, obs_size))
        self.action = torch.zeros(capacity, dtype=torch.int64)
        self.q_target = torch.zeros(capacity)
        self.m_target = torch.zeros(capacity)
        self.capacity, self.size, self.pos = capacity, 0, 0

    def add(
        self, obs: torch.Tensor, action: torch.Tensor, q_t: torch.Tensor, m_t: torch.Tensor
    ) -> None:
        for i in range(0, len(obs), self.capacity):  # an episode longer than the buffer wraps
            o, a, q, m = (
                obs[i : i + self.capacity],
                action[i : i + self.capacity],
                q_t[i : i + self.capacity],
                m_t[i : i + self.capacity],
            )
            idx = (self.pos + torch.arange(len(o))) % self.capacity
            self.obs[idx], self.action[idx], self.q_target[idx], self.m_target[idx] = o, a, q, m
            self.pos = int((self.pos + len(o)) % self.capacity)
            self.size = min(self.capacity, self.size + len(o))

    def sample(self, batch: int, gen: torch.Generator) -> tuple[torch.Tensor, ...]:
        idx = torch.randint(0, self.size, (batch,), generator=gen)
        return self.obs[idx], self.action[idx], self.q_target[idx], self.m_target[idx]


def lambda_targets(
    rewards: torch.Tensor,
    q_next: torch.Tensor,
    m_next: torch.Tensor,
    terminal: bool,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Q and M lambda-returns of one episode (scaled units), from its last step backwards.

    ``q_next[t]``/``m_next[t]`` are the target networks' values at ``(s_{t+1}, a')``; the last
    step bootstraps from them unless the episode ended in a terminal state.
    """
    rs, qs, ms = rewards.tolist(), q_next.tolist(), m_next.tolist()
    n = len(rs)
    q_t, m_t = [0.0] * n, [0.0] * n
    g_after = h_after = 0.0  # lambda-returns from s_{t+1}; unused after a terminal step
    for t in range(n - 1, -1, -1):
        r = rs[t]
        if t == n - 1:
            b, c = (0.0, 0.0) if terminal else (qs[t], ms[t])
        else:
            b = (1 - lam) * qs[t] + lam * g_after
            c = (1 - lam) * ms[t] + lam * h_after
        g_after = r + gamma * b
        h_after = r * r + 2 * gamma * r * b + gamma * gamma * c
        q_t[t], m_t[t] = g_after, h_after
    return torch.tensor(q_t), torch.tensor(m_t)


def train(config: DQNConfig, *, progress: bool = True) -> DQNPolicy:
    """Train DQN HULA (or the DQN penalty baseline) on ``config.world`` and return its policy."""
    if config.env is not None:
        raise ValueError("config.env is set: train_env(config) trains on an environment")
    net, world, settings, stats = _fit(config, progress=progress)
    if world is None:
        raise ValueError("no world was built")
    trained = TrainedNetwork(net, config.algo, settings, stats, config.scale)
    return policy_from_network(trained, world)


def train_env(config: DQNConfig, *, progress: bool = True) -> EnvDQNPolicy:
    """Train DQN HULA (or the DQN penalty baseline, with ``config.expert``) on ``config.env`` and
    return its policy (builds the environment: imports the modules its spec names)."""
    if config.env is None:
        raise ValueError("config.env is not set: train(config) trains on config.world")
    from hula_service.learn.dqn_env import fit_env

    net, settings, stats = fit_env(config, progress=progress)
    settings["env"] = config.env.to_json()
    trained = TrainedNetwork(net, config.algo, settings, stats, settings["return_scale"])
    return env_policy_from_network(trained, config.env)


def _fit(
    config: DQNConfig, *, progress: bool
) -> tuple[Network, World | None, dict[str, Any], dict[str, Any]]:
    """A world's training loop: the trained network, its world, the settings and the training
    statistics (an environment's is :func:`hula_service.learn.dqn_env.fit_env`)."""
    # Same-step autoreset: an ended episode's last observation comes in infos["final_obs"].
    world = training_world(config.settings, observation="window", window=config.window)
    n_actions, name = Algo(config.algo).n_actions, world.name
    base = training_env(config.settings, world, max_episode_steps=config.max_episode_steps)
    # Needs gymnasium 1.4, the first whose vector RecordEpisodeStatistics knows same-step autoreset.
    env = RecordEpisodeStatistics(base, buffer_length=100)
    obs_size = math.prod(base.single_observation_space.shape or (1,))
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, 2]))
    gen = torch.Generator().manual_seed(config.seed)
    net = Network(obs_size, config.layers, n_actions, shared_trunk=config.one_trunk, generator=gen)
    target = Network(
        obs_size, config.layers, n_actions, shared_trunk=config.one_trunk, generator=gen
    )
    target.load_state_dict(net.state_dict())
    optim = torch.optim.Adam(net.parameters(), lr=config.lr, foreach=True)
    buffer_size = int(config._resolved("buffer_size"))
    starts = int(config._resolved("learning_starts"))
    buffer = ReplayBuffer(buffer_size, obs_size)
    scale, total, lr_final = config.scale, config.n_episodes, config.step_size_final
    g, lam = config.discount, config.lam
    averaged = AveragedModel(net) if config.average_share > 0 else None
    average_from = (1.0 - config.average_share) * total

    # Per-copy episode in progress: observations, actions, scaled rewards, next observations.
    paths: list[list[list[Any]]] = [[[], [], [], []] for _ in range(config.num_envs)]
    obs, _ = env.reset(seed=config.seed)
    episodes = steps = updates = 0
    loss_q = loss_m = float("nan")
    losses: list[float] = []
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny networks: threads cost more than they give
    start = time.perf_counter()
    try:
        with progress_bar(total=total, desc=f"dqn {config.algo} {name}", enabled=progress) as bar:
            while episodes < total:
                flat = torch.from_numpy(obs.reshape(config.num_envs, -1).astype(np.float32))
                with torch.no_grad():
                    actions = net.q(flat).argmax(dim=1).numpy()
                explore = np.flatnonzero(rng.random(config.num_envs) < config.epsilon(episodes))
                actions[explore] = rng.integers(0, n_actions, size=len(explore))
                nxt, reward, terminated, truncated, infos = env.step(actions)
                ended = terminated | truncated
                final = nxt
                if "final_obs" in infos:  # the ended copies' last observations, before reset
                    final = nxt.copy()
                    final[ended] = np.stack(infos["final_obs"][ended])
                for i in range(config.num_envs):
                    path = paths[i]
                    path[0].append(flat[i])
                    path[1].append(int(actions[i]))
                    path[2].append(float(reward[i]) / scale)
                    path[3].append(final[i].reshape(-1))
                    if ended[i]:
                        stop = bool(terminated[i]) or not config.bootstrap_truncated
                        _store_episode(buffer, target, path, stop, g, lam)
                        paths[i] = [[], [], [], []]
                episodes = int(env.episode_count)
                bar.update(min(episodes, total) - bar.n)
                obs = nxt
                steps += config.num_envs
                warm = buffer.size >= min(starts, buffer_size)
                if lr_final != 1.0:
                    done = min(episodes / total, 1.0)
                    for group in optim.param_groups:
                        group["lr"] = config.lr * (1.0 - (1.0 - lr_final) * done)
                for _ in range(config.updates_per_step if warm else 0):
                    o, a, q_t, m_t = buffer.sample(config.batch_size, gen)
                    q_pred, m_pred = net(o)
                    lq = nn.functional.mse_loss(q_pred.gather(1, a[:, None]).squeeze(1), q_t)
                    lm = nn.functional.mse_loss(m_pred.gather(1, a[:, None]).squeeze(1), m_t)
                    optim.zero_grad()
                    (lq + lm).backward()  # type: ignore[no-untyped-call]
                    optim.step()
                    loss_q, loss_m = lq.item(), lm.item()
                    losses.append(loss_q + loss_m)
                    updates += 1
                    if updates % config.target_sync == 0:
                        target.load_state_dict(net.state_dict())
                    if averaged is not None and episodes >= average_from and updates % 10 == 0:
                        averaged.update_parameters(net)
                if env.return_queue and bar.n % 50 == 0:
                    bar.set_postfix(
                        ret=f"{np.mean(env.return_queue):.1f}", loss=f"{loss_q + loss_m:.4f}"
                    )
    finally:
        torch.set_num_threads(threads)
    wall = time.perf_counter() - start
    stats = {
        "env_steps": steps,
        "episodes": episodes,
        "gradient_updates": updates,
        "wall_time_s": round(wall, 3),
        "expert_calls": _expert_calls(config, base),
        "final_loss_q": loss_q,
        "final_loss_m": loss_m,
        "loss_first_100": float(np.mean(losses[:100])) if losses else float("nan"),
        "loss_last_100": float(np.mean(losses[-100:])) if losses else float("nan"),
        "mean_return_last_100": (
            float(np.mean(env.return_queue)) if env.return_queue else float("nan")
        ),
    }
    if averaged is not None:
        stats["weights_averaged"] = int(averaged.n_averaged)
        if stats["weights_averaged"] > 0:  # else no update came after average_from
            net.load_state_dict(averaged.module.state_dict())
    env.close()
    settings = asdict(config)
    settings["hidden"] = list(config.layers)
    # a world's settings as they were before environments (the reproduction's run keys)
    for later in ("env", "expert", "steps", "n_step", "double_q", "normalize", "variance"):
        del settings[later]
    if settings["lr_final"] == 1.0:
        del settings["lr_final"]
    if settings["average"] == 0.0:
        del settings["average"]
    return net, world, settings, stats


def _expert_calls(config: DQNConfig, env: Any) -> int:
    """Expert calls made in training, the vector env's count."""
    return int(getattr(env, "total_calls", 0))


def _store_episode(
    buffer: ReplayBuffer,
    target: Network,
    path: list[list[Any]],
    stop: bool,
    gamma: float,
    lam: float,
) -> None:
    """Turn a finished episode into lambda-return targets; ``stop``: no bootstrap at its end."""
    obs = torch.stack(path[0])
    actions = torch.tensor(path[1], dtype=torch.int64)
    rewards = torch.tensor(path[2])
    with torch.no_grad():
        nxt = torch.from_numpy(np.stack(path[3]).astype(np.float32))
        q_next, m_next = target(nxt)
        a_next = q_next.argmax(dim=1, keepdim=True)
        qn, mn = q_next.gather(1, a_next).squeeze(1), m_next.gather(1, a_next).squeeze(1)
    q_t, m_t = lambda_targets(rewards, qn, mn, stop, gamma, lam)
    buffer.add(obs, actions, q_t, m_t)
