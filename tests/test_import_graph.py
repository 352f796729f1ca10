"""The package's layering, read from its source: no forbidden stage import, no import cycle.

Every ``import`` / ``from ... import`` of an ``endonav`` module anywhere in a
file counts (module level, inside functions, under ``TYPE_CHECKING``): a
function-local import is still a dependency.
"""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx
import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "endonav"

#: (importer stage, imported stage) pairs the layering forbids.
FORBIDDEN = {
    ("viewpoint", "planning"),
    ("robot", "viewpoint"),
    ("evaluation", "viewpoint"),
    ("evaluation", "exam"),
    ("access", "viewpoint"),
    ("access", "planning"),
    ("endoscope", "access"),
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(SRC).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """The endonav modules a file imports (``from pkg import name`` counts ``pkg.name`` when it is a module)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "endonav"}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module \
                and node.module.split(".")[0] == "endonav":
            out.add(node.module)
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                if (PACKAGE.parent / (sub.replace(".", "/") + ".py")).exists():
                    out.add(sub)
    return out


def import_graph() -> nx.DiGraph:
    """Directed graph module → module it imports, over every module of ``src/endonav``."""
    g = nx.DiGraph()
    for path in sorted(PACKAGE.rglob("*.py")):
        mod = _module_name(path)
        g.add_node(mod)
        for target in _imports(path):
            if target != mod:
                g.add_edge(mod, target)
    return g


def _stage(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _is_package_of(a: str, b: str) -> bool:
    """``a`` is a package ``__init__`` that re-exports ``b`` (one of its own modules)."""
    return b.startswith(a + ".")


def test_the_graph_sees_the_whole_package():
    g = import_graph()
    assert {"endonav.access.freespace", "endonav.viewpoint.select", "endonav.planning.planner",
            "endonav.exam.run"} <= set(g)
    # the reader finds imports inside functions too (the CLI stages import lazily)
    assert g.has_edge("endonav.cli.main", "endonav.errors")
    assert g.out_degree("endonav.viewpoint.select") >= 5


def test_no_forbidden_stage_import():
    bad = sorted(f"{a} -> {b}" for a, b in import_graph().edges if (_stage(a), _stage(b)) in FORBIDDEN)
    assert not bad, "forbidden imports:\n" + "\n".join(bad)


def test_no_import_cycle():
    g = import_graph()
    # A package's __init__ re-exporting its own modules is not a dependency of those modules on it.
    g.remove_edges_from([(a, b) for a, b in list(g.edges) if _is_package_of(a, b)])
    cycles = [sorted(c) for c in nx.strongly_connected_components(g) if len(c) > 1]
    assert not cycles, f"import cycles: {cycles}"


@pytest.mark.parametrize("source, expected", [
    ("from endonav.planning.planner import plan_to_pose\n", {"endonav.planning.planner"}),
    ("def f():\n    import endonav.viewpoint.select as s\n", {"endonav.viewpoint.select"}),
    ("import numpy\nfrom endonav import errors\n", {"endonav", "endonav.errors"}),
    ("from .x import y\n", set()),
])
def test_the_reader_finds_imports(tmp_path, source, expected):
    f = tmp_path / "m.py"
    f.write_text(source)
    assert _imports(f) == expected
