r"""Instance masks of object models seen from a camera, by ray casting their canonical meshes.

The mapper renders the masks of its objects twice a frame (for data association at the predicted poses, and
to verify each refined pose), so this caster avoids what a general scene renderer does per call: the
acceleration structure of each mesh is built once, in the mesh's canonical frame, and reused while the mesh
is unchanged; the camera rays are taken into each object's canonical frame (the inverse of its Sim(3))
instead of the mesh into the camera's; and only the pixels inside the projection of the object's canonical
cube are cast. Occlusions between the objects are resolved with a depth buffer.

A ray :math:`x(t) = t\,d` of the camera (``d`` with unit z, so ``t`` is the z-depth) becomes
:math:`A x(t) = o_c + t\,d_c` in the canonical frame (``A`` the camera-to-canonical Sim(3)), with the same
``t``; the hit parameter is recomputed in float64 on the hit triangle's plane
(:func:`objmap.geometry.mesh_raycast.ray_plane_hit`).
"""

from __future__ import annotations

from typing import Hashable, Sequence

import numpy as np
import torch
import trimesh

from objmap.geometry.camera import pixel_directions, pixel_grid
from objmap.geometry.mesh_raycast import MeshRayCaster, ray_plane_hit

__all__ = ["MaskCaster"]


class MaskCaster:
    """Casts instance masks of canonical meshes; keeps one acceleration structure per mesh ``key``.

    Args:
        half_extent: half side of the canonical cube that bounds every mesh (its projection bounds the rays).
    """

    def __init__(self, half_extent: float = 0.55) -> None:
        self.half_extent = float(half_extent)
        self._casters: dict[Hashable, tuple[trimesh.Trimesh, MeshRayCaster]] = {}

    def _caster(self, key: Hashable, mesh: trimesh.Trimesh) -> MeshRayCaster:
        # the entry keeps the mesh itself: compared by identity, never by id(), whose value a new mesh may
        # reuse once the old one is freed (a long run re-meshes its objects hundreds of times)
        entry = self._casters.get(key)
        if entry is None or entry[0] is not mesh:
            V, F = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
            entry = (mesh, MeshRayCaster(V, F, np.zeros(3)))
            self._casters[key] = entry
        return entry[1]

    def forget(self, key: Hashable) -> None:
        """Drop the structure kept for ``key``."""
        self._casters.pop(key, None)

    def _pixel_box(self, A_inv: np.ndarray, K: np.ndarray, H: int, W: int) -> tuple[int, int, int, int] | None:
        """Pixel rows/columns ``(v0, v1, u0, u1)`` (inclusive) covering the projected canonical cube."""
        h = self.half_extent
        c = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)])
        p = c @ A_inv[:3, :3].T + A_inv[:3, 3]  # corners in the camera frame
        if (p[:, 2] <= 1e-6).all():
            return None
        if (p[:, 2] <= 1e-6).any():
            return 0, H - 1, 0, W - 1  # the cube straddles the camera plane: cast the whole image
        uv = p[:, :2] / p[:, 2:3] * np.array([K[0, 0], K[1, 1]]) + np.array([K[0, 2], K[1, 2]])
        u0, v0 = np.floor(uv.min(0)).astype(int)
        u1, v1 = np.ceil(uv.max(0)).astype(int)
        u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, W - 1), min(v1, H - 1)
        if u0 > u1 or v0 > v1:
            return None
        return v0, v1, u0, u1

    def masks(
        self,
        items: Sequence[tuple[Hashable, trimesh.Trimesh | None, torch.Tensor | np.ndarray]],
        K: torch.Tensor | np.ndarray,
        H: int,
        W: int,
    ) -> torch.Tensor:
        """Instance masks :math:`(M, H, W)` bool of ``items``, each ``(key, canonical mesh or None, A)`` with
        ``A`` :math:`(4, 4)` its camera-to-canonical Sim(3); a pixel belongs to the nearest mesh it sees."""
        return self.masks_and_depth(items, K, H, W)[0]

    def masks_and_depth(
        self,
        items: Sequence[tuple[Hashable, trimesh.Trimesh | None, torch.Tensor | np.ndarray]],
        K: torch.Tensor | np.ndarray,
        H: int,
        W: int,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`masks` and the depth of the nearest surface at each pixel :math:`(H, W)` (camera z,
        metres; inf where no mesh is hit): the ray parameter along a direction of unit camera z."""
        Kn = np.asarray(K.detach().cpu() if isinstance(K, torch.Tensor) else K, np.float64)
        K64 = torch.from_numpy(Kn)
        zbuf = np.full((H, W), np.inf)
        label = np.full((H, W), -1, np.int64)
        for i, (key, mesh, A) in enumerate(items):
            if mesh is None or len(mesh.faces) == 0:
                continue
            A = np.asarray(A.detach().cpu() if isinstance(A, torch.Tensor) else A, np.float64)
            box = self._pixel_box(np.linalg.inv(A), Kn, H, W)
            if box is None:
                continue
            v0, v1, u0, u1 = box
            box_grid = pixel_grid(v1 - v0 + 1, u1 - u0 + 1, dtype=torch.float64)
            uv = (box_grid + torch.tensor([u0, v0], dtype=torch.float64)).reshape(-1, 2)  # the box's pixels
            d = pixel_directions(uv, K64).numpy()  # unit z
            uu, vv = uv.numpy().astype(np.int64).T
            o_c = A[:3, 3]
            d_c = d @ A[:3, :3].T
            caster = self._caster(key, mesh)
            tri = caster.first(np.broadcast_to(o_c, d_c.shape), d_c)
            hit = np.nonzero(tri >= 0)[0]
            if len(hit) == 0:
                continue
            t, _ = ray_plane_hit(caster.V[caster.F[tri[hit]]], np.broadcast_to(o_c, (len(hit), 3)), d_c[hit])
            ok = t > 0
            hv, hu, t = vv[hit][ok], uu[hit][ok], t[ok]
            nearer = t < zbuf[hv, hu]
            zbuf[hv[nearer], hu[nearer]] = t[nearer]
            label[hv[nearer], hu[nearer]] = i
        lab = torch.as_tensor(label)
        masks = torch.stack([lab == i for i in range(len(items))]) if items else torch.zeros(0, H, W, dtype=torch.bool)
        return masks, torch.as_tensor(zbuf)
