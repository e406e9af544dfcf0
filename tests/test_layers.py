"""The package's layers, read from the source: which of objmap's modules import which (every ``import`` and
``from ... import`` statement, at module level and inside functions alike), checked against the layering the
project documents (../shared/STYLE.md, the README's Layout): no import cycle, evaluation a leaf, Lightning only in
training, geometry at the bottom, the synthetic world below the training caches that are built from it."""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

import objmap

PACKAGE = Path(objmap.__file__).parent

# The one import that runs against the layering, on purpose: the segmentation registry imports the package to
# register the backends that ship with it (``available_segmenters``), inside a function, after every module
# has loaded.
REGISTRY = {("objmap.segmentation.base", "objmap.segmentation")}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _graph() -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    """``(ours, external)``: per module, the objmap modules it imports and the top-level names of the others."""
    files = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    ours: dict[str, set[str]] = defaultdict(set)
    external: dict[str, set[str]] = defaultdict(set)
    for name, path in files.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([node.module] if node.module else []))
                # ``from pkg import mod`` imports the module pkg.mod; ``from mod import name``, mod itself
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names]
            else:
                continue
            for t in targets:
                if t.split(".")[0] != "objmap":
                    external[name].add(t.split(".")[0])
                    continue
                while t not in files:  # ``import objmap.a.b.c`` where c is a name: the module that holds it
                    t = t.rpartition(".")[0]
                if t != name:
                    ours[name].add(t)
    return ours, external


OURS, EXTERNAL = _graph()


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return found


def _importers(prefix: str) -> set[str]:
    return {a for a, bs in OURS.items() if any(b == prefix or b.startswith(prefix + ".") for b in bs)}


def _inside(module: str, *packages: str) -> bool:
    return any(module == p or module.startswith(p + ".") for p in packages)


def test_the_graph_is_read():
    """The reader finds the imports it must (a broken reader would make every other test here pass)."""
    assert "objmap.geometry.camera" in OURS["objmap.fusion.tsdf"]
    assert "objmap.eval.completion" in OURS["objmap.bench.reconstruction"]
    assert "objmap.pipeline.mapper" in OURS["objmap.pipeline.run"]
    assert "torch" in EXTERNAL["objmap.geometry.camera"] and "lightning" in EXTERNAL["objmap.training.base"]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_cycle():
    edges = {a: {b for b in bs if (a, b) not in REGISTRY} for a, bs in OURS.items()}
    assert _cycles(edges) == []
    for a, b in REGISTRY:  # the exception is still needed (and still the only one)
        assert b in OURS[a]


def test_evaluation_is_a_leaf():
    """Nothing of the method (training, the mapper, tracking, ...) imports ``objmap.eval``: only the
    benchmarks, which are evaluations themselves."""
    outside = {m for m in _importers("objmap.eval") if not _inside(m, "objmap.eval", "objmap.bench")}
    assert outside == set()


def test_lightning_only_in_training():
    users = {m for m, ext in EXTERNAL.items() if {"lightning", "pytorch_lightning"} & ext}
    assert users and all(_inside(m, "objmap.training") for m in users)


def test_geometry_imports_nothing_of_ours_above_it():
    for m, bs in OURS.items():
        if _inside(m, "objmap.geometry"):
            assert all(_inside(b, "objmap.geometry") for b in bs), (m, bs)


@pytest.mark.parametrize(
    "lower, upper",
    [
        ("objmap.world", "objmap.data.prepare"),  # the training caches are built from the synthetic world
        ("objmap.world", "objmap.pipeline"),
        ("objmap.world", "objmap.training"),
        ("objmap.data", "objmap.pipeline"),
        ("objmap.fusion", "objmap.tracking"),
        ("objmap.networks", "objmap.tracking"),
        ("objmap.tracking", "objmap.pipeline"),
        ("objmap.pipeline", "objmap.training"),
    ],
)
def test_no_arrow_back_up(lower, upper):
    back = {(m, b) for m, bs in OURS.items() if _inside(m, lower) for b in bs if _inside(b, upper)}
    assert back == set()
