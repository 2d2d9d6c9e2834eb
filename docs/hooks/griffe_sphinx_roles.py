"""Griffe extension: the Sphinx roles of the docstrings (``:class:`X```, ``:mod:`~a.b```) read as
inline code on the site, since the docstrings are written for ``help()`` and mkdocstrings reads
them as Markdown. ``~a.b.c`` keeps only its last part, as Sphinx shows it."""

from __future__ import annotations

import re
from typing import Any

import griffe

_ROLE = re.compile(r":(?:class|mod|func|meth|attr|data|exc|obj|const|py:\w+):`(~?)([^`]+)`")


def _code(match: re.Match[str]) -> str:
    tilde, target = match.groups()
    return f"`{target.rsplit('.', 1)[-1] if tilde else target}`"


class SphinxRoles(griffe.Extension):
    def on_instance(self, *, obj: griffe.Object, **kwargs: Any) -> None:
        if obj.docstring is not None:
            obj.docstring.value = _ROLE.sub(_code, obj.docstring.value)
