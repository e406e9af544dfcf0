"""Reconstruction metrics as the paper defines them (Sec. IV-A): Chamfer-L1 from surface samples."""

from __future__ import annotations

import trimesh
from scipy.spatial import cKDTree

__all__ = ["chamfer_l1"]


def chamfer_l1(a: trimesh.Trimesh, b: trimesh.Trimesh, n: int = 100_000, seed: int = 0) -> dict:
    """Chamfer-L1 between two meshes from ``n`` surface samples each way (KD-tree nearest neighbours).

    Returns ``accuracy`` (mean distance from ``a`` to ``b``), ``completeness`` (``b`` to ``a``) and their mean
    ``chamfer_l1``, in the meshes' units.
    """
    if len(a.faces) == 0 or len(b.faces) == 0:
        raise ValueError("chamfer_l1: expected two non-empty meshes")
    pa, _ = trimesh.sample.sample_surface(a, n, seed=seed)
    pb, _ = trimesh.sample.sample_surface(b, n, seed=seed + 1)
    acc = float(cKDTree(pb).query(pa)[0].mean())
    comp = float(cKDTree(pa).query(pb)[0].mean())
    return {"accuracy": acc, "completeness": comp, "chamfer_l1": 0.5 * (acc + comp)}
