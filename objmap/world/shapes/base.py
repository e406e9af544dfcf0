r"""The :class:`Shape` interface shared by procedural shapes and shapes read from mesh files.

A shape lives in its *canonical frame* (see :mod:`objmap.world.shapes`): y up, front towards +z, bounding box
centred at the origin with diagonal 1. It answers

- ``sdf(points)``: signed distance :math:`(N,)` of points :math:`(N, 3)`, negative inside, in canonical units;
- ``occupancy(points)``: ``sdf < 0`` as a bool :math:`(N,)`;
- ``mesh``: a watertight ``trimesh.Trimesh`` of the surface, built lazily and cached;
- ``face_part`` / ``part_names``: a part index per mesh face, for renderers that colour parts;
- ``sample_surface(n, seed)``: points on the surface and their unit outward normals.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable

import numpy as np
import torch
import trimesh

from objmap.geometry.meshing import marching_cubes

__all__ = ["Shape", "mesh_from_sdf"]


class Shape(ABC):
    """A solid in the canonical frame with an SDF, an occupancy, a watertight mesh and surface samples."""

    #: Name of each part index used by :attr:`face_part`.
    part_names: tuple[str, ...] = ("object",)

    @abstractmethod
    def sdf(self, points: torch.Tensor) -> torch.Tensor:
        r"""Signed distance :math:`(N,)` of ``points`` :math:`(N, 3)` (canonical frame), negative inside."""

    def occupancy(self, points: torch.Tensor) -> torch.Tensor:
        r"""Whether each of ``points`` :math:`(N, 3)` is inside, bool :math:`(N,)`."""
        return self.sdf(points) < 0

    @property
    @abstractmethod
    def mesh(self) -> trimesh.Trimesh:
        """A watertight triangle mesh of the surface (canonical frame), built on first use and cached."""

    @property
    def face_part(self) -> np.ndarray:
        """Part index :math:`(F,)` ``int64`` of each face of :attr:`mesh`, into :attr:`part_names`."""
        return np.zeros(len(self.mesh.faces), dtype=np.int64)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds ``(lo, hi)`` of the shape, each :math:`(3,)`."""
        lo, hi = self.mesh.bounds
        return np.asarray(lo), np.asarray(hi)

    def sample_surface(
        self, n: int, seed: int = 0, dtype: torch.dtype = torch.float32
    ) -> tuple[torch.Tensor, torch.Tensor]:
        r"""``n`` points uniformly (by area) on the surface and their unit outward normals, each :math:`(n, 3)`.

        The default samples :attr:`mesh` (face normals); procedural shapes refine the samples onto the exact
        surface.
        """
        points, normals, _ = _sample_mesh(self.mesh, n, seed)
        return torch.as_tensor(points, dtype=dtype), torch.as_tensor(normals, dtype=dtype)


def _sample_mesh(mesh: trimesh.Trimesh, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    points, face = trimesh.sample.sample_surface(mesh, int(n), seed=seed)
    return np.asarray(points), np.asarray(mesh.face_normals[face]), np.asarray(face)


@torch.no_grad()
def mesh_from_sdf(
    sdf_fn: Callable[[torch.Tensor], torch.Tensor],
    lo: np.ndarray,
    hi: np.ndarray,
    voxel: float,
    block: int = 4,
    pad: int = 2,
) -> trimesh.Trimesh:
    r"""A watertight mesh of the zero level set of a 1-Lipschitz SDF by marching cubes, evaluated sparsely.

    The grid has spacing ``voxel`` over ``[lo, hi]`` padded by ``pad`` voxels on every side (so the surface
    never touches the border and the mesh is closed). The SDF is first evaluated at the centres of blocks of
    ``block``:sup:`3` grid points; a block whose centre is farther from the surface than its half diagonal
    plus one voxel cannot hold a zero crossing (the SDF is 1-Lipschitz), so its points get the centre's value;
    only the other blocks are evaluated point by point. Grid values of exactly 0 count as outside.

    Args:
        sdf_fn: points :math:`(N, 3)` float64 to SDF :math:`(N,)`.
        lo, hi: bounds of the shape :math:`(3,)`.
        voxel: grid spacing.
    """
    lo = np.asarray(lo, dtype=np.float64) - pad * voxel
    hi = np.asarray(hi, dtype=np.float64) + pad * voxel
    n = np.ceil((hi - lo) / voxel).astype(int) + 1
    nb = -(-n // block)  # blocks per axis
    # Block centres (in grid index units) and their SDF.
    bi = [np.arange(nb[a]) * block + 0.5 * (block - 1) for a in range(3)]
    bc = np.stack(np.meshgrid(*bi, indexing="ij"), -1).reshape(-1, 3)
    d_block = sdf_fn(torch.as_tensor(lo + bc * voxel)).numpy()
    near = np.abs(d_block) <= voxel * (0.5 * np.sqrt(3) * (block - 1) + 1.0) + 1e-9
    vol = np.repeat(np.repeat(np.repeat(d_block.reshape(nb), block, 0), block, 1), block, 2)
    if near.any():
        offs = np.stack(np.meshgrid(*[np.arange(block)] * 3, indexing="ij"), -1).reshape(-1, 3)
        corners = np.stack(np.unravel_index(np.flatnonzero(near), nb), -1) * block
        idx = (corners[:, None, :] + offs[None]).reshape(-1, 3)
        vals = sdf_fn(torch.as_tensor(lo + idx * voxel)).numpy()
        vol[idx[:, 0], idx[:, 1], idx[:, 2]] = vals
    vol = vol[: n[0], : n[1], : n[2]]
    vol[vol == 0] = 1e-12
    mesh = marching_cubes(vol, level=0.0, spacing=voxel, gradient_direction="descent")
    verts, faces = mesh.vertices, mesh.faces
    return trimesh.Trimesh(verts + lo, faces[:, ::-1] if _inward(verts, faces) else faces, process=False)


def _inward(verts: np.ndarray, faces: np.ndarray) -> bool:
    """Whether marching cubes wound the faces inward (negative signed volume)."""
    v = verts[faces]
    vol = np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum()
    return bool(vol < 0)
