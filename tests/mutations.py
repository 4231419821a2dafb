"""Remove each safety mechanism, one at a time, in a copy of the tree, and show that named tests fail.

Usage: python tests/mutations.py [NAME ...]   (make mutations; every mutation when no name is given)

Why explicit mutations and not mutmut or cosmic-ray: those generate every operator-level mutant of
whole files and report a score, which would take hours here and bury the question this table answers:
is each safety check, the valve and its cap, the alpha and phi shaping and the non-finite fallback
covered by a test that fails without it? Each mutation below is one source patch that removes one
of them; the script asserts that it applied, runs the fast tests named for it, and prints the table.

The tree is copied (tracked and untracked files, without .venv and .git) to a temporary folder,
where upaa/common and upaa/services are symlinks to the copy's common/ and services/: the tests run
there with the copy first on sys.path, so `upaa` imports the copy, not the editable install.
Exit status 1 when a mutation survives (no test failed) or a patch did not apply.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

ROOT = Path(__file__).resolve().parent.parent
SUP = "services/supervisor/core.py"
SUP_TESTS = ("tests/unit/test_supervisor_core.py",)
LOOP_TESTS = ("tests/unit/test_tank_in_loop.py",)
PROPS = ("tests/unit/test_passivity_properties.py",)


class Mutation(NamedTuple):
    name: str
    file: str
    old: str  # must occur exactly once in file
    new: str
    tests: tuple[str, ...]


def check_removed(reason: str) -> Mutation:
    """The check that returns this veto reason no longer returns it."""
    return Mutation(reason, SUP, f'return "{reason}"', "pass", SUP_TESTS)


MUTATIONS = (
    *(
        check_removed(r)
        for r in (
            "kill",
            "tank_floor",
            "unknown_limits_seq",
            "valve",
            "nonfinite_state",
            "robot_protective_stop",
            "measured_power",
            "tcp_speed",
            "contact_force",
            "workspace",
        )
    ),
    Mutation(
        "energy_mismatch (drawn)",
        SUP,
        "if abs(self._energy_gap_j) > s.energy_tolerance_j:",
        "if False:",
        SUP_TESTS,
    ),
    Mutation("energy_mismatch (a counter fell)", SUP, "if self._counter_fell or ", "if ", SUP_TESTS),
    Mutation(
        "energy_mismatch (offered)", SUP, " or self._offered_excess_j > s.energy_tolerance_j:", ":", SUP_TESTS
    ),
    Mutation("stale_* latch", SUP, 'return "stale_" + cause', "pass", SUP_TESTS),
    Mutation("reset refusal", SUP, "if blocker:", "if False:", SUP_TESTS),
    Mutation("ARMED countdown gate", SUP, "robot_ok and not inp.stale", "True", SUP_TESTS),
    Mutation(
        "p_plus clamp",
        SUP,
        "[clip(v, c.p_min, c.p_max) for v in estimate]",
        "[v for v in estimate]",
        SUP_TESTS,
    ),
    Mutation("estimator fallback decay", SUP, "if decay_s > 0.0:", "if False:", SUP_TESTS),
    Mutation(
        "valve, eq. (19)",
        "common/law/valve.py",
        "out[i] = p_plus[i] / p[i] if p[i] > p_plus[i] else 1.0",
        "out[i] = 1.0",
        PROPS,
    ),
    Mutation("draw cap (T - T-)/dt", "common/law/valve.py", "if draw_j > room_j:", "if False:", PROPS),
    Mutation("alpha applied", "common/law/valve.py", "alpha * gamma[i] if", "gamma[i] if", LOOP_TESTS),
    Mutation(
        "alpha shaping",
        "common/law/tank.py",
        "return cosine_band((tank_energy_j - cfg.t_min_j) / cfg.alpha_band_j)",
        "return 1.0",
        ("tests/unit/test_equations.py", *LOOP_TESTS),
    ),
    Mutation(
        "phi shaping",
        "common/law/tank.py",
        "return cosine_band((cfg.t_max_j - tank_energy_j) / cfg.phi_band_j)",
        "return 1.0",
        ("tests/unit/test_equations.py", *PROPS),
    ),
    Mutation(
        "non-finite speedj fallback",
        "services/controller/core.py",
        "if not all(map(math.isfinite, qd.tolist())):",
        "if False:",
        ("tests/unit/test_controller_fail_safe.py",),
    ),
    Mutation(
        "non-finite F/T drop",
        "services/controller/ft_source.py",
        " and all(map(math.isfinite, w.tolist()))",
        "",
        ("tests/unit/test_controller_fail_safe.py",),
    ),
)


class Outcome(NamedTuple):
    mutation: Mutation
    ran: int
    failed: int
    seconds: float


def copy_tree(dest: Path) -> None:
    """The working tree as git sees it (tracked and untracked, not ignored), and the staged package."""
    listing = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT, check=True, capture_output=True,
    ).stdout  # fmt: skip
    for name in filter(None, listing.decode().split("\0")):
        src = ROOT / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)
    for sub in ("common", "services"):
        (dest / "upaa" / sub).symlink_to(dest / sub, target_is_directory=True)


def env_for(tree: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("UPAA__")}
    env["PYTHONPATH"] = str(tree)
    return env


def assert_imports_copy(tree: Path) -> None:
    probe = (
        "import upaa.services.supervisor.core as m, upaa.common.law.valve as v; print(m.__file__, v.__file__)"
    )
    out = subprocess.run([sys.executable, "-c", probe], cwd=tree, env=env_for(tree), check=True,
                         capture_output=True, text=True).stdout.split()  # fmt: skip
    assert all(Path(p).resolve().is_relative_to(tree.resolve()) for p in out), (
        f"upaa imports {out}, not {tree}"
    )


def run_tests(tree: Path, tests: tuple[str, ...]) -> tuple[int, int]:
    """(tests run, tests failed) of pytest over the named files in the copy."""
    report = tree / "report.txt"
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-o", "addopts=", "--timeout=120",
           f"--junitxml={report}", *tests]  # fmt: skip
    subprocess.run(cmd, cwd=tree, env=env_for(tree), capture_output=True, text=True, timeout=900)
    text = report.read_text()
    head = text[text.index("<testsuite ") : text.index(">", text.index("<testsuite "))]
    count = {k: int(head.split(f'{k}="')[1].split('"')[0]) for k in ("tests", "failures", "errors")}
    return count["tests"], count["failures"] + count["errors"]


def stale(root: Path = ROOT, mutations: tuple[Mutation, ...] = MUTATIONS) -> list[str]:
    """The mutations whose patch no longer applies to the tree at root (old not there exactly once):
    the code moved on, and the mutation must follow it. tests/unit/test_mutations_apply.py checks it."""
    return [m.name for m in mutations if (root / m.file).read_text().count(m.old) != 1]


def mutate(tree: Path, m: Mutation) -> Outcome:
    path = tree / m.file
    source = path.read_text()
    assert source.count(m.old) == 1, f"{m.name}: {m.old!r} occurs {source.count(m.old)} times in {m.file}"
    mutated = source.replace(m.old, m.new)
    assert mutated != source
    path.write_text(mutated)
    start = time.monotonic()
    try:
        ran, failed = run_tests(tree, m.tests)
    finally:
        path.write_text(source)
    return Outcome(m, ran, failed, time.monotonic() - start)


def table(outcomes: list[Outcome]) -> str:
    rows = ["| mutation | file | tests run | caught (failed tests) | time |", "|---|---|---|---|---|"]
    for o in outcomes:
        caught = f"yes ({o.failed})" if o.failed else "**no: survived**"
        rows.append(f"| {o.mutation.name} | `{o.mutation.file}` | {o.ran} | {caught} | {o.seconds:.1f} s |")
    return "\n".join(rows)


def main(names: list[str]) -> int:
    chosen = [m for m in MUTATIONS if not names or m.name in names]
    unknown = set(names) - {m.name for m in MUTATIONS}
    if unknown:
        print(f"unknown mutations {sorted(unknown)}; known: {[m.name for m in MUTATIONS]}", file=sys.stderr)
        return 2
    outdated = stale(ROOT, tuple(chosen))
    if outdated:
        print(f"patches that no longer apply: {outdated}", file=sys.stderr)
        return 1
    with tempfile.TemporaryDirectory(prefix="upaa-mutations-") as tmp:
        tree = Path(tmp)
        copy_tree(tree)
        assert_imports_copy(tree)
        baseline = {t: run_tests(tree, (t,)) for t in sorted({t for m in chosen for t in m.tests})}
        broken = {t: r for t, r in baseline.items() if r[1]}
        if broken:
            print(f"the unmutated tests fail already: {broken}", file=sys.stderr)
            return 1
        outcomes = [mutate(tree, m) for m in chosen]
    print(table(outcomes))
    survived = [o.mutation.name for o in outcomes if not o.failed]
    if survived:
        print(f"\n{len(survived)} mutation(s) survived: {survived}", file=sys.stderr)
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
