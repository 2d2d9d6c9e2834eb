"""MkDocs hook: README.md is the site's front page (index.md).

The README is written for the repository's root, so its links into the documentation read
``docs/getting-started.md`` and its pictures ``docs/console.png``; on the site the page sits
in ``docs/`` itself, so this hook drops that ``docs/`` prefix from every link and image target
and adds the result as a generated ``index.md``. Nothing is written to disk.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files

README = Path(__file__).resolve().parents[2] / "README.md"
# ](docs/...) in Markdown links and images, and src="docs/..." in raw HTML
_LINK = re.compile(r"(\]\(|src=\")docs/")


def front_page(text: str) -> str:
    """The README with its links made relative to ``docs/``."""
    return _LINK.sub(r"\1", text)


def on_files(files: Files, config: Any) -> Files:
    if files.get_file_from_path("index.md") is not None:
        raise ValueError("docs/index.md exists: README.md is the front page (see this hook)")
    text = front_page(README.read_text(encoding="utf-8"))
    files.append(File.generated(config, "index.md", content=text))
    return files
