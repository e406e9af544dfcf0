"""Evaluation is a leaf: nothing outside objmap.eval imports it; its old names still import, from their new homes."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

import objmap

PACKAGE = Path(objmap.__file__).parent

#: old module -> new module of each moved name
MOVED = {
    "objmap.eval.metrics": {"chamfer_l1": "objmap.metrics.surface"},
    "objmap.eval.completion": {
        "KDTREE": "objmap.metrics.surface",
        "chamfer_to_reference": "objmap.metrics.surface",
        "occupancy_iou": "objmap.metrics.surface",
        "tsdf_occupancy": "objmap.metrics.surface",
        "occupancy_grid": "objmap.geometry.meshing",
        "occupancy_mesh": "objmap.geometry.meshing",
    },
    "objmap.eval.deepsdf": {
        name: "objmap.networks.latent"
        for name in ("clamped_l1", "fit_latent", "fit_latent_partial", "sdf_grid", "sdf_mesh")
    },
    "objmap.eval.trajectory": {
        name: "objmap.metrics.trajectory"
        for name in ("ate", "rpe", "object_metrics", "align_first", "rotation_angle_deg", "as_trajectory")
    },
}


def _imported_modules(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
    return names


def test_nothing_outside_eval_imports_eval():
    offenders = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE)
        if rel.parts[0] == "eval":
            continue
        bad = sorted(m for m in _imported_modules(path) if m == "objmap.eval" or m.startswith("objmap.eval."))
        if bad:
            offenders.append(f"objmap/{rel}: {', '.join(bad)}")
    assert not offenders, "imports of objmap.eval outside it:\n" + "\n".join(offenders)


@pytest.mark.parametrize("old", sorted(MOVED))
def test_the_old_names_are_the_new_objects(old):
    module = importlib.import_module(old)
    for name, new in MOVED[old].items():
        assert name in module.__all__, f"{old}.__all__ lacks {name}"
        assert getattr(module, name) is getattr(importlib.import_module(new), name), f"{old}.{name} is not {new}'s"
