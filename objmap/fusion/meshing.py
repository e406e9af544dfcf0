r"""The mesh of a TSDF volume: marching cubes of its observed zero level (conventions in :mod:`objmap.fusion.tsdf`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn.functional as F

from objmap.geometry.checks import check_shape

if TYPE_CHECKING:
    import trimesh

__all__ = ["tsdf_extract_mesh"]


def tsdf_extract_mesh(
    tsdf: torch.Tensor, weight: torch.Tensor, size: float, color: torch.Tensor | None = None
) -> trimesh.Trimesh:
    """Marching cubes of the zero level, over the cubes whose eight corner voxels are all observed.

    Runs :func:`objmap.geometry.meshing.marching_cubes` on the whole grid (in voxel index units), then drops
    every face that lies in a cube with an unobserved corner (weight 0), as Open3D does: no skirts along the
    border of the observed region.

    Args:
        tsdf: :math:`(R, R, R)` normalised TSDF.
        weight: :math:`(R, R, R)` weights.
        size: side of the volume cube.
        color: :math:`(R, R, R, 3)` voxel colours; when given, vertices get them interpolated (uint8 RGBA).

    Returns:
        A ``trimesh.Trimesh`` in the volume frame (volume units), outward normals (towards positive tsdf).
        An empty ``Trimesh`` (no vertices, no faces) when no observed cube crosses the zero level.
    """
    import trimesh

    from objmap.geometry.meshing import marching_cubes

    check_shape(tsdf, ["R", "R", "R"], "tsdf")
    R = tsdf.shape[0]
    vs = size / R
    t = tsdf.detach().cpu().numpy().astype(np.float32)
    seen = weight.detach().cpu().numpy() > 0
    cube_ok = np.ones((R - 1,) * 3, dtype=bool)
    for a in (0, 1):
        for b in (0, 1):
            for c in (0, 1):
                cube_ok &= seen[a : R - 1 + a, b : R - 1 + b, c : R - 1 + c]
    vol = np.where(seen, t, np.float32(1.0))
    if R < 2 or not cube_ok.any():
        return trimesh.Trimesh()
    mesh = marching_cubes(vol, level=0.0, gradient_direction="descent")
    if len(mesh.faces) == 0:  # no zero crossing
        return mesh
    # back to float32, skimage's vertex type (exact), so the cube test and the scaling round as they always have
    verts, faces = mesh.vertices.astype(np.float32), mesh.faces
    cube = np.floor(verts[faces].mean(1)).astype(np.int64).clip(0, R - 2)
    faces = faces[cube_ok[cube[:, 0], cube[:, 1], cube[:, 2]]]
    if len(faces) == 0:
        return trimesh.Trimesh()
    used, faces = np.unique(faces, return_inverse=True)
    faces = faces.reshape(-1, 3)
    verts = verts[used] * vs + (-size / 2 + vs / 2)
    colors = None
    if color is not None:
        check_shape(color, [R, R, R, 3], "color")
        pts = torch.as_tensor(verts, dtype=color.dtype, device=color.device)
        grid = (pts * (2.0 / size)).flip(-1).view(1, -1, 1, 1, 3)
        rgb = (
            F.grid_sample(
                color.detach().permute(3, 0, 1, 2)[None],
                grid,
                mode="bilinear",
                padding_mode="border",
                align_corners=False,
            )
            .view(3, -1)
            .T
        )
        colors = (rgb.clamp(0, 1) * 255).round().to(torch.uint8).cpu().numpy()
        colors = np.concatenate([colors, np.full((len(colors), 1), 255, np.uint8)], 1)
    return trimesh.Trimesh(vertices=verts, faces=faces, vertex_colors=colors, process=False)
