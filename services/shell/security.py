"""Secure mode: Zenoh user/password credentials, the router's users file and its access-control file."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

# The access control ships with the package; deploy/config/zenoh-acl.json5 is the operators' copy.
DEFAULT_ACL = Path(__file__).resolve().with_name("zenoh-acl.json5")
# Credentials belong to one installation and never ship: they are read from $UPAA_SECRETS_DIR, or
# from deploy/secrets below the current folder (a checkout, as docker compose reads them).
SECRETS_ENV = "UPAA_SECRETS_DIR"
# One identity per service, plus a person who may kill and reset, and a read-only observer.
IDENTITIES = ("robot", "controller", "supervisor", "estimator", "operator", "observer")


class SecurityError(ValueError):
    """A credential or access-control file is missing or malformed."""


def secrets_dir() -> Path:
    """Where the default credentials are: $UPAA_SECRETS_DIR, else ./deploy/secrets."""
    return Path(os.environ.get(SECRETS_ENV) or Path("deploy") / "secrets")


def password_file(user: str) -> Path:
    """The default password file of an identity: <secrets_dir()>/<user>.password."""
    return secrets_dir() / f"{user}.password"


def users_file() -> Path:
    """The router's default users file: <secrets_dir()>/users.txt."""
    return secrets_dir() / "users.txt"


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
            raise SecurityError(
                f"cannot read the password of {user!r} from {file}: {exc} (pass --password-file, or set "
                f"{SECRETS_ENV} to the folder of the <identity>.password files)"
            ) from exc
        password = lines[0].strip() if lines else ""
        if not user or ":" in user or not password:
            raise SecurityError(f"{file}: need a user without ':' and a non-empty password on line 1")
        return cls(user, password)

    def usrpwd(self) -> dict[str, str]:
        return {"user": self.user, "password": self.password}


def read_users(path: str | Path | None = None) -> dict[str, str]:
    """The router's dictionary file (default users_file()): one user:password per line."""
    path = Path(path or users_file())
    try:
        text = path.read_text()
    except OSError as exc:
        raise SecurityError(f"cannot read the router's users from {path}: {exc} (pass --users-file, or "
                            f"set {SECRETS_ENV})") from exc  # fmt: skip
    users = {}
    for n, line in enumerate(text.splitlines(), 1):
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


def router_security(users: str | Path | None, acl_file: str | Path | None) -> dict[str, Any]:
    """Keyword arguments for zenoh_config.build("router", ...): usrpwd with the users file, and the ACL."""
    users = Path(users or users_file()).resolve()
    if not read_users(users):
        raise SecurityError(f"{users}: no users")
    return {"usrpwd": {"dictionary_file": str(users)}, "access_control": load_acl(acl_file or DEFAULT_ACL)}
