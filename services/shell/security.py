"""Secure mode: Zenoh user/password credentials, the router's users file and its access-control file."""

from __future__ import annotations

import fcntl
import json
import os
import secrets
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from upaa.common.wire.keys import SERVICES
from upaa.services.shell import fleet

# The access control ships with the package; deploy/config/zenoh-acl.json5 is the operators' copy.
DEFAULT_ACL = Path(__file__).resolve().with_name("zenoh-acl.json5")
# Credentials belong to one installation and never ship: they are generated on first use (or by
# `upaa secrets init`) into $UPAA_SECRETS_DIR, or into deploy/secrets below the current folder (a
# checkout, git-ignored, as docker compose reads them).
SECRETS_ENV = "UPAA_SECRETS_DIR"
# One identity per service, plus a person who may kill and reset, and a read-only observer.
PERSONS = ("operator", "observer")  # people, over every robot: kill and reset; watch
IDENTITIES = (*SERVICES, *PERSONS)
PASSWORD_BYTES = 32  # secrets.token_urlsafe(32): 256 random bits, 43 characters
FILE_MODE, DIR_MODE = 0o600, 0o700  # only the installing user reads them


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
                f"cannot read the password of {user!r} from {file}: {exc} (`upaa secrets init` makes "
                f"them; or pass --password-file, or set {SECRETS_ENV} to the folder of the "
                "<identity>.password files)"
            ) from exc
        password = lines[0].strip() if lines else ""
        if not user or ":" in user or not password:
            raise SecurityError(f"{file}: need a user without ':' and a non-empty password on line 1")
        return cls(user, password)

    def usrpwd(self) -> dict[str, str]:
        return {"user": self.user, "password": self.password}


def identities_for(robots: Sequence[str] = ()) -> tuple[str, ...]:
    """IDENTITIES; with robots, each robot's own four service identities (fleet.py) for the shared ones."""
    if not robots:
        return IDENTITIES
    return (*fleet.identities(robots), *PERSONS)


def secret_files(folder: Path) -> list[Path]:
    """The files one installation's credentials consist of: every <identity>.password and users.txt.

    The identities are those of the folder's users file when it has one, else the default set.
    """
    users = folder / "users.txt"
    names = list(read_users(users)) if users.exists() else IDENTITIES
    return [folder / f"{user}.password" for user in names] + [users]


def service_identity(service: str, robot_id: str) -> str:
    """Who a service logs in as: its robot's own identity where the secrets have one, else the service."""
    qualified = fleet.identity(robot_id, service)
    return qualified if password_file(qualified).exists() else service


def init_secrets(folder: str | Path | None = None, force: bool = False, robots: Sequence[str] = ()) -> Path:
    """Write a random password per identity and the router's users file from them; the folder.

    robots: per-robot service identities (<robot>.<service>, see fleet.py) instead of the shared
    ones. The folder gets mode 0700 and every file 0600. Existing credentials are kept
    (SecurityError) unless force: replacing them locks out every process started with the old ones.
    """
    folder = Path(folder or secrets_dir())
    present = [f.name for f in {*secret_files(folder), *folder.glob("*.password")} if f.exists()]
    if present and not force:
        raise SecurityError(f"{folder} already holds credentials ({', '.join(sorted(present))}); "
                            "--force replaces them")  # fmt: skip
    folder.mkdir(mode=DIR_MODE, parents=True, exist_ok=True)
    folder.chmod(DIR_MODE)
    for old in folder.glob("*.password"):  # forced: no stale identity outlives the new users file
        old.unlink()
    passwords = {user: secrets.token_urlsafe(PASSWORD_BYTES) for user in identities_for(robots)}
    for user, password in passwords.items():
        _write_private(folder / f"{user}.password", f"{password}\n")
    _write_private(folder / "users.txt", "".join(f"{u}:{p}\n" for u, p in passwords.items()))
    return folder


def ensure_secrets(folder: str | Path | None = None, robots: Sequence[str] = ()) -> Path:
    """The credentials of first use: generated (init_secrets) unless every file is there already.

    Processes that start together take turns (a lock on the folder). A partial set is an error, never
    completed, since its passwords would no longer agree with the users file.
    """
    folder = Path(folder or secrets_dir())
    folder.mkdir(mode=DIR_MODE, parents=True, exist_ok=True)
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        present = [f.exists() for f in secret_files(folder)]
        if not any(present):
            return init_secrets(folder, robots=robots)
        if not all(present):
            raise SecurityError(f"{folder}: some credentials are missing; `upaa secrets init --force` "
                                "makes a new set (restart every process afterwards)")  # fmt: skip
        return folder
    finally:
        os.close(fd)  # releases the lock


def _write_private(path: Path, text: str) -> None:
    """Write text to path with mode 0600 from the first byte, replacing the file atomically."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, FILE_MODE)
    try:
        os.write(fd, text.encode())
    finally:
        os.close(fd)
    os.replace(tmp, path)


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
    acl = load_acl(acl_file or DEFAULT_ACL)
    robots = fleet.robots_in(read_users(users))
    if robots:  # per-robot identities: each robot's services may act on their own robot only
        acl = fleet.scope_acl(acl, robots)
    return {"usrpwd": {"dictionary_file": str(users)}, "access_control": acl}
