r"""Ray casting against a triangle mesh: first-hit and occlusion queries, with the hit recomputed in float64.

One caster serves both the synthetic renderer (:func:`objmap.world.render.render`, one ray per pixel through
the frame's whole scene) and the mapper's instance masks (:class:`objmap.tracking.masks.MaskCaster`, one
caster per object model in its canonical frame). Embree (via ``embreex``, the library
``trimesh.ray.ray_pyembree`` wraps, used directly for its occlusion query) picks the triangle where it is
installed, else trimesh's numpy ray caster does. Embree's scene is float32, so only triangle ids (and for
occlusion rays a yes/no) are taken from it; the hit parameter is recomputed in float64 as the intersection of
the ray :math:`o + t\,d` with the hit triangle's plane (:func:`ray_plane_hit`), so it is exact up to the
mesh's own faceting.

Imported on its own (it needs trimesh), like :mod:`objmap.geometry.meshing`.
"""

from __future__ import annotations

import warnings

import numpy as np
import trimesh

__all__ = ["MeshRayCaster", "ray_plane_hit"]


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", a, b)


def ray_plane_hit(tri_vertices: np.ndarray, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r"""Ray parameter ``t`` with :math:`o + t\,d` on each triangle's plane, and the unnormalised face normal.

    Args:
        tri_vertices: :math:`(N, 3, 3)` the three vertices of each ray's triangle.
        origins: :math:`(N, 3)` ray origins (or broadcastable to it).
        dirs: :math:`(N, 3)` ray directions (not necessarily unit: ``t`` is in units of ``|d|``).

    Returns:
        ``t`` :math:`(N,)` float64, ``-1`` where the ray is parallel to the plane, and the normal
        :math:`(N, 3)` ``(v1 - v0) x (v2 - v0)``.
    """
    v0 = tri_vertices[:, 0]
    n = np.cross(tri_vertices[:, 1] - v0, tri_vertices[:, 2] - v0)
    denom = _dot(n, dirs)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _dot(v0 - origins, n) / denom
    t[~np.isfinite(t)] = -1.0
    return t, n


class MeshRayCaster:
    """First-hit and occlusion queries against one triangle soup: Embree where present, else trimesh's numpy
    ray caster (with a warning: it is much slower).

    The Embree scene is built once, at construction (about 1 us per face), with the vertices stored relative
    to ``centre``, where float32 is most precise: put it at the camera for primary rays.

    Args:
        V: :math:`(N_v, 3)` float64 vertices.
        F: :math:`(N_f, 3)` integer faces.
        centre: :math:`(3,)` the point the float32 scene is centred on.
    """

    def __init__(self, V: np.ndarray, F: np.ndarray, centre: np.ndarray):
        self.V, self.F, self.centre = V, F, centre
        if trimesh.ray.has_embree:
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh

            self.scene = rtcore_scene.EmbreeScene()
            TriangleMesh(self.scene, np.ascontiguousarray(V - centre, np.float32), np.ascontiguousarray(F, np.int32))
            self.fallback = None
        else:
            warnings.warn(
                "embreex not available: falling back to trimesh's (much slower) numpy ray caster", stacklevel=3
            )
            from trimesh.ray.ray_triangle import RayMeshIntersector

            self.fallback = RayMeshIntersector(trimesh.Trimesh(V, F, process=False, validate=False))

    def first(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """Index of the first triangle each ray hits, -1 for none.

        Args:
            origins: :math:`(N, 3)` ray origins, or one :math:`(1, 3)` / :math:`(3,)` for all.
            dirs: :math:`(N, 3)` ray directions.

        Returns:
            :math:`(N,)` int64 face indices into ``F``.
        """
        if self.fallback is not None:
            o = np.ascontiguousarray(np.broadcast_to(origins, dirs.shape))
            return np.asarray(self.fallback.intersects_first(o, dirs), np.int64)
        o = np.ascontiguousarray(np.broadcast_to(origins - self.centre, dirs.shape), np.float32)
        return np.asarray(self.scene.run(o, np.ascontiguousarray(dirs, np.float32)), np.int64)

    def occluded(self, origins: np.ndarray, unit_dirs: np.ndarray, dist: np.ndarray) -> np.ndarray:
        """Whether anything lies on each ray within ``(0, dist)``.

        Args:
            origins: :math:`(N, 3)` ray origins.
            unit_dirs: :math:`(N, 3)` unit ray directions.
            dist: :math:`(N,)` the length of each segment.

        Returns:
            :math:`(N,)` bool.
        """
        if self.fallback is not None:
            tri = self.first(origins, unit_dirs)
            hit = np.nonzero(tri >= 0)[0]
            t, _ = ray_plane_hit(self.V[self.F[tri[hit]]], origins[hit], unit_dirs[hit])
            out = np.zeros(len(origins), bool)
            out[hit] = (t > 0) & (t < dist[hit])
            return out
        o = np.ascontiguousarray(origins - self.centre, np.float32)
        d = np.ascontiguousarray(unit_dirs, np.float32)
        res = self.scene.run(o, d, dists=np.ascontiguousarray(dist, np.float32), query="OCCLUDED")
        return np.asarray(res) != -1
