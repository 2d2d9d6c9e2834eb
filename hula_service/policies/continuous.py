"""The policy of HULA for continuous actions: a numpy forward pass of the actor and critics that
:mod:`hula_service.learn.actor_critic` trains.

The actor maps an observation to a command in ``[-1, 1]`` (tanh), rescaled to the action
space's bounds; four critics read the observation and that command: TD3's twins Q1 and Q2,
which train the actor, and the pair that evaluates the deployed (deterministic) policy: its Q
and the second moment M of its return (``network.variance == "moment"``: the variance is
``max(M - Q^2, 0)``) or its variance itself (``"direct"``). Q and the variance are in units of
the return (the networks learn in units of ``return_scale``). Serving needs no torch and
imports nothing the artifact names.

A penalty agent's (algorithm ``penalty``, ``network.call_input``) critics read one more input
after the command, the call (-1 or +1): it calls the expert where the twins' ``min(Q1, Q2)``
is higher with the call, and its Q and variance are those of the choice it makes.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from hula_envs.envspec import EnvSpec
from hula_service.policies.actionbox import ActionBox
from hula_service.policies.envpolicy import SpaceObservations
from hula_service.policies.mlp import MAX_LAYERS
from hula_service.policies.policy import MAX_PARAMETERS, PolicyBase, PolicyError
from hula_service.policies.spaces import ObservationSpace

KIND = "env-continuous"
CRITICS = ("q1", "q2", "q", "m")
"""The stacked critics, in order: TD3's twins, then the deployed policy's Q and its M (its
variance where ``variance`` is direct)."""
VARIANCES = ("moment", "direct")


class ContinuousDecisions(NamedTuple):
    """A batch's answers from :meth:`ContinuousPolicy.decide`."""

    action: NDArray[np.float64]
    """Commands ``(n, size)``, flattened, within the bounds."""
    variance: NDArray[np.float64]
    """The return's estimated variance at that command, clipped at 0."""
    q: NDArray[np.float64]
    """Q at that command ``(n,)``: the deployed policy's (not TD3's twins')."""
    disagreement: NDArray[np.float64]
    """``|Q1 - Q2|``, the twin critics' disagreement (a heuristic of uncertainty)."""
    calls: NDArray[np.bool_]
    """Whether a penalty agent calls the expert (all false for HULA)."""


def tensor_shapes(arch: dict[str, Any]) -> dict[str, tuple[int, ...]]:
    """Names and shapes of the weights of an architecture (no torch): the actor's
    ``nn.Sequential`` (ReLUs between linear layers, indices 0, 2, ...) and the critics' stacked
    layers ``critics.k.weight (4, in, out)``, ``critics.k.bias (4, out)``."""
    obs, act = int(arch["obs_size"]), int(arch["action_size"])
    call = int(arch.get("call_input", False))
    shapes: dict[str, tuple[int, ...]] = {}
    sizes = [obs, *arch["hidden_actor"], act]
    for k in range(len(sizes) - 1):
        shapes[f"actor.{2 * k}.weight"] = (sizes[k + 1], sizes[k])
        shapes[f"actor.{2 * k}.bias"] = (sizes[k + 1],)
    sizes = [obs + act + call, *arch["hidden_critic"], 1]
    for k in range(len(sizes) - 1):
        shapes[f"critics.{k}.weight"] = (len(CRITICS), sizes[k], sizes[k + 1])
        shapes[f"critics.{k}.bias"] = (len(CRITICS), sizes[k + 1])
    return shapes


def check_architecture(arch: Any, *, obs_size: int, action_size: int) -> dict[str, Any]:
    """``policy.json``'s ``network`` against the observation and action sizes and the caps."""
    if not isinstance(arch, dict):
        raise PolicyError("a continuous policy needs a 'network' object")
    for key in ("obs_size", "action_size"):
        if not isinstance(arch.get(key), int) or isinstance(arch.get(key), bool):
            raise PolicyError(f"network.{key} must be an integer")
    for key in ("hidden_actor", "hidden_critic"):
        hidden = arch.get(key)
        if not isinstance(hidden, list) or not 0 < len(hidden) <= MAX_LAYERS:
            raise PolicyError(f"network.{key} must list 1 to {MAX_LAYERS} layer widths")
        if not all(isinstance(h, int) and not isinstance(h, bool) and h > 0 for h in hidden):
            raise PolicyError(f"network.{key} must list positive layer widths")
    scale = arch.get("return_scale")
    if not isinstance(scale, int | float) or not (math.isfinite(scale) and scale > 0):
        raise PolicyError("network.return_scale must be a positive number")
    if arch.get("activation", "relu") != "relu":
        raise PolicyError(f"unsupported activation {arch.get('activation')!r}")
    if arch.get("critics", list(CRITICS)) != list(CRITICS):
        raise PolicyError(f"network.critics must be {list(CRITICS)}")
    if not isinstance(arch.get("call_input", False), bool):
        raise PolicyError("network.call_input must be true or false")
    if arch.get("variance", "moment") not in VARIANCES:
        raise PolicyError(f"network.variance must be one of {list(VARIANCES)}")
    if arch["obs_size"] != obs_size:
        raise PolicyError(
            f"network.obs_size {arch['obs_size']} is not the observation's {obs_size}"
        )
    if arch["action_size"] != action_size:
        raise PolicyError(
            f"network.action_size {arch['action_size']} is not the action's {action_size}"
        )
    parameters = sum(math.prod(s) for s in tensor_shapes(arch).values())
    if parameters > MAX_PARAMETERS:
        raise PolicyError(f"the network has {parameters} parameters, more than {MAX_PARAMETERS}")
    return arch


