"""The episodes ``hula-robot`` runs of an environment with continuous actions (a ``Box``): the
service answers a command each step, and a call hands control to the expert for the policy's
``call_steps`` steps (one call of the budget).

- ``ask``: the call starts. With the robot's own expert (a function of the env), the expert
  commands this step; with people at the service's console, the robot holds the policy's safe
  command (``hold_action``; a simulated env simply waits, no time passes) until a person
  answers, and that one command is held for the whole call (the person sees the env's render,
  where it has one). A request nobody answers in time
  is refunded and the robot moves by itself (the service then ends the call).
- ``expert``: a later step of the call: the robot's expert commands it again (it sees the env
  as it is now), or the person's command is held.

Every command the expert gives is reported to the service (``report_expert``, with the step's
index); the person's answer is recorded by the service itself. The expert's commands are made
through ``hula_envs.wrappers.unslipped_step``, so actuator noise never perturbs them.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any

from hula_client.client import HulaClient, Session
from hula_client.episodes import Episode, SessionTerms, show_scene, wait_for_person
from hula_client.errors import DecodeError
from hula_client.models import Action, StepResult


def _as_command(action: Action | None) -> tuple[float, ...] | None:
    if action is None:
        return None
    if isinstance(action, int):
        raise DecodeError(f"the service answered a move {action} where a command was due")
    return action


class _Expert:
    """Who commands the steps of a call: the robot's expert, or the person's held command."""

    def __init__(
        self, env: Any, session: Session, expert: Callable[[Any], Any] | None, timeout_s: float
    ) -> None:
        import numpy as np

        self.env, self.session, self.expert, self.timeout_s = env, session, expert, timeout_s
        space = env.action_space
        self._low = np.asarray(space.low, dtype=np.float64).ravel()
        self._high = np.asarray(space.high, dtype=np.float64).ravel()
        self.held: tuple[float, ...] | None = None
        """A person's answer, held for the whole call."""
        self.expired = 0

    def command(self, result: StepResult) -> tuple[float, ...] | None:
        """The expert's command for this step (``None``: the robot's own), reported."""
        if result.decision == "ask":
            self.held = None
            if self.expert is None:  # the robot holds result.hold_action while it waits
                show_scene(self.session, self.env)  # the person sees what the robot sees
                self.held = _as_command(wait_for_person(self.session, self.timeout_s))
                self.expired += self.held is None
                return self.held
        elif not result.expert:
            return None
        if self.expert is None:
            return self.held
        return self._own(result.index)

    def _own(self, index: int) -> tuple[float, ...] | None:
        import numpy as np

        given = self.expert(self.env) if self.expert is not None else None
        if given is None:  # no command: the robot's own
            return None
        flat = np.asarray(given, dtype=np.float64).ravel()
        if flat.shape != self._low.shape:
            raise ValueError(
                f"the expert gave {flat.size} numbers; the env's actions have {self._low.size}"
            )
        command = tuple(float(x) for x in np.clip(flat, self._low, self._high))
        self.session.report_expert(command, index=index)
        return command


def run_box_episode(
    env: Any,
    client: HulaClient,
    terms: SessionTerms,
    *,
    expert: Callable[[Any], Any] | None,
    seed: int | None,
) -> Episode:
    """One episode of a Gymnasium environment with a ``Box`` action space in its own session;
    ``expert(env)`` gives the expert's command (``None``: none, the robot's own), or, with
    ``expert=None``, people answer through the service (one command held for the call)."""
    import numpy as np

    from hula_envs.wrappers import unslipped_step

    space = env.action_space
    obs, _ = env.reset(seed=seed)
    without_noise = unslipped_step(env)
    session = terms.open(client, via_service=expert is None)
    who = _Expert(env, session, expert, terms.expert_timeout_s)
    total, calls, expert_steps, steps = 0.0, 0, 0, 0
    with contextlib.ExitStack() as open_stream:
        step = open_stream.enter_context(session.stream()).step if terms.stream else session.step
        while True:
            result = step(obs)
            command = who.command(result)
            if command is not None:
                calls += result.decision == "ask"
                expert_steps += 1
                act = np.asarray(command, dtype=space.dtype).reshape(space.shape)
                obs, reward, terminated, truncated, _ = without_noise(act)
            else:
                act = np.asarray(result.command, dtype=space.dtype).reshape(space.shape)
                obs, reward, terminated, truncated, _ = env.step(act)
            total += float(reward)
            steps += 1
            if terminated or truncated:
                break
    success = bool(terminated and float(reward) > 0)
    session.end(episode_return=total, success=success, steps=steps)
    return Episode(
        episode_return=total,
        calls=calls,
        success=success,
        steps=steps,
        expired=who.expired,
        expert_steps=expert_steps,
    )
