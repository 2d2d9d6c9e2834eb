"""Experts for continuous control: who answers when a robot with a ``Box`` action space asks.

## Description
Each expert is an :class:`~hula_envs.experts.Expert`: ``expert(env)`` reads the true state of
``env.unwrapped`` (its public attributes) and returns the action it would take now, an array of
``env.action_space``'s shape and dtype within its bounds. It must find the unwrapped env's action
space there: a wrapper that changes actions (``RescaleAction``) is refused with ``ValueError``;
:class:`~hula_envs.wrappers.ActuatorNoise` keeps the space.

- :class:`PendulumSwingUp` (``Pendulum-v1``): energy pumping far from the top, then a linear
  quadratic regulator (LQR) of the linearized pendulum with the reward's own weights.
- :class:`MountainCarPush` (``MountainCarContinuous-v0``): full force along the velocity.
- :class:`InvertedPendulumBalance` (``InvertedPendulum-v5``, ``InvertedDoublePendulum-v5``):
  an LQR of the MuJoCo model linearized around its upright reference pose. It needs ``mujoco``
  (``pip install 'hula-envs[mujoco]'``) and ``scipy``, imported when a gain is first computed.

:func:`call_steps_for` says how many steps one expert call lasts by default.

```python
import gymnasium as gym

from hula_envs.control_experts import PendulumSwingUp, call_steps_for

env = gym.make("Pendulum-v1")
env.reset(seed=0)
expert = PendulumSwingUp()
action = expert(env)  # array([2.], dtype=float32), a torque in [-2, 2]
call_steps_for(env)  # 10: half a second at Pendulum's dt of 0.05 s
```
"""

from __future__ import annotations

import copy
import importlib
import math
import weakref
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from hula_envs.actuator_noise import as_box_action, box_actions
from hula_envs.checks import is_number

__all__ = [
    "CALL_SECONDS",
    "InvertedPendulumBalance",
    "MountainCarPush",
    "PendulumSwingUp",
    "call_steps_for",
]

CALL_SECONDS = 0.5
"""How long one expert call lasts by default in a continuous-control env, in seconds."""


def call_steps_for(env: gymnasium.Env[Any, Any]) -> int:
    """How many steps one expert call lasts by default in ``env``.

    ``1`` for a ``Discrete`` action space (or any other that is not a ``Box``): one move is what
    a discrete expert's answer means. For a ``Box`` one, half a second of control
    (:data:`CALL_SECONDS`): a step of a control env is a few hundredths of a second, too short
    for one answer to change the course of things (a pendulum falls in well under a second, a
    correction takes a few tenths), and a human who takes over holds control about that long.
    That is ``round(0.5 / dt)`` with ``dt`` the unwrapped env's ``dt`` where it has one
    (Pendulum-v1: 0.05 s, so 10 steps; MuJoCo envs), else ``1 / metadata["render_fps"]``, else
    ``1``; at least ``1``.
    """
    if not isinstance(env.action_space, spaces.Box):
        return 1
    dt: Any = getattr(env.unwrapped, "dt", None)
    if not is_number(dt) or float(dt) <= 0.0:
        fps: Any = env.metadata.get("render_fps")
        if not is_number(fps) or float(fps) <= 0.0:
            return 1
        dt = 1.0 / float(fps)
    return max(1, round(CALL_SECONDS / float(dt)))


def _base_space(env: gymnasium.Env[Any, Any], kind: type, who: str) -> tuple[Any, spaces.Box]:
    """``env.unwrapped`` (an instance of ``kind``) and ``env.action_space``, which must be the
    unwrapped env's; ``ValueError`` naming ``who`` otherwise."""
    base = env.unwrapped
    if not isinstance(base, kind):
        raise ValueError(f"{who} needs a {kind.__name__} underneath, got {type(base).__name__}")
    return base, _same_space(env, base, who)


