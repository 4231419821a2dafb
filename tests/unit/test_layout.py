"""The package's shape: one `upaa` namespace, layering rules, and configuration copies kept equal."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from upaa.common.config import Config, dump_toml, load_config
from upaa.services.shell import security

REPO = Path(__file__).resolve().parents[2]
ROOTS = ("common", "services")
FORBIDDEN_IN_COMMON = ("upaa.services", "zenoh", "mujoco")


def sources(*roots: str) -> list[Path]:
    return sorted(p for root in roots for p in (REPO / root).rglob("*.py"))


def imported(path: Path) -> set[str]:
    """Every module a file imports, at the top or inside a function (relative imports resolved)."""
    names = set()
    package = ".".join(("upaa", *path.relative_to(REPO).parent.parts))
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package.rsplit(".", node.level - 1)[0] if node.level else ""
            module = ".".join(p for p in (base, node.module) if p)
            names |= {module} | {f"{module}.{alias.name}" for alias in node.names}
    return names


def offending(path: Path, forbidden: tuple[str, ...]) -> set[str]:
    return {n for n in imported(path) if any(n == f or n.startswith(f + ".") for f in forbidden)}


def test_common_imports_neither_services_nor_zenoh_nor_mujoco():
    files = sources("common")
    assert len(files) > 15
    bad = {str(p.relative_to(REPO)): offending(p, FORBIDDEN_IN_COMMON) for p in files}
    assert {f: names for f, names in bad.items() if names} == {}
    # positive control: the same scan sees these imports where they are
    assert offending(REPO / "services/shell/node.py", FORBIDDEN_IN_COMMON) >= {"zenoh"}
    assert "mujoco" in offending(REPO / "services/robot/sim/mujoco_plant.py", FORBIDDEN_IN_COMMON)
    assert offending(REPO / "services/runs/inprocess.py", FORBIDDEN_IN_COMMON)


def loaded_after(*modules: str) -> set[str]:
    """Which of zenoh and mujoco a fresh interpreter has loaded after importing modules."""
    code = "import sys\n" + "".join(f"import {m}\n" for m in modules)
    code += "print(','.join(m for m in ('zenoh', 'mujoco') if m in sys.modules))"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    return set(filter(None, out.stdout.strip().split(",")))


def test_the_controller_core_and_the_real_ur_adapter_do_not_load_mujoco():
    every_common = [".".join(("upaa", *p.relative_to(REPO).with_suffix("").parts)) for p in sources("common")]
    assert loaded_after(*(m.removesuffix(".__init__") for m in every_common)) == set()
    assert "mujoco" not in loaded_after("upaa.services.controller.core", "upaa.services.robot.ur")
    assert "mujoco" not in loaded_after("upaa.services.controller.service")
    assert "mujoco" in loaded_after("upaa.services.robot.sim.mujoco_plant")  # positive control


def test_every_folder_of_code_is_a_package_and_every_module_says_what_it_is():
    """find_packages (setup.py) finds only folders with an __init__.py: a missing one drops code
    from the wheel without a sound, while the editable install still finds it."""
    folders = {p.parent for p in sources(*ROOTS)}
    assert sorted(str(f.relative_to(REPO)) for f in folders if not (f / "__init__.py").exists()) == []
    undocumented = [
        str(p.relative_to(REPO)) for p in sources(*ROOTS) if not ast.get_docstring(ast.parse(p.read_text()))
    ]
    assert undocumented == []


_OLD_MODULE = re.compile(r"(?<![\w./-])(?:common|services)\.[a-z_]+")


def old_module_strings(path: Path) -> list[str]:
    """String literals in a Python file that name a module by its old top-level name."""
    hits = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            text = node.value
            if _OLD_MODULE.match(text.removeprefix("-m ").strip()) or re.search(
                r"-m (common|services)\.", text
            ):
                hits.append(text)
    return hits


def test_no_string_names_a_module_by_its_old_top_level_name(tmp_path):
    scanned = [p for p in sources(*ROOTS, "tests", "upaa") if p != Path(__file__).resolve()]  # its examples
    found = {str(p.relative_to(REPO)): old_module_strings(p) for p in scanned}
    assert {f: h for f, h in found.items() if h} == {}
    for name in ("pyproject.toml", "setup.py", "Makefile", "docker-compose.yml", "deploy/Dockerfile"):
        assert not _OLD_MODULE.findall((REPO / name).read_text()), name
    control = tmp_path / "control.py"  # positive control: the scan sees both forms
    control.write_text('a = ["-m", "services.cli"]\nb = "common.config"\nc = "upaa.services.cli"\n')
    assert sorted(old_module_strings(control)) == ["common.config", "services.cli"]


def test_ruff_bans_the_old_top_level_imports():
    ruff = Path(sys.executable).with_name("ruff")
    if not ruff.exists():
        pytest.skip("ruff is not installed beside this interpreter")
    for source, banned in (("import common.config\n", True), ("from services import cli\n", True),
                           ("import upaa.common.config\n", False)):  # fmt: skip
        out = subprocess.run([str(ruff), "check", "--select", "TID251", "--stdin-filename", "x.py", "-"],
                             input=source, capture_output=True, text=True, cwd=REPO)  # fmt: skip
        assert ("TID251" in out.stdout) == banned, (source, out.stdout)


def test_the_annotated_operator_copy_equals_the_built_in_defaults():
    path = REPO / "deploy" / "config" / "upaa.toml"
    assert load_config(path, environ={}) == Config()
    tree = tomllib.loads(path.read_text())
    defaults = Config().to_dict()
    assert {s: sorted(v) for s, v in tree.items()} == {s: sorted(v) for s, v in defaults.items()}  # every key
    changed = load_config(path, ["task.speed=0.2"], environ={})
    assert changed != Config() and changed.task.speed == 0.2  # positive control


def test_a_dumped_configuration_loads_back_to_the_same_hash(tmp_path):
    """`upaa up` hands its merged configuration to the services as a file; they compare hashes."""
    for cfg in (Config(), load_config(overrides=['robot.env="pointmass"', "task.speed=0"], environ={})):
        path = tmp_path / "c.toml"
        path.write_text(dump_toml(cfg))
        assert load_config(path, environ={}).hash() == cfg.hash()
    assert load_config(overrides=["task.speed=0.2"], environ={}).hash() != Config().hash()


def test_the_shipped_access_control_equals_the_operator_copy():
    operator_copy = REPO / "deploy" / "config" / "zenoh-acl.json5"
    assert security.DEFAULT_ACL.read_text() == operator_copy.read_text()
    assert security.load_acl()["default_permission"] == "deny"


def unresolved_imports(path: Path) -> list[str]:
    """`from upaa.X import name` anywhere in a file (in functions too) whose module or name is missing."""
    import importlib

    missing = []
    for node in ast.walk(ast.parse(path.read_text())):
        if not (isinstance(node, ast.ImportFrom) and (node.module or "").startswith("upaa")):
            continue
        try:
            module = importlib.import_module(node.module)
        except ImportError as exc:
            missing.append(f"{node.module}: {exc}")
            continue
        for alias in node.names:
            if not hasattr(module, alias.name):
                try:
                    importlib.import_module(f"{node.module}.{alias.name}")
                except ImportError:
                    missing.append(f"{node.module}.{alias.name}")
    return missing


def test_every_import_of_upaa_resolves_even_inside_functions():
    """A deferred import (inside a function) is found only when it runs: check them all now."""
    found = {str(p.relative_to(REPO)): unresolved_imports(p) for p in sources(*ROOTS, "tests", "upaa")}
    assert {f: m for f, m in found.items() if m} == {}
    control = REPO / "tests" / "unit" / "_layout_control.py"
    control.write_text("def f():\n    from upaa.services.runs.inprocess import no_such_name\n")
    try:
        assert unresolved_imports(control) == ["upaa.services.runs.inprocess.no_such_name"]
    finally:
        control.unlink()


def test_the_architecture_page_names_every_module():
    page = (REPO / "docs" / "architecture.md").read_text()
    assert [str(p.relative_to(REPO)) for p in sources(*ROOTS) if f"`{p.relative_to(REPO)}`" not in page] == []
