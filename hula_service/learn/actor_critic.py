"""HULA for continuous actions: TD3 with two more critics, the deployed policy's Q and the
second moment M of its return. Read top to bottom.

Why TD3 (Fujimoto et al., 2018) rather than SAC: the deployed robot acts deterministically, and
TD3's actor is that deterministic policy; its Q and M are the moments of the return of the very
policy that will ask, with no entropy bonus to take out. Four networks of the observation and
the command are stacked, so one batched product per layer runs them all:

- TD3's twins Q1 and Q2 train the actor: ``Q1, Q2 <- r + gamma min(Q1', Q2')(s', a'+eps)``,
  at the target actor's command smoothed by TD3's target noise (a regularizer of the actor);
- Q and M evaluate the deployed policy, at the target actor's own next command ``a'`` (no
  noise: the robot adds none):

      Q <- r + gamma Q'(s', a')         M <- r^2 + 2 gamma r Q' + gamma^2 max(M', Q'^2)

  the paper's corrected M update (its printed one squares the wrong term:
  ``../shared/reference``), its Q' being the Q that the variance ``max(M - Q^2, 0)`` subtracts:
  both are moments of one return. ``max(M', Q'^2)`` keeps the bootstrapped variance
  non-negative. ``variance="direct"`` (the default) learns the variance ``V = M - Q^2`` itself,
  by the law of total variance, ``V <- (r + gamma Q'(s', a') - Qt(s, a))^2 + gamma^2 V'``: M's
  update less ``Q(s, a)^2``, without its term ``2 Q delta`` that is zero on average but large
  where |Q| is. ``Qt(s, a)`` is the target network's, as ``Q'``: the two share their errors
  between neighbouring states, which cancel in the difference (with the online Q(s, a), a
  balanced pendulum's learned variance had a median of 215, the Monte Carlo's 5).

Every target is zero after a terminal and bootstrapped after a truncation (the episode limit is
not the task's end).

``algo="penalty"`` trains the penalty baseline, with a hybrid action: the command, and whether
to call the expert (:class:`~hula_service.learn.continuous_call.ContinuousExpertCall`: the
expert holds control for ``call_steps`` steps at ``call_cost``). The critics read the call as
one more input, -1 or +1; the agent calls where the twins' ``min(Q1, Q2)`` is higher with it
(as a DQN picks its call action), explores the choice epsilon-greedily, and every target takes
the better choice at the next state. The actor's gradient through a switch at 0 would be
zero almost everywhere, hence no ask output on the actor. A call is one semi-Markov step whose
next state is discounted by ``gamma ** steps``.

The twins' disagreement ``|Q1 - Q2|`` is served too, a heuristic of uncertainty that TD3
gives for free.

Scales: Q is learned in units of a return scale picked from the warm-up (a quantile of its
discounted returns-to-go), M in its square, so both are of order 1 whatever the rewards; the
observations are mapped into [-1, 1] over the warm-up's range (as the DQN's); the critics
read the command in [-1, 1] (the actor's tanh output), which the policy rescales to the bounds.
Both scalings are folded into the first layers at the end, so the saved policy reads raw
observations. The saved critics are the target networks, a Polyak average of the online ones:
their noise averages out.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from numpy.typing import NDArray
from torch import nn

from hula_envs.envspec import EnvSpec
from hula_service.learn.actor_critic_networks import (
    StackedCritics,
    actor_network,
    scale_head,
    soft_update,
)
from hula_service.learn.continuous_artifact import continuous_policy
from hula_service.learn.dqn_env import observation_bounds, observation_scaling, return_scale_of
from hula_service.learn.nstep import TransitionBuffer, info_values
from hula_service.learn.report import TrainingReport
from hula_service.policies.actionbox import ActionBox
from hula_service.policies.continuous import CRITICS, VARIANCES, ContinuousPolicy
from hula_service.progress import progress_bar

CONTINUOUS_STEPS = 50_000
"""The budget in env steps when ``steps`` is not given."""
RECENT_ROWS = 2_500
"""Vector steps of the warm-up whose returns-to-go set the return scale."""
UNIT_RATE = 1e-3
"""Step of the running mean square of the fourth critic's targets, which sets its unit."""
MAX_THREADS = 2
"""Torch threads by default: four critics of [256, 256] update 1.35x faster on two than on
one (measured on 2 cores); a pool's workers get one (``OMP_NUM_THREADS=1``)."""


