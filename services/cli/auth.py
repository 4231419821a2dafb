"""Secure-mode command-line options (--secure, --user, --password-file) and the credentials they name."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from upaa.services.shell.security import Credentials


def add_auth_args(p: argparse.ArgumentParser, who: str) -> None:
    """Secure mode: log in to the router with user/password (docs/deployment.md)."""
    p.add_argument("--secure", action="store_true", help="log in to a secure router (implied by --user)")
    p.add_argument("--user", help=f"Zenoh identity (default: {who})")
    p.add_argument(
        "--password-file",
        help="password on line 1 (default USER.password in $UPAA_SECRETS_DIR, else in ./deploy/secrets)",
    )


def credentials_from(args: argparse.Namespace, default_user: str) -> Credentials | None:
    """Credentials in secure mode, None otherwise; a password is only ever read from a file."""
    if not (args.secure or args.user or args.password_file):
        return None
    from upaa.services.shell.security import Credentials  # imports zenoh: not for `upaa --help`

    return Credentials.from_file(args.user or default_user, args.password_file)