def _same_space(env: gymnasium.Env[Any, Any], base: Any, who: str) -> spaces.Box:
    space = box_actions(env, who)
    if space != base.action_space:
        raise ValueError(
            f"{who} acts in the unwrapped env's action space {base.action_space}, but env has "
            f"{space}: a wrapper changes the actions (only ActuatorNoise and wrappers that keep "
            "the action space may sit in between)"
        )
    return space


def _pendulum_class() -> type:
    from gymnasium.envs.classic_control.pendulum import PendulumEnv

    return PendulumEnv


def _mountain_car_class() -> type:
    from gymnasium.envs.classic_control.continuous_mountain_car import Continuous_MountainCarEnv

    return Continuous_MountainCarEnv


def _riccati_gain(a: NDArray[Any], b: NDArray[Any], q: NDArray[Any], r: NDArray[Any]) -> Any:
    """The discrete LQR gain ``K`` (``u = -K x``), by iterating the Riccati equation: numpy only,
    for the small systems here."""
    p = q
    for _ in range(10_000):
        k = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
        p_next = q + a.T @ p @ (a - b @ k)
        if np.allclose(p_next, p, rtol=1e-12, atol=1e-12):
            break
        p = p_next
    return np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)


class PendulumSwingUp:
    """Swings Gymnasium's pendulum (``Pendulum-v1``) up and balances it, as an ``Expert``.

    ``expert(env)`` reads ``env.unwrapped.state`` (``[th, thdot]``, ``th = 0`` upright) and the
    pendulum's ``g``, ``m``, ``l``, ``dt`` and ``max_torque``. Within ``switch_angle`` of the top
    it applies the LQR gain of the pendulum's dynamics linearized there (its semi-implicit Euler
    step), with the reward's weights (``th**2 + 0.1 * thdot**2 + 0.001 * u**2``). Elsewhere it
    pumps energy: the torque ``energy_gain * (E_top - E) * sign(thdot)``, clipped, adds energy
    (``dE/dt = u * thdot``) below the energy ``E_top`` of resting at the top and removes it
    above; at rest it pushes in the positive direction.

    Arguments:
        switch_angle: the distance from the top, in radians, where the LQR takes over.
        energy_gain: the gain of the energy pumping (the default saturates: bang-bang).

    From random starts its mean return over an episode is about -135 (good agents: about -150).
    """

    def __init__(self, switch_angle: float = 0.5, energy_gain: float = 10.0) -> None:
        if not is_number(switch_angle) or not 0.0 < float(switch_angle) < math.pi:
            raise ValueError(f"switch_angle must be a number in (0, pi), got {switch_angle!r}")
        if not is_number(energy_gain) or float(energy_gain) <= 0.0:
            raise ValueError(f"energy_gain must be a positive number, got {energy_gain!r}")
        self.switch_angle = float(switch_angle)
        self.energy_gain = float(energy_gain)
        self._gains: dict[tuple[float, ...], NDArray[Any]] = {}

    def gain(self, g: float, m: float, l: float, dt: float) -> NDArray[Any]:  # noqa: E741
        """The LQR gain ``K`` (``u = -K @ [th, thdot]``) of a pendulum, cached per parameters."""
        key = (float(g), float(m), float(l), float(dt))
        gain = self._gains.get(key)
        if gain is None:
            a, b = 3.0 * g / (2.0 * l), 3.0 / (m * l * l)  # thdot' = a sin(th) + b u
            # newthdot = thdot + (a th + b u) dt; newth = th + newthdot dt
            big_a = np.array([[1.0 + a * dt * dt, dt], [a * dt, 1.0]])
            big_b = np.array([[b * dt * dt], [b * dt]])
            gain = _riccati_gain(big_a, big_b, np.diag([1.0, 0.1]), np.array([[0.001]]))
            self._gains[key] = gain
        return gain

    def __call__(self, env: gymnasium.Env[Any, Any]) -> NDArray[np.floating[Any]]:
        base, space = _base_space(env, _pendulum_class(), "PendulumSwingUp")
        state = getattr(base, "state", None)
        if state is None:
            raise ValueError("call reset() before asking the expert")
        th, thdot = float(state[0]), float(state[1])
        th = (th + math.pi) % (2.0 * math.pi) - math.pi
        g, m, l = float(base.g), float(base.m), float(base.l)  # noqa: E741
        if abs(th) < self.switch_angle:
            u = -float((self.gain(g, m, l, float(base.dt)) @ np.array([th, thdot]))[0])
        else:
            energy = m * l * l / 6.0 * thdot**2 + m * g * l / 2.0 * math.cos(th)
            u = self.energy_gain * (m * g * l / 2.0 - energy) * (1.0 if thdot >= 0 else -1.0)
        return as_box_action([u], space, "PendulumSwingUp's action")


