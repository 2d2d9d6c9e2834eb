"""The HULA web service: policies, decisions and sessions with a budget of expert calls.

``create_app(settings)`` builds the ASGI application; ``hula serve`` runs it with uvicorn.
Both names load on first use, so ``hula`` commands that do not serve stay quick to start.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from hula_service.api.app import create_app
    from hula_service.api.settings import Settings

__all__ = ["Settings", "create_app"]


def __getattr__(name: str) -> Any:
    if name == "create_app":
        from hula_service.api.app import create_app

        return create_app
    if name == "Settings":
        from hula_service.api.settings import Settings

        return Settings
    raise AttributeError(f"module 'hula_service.api' has no attribute {name!r}")
