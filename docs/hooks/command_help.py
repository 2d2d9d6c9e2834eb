"""MkDocs hook: the commands' ``--help``, as the parsers print it, into reference/commands.md.

A line ``<!-- help: hula train -->`` (or ``hula``, ``hula keys new``, ``hula-robot``) is
replaced by that command's help text in a ``text`` block, formatted 100 columns wide, so the
page cannot drift from the options the commands take.
"""

from __future__ import annotations

import argparse
import os
import re
from typing import Any

_MARK = re.compile(r"^<!-- help: (?P<command>[\w -]+?) -->$", re.MULTILINE)


def _parser(words: list[str]) -> argparse.ArgumentParser:
    if words[0] == "hula-robot":
        from hula_client.robot import _parser as robot_parser

        parser = robot_parser()
    elif words[0] == "hula":
        from hula_service.cli.commands import build_parser

        parser = build_parser()
    else:
        raise ValueError(f"no such command: {words[0]}")
    for word in words[1:]:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs or word not in subs[0].choices:
            raise ValueError(f"no such command: {' '.join(words)}")
        parser = subs[0].choices[word]
    return parser


def _help(command: str) -> str:
    saved = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"
    try:
        text = _parser(command.split()).format_help()
    finally:
        if saved is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = saved
    return f"```text\n{text.rstrip()}\n```"


def on_page_markdown(markdown: str, page: Any, **kwargs: Any) -> str:
    if page.file.src_uri != "reference/commands.md":
        return markdown
    return _MARK.sub(lambda m: _help(m["command"]), markdown)