class MountainCarPush:
    """Drives Gymnasium's mountain cars to the flag, as an ``Expert``: the continuous one
    (``MountainCarContinuous-v0``) and the discrete one (``MountainCar-v0``).

    ``expert(env)`` reads ``env.unwrapped.state`` (``[position, velocity]``) and pushes with
    full force along the velocity, to the left where it is ``0``: each swing adds as much energy
    as it can. It reaches the flag from every start, in about 80 steps (continuous) or
    within the discrete one's 200 (action 2 pushes right, 0 left).
    """

    def __call__(self, env: gymnasium.Env[Any, Any]) -> Any:
        from gymnasium.envs.classic_control.mountain_car import MountainCarEnv

        if isinstance(env.unwrapped, MountainCarEnv):
            return self._discrete(env, env.unwrapped)
        base, space = _base_space(env, _mountain_car_class(), "MountainCarPush")
        state = getattr(base, "state", None)
        if state is None:
            raise ValueError("call reset() before asking the expert")
        push = space.high if float(state[1]) > 0.0 else space.low
        return as_box_action(push, space, "MountainCarPush's action")

    @staticmethod
    def _discrete(env: gymnasium.Env[Any, Any], base: Any) -> int:
        if env.action_space != base.action_space:
            raise ValueError(
                f"MountainCarPush acts in MountainCar-v0's actions {base.action_space}, but env "
                f"has {env.action_space}: a wrapper changes the actions"
            )
        state = getattr(base, "state", None)
        if state is None:
            raise ValueError("call reset() before asking the expert")
        return 2 if float(state[1]) > 0.0 else 0


