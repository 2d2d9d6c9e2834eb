"""The episodes ``hula-robot`` runs: a grid world or a Gymnasium environment stepped through a
session of the service, the expert moving where it asks (the world's, a person at the terminal,
a function of the env, or people at the service's console, who also see the env's render
where it has one: :func:`show_scene`)."""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hula_client._calls import MAX_WAIT_S
from hula_client.client import HulaClient, Session
from hula_client.errors import APIError, DecodeError, InvalidArgument, RequestTimedOut
from hula_client.images import encode_png
from hula_client.models import Action

KEYS = {
    **{"w": 0, "up": 0, "s": 1, "down": 1, "a": 2, "left": 2, "d": 3, "right": 3},
    **{"0": 0, "1": 1, "2": 2, "3": 3},
}
MOVES_HELP = "w/a/s/d, up/down/left/right or 0-3"
MIN_POLL_S = 1.0
"""The robot asks for an expert's answer at most this often."""
GRACE_S = 30.0
"""How long past a help request's deadline the robot waits for the service to say it expired."""


@dataclass(frozen=True)
class Episode:
    episode_return: float
    calls: int
    """Expert moves made."""
    success: bool
    steps: int
    expired: int = 0
    """Help requests no expert answered in time (the robot moved on its own)."""
    expert_steps: int | None = None
    """Continuous actions: the steps the expert commanded (a call lasts several); ``None``:
    as many as :attr:`calls`."""


@dataclass(frozen=True)
class SessionTerms:
    """What each episode's session is created with, and how its steps travel."""

    policy: str
    budget: int
    """Expert calls per episode."""
    threshold: float | None
    target_calls: float | None
    expert_timeout_s: float = 60.0
    """Where people answer through the service: how long a help request waits for them."""
    stream: bool = False
    """Send the steps over the session's WebSocket."""

    def open(self, client: HulaClient, *, via_service: bool) -> Session:
        """A session for one episode; ``via_service``: people answer its asks."""
        return client.create_session(
            self.policy,
            budget=self.budget,
            threshold=self.threshold,
            target_calls=self.target_calls,
            expert="service" if via_service else "robot",
            expert_timeout_s=self.expert_timeout_s if via_service else None,
        )


def refusal(answer: str, *, suggested: int) -> str | None:
    """Why a person's answer is not a move, or ``None`` where it is one."""
    if answer in KEYS or (not answer and suggested >= 0):
        return None
    if not answer:
        return f"type a move: one of {MOVES_HELP} (there is no suggested move here)"
    return f"{answer!r} is not a move: type one of {MOVES_HELP}"


def ask_person(world: Any, state: int, suggested: int) -> int:
    """The move a person at the terminal types for the robot in ``state`` (Enter: ``suggested``)."""
    marks = {state: "R"}
    print(world.draw(marks), file=sys.stderr)
    default = "" if suggested < 0 else ", Enter for the suggested one"
    while True:
        print(
            f"the robot asks for help: move [{MOVES_HELP}{default}]? ",
            end="",
            file=sys.stderr,
            flush=True,
        )
        line = sys.stdin.readline()
        if not line:
            raise EOFError("no answer from the terminal")
        answer = line.strip().lower()
        why = refusal(answer, suggested=suggested)
        if why is not None:
            print(why, file=sys.stderr)
            continue
        return KEYS[answer] if answer else suggested


def run_episode(
    env: Any,
    client: HulaClient,
    terms: SessionTerms,
    *,
    expert: Callable[[int, int], int] | None,
    seed: int | None,
    max_steps: int,
) -> Episode:
    """One episode in its own session; ``expert(state, robot_move)`` gives the expert's move,
    or, with ``expert=None``, people answer through the service (help requests).

    ``env`` is a ``GridWorldEnv``. The robot's own move is an ordinary (slippery) step; the
    expert's move, the built-in one or a person's, never slips (``apply_move``). The episode is
    cut off after ``max_steps`` steps of either kind.
    """
    from hula_envs.cells import GOAL

    world = env.unwrapped.world
    obs, info = env.reset(seed=seed)
    session = terms.open(client, via_service=expert is None)
    total, calls, steps, success, expired = 0.0, 0, 0, False, 0
    with contextlib.ExitStack() as open_stream:
        step = open_stream.enter_context(session.stream()).step if terms.stream else session.step
        while True:
            result = step(obs)
            move: int | None = None
            if result.ask:
                if expert is None:
                    move = _move(wait_for_person(session, terms.expert_timeout_s))
                    expired += move is None
                else:
                    move = expert(int(info["state"]), result.move)
                    session.report_expert(move)
            if move is not None:
                calls += 1
                obs, reward, terminated, _, info = env.unwrapped.apply_move(move)
            else:
                obs, reward, terminated, _, info = env.step(result.move)
            total += float(reward)
            steps += 1
            if terminated or steps >= max_steps:
                success = bool(terminated and world.grid.reshape(-1)[int(info["state"])] == GOAL)
                break
    session.end(episode_return=total, success=success, steps=steps)
    return Episode(episode_return=total, calls=calls, success=success, steps=steps, expired=expired)


