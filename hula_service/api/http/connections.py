"""A cap on the connections each client address holds (``HULA_MAX_CONNECTIONS_PER_CLIENT``).

uvicorn's ``limit_concurrency`` counts every open connection, idle ones too, and has no share
per client: one address holding a couple of thousand idle connections makes every request
answer 503, ``/healthz`` included, and an orchestrator would restart a healthy service. This
module keeps the book of a worker's connections for :mod:`hula_service.api.http.deadlines`, whose
connection watch tells it when a connection opens, when a request starts and ends on it, when
it becomes a WebSocket stream, and when it goes:

- a client address holds at most ``per_client`` connections: one more closes the address's
  connection that has been idle the longest (no request on its way in or in flight, no
  stream), or, where none of them is idle, is refused (closed at once, before uvicorn sees it);
- with ``worker_limit`` (uvicorn's ``limit_concurrency``), the worker holds fewer connections
  than that limit as long as any is idle: one more closes the worker's longest-idle connection,
  whoever holds it, so that idle connections never make uvicorn answer 503; only requests in
  flight and streams can.

A stream is never closed here, nor a connection with a request's first bytes in; a connection
that sends half a request is the request deadline's to cut. Closures and refusals are logged at
WARNING (``hula.connections``) at most once a minute per address, with what happened since.
Unix sockets (no address) are not counted.
"""

from __future__ import annotations

import asyncio
import logging

from hula_service.api.http.logs import emit_at

log = logging.getLogger("hula.connections")

PER_CLIENT = 256
"""The default cap per client address and worker."""
LOG_EVERY_S = 60.0
"""At most one warning per address in this many seconds."""

_per_client: int = PER_CLIENT  # set by configure() in each worker; 0: no cap per address
_worker_most: int = 0  # connections a worker holds at most while some are idle; 0: no cap


class Slot:
    """One connection in the book: its client, its transport and the protocol given it."""

    __slots__ = ("client", "owner", "stream", "transport")

    def __init__(self, client: str, transport: asyncio.BaseTransport, owner: object) -> None:
        self.client = client
        self.transport = transport
        self.owner = owner  # the protocol the transport was given: another one means upgraded
        self.stream = False


class _Client:
    __slots__ = ("held", "idle")

    def __init__(self) -> None:
        self.held: dict[Slot, None] = {}  # every connection of the address, oldest first
        self.idle: dict[Slot, None] = {}  # those idle, longest idle first


class _Note:
    """What happened to an address's connections since its last warning."""

    __slots__ = ("closed", "loop", "refused", "worker")

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self.closed = 0  # idle connections closed for the address's cap
        self.worker = 0  # idle connections closed for the worker's limit
        self.refused = 0


_clients: dict[str, _Client] = {}
_idle: dict[Slot, None] = {}  # the worker's idle connections, longest idle first
_held = 0
_quiet: dict[str, _Note] = {}  # addresses warned about in the last minute


def configure(per_client: int = PER_CLIENT, *, worker_limit: int = 0) -> None:
    """Cap this process's connections at ``per_client`` per client address (0: no cap), and
    below ``worker_limit`` (uvicorn's ``limit_concurrency``; 0: none) while some are idle."""
    if per_client < 0 or worker_limit < 0:
        raise ValueError(
            f"connection caps must be 0 (none) or more, not {per_client} and {worker_limit}"
        )
    global _per_client, _worker_most
    _per_client = per_client
    # two below: a connection closed to make room counts in uvicorn's until its loss is seen
    _worker_most = max(worker_limit - 2, 1) if worker_limit else 0


def active() -> bool:
    """Whether connections are counted at all."""
    return _per_client > 0 or _worker_most > 0


def admit(
    client: str, transport: asyncio.BaseTransport, owner: object, loop: asyncio.AbstractEventLoop
) -> Slot | None:
    """Book a new connection, closing an idle one to make room where needed; ``None``: it is
    refused (the caller closes it and passes it on to nobody)."""
    book = _clients.get(client)
    if book is None:
        book = _clients[client] = _Client()
    if _per_client and len(book.held) >= _per_client:
        if _close_idle(book.idle) is not None:
            _note(client, loop, closed=1)
        else:
            _prune(book)
            if len(book.held) >= _per_client:
                _note(client, loop, refused=1)
                if not book.held:
                    del _clients[client]
                return None
    global _held
    if _worker_most and _held >= _worker_most:
        victim = _close_idle(_idle)
        if victim is not None:
            _note(victim, loop, worker=1)
        # none idle: every connection is a request or a stream, uvicorn's limit decides
    slot = Slot(client, transport, owner)
    book.held[slot] = None
    book.idle[slot] = None
    _idle[slot] = None
    _held += 1
    return slot


