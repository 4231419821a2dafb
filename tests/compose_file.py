"""docker-compose.yml as the tests read it: interpolated, its container paths mapped to local files."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
COMPOSE = REPO / "docker-compose.yml"
CONFIG_MOUNT = "/etc/upaa"  # ./deploy/config, read-only
SECRETS_MOUNT = "/var/lib/upaa/secrets"  # the named volume `secrets`, filled by the one-shot service
_VAR = re.compile(r"\$\{([A-Z_][A-Z0-9_]*):-([^}]*)\}")


def interpolate(text: str, environ: dict[str, str] | None = None) -> str:
    """Compose's ${NAME:-default} (the only form the file may use), from environ or the default; `$$`
    is a literal `$` (the healthcheck's shell line)."""
    env = {} if environ is None else environ
    parts = [_VAR.sub(lambda m: env.get(m.group(1)) or m.group(2), part) for part in text.split("$$")]
    left = next((p for p in parts if "$" in p), None)
    if left is not None:
        raise ValueError(f"unsupported interpolation in docker-compose.yml: {left[left.index('$') :]:.40}")
    return "$".join(parts)


def load(environ: dict[str, str] | None = None) -> dict[str, Any]:
    import yaml

    return yaml.safe_load(interpolate(COMPOSE.read_text(), environ))


def env_of(service: dict[str, Any]) -> dict[str, str]:
    env = service.get("environment") or {}
    if isinstance(env, list):
        env = dict(item.split("=", 1) for item in env)
    return {k: str(v) for k, v in env.items()}


def local_path(path: str, secrets: Path) -> Path | None:
    """The local file behind a container path (the config mount or the credentials volume), None if not one.

    secrets: the folder standing in for the credentials volume.
    """
    if path.startswith(CONFIG_MOUNT + "/"):
        return REPO / "deploy" / "config" / path[len(CONFIG_MOUNT) + 1 :]
    if path == SECRETS_MOUNT or path.startswith(SECRETS_MOUNT + "/"):
        return secrets / path[len(SECRETS_MOUNT) + 1 :]
    return None


def localize(argv: list[str], hosts: dict[str, str], secrets: Path) -> list[str]:
    """argv with container paths mapped to local files and tcp/NAME:PORT to the given local endpoints."""
    out = []
    for arg in argv:
        mapped = local_path(arg, secrets)
        arg = str(mapped) if mapped is not None else arg
        for remote, local in hosts.items():
            arg = arg.replace(remote, local)
        out.append(arg)
    return out


def child_env(service: dict[str, Any], extra: dict[str, str], hosts: dict[str, str]) -> dict[str, str]:
    """The process environment of a compose service run locally: ours minus UPAA settings, plus its own
    with tcp/NAME:PORT mapped to the given local endpoints (UPAA_ROUTER)."""
    base = {k: v for k, v in os.environ.items() if not k.startswith("UPAA")}
    own = {k: localize([v], hosts, Path("/nonexistent"))[0] for k, v in env_of(service).items()}
    return {**base, **own, **extra}
