"""The torch Q/M networks DQN HULA trains, and the numpy policy they become."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from hula_envs.envspec import EnvSpec, action_names
from hula_envs.world import World
from hula_service.policies.envpolicy import CALL_NAME, EnvDQNPolicy
from hula_service.policies.mlp import DQNPolicy
from hula_service.policies.policy import Algo
from hula_service.policies.spaces import ObservationSpace


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class Network(nn.Module):
    """Q and M heads over a flattened window: two MLPs, or one trunk with two linear heads."""

    def __init__(
        self,
        obs_size: int,
        hidden: tuple[int, ...] | list[int],
        n_actions: int,
        *,
        shared_trunk: bool,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        self.shared_trunk = shared_trunk
        sizes = [obs_size, *hidden]
        if shared_trunk:
            self.trunk = nn.Sequential(_mlp(sizes), nn.ReLU())
            self.q_head = nn.Linear(sizes[-1], n_actions)
            self.m_head = nn.Linear(sizes[-1], n_actions)
        else:
            self.q_net = _mlp([*sizes, n_actions])
            self.m_net = _mlp([*sizes, n_actions])
        with torch.no_grad():  # PyTorch's default bounds, drawn from our generator
            for module in self.modules():
                if isinstance(module, nn.Linear):
                    bound = 1.0 / math.sqrt(module.in_features)
                    nn.init.uniform_(module.weight, -bound, bound, generator=generator)
                    nn.init.uniform_(module.bias, -bound, bound, generator=generator)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.shared_trunk:
            h = self.trunk(x)
            return self.q_head(h), self.m_head(h)
        return self.q_net(x), self.m_net(x)

    def q(self, x: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.q_head(self.trunk(x)) if self.shared_trunk else self.q_net(x)
        return out


def first_layers(net: Network) -> list[nn.Linear]:
    """The linear layers that read the observation: the trunk's first, or each network's."""
    stacks = [net.trunk[0]] if net.shared_trunk else [net.q_net, net.m_net]
    layers = [stack[0] for stack in stacks if isinstance(stack, nn.Sequential)]
    if len(layers) != len(stacks) or not all(isinstance(x, nn.Linear) for x in layers):
        raise ValueError("the network's first layers are not linear")
    return [x for x in layers if isinstance(x, nn.Linear)]


@torch.no_grad()
def fold_input_scaling(net: Network, center: np.ndarray, width: np.ndarray) -> None:
    """Makes ``net`` read raw observations ``x`` as it read ``(x - center) / width``: the
    scaling moves into the first layers' weights, so the saved policy needs no step of its own
    (``W (x - c) / w + b = (W / w) x + (b - (W / w) c)``)."""
    c = torch.as_tensor(center, dtype=torch.float32)
    w = torch.as_tensor(width, dtype=torch.float32)
    for layer in first_layers(net):
        layer.weight.div_(w)
        layer.bias.sub_(layer.weight @ c)


def last_layers(net: Network) -> tuple[nn.Linear, nn.Linear]:
    """The linear layers that output Q and M."""
    q, m = (net.q_head, net.m_head) if net.shared_trunk else (net.q_net[-1], net.m_net[-1])
    if not (isinstance(q, nn.Linear) and isinstance(m, nn.Linear)):
        raise ValueError("the network's heads are not linear")
    return q, m


@torch.no_grad()
def rescale_outputs(net: Network, factor: float) -> None:
    """Makes ``net`` answer Q in units ``factor`` times smaller (``Q * factor``) and M (or the
    variance) in their square: what a change of the return scale from ``s`` to ``s / factor``
    needs."""
    q, m = last_layers(net)
    for layer, f in ((q, factor), (m, factor * factor)):
        layer.weight.mul_(f)
        layer.bias.mul_(f)


@dataclass(frozen=True)
class TrainedNetwork:
    """A training run's result, before it becomes a policy."""

    net: Network
    """The trained network, reading raw observations."""
    algo: str
    """``hula`` or ``penalty``."""
    settings: dict[str, Any]
    """The settings used, every default resolved."""
    stats: dict[str, Any]
    """The training statistics."""
    return_scale: float
    """The unit of Q, whose square is that of M (or of the variance)."""

    def policy_arguments(self, obs_size: int, n_actions: int) -> dict[str, Any]:
        """What a policy class takes from the run: its algorithm, settings, statistics, the
        weights as numpy arrays and the architecture that reads them."""
        architecture = {
            "obs_size": int(obs_size),
            "hidden": [int(h) for h in self.settings["hidden"]],
            "n_actions": int(n_actions),
            "shared_trunk": bool(self.net.shared_trunk),
            "activation": "relu",
            "return_scale": float(self.return_scale),
            "variance": str(self.settings.get("variance", "moment")),  # a world's has none
        }
        tensors = {k: v.detach().cpu().numpy() for k, v in self.net.state_dict().items()}
        return {
            "algo": self.algo,
            "settings": self.settings,
            "stats": self.stats,
            "tensors": tensors,
            "architecture": architecture,
        }


def policy_from_network(trained: TrainedNetwork, world: World) -> DQNPolicy:
    """The serving policy of a network trained on ``world``."""
    n_actions = Algo(trained.algo).n_actions
    obs_size = int(np.prod(world.observation_shape))
    return DQNPolicy(world=world, **trained.policy_arguments(obs_size, n_actions))


def env_policy_from_network(trained: TrainedNetwork, spec: EnvSpec) -> EnvDQNPolicy:
    """The serving policy of a network trained on ``spec``'s environment, with its observation
    space and action names read from one copy of it (and ``call`` last for the penalty
    baseline)."""
    env = spec.make_env()
    try:
        space = ObservationSpace.from_gym(env.observation_space)
        names = action_names(env, spec) + ([CALL_NAME] if trained.algo == "penalty" else [])
    finally:
        env.close()
    arguments = trained.policy_arguments(space.flat_size, len(names))
    return EnvDQNPolicy(env=spec, space=space, actions=names, **arguments)
