"""The API's operations, written once for both the sync and the async shells.

Each operation is a builder of :mod:`hula_client._calls` (or of
:class:`~hula_client._session.SessionState`) wrapped in a descriptor: on a
:class:`SyncShell` it runs the call and returns the answer, on an :class:`AsyncShell` it
returns a coroutine of it. So the signature, the checks and the docstring of, say,
``decide`` live in one place, and mypy still sees ``HulaClient.decide`` return a
``DecisionResult`` and ``AsyncHulaClient.decide`` an awaitable one.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable, Coroutine
from typing import TYPE_CHECKING, Any, Concatenate, Generic, ParamSpec, TypeVar, overload

from hula_client import _calls as calls
from hula_client import _session, images
from hula_client._calls import Call
from hula_client._core import Core
from hula_client._session import SessionState
from hula_client.models import SessionInfo

if TYPE_CHECKING:
    from hula_client.async_client import AsyncHulaClient, AsyncSession
    from hula_client.client import HulaClient, Session

P = ParamSpec("P")
T = TypeVar("T")
C = TypeVar("C")


class SyncShell:
    """Runs a call to its end, blocking."""

    def _run(self, call: Call[T]) -> T:
        raise NotImplementedError


class AsyncShell:
    """Runs a call to its end in a coroutine."""

    async def _run(self, call: Call[T]) -> T:
        raise NotImplementedError


class _Descriptor:
    """Looks like the builder it wraps to ``help()`` and ``inspect`` (less a state argument)."""

    def __init__(self, build: Callable[..., Any], *, bound_to_state: bool) -> None:
        self._build = build
        self._bound_to_state = bound_to_state
        self._name = build.__name__
        self.__doc__ = build.__doc__
        self.__wrapped__ = build
        signature = inspect.signature(build)
        params = list(signature.parameters.values())[1 if bound_to_state else 0 :]
        self.__signature__ = signature.replace(
            parameters=params, return_annotation=inspect.Signature.empty
        )

    def __set_name__(self, owner: type[Any], name: str) -> None:
        self._name = name

    def _bind(self, obj: Any, run: Callable[[Call[Any]], Any]) -> Any:
        build, state = self._build, (obj._state,) if self._bound_to_state else ()

        def bound(*args: Any, **kwargs: Any) -> Any:
            return run(build(*state, *args, **kwargs))

        functools.update_wrapper(bound, build)
        bound.__name__ = self._name
        bound.__signature__ = self.__signature__  # type: ignore[attr-defined]
        return bound

    def _unbound(self, owner: type[Any]) -> Callable[..., Any]:
        """What the class shows (``HulaClient.decide``): a method, for ``help()``."""

        name = self._name

        def method(shell: Any, /, *args: Any, **kwargs: Any) -> Any:
            return getattr(shell, name)(*args, **kwargs)

        functools.update_wrapper(method, self._build)
        method.__name__, method.__qualname__ = name, f"{owner.__name__}.{name}"
        shell = inspect.Parameter("self", inspect.Parameter.POSITIONAL_ONLY)
        params = [shell, *self.__signature__.parameters.values()]
        method.__signature__ = self.__signature__.replace(parameters=params)  # type: ignore[attr-defined]
        return method


class _Operation(_Descriptor, Generic[P, T]):
    @overload
    def __get__(self, obj: None, owner: type[Any]) -> Callable[..., Any]: ...

    @overload
    def __get__(self, obj: SyncShell, owner: type[Any]) -> Callable[P, T]: ...

    @overload
    def __get__(self, obj: AsyncShell, owner: type[Any]) -> Callable[P, Coroutine[Any, Any, T]]: ...

    def __get__(self, obj: Any, owner: type[Any]) -> Any:
        return self._unbound(owner) if obj is None else self._bind(obj, obj._run)


class _Opening(_Descriptor, Generic[P]):
    """An operation that answers a session: a ``Session`` or an ``AsyncSession``."""

    @overload
    def __get__(self, obj: None, owner: type[Any]) -> Callable[..., Any]: ...

    @overload
    def __get__(self, obj: HulaClient, owner: type[Any]) -> Callable[P, Session]: ...

    @overload
    def __get__(
        self, obj: AsyncHulaClient, owner: type[Any]
    ) -> Callable[P, Coroutine[Any, Any, AsyncSession]]: ...

    def __get__(self, obj: Any, owner: type[Any]) -> Any:
        if obj is None:
            return self._unbound(owner)

        def run(call: Call[SessionState]) -> Any:
            opened = call.then(lambda s: obj._session_class(obj, s.info, next_index=s.next_index))
            return obj._run(opened)

        return self._bind(obj, run)


def operation(build: Callable[P, Call[T]]) -> _Operation[P, T]:
    """A client operation: runs the call that ``build`` makes."""
    return _Operation(build, bound_to_state=False)


def session_operation(
    build: Callable[Concatenate[SessionState, P], Call[T]],
) -> _Operation[P, T]:
    """A session operation: runs the call that ``build`` makes from the session's state."""
    return _Operation(build, bound_to_state=True)


