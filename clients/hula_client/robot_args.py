"""The pieces of ``hula-robot``'s command line: a parser that reports a bad argument in one
line (and a mistyped option with the one it most likely meant), help with defaults, and the
option types."""

from __future__ import annotations

import argparse
import contextlib
import difflib
import math
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import NoReturn

EXIT_USAGE = 2
EXPERTS = ("builtin", "human", "service")


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Adds ``(default: X)`` to an option's help, as ``hula``'s help does, unless the help says
    what the default is already or there is none to show (unset, off)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text, default = action.help or "", action.default
        if "default" in text.lower() or default is None or default is False:
            return action.help
        return super()._get_help_string(action)


def _close(word: str, choices: Sequence[str]) -> str | None:
    found = difflib.get_close_matches(word, list(choices), n=1)
    return found[0] if found else None


class Parser(argparse.ArgumentParser):
    """Reports a bad argument in one line, as ``hula`` does (argparse would print the usage);
    an unknown option after the usage, with the option it most likely meant."""

    _given: Sequence[str] = ()

    def error(self, message: str) -> NoReturn:
        # A mistyped option is the likelier cause of whatever else went wrong: report it.
        known = [flag for a in self._actions for flag in a.option_strings]
        unknown = []
        for arg in self._given:
            if arg == "--":
                break
            flag = arg.partition("=")[0]
            if (
                len(flag) > 2
                and flag.startswith("--")
                and not any(k.startswith(flag) for k in known)
            ):
                unknown.append(flag)
        if unknown:
            self.unrecognized(unknown)
        self._fail(message)

    def _fail(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")

    def unrecognized(self, extras: Sequence[str]) -> NoReturn:
        """The usage, then one error line with ``did you mean `--episodes`?``."""
        options = [flag for a in self._actions for flag in a.option_strings]
        flags = [arg.partition("=")[0] for arg in extras if arg.startswith("-")]
        meant = [(flag, _close(flag, options)) for flag in flags]
        hints = [f"`{c}`" + (f" for {f}" if len(flags) > 1 else "") for f, c in meant if c]
        message = f"unrecognized arguments: {' '.join(extras)}"
        if hints:
            message += f": did you mean {', '.join(hints)}?"
        self.print_usage(sys.stderr)
        self._fail(message)

    def parse_args(  # type: ignore[override]
        self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None
    ) -> argparse.Namespace:
        self._given = list(sys.argv[1:] if args is None else args)
        parsed, extras = self.parse_known_args(args, namespace)
        if extras:
            self.unrecognized(extras)
        return parsed


@contextlib.contextmanager
def cwd_importable() -> Iterator[None]:
    """The current directory on ``sys.path`` while the program runs, as ``python -m`` puts it,
    so that ``--expert mymod:fn`` finds ``mymod.py`` there (the console script's path starts
    with its own folder instead); last, so that a file there never shadows a package."""
    try:
        cwd = os.getcwd()
    except OSError:
        cwd = ""
    if not cwd or cwd in sys.path or "" in sys.path:
        yield
        return
    sys.path.append(cwd)
    try:
        yield
    finally:
        with contextlib.suppress(ValueError):
            sys.path.remove(cwd)


def whole(low: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
        return value

    return parse


def number(*, positive: bool = False, low: float | None = None) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
        if positive and value <= 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        if low is not None and value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low:g}, got {text}")
        return value

    return parse


def expert(text: str) -> str:
    if text in EXPERTS or ":" in text:
        return text
    close = _close(text, EXPERTS)
    raise argparse.ArgumentTypeError(
        f"invalid choice: {text!r} (choose from {', '.join(EXPERTS)}, or MODULE:CALLABLE with "
        "--env)" + (f": did you mean `{close}`?" if close else "")
    )
