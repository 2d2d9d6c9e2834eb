"""API keys: who is calling (a key's name) and what their role lets them do.

A key is a random token (:func:`new_token`, 256 bits), so the service keeps only its SHA-256
digest: a fast hash is right for a token nobody can guess (a password hash would only slow
every request). A presented key is hashed once and compared with every known digest in
constant time, so the time taken tells nothing about which key came close.

Roles:

- ``robot``: creates sessions and uses its own (steps, expert reports, end); another key's
  sessions answer 404, as if they did not exist.
- ``expert``: answers help requests (lists, claims and answers those of every session, from the
  API or the console at /console), reads every session that has an owner and records expert
  actions for any of them; it may not create, step or end sessions (403). An expert key may be
  scoped to tenants (``tenants = ["a", "b"]``): it then sees only the sessions, and their help
  requests, of the robot keys in those tenants (``tenant = "a"``); the others answer 404, as
  if they did not exist. An expert key without ``tenants`` sees every tenant's.
- ``admin``: everything, every session, including those of databases from before owners were
  kept (no owner).

Without keys (loopback only) the service is a single-user development service: every request
is :data:`LOCAL`, an admin, and the sessions it creates belong to ``local``.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import re
import secrets
import tomllib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, TypedDict, Unpack, get_args

from pydantic import SecretStr

Role = Literal["robot", "expert", "admin"]
ROLES: tuple[Role, ...] = get_args(Role)
Action = Literal["create", "read", "step", "report", "end", "help"]
"""What a request does to a session (``help``: answer its help requests)."""
ALLOWED: dict[Role, frozenset[Action]] = {
    "robot": frozenset({"create", "read", "step", "report", "end"}),
    "expert": frozenset({"read", "report", "help"}),
    "admin": frozenset({"create", "read", "step", "report", "end", "help"}),
}
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
"""A key's name: it appears in logs and metrics labels."""
DIGEST = re.compile(r"^[0-9a-fA-F]{64}$")
TOKEN_PREFIX = "hula_"
PLAIN_KEY_NAME = "key-{n}"
"""How the keys of ``HULA_API_KEYS`` are named, from ``key-1``."""


class KeysError(ValueError):
    """A keys file or key list that cannot be used; the message says which entry and why."""


@dataclass(frozen=True)
class Identity:
    """Who sent a request."""

    name: str
    role: Role
    owners: frozenset[str] | None = None
    """An expert key scoped to tenants: the names of the robot keys in them, whose sessions
    (and help requests) alone it sees; ``None``: not scoped."""
    tenants: tuple[str, ...] | None = None
    """The tenants of a scoped expert key (for the logs); ``None``: not scoped."""

    def may(self, action: Action) -> bool:
        return action in ALLOWED[self.role]

    def sees(self, owner: str | None) -> bool:
        """Whether a session of ``owner`` exists for this caller (otherwise it answers 404)."""
        if self.role == "admin":
            return True
        if self.role == "expert":
            return owner is not None and (self.owners is None or owner in self.owners)
        return owner == self.name


LOCAL = Identity(name="local", role="admin")
"""Every request of a service without keys (a single-user development service)."""


@dataclass(frozen=True)
class KeyEntry:
    name: str
    role: Role
    sha256: bytes
    """The digest of the key (32 bytes)."""
    tenant: str | None = None
    """A robot key's tenant (``None``: none; only unscoped experts see its sessions)."""
    tenants: tuple[str, ...] | None = None
    """An expert key's tenants: it sees only theirs (``None``: every tenant's)."""


def digest(token: str) -> bytes:
    return hashlib.sha256(token.encode()).digest()


def new_token() -> str:
    """A fresh random key: 32 bytes from the OS's generator, URL-safe base64."""
    return TOKEN_PREFIX + secrets.token_urlsafe(32)


class KeyScope(TypedDict, total=False):
    """Whose sessions a new key's entry reaches, by tenant."""

    tenant: str | None
    """A robot key's tenant (``None`` or left out: none)."""
    tenants: Sequence[str] | None
    """An expert key's tenants (``None`` or left out: every tenant's)."""


def entry_fields(name: str, role: Role, token: str, **scope: Unpack[KeyScope]) -> dict[str, Any]:
    """The keys-file entry for ``token``, as its fields (checked as the keys file is)."""
    fields: dict[str, Any] = {
        "name": name,
        "role": role,
        "sha256": hashlib.sha256(token.encode()).hexdigest(),
    }
    tenant, tenants = scope.get("tenant"), scope.get("tenants")
    if tenant is not None:
        fields["tenant"] = tenant
    if tenants is not None:
        fields["tenants"] = list(tenants)
    _entry(fields, "the new key")
    return fields


def entry_toml(name: str, role: Role, token: str, **scope: Unpack[KeyScope]) -> str:
    """The keys-file entry (TOML) for ``token``."""
    fields = entry_fields(name, role, token, **scope)
    lines = [f"{k} = {json.dumps(v)}" for k, v in fields.items()]  # JSON strings are TOML's
    return "[[keys]]\n" + "\n".join(lines) + "\n"


def check_name(name: str) -> str:
    if not NAME.match(name):
        raise KeysError(
            f"key name {name!r}: use 1-64 letters, digits, '.', '_' or '-', starting with a "
            "letter or digit"
        )
    return name


def check_role(role: object) -> Role:
    for known in ROLES:
        if role == known:
            return known
    raise KeysError(f"role {role!r}: use one of {', '.join(ROLES)}")


def check_tenant(tenant: object, where: str) -> str:
    if not isinstance(tenant, str) or not NAME.match(tenant):
        raise KeysError(
            f"{where}: tenant {tenant!r}: use 1-64 letters, digits, '.', '_' or '-', starting "
            "with a letter or digit"
        )
    return tenant