def busy(slot: Slot) -> None:
    """A request has begun to arrive on ``slot``: not to be closed for room."""
    book = _clients.get(slot.client)
    if book is not None:
        book.idle.pop(slot, None)
    _idle.pop(slot, None)


def idle(slot: Slot) -> None:
    """``slot``'s requests are all answered: the longest idle from now on is closed first."""
    book = _clients.get(slot.client)
    if book is None or slot not in book.held or slot.stream:
        return
    book.idle.pop(slot, None)  # to the end: idle since now
    _idle.pop(slot, None)
    book.idle[slot] = None
    _idle[slot] = None


def upgraded(slot: Slot) -> None:
    """``slot`` is a WebSocket stream: still held by its client, never closed for room."""
    slot.stream = True
    busy(slot)


def release(slot: Slot) -> None:
    """``slot``'s connection is gone (or going): out of the book."""
    global _held
    book = _clients.get(slot.client)
    if book is None or slot not in book.held:
        return
    del book.held[slot]
    book.idle.pop(slot, None)
    _idle.pop(slot, None)
    _held -= 1
    if not book.held:
        del _clients[slot.client]


def _close_idle(idle: dict[Slot, None]) -> str | None:
    """Close the longest-idle connection of ``idle``; the client it was, or ``None`` where
    none is left to close."""
    while idle:
        slot = next(iter(idle))
        transport = slot.transport
        if transport.is_closing():  # going already: its room is made, nothing to close
            release(slot)
            return None
        if transport.get_protocol() is not slot.owner:  # handed over (upgraded): a stream
            upgraded(slot)
            continue
        release(slot)
        transport.close()
        return slot.client
    return None


def _prune(book: _Client) -> None:
    """Forget ``book``'s connections that are closed or closing (streams that ended unseen)."""
    for slot in [s for s in book.held if s.transport.is_closing()]:
        release(slot)


def _note(
    client: str,
    loop: asyncio.AbstractEventLoop,
    *,
    closed: int = 0,
    worker: int = 0,
    refused: int = 0,
) -> None:
    note = _quiet.get(client)
    if note is None or note.loop is not loop:  # none in the last minute (or a loop of old)
        note = _quiet[client] = _Note(loop)
        note.closed, note.worker, note.refused = closed, worker, refused
        _warn(client, note)
        loop.call_later(LOG_EVERY_S, _flush, client, note)
    else:
        note.closed += closed
        note.worker += worker
        note.refused += refused


def _flush(client: str, note: _Note) -> None:
    if _quiet.get(client) is not note:
        return
    if not (note.closed or note.worker or note.refused):
        del _quiet[client]  # a quiet minute: the next one is warned about at once
        return
    _warn(client, note)
    fresh = _quiet[client] = _Note(note.loop)
    note.loop.call_later(LOG_EVERY_S, _flush, client, fresh)


def _warn(client: str, note: _Note) -> None:
    book = _clients.get(client)
    held = len(book.held) if book is not None else 0
    said = []
    if note.closed:
        said.append(f"closed {note.closed} idle connection(s) over its cap of {_per_client}")
    if note.worker:
        said.append(f"closed {note.worker} idle connection(s) for the worker's limit")
    if note.refused:
        said.append(f"refused {note.refused} connection(s), none of its {held} idle")
    fields = {
        "client": client,
        "closed": note.closed,
        "closed_for_worker": note.worker,
        "refused": note.refused,
        "held": held,
        "per_client": _per_client,
        "worker_held": _held,
    }
    message = f"connections from {client}: {', '.join(said)} (at most one line a minute)"
    emit_at(log, logging.WARNING, message, fields)


def reset() -> None:
    """Forget every connection and warning (tests)."""
    global _held
    _clients.clear()
    _idle.clear()
    _quiet.clear()
    _held = 0
