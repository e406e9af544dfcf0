"""Evaluation is a leaf: nothing outside objmap.eval imports it; its old names still import, from their new homes."""

from __future__ import annotations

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


def _offenders(imported_modules, leaf: str, allowed: tuple[str, ...]) -> list[str]:
    """Modules of the package outside ``allowed`` (top-level folders) that import ``objmap.<leaf>``."""
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE)
        if rel.parts[0] in allowed:
            continue
        name = f"objmap.{leaf}"
        bad = sorted(m for m in imported_modules(path) if m == name or m.startswith(name + "."))
        if bad:
            out.append(f"objmap/{rel}: {', '.join(bad)}")
    return out


def test_nothing_outside_eval_imports_eval(imported_modules):
    # the benchmarks (objmap.bench) sit above the evaluation: they measure with it
    offenders = _offenders(imported_modules, "eval", ("eval", "bench"))
    assert not offenders, "imports of objmap.eval outside it:\n" + "\n".join(offenders)


def test_nothing_imports_the_benchmarks(imported_modules):
    offenders = _offenders(imported_modules, "bench", ("bench",))
    assert not offenders, "imports of objmap.bench outside it:\n" + "\n".join(offenders)


@pytest.mark.parametrize("old", sorted(MOVED))
def test_the_old_names_are_the_new_objects(old):
    module = importlib.import_module(old)
    for name, new in MOVED[old].items():
        assert name in module.__all__, f"{old}.__all__ lacks {name}"
        assert getattr(module, name) is getattr(importlib.import_module(new), name), f"{old}.{name} is not {new}'s"
