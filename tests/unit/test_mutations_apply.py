"""Every patch of tests/mutations.py (`make mutations`) still applies to the code it mutates."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def load_mutations():
    spec = importlib.util.spec_from_file_location("upaa_mutations", ROOT / "tests" / "mutations.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_mutation_patch_applies_to_the_current_code():
    """A check rewritten without its mutation would leave that check unproven by `make mutations`,
    which only finds out minutes into a run. The control: a patch of code that is not there is named."""
    m = load_mutations()
    assert m.stale() == []
    assert len(m.MUTATIONS) >= 25
    gone = m.Mutation("gone", m.SUP, "if this_code_is_not_there:", "pass", m.SUP_TESTS)
    twice = m.Mutation("twice", m.SUP, "return", "pass", m.SUP_TESTS)
    assert m.stale(mutations=(*m.MUTATIONS[:2], gone, twice)) == ["gone", "twice"]
