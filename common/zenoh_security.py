"""Secure mode: Zenoh user/password credentials, the router's users file and its access-control file."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

DEPLOY = Path(__file__).resolve().parent.parent / "deploy"
DEFAULT_ACL = DEPLOY / "config" / "zenoh-acl.json5"
SECRETS = DEPLOY / "secrets"
DEFAULT_USERS = SECRETS / "users.txt"
# One identity per service, plus a person who may kill and reset, and a read-only observer.
IDENTITIES = ("robot", "controller", "supervisor", "estimator", "operator", "observer")


class SecurityError(ValueError):
    """A credential or access-control file is missing or malformed."""


def password_file(user: str) -> Path:
    """The default password file of an identity: deploy/secrets/<user>.password."""
    return SECRETS / f"{user}.password"


@dataclass(frozen=True)
class Credentials:
    """A Zenoh user name and password (the password is never printed)."""

    user: str
    password: str = field(repr=False)

    @classmethod
    def from_file(cls, user: str, path: str | Path | None = None) -> Credentials:
        """The password is the file's first line; the file defaults to password_file(user)."""
        file = Path(path) if path else password_file(user)
        try:
            lines = file.read_text().splitlines()
        except OSError as exc:
            raise SecurityError(f"cannot read the password of {user!r} from {file}: {exc}") from exc
        password = lines[0].strip() if lines else ""
        if not user or ":" in user or not password:
            raise SecurityError(f"{file}: need a user without ':' and a non-empty password on line 1")
        return cls(user, password)

    def usrpwd(self) -> dict[str, str]:
        return {"user": self.user, "password": self.password}


def read_users(path: str | Path = DEFAULT_USERS) -> dict[str, str]:
    """The router's dictionary file: one user:password per line."""
    users = {}
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        if line.strip():
            user, sep, password = line.partition(":")
            if not sep or not user or not password:
                raise SecurityError(f"{path}:{n}: expected user:password")
            users[user] = password
    return users


def load_acl(path: str | Path = DEFAULT_ACL) -> dict[str, Any]:
    """The access_control section from a JSON5 file, parsed and schema-checked by zenoh itself."""
    text = Path(path).read_text()
    try:
        cfg = zenoh.Config.from_json5("{access_control: " + text + "\n}")
    except zenoh.ZError as exc:
        raise SecurityError(f"{path}: not a valid zenoh access_control section: {exc}") from exc
    acl = json.loads(cfg.get_json("access_control"))
    if not acl.get("enabled") or acl.get("default_permission") != "deny":
        raise SecurityError(f"{path}: access control must be enabled with default_permission deny")
    return acl


def router_security(users_file: str | Path | None, acl_file: str | Path | None) -> dict[str, Any]:
    """Keyword arguments for zenoh_config.build("router", ...): usrpwd with the users file, and the ACL."""
    users = Path(users_file or DEFAULT_USERS).resolve()
    if not read_users(users):
        raise SecurityError(f"{users}: no users")
    return {"usrpwd": {"dictionary_file": str(users)}, "access_control": load_acl(acl_file or DEFAULT_ACL)}
