"""The help requests' side of a worker: settling them on the clock, and what handlers share.

Every worker settles (:func:`~hula_service.api.experts.help_requests.settle`) about once a second,
and only when a read finds something due, so an idle service writes nothing.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import AsyncIterator
from datetime import UTC, datetime
from functools import partial

from hula_service.api.background import running
from hula_service.api.deps import Service
from hula_service.api.errors import ServiceError
from hula_service.api.experts import help_requests as hr
from hula_service.api.experts.image_models import HelpImageInfo
from hula_service.api.models import HelpRequestOut, model_of
from hula_service.api.registry import Registry
from hula_service.api.sql import Connection

SETTLE_EVERY_S = 1.0
log = logging.getLogger("hula.service")


def _time(t: float | None) -> datetime | None:
    return None if t is None else datetime.fromtimestamp(t, UTC)


def help_out(row: hr.HelpRow, registry: Registry) -> HelpRequestOut:
    """``row`` as answered, its actions named as its policy names them."""
    return model_of(
        HelpRequestOut,
        row,
        suggested_action=row.action,
        suggested_action_name=registry.action_name(row.policy, row.action),
        created_at=_time(row.created_at),
        deadline=_time(row.deadline),
        lease_expires_at=_time(row.lease_until),
        answer_name=None if row.answer is None else registry.action_name(row.policy, row.answer),
        answered_at=_time(row.answered_at),
        image=None if row.image is None else image_info(row.image),
    )


def image_info(image: hr.ImageInfo) -> HelpImageInfo:
    """What a help request says of its image."""
    return HelpImageInfo(
        content_type=image.content_type,  # type: ignore[arg-type]  # the table's CHECK
        width=image.width,
        height=image.height,
        size=image.size,
        uploaded_at=datetime.fromtimestamp(image.uploaded_at, UTC),
    )


def _due(c: Connection, now: float) -> bool:
    return (
        c.execute(
            "SELECT 1 FROM help_requests WHERE state IN ('open', 'claimed') "
            "AND (deadline < ? OR lease_until < ?) LIMIT 1",
            (now, now),
        ).fetchone()
        is not None
    )


async def settle(service: Service) -> hr.Settled:
    """Expire and release what the clock says is due, and count it."""
    settled: hr.Settled = await service.storage.write(lambda c: hr.settle(c, time.time()))
    return counted(service, settled)


def counted(service: Service, settled: hr.Settled) -> hr.Settled:
    """Count what a settle changed, and wake whoever waits for a change."""
    for policy in settled.expired:
        service.metrics.help_expired.labels(policy).inc()
    if settled.expired or settled.released:
        service.help_changes.changed()
    return settled


async def settle_once(service: Service) -> None:
    store, now = service.store, time.time()
    if await service.storage.read(partial(store.read, lambda c: _due(c, now))):
        await settle(service)
    pending = await service.storage.read(
        partial(store.read, lambda c: hr.pending_by_policy(c, now))
    )
    for policy in {*pending, *service.registry}:
        service.metrics.help_open.labels(policy).set(pending.get(policy, 0))


@contextlib.asynccontextmanager
async def settling(service: Service, every_s: float = SETTLE_EVERY_S) -> AsyncIterator[None]:
    """Settle the help requests in the background while the app runs."""

    async def loop() -> None:
        while True:
            await asyncio.sleep(every_s)
            try:
                await settle_once(service)
            except ServiceError as exc:  # storage trouble: readiness says so
                log.warning("help requests not settled: %s", exc)
            except Exception:  # a bug must not end settling in this worker for good
                log.exception("help requests not settled")

    async with running(loop(), name="hula-help-settle"):
        yield
