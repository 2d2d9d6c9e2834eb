"""What the ``hula`` subcommands share: argument types that reject bad input in one line, the
parser that reports a bad argument in one line (a mistyped option with the subcommand's usage
and the option it most likely meant), the help formatter that shows each option's default, and
:func:`run`, which runs a parsed command."""

from __future__ import annotations

import argparse
import contextlib
import difflib
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from types import FrameType
from typing import Any, NoReturn

# hula-robot's command-line pieces, which hula's extend: one behaviour for both programs. The
# commands import EXIT_USAGE, cwd_importable and whole from here.
from hula_client import robot_args
from hula_client.robot_args import EXIT_USAGE as EXIT_USAGE
from hula_client.robot_args import cwd_importable as cwd_importable
from hula_client.robot_args import number
from hula_client.robot_args import whole as whole

EXIT_INTERRUPTED = 130
"""Exit status after Ctrl-C, as a shell reports SIGINT."""
EXIT_TERMINATED = 128 + signal.SIGTERM
"""Exit status after SIGTERM (``kill``), as a shell reports it."""


class Terminated(BaseException):
    """SIGTERM arrived: raised in the main thread so that ``finally`` blocks and context
    managers run (a process pool stops its workers) before the process exits."""


def _terminate(signum: int, frame: FrameType | None) -> None:
    # Once: a second SIGTERM during the clean-up would cut it short (workers left behind).
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise Terminated


