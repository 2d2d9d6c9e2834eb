"""Structured logs: one JSON object a line on stderr, for the service and uvicorn alike."""

from __future__ import annotations

import logging
import os
import time
from typing import Any

from pydantic_core import to_json

ACCESS_LOGGER = "hula.access"


class JsonFormatter(logging.Formatter):
    """``{"ts", "level", "logger", "msg", "pid", ...}`` plus the record's ``fields`` extra."""

    def format(self, record: logging.LogRecord) -> str:
        created = record.created
        stamp = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(created))
        entry: dict[str, Any] = {
            "ts": f"{stamp}.{int(created % 1 * 1000):03d}Z",
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": record.getMessage(),
            "pid": record.process or os.getpid(),
        }
        fields = getattr(record, "fields", None)
        if isinstance(fields, dict):
            entry.update(fields)
        if record.exc_info:
            entry["exc"] = self.formatException(record.exc_info)
        return to_json(entry, fallback=str).decode()


def emit(logger: logging.Logger, message: str, fields: dict[str, Any]) -> None:
    """Log at INFO without ``Logger.info``'s look-up of the calling frame (a hot path)."""
    emit_at(logger, logging.INFO, message, fields)


def emit_at(logger: logging.Logger, level: int, message: str, fields: dict[str, Any]) -> None:
    """Log ``message`` with ``fields`` (added to the JSON line) at ``level``."""
    if logger.isEnabledFor(level):
        record = logger.makeRecord(
            logger.name, level, "", 0, message, (), None, extra={"fields": fields}
        )
        logger.handle(record)


def logging_config(level: str = "info") -> dict[str, Any]:
    """A ``logging.config.dictConfig`` for uvicorn's ``log_config``."""
    upper = level.upper()
    handler = {"class": "logging.StreamHandler", "formatter": "json", "stream": "ext://sys.stderr"}
    return {
        "version": 1,
        "disable_existing_loggers": False,
        "formatters": {"json": {"()": JsonFormatter}},
        "handlers": {"stderr": handler},
        "loggers": {
            "hula": {"handlers": ["stderr"], "level": upper, "propagate": False},
            "uvicorn": {"handlers": ["stderr"], "level": upper, "propagate": False},
            "uvicorn.error": {"level": upper},
            "uvicorn.access": {"handlers": [], "level": "WARNING", "propagate": False},
        },
    }
