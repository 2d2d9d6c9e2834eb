"""DQN HULA on any Gymnasium environment: the Q/M networks over the flattened observation.

The policy holds its environment as data (:class:`~hula_envs.envspec.EnvSpec`) and
its observation space as data (:class:`~hula_service.policies.spaces.ObservationSpace`):
loading and serving it imports neither torch nor the environment's package.
:meth:`EnvDQNPolicy.make_env` rebuilds the environment on an explicit call (it imports the
modules the spec names: only for an artifact you trust).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from hula_envs.envspec import EnvSpec
from hula_service.policies.mlp import FusedNetwork, check_network, network_tensors
from hula_service.policies.policy import Algo, PolicyBase, PolicyError
from hula_service.policies.spaces import ObservationSpace

KIND = "env-dqn"
MAX_NAME = 64
CALL_NAME = "call"
"""The name of the penalty baseline's call action, the last."""


def check_action_names(names: Any, n_actions: int) -> list[str]:
    if not isinstance(names, list) or len(names) != n_actions:
        raise PolicyError(f"actions must list {n_actions} names, got {names!r}")
    if not all(isinstance(a, str) and 0 < len(a) <= MAX_NAME for a in names):
        raise PolicyError(f"actions must be names of 1 to {MAX_NAME} characters")
    if len(set(names)) != len(names):
        raise PolicyError(f"actions must be distinct names, got {names}")
    return names


class SpaceObservations:
    """What a policy of a Gymnasium environment does with its observations: they are of
    :attr:`space` (an :class:`ObservationSpace`, data), flattened for the networks."""

    space: ObservationSpace

    def observation_spec(self) -> dict[str, Any]:
        """The space for people and clients: its type, shape, dtype and bounds, and all of it."""
        data = self.space.to_json()
        return {
            "kind": self.space.type,
            "shape": list(self.space.shape),
            "dtype": "dict" if self.space.type == "Dict" else self.space.dtype,
            "low": data.get("low"),
            "high": data.get("high"),
            "space": data,
        }

    def observations(
        self, obs: Any, *, batch: bool | None = None
    ) -> tuple[NDArray[np.float64], bool]:
        """Observations of :attr:`space`, checked and flattened (``ObservationSpace.flatten``)."""
        return self.space.flatten(obs, batch=batch)


class EnvDQNPolicy(SpaceObservations, PolicyBase):
    """A DQN HULA (or penalty baseline) policy of a Gymnasium environment with ``Discrete``
    actions; the penalty baseline's last action, ``call``, calls the expert."""

    kind = KIND

    def __init__(
        self,
        *,
        env: EnvSpec,
        space: ObservationSpace,
        actions: list[str],
        tensors: dict[str, NDArray[Any]],
        architecture: dict[str, Any],
        algo: str,
        settings: dict[str, Any],
        stats: dict[str, Any],
    ) -> None:
        super().__init__(algo=algo, settings=settings, stats=stats)
        if self.algo == Algo.PENALTY and (len(actions) < 2 or actions[-1] != CALL_NAME):
            raise PolicyError(f"a penalty policy's last action is {CALL_NAME!r}, got {actions!r}")
        self.env_spec = env
        self.space = space
        self._actions = check_action_names(actions, len(actions))
        self.architecture = check_network(
            architecture,
            obs_size=space.flat_size,
            n_actions=len(actions),
            inputs=f"the flattened observation ({space.flat_size} numbers)",
            actions=f"(the {len(actions)} actions)",
        )
        self._tensors = network_tensors(tensors, self.architecture)
        self._net = FusedNetwork(self._tensors, self.architecture)

    @property
    def n_actions(self) -> int:
        return len(self._actions)

    @property
    def n_moves(self) -> int:
        return len(self._actions) - (self.algo == Algo.PENALTY)

    @property
    def call_action(self) -> int:
        """The penalty baseline's call action, its last (``-1`` for HULA, which has none)."""
        return len(self._actions) - 1 if self.algo == Algo.PENALTY else -1

    @property
    def action_names(self) -> list[str]:
        return list(self._actions)

    @property
    def name(self) -> str:
        return self.env_spec.name

    def _q_and_var(self, batch: NDArray[Any]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return self._net.q_and_var(batch)

    def make_env(self, **make_kwargs: Any) -> Any:
        """The environment it was trained on, rebuilt from its spec (unflattened observations).

        Imports the modules the artifact names: call it only for an artifact you trust.
        """
        return self.env_spec.make_env(**make_kwargs)

    def tensors(self) -> dict[str, NDArray[Any]]:
        return dict(self._tensors)

    def metadata(self) -> dict[str, Any]:
        return {
            **super().metadata(),
            "env": self.env_spec.to_json(),
            "observation": self.space.to_json(),
            "network": self.architecture,
        }