@dataclass(frozen=True)
class ContinuousConfig:
    """Settings of a run of HULA for continuous actions (TD3 with an M critic). The defaults
    are one set for any env with a bounded ``Box`` action space, in line with CleanRL's and
    SB3's TD3."""

    env: EnvSpec
    """The Gymnasium environment (its action space a ``Box`` with finite bounds)."""
    steps: int = CONTINUOUS_STEPS
    """Env steps of training, over all copies."""
    seed: int = 0
    """Seeds the environment, the exploration and the initial weights."""
    num_envs: int = 1
    """Copies of the env stepped at once; each vector step makes ``num_envs`` updates."""
    gamma: float = 0.99
    """Discount of the return whose moments Q and M are."""
    hidden_actor: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the actor."""
    hidden_critic: tuple[int, ...] = (256, 256)
    """Hidden layer widths of each critic."""
    lr_actor: float = 1e-3
    """Adam's step size for the actor."""
    lr_critic: float = 1e-3
    """Adam's step size for the critics."""
    batch_size: int = 128
    """Transitions per gradient update (TD3's paper: 100; CleanRL's 256 doubles the critics'
    work for the same return on Pendulum)."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions (capped at the budget)."""
    learning_starts: int | None = None
    """Uniformly random steps before learning; ``None``: 10,000, at most 5% of the budget."""
    tau: float = 0.005
    """Polyak step of the target networks."""
    policy_delay: int = 2
    """Critic updates per actor (and target) update."""
    exploration_noise: float = 0.1
    """Gaussian noise of the command while training, in the actor's [-1, 1] units."""
    target_noise: float = 0.2
    """TD3's smoothing noise of the target's next command ..."""
    target_noise_clip: float = 0.5
    """... clipped to this."""
    variance: str = "direct"
    """What the fourth critic learns: ``direct``, the variance itself by the law of total
    variance about the target Q (M = Q^2 + V); ``moment``, the second moment M by the paper's
    corrected update, whose ``M - Q^2`` is a small difference of large numbers."""
    normalize: bool = True
    """Map observations into [-1, 1] over the warm-up's range."""
    return_scale: float | None = None
    """Q's unit; ``None``: picked from the warm-up's returns."""
    call_steps: int | None = None
    """Steps one expert call lasts (at deployment, and in the penalty agent's training);
    ``None``: the env's half second of control (``hula_envs.control_experts.call_steps_for``)."""
    algo: str = "hula"
    """``hula``: no expert in training. ``penalty``: the baseline HULA is compared with, whose
    action is the command and whether to call the expert, at ``call_cost``."""
    call_cost: float = 1.0
    """Penalty baseline only: subtracted from the reward of each call in training."""
    call_exploration: float = 0.1
    """Penalty baseline only: chance of a random call choice (a coin) after the warm-up,
    which makes it at random throughout."""
    expert: str | None = None
    """Penalty baseline only: the expert, ``module:callable`` (imported); ``None``: the env's
    shipped one (``hula_envs.experts.default_expert``)."""
    threads: int | None = None
    """Torch threads of the updates; ``None``: torch's count (the cores, or
    ``OMP_NUM_THREADS``), at most ``MAX_THREADS``. Results are seeded for a given count."""

    def __post_init__(self) -> None:
        if not isinstance(self.env, EnvSpec):
            raise ValueError("env must be an EnvSpec")
        if self.algo not in ("hula", "penalty"):
            raise ValueError(f"algo must be 'hula' or 'penalty', got {self.algo!r}")
        for name in ("call_cost", "call_exploration"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{name} must be a number, got {value!r}")
        if self.algo != "penalty" and (
            self.expert is not None or self.call_cost != 1.0 or self.call_exploration != 0.1
        ):
            raise ValueError("call_cost, call_exploration and expert apply to algo 'penalty'")
        if not math.isfinite(self.call_cost):
            raise ValueError(f"call_cost must be a finite number, got {self.call_cost!r}")
        if not 0.0 <= self.call_exploration <= 1.0:
            raise ValueError(f"call_exploration must be in [0, 1], got {self.call_exploration!r}")
        for name in ("steps", "num_envs", "batch_size", "buffer_size", "policy_delay"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma!r}")
        if self.threads is not None and (
            not isinstance(self.threads, int) or isinstance(self.threads, bool) or self.threads < 1
        ):
            raise ValueError(f"threads must be a positive integer or None, got {self.threads!r}")
        if self.variance not in VARIANCES:
            raise ValueError(f"variance must be one of {list(VARIANCES)}, got {self.variance!r}")
        for name in ("lr_actor", "lr_critic", "tau"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in (0, 1], got {getattr(self, name)!r}")
        for name in ("exploration_noise", "target_noise", "target_noise_clip"):
            if not 0.0 <= getattr(self, name) < math.inf:
                raise ValueError(f"{name} must be a non-negative number")
        for name in ("hidden_actor", "hidden_critic"):
            widths = getattr(self, name)
            if not widths or not all(isinstance(h, int) and h > 0 for h in widths):
                raise ValueError(f"{name} must list positive layer widths, got {widths!r}")
        if self.return_scale is not None and not (
            math.isfinite(self.return_scale) and self.return_scale > 0
        ):
            raise ValueError("return_scale must be a positive number")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        for name, low in (("learning_starts", 0), ("call_steps", 1)):
            value = getattr(self, name)
            if value is not None and (
                not isinstance(value, int) or isinstance(value, bool) or value < low
            ):
                raise ValueError(f"{name} must be None or an integer >= {low}, got {value!r}")

    @property
    def starts(self) -> int:
        given = self.learning_starts
        return max(self.num_envs, given if given is not None else min(10_000, self.steps // 20))


def train_continuous(config: ContinuousConfig, *, progress: bool = True) -> ContinuousPolicy:
    """Train HULA for continuous actions on ``config.env`` and return its policy (builds the
    environment: imports the modules its spec names)."""
    spec = config.env
    penalty = config.algo == "penalty"
    probe = spec.make_env()
    try:
        space = probe.action_space
        if not isinstance(space, spaces.Box):
            raise ValueError(f"HULA for continuous actions needs a Box action space, got {space}")
        box = ActionBox.from_gym(space)  # the commands (a clear error for unbounded ones)
        call_steps = config.call_steps if config.call_steps is not None else _call_steps(probe)
    finally:
        probe.close()
    wrap = _call_wrapper(config, call_steps) if penalty else None
    env = spec.make_vec(config.num_envs, flatten=True, wrap=wrap)  # same-step autoreset
    space = env.single_action_space
    n_envs, act_size = config.num_envs, box.size
    ask = int(penalty)  # the call, one more input of the critics
    obs_size = math.prod(env.single_observation_space.shape or (1,))
    low, high = observation_bounds(env.single_observation_space, obs_size)

    rng = np.random.default_rng(np.random.SeedSequence([config.seed, 3]))
    gen = torch.Generator().manual_seed(config.seed)
    torch_rng = torch.Generator().manual_seed(config.seed + 1)
    actor = actor_network([obs_size, *config.hidden_actor, act_size], gen)
    sizes = [obs_size + act_size + ask, *config.hidden_critic, 1]
    critics = StackedCritics(len(CRITICS), sizes, gen)
    actor_t = actor_network([obs_size, *config.hidden_actor, act_size], gen)
    critics_t = StackedCritics(len(CRITICS), sizes, gen)
    actor_t.load_state_dict(actor.state_dict())
    critics_t.load_state_dict(critics.state_dict())
    opt_actor = torch.optim.Adam(actor.parameters(), lr=config.lr_actor, fused=True)
    opt_critic = torch.optim.Adam(critics.parameters(), lr=config.lr_critic, fused=True)
    capacity = min(config.buffer_size, config.steps + n_envs)
    buffer = TransitionBuffer(capacity, n_envs, obs_size, action_size=act_size + ask)
    report = TrainingReport(n_envs, config.steps, "step")
    gamma, starts = config.gamma, config.starts
    direct = config.variance == "direct"
    scale = config.return_scale
    unit_v, mean_square = 1.0, None  # the fourth critic's unit (in the return scale's square)
    center = np.zeros(obs_size, dtype=np.float32)
    width = np.ones(obs_size, dtype=np.float32)
    shaped = (n_envs, *box.shape)

    obs, _ = env.reset(seed=config.seed)
    steps = updates = 0
    finite = True
    loss_q = loss_m = loss_pi = float("nan")
    threads = torch.get_num_threads()
    torch.set_num_threads(config.threads or min(MAX_THREADS, threads))
    start = time.perf_counter()
    try:
        with progress_bar(
            total=config.steps, desc=f"td3 hula {spec.name}", enabled=progress, unit="step"
        ) as bar:
            while steps < config.steps and finite:
                flat = obs.reshape(n_envs, -1).astype(np.float32)
                x = torch.from_numpy((flat - center) / width)
                if steps < starts:
                    unit = rng.uniform(-1.0, 1.0, size=(n_envs, act_size))
                else:
                    with torch.no_grad():
                        unit = actor(x).numpy()
                    unit = np.clip(
                        unit + rng.normal(0.0, config.exploration_noise, unit.shape), -1.0, 1.0
                    )
                command = box.from_unit(unit).reshape(n_envs, -1)
                if penalty:
                    calls = _call_choice(critics, x, unit, rng, config, warm=steps < starts)
                    unit = np.concatenate([unit, calls[:, None]], axis=1)
                    command = np.concatenate([command, calls[:, None]], axis=1)
                else:
                    command = command.reshape(shaped)
                nxt, reward, terminated, truncated, infos = buffer.step_into(
                    env, flat, command.astype(space.dtype), unit.astype(np.float32)
                )
                taken = int(buffer.duration[(buffer.pos - 1) % buffer.rows].sum())
                steps += taken
                if penalty:  # the env's own rewards, not the call's discounted sum less its cost
                    reward = info_values(infos, terminated | truncated, "env_reward", reward)
                report.step(reward, terminated, truncated, infos, learning=steps >= starts)
                obs = nxt
                bar.update(min(steps, config.steps) - bar.n)
                if steps < starts:
                    continue
                if updates == 0:  # the warm-up is over: what its random steps tell
                    if config.normalize:
                        center, width = observation_scaling(buffer.obs[: buffer.filled], low, high)
                    if scale is None:
                        scale = return_scale_of(buffer, gamma, RECENT_ROWS)
                for _ in range(taken):  # one update per env step, a call's steps included
                    o, u, r, o2, term, took = buffer.sample_one_step(config.batch_size, rng)
                    xo = torch.from_numpy((o - center) / width)
                    xo2 = torch.from_numpy((o2 - center) / width)
                    ua = torch.from_numpy(u)
                    rs = torch.from_numpy(r / np.float32(scale))
                    live = torch.from_numpy((~term).astype(np.float32))
                    # gamma per step of the env: a call's next state is ``took`` steps on
                    # (powers in float64, rounded once: gamma**2 is HULA's float32(0.9801))
                    powers = took.astype(np.float64)
                    gk = torch.from_numpy((gamma**powers).astype(np.float32))
                    gk2 = torch.from_numpy((gamma ** (2 * powers)).astype(np.float32))
                    with torch.no_grad():
                        twins, q0, m0 = _next_values(
                            actor_t, critics_t, xo2, penalty, config, torch_rng
                        )
                        m0 = m0 * unit_v
                        y = rs + gk * live * twins
                        g = rs + gk * live * q0  # the deployed policy's one-step return
                        if not direct:  # the paper's corrected M update
                            z = rs * rs + live * (
                                2 * gk * rs * q0 + gk2 * torch.maximum(m0, q0 * q0)
                            )
                    pred = critics(torch.cat([xo, ua], dim=1))
                    if direct:  # the law of total variance, about the target Q(s, a)
                        with torch.no_grad():
                            q_here = critics_t(torch.cat([xo, ua], dim=1), slice(2, 3))[0]
                            z = (g - q_here) ** 2 + live * gk2 * m0.clamp(min=0.0)
                    lq = ((pred[0] - y) ** 2).mean() + ((pred[1] - y) ** 2).mean()
                    lq = lq + ((pred[2] - g) ** 2).mean()
                    lm = ((pred[3] - z / unit_v) ** 2).mean()
                    opt_critic.zero_grad()
                    (lq + lm).backward()
                    opt_critic.step()
                    loss_q, loss_m = lq.item() / 3, lm.item() * unit_v**2
                    unit_v, mean_square = _rescaled_unit(
                        critics, critics_t, unit_v, mean_square, float((z * z).mean())
                    )
                    updates += 1
                    if not (math.isfinite(loss_q) and math.isfinite(loss_m)):
                        finite = False
                        break
                    if updates % config.policy_delay == 0:
                        critics.requires_grad_(False)  # the actor's gradient only
                        inputs = _inputs(xo, actor(xo), -1.0 if penalty else None)
                        lpi = -critics(inputs, slice(0, 1)).mean()
                        opt_actor.zero_grad()
                        lpi.backward()
                        critics.requires_grad_(True)
                        opt_actor.step()
                        loss_pi = lpi.item()
                        soft_update(actor_t, actor, config.tau)
                        soft_update(critics_t, critics, config.tau)
                if report.maybe_point(steps, steps):
                    bar.set_postfix(report.postfix(), refresh=False)
            report.point(steps)
        made = int(sum(env.get_attr("calls"))) if penalty else 0
    finally:
        torch.set_num_threads(threads)
        env.close()
    wall = time.perf_counter() - start
    losses = {"final_loss_q": loss_q, "final_loss_m": loss_m, "final_loss_actor": loss_pi}
    stats = report.summary(
        env_steps=steps,
        updates=updates,
        wall=wall,
        expert_calls=made,
        finite_loss=finite,
        losses=losses,
    )
    scale_head(critics_t, len(CRITICS) - 1, unit_v)  # the saved M (or V): the scale's square
    scaling = (center, width, scale or 1.0)
    return continuous_policy(config, actor, critics_t, scaling, stats, box, call_steps)


def _rescaled_unit(
    critics: StackedCritics,
    critics_t: StackedCritics,
    unit: float,
    mean_square: float | None,
    batch_square: float,
) -> tuple[float, float]:
    """The fourth critic's new unit, the root of its targets' running mean square, its
    outputs kept as they were (PopArt's scale, van Hasselt et al. 2016). A variance far below
    the return's square would otherwise be regressed on targets near 0, which an Adam step
    reaches by silencing the critic's ReLUs: a pendulum's kept 2 of 256 alive."""
    mean_square = batch_square if mean_square is None else mean_square
    mean_square += UNIT_RATE * (batch_square - mean_square)
    new = math.sqrt(mean_square) + 1e-8
    if math.isfinite(new):
        for net in (critics, critics_t):
            scale_head(net, len(CRITICS) - 1, unit / new)
        unit = new
    return unit, mean_square


def _inputs(x: torch.Tensor, unit: torch.Tensor, call: float | None) -> torch.Tensor:
    """The critics' input: observation, command and (the penalty agent's) call, -1 or +1."""
    if call is None:
        return torch.cat([x, unit], dim=1)
    return torch.cat([x, unit, torch.full((len(x), 1), call)], dim=1)


def _next_values(
    actor_t: nn.Sequential,
    critics_t: StackedCritics,
    x2: torch.Tensor,
    penalty: bool,
    config: ContinuousConfig,
    torch_rng: torch.Generator,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """At the next states: the twins' ``min(Q1, Q2)`` at TD3's smoothed next command (the
    actor's regularizer), and the deployed policy's Q and M at the target actor's own, which
    adds no noise; for the penalty agent, each at its better call. One pass over all."""
    clean = actor_t(x2)
    noise = torch.randn(clean.shape, generator=torch_rng) * config.target_noise
    noise = noise.clamp(-config.target_noise_clip, config.target_noise_clip)
    u2 = (clean + noise).clamp(-1.0, 1.0)
    if not penalty:  # the twins at the smoothed command, Q and M at the clean one: one pass
        smoothed, exact = _inputs(x2, u2, None), _inputs(x2, clean, None)
        out = critics_t(torch.stack([smoothed, smoothed, exact, exact]))
        return torch.minimum(out[0], out[1]), out[2], out[3]
    choices = (-1.0, 1.0)
    rows = [_inputs(x2, u, c) for c in choices for u in (u2, clean)]
    out = critics_t(torch.cat(rows)).reshape(len(CRITICS), len(choices), 2, len(x2))
    twins = torch.minimum(out[0], out[1])  # (choices, smoothed|clean, n)
    pick = (twins[1, 1] > twins[0, 1]).long()[None]  # the call, at the clean command
    q0 = out[2, :, 1].gather(0, pick)[0]
    m0 = out[3, :, 1].gather(0, pick)[0]
    return twins[:, 0].max(dim=0).values, q0, m0


def _call_choice(
    critics: StackedCritics,
    x: torch.Tensor,
    unit: NDArray[Any],
    rng: np.random.Generator,
    config: ContinuousConfig,
    *,
    warm: bool,
) -> NDArray[np.float64]:
    """The penalty agent's calls, -1 or +1: where ``min(Q1, Q2)`` is higher with one, with a
    random choice at a chance of ``call_exploration`` (always during the warm-up)."""
    with torch.no_grad():
        u = torch.from_numpy(unit.astype(np.float32))
        both = critics(torch.cat([_inputs(x, u, -1.0), _inputs(x, u, 1.0)]), slice(0, 2))
        twins = torch.minimum(both[0], both[1]).reshape(2, len(x))
        calls = np.where((twins[1] > twins[0]).numpy(), 1.0, -1.0)
    coin = rng.random(len(x)) < (1.0 if warm else config.call_exploration)
    calls[coin] = rng.choice([-1.0, 1.0], size=int(coin.sum()))
    return calls


def _call_wrapper(config: ContinuousConfig, call_steps: int) -> Any:
    """What wraps each copy for the penalty agent: its call and the expert."""
    from hula_service.learn.continuous_call import ContinuousExpertCall
    from hula_service.learn.expert_call import expert_for

    make_expert = expert_for(config.expert)
    return lambda e: ContinuousExpertCall(
        e, make_expert(e), call_cost=config.call_cost, call_steps=call_steps, gamma=config.gamma
    )


def _call_steps(env: Any) -> int:
    from hula_envs.control_experts import call_steps_for

    return int(call_steps_for(env))
