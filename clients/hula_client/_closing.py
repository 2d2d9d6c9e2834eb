"""What the clients and their step streams share as context managers: leaving closes them."""

from __future__ import annotations

from types import TracebackType
from typing import Self


class Closing:
    """``with thing:`` closes ``thing`` (its :meth:`close`) on the way out."""

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class AsyncClosing:
    """``async with thing:`` closes ``thing`` (its :meth:`aclose`) on the way out."""

    async def aclose(self) -> None:
        raise NotImplementedError

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.aclose()