@contextlib.contextmanager
def _sigterm_unwinds() -> Iterator[None]:
    # Python's default for SIGTERM ends the process at once, clean-up skipped: a reproduction's
    # spawned workers were left running for an hour. `hula serve` puts the default back
    # (uvicorn handles SIGTERM itself, then sends it again to the handler it found).
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGTERM)
    if previous is signal.SIG_IGN or previous is None:  # ignored on purpose, or set from C
        yield
        return
    signal.signal(signal.SIGTERM, _terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


# The option types of hula-robot's command line, which hula-service depends on: one parser of
# each kind for both programs.
non_negative_int = whole(0)
positive_int = whole(1)
finite_float = number()
positive_float = number(positive=True)
non_negative_float = number(low=0.0)


class HelpFormatter(robot_args.HelpFormatter):
    """Adds ``(default: X)`` to an option's help, unless the help already says what the default
    is or there is none to show (an unset option, a flag that is off, an empty list)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is argparse.SUPPRESS or action.default in ([], ()):
            return action.help
        return super()._get_help_string(action)


def suggestion(word: str, choices: Sequence[str]) -> str | None:
    """The one of ``choices`` closest to a mistyped ``word``, if any is close."""
    close = difflib.get_close_matches(word, list(choices), n=1)
    return close[0] if close else None


def _options(parser: argparse.ArgumentParser) -> list[str]:
    """``parser``'s option strings, less those of hidden (deprecated) options."""
    return [
        flag
        for action in parser._actions
        if action.help is not argparse.SUPPRESS
        for flag in action.option_strings
    ]


def unknown_options(parser: argparse.ArgumentParser, args: Sequence[str]) -> list[str]:
    """The ``--long`` options in ``args`` that ``parser`` does not know, neither whole nor as
    the abbreviation argparse accepts; none for a parser of subcommands (its ``args`` hold
    theirs too)."""
    if any(isinstance(a, argparse._SubParsersAction) for a in parser._actions):
        return []
    known = [flag for a in parser._actions for flag in a.option_strings]
    unknown = []
    for arg in args:
        if arg == "--":  # what follows is positional
            break
        flag = arg.partition("=")[0]
        if len(flag) > 2 and flag.startswith("--") and not any(k.startswith(flag) for k in known):
            unknown.append(flag)
    return unknown


def unrecognized_message(parser: argparse.ArgumentParser, extras: Sequence[str]) -> str:
    """``unrecognized arguments: ...``, with ``did you mean `--episodes`?`` for each mistyped
    option close to one of ``parser``'s (hidden options are never suggested)."""
    options = _options(parser)
    flags = [arg.partition("=")[0] for arg in extras if arg.startswith("-")]
    meant = [(flag, suggestion(flag, options)) for flag in flags]
    hints = [
        f"`{close}`" + (f" for {flag}" if len(flags) > 1 else "") for flag, close in meant if close
    ]
    message = f"unrecognized arguments: {' '.join(extras)}"
    if hints:
        message += f": did you mean {', '.join(hints)}?"
    return message


class _Subcommands(argparse._SubParsersAction):  # type: ignore[type-arg]
    """Subcommands whose parsers report their own unknown arguments (argparse leaves them to
    the top-level parser, whose usage and help say nothing of the subcommand's options)."""

    def add_parser(self, name: str, **kwargs: Any) -> argparse.ArgumentParser:
        parser: argparse.ArgumentParser = super().add_parser(name, **kwargs)
        if isinstance(parser, OneLineParser):
            parser.is_subcommand = True
        return parser


class OneLineParser(robot_args.Parser):
    """Reports a bad argument in one line (argparse would also print the usage), exit status 2.

    An unknown option is reported first, after the usage of the (sub)command it was given to,
    with the option it most likely meant (``did you mean `--episodes`?``), as is a mistyped
    choice or subcommand. Its help shows each option's default (:class:`HelpFormatter`).
    """

    is_subcommand = False
    """Set on the parsers of subcommands: they report their own unknown arguments."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)
        self.register("action", "parsers", _Subcommands)

    def error(self, message: str) -> NoReturn:
        # A mistyped option is the likelier cause of whatever else went wrong (its value taken
        # for a positional, a required option missing): it is what to report.
        unknown = unknown_options(self, self._given)
        if unknown:
            self.unrecognized(unknown)
        self._fail(message)

    def unrecognized(self, extras: Sequence[str]) -> NoReturn:
        """Exit on arguments nothing took: this parser's usage, then one error line that
        suggests the option each mistyped one most likely meant."""
        self.print_usage(sys.stderr)
        self._fail(unrecognized_message(self, extras))

    def _check_value(self, action: argparse.Action, value: Any) -> None:
        try:
            super()._check_value(action, value)
        except argparse.ArgumentError as exc:
            close = suggestion(str(value), [str(c) for c in action.choices or ()])
            if close is None:
                raise
            raise argparse.ArgumentError(
                action, f"{exc.message}: did you mean `{close}`?"
            ) from None

    def parse_known_args(  # type: ignore[override]
        self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None
    ) -> tuple[argparse.Namespace, list[str]]:
        self._given = list(sys.argv[1:] if args is None else args)
        parsed, extras = super().parse_known_args(args, namespace)
        if extras and self.is_subcommand:
            self.unrecognized(extras)
        return parsed, extras


NO_TORCH = (
    "this command trains, and training needs torch, which is not installed (serving needs none): "
    "pip install 'hula-service[train]' (in a checkout, pip install torch==2.13.0 first for the "
    "CPU build, then pip install -e '.[train]')"
)


def run(args: argparse.Namespace, *, prog: str, interrupted: str = "interrupted") -> int:
    """Run the parsed command ``args.func(args)`` and return its exit status.

    A ``ValueError`` or ``OSError`` (a user error) ends with one ``PROG: error: ...`` line on
    stderr and status 2, as does a command that needs torch where it is not installed (serving
    needs none: it is the ``train`` extra's, :data:`NO_TORCH` says how to get it); Ctrl-C with
    ``PROG: INTERRUPTED`` and status 130; SIGTERM, after the same clean-up as Ctrl-C's, with
    ``PROG: terminated`` and status 143.
    """
    try:
        with _sigterm_unwinds():
            return int(args.func(args))
    except Terminated:
        print(f"{prog}: terminated", file=sys.stderr)
        return EXIT_TERMINATED
    except ModuleNotFoundError as exc:
        if exc.name != "torch":
            raise
        print(f"{prog}: error: {NO_TORCH}", file=sys.stderr)
        return EXIT_USAGE
    except (ValueError, OSError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{prog}: {interrupted}", file=sys.stderr)
        return EXIT_INTERRUPTED
