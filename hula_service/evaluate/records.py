"""The base of the evaluations' result dataclasses: their fields as a JSON-ready dict."""

from __future__ import annotations

from dataclasses import Field, asdict
from typing import Any, ClassVar


class Record:
    """A dataclass's :meth:`as_dict`, for a result whose fields are its JSON."""

    __dataclass_fields__: ClassVar[dict[str, Field[Any]]]  # what @dataclass adds to a subclass

    def as_dict(self) -> dict[str, Any]:
        """The fields by name; a field that is a dataclass itself, as its own dict."""
        return asdict(self)
