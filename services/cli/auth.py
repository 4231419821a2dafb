"""Secure mode on the command line: --secure, --user, --password-file, and `upaa secrets init`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from upaa.services.shell.security import Credentials


def add_auth_args(p: argparse.ArgumentParser, who: str) -> None:
    """Secure mode: log in to the router with user/password (docs/deployment.md)."""
    p.add_argument("--secure", action="store_true", help="log in to a secure router (implied by --user)")
    p.add_argument("--user", help=f"Zenoh identity (default: {who})")
    p.add_argument(
        "--password-file",
        help="password on line 1 (default USER.password in $UPAA_SECRETS_DIR, else in ./deploy/secrets; "
        "`upaa secrets init` makes them)",
    )


def credentials_from(
    args: argparse.Namespace, default_user: str, robot_id: str | None = None
) -> Credentials | None:
    """Credentials in secure mode, None otherwise; a password is only ever read from a file.

    With robot_id, a service's default user is its robot's own identity where the secrets have one.
    """
    if not (args.secure or args.user or args.password_file):
        return None
    from upaa.services.shell import security  # imports zenoh: not for `upaa --help`

    if robot_id is not None and not args.user:
        default_user = security.service_identity(default_user, robot_id)
    return security.Credentials.from_file(args.user or default_user, args.password_file)


def cmd_secrets_init(args: argparse.Namespace) -> int:
    """Generate this installation's credentials; print where they are, never what they are."""
    from upaa.services.shell import security

    folder = Path(args.dir) if args.dir else security.secrets_dir()
    robots = [r for r in (args.robots or "").split(",") if r]
    try:
        if args.if_missing:
            security.ensure_secrets(folder, robots)
        else:
            security.init_secrets(folder, force=args.force, robots=robots)
    except (security.SecurityError, OSError, ValueError) as exc:
        print(f"upaa secrets init: {exc}", file=sys.stderr)
        return 1
    names = ", ".join(f.name for f in security.secret_files(folder))
    print(f"upaa secrets: {folder.resolve()} holds {names} (folder 0700, files 0600)")
    return 0


def add_parsers(sub: Any) -> None:
    p = sub.add_parser("secrets", help="this installation's secure-mode credentials")
    actions = p.add_subparsers(dest="action", required=True)
    p = actions.add_parser("init", help="generate a random password per identity and the router's users file")
    p.add_argument("--dir", help="where (default $UPAA_SECRETS_DIR, else ./deploy/secrets)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--force", action="store_true", help="replace existing credentials")
    mode.add_argument("--if-missing", action="store_true", help="keep existing credentials (exit 0)")
    p.add_argument("--robots", metavar="R0,R1",
                   help="several robots on one router: each robot's services get their own identities "
                        "(<robot>.<service>), and each may act on its own robot only")  # fmt: skip
    p.set_defaults(handler=cmd_secrets_init)
