"""DQN HULA (and the DQN penalty baseline) on a Gymnasium environment: the training loop behind
:func:`hula_service.learn.dqn.train_env`. Read top to bottom.

One set of defaults for any env with ``Discrete`` actions (:data:`~hula_service.learn.dqn.
ENV_DEFAULTS`), in line with SB3's, CleanRL's and the RL Zoo's DQN: a budget in env steps,
uniformly random actions for the first ``learning_starts`` steps, then epsilon falling linearly
from 1 over a share of the budget; a replay buffer of transitions; n-step double-Q targets of Q
and M (or of the variance itself, ``DQNConfig.variance``: :mod:`hula_service.learn.nstep`)
built with the target networks when a minibatch is drawn (targets stored with the transitions
go stale as the values spread), cut at the first later
action that is not the current greedy one (Watkins: the moments are then those of the greedy
policy that will be deployed, not of the exploring one; on FrozenLake this took the learned
variance's Spearman with the exact one from 0.18 to 0.99); a truncation (the episode limit)
bootstrapped, a terminal not; squared errors (Huber's would learn a median, not the mean that
the moments need) and gradients clipped to norm 10.

Scales picked from the data: the return scale (Q is learned in its units and M in its square, so
that both are of order 1 whatever the rewards), from the warm-up's random steps and again as the
returns change (the networks' outputs rescaled with it, :data:`RESCALE_EVERY`); and the
observations' scaling, once, after the warm-up (each number mapped into [-1, 1] over the range the
warm-up saw, zero kept where that range holds it; where it did not vary, over the bounds if
finite). The scaling is folded into the first layer at the end, so the saved policy reads raw
observations.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from gymnasium import spaces
from numpy.typing import NDArray
from torch import nn
from torch.optim.swa_utils import AveragedModel

from hula_service.learn.expert_call import ExpertCall, expert_for
from hula_service.learn.network import Network, fold_input_scaling, rescale_outputs
from hula_service.learn.nstep import TransitionBuffer, nstep_targets, nstep_variance_targets
from hula_service.learn.report import TrainingReport
from hula_service.progress import progress_bar

if TYPE_CHECKING:
    from hula_service.learn.dqn import DQNConfig

MAX_GRAD_NORM = 10.0
SCALE_QUANTILE = 0.9
"""The return scale is this quantile of the recent absolute returns-to-go."""
RECENT_ROWS = 2_500
"""Vector steps (of the newest) whose returns-to-go set the return scale."""
RESCALE_EVERY = 0.05
RESCALE_RATIO = 1.5
RESCALE_UNTIL = 0.5
"""Every 5% of the budget, until half of it (and never while weights are averaged), the scale
is picked again; where it moved by more than half, the networks' outputs are rescaled to the
new units (their values unchanged): the returns of a policy that learns differ from the random
one's (CliffWalking's random walk returns -900; its learned policy -30)."""


def fit_env(config: DQNConfig, *, progress: bool) -> tuple[Network, dict[str, Any], dict[str, Any]]:
    """Trains on ``config.env``: the network (reading raw observations), the settings used
    (the return scale picked) and the training statistics."""
    spec = config.env
    if spec is None:
        raise ValueError("config.env is not set")
    wrap = None
    if config.algo == "penalty":
        make_expert, cost = expert_for(config.expert), config.call_cost
        wrap = lambda e: ExpertCall(e, make_expert(e), cost)  # noqa: E731
    env = spec.make_vec(config.num_envs, flatten=True, wrap=wrap)  # same-step autoreset
    space = env.single_action_space
    if not isinstance(space, spaces.Discrete) or int(space.start) != 0:
        env.close()
        raise ValueError(
            f"DQN HULA needs a Discrete action space starting at 0, got {space} "
            "(an ActionSubset, EnvSpec.actions, maps any Discrete space to one)"
        )
    n_actions, n_envs = int(space.n), config.num_envs
    obs_size = math.prod(env.single_observation_space.shape or (1,))
    low, high = observation_bounds(env.single_observation_space, obs_size)

    rng = np.random.default_rng(np.random.SeedSequence([config.seed, 2]))
    gen = torch.Generator().manual_seed(config.seed)
    layers, trunk = config.layers, config.one_trunk
    net = Network(obs_size, layers, n_actions, shared_trunk=trunk, generator=gen)
    target = Network(obs_size, layers, n_actions, shared_trunk=trunk, generator=gen)
    target.load_state_dict(net.state_dict())
    weights = list(net.parameters())  # listed once: a module's walk costs at every update
    optim = torch.optim.Adam(weights, lr=config.lr, foreach=True)
    buffer = TransitionBuffer(int(config._resolved("buffer_size")), n_envs, obs_size)
    starts = max(int(config._resolved("learning_starts")), n_envs)
    by_steps = config.steps is not None
    budget = int(config.steps if config.steps is not None else config.n_episodes)
    report = TrainingReport(n_envs, budget, "step" if by_steps else "ep")
    gamma, n_step = config.discount, int(config._resolved("n_step"))
    double_q = bool(config._resolved("double_q"))
    truncation = bool(config._resolved("bootstrap_truncated"))
    direct = config._resolved("variance") == "direct"  # else the second moment M
    scale = config.return_scale  # None: picked from the data, and again as returns change
    adapt, next_rescale = scale is None, RESCALE_EVERY
    center = np.zeros(obs_size, dtype=np.float32)
    width = np.ones(obs_size, dtype=np.float32)
    averaged = AveragedModel(net) if config.average_share > 0 else None

    @torch.no_grad()
    def greedy_of(batch: NDArray[np.float32]) -> NDArray[np.int64]:
        return net.q(torch.from_numpy((batch - center) / width)).argmax(dim=1).numpy()

    obs, _ = env.reset(seed=config.seed)
    steps = updates = 0
    finite = True
    loss_q = loss_m = float("nan")
    losses: list[float] = []
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny networks: threads cost more than they give
    start = time.perf_counter()
    desc = f"dqn {config.algo} {spec.name}"
    try:
        with progress_bar(total=budget, desc=desc, enabled=progress, unit=report.unit) as bar:
            while (steps if by_steps else report.episodes) < budget and finite:
                done = (steps if by_steps else report.episodes) / budget
                flat = obs.reshape(n_envs, -1).astype(np.float32)
                if steps < starts:
                    actions = rng.integers(0, n_actions, size=n_envs)
                else:
                    with torch.no_grad():
                        x = torch.from_numpy((flat - center) / width)
                        actions = net.q(x).argmax(dim=1).numpy()
                    explore = np.flatnonzero(rng.random(n_envs) < config.epsilon_at(done))
                    actions[explore] = rng.integers(0, n_actions, size=len(explore))
                nxt, reward, terminated, truncated, infos = buffer.step_into(
                    env, flat, actions, actions.astype(np.int64)
                )
                steps += n_envs
                report.step(reward, terminated, truncated, infos, learning=steps >= starts)
                obs = nxt
                if steps < starts:
                    bar.update(n_envs if by_steps else report.episodes - bar.n)
                    continue
                if updates == 0:  # the warm-up is over: what its random steps tell
                    if config.normalize:
                        center, width = _scaling(buffer, low, high)
                    if adapt:
                        scale = return_scale_of(buffer, gamma, RECENT_ROWS)
                        next_rescale = RESCALE_EVERY
                elif adapt and done >= next_rescale:
                    next_rescale += RESCALE_EVERY
                    new = return_scale_of(buffer, gamma, RECENT_ROWS)
                    if scale is not None and not 1 / RESCALE_RATIO < new / scale < RESCALE_RATIO:
                        for each in (net, target):  # the same values in the new units
                            rescale_outputs(each, scale / new)
                        scale = new
                    adapt = done + RESCALE_EVERY < min(RESCALE_UNTIL, 1 - config.average_share)
                for group in optim.param_groups:
                    group["lr"] = config.lr * (1.0 - (1.0 - config.step_size_final) * done)
                for _ in range(config.updates_per_step):
                    o, a, r_sum, disc, boot = buffer.sample(
                        config.batch_size,
                        n_step,
                        gamma,
                        rng,
                        bootstrap_truncated=truncation,
                        greedy=greedy_of,
                    )
                    r_sum = r_sum / np.float32(scale)
                    xb = torch.from_numpy((boot - center) / width)
                    # One pass of the online network over both halves: its Q at the bootstrap
                    # states picks a* (double Q); only the first half is trained.
                    both = torch.from_numpy(np.concatenate([(o - center) / width, xb.numpy()]))
                    q_all, m_all = net(both)
                    q_pred, m_pred = q_all[: len(o)], m_all[: len(o)]
                    with torch.no_grad():
                        q_next, m_next = target(xb)
                        chooser = q_all[len(o) :].detach() if double_q else q_next
                        best = chooser.argmax(dim=1, keepdim=True)
                        qb = q_next.gather(1, best).squeeze(1).numpy()
                        mb = m_next.gather(1, best).squeeze(1).numpy()
                    idx = torch.from_numpy(a)[:, None]
                    q_taken = q_pred.gather(1, idx).squeeze(1)
                    if direct:  # the spread about the current Q(s, a), held fixed
                        q_now = q_taken.detach().numpy()
                        q_t, m_t = nstep_variance_targets(r_sum, disc, qb, mb, q_now)
                    else:
                        q_t, m_t = nstep_targets(r_sum, disc, qb, mb)
                    lq = nn.functional.mse_loss(q_taken, torch.from_numpy(q_t))
                    lm = nn.functional.mse_loss(
                        m_pred.gather(1, idx).squeeze(1), torch.from_numpy(m_t)
                    )
                    optim.zero_grad()
                    (lq + lm).backward()  # type: ignore[no-untyped-call]
                    nn.utils.clip_grad_norm_(weights, MAX_GRAD_NORM, foreach=True)
                    optim.step()
                    loss_q, loss_m = lq.item(), lm.item()
                    if not (math.isfinite(loss_q) and math.isfinite(loss_m)):
                        finite = False
                        break
                    losses.append(loss_q + loss_m)
                    updates += 1
                    if updates % config.target_sync == 0:
                        target.load_state_dict(net.state_dict())
                    late = done >= 1.0 - config.average_share
                    if averaged is not None and late and updates % 10 == 0:
                        averaged.update_parameters(net)
                now = steps if by_steps else report.episodes
                bar.update(min(now, budget) - bar.n)
                if report.maybe_point(steps, now):
                    bar.set_postfix(report.postfix(), refresh=False)
            report.point(steps)
    finally:
        torch.set_num_threads(threads)
    wall = time.perf_counter() - start
    stats = report.summary(
        env_steps=steps,
        updates=updates,
        wall=wall,
        expert_calls=int(sum(env.get_attr("calls"))) if config.algo == "penalty" else 0,
        finite_loss=finite,
        losses={
            "final_loss_q": loss_q,
            "final_loss_m": loss_m,
            "loss_first_100": float(np.mean(losses[:100])) if losses else float("nan"),
            "loss_last_100": float(np.mean(losses[-100:])) if losses else float("nan"),
        },
    )
    env.close()
    if averaged is not None and int(averaged.n_averaged) > 0:
        stats["weights_averaged"] = int(averaged.n_averaged)
        net.load_state_dict(averaged.module.state_dict())
    fold_input_scaling(net, center, width)
    settings = asdict(config)
    for world_only in ("world", "window", "slip", "max_episode_steps", "lam"):
        del settings[world_only]  # an environment's come with its spec
    settings["hidden"] = list(layers)
    settings["return_scale"] = float(scale if scale is not None else 1.0)
    return net, settings, stats


def observation_bounds(space: Any, size: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The flattened observation's bounds (``inf`` where unknown)."""
    if isinstance(space, spaces.Box):
        low = np.broadcast_to(np.asarray(space.low, dtype=np.float64), space.shape).ravel()
        high = np.broadcast_to(np.asarray(space.high, dtype=np.float64), space.shape).ravel()
        return low.copy(), high.copy()
    return np.full(size, -np.inf), np.full(size, np.inf)


