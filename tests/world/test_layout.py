"""The synthetic world lives in objmap.world: nothing imports its old objmap.data paths, which remain as thin
re-exports of the same objects (and ``python -m objmap.data.make_sequence`` still runs)."""

from __future__ import annotations

import ast
import importlib
import re
import subprocess
import sys
from pathlib import Path

import pytest

import objmap

PACKAGE = Path(objmap.__file__).parent
ROOT = Path(__file__).resolve().parents[2]

#: old module -> its new home
MOVED = {
    f"objmap.data.{name}": f"objmap.world.{name}"
    for name in (
        "shapes",
        "shapes.base",
        "shapes.chairs",
        "shapes.mesh_shape",
        "shapes.primitives",
        "furniture",
        "render",
        "room",
        "human",
        "sequence",
        "make_sequence",
        "analytic",
    )
}


def _file(module: str) -> Path:
    path = PACKAGE.parent.joinpath(*module.split("."))
    return path / "__init__.py" if path.is_dir() else path.with_suffix(".py")


SHIMS = {_file(old) for old in MOVED}


def _old_paths(names) -> list[str]:
    return sorted(n for n in names if any(n == old or n.startswith(old + ".") for old in MOVED))


def _public_names(module: str) -> set[str]:
    """``__all__`` and the public names defined at the top level of ``module``'s source."""
    tree = ast.parse(_file(module).read_text())
    names = set(getattr(importlib.import_module(module), "__all__", ()))
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            for target in node.targets if isinstance(node, ast.Assign) else [node.target]:
                if isinstance(target, ast.Name):
                    names.add(target.id)
    return {n for n in names if not n.startswith("_")}


def _sources() -> list[Path]:
    """The package's modules but the shims, and the repository's tests, scripts and entry points."""
    files = [p for p in PACKAGE.rglob("*.py") if p not in SHIMS]
    for folder in ("tests", "bench", "examples"):
        files += [p for p in (ROOT / folder).rglob("*.py") if p != Path(__file__).resolve()]
    return sorted(files + [p for p in (ROOT / "infer.py", ROOT / "train.py") if p.is_file()])


def test_nothing_imports_the_old_paths(imported_modules):
    offenders = []
    for path in _sources():
        bad = _old_paths(imported_modules(path))
        if bad:
            offenders.append(f"{path.relative_to(ROOT)}: {', '.join(bad)}")
    assert not offenders, "imports of the old objmap.data paths (use objmap.world):\n" + "\n".join(offenders)


def test_no_config_targets_the_old_paths():
    """Hydra ``_target_`` s (conf/, examples/) name the new modules."""
    old = re.compile(r"_target_:\s*(objmap\.data\.\S+)")
    offenders = []
    for folder in ("conf", "examples"):
        for path in sorted((ROOT / folder).rglob("*.yaml")):
            bad = _old_paths(old.findall(path.read_text()))
            if bad:
                offenders.append(f"{path.relative_to(ROOT)}: {', '.join(bad)}")
    assert not offenders, "config targets of the old paths:\n" + "\n".join(offenders)


@pytest.mark.parametrize("old", sorted(MOVED))
def test_the_shims_are_thin(old):
    """An old path holds imports and ``__all__`` only (and make_sequence's ``__main__`` guard)."""
    tree = ast.parse(_file(old).read_text())
    for node in tree.body[1:]:  # after the docstring
        assert isinstance(node, (ast.Import, ast.ImportFrom, ast.Assign, ast.If)), f"{old}: {ast.dump(node)[:80]}"


@pytest.mark.parametrize("old", sorted(MOVED))
def test_the_old_names_are_the_new_objects(old):
    module, new = importlib.import_module(old), importlib.import_module(MOVED[old])
    names = _public_names(MOVED[old])
    assert names, MOVED[old]
    missing = sorted(n for n in names if not hasattr(module, n))
    assert not missing, f"{old} lacks {missing}"
    for name in names:
        assert getattr(module, name) is getattr(new, name), f"{old}.{name} is not {MOVED[old]}'s"
    assert set(getattr(new, "__all__", ())) <= set(module.__all__), f"{old}.__all__ lacks names of {MOVED[old]}'s"


def test_the_old_command_still_runs():
    r = subprocess.run([sys.executable, "-m", "objmap.data.make_sequence", "--help"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("usage: python -m objmap.world.make_sequence out=DIR preset=")
    r = subprocess.run(
        [sys.executable, "-m", "objmap.data.make_sequence", "out=x", "preset=kitchen"], capture_output=True, text=True
    )
    assert r.returncode == 2 and "unknown preset" in r.stderr, r.stderr
