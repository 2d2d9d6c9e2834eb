"""What the ``hula`` subcommands share: argument types that reject bad input in one line, the
parser that reports a bad argument in one line, and :func:`run`, which runs a parsed command."""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from types import FrameType
from typing import Any

EXIT_USAGE = 2
"""Exit status of a user error: a bad argument, or a ``ValueError`` (or ``OSError``) it led to."""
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


def whole(low: int) -> Callable[[str], int]:
    """An integer ``>= low``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
        return value

    return parse


non_negative_int = whole(0)
positive_int = whole(1)


def finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def positive_float(text: str) -> float:
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


class OneLineParser(argparse.ArgumentParser):
    """Reports a bad argument in one line (argparse would also print the usage), exit status 2."""

    def error(self, message: str) -> Any:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def run(args: argparse.Namespace, *, prog: str, interrupted: str = "interrupted") -> int:
    """Run the parsed command ``args.func(args)`` and return its exit status.

    A ``ValueError`` or ``OSError`` (a user error) ends with one ``PROG: error: ...`` line on
    stderr and status 2; Ctrl-C with ``PROG: INTERRUPTED`` and status 130; SIGTERM, after the
    same clean-up as Ctrl-C's, with ``PROG: terminated`` and status 143.
    """
    try:
        with _sigterm_unwinds():
            return int(args.func(args))
    except Terminated:
        print(f"{prog}: terminated", file=sys.stderr)
        return EXIT_TERMINATED
    except (ValueError, OSError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{prog}: {interrupted}", file=sys.stderr)
        return EXIT_INTERRUPTED
