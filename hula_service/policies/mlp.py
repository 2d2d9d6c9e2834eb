"""The policy that serves the Q/M networks of DQN HULA: a numpy forward pass of their weights.

Training uses the torch network of :mod:`hula_service.learn.network`; a saved policy answers
with the same weights read from safetensors, so serving needs no torch and a batch of one is
cheap.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hula_envs.cells import OUTSIDE_CODE, WINDOW_CODES
from hula_envs.world import World
from hula_service.policies.policy import MAX_PARAMETERS, Algo, Policy, PolicyError

WINDOW_VALUES = np.array(sorted({OUTSIDE_CODE, *WINDOW_CODES.values()}), dtype=np.float64)
_CODE_MIN = int(WINDOW_VALUES.min())
_VALID_CODE = np.zeros(int(WINDOW_VALUES.max()) - _CODE_MIN + 1, dtype=np.bool_)
_VALID_CODE[(WINDOW_VALUES - _CODE_MIN).astype(np.int64)] = True


def _layers(
    tensors: dict[str, NDArray[Any]], prefix: str
) -> list[tuple[NDArray[Any], NDArray[Any]]]:
    """The (weight, bias) pairs of a Sequential stored under ``prefix``, in order."""
    idx = sorted({int(k[len(prefix) :].split(".")[0]) for k in tensors if k.startswith(prefix)})
    return [(tensors[f"{prefix}{i}.weight"], tensors[f"{prefix}{i}.bias"]) for i in idx]


Layers = list[tuple[NDArray[Any], NDArray[Any]]]


def _fuse(tensors: dict[str, NDArray[Any]], shared_trunk: bool) -> Layers:
    """One stack of (W^T, b) computing Q and M side by side: the output is ``[Q | M]``.

    Separate networks become one wider network with block-diagonal weights, so a forward pass
    is three matrix products whatever the batch size.
    """
    if shared_trunk:
        trunk = _layers(tensors, "trunk.0.")
        head_w = np.concatenate([tensors["q_head.weight"], tensors["m_head.weight"]])
        head_b = np.concatenate([tensors["q_head.bias"], tensors["m_head.bias"]])
        pairs = [*trunk, (head_w, head_b)]
        return [(np.ascontiguousarray(w.T), b) for w, b in pairs]
    fused: Layers = []
    for i, ((wq, bq), (wm, bm)) in enumerate(
        zip(_layers(tensors, "q_net."), _layers(tensors, "m_net."), strict=True)
    ):
        if i == 0:  # both read the same input
            w = np.concatenate([wq.T, wm.T], axis=1)
        else:
            w = np.zeros((wq.shape[1] + wm.shape[1], wq.shape[0] + wm.shape[0]), dtype=np.float32)
            w[: wq.shape[1], : wq.shape[0]] = wq.T
            w[wq.shape[1] :, wq.shape[0] :] = wm.T
        fused.append((np.ascontiguousarray(w), np.concatenate([bq, bm])))
    return fused


def _forward(layers: Layers, x: NDArray[Any]) -> NDArray[Any]:
    for i, (w, b) in enumerate(layers):
        x = x @ w + b
        if i < len(layers) - 1:
            np.maximum(x, 0.0, out=x)
    return x


MAX_LAYERS = 16
"""Most hidden layers of a served network."""

VARIANCE_HEADS = ("moment", "direct")
"""What a network's second output is: the second moment M of the return (the variance is
``M - Q^2``; what artifacts without ``network.variance`` hold) or the variance itself."""

_REQUIRED: dict[str, type] = {
    "obs_size": int,
    "hidden": list,
    "n_actions": int,
    "shared_trunk": bool,
    "return_scale": float,
}


def check_architecture(arch: Any, *, world: World, algo: str) -> dict[str, Any]:
    """``policy.json``'s ``network``, checked against the world and the size caps.

    Nothing is allocated: the sizes are checked as numbers before any weight is read.
    """
    if world.observation != "window":
        raise PolicyError("a DQN policy needs a world with window observations")
    obs_size = math.prod(world.observation_shape)
    return check_network(
        arch,
        obs_size=obs_size,
        n_actions=Algo(algo).n_actions,
        inputs=f"the world's {world.window}x{world.window} window ({obs_size})",
        actions=f"for {algo}",
    )


def check_network(
    arch: Any, *, obs_size: int, n_actions: int, inputs: str, actions: str
) -> dict[str, Any]:
    """``policy.json``'s ``network``: its fields, its sizes against the observation's
    ``obs_size`` and ``n_actions`` (``inputs`` and ``actions`` say whose, for messages), and the
    size caps. Nothing is allocated."""
    if not isinstance(arch, dict):
        raise PolicyError("a DQN policy needs a 'network' object")
    for key, kind in _REQUIRED.items():
        value = arch.get(key)
        ok = isinstance(value, kind) or (kind is float and isinstance(value, int))
        if not ok or (isinstance(value, bool) and kind is not bool):
            raise PolicyError(f"network.{key} must be a {kind.__name__}, got {value!r}")
    hidden = arch["hidden"]
    if not all(isinstance(h, int) and not isinstance(h, bool) and h > 0 for h in hidden):
        raise PolicyError("network.hidden must list positive layer widths")
    if len(hidden) > MAX_LAYERS:
        raise PolicyError(f"network.hidden has {len(hidden)} layers, at most {MAX_LAYERS}")
    if arch.get("activation", "relu") != "relu":
        raise PolicyError(f"unsupported activation {arch.get('activation')!r}")
    if not (math.isfinite(arch["return_scale"]) and arch["return_scale"] > 0):
        raise PolicyError("network.return_scale must be a positive number")
    if arch.get("variance", "moment") not in VARIANCE_HEADS:
        raise PolicyError(
            f"network.variance must be one of {list(VARIANCE_HEADS)}, got {arch['variance']!r}"
        )
    if arch["n_actions"] != n_actions:
        raise PolicyError(
            f"network.n_actions must be {n_actions} {actions}, got {arch['n_actions']}"
        )
    if arch["obs_size"] != obs_size:
        raise PolicyError(f"network.obs_size {arch['obs_size']} does not match {inputs}")
    parameters = sum(math.prod(s) for s in tensor_shapes(arch).values())
    if parameters > MAX_PARAMETERS:
        raise PolicyError(
            f"network.hidden {hidden} makes {parameters} parameters, more than the "
            f"{MAX_PARAMETERS} supported"
        )
    return arch


def tensor_shapes(arch: dict[str, Any]) -> dict[str, tuple[int, ...]]:
    """The names and shapes of :class:`Network`'s ``state_dict`` for an architecture.

    Computed from the sizes alone (no torch): ``nn.Linear(i, o)`` holds ``weight (o, i)`` and
    ``bias (o,)``, and :func:`_mlp` puts a ReLU between linear layers (indices 0, 2, 4, ...).
    """

    def linear(prefix: str, i: int, o: int) -> dict[str, tuple[int, ...]]:
        return {f"{prefix}weight": (o, i), f"{prefix}bias": (o,)}

    def mlp(prefix: str, sizes: list[int]) -> dict[str, tuple[int, ...]]:
        out: dict[str, tuple[int, ...]] = {}
        for k in range(len(sizes) - 1):
            out |= linear(f"{prefix}{2 * k}.", sizes[k], sizes[k + 1])
        return out

    sizes = [int(arch["obs_size"]), *(int(h) for h in arch["hidden"])]
    n = int(arch["n_actions"])
    if arch["shared_trunk"]:
        return {
            **mlp("trunk.0.", sizes),
            **linear("q_head.", sizes[-1], n),
            **linear("m_head.", sizes[-1], n),
        }
    return {**mlp("q_net.", [*sizes, n]), **mlp("m_net.", [*sizes, n])}


def network_tensors(
    tensors: dict[str, NDArray[Any]], arch: dict[str, Any]
) -> dict[str, NDArray[np.float32]]:
    """``tensors`` as float32 arrays, once their names and shapes are :func:`tensor_shapes`'s
    of ``arch`` (else :class:`PolicyError`)."""
    arrays = {k: np.asarray(v, dtype=np.float32) for k, v in tensors.items()}
    expected = tensor_shapes(arch)
    if set(expected) != set(arrays):
        raise PolicyError(
            f"weights do not match the architecture: expected tensors {sorted(expected)}, "
            f"got {sorted(arrays)}"
        )
    for name, shape in expected.items():
        if shape != arrays[name].shape:
            raise PolicyError(
                f"tensor {name!r} has shape {list(arrays[name].shape)}, expected {list(shape)}"
            )
    return arrays


class FusedNetwork:
    """The Q and M networks of a weights dict as one numpy stack (:func:`_fuse`)."""

    def __init__(self, tensors: dict[str, NDArray[Any]], architecture: dict[str, Any]) -> None:
        self.n_actions = int(architecture["n_actions"])
        self.scale = float(architecture["return_scale"])
        self.direct = architecture.get("variance", "moment") == "direct"
        # float64: BLAS rounds float32 products differently by batch size (its kernels differ
        # for the tail rows), so an observation would get other Q-values in another batch.
        self._fused = [
            (w.astype(np.float64), b.astype(np.float64))
            for w, b in _fuse(tensors, bool(architecture["shared_trunk"]))
        ]

    def q_and_m(self, batch: NDArray[Any]) -> tuple[NDArray[Any], NDArray[Any]]:
        """Q and M (or the variance, :attr:`direct`) in scaled units, rounded to the weights'
        float32."""
        # Rounded to float32: what is left of the float64 sums' order is gone.
        out = _forward(self._fused, batch.reshape(len(batch), -1).astype(np.float64))
        out = out.astype(np.float32)
        n = self.n_actions
        return out[:, :n], out[:, n:]

    def q_and_var(self, batch: NDArray[Any]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Q ``(n, actions)`` and the variance (``M - Q^2``, or the second output itself), in
        units of the return."""
        q, m = self.q_and_m(batch)
        q64, m64 = q.astype(np.float64), m.astype(np.float64)
        var = m64 if self.direct else m64 - q64**2
        return q64 * self.scale, var * self.scale**2


