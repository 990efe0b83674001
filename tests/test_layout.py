"""The package's import structure (every import: module level, ``TYPE_CHECKING``, inside functions):
no cycles, and each rollout stage imports only lower layers."""
import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1] / "skinjax"
# the rollout package, lowest first: a module may import only modules before it
ROLLOUT_ORDER = ("types", "common", "joint_torque", "rrmc", "task", "contact", "thresholds", "detection", "reaction",
                 "human", "metrics", "servo", "step", "__init__")


def _module_name(path: pathlib.Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: pathlib.Path) -> set[str]:
    """skinjax modules imported anywhere in the file (``_imports_in``)."""
    return _imports_in(path.read_text())


def _imports_in(source: str) -> set[str]:
    """skinjax modules imported anywhere in a module's source: at module level, under
    ``TYPE_CHECKING`` and inside functions."""
    out = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("skinjax"):
            out.add(node.module)
            for a in node.names:  # "from skinjax import iso" imports the module skinjax.iso
                cand = f"{node.module}.{a.name}"
                if (ROOT.parent / (cand.replace(".", "/") + ".py")).exists() or (
                        ROOT.parent / cand.replace(".", "/")).is_dir():
                    out.add(cand)
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("skinjax")}
    return out


GRAPH = {_module_name(p): _imports(p) for p in ROOT.rglob("*.py")}


def test_no_import_cycles():
    state: dict[str, int] = {}

    def visit(mod, stack):
        if state.get(mod) == 1:
            pytest.fail("import cycle: " + " -> ".join([*stack, mod]))
        if state.get(mod) == 2 or mod not in GRAPH:
            return
        state[mod] = 1
        for dep in GRAPH[mod]:
            # importing a submodule runs its package's __init__ first; a package importing its own
            # submodules is the normal re-export, not a cycle
            if dep != mod and not dep.startswith(mod + "."):
                visit(dep, [*stack, mod])
        state[mod] = 2

    for mod in GRAPH:
        visit(mod, [])


@pytest.mark.parametrize("name", ROLLOUT_ORDER)
def test_rollout_stage_imports_only_lower_layers(name):
    path = ROOT / "rollout" / f"{name}.py"
    deps = {d.removeprefix("skinjax.rollout.") for d in _imports(path) if d.startswith("skinjax.rollout.")}
    rank = ROLLOUT_ORDER.index(name)
    higher = {d for d in deps if d not in ROLLOUT_ORDER or ROLLOUT_ORDER.index(d) >= rank}
    assert not higher, f"rollout/{name}.py imports {sorted(higher)}"
    # and nothing that sits above the rollout (backends, sweeps, the CLI)
    upper = ("backends", "sweeps", "cli", "paper", "params")
    above = {d for d in _imports(path) if d.split(".")[1:2] and d.split(".")[1] in upper}
    assert not above, above


def test_no_module_cites_a_document_outside_the_repository():
    for path in [*ROOT.rglob("*.py"), *ROOT.rglob("*.md")]:
        assert "SPEC" not in path.read_text(), path


ARCHITECTURE = ROOT.parent / "docs" / "architecture.md"


def _floors() -> dict[str, int]:
    """The floors docs/architecture.md draws: 'floor N  name name ...' lines."""
    import re

    floors = {}
    for line in ARCHITECTURE.read_text().splitlines():
        m = re.match(r"^floor (\d+)\s+(.+)$", line)
        if m:
            for name in m.group(2).split():
                floors["skinjax" if name == "skinjax" else f"skinjax.{name}"] = int(m.group(1))
    return floors


def _floor_of(mod: str, floors: dict[str, int]) -> int | None:
    """A module's floor: its own entry or its package's (the longest prefix)."""
    parts = mod.split(".")
    for k in range(len(parts), 0, -1):
        if ".".join(parts[:k]) in floors and (k > 1 or mod == "skinjax"):
            return floors[".".join(parts[:k])]
    return None


def _upward(graph: dict[str, set[str]], floors: dict[str, int]) -> list[str]:
    """The imports of ``graph`` (module -> the skinjax modules it imports) that go up a floor."""
    return sorted(f"{m} (floor {_floor_of(m, floors)}) -> {d} (floor {_floor_of(d, floors)})"
                  for m, deps in graph.items() for d in deps
                  if d in GRAPH and _floor_of(d, floors) > _floor_of(m, floors))


def test_the_architecture_picture_matches_the_import_graph():
    floors = _floors()
    assert len(set(floors.values())) >= 8, floors
    unplaced = sorted(m for m in GRAPH if _floor_of(m, floors) is None)
    assert not unplaced, f"modules docs/architecture.md does not place: {unplaced}"
    up = _upward(GRAPH, floors)
    assert not up, "imports that go up a floor:\n" + "\n".join(up)


UPWARD_HIDDEN = """
from __future__ import annotations

from typing import TYPE_CHECKING

from skinjax import errors

if TYPE_CHECKING:
    from skinjax.sweeps.runner import Run


def f():
    from skinjax import cli

    return cli
"""


def test_an_upward_import_under_type_checking_or_inside_a_function_is_found(tmp_path):
    """A floor-1 module (``model``) with an upward import under ``TYPE_CHECKING`` and one inside a
    function: both are read, and both fail the floors' check."""
    path = tmp_path / "hidden.py"
    path.write_text(UPWARD_HIDDEN)
    deps = _imports(path)
    assert {"skinjax.errors", "skinjax.sweeps.runner", "skinjax.cli"} <= deps
    up = _upward({"skinjax.model.hidden": deps}, _floors())
    assert len(up) == 2, up
    assert any("-> skinjax.sweeps.runner " in u for u in up) and any("-> skinjax.cli " in u for u in up), up
