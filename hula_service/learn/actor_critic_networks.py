"""The networks of HULA for continuous actions (:mod:`hula_service.learn.actor_critic`): the
actor, a tanh-squashed MLP, and ``k`` critics of one shape stacked into batched products."""

from __future__ import annotations

import itertools
import math

import torch
from torch import nn


def init_layers(module: nn.Module, generator: torch.Generator) -> None:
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
    init_layers(net, generator)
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
        """The ``heads`` critics at the inputs ``x``, ``(batch, in)`` for all or one input per
        critic ``(len(heads), batch, in)``: ``(len(heads), batch)``."""
        h = x if x.dim() == 3 else x.unsqueeze(0).expand(len(range(self.k)[heads]), *x.shape)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = torch.baddbmm(b[heads], h, w[heads])
            if i < last:
                h = torch.relu(h)
        return h.squeeze(-1)


def scale_head(critics: StackedCritics, head: int, factor: float) -> None:
    """Multiply one critic's output by ``factor`` (its last layer), in place."""
    with torch.no_grad():
        critics.weights[-1][head].mul_(factor)
        critics.biases[-1][head].mul_(factor)


def soft_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    with torch.no_grad():
        for t, o in zip(target.parameters(), online.parameters(), strict=True):
            t.lerp_(o, tau)
