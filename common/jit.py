"""The sources a numba kernel runs, hashed: numba's cache checks only the file of the function it compiles."""

from __future__ import annotations

import hashlib
from pathlib import Path
from types import ModuleType


def sources_digest(*modules: ModuleType) -> str:
    """sha256 over the modules' files, in order. A kernel keeps it in its closure, so it is part of
    numba's cache key: editing any of these modules recompiles the kernel instead of loading a stale one."""
    h = hashlib.sha256()
    for module in modules:
        h.update(Path(module.__file__).read_bytes())
    return h.hexdigest()