def return_scale_of(buffer: TransitionBuffer, gamma: float, rows: int) -> float:
    """A scale of the returns of the newest ``rows`` vector steps; 1 where no reward was seen."""
    g = np.abs(buffer.returns_to_go(gamma, rows))
    value = float(np.quantile(g, SCALE_QUANTILE)) if g.size else 0.0
    if value <= 1e-8:
        value = float(np.abs(buffer.reward[: buffer.filled]).max(initial=0.0))
    return value if value > 1e-8 else 1.0


def _scaling(
    buffer: TransitionBuffer, low: NDArray[np.float64], high: NDArray[np.float64]
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Center and half-width mapping each observed number's warm-up range into [-1, 1]: about
    0 where the range holds 0 (a one-hot or a flag stays as it is, 0 where it was: centred at
    its midpoint, a one-hot of 500 states would read almost the same 500 numbers in each state,
    and Taxi's network learned one value for all of them), about the midpoint elsewhere."""
    return observation_scaling(buffer.obs[: buffer.filled], low, high)


def observation_scaling(
    seen: NDArray[Any], low: NDArray[np.float64], high: NDArray[np.float64]
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """:func:`_scaling` of the observations ``seen`` (any leading axes, flattened last)."""
    flat_seen = seen.reshape(-1, seen.shape[-1]).astype(np.float64)
    lo, hi = flat_seen.min(axis=0), flat_seen.max(axis=0)
    flat = hi - lo <= 1e-8
    bounded = flat & np.isfinite(low) & np.isfinite(high) & (high > low)
    lo[bounded], hi[bounded] = low[bounded], high[bounded]
    center = np.where((lo <= 0) & (hi >= 0), 0.0, (lo + hi) / 2)
    width = np.maximum(hi - center, center - lo)
    still = width <= 1e-8  # a constant number with no bounds: left as it is
    center[still], width[still] = 0.0, 1.0
    return center.astype(np.float32), width.astype(np.float32)
