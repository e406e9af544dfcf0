r"""Reconstruction metrics as the paper defines them (Sec. IV-A): Chamfer-L1 from surface samples, volumetric IoU.

- :func:`chamfer_l1`: Chamfer-L1 between two meshes from ``n`` surface samples each way, nearest neighbours
  by KD-tree: ``accuracy`` (reconstruction to truth), ``completeness`` (truth to reconstruction), their mean.
- :func:`chamfer_to_reference`: the same against a reference whose samples and KD-tree are built once
  (:data:`KDTREE` settings) and reused by several reconstructions.
- :func:`occupancy_iou`: IoU of two occupancy labellings of the same points.
- :func:`tsdf_occupancy`: the raw TSDF's occupancy at points (observed and ``tsdf < 0``), the baseline the
  networks' occupancies are compared with.

Used by the evaluation, the training modules' validation and the mapper's run summary.
"""

from __future__ import annotations

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from objmap.fusion.sampling import tsdf_sample
from objmap.geometry.checks import check_shape

__all__ = ["KDTREE", "chamfer_l1", "chamfer_to_reference", "occupancy_iou", "tsdf_occupancy"]

#: KD-tree settings: sliding-midpoint splits with unshrunk cells. scipy's default (median splits, cells shrunk
#: to their points) was up to 13x slower here when most queries lie far from a compact set of points (the
#: ground truth's samples against a one-view TSDF patch: 18 s against 1.4 s for 100k x 100k), same results.
KDTREE = dict(balanced_tree=False, compact_nodes=False)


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


def chamfer_to_reference(
    mesh: trimesh.Trimesh, ref_points: np.ndarray, ref_tree: cKDTree, n: int = 100_000, seed: int = 0
) -> dict:
    """Chamfer-L1 of ``mesh`` against a reference given by its surface samples and their KD-tree.

    The same definitions as :func:`chamfer_l1` (``accuracy``: reconstruction to reference, ``completeness``:
    reference to reconstruction, ``chamfer_l1`` their mean) with ``n`` samples of ``mesh``; the reference's
    samples and tree are computed once by the caller (build it with ``cKDTree(points, **KDTREE)``: exact like
    any KD-tree, faster for far queries).

    Raises:
        ValueError: an empty ``mesh``.
    """
    if len(mesh.faces) == 0:
        raise ValueError("mesh: expected a non-empty mesh")
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    acc = float(ref_tree.query(pts)[0].mean())
    comp = float(cKDTree(pts, **KDTREE).query(ref_points)[0].mean())
    return {"accuracy": acc, "completeness": comp, "chamfer_l1": 0.5 * (acc + comp)}


def occupancy_iou(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    r"""Intersection over union of two occupancy labellings along the last dimension.

    Args:
        pred, gt: :math:`(*, N)` bool.

    Returns:
        :math:`(*)` float32, :math:`|p \cap g| / |p \cup g|`; 1 where both are empty (nothing to find, nothing
        found).
    """
    if pred.shape != gt.shape:
        raise ValueError(f"pred, gt: expected the same shape, got {tuple(pred.shape)} and {tuple(gt.shape)}")
    if pred.dtype != torch.bool or gt.dtype != torch.bool:
        raise TypeError(f"pred, gt: expected bool tensors, got {pred.dtype} and {gt.dtype}")
    inter = (pred & gt).sum(-1).float()
    union = (pred | gt).sum(-1).float()
    return torch.where(union > 0, inter / union.clamp_min(1.0), torch.ones_like(union))


def tsdf_occupancy(tsdf: torch.Tensor, weight: torch.Tensor, points: torch.Tensor, size: float) -> torch.Tensor:
    """The raw TSDF's occupancy at ``points`` :math:`(N, 3)`: observed (trilinear weight > 0) and trilinear
    ``tsdf < 0``; bool :math:`(N,)`."""
    check_shape(points, ["N", "3"], "points")
    t, w = tsdf_sample(tsdf.float(), weight.float(), points.float(), size)
    return (w > 0) & (t < 0)