def _move(action: Action | None) -> int | None:
    if action is not None and not isinstance(action, int):
        raise DecodeError(f"the service answered a command {list(action)} where a move was due")
    return action


_said: set[str] = set()
"""What :func:`show_scene` said already (each once a run)."""


def show_scene(session: Session, env: Any) -> None:
    """Attach the env's render (``render_mode="rgb_array"``) as a PNG to the help request the
    latest ask opened, for the person who answers it; an env without such a render attaches
    nothing. A render that fails, or an image the service refuses, is said once on stderr: the
    person then answers from the numbers alone."""
    if session.last_help_request is None or getattr(env, "render_mode", None) != "rgb_array":
        return
    try:
        frame = env.render()
    except Exception as exc:  # whatever the env's renderer raises
        _say(f"the env's render failed ({exc!r}): the person sees no image")
        return
    if frame is None:
        return
    try:
        session.attach_image(encode_png(frame), content_type="image/png")
    except InvalidArgument as exc:  # not an RGB frame of bytes
        _say(f"the env's render is no image ({exc}): the person sees no image")
    except APIError as exc:
        _say(f"the service refused the env's image ({exc}): the person sees no image")


def _say(message: str) -> None:
    if message not in _said:
        _said.add(message)
        print(f"hula-robot: warning: {message}", file=sys.stderr)


def wait_for_person(session: Session, timeout_s: float) -> Action | None:
    """The move (or command) a person gave at the console, or ``None`` if none came in time."""
    give_up = time.monotonic() + timeout_s + GRACE_S  # the service expires it before this
    while time.monotonic() < give_up:
        asked = time.monotonic()
        answer = session.wait_for_expert(timeout=MAX_WAIT_S)
        if not answer.pending:
            return answer.action  # None: expired, the call refunded
        # A service that holds long polls for less (HULA_LONG_POLL_MAX_S) is not asked again
        # and again at once.
        time.sleep(max(0.0, MIN_POLL_S - (time.monotonic() - asked)))
    raise RequestTimedOut(
        f"the service kept step {session.last_ask}'s help request open past its deadline"
    )


# --- a Gymnasium environment (--env) ---------------------------------------------------------


def run_env_episode(
    env: Any,
    client: HulaClient,
    terms: SessionTerms,
    *,
    expert: Callable[[Any], int] | None,
    seed: int | None,
) -> Episode:
    """One episode of a Gymnasium environment in its own session; ``expert(env)`` gives the
    expert's move (``-1``: none, the robot moves), or, with ``expert=None``, people answer
    through the service. The expert's move does not slip."""
    from hula_envs.wrappers import unslipped_step

    obs, _ = env.reset(seed=seed)
    without_slip = unslipped_step(env)
    session = terms.open(client, via_service=expert is None)
    total, calls, steps, expired = 0.0, 0, 0, 0
    with contextlib.ExitStack() as open_stream:
        step = open_stream.enter_context(session.stream()).step if terms.stream else session.step
        while True:
            result = step(obs)
            move: int | None = None
            if result.ask and expert is None:
                show_scene(session, env)  # the person sees what the robot sees
                move = _move(wait_for_person(session, terms.expert_timeout_s))
                expired += move is None
            elif result.ask and expert is not None:
                move = int(expert(env))
                if move < 0:  # no move (no safe path): the robot's own
                    move = None
                else:
                    session.report_expert(move)
            if move is not None:
                calls += 1
                obs, reward, terminated, truncated, _ = without_slip(move)
            else:
                obs, reward, terminated, truncated, _ = env.step(result.move)
            total += float(reward)
            steps += 1
            if terminated or truncated:
                break
    success = bool(terminated and float(reward) > 0)
    session.end(episode_return=total, success=success, steps=steps)
    return Episode(episode_return=total, calls=calls, success=success, steps=steps, expired=expired)
