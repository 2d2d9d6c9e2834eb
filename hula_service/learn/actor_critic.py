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
  non-negative. ``variance="direct"`` learns the variance itself instead, by the law of total
  variance, ``V <- (r + gamma Q' - Q(s, a))^2 + gamma^2 V'``: the same recursion written about
  Q, whose targets do not carry the ``2 gamma r Q'`` term's noise where |Q| is large.

Every target is zero after a terminal and bootstrapped after a truncation (the episode limit is
not the task's end). The twins' disagreement ``|Q1 - Q2|`` is served too, a heuristic of
uncertainty that TD3 gives for free.

Scales: Q is learned in units of a return scale picked from the warm-up (a quantile of its
discounted returns-to-go), M in its square, so both are of order 1 whatever the rewards; the
observations are mapped into [-1, 1] over the warm-up's range (as the DQN's); the critics
read the command in [-1, 1] (the actor's tanh output), which the policy rescales to the bounds.
Both scalings are folded into the first layers at the end, so the saved policy reads raw
observations. The saved critics are the target networks, a Polyak average of the online ones:
their noise averages out.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from hula_envs.envspec import EnvSpec
from hula_service.learn.dqn_env import observation_bounds, observation_scaling, return_scale_of
from hula_service.learn.nstep import TransitionBuffer
from hula_service.learn.report import TrainingReport
from hula_service.policies.actionbox import ActionBox
from hula_service.policies.continuous import CRITICS, VARIANCES, ContinuousPolicy
from hula_service.policies.spaces import ObservationSpace
from hula_service.progress import progress_bar

CONTINUOUS_STEPS = 50_000
"""The budget in env steps when ``steps`` is not given."""
RECENT_ROWS = 2_500
"""Vector steps of the warm-up whose returns-to-go set the return scale."""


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
    batch_size: int = 256
    """Transitions per gradient update."""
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
    variance: str = "moment"
    """What the third critic learns: ``moment``, the second moment M by the paper's corrected
    update; ``direct``, the variance itself by the law of total variance."""
    normalize: bool = True
    """Map observations into [-1, 1] over the warm-up's range."""
    return_scale: float | None = None
    """Q's unit; ``None``: picked from the warm-up's returns."""
    call_steps: int | None = None
    """Steps one expert call lasts at deployment; ``None``: the env's half second of control
    (``hula_envs.control_experts.call_steps_for``)."""
    algo: str = "hula"
    """Only ``hula`` for continuous actions."""

    def __post_init__(self) -> None:
        if not isinstance(self.env, EnvSpec):
            raise ValueError("env must be an EnvSpec")
        if self.algo != "hula":
            raise ValueError(f"continuous actions are trained with algo 'hula', not {self.algo!r}")
        for name in ("steps", "num_envs", "batch_size", "buffer_size", "policy_delay"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma!r}")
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


def _init(module: nn.Module, generator: torch.Generator) -> None:
    """PyTorch's default bounds, drawn from our generator."""
    with torch.no_grad():
        for layer in module.modules():
            if isinstance(layer, nn.Linear):
                bound = 1.0 / math.sqrt(layer.in_features)
                nn.init.uniform_(layer.weight, -bound, bound, generator=generator)
                nn.init.uniform_(layer.bias, -bound, bound, generator=generator)


def actor_network(sizes: list[int], generator: torch.Generator) -> nn.Sequential:
    """Linear layers with ReLUs between them (indices 0, 2, ...) and a tanh at the end."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        layers.append(nn.ReLU() if i < len(sizes) - 2 else nn.Tanh())
    net = nn.Sequential(*layers)
    _init(net, generator)
    return net


class StackedCritics(nn.Module):
    """``k`` MLPs of one shape as stacked weights ``(k, in, out)``: one batched product per
    layer runs them all."""

    def __init__(self, k: int, sizes: list[int], generator: torch.Generator) -> None:
        super().__init__()
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for i, o in itertools.pairwise(sizes):
            bound = 1.0 / math.sqrt(i)
            w = torch.empty(k, i, o).uniform_(-bound, bound, generator=generator)
            b = torch.empty(k, 1, o).uniform_(-bound, bound, generator=generator)
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))
        self.k = k

    def forward(self, x: torch.Tensor, heads: slice = slice(None)) -> torch.Tensor:
        """The ``heads`` critics at the inputs ``x`` ``(batch, in)``: ``(len(heads), batch)``."""
        h = x.unsqueeze(0).expand(len(range(self.k)[heads]), *x.shape)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = torch.baddbmm(b[heads], h, w[heads])
            if i < last:
                h = torch.relu(h)
        return h.squeeze(-1)


def _soft_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    with torch.no_grad():
        for t, o in zip(target.parameters(), online.parameters(), strict=True):
            t.lerp_(o, tau)


def train_continuous(config: ContinuousConfig, *, progress: bool = True) -> ContinuousPolicy:
    """Train HULA for continuous actions on ``config.env`` and return its policy (builds the
    environment: imports the modules its spec names)."""
    spec = config.env
    env = spec.make_vec(config.num_envs, flatten=True)  # same-step autoreset
    space = env.single_action_space
    try:
        if not isinstance(space, spaces.Box):
            raise ValueError(f"HULA for continuous actions needs a Box action space, got {space}")
        box = ActionBox.from_gym(space)
    except ValueError:
        env.close()
        raise
    n_envs, act_size = config.num_envs, box.size
    obs_size = math.prod(env.single_observation_space.shape or (1,))
    low, high = observation_bounds(env.single_observation_space, obs_size)

    rng = np.random.default_rng(np.random.SeedSequence([config.seed, 3]))
    gen = torch.Generator().manual_seed(config.seed)
    torch_rng = torch.Generator().manual_seed(config.seed + 1)
    actor = actor_network([obs_size, *config.hidden_actor, act_size], gen)
    critics = StackedCritics(len(CRITICS), [obs_size + act_size, *config.hidden_critic, 1], gen)
    actor_t = actor_network([obs_size, *config.hidden_actor, act_size], gen)
    critics_t = StackedCritics(len(CRITICS), [obs_size + act_size, *config.hidden_critic, 1], gen)
    actor_t.load_state_dict(actor.state_dict())
    critics_t.load_state_dict(critics.state_dict())
    opt_actor = torch.optim.Adam(actor.parameters(), lr=config.lr_actor)
    opt_critic = torch.optim.Adam(critics.parameters(), lr=config.lr_critic)
    capacity = min(config.buffer_size, config.steps + n_envs)
    buffer = TransitionBuffer(capacity, n_envs, obs_size, action_size=act_size)
    report = TrainingReport(n_envs, config.steps, "step")
    gamma, starts = config.gamma, config.starts
    direct = config.variance == "direct"
    scale = config.return_scale
    center = np.zeros(obs_size, dtype=np.float32)
    width = np.ones(obs_size, dtype=np.float32)
    shaped = (n_envs, *box.shape)

    obs, _ = env.reset(seed=config.seed)
    steps = updates = 0
    finite = True
    loss_q = loss_m = loss_pi = float("nan")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small networks: threads cost more than they give
    start = time.perf_counter()
    try:
        with progress_bar(
            total=config.steps, desc=f"td3 hula {spec.name}", enabled=progress, unit="step"
        ) as bar:
            while steps < config.steps and finite:
                flat = obs.reshape(n_envs, -1).astype(np.float32)
                if steps < starts:
                    unit = rng.uniform(-1.0, 1.0, size=(n_envs, act_size))
                else:
                    with torch.no_grad():
                        unit = actor(torch.from_numpy((flat - center) / width)).numpy()
                    unit = np.clip(
                        unit + rng.normal(0.0, config.exploration_noise, unit.shape), -1.0, 1.0
                    )
                command = box.from_unit(unit).reshape(shaped).astype(space.dtype)
                nxt, reward, terminated, truncated, infos = buffer.step_into(
                    env, flat, command, unit.astype(np.float32)
                )
                steps += n_envs
                report.step(reward, terminated, truncated, infos, learning=steps >= starts)
                obs = nxt
                bar.update(n_envs)
                if steps < starts:
                    continue
                if updates == 0:  # the warm-up is over: what its random steps tell
                    if config.normalize:
                        center, width = observation_scaling(buffer.obs[: buffer.filled], low, high)
                    if scale is None:
                        scale = return_scale_of(buffer, gamma, RECENT_ROWS)
                for _ in range(n_envs):
                    o, u, r, o2, term = buffer.sample_one_step(config.batch_size, rng)
                    xo = torch.from_numpy((o - center) / width)
                    xo2 = torch.from_numpy((o2 - center) / width)
                    ua = torch.from_numpy(u)
                    rs = torch.from_numpy(r / np.float32(scale))
                    live = torch.from_numpy((~term).astype(np.float32))
                    with torch.no_grad():
                        # The twins' target at TD3's smoothed next command (the actor's
                        # regularizer); the deployed policy's Q and M at the target actor's
                        # own, which adds no noise: one pass over both.
                        clean = actor_t(xo2)
                        noise = torch.randn(u.shape, generator=torch_rng) * config.target_noise
                        noise = noise.clamp(-config.target_noise_clip, config.target_noise_clip)
                        u2 = (clean + noise).clamp(-1.0, 1.0)
                        both = torch.cat([xo2, xo2]), torch.cat([u2, clean])
                        nxt_all = critics_t(torch.cat(both, dim=1))
                        nxt, at_clean = nxt_all[:, : len(o)], nxt_all[:, len(o) :]
                        y = rs + gamma * live * torch.minimum(nxt[0], nxt[1])
                        q0, m0 = at_clean[2], at_clean[3]
                        g = rs + gamma * live * q0  # the deployed policy's one-step return
                        if not direct:  # the paper's corrected M update
                            z = rs * rs + live * (
                                2 * gamma * rs * q0 + gamma**2 * torch.maximum(m0, q0 * q0)
                            )
                    pred = critics(torch.cat([xo, ua], dim=1))
                    if direct:  # the law of total variance, about the current Q(s, a)
                        with torch.no_grad():
                            z = (g - pred[2]) ** 2 + live * gamma**2 * m0.clamp(min=0.0)
                    lq = ((pred[0] - y) ** 2).mean() + ((pred[1] - y) ** 2).mean()
                    lq = lq + ((pred[2] - g) ** 2).mean()
                    lm = ((pred[3] - z) ** 2).mean()
                    opt_critic.zero_grad()
                    (lq + lm).backward()
                    opt_critic.step()
                    loss_q, loss_m = lq.item() / 3, lm.item()
                    updates += 1
                    if not (math.isfinite(loss_q) and math.isfinite(loss_m)):
                        finite = False
                        break
                    if updates % config.policy_delay == 0:
                        q1 = critics(torch.cat([xo, actor(xo)], dim=1), slice(0, 1))
                        lpi = -q1.mean()
                        opt_actor.zero_grad()
                        lpi.backward()
                        opt_actor.step()
                        loss_pi = lpi.item()
                        _soft_update(actor_t, actor, config.tau)
                        _soft_update(critics_t, critics, config.tau)
                if report.maybe_point(steps, steps):
                    bar.set_postfix(report.postfix(), refresh=False)
            report.point(steps)
    finally:
        torch.set_num_threads(threads)
        env.close()
    wall = time.perf_counter() - start
    stats: dict[str, Any] = {
        "env_steps": steps,
        "episodes": report.episodes,
        "gradient_updates": updates,
        "wall_time_s": round(wall, 3),
        "env_steps_per_s": round(steps / wall, 1) if wall > 0 else None,
        "expert_calls": 0,
        "final_loss_q": loss_q,
        "final_loss_m": loss_m,
        "final_loss_actor": loss_pi,
        **report.stats(),
        "unlearned": report.unlearned(env_steps=steps, updates=updates, finite_loss=finite),
    }
    return _policy(config, actor, critics_t, center, width, scale or 1.0, stats, box)


def _policy(
    config: ContinuousConfig,
    actor: nn.Sequential,
    critics: StackedCritics,
    center: np.ndarray,
    width: np.ndarray,
    scale: float,
    stats: dict[str, Any],
    box: ActionBox,
) -> ContinuousPolicy:
    """The serving policy: weights with the observation scaling folded into the first layers
    (``W (x - c) / w + b = (W / w) x + (b - (W / w) c)``)."""
    c, w = center.astype(np.float64), width.astype(np.float64)
    tensors = {
        f"actor.{k}": v.detach().numpy().astype(np.float64) for k, v in actor.state_dict().items()
    }
    w0, b0 = tensors["actor.0.weight"] / w, tensors["actor.0.bias"]
    tensors["actor.0.weight"], tensors["actor.0.bias"] = w0, b0 - w0 @ c
    for k, (wk, bk) in enumerate(zip(critics.weights, critics.biases, strict=True)):
        weight = wk.detach().numpy().astype(np.float64).copy()
        bias = bk.detach().numpy().astype(np.float64)[:, 0, :].copy()
        if k == 0:  # the observation's rows of the first layer
            n = len(c)
            weight[:, :n, :] /= w[None, :, None]
            bias -= np.einsum("i,kio->ko", c, weight[:, :n, :])
        tensors[f"critics.{k}.weight"], tensors[f"critics.{k}.bias"] = weight, bias
    probe = config.env.make_env()
    try:
        obs_space = ObservationSpace.from_gym(probe.observation_space)
        call_steps = config.call_steps if config.call_steps is not None else _call_steps(probe)
    finally:
        probe.close()
    architecture = {
        "obs_size": obs_space.flat_size,
        "action_size": box.size,
        "hidden_actor": list(config.hidden_actor),
        "hidden_critic": list(config.hidden_critic),
        "critics": list(CRITICS),
        "variance": config.variance,
        "activation": "relu",
        "return_scale": float(scale),
    }
    settings = asdict(config)
    settings["env"] = config.env.to_json()
    settings["return_scale"] = float(scale)
    settings["learning_starts"] = config.starts
    settings["hidden_actor"], settings["hidden_critic"] = (
        architecture["hidden_actor"],
        architecture["hidden_critic"],
    )
    return ContinuousPolicy(
        env=config.env,
        space=obs_space,
        action=box,
        tensors={k: v.astype(np.float32) for k, v in tensors.items()},
        architecture=architecture,
        algo="hula",
        settings=settings,
        stats=stats,
        call_steps=call_steps,
    )


def _call_steps(env: Any) -> int:
    from hula_envs.control_experts import call_steps_for

    return int(call_steps_for(env))
