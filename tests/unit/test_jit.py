"""sources_digest: what keeps numba's cache from loading a kernel whose other modules changed."""

from __future__ import annotations

from types import ModuleType

from upaa.common.jit import sources_digest


def module(path) -> ModuleType:
    m = ModuleType(path.stem)
    m.__file__ = str(path)
    return m


def test_the_digest_follows_every_module_and_their_order(tmp_path):
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("x = 1\n")
    b.write_text("y = 2\n")
    before = sources_digest(module(a), module(b))
    assert sources_digest(module(a), module(b)) == before  # control: the same files, the same key
    assert sources_digest(module(b), module(a)) != before
    b.write_text("y = 3\n")  # an edit of the second module alone changes the key
    assert sources_digest(module(a), module(b)) != before
