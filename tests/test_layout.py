"""The package layout holds: every module imports, no import cycle, the bench package is imported by
nobody outside it, the protocol imports neither Zenoh nor Rerun, the store no world, the PNG figure no
Rerun.

The import graph is read from the source (every ``import`` statement, those inside functions too, since
a lazy import is still a dependency): an edge A -> B for each project module B that A names.
"""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("misc_agent", "misc_mapstore", "misc_world")


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _imports(path: Path) -> set[str]:
    """Every module name an import statement of this file names (project or not)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names |= {f"{node.module}.{a.name}" for a in node.names}
    return names


def _graph() -> dict[str, set[str]]:
    """Project module -> the project modules it imports (``from pkg import mod`` names ``pkg.mod``)."""
    graph = {}
    for mod, path in MODULES.items():
        deps = set()
        for name in _imports(path):
            if name in MODULES:
                deps.add(name)
            elif name.rpartition(".")[0] in MODULES and name.split(".")[0] in PACKAGES:
                deps.add(name.rpartition(".")[0])  # from module import name
        deps.discard(mod)
        graph[mod] = deps
    return graph


GRAPH = _graph()


def _external(mod: str) -> set[str]:
    """Top-level names of the non-project modules ``mod`` imports, directly or through project modules."""
    seen, todo, out = set(), [mod], set()
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        todo += GRAPH[m]
        out |= {n.split(".")[0] for n in _imports(MODULES[m]) if n.split(".")[0] not in PACKAGES}
    return out


@pytest.mark.parametrize("mod", sorted(MODULES))
def test_every_module_imports(mod):
    importlib.import_module(mod)


def test_no_import_cycle():
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        path.append(m)
        for d in sorted(GRAPH[m]):
            if state.get(d) == 1:
                cycle = path[path.index(d):] + [d]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if d not in state:
                visit(d)
        path.pop()
        state[m] = 2

    for m in sorted(GRAPH):
        if m not in state:
            visit(m)


def test_nothing_outside_bench_imports_bench():
    bad = [(m, d) for m, deps in GRAPH.items() for d in deps
           if d.startswith("misc_world.bench") and not m.startswith("misc_world.bench")]
    assert not bad, bad


# misc_world's folders from the ground up: each imports only folders below it (bench, ros2 and launch
# may use any of them)
WORLD_LAYERS = ("floorplan", "engines", "core", "viz", "node")


@pytest.mark.parametrize("i", range(len(WORLD_LAYERS)))
def test_world_folders_import_only_those_below(i):
    here = f"misc_world.{WORLD_LAYERS[i]}"
    above = [f"misc_world.{x}" for x in (*WORLD_LAYERS[i + 1:], "launch", "bench", "ros2")]
    if WORLD_LAYERS[i] == "node":
        above.remove("misc_world.ros2")  # misc-world --mcap starts the ROS 2 recorder beside the world
    bad = [(m, d) for m, deps in GRAPH.items() if m.startswith(here) for d in deps
           if any(d == a or d.startswith(a + ".") for a in above)]
    assert not bad, bad


def test_store_and_protocol_import_no_world():
    bad = [(m, d) for m, deps in GRAPH.items() if m.startswith("misc_mapstore")
           for d in deps if not d.startswith("misc_mapstore")]
    assert not bad, bad


@pytest.mark.parametrize("mod", sorted(m for m in MODULES if m.startswith("misc_mapstore.protocol")))
def test_protocol_imports_neither_zenoh_nor_rerun(mod):
    assert not _external(mod) & {"zenoh", "rerun"}


def test_figure_and_palette_need_no_rerun():
    for mod in ("misc_world.viz.figure", "misc_mapstore.viz.palette", "misc_mapstore.viz.options"):
        assert "rerun" not in _external(mod), mod


def test_protocol_loads_without_zenoh_or_rerun():
    """The same, as Python sees it: importing the whole protocol loads neither package."""
    mods = sorted(m for m in MODULES if m.startswith("misc_mapstore.protocol"))
    code = "import sys\n" + "".join(f"import {m}\n" for m in mods) + \
        "assert not {'zenoh', 'rerun'} & set(sys.modules), sorted({'zenoh', 'rerun'} & set(sys.modules))\n"
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
