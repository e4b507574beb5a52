"""The import graph follows the data flow (docs/architecture.md): no module imports one further
down the flow than itself, and the simulator knows nothing of SAFE-GIL.

    course -> sim (beneath cflib) -> reach -> guidance -> collect -> dataset -> teleop
        -> train -> export -> studies -> demo, cli

Lazy imports inside functions count too: they are arrows all the same.
"""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# Folder -> the package it installs as (pyproject.toml's package-dir remap).
SOURCES = {"crazy_safegil": "crazy_safegil", "sim": "crazy_safegil.sim", "teleop": "crazy_safegil.teleop"}

# Upstream first. A module may import its own layer and the layers above it in this list.
LAYERS = [
    ("crazy_safegil", "crazy_safegil.errors", "crazy_safegil.files", "crazy_safegil.gridpath"),
    ("crazy_safegil.reach.sets", "crazy_safegil.reach.grid"),      # generic maths, used by course.domains
    ("crazy_safegil.course",),
    ("crazy_safegil.sim",),
    ("crazy_safegil.reach",),
    ("crazy_safegil.guidance",),
    ("crazy_safegil.collect",),
    ("crazy_safegil.dataset",),
    ("crazy_safegil.teleop",),
    ("crazy_safegil.train",),
    ("crazy_safegil.export",),
    ("crazy_safegil.study",),
    ("crazy_safegil.demo", "crazy_safegil.cli"),
]
# Arrows against the flow tolerated for now: none since issue 16 moved the experts under study/.
# An entry must name an edge that still exists (test_known_exceptions_still_exist), so that a
# fixed one is dropped and cannot come back.
KNOWN_EXCEPTIONS: set[tuple[str, str]] = set()


def modules() -> dict[str, Path]:
    out = {}
    for folder, package in SOURCES.items():
        for f in sorted((ROOT / folder).rglob("*.py")):
            parts = f.relative_to(ROOT / folder).with_suffix("").parts
            parts = parts[:-1] if parts[-1] == "__init__" else parts
            out[".".join((package, *parts))] = f
    return out


def imports(name: str, path: Path, known=()) -> set[str]:
    """Every crazy_safegil module `name` imports, wherever in the file (absolute or relative);
    `known`: the module names, to tell `from pkg import module` from `from module import name`."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{anchor}.{base}" if base else anchor
            # `from pkg import module` is an arrow to pkg.module; `from module import name`, to module.
            found.update(f"{base}.{a.name}" if (f"{base}.{a.name}" in known) else base for a in node.names)
    return {m for m in found if m == "crazy_safegil" or m.startswith("crazy_safegil.")}


def layer(module: str) -> int:
    best = None
    for k, names in enumerate(LAYERS):
        for n in names:
            if (module == n or module.startswith(n + ".")) and (best is None or len(n) > len(best[1])):
                best = (k, n)
    assert best is not None, f"{module} is in no layer of tests/test_architecture.py: place it in the data flow"
    return best[0]


def edges() -> set[tuple[str, str]]:
    mods = modules()
    out = set()
    for name, path in mods.items():
        out.update((name, target) for target in imports(name, path, mods))
    return out


def test_every_module_has_a_place_in_the_data_flow():
    for name in modules():
        layer(name)


def test_no_import_runs_against_the_data_flow():
    against = sorted((a, b) for a, b in edges() if layer(b) > layer(a) and (a, b) not in KNOWN_EXCEPTIONS)
    assert not against, "imports against the data flow (docs/architecture.md):\n" + "\n".join(
        f"  {a} -> {b}" for a, b in against)


def test_known_exceptions_still_exist():
    # Once an excepted edge is removed, drop it from KNOWN_EXCEPTIONS so it cannot come back.
    assert KNOWN_EXCEPTIONS <= edges()


def test_the_simulator_knows_only_the_course():
    for a, b in edges():
        if a.startswith("crazy_safegil.sim"):
            # validate.py is the one range check of every number (issue 30): generic, no SAFE-GIL.
            assert b.startswith(("crazy_safegil.sim", "crazy_safegil.course")) or b == "crazy_safegil.validate", \
                f"{a} imports {b}"


def test_the_check_sees_an_arrow_against_the_flow(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from crazy_safegil.train.policy import load_run\n")
    found = imports("crazy_safegil.dataset.bad", bad, modules())
    assert "crazy_safegil.train.policy" in found
    assert layer("crazy_safegil.train.policy") > layer("crazy_safegil.dataset.bad")
    rel = tmp_path / "rel.py"
    rel.write_text("from ..teleop import app\nfrom .scene import Scene\n")
    assert imports("crazy_safegil.course.rel", rel, modules()) == {"crazy_safegil.teleop.app",
                                                                   "crazy_safegil.course.scene"}
