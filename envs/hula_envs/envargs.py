"""The command-line options that describe an environment, for ``hula train``, ``hula
calibrate``/``evaluate`` and ``hula-robot`` alike: one set of option types, parsed into an
:class:`~hula_envs.envspec.EnvSpec`.

Parsing imports nothing the options name. :func:`import_targets` imports them (before the
environment is built, so that a module not found is an error naming its option), and
:func:`expert_for` finds the expert. Errors are ``ValueError`` with the message to print.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable
from typing import Any, TypeVar

from hula_envs.envspec import EnvSpec, EnvSpecError, WrapperSpec

_T = TypeVar("_T")

ENV_OPTIONS = (
    "--env-kwargs",
    "--wrapper",
    "--slip-actions",
    "--noise",
    "--actions",
    "--max-episode-steps",
    "--num-envs",
)
"""Options that only an environment takes (``--slip`` also applies to a world)."""
EXPERT_HOW = (
    "pass --expert MODULE:CALLABLE, your function of the env that returns the expert's action "
    "(MODULE may be a file MODULE.py in the current directory)"
)
"""What a command says to do where the env has no shipped expert."""
SLIP_HELP = (
    "probability that an action is replaced by a random one (default: a world's own slip; 0 "
    "for --env; with continuous actions a uniformly random command, ActuatorNoise)"
)


def _converted(text: str, convert: Callable[[str], _T], expected: str) -> _T:
    """``convert(text)``, or the option's error: ``expected ..., got 'text'``."""
    try:
        return convert(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None


def indices(text: str) -> list[int]:
    """Comma-separated non-negative action indices, such as ``0,1,2``."""
    values = _converted(
        text,
        lambda t: [int(x) for x in t.split(",")],
        "comma-separated action indices like 0,1,2",
    )
    if not values or min(values) < 0:
        raise argparse.ArgumentTypeError(f"expected non-negative action indices, got {text!r}")
    return values


def json_object(text: str) -> dict[str, Any]:
    """A JSON object."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"expected a JSON object: {exc}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}")
    return value


def probability(text: str) -> float:
    """A number in [0, 1]."""
    value = _converted(text, float, "a number")
    if not math.isfinite(value) or not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1], got {text!r}")
    return value


def _non_negative_float(text: str) -> float:
    """A finite number ``>= 0``."""
    value = _converted(text, float, "a number")
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """An integer ``>= 1``."""
    value = _converted(text, int, "a whole number")
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _wrapper(text: str) -> tuple[str, dict[str, Any]]:
    target, sep, kwargs = text.partition("=")
    return target, json_object(kwargs) if sep else {}


class _Noted(argparse.Action):
    """Stores the value and notes that an env-only option was given (refused with a world)."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        if self.dest == "wrapper":
            values = [*(getattr(namespace, self.dest) or []), values]
        setattr(namespace, self.dest, values)
        namespace.env_options_given = [*namespace.env_options_given, option_string]


def add_env_arguments(
    parser: argparse.ArgumentParser, group: Any, *, slip_help: str = SLIP_HELP
) -> None:
    """``--env ID`` / ``--entry-point MODULE:CALLABLE`` / ``--env-spec FILE`` in ``group``
    (a mutually exclusive group, beside ``--world`` where the command has one), and the
    options that shape the environment in ``parser``."""
    group.add_argument(
        "--env",
        metavar="ID",
        help="a Gymnasium environment id (Discrete actions); MODULE:ID imports MODULE first",
    )
    group.add_argument(
        "--entry-point",
        metavar="MODULE:CALLABLE",
        help="a callable that makes the environment (MODULE may be a file MODULE.py in the "
        "current directory)",
    )
    group.add_argument(
        "--env-spec",
        metavar="FILE",
        help="an env spec as JSON (EnvSpec.to_json's format: a policy.json's 'env')",
    )
    parser.set_defaults(env_options_given=[])
    parser.add_argument(
        "--env-kwargs",
        type=json_object,
        action=_Noted,
        metavar="JSON",
        help="the env's keyword arguments, a JSON object (default: none)",
    )
    parser.add_argument(
        "--wrapper",
        type=_wrapper,
        action=_Noted,
        metavar="MODULE:CLASS[=JSON]",
        help="a wrapper, with kwargs as JSON after '='; repeat to apply several, in order "
        "(default: none)",
    )
    parser.add_argument(
        "--actions",
        type=indices,
        action=_Noted,
        metavar="A,B,..",
        help="keep only these actions, in this order (default: all)",
    )
    parser.add_argument("--slip", type=probability, metavar="P", help=slip_help)
    parser.add_argument(
        "--slip-actions",
        type=indices,
        action=_Noted,
        metavar="A,B,..",
        help="what a slip draws from, indices after --actions (default: all)",
    )
    parser.add_argument(
        "--noise",
        type=_non_negative_float,
        action=_Noted,
        metavar="SCALE",
        help="continuous actions: Gaussian noise added to each command, its standard deviation "
        "this share of the bounds' half-width, clipped to them (ActuatorNoise; default: 0)",
    )
    parser.add_argument(
        "--max-episode-steps",
        type=positive_int,
        action=_Noted,
        metavar="N",
        help="the env's episode limit (default: the registered one, if any)",
    )


def env_given(args: argparse.Namespace) -> bool:
    """Whether the parsed options name an environment (``--env``, ``--entry-point`` or
    ``--env-spec``)."""
    return any(getattr(args, k, None) is not None for k in ("env", "entry_point", "env_spec"))


def env_spec(args: argparse.Namespace) -> EnvSpec:
    """The :class:`EnvSpec` of options parsed by :func:`add_env_arguments`; ``ValueError``
    (:class:`EnvSpecError`) naming the option and why."""
    if args.env_spec is not None:
        if args.env_options_given or args.slip is not None:
            raise EnvSpecError("--env-spec holds the whole spec: give no other env option")
        try:
            with open(args.env_spec, encoding="utf-8") as f:
                text = f.read(1 << 20)
        except OSError as exc:
            raise EnvSpecError(f"--env-spec {args.env_spec}: {exc.strerror or exc}") from None
        try:
            return EnvSpec.loads(text)
        except EnvSpecError as exc:
            raise EnvSpecError(f"--env-spec {args.env_spec}: {exc}") from None
    return EnvSpec(
        id=args.env,
        entry_point=args.entry_point,
        kwargs=args.env_kwargs or {},
        wrappers=tuple(WrapperSpec(t, k) for t, k in (args.wrapper or [])),
        max_episode_steps=args.max_episode_steps,
        actions=None if args.actions is None else tuple(args.actions),
        slip=0.0 if args.slip is None else args.slip,
        slip_actions=None if args.slip_actions is None else tuple(args.slip_actions),
        noise=0.0 if args.noise is None else args.noise,
    )


def import_targets(spec: EnvSpec, *, given_as: str | None = None) -> None:
    """Import the modules ``spec`` names (its entry point, wrappers, ``MODULE:ID``) before the
    environment is built, so that one that is not found is an error naming where it was given
    and what to check (:class:`~hula_envs.targets.TargetError`), rather than the environment's
    traceback. ``given_as``: where the spec came from (``--env-spec FILE``, an artifact, a
    served policy) if not from the options."""
    from hula_envs.targets import import_module, import_target

    def where(flag: str, field: str) -> str:
        return f"{given_as} ({field})" if given_as else flag

    if spec.entry_point is not None:
        import_target(spec.entry_point, what=where("--entry-point", "entry_point"))
    for wrapper in spec.wrappers:
        import_target(wrapper.target, what=where("--wrapper", "wrappers"))
    if spec.id is not None and ":" in spec.id:
        import_module(spec.id.partition(":")[0], what=where("--env", "id"), target=spec.id)


def expert_for(target: str | None, make_env: Callable[[], Any], *, how: str = EXPERT_HOW) -> Any:
    """The expert ``--expert`` names (imported), else the shipped one for the environment
    ``make_env()`` builds; ``ValueError`` naming ``--expert`` and what to do (``how``) where
    the target cannot be loaded or the env has no shipped expert."""
    from hula_envs.experts import NoShippedExpert, default_expert, load_expert
    from hula_envs.targets import import_target

    if target is not None:
        try:
            import_target(target, what="--expert")
            return load_expert(target)
        except ValueError as exc:  # a TargetError, or load_expert's: not callable
            raise ValueError(
                str(exc) if str(exc).startswith("--") else f"--expert: {exc}"
            ) from None
    env = make_env()
    try:
        return default_expert(env)
    except NoShippedExpert as exc:
        raise ValueError(exc.message(how)) from None
    finally:
        env.close()