def _scope(
    raw: dict[str, Any], role: Role, where: str
) -> tuple[str | None, tuple[str, ...] | None]:
    """The entry's ``tenant`` (a robot's) and ``tenants`` (an expert's), checked."""
    tenant, tenants = raw.get("tenant"), raw.get("tenants")
    if tenant is not None and role != "robot":
        hint = (
            f' (an expert key names its tenants: tenants = ["{tenant}"])'
            if role == "expert"
            else ""
        )
        raise KeysError(f"{where}: only a robot key has a tenant{hint}")
    if tenants is not None and role != "expert":
        hint = ' (a robot key names its one tenant: tenant = "NAME")' if role == "robot" else ""
        raise KeysError(f"{where}: only an expert key is scoped to tenants{hint}")
    if tenant is not None:
        return check_tenant(tenant, where), None
    if tenants is None:
        return None, None
    if not isinstance(tenants, list) or not tenants:
        raise KeysError(
            f'{where}: tenants must be a list of tenant names (tenants = ["a", "b"]); leave it '
            "out for an expert of every tenant"
        )
    return None, tuple(dict.fromkeys(check_tenant(t, where) for t in tenants))


def _entry(raw: Any, where: str) -> KeyEntry:
    if not isinstance(raw, dict):
        raise KeysError(f"{where}: expected a table with name, role and sha256")
    unknown = set(raw) - {"name", "role", "sha256", "tenant", "tenants"}
    if unknown:
        raise KeysError(f"{where}: unknown field(s) {', '.join(sorted(map(str, unknown)))}")
    missing = [k for k in ("name", "role", "sha256") if k not in raw]
    if missing:
        raise KeysError(f"{where}: missing {', '.join(missing)}")
    name, role, hexdigest = raw["name"], raw["role"], raw["sha256"]
    if not isinstance(name, str):
        raise KeysError(f"{where}: name must be a string")
    try:
        check_name(name)
        checked_role = check_role(role)
    except KeysError as exc:
        raise KeysError(f"{where}: {exc}") from None
    if not isinstance(hexdigest, str) or not DIGEST.match(hexdigest):
        raise KeysError(
            f"{where} ({name}): sha256 must be the 64 hex digits of the key's SHA-256 "
            "(`hula keys new` prints it)"
        )
    tenant, tenants = _scope(raw, checked_role, f"{where} ({name})")
    return KeyEntry(
        name=name,
        role=checked_role,
        sha256=bytes.fromhex(hexdigest),
        tenant=tenant,
        tenants=tenants,
    )


def load_keys_file(path: Path) -> list[KeyEntry]:
    """The entries of a TOML (``[[keys]]`` tables) or JSON (``{"keys": [...]}``) keys file."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise KeysError(f"cannot read the keys file {path}: {exc.strerror or exc}") from None
    data: Any
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(text)
        elif path.suffix.lower() == ".toml":
            data = tomllib.loads(text)
        else:
            raise KeysError(f"keys file {path}: name it *.toml or *.json")
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise KeysError(f"keys file {path} is not valid {path.suffix[1:].upper()}: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("keys"), list):
        raise KeysError(f"keys file {path}: expected a list named 'keys'")
    return [_entry(raw, f"keys file {path}, key {i + 1}") for i, raw in enumerate(data["keys"])]


class Keyring:
    """The keys the service accepts; empty means no authentication."""

    def __init__(self, entries: Iterable[KeyEntry]) -> None:
        self.entries = tuple(entries)
        names: set[str] = set()
        digests: set[bytes] = set()
        for e in self.entries:
            if e.name in names:
                raise KeysError(f"two keys are named {e.name!r}: names must be unique")
            if e.sha256 in digests:
                raise KeysError(f"key {e.name!r} is listed twice (the same digest)")
            names.add(e.name)
            digests.add(e.sha256)
        self._identities = tuple(self._identity(e) for e in self.entries)

    def _identity(self, entry: KeyEntry) -> Identity:
        if entry.tenants is None:
            return Identity(entry.name, entry.role)
        known = {e.tenant for e in self.entries if e.role == "robot" and e.tenant is not None}
        missing = [t for t in entry.tenants if t not in known]
        if missing:
            raise KeysError(
                f"expert key {entry.name!r} is scoped to tenant(s) {', '.join(missing)}, which no "
                'robot key names (tenant = "NAME" in its entry)'
            )
        owners = frozenset(
            e.name for e in self.entries if e.role == "robot" and e.tenant in entry.tenants
        )
        return Identity(entry.name, entry.role, owners=owners, tenants=entry.tenants)

    @classmethod
    def build(cls, plain: Sequence[SecretStr] = (), keys_file: Path | None = None) -> Keyring:
        """Plain keys (robots ``key-1``, ``key-2``, ...) and the keys file's entries."""
        entries = [
            KeyEntry(PLAIN_KEY_NAME.format(n=i + 1), "robot", digest(k.get_secret_value()))
            for i, k in enumerate(plain)
        ]
        if keys_file is not None:
            listed = load_keys_file(keys_file)
            if not listed:
                raise KeysError(f"keys file {keys_file} lists no keys")
            entries += listed
        return cls(entries)

    def __len__(self) -> int:
        return len(self.entries)

    def identify(self, token: str) -> Identity | None:
        """The key's identity, or ``None``; every digest is compared, in constant time each."""
        given = digest(token)
        found: Identity | None = None
        for entry, identity in zip(self.entries, self._identities, strict=True):
            if hmac.compare_digest(given, entry.sha256):
                found = identity
        return found
