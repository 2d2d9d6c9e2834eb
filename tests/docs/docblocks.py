"""The code blocks of README.md and docs/, and how tests/docs/test_docs_examples.py runs each.

A fenced ``python`` or ``sh`` block runs as it stands. An HTML comment on the line just before
its fence says how, when the default does not do:

    <!-- docs-test: fast -->              the default for python: run in the fast tier
    <!-- docs-test: slow -->              the default for sh: run in the slow tier only
    <!-- docs-test: server [ARGS] -->     slow, against a `hula serve` the test starts: the
                                          bundled policies, or ARGS (`--policies DIR`, relative
                                          to the page's folder, and NAME=VALUE settings); the
                                          block's 127.0.0.1:8000 is replaced by its address,
                                          and a shell block has HULA_DATA_DIR set to its data
    <!-- docs-test: skip REASON -->       not run, for the reason given (a server that runs
                                          until stopped, an install, the test suite itself)
    <!-- docs-test: tested-by PATH -->    run by the test at PATH, which must name the page

A page's blocks run in order, in one fresh folder (files that one block writes, the next may
read), with one namespace for its python blocks. The fast tier runs only a page's fast blocks;
the slow tier runs them all, so a block may rely on anything before it there, and a fast one on
the fast ones before it only. Blocks in other languages (text, toml, json, ...) are not run.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
RUNNABLE = {"python": "python", "py": "python", "sh": "sh", "bash": "sh"}
MODES = ("fast", "slow", "server", "skip", "tested-by")
DEFAULT_MODE = {"python": "fast", "sh": "slow"}

_FENCE = re.compile(r"^(?P<indent>[ \t]*)(?P<fence>`{3,}|~{3,})[ \t]*(?P<info>[^`\n]*)$")
_MARKER = re.compile(r"^\s*<!--\s*docs-test:\s*(?P<mode>[\w-]+)(?:\s+(?P<arg>.*?))?\s*-->\s*$")
_ANY_MARKER = re.compile(r"^\s*<!--\s*docs-test\b")


@dataclass(frozen=True)
class Block:
    page: Path
    line: int
    """The fence's line number, from 1."""
    lang: str
    """``python`` or ``sh`` for a block that runs; the fence's language otherwise."""
    code: str
    mode: str
    arg: str
    """The marker's argument: a skip's reason, a server's ARGS, a tested-by path."""

    @property
    def where(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"

    @property
    def runnable(self) -> bool:
        return self.lang in DEFAULT_MODE

    @property
    def runs_fast(self) -> bool:
        return self.runnable and self.mode == "fast"

    @property
    def runs_slow(self) -> bool:
        return self.runnable and self.mode in ("fast", "slow", "server")


class MarkerError(ValueError):
    pass


GENERATED = {
    "docs/reproduction/": "written by `hula reproduce --out docs/reproduction`",
    "docs/minigrid/": "written by `hula reproduce --suite minigrid`",
    "docs/benchmarks/learner.md": "written by `python bench/learner.py --docs`, whose own commands"
    " (an install of the bench extra, an hour-long benchmark) its block shows",
}
"""Pages that scripts write: no marker can be added to them by hand, so their blocks are not
run (the reason says which script writes the page)."""


def pages() -> list[Path]:
    """README.md and every page under docs/."""
    return [ROOT / "README.md", *sorted(DOCS.rglob("*.md"))]


def generated_by(page: Path) -> str | None:
    """Why a generated page's blocks are not run; ``None`` for a page written by hand."""
    rel = page.relative_to(ROOT).as_posix()
    for prefix, reason in GENERATED.items():
        if rel == prefix or (prefix.endswith("/") and rel.startswith(prefix)):
            return reason
    return None


def blocks(page: Path) -> list[Block]:
    """The fenced blocks of a page, in order, with what their markers say."""
    lines = page.read_text(encoding="utf-8").splitlines()
    found: list[Block] = []
    i = 0
    while i < len(lines):
        opening = _FENCE.match(lines[i])
        if opening is None:
            if _ANY_MARKER.search(lines[i]) and not _next_is_fence(lines, i):
                raise MarkerError(f"{page}:{i + 1}: a docs-test marker not just before a fence")
            i += 1
            continue
        indent, fence = opening["indent"], opening["fence"]
        info = opening["info"].strip()
        lang_word = info.split()[0].lower() if info else ""
        body: list[str] = []
        j = i + 1
        while j < len(lines) and not re.match(
            rf"^[ \t]*{re.escape(fence[0])}{{{len(fence)},}}[ \t]*$", lines[j]
        ):
            body.append(lines[j][len(indent) :] if lines[j].startswith(indent) else lines[j])
            j += 1
        if j == len(lines):
            raise MarkerError(f"{page}:{i + 1}: a fence that is never closed")
        lang = RUNNABLE.get(lang_word, lang_word)
        mode, arg = _marker(page, lines, i, lang)
        generated = generated_by(page)
        if generated is not None and lang in DEFAULT_MODE:
            mode, arg = "skip", f"a generated page, {generated}"
        found.append(Block(page, i + 1, lang, "\n".join(body) + "\n", mode, arg))
        i = j + 1
    return found


def _next_is_fence(lines: list[str], i: int) -> bool:
    return i + 1 < len(lines) and _FENCE.match(lines[i + 1]) is not None


def _marker(page: Path, lines: list[str], i: int, lang: str) -> tuple[str, str]:
    above = lines[i - 1] if i > 0 else ""
    marked = _MARKER.match(above)
    if marked is None:
        if _ANY_MARKER.search(above):
            raise MarkerError(f"{page}:{i}: a docs-test marker that does not parse: {above!r}")
        return DEFAULT_MODE.get(lang, "none"), ""
    mode, arg = marked["mode"], (marked["arg"] or "").strip()
    where = f"{page}:{i}"
    if lang not in DEFAULT_MODE:
        kind = lang or "plain"
        raise MarkerError(f"{where}: a docs-test marker on a {kind} block, which never runs")
    if mode not in MODES:
        raise MarkerError(f"{where}: unknown docs-test mode {mode!r} (one of {', '.join(MODES)})")
    if mode in ("skip", "tested-by") and not arg:
        needs = "a reason" if mode == "skip" else "a path"
        raise MarkerError(f"{where}: docs-test {mode} needs {needs}")
    if mode in ("fast", "slow") and arg:
        raise MarkerError(f"{where}: docs-test {mode} takes no argument, got {arg!r}")
    return mode, arg


def server_options(arg: str) -> tuple[str | None, dict[str, str]]:
    """A server marker's ARGS: ``--policies DIR`` and ``NAME=VALUE`` settings."""
    words = arg.split()
    policies: str | None = None
    settings: dict[str, str] = {}
    k = 0
    while k < len(words):
        word = words[k]
        if word == "--policies" and k + 1 < len(words):
            policies = words[k + 1]
            k += 2
        elif "=" in word and word.split("=", 1)[0].startswith("HULA_"):
            name, value = word.split("=", 1)
            settings[name] = value
            k += 1
        else:
            raise MarkerError(f"docs-test server: cannot read {word!r} in {arg!r}")
    return policies, settings


def served_at(code: str, port: int) -> str:
    """The block with the documented address (127.0.0.1:8000) replaced by the test server's."""
    return re.sub(r"(127\.0\.0\.1|localhost):8000\b", f"127.0.0.1:{port}", code)
