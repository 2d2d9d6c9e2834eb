"""The policies a service answers for: loaded and calibrated at start, and kept up to date with
their folder while the service runs (:class:`PolicyFolder`).

Every worker process looks at the folder itself (a few ``stat`` calls every
``HULA_POLICIES_CHECK_S``), so a policy copied in or removed is served, or not, by every
worker of every host without a restart, a signal or a request to each one. A policy is loaded
once its files have stayed the same for one look (not while a copy is under way); one that
fails to load is logged, and the version served before, if any, stays.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import re
import threading
from collections.abc import AsyncIterator, ItemsView, Iterator, KeysView, Mapping, ValuesView
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from hula_service.api.background import running
from hula_service.api.decisions import Decider
from hula_service.api.errors import InvalidInput, UnknownPolicy
from hula_service.api.models import MAX_OBSERVATION_DIMS, MAX_SIDE
from hula_service.evaluate import calibration
from hula_service.policies.actionbox import ActionError
from hula_service.policies.artifact import load_artifact
from hula_service.policies.continuous import ContinuousPolicy
from hula_service.policies.envpolicy import EnvDQNPolicy
from hula_service.policies.policy import (
    POLICY_FILE,
    Policy,
    PolicyBase,
    PolicyError,
    UnreadableFile,
)
from hula_service.policies.training import unlearned_allowed, unlearned_reasons

NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
log = logging.getLogger("hula.service.registry")


@dataclass(frozen=True)
class ServedPolicy:
    name: str
    policy: PolicyBase
    digest: str
    horizon: int
    calibration: tuple[calibration.Point, ...]
    decider: Decider


@dataclass(frozen=True)
class _Served:
    """What a registry serves at one moment: replaced whole, never changed."""

    policies: dict[str, ServedPolicy]
    observation_numbers: int
    version: int

    @classmethod
    def of(cls, policies: Mapping[str, ServedPolicy], version: int) -> _Served:
        ordered = dict(sorted(policies.items()))
        numbers = max((s.decider.numbers for s in ordered.values()), default=0)
        return cls(ordered, numbers, version)


class Registry(Mapping[str, ServedPolicy]):
    """Served policies by name; :meth:`get_policy` raises :class:`UnknownPolicy`.

    :meth:`replace` swaps what is served at once (a reload); each method reads one consistent
    set, so a request that looks a policy up once sees it whole, before or after a swap.
    """

    def __init__(self, policies: Mapping[str, ServedPolicy]) -> None:
        self._served = _Served.of(policies, 0)
        self._swap = threading.Lock()

    @property
    def observation_numbers(self) -> int:
        """The most numbers in one observation of any served policy."""
        return self._served.observation_numbers

    def replace(self, policies: Mapping[str, ServedPolicy]) -> None:
        """Serve ``policies`` from now on, instead of the current ones."""
        with self._swap:
            self._served = _Served.of(policies, self._served.version + 1)

    @property
    def version(self) -> int:
        """How many times what is served has been replaced (0: as loaded)."""
        return self._served.version

    def snapshot(self) -> Registry:
        """What is served now, as a registry that no reload changes."""
        frozen = Registry({})
        frozen._served = self._served
        return frozen

    def __getitem__(self, name: str) -> ServedPolicy:
        return self._served.policies[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._served.policies)

    def __len__(self) -> int:
        return len(self._served.policies)

    def __contains__(self, name: object) -> bool:
        return name in self._served.policies

    def get(self, name: str, default: ServedPolicy | None = None) -> ServedPolicy | None:  # type: ignore[override]
        return self._served.policies.get(name, default)

    # One set's views: Mapping's own would look each name up again, maybe after a swap.
    def keys(self) -> KeysView[str]:
        return self._served.policies.keys()

    def items(self) -> ItemsView[str, ServedPolicy]:
        return self._served.policies.items()

    def values(self) -> ValuesView[ServedPolicy]:
        return self._served.policies.values()

    def get_policy(self, name: str) -> ServedPolicy:
        policies = self._served.policies
        served = policies.get(name)
        if served is None:
            known = ", ".join(policies) or "none"
            raise UnknownPolicy(f"no policy named {name!r} (served: {known})")
        return served

    def check_action(self, policy: str, action: int | list[float]) -> int | list[float]:
        """``action`` as the expert's answer to ``policy``: one of its moves, or, for continuous
        actions, a command of its shape within its bounds (flattened); else 422 naming the
        moves, the shape or the bound crossed."""
        served = self._served.policies.get(policy)
        if served is None:
            return action  # no longer served: the action stands as the expert gave it
        box, loc = served.decider.box, ["body", "action"]
        if box is not None:
            if not isinstance(action, list):
                msg = f"policy {policy!r} takes a command: a list of {box.size} numbers"
                raise InvalidInput.at(loc, msg, "list_type")
            try:
                return [float(x) for x in box.check(action)]
            except ActionError as exc:
                raise InvalidInput.at(loc, f"policy {policy!r}: {exc}") from None
        n = served.policy.n_moves
        names = ", ".join(f"{i} {served.decider.action_name(i)}" for i in range(n))
        if isinstance(action, list):
            msg = f"policy {policy!r} takes a move, one of {n} ({names}), not a list"
            raise InvalidInput.at(loc, msg, "int_type")
        if not 0 <= action < n:
            msg = f"policy {policy!r} has {n} moves ({names}), got {action}"
            raise InvalidInput.at(loc, msg, "less_than_equal")
        return action

    def action_name(self, policy: str, action: int | list[float]) -> str:
        """The name policy ``policy`` gives its ``action`` (the index where none is known; a
        command's numbers)."""
        served = self._served.policies.get(policy)
        if served is None:
            return str(action)
        return served.decider.action_name(action)


def bundled_dir() -> Path:
    return Path(str(resources.files("hula_service") / "bundled"))


def serve_policy(name: str, path: Path, *, allow_unlearned: bool = False) -> ServedPolicy:
    """Load one artifact and its calibration (from the cache file when it matches).

    A policy whose training did not learn is refused (:class:`PolicyError`) unless
    ``allow_unlearned`` or its own stats allow it (``hula train --allow-unlearned``).
    """
    if not NAME.match(name):
        raise PolicyError(f"{path}: {name!r} is not a valid policy name (letters, digits, _ . -)")
    artifact = load_artifact(path)
    policy = artifact.policy
    _check_learned(name, path, policy, allow_unlearned=allow_unlearned)
    envs = EnvDQNPolicy | ContinuousPolicy
    if isinstance(policy, envs):
        _check_servable(path, policy)
    table = calibration.read_cache(path, artifact.digest, algorithm=str(policy.algo))
    if table is None and isinstance(policy, Policy):
        table = calibration.calibrate(policy)  # exact, from the world's table
    if table is None:  # an environment's: only `hula calibrate` makes one (no env runs here)
        limit = policy.env_spec.max_episode_steps if isinstance(policy, envs) else None
        table = calibration.Calibration(horizon=limit or 0, points=())
    return ServedPolicy(
        name=name,
        policy=policy,
        digest=artifact.digest,
        horizon=table.horizon,
        calibration=table.points,
        decider=Decider(policy),
    )


def _check_learned(name: str, path: Path, policy: PolicyBase, *, allow_unlearned: bool) -> None:
    """Refuse, at start, a policy whose run did not learn: its answers would be noise that
    looks like a policy's (an artifact from before the check counts as learned)."""
    try:
        reasons = unlearned_reasons(policy.stats)
    except PolicyError as exc:
        raise PolicyError(f"{path / POLICY_FILE}: {exc}") from None
    if not reasons:
        return
    if allow_unlearned or unlearned_allowed(policy.stats):
        log.warning("serving %s although it did not learn: %s", path, "; ".join(reasons))
        return
    raise PolicyError(
        f"{path}: policy {name!r} did not learn ({'; '.join(reasons)}); to serve it anyway, "
        "set HULA_ALLOW_UNLEARNED=true (hula serve --allow-unlearned), or mark the artifact: "
        'set "allow_unlearned": true in the "training" of its policy.json (hula train '
        "--allow-unlearned writes it)"
    )


def _check_servable(path: Path, policy: EnvDQNPolicy | ContinuousPolicy) -> None:
    """Refuse, at start, an environment's observations that no request could carry."""
    space = policy.space
    if space.type == "Dict":
        raise PolicyError(f"{path}: Dict observations are not served yet (only in Python)")
    if len(space.shape) > MAX_OBSERVATION_DIMS or any(n > MAX_SIDE for n in space.shape):
        raise PolicyError(
            f"{path}: observations of shape {list(space.shape)} cannot be served: at most "
            f"{MAX_OBSERVATION_DIMS} dimensions of at most {MAX_SIDE} each"
        )


def hidden(path: Path) -> bool:
    """A directory named ``.something``: never served (copy a policy into one, then rename it
    into place, and the service never sees half of it)."""
    return path.name.startswith(".")


def load_registry(root: Path | None = None, *, allow_unlearned: bool = False) -> Registry:
    """Every artifact directly under ``root`` (by directory name), or ``root`` itself.

    ``None`` loads the bundled policies. A directory under ``root`` without a readable
    ``policy.json`` (none, a dangling symlink, not a regular file) is skipped and logged at
    WARNING, and a hidden one (``.name``) quietly; an artifact that is there but invalid raises
    :class:`PolicyError` naming the file, as does one whose training did not learn, unless
    ``allow_unlearned`` (the setting ``HULA_ALLOW_UNLEARNED``) or its own stats allow it.
    """
    base = bundled_dir() if root is None else Path(root)
    if not base.is_dir():
        raise PolicyError(f"no policy directory at {base}")
    if os.path.lexists(base / POLICY_FILE):
        one = serve_policy(base.name, base, allow_unlearned=allow_unlearned)
        return Registry({base.name: one})
    served: dict[str, ServedPolicy] = {}
    skipped: list[str] = []
    for d in sorted(base.iterdir()):
        if not d.is_dir() or hidden(d):
            continue
        reason = None
        if not os.path.lexists(d / POLICY_FILE):
            reason = f"no {POLICY_FILE}"
        else:
            try:
                served[d.name] = serve_policy(d.name, d, allow_unlearned=allow_unlearned)
            except UnreadableFile as exc:
                if exc.path != d / POLICY_FILE:
                    raise
                reason = f"{POLICY_FILE} {exc.reason}"
        if reason is not None:
            log.warning("skipping %s: %s", d, reason)
            skipped.append(f"{d.name} ({reason})")
    if not served:
        also = f"; skipped: {', '.join(skipped)}" if skipped else ""
        raise PolicyError(
            f"{base} holds no policy artifacts (directories with {POLICY_FILE}){also}"
        )
    return Registry(served)


Stamp = tuple[str, tuple[tuple[str, int, int, int], ...]]
"""A policy directory's state, as cheap to read as a few ``stat`` calls: where it really is
(a symlink switched to another version counts), and each file's name, modification time,
size and inode."""


def stamp(path: Path) -> Stamp | None:
    """``path``'s :data:`Stamp`; ``None`` where it is not a readable directory."""
    try:
        files = []
        with os.scandir(path) as entries:
            for entry in entries:
                if entry.is_file():  # through a symlink too
                    st = entry.stat()
                    files.append((entry.name, st.st_mtime_ns, st.st_size, st.st_ino))
        return os.path.realpath(path), tuple(sorted(files))
    except OSError:
        return None


class PolicyFolder:
    """The policies folder of a running service (``HULA_POLICIES_DIR``), and the
    :class:`Registry` that serves it: :meth:`refresh` brings the one up to date with the other.

    - a directory that appears (or changes) is loaded once its :data:`Stamp` has stayed the
      same for one look, so not while a copy is under way; a new version replaces the old
      one, by name;
    - one that goes (or loses its ``policy.json``) is no longer served, at once;
    - one that fails to load is logged (WARNING) and not tried again until it changes; what was
      served under its name before stays;
    - a folder that cannot be read (gone, unmounted) changes nothing.

    ``root`` may also be one artifact (a directory with ``policy.json``), as for
    :func:`load_registry`; the bundled policies are never watched.
    """

    def __init__(
        self,
        root: Path,
        registry: Registry,
        *,
        allow_unlearned: bool = False,
        stamps: dict[str, Stamp] | None = None,
    ) -> None:
        """``stamps``: the folder as ``registry`` was loaded from it (by default: as it is now)."""
        self.root = Path(root)
        self.registry = registry
        self.allow_unlearned = allow_unlearned
        self._lock = threading.Lock()
        self._applied: dict[str, Stamp] = dict(
            stamps if stamps is not None else self.stamps() or {}
        )
        """Each directory's stamp as what is served was loaded from it."""
        self._seen: dict[str, Stamp] = dict(self._applied)
        """Each directory's stamp at the last look (loaded once it stays the same)."""

    @classmethod
    def load(cls, root: Path, *, allow_unlearned: bool = False) -> PolicyFolder:
        """Look at the folder, then load it (:func:`load_registry`): a change in between is one
        the next :meth:`refresh` sees."""
        stamps = cls._stamps_of(Path(root)) or {}
        registry = load_registry(root, allow_unlearned=allow_unlearned)
        return cls(root, registry, allow_unlearned=allow_unlearned, stamps=stamps)

    def stamps(self) -> dict[str, Stamp] | None:
        """Every policy directory's stamp, by name; ``None`` where the folder cannot be read."""
        return self._stamps_of(self.root)

    @staticmethod
    def _stamps_of(root: Path) -> dict[str, Stamp] | None:
        if os.path.lexists(root / POLICY_FILE):
            one = stamp(root)
            return None if one is None else {root.name: one}
        try:
            entries = sorted(os.scandir(root), key=lambda e: e.name)
        except OSError:
            return None
        found: dict[str, Stamp] = {}
        for entry in entries:
            path = Path(entry.path)
            if hidden(path) or not entry.is_dir():
                continue
            one = stamp(path)
            if one is not None:
                found[entry.name] = one
        return found

    def _path(self, name: str) -> Path:
        single = os.path.lexists(self.root / POLICY_FILE) and name == self.root.name
        return self.root if single else self.root / name

    def refresh(self) -> bool:
        """One look at the folder (a thread's work: loading a policy can take a while):
        whether what is served changed."""
        with self._lock:
            now = self.stamps()
            if now is None or (now == self._seen and now == self._applied):
                return False
            served = dict(self.registry.items())
            changed = False
            for name in set(self._applied) - set(now):
                if served.pop(name, None) is not None:
                    log.info("policy %r removed: no longer served", name)
                    changed = True
                del self._applied[name]
            for name, current in now.items():
                if self._applied.get(name) == current:
                    continue
                if self._seen.get(name) != current:
                    continue  # changed since the last look: wait until it stays the same
                self._applied[name] = current
                changed |= self._apply(name, served)
            self._seen = now
            if changed:
                self.registry.replace(served)
            return changed

    def _apply(self, name: str, served: dict[str, ServedPolicy]) -> bool:
        """Load the directory ``name`` into ``served``; whether that changed what is served."""
        path = self._path(name)
        if not os.path.lexists(path / POLICY_FILE):
            if served.pop(name, None) is not None:
                log.info("policy %r removed (%s has no %s)", name, path, POLICY_FILE)
                return True
            return False
        try:
            new = serve_policy(name, path, allow_unlearned=self.allow_unlearned)
        except Exception as exc:  # an artifact that does not load must not stop the others
            kept = "the version loaded before is still served" if name in served else "not served"
            log.warning("policy %r at %s cannot be loaded (%s): %s", name, path, kept, exc)
            return False
        old = served.get(name)
        if old is not None and old.digest == new.digest:
            return False  # the same files, touched or copied again
        served[name] = new
        log.info("policy %r %s from %s", name, "reloaded" if old else "added", path)
        return True


@contextlib.asynccontextmanager
async def watching(folder: PolicyFolder | None, *, every_s: float) -> AsyncIterator[None]:
    """:meth:`PolicyFolder.refresh` every ``every_s`` seconds, in a thread of its own, for the
    body's duration (nothing without a folder, or with ``every_s`` 0)."""
    if folder is None or every_s <= 0:
        yield
        return
    thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="hula-policies")

    async def look_forever() -> None:
        loop = asyncio.get_running_loop()
        while True:
            await asyncio.sleep(every_s)
            try:
                await loop.run_in_executor(thread, folder.refresh)
            except Exception:  # a bug: logged, and the next look tries again
                log.exception("looking at the policies folder %s failed", folder.root)

    try:
        async with running(look_forever()):
            yield
    finally:
        thread.shutdown(wait=False)