class DQNPolicy(Policy):
    """A DQN HULA or penalty policy over window observations."""

    kind = "dqn"

    def __init__(
        self,
        *,
        world: World,
        algo: str,
        settings: dict[str, Any],
        stats: dict[str, Any],
        tensors: dict[str, NDArray[Any]],
        architecture: dict[str, Any],
    ) -> None:
        super().__init__(world=world, algo=algo, settings=settings, stats=stats)
        if world.observation != "window":
            raise PolicyError("a DQN policy needs a world with window observations")
        self.architecture = architecture
        self._tensors = network_tensors(tensors, architecture)
        self.scale = float(architecture["return_scale"])
        self._check_shapes()
        self._net = FusedNetwork(self._tensors, architecture)

    def _check_shapes(self) -> None:
        arch = self.architecture
        if arch["n_actions"] != self.n_actions:
            raise PolicyError(
                f"{self.algo} needs {self.n_actions} actions, weights have {arch['n_actions']}"
            )
        if arch["obs_size"] != int(np.prod(self.world.observation_shape)):
            raise PolicyError("the network's input size does not match the world's window")

    def _check_values(self, batch: NDArray[Any]) -> None:
        # Codes are small integers: index a table of the valid ones.
        shifted = batch - _CODE_MIN
        idx = shifted.astype(np.int64)
        ok = (idx == shifted) & (idx >= 0) & (idx < len(_VALID_CODE))
        ok[ok] = _VALID_CODE[idx[ok]]
        if not ok.all():
            bad = batch[~ok][0]
            raise ValueError(
                f"window observations hold cell codes {WINDOW_VALUES.tolist()}, got {bad:g}"
            )

    def _q_and_var(self, batch: NDArray[Any]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        self._check_values(batch)
        return self._net.q_and_var(batch)

    def tensors(self) -> dict[str, NDArray[Any]]:
        return dict(self._tensors)

    def metadata(self) -> dict[str, Any]:
        return {**super().metadata(), "network": self.architecture}