class InvertedPendulumBalance:
    """Balances a MuJoCo pendulum on a cart (``InvertedPendulum-v5``,
    ``InvertedDoublePendulum-v5``) with a linear quadratic regulator, as an ``Expert``.

    The gain comes from the model: a copy of ``env.unwrapped.model`` is linearized with MuJoCo's
    ``mjd_transitionFD`` around its reference pose ``qpos0`` (upright, at rest, no control), over
    a short Euler step (``mjd_transitionFD`` does not take the RK4 integrator of these models),
    which gives the continuous-time dynamics; they are discretized over the env's ``dt`` with the
    control held (as ``frame_skip`` steps hold it), and ``scipy.linalg.solve_discrete_are``
    gives the gain. ``expert(env)`` is ``-K @ [qpos - qpos0, qvel, act]`` of the true state
    (``env.unwrapped.data``), clipped to the bounds. Gains are cached per model object.

    Arguments:
        position_cost: the LQR's weight of each position coordinate (and actuator state).
        velocity_cost: its weight of each velocity.
        control_cost: its weight of each control.

    It keeps the pole up for the whole 1000 steps of ``InvertedPendulum-v5``, also with
    ``ActuatorNoise(scale=0.1)``. Needs ``mujoco`` and ``scipy``: ``ValueError`` if either is
    missing.
    """

    def __init__(
        self, position_cost: float = 1.0, velocity_cost: float = 0.1, control_cost: float = 0.1
    ) -> None:
        for name, value in (
            ("position_cost", position_cost),
            ("velocity_cost", velocity_cost),
            ("control_cost", control_cost),
        ):
            if not is_number(value) or float(value) <= 0.0:
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        self.position_cost = float(position_cost)
        self.velocity_cost = float(velocity_cost)
        self.control_cost = float(control_cost)
        self._gains: weakref.WeakKeyDictionary[Any, NDArray[Any]] = weakref.WeakKeyDictionary()

    def gain(self, env: gymnasium.Env[Any, Any]) -> NDArray[Any]:
        """The LQR gain ``K`` of ``env.unwrapped``'s model, computed on first use."""
        base = _mujoco_base(env)
        gain = self._gains.get(base.model)
        if gain is None:
            gain = self._solve(base.model, float(base.dt))
            self._gains[base.model] = gain
        return gain

    def __call__(self, env: gymnasium.Env[Any, Any]) -> NDArray[np.floating[Any]]:
        base = _mujoco_base(env)
        space = _same_space(env, base, "InvertedPendulumBalance")
        mujoco = _import("mujoco")
        model, data = base.model, base.data
        dq = np.zeros(model.nv)
        mujoco.mj_differentiatePos(model, dq, 1.0, model.qpos0, data.qpos)
        x = np.concatenate([dq, data.qvel, data.act])
        return as_box_action(-(self.gain(env) @ x), space, "InvertedPendulumBalance's action")

    def _solve(self, model: Any, dt: float, h: float = 1e-5) -> NDArray[Any]:
        mujoco = _import("mujoco")
        linalg = _import("scipy.linalg", "pip install scipy")
        m = copy.deepcopy(model)
        m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
        m.opt.timestep = h
        d = mujoco.MjData(m)
        mujoco.mj_resetData(m, d)  # qpos0, at rest, no control
        mujoco.mj_forward(m, d)
        nx, nu = 2 * m.nv + m.na, m.nu
        a, b = np.zeros((nx, nx)), np.zeros((nx, nu))
        mujoco.mjd_transitionFD(m, d, 1e-6, True, a, b, None, None)
        # x' = A_c x + B_c u from the short step x+ = (I + h A_c) x + h B_c u; then the exact
        # discretization over dt with u held: expm([[A_c, B_c], [0, 0]] dt).
        block = np.zeros((nx + nu, nx + nu))
        block[:nx, :nx] = (a - np.eye(nx)) / h
        block[:nx, nx:] = b / h
        held = linalg.expm(block * dt)
        ad, bd = held[:nx, :nx], held[:nx, nx:]
        costs = [self.position_cost] * m.nv + [self.velocity_cost] * m.nv
        q = np.diag(costs + [self.position_cost] * m.na)
        r = self.control_cost * np.eye(nu)
        p = linalg.solve_discrete_are(ad, bd, q, r)
        gain: NDArray[Any] = np.linalg.solve(r + bd.T @ p @ bd, bd.T @ p @ ad)
        return gain


_MUJOCO_HINT = "pip install 'hula-envs[mujoco]'"


def _import(name: str, hint: str = _MUJOCO_HINT) -> Any:
    """The module ``name``; ``ValueError`` with ``hint`` if it (or what it needs) is missing."""
    try:
        return importlib.import_module(name)
    except ImportError as error:  # Gymnasium's DependencyNotInstalled is one too
        raise ValueError(f"InvertedPendulumBalance needs {error.name or name}: {hint}") from error


def _mujoco_base(env: gymnasium.Env[Any, Any]) -> Any:
    """``env.unwrapped`` if it is a Gymnasium ``MujocoEnv``; ``ValueError`` otherwise."""
    base = env.unwrapped
    if not isinstance(base, _import("gymnasium.envs.mujoco.mujoco_env").MujocoEnv):
        raise ValueError(
            "InvertedPendulumBalance needs a Gymnasium MujocoEnv underneath "
            f"(InvertedPendulum-v5), got {type(base).__name__}"
        )
    return base
