"""The artifact of a run of HULA for continuous actions: the trained networks as the numpy
:class:`~hula_service.policies.continuous.ContinuousPolicy` serves them."""

from __future__ import annotations

from dataclasses import asdict
from typing import TYPE_CHECKING, Any

import numpy as np
from torch import nn

from hula_service.learn.actor_critic_networks import StackedCritics
from hula_service.policies.actionbox import ActionBox
from hula_service.policies.continuous import CRITICS, ContinuousPolicy
from hula_service.policies.spaces import ObservationSpace

if TYPE_CHECKING:
    from hula_service.learn.actor_critic import ContinuousConfig


def continuous_policy(
    config: ContinuousConfig,
    actor: nn.Sequential,
    critics: StackedCritics,
    scaling: tuple[np.ndarray, np.ndarray, float],
    stats: dict[str, Any],
    box: ActionBox,
    call_steps: int,
) -> ContinuousPolicy:
    """The serving policy: weights with the observation scaling (``scaling``: the center and
    width of the observations, the return scale) folded into the first layers
    (``W (x - c) / w + b = (W / w) x + (b - (W / w) c)``)."""
    center, width, scale = scaling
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
        "call_input": config.algo == "penalty",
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
        algo=config.algo,
        settings=settings,
        stats=stats,
        call_steps=call_steps,
    )
