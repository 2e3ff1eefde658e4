"""The house's layers: no import runs from a lower layer to a higher one, no cycle,
and the package installs under the one name ``starsmear``.

Layers, bottom up: core < catalog < sim < extract < pipeline < experiments < cli.
Inside sim, the geometry (attitude, camera, sensor, wcs) sits below the rest.
Every ``import`` statement is read with ``ast`` -- module level and inside
functions (a lazy import is still an edge).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ["core", "catalog", "sim", "extract", "pipeline", "experiments", "cli"]
GEOMETRY = {"attitude", "camera", "sensor", "wcs"}


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in LAYERS:
        for f in (ROOT / pkg).rglob("*.py"):
            rel = f.relative_to(ROOT).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            mods["starsmear." + ".".join(parts)] = f
    return mods


def _package_of(path: Path) -> list[str]:
    """The package a file's relative imports start from, e.g. ['starsmear', 'sim']."""
    try:
        rel = path.resolve().relative_to(ROOT)
    except ValueError:  # a sample file outside the package: as if in starsmear.sim
        return ["starsmear", "sim"]
    return ["starsmear", *rel.parts[:-1]]


def _imports(path: Path) -> set[str]:
    """Absolute names of everything a file imports (relative imports resolved)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = _package_of(path)[:len(_package_of(path)) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            out.add(module)
            out.update(f"{module}.{a.name}" for a in node.names)
    return {m for m in out if m == "starsmear" or m.startswith("starsmear.")}


def _layer(mod: str) -> int:
    return LAYERS.index(mod.split(".")[1]) if mod.count(".") else len(LAYERS)


def _edges():
    mods = _modules()
    for mod, path in sorted(mods.items()):
        for target in sorted(_imports(path)):
            # "from starsmear.sim import camera" names a module; keep real modules only
            if target in mods or target == "starsmear":
                yield mod, target


def test_no_import_runs_down_the_layers():
    back = [(a, b) for a, b in _edges() if _layer(b) > _layer(a)]
    assert not back, "imports from a lower layer to a higher one:\n" + "\n".join(
        f"  {a} -> {b}" for a, b in back)


def test_generic_top_level_names_are_not_imported():
    bad = []
    for mod, path in _modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module] if isinstance(node, ast.ImportFrom) and node.level == 0
                     and node.module else [])
            bad += [(mod, n) for n in names if n.split(".")[0] in LAYERS]
    assert not bad, bad


def test_geometry_is_below_the_rest_of_sim():
    up = [(a, b) for a, b in _edges()
          if a.startswith("starsmear.sim.") and a.split(".")[2] in GEOMETRY
          and b.startswith("starsmear.sim.") and b.split(".")[2] not in GEOMETRY]
    assert not up, up


def test_no_import_cycle():
    graph: dict[str, set[str]] = {}
    for a, b in _edges():
        graph.setdefault(a, set()).add(b)
    state: dict[str, int] = {}
    cycle: list[str] = []

    def visit(node: str, stack: list[str]) -> bool:
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                cycle.extend(stack[stack.index(nxt):] + [nxt] if nxt in stack else [node, nxt])
                return True
            if state.get(nxt) is None and visit(nxt, stack + [nxt]):
                return True
        state[node] = 2
        return False

    for n in sorted(graph):
        if state.get(n) is None and visit(n, [n]):
            break
    assert not cycle, " -> ".join(cycle)


def test_the_layer_test_sees_a_back_edge(tmp_path):
    # the checker itself can fail: an upward import in a sample file is reported, absolute
    # or relative (a sample outside the package counts as a module of starsmear.sim)
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from starsmear.cli.main import main\n    from ..pipeline import stages\n")
    assert {"starsmear.cli.main", "starsmear.pipeline.stages"} <= _imports(f)
    assert _layer("starsmear.cli.main") > _layer("starsmear.sim.scene")
    assert _layer("starsmear.pipeline.stages") > _layer("starsmear.sim.scene")


@pytest.mark.parametrize("code, ok", [
    ("import starsmear, starsmear.sim.render, starsmear.cli.main; starsmear.Sensor", True),
    ("import sim", False), ("import experiments", False), ("import catalog", False),
    ("import extract", False),
])
def test_one_import_name_outside_the_repository(tmp_path, code, ok):
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert (r.returncode == 0) == ok, r.stderr


def test_import_starsmear_loads_nothing_heavy(tmp_path):
    code = ("import sys, starsmear; heavy = [m for m in ('numpy', 'numba', 'astropy', "
            "'starsmear.sim.render') if m in sys.modules]; print(heavy)")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert r.stdout.strip() == "[]", r.stdout + r.stderr


def test_public_api_names_resolve_and_are_documented():
    import starsmear

    for name in starsmear.__all__:
        obj = getattr(starsmear, name)
        if callable(obj):
            assert obj.__doc__, f"starsmear.{name} has no docstring"