def _relu_stack(layers: list[tuple[NDArray[Any], NDArray[Any]]], x: NDArray[Any]) -> NDArray[Any]:
    for i, (w, b) in enumerate(layers):
        x = x @ w + b
        if i < len(layers) - 1:
            np.maximum(x, 0.0, out=x)
    return x


class ContinuousPolicy(SpaceObservations, PolicyBase):
    """HULA for a Gymnasium environment with a ``Box`` action space: :meth:`act` is a command
    (of the space's shape), :meth:`variance` and :meth:`q_values` are at that command."""

    kind = KIND

    def __init__(
        self,
        *,
        env: EnvSpec,
        space: ObservationSpace,
        action: ActionBox,
        tensors: dict[str, NDArray[Any]],
        architecture: dict[str, Any],
        algo: str,
        settings: dict[str, Any],
        stats: dict[str, Any],
        call_steps: int = 1,
    ) -> None:
        super().__init__(algo=algo, settings=settings, stats=stats)
        if self.algo not in ("hula", "penalty"):
            raise PolicyError("a continuous policy's algorithm is 'hula' or 'penalty'")
        if not isinstance(call_steps, int) or isinstance(call_steps, bool) or call_steps < 1:
            raise PolicyError(f"call_steps must be a positive integer, got {call_steps!r}")
        self.env_spec, self.space, self.action = env, space, action
        self.call_steps = call_steps
        self.architecture = check_architecture(
            architecture, obs_size=space.flat_size, action_size=action.size
        )
        self.call_input = bool(self.architecture.get("call_input", False))
        if self.call_input != (self.algo == "penalty"):
            raise PolicyError("a penalty agent, and only one, has network.call_input true")
        expected = tensor_shapes(self.architecture)
        arrays = {k: np.asarray(v, dtype=np.float32) for k, v in tensors.items()}
        if set(arrays) != set(expected):
            raise PolicyError(
                f"weights do not match the architecture: expected {sorted(expected)}, "
                f"got {sorted(arrays)}"
            )
        for name, shape in expected.items():
            if arrays[name].shape != shape:
                raise PolicyError(f"tensor {name!r} has shape {list(arrays[name].shape)}")
        self._tensors = arrays
        self.scale = float(self.architecture["return_scale"])
        self.direct = self.architecture.get("variance", "moment") == "direct"
        n_actor = len(self.architecture["hidden_actor"]) + 1
        self._actor = [
            (arrays[f"actor.{2 * k}.weight"].T.astype(np.float64), arrays[f"actor.{2 * k}.bias"])
            for k in range(n_actor)
        ]
        n_critic = len(self.architecture["hidden_critic"]) + 1
        self._critics = [
            (arrays[f"critics.{k}.weight"].astype(np.float64), arrays[f"critics.{k}.bias"])
            for k in range(n_critic)
        ]

    # --- what it is -------------------------------------------------------------------------

    @property
    def n_actions(self) -> int:
        return self.action.size

    @property
    def n_moves(self) -> int:
        return self.action.size

    @property
    def action_names(self) -> list[str]:
        return []

    @property
    def call_action(self) -> int:
        return -1

    @property
    def name(self) -> str:
        return self.env_spec.name

    def action_spec(self) -> dict[str, Any]:
        """The action space for people and clients: shape, bounds and the safe command."""
        return self.action.to_json()

    # --- the answers ------------------------------------------------------------------------

    def _unit_actions(self, x: NDArray[Any]) -> NDArray[np.float64]:
        out: NDArray[np.float64] = np.tanh(_relu_stack(self._actor, x.astype(np.float64)))
        return out

    def _critic_values(self, x: NDArray[Any], unit: NDArray[Any]) -> NDArray[np.float64]:
        """The four critics at ``(x, unit)``: ``(4, n)`` in scaled units."""
        h = np.concatenate([x, unit], axis=1)[None].astype(np.float64)
        for i, (w, b) in enumerate(self._critics):
            h = h @ w + b[:, None, :]
            if i < len(self._critics) - 1:
                np.maximum(h, 0.0, out=h)
        return np.asarray(h[..., 0], dtype=np.float32).astype(np.float64)

    def critics_at(
        self, batch: NDArray[Any], commands: NDArray[Any] | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Commands ``(n, size)`` (the policy's own unless given), and at them, for a checked
        batch: the deployed policy's Q, the twins' disagreement ``|Q1 - Q2|`` and the variance
        (clipped at 0), in units of the return (the variance in its square)."""
        commands, q, gap, var, _ = self._answers(batch, commands)
        return commands, q, gap, var

    def _answers(
        self, batch: NDArray[Any], commands: NDArray[Any] | None
    ) -> tuple[NDArray[Any], ...]:
        """:meth:`critics_at`'s answers and whether the penalty agent calls."""
        x = batch.reshape(len(batch), -1)
        if commands is None:
            unit = self._unit_actions(x)
            commands = self.action.from_unit(unit)
        else:
            commands = np.asarray(commands, dtype=np.float64)
            unit = self.action.to_unit(commands)
        calls = np.zeros(len(x), dtype=np.bool_)
        if self.call_input:  # the critics at both choices; the better one's values
            n, flags = len(x), np.repeat([[-1.0], [1.0]], len(x), axis=0)
            both = self._critic_values(
                np.tile(x, (2, 1)), np.concatenate([np.tile(unit, (2, 1)), flags], axis=1)
            )
            twins = np.minimum(both[0], both[1])
            calls = twins[n:] > twins[:n]
            v = np.where(calls[None], both[:, n:], both[:, :n])
        else:
            v = self._critic_values(x, unit)
        var = v[3] if self.direct else v[3] - v[2] ** 2
        gap = np.abs(v[0] - v[1]) * self.scale
        return commands, v[2] * self.scale, gap, np.maximum(var, 0.0) * self.scale**2, calls

    def decide_checked(self, batch: NDArray[np.float64]) -> ContinuousDecisions:  # type: ignore[override]
        commands, q, gap, var, calls = self._answers(batch, None)
        return ContinuousDecisions(commands, var, q, gap, calls.astype(np.bool_))

    def decide(self, obs: Any) -> ContinuousDecisions:  # type: ignore[override]
        return self.decide_checked(self.observations(obs, batch=True)[0])

    def _q_and_var(self, batch: NDArray[Any]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        d = self.decide_checked(batch)
        return d.q[:, None], d.variance[:, None]

    def act(self, obs: Any) -> Any:
        """The command, of the action space's shape (a batch: ``(n, *shape)``)."""
        batch, single = self.observations(obs)
        shaped = self.act_checked(batch)
        return shaped[0] if single else shaped

    def act_checked(self, batch: NDArray[np.float64]) -> NDArray[np.float32]:
        """:meth:`act` for a batch that :meth:`observations` gave: ``(n, *shape)`` float32."""
        commands = self.action.from_unit(self._unit_actions(batch.reshape(len(batch), -1)))
        return commands.reshape(len(batch), *self.action.shape).astype(np.float32)

    def q_values(self, obs: Any) -> Any:
        """Q at the policy's command (a number, or ``(n,)`` for a batch)."""
        batch, single = self.observations(obs)
        q = self.decide_checked(batch).q
        return float(q[0]) if single else q

    def calls(self, obs: Any) -> Any:
        """Whether a penalty agent calls the expert here (``False`` for HULA, which asks by a
        threshold of its variance)."""
        batch, single = self.observations(obs)
        c = self.decide_checked(batch).calls
        return bool(c[0]) if single else c

    def disagreement(self, obs: Any) -> Any:
        """``|Q1 - Q2|`` at the policy's command: the twin critics' disagreement."""
        batch, single = self.observations(obs)
        d = self.decide_checked(batch).disagreement
        return float(d[0]) if single else d

    # --- artifacts --------------------------------------------------------------------------

    def make_env(self, **make_kwargs: Any) -> Any:
        """The environment it was trained on, rebuilt from its spec (imports what it names)."""
        return self.env_spec.make_env(**make_kwargs)

    def tensors(self) -> dict[str, NDArray[Any]]:
        return dict(self._tensors)

    def metadata(self) -> dict[str, Any]:
        meta = super().metadata()
        del meta["actions"]
        return {
            **meta,
            "env": self.env_spec.to_json(),
            "observation": self.space.to_json(),
            "action": self.action.to_json(),
            "call_steps": self.call_steps,
            "network": self.architecture,
        }