def opening(build: Callable[P, Call[SessionState]]) -> _Opening[P]:
    """A client operation that opens a session of the client's kind."""
    return _Opening(build, bound_to_state=False)


class ClientOperations:
    """The operations of both clients."""

    _core: Core

    def __repr__(self) -> str:
        return f"{type(self).__name__}(base_url={self._core.base_url!r})"

    create_session = opening(_session.create)
    resume_session = opening(_session.resume)
    health = operation(calls.health)
    ready = operation(calls.ready)
    list_policies = operation(calls.list_policies)
    get_policy = operation(calls.get_policy)
    decide = operation(calls.decide)
    decide_batch = operation(calls.decide_batch)
    get_session = operation(calls.get_session)
    step = operation(calls.step)
    report_expert = operation(calls.report_expert)
    end_session = operation(calls.end_session)
    list_help_requests = operation(calls.list_help_requests)
    claim_help_request = operation(calls.claim_help_request)
    answer_help_request = operation(calls.answer_help_request)
    release_help_request = operation(calls.release_help_request)
    attach_image = operation(images.attach_image)
    get_help_request_image = operation(images.get_image)


class SessionOperations(Generic[C]):
    """What both kinds of session do and show; ``client`` is the client that opened it."""

    def __init__(self, client: C, info: SessionInfo, *, next_index: int | None = None) -> None:
        self.client = client
        self._state = SessionState(info, next_index=next_index)

    step = session_operation(SessionState.step)
    attach_image = session_operation(SessionState.attach_image)
    report_expert = session_operation(SessionState.report_expert)
    wait_for_expert = session_operation(SessionState.wait_for_expert)
    end = session_operation(SessionState.end)
    refresh = session_operation(SessionState.refresh)

    @property
    def info(self) -> SessionInfo:
        """The session as the service last described it (created, refreshed or ended)."""
        return self._state.info

    @property
    def id(self) -> str:
        return self._state.info.id

    @property
    def next_index(self) -> int:
        """The index the next ``step`` without one sends."""
        return self._state.next_index

    @property
    def last_ask(self) -> int | None:
        """Index of the latest step answered ``ask``."""
        return self._state.last_ask

    @property
    def last_help_request(self) -> str | None:
        """The help request the latest ``ask`` opened (``expert="service"``)."""
        return self._state.last_help_request

    @property
    def budget_left(self) -> int:
        """Expert calls left, as the latest answer said."""
        return self._state.budget_left

    def __repr__(self) -> str:
        s, info = self._state, self._state.info
        return (
            f"{type(self).__name__}(id={info.id!r}, policy={info.policy!r}, "
            f"status={info.status!r}, budget_left={s.budget_left}, budget={info.budget}, "
            f"next_index={s.next_index}, last_ask={s.last_ask})"
        )
