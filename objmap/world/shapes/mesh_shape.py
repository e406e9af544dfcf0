r"""Shapes from mesh files (OBJ, OFF, PLY, ... through trimesh), normalised to the canonical frame and repaired.

**Normalisation.** A mesh is first rotated by ``rotation`` (3x3, default identity: the file is assumed to be
y up, front +z already), then its axis-aligned bounding box is centred at the origin and scaled to diagonal 1:
:math:`p = s (R p_\text{file} - c)`. ``center`` and ``scale`` are kept so results can be mapped back.
Rotations for common sources are given as constants: :data:`Z_UP_FRONT_MINUS_Y` for ModelNet-style files
(z up, front towards -y, like ``chair_modelnet_like.off`` in the shared data), and in
:mod:`objmap.data.shapenet` for the two ShapeNetCore layouts.

**Repair.** A mesh that is a closed, consistently wound surface (watertight, consistent winding, non-zero
volume) is used as is (turned outwards if its faces point inwards).
Any other mesh (holes, open or single-sided sheets, inconsistent winding; most CAD models) is replaced by a
watertight one (:func:`repair_mesh`):

1. *occupancy by ray-parity voting* on a grid of spacing ``h`` (``resolution`` points along the longest
   side): one ray per grid line along each of the three axes collects every crossing with the surface
   (Embree through ``trimesh.ray.ray_pyembree``); a point is inside for that line when an odd number of
   crossings lies before it. A line with an odd total count passed through a hole and abstains; a point is
   inside when most non-abstaining lines say so.
2. *thin sheets*: a face with no inside on either side (both points at :math:`\pm 1.5h` along its normal
   vote outside) is part of an open sheet (a seat modelled as a single quad); sheets are thickened into a slab
   of half-thickness ``h``.
3. *marching cubes* of the field :math:`\min(\pm\,\mathrm{udf}, \mathrm{udf}_\text{sheet} - h)` (sign from
   the vote, unsigned distances to the surface and to the sheet faces, near the surface; :math:`\pm 3h`
   elsewhere) on the padded grid gives a closed mesh; components smaller than 8 voxels are dropped.

Where the input was closed the repaired surface follows it to a fraction of a voxel; a hole is closed to
within about half a voxel; sheets come out ``2h`` thick. ``resolution=128`` gives ``h`` of about 5.5 mm at unit
diagonal (a few seconds for a ShapeNet chair).

**SDF.** The SDF of a mesh shape is the signed distance to its (watertight) :attr:`MeshShape.mesh`: the
unsigned distance from a KD-tree over dense surface samples refined exactly against the candidate triangles
of the ``k`` nearest samples, and the sign from ``mesh.contains`` (ray tests on the watertight mesh), so sign,
occupancy and mesh always agree.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import torch
import trimesh
from scipy import ndimage
from scipy.spatial import cKDTree

from objmap.data.frame import DataError
from objmap.geometry.checks import check_shape
from objmap.geometry.meshing import marching_cubes
from objmap.world.shapes.base import Shape

__all__ = [
    "Z_UP_FRONT_MINUS_Y",
    "MeshShape",
    "load_mesh",
    "load_mesh_shape",
    "normalize_mesh",
    "repair_mesh",
    "SurfaceDistance",
    "closest_point_on_triangles",
]

#: File frame z up, front towards -y (ModelNet style) -> canonical (y up, front +z): x' = x, y' = z, z' = -y.
Z_UP_FRONT_MINUS_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def load_mesh(path: str | Path) -> trimesh.Trimesh:
    """Read a triangle mesh (any format trimesh reads; scenes are concatenated into one mesh).

    Raises:
        DataError: if the file is missing, cannot be read, or holds no faces; the message names the file.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: file not found; expected a mesh file (.obj, .off, .ply, ...)")
    try:
        mesh = trimesh.load(str(path), force="mesh")
    except Exception as exc:  # trimesh raises many kinds for bad files
        raise DataError(f"{path}: could not read a triangle mesh ({type(exc).__name__}: {exc})") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise DataError(f"{path}: expected a triangle mesh with at least one face, found none")
    if not np.isfinite(mesh.vertices).all():
        raise DataError(f"{path}: expected finite vertex coordinates, found NaN or infinite values")
    return mesh


def normalize_mesh(
    mesh: trimesh.Trimesh, rotation: np.ndarray | None = None
) -> tuple[trimesh.Trimesh, np.ndarray, float]:
    r"""Rotate, centre the bounding box and scale it to diagonal 1: :math:`p = s (R p_\text{in} - c)`.

    Returns:
        The normalised copy, ``center`` :math:`c` :math:`(3,)` and ``scale`` :math:`s`.
    """
    m = trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.faces), process=True)  # geometry only, merged
    m.remove_unreferenced_vertices()
    R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError(f"rotation: expected a 3x3 rotation matrix, got {R.tolist()}")
    v = m.vertices @ R.T
    lo, hi = v.min(0), v.max(0)
    center = 0.5 * (lo + hi)
    diag = float(np.linalg.norm(hi - lo))
    if diag <= 0:
        raise ValueError("normalize_mesh: the mesh has zero extent")
    m.vertices = (v - center) / diag
    return m, center, 1.0 / diag


class SurfaceDistance:
    """Unsigned distance to a triangle mesh: KD-tree on surface samples, refined on candidate triangles.

    For each query the ``k`` nearest samples (area-uniform samples, plus every face centroid so that no face
    is missed) name candidate faces, together with up to three edge neighbours of each (so a query near an
    edge between two large triangles also tests the triangle it is over); the result is the exact
    point-triangle distance to the nearest candidate. It is exact when the nearest face is among the
    candidates and an over-estimate otherwise (rare: far from the surface, by a fraction of the sample spacing).

    Args:
        mesh: the surface.
        n_samples: area-uniform samples (besides the centroids).
        k: candidates per query.
    """

    def __init__(self, mesh: trimesh.Trimesh, n_samples: int = 100_000, k: int = 3, seed: int = 0):
        pts, face = trimesh.sample.sample_surface(mesh, n_samples, seed=seed)
        self.points = np.concatenate([np.asarray(pts), np.asarray(mesh.triangles_center)])
        self.face = np.concatenate([np.asarray(face), np.arange(len(mesh.faces))])
        self.triangles = np.asarray(mesh.triangles)
        self.tree = cKDTree(self.points, balanced_tree=False, compact_nodes=False)  # sliding midpoint: fast far queries
        self.k = int(k)
        self.neighbours = _edge_neighbours(mesh)

    def __call__(self, points: np.ndarray, chunk: int = 50_000) -> np.ndarray:
        points = np.asarray(points, dtype=np.float64)
        out = np.empty(len(points))
        for i in range(0, len(points), chunk):
            q = points[i : i + chunk]
            _, idx = self.tree.query(q, k=self.k, workers=-1)
            idx = idx.reshape(len(q), -1)
            near = self.face[idx]  # (n, k)
            cand = np.concatenate([near, self.neighbours[near].reshape(len(q), -1)], axis=1)
            tri = self.triangles[cand]  # (n, k, 3, 3)
            closest = closest_point_on_triangles(q[:, None, :], tri[..., 0, :], tri[..., 1, :], tri[..., 2, :])
            out[i : i + chunk] = np.linalg.norm(closest - q[:, None, :], axis=-1).min(1)
        return out


def _edge_neighbours(mesh: trimesh.Trimesh) -> np.ndarray:
    """Up to three faces sharing an edge with each face, :math:`(F, 3)`, padded with the face itself."""
    n_faces = len(mesh.faces)
    out = np.repeat(np.arange(n_faces)[:, None], 3, axis=1)
    pairs = np.asarray(mesh.face_adjacency).reshape(-1, 2)
    if len(pairs):
        src = np.concatenate([pairs[:, 0], pairs[:, 1]])
        dst = np.concatenate([pairs[:, 1], pairs[:, 0]])
        order = np.argsort(src, kind="stable")
        src, dst = src[order], dst[order]
        rank = np.arange(len(src)) - np.searchsorted(src, src)
        keep = rank < 3
        out[src[keep], rank[keep]] = dst[keep]
    return out


def closest_point_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Closest point to ``p`` on each triangle ``(a, b, c)``, all broadcast :math:`(*, 3)` (Ericson, *Real-Time
    Collision Detection*, 5.1.5: Voronoi regions of the vertices, edges and face, as barycentric weights)."""
    ab, ac, ap = b - a, c - a, p - a
    bp, cp = p - b, p - c
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        ok = np.abs(denom) > 1e-300
        v, w = np.where(ok, vb / denom, 0.0), np.where(ok, vc / denom, 0.0)  # inside the face
        e = (d4 - d3) + (d5 - d6)
        t = np.where(np.abs(e) > 1e-300, (d4 - d3) / e, 0.0)
        m = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)  # edge BC
        v, w = np.where(m, 1 - t, v), np.where(m, t, w)
        e = d2 - d6
        t = np.where(np.abs(e) > 1e-300, d2 / e, 0.0)
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)  # edge AC
        v, w = np.where(m, 0.0, v), np.where(m, t, w)
        m = (d6 >= 0) & (d5 <= d6)  # vertex C
        v, w = np.where(m, 0.0, v), np.where(m, 1.0, w)
        e = d1 - d3
        t = np.where(np.abs(e) > 1e-300, d1 / e, 0.0)
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)  # edge AB
        v, w = np.where(m, t, v), np.where(m, 0.0, w)
        m = (d3 >= 0) & (d4 <= d3)  # vertex B
        v, w = np.where(m, 1.0, v), np.where(m, 0.0, w)
        m = (d1 <= 0) & (d2 <= 0)  # vertex A
        v, w = np.where(m, 0.0, v), np.where(m, 0.0, w)
    return a + ab * v[..., None] + ac * w[..., None]


def _grid(lo: np.ndarray, hi: np.ndarray, h: float, pad: int) -> tuple[np.ndarray, np.ndarray]:
    lo = lo - pad * h
    n = np.ceil((hi + pad * h - lo) / h).astype(int) + 1
    return lo, n


def _parity_votes(mesh: trimesh.Trimesh, lo: np.ndarray, h: float, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inside votes and voting lines per grid point (int8 arrays of shape ``n``), see the module docstring."""
    inside = np.zeros(tuple(n), dtype=np.int8)
    voters = np.zeros(tuple(n), dtype=np.int8)
    jitter = np.array([0.0123, 0.0371, 0.0257]) * h  # keeps rays off the edges of axis-aligned CAD meshes
    for axis in range(3):
        a1, a2 = [a for a in range(3) if a != axis]
        i1, i2 = np.meshgrid(np.arange(n[a1]), np.arange(n[a2]), indexing="ij")
        n_lines = i1.size
        origins = np.zeros((n_lines, 3))
        origins[:, a1] = lo[a1] + i1.reshape(-1) * h + jitter[a1]
        origins[:, a2] = lo[a2] + i2.reshape(-1) * h + jitter[a2]
        origins[:, axis] = lo[axis] - h
        dirs = np.zeros((n_lines, 3))
        dirs[:, axis] = 1.0
        locs, ray, _ = mesh.ray.intersects_location(origins, dirs, multiple_hits=True)
        t = locs[:, axis] - origins[ray, axis] if len(ray) else np.zeros(0)
        count = np.bincount(ray, minlength=n_lines)
        span = (n[axis] + 4) * h
        keys = np.sort(ray * span + np.clip(t, 0, span * 0.999))
        start = np.searchsorted(keys, np.arange(n_lines) * span)
        tj = (np.arange(n[axis]) + 1) * h  # grid point j sits at t = (j + 1) h along its line
        before = np.searchsorted(keys, (np.arange(n_lines)[:, None] * span + tj[None, :]).reshape(-1))
        before = before.reshape(n_lines, n[axis]) - start[:, None]
        valid = (count % 2 == 0)[:, None] & np.ones((1, n[axis]), dtype=bool)
        vote = (before % 2 == 1) & valid
        # (line, j) -> grid order
        shape = (n[a1], n[a2], n[axis])
        vote, valid = vote.reshape(shape), valid.reshape(shape)
        perm = np.argsort([a1, a2, axis])
        inside += np.transpose(vote, perm).astype(np.int8)
        voters += np.transpose(valid, perm).astype(np.int8)
    return inside, voters


def repair_mesh(mesh: trimesh.Trimesh, resolution: int = 128, n_samples: int = 200_000) -> trimesh.Trimesh:
    """A watertight mesh of the solid a non-watertight ``mesh`` bounds (see the module docstring for the method).

    Args:
        mesh: any triangle mesh (holes, sheets and bad winding allowed).
        resolution: grid points along the longest side of the bounding box.
        n_samples: surface samples used for the distances.
    """
    lo, hi = mesh.bounds
    h = float((hi - lo).max()) / (resolution - 1)
    pad = 3
    glo, n = _grid(lo, hi, h, pad)
    votes, voters = _parity_votes(mesh, glo, h, n)
    inside = (2 * votes > voters) & (voters > 0)

    def grid_inside(p: np.ndarray) -> np.ndarray:
        idx = np.rint((p - glo) / h).astype(int)
        ok = ((idx >= 0) & (idx < n)).all(1)
        out = np.zeros(len(p), dtype=bool)
        out[ok] = inside[idx[ok, 0], idx[ok, 1], idx[ok, 2]]
        return out

    # Faces with outside on both sides are open sheets.
    normals = mesh.face_normals
    good = np.linalg.norm(normals, axis=1) > 0.5
    c = mesh.triangles_center
    sheet = good & ~grid_inside(c + 1.5 * h * normals) & ~grid_inside(c - 1.5 * h * normals)

    # Grid points within ~2 voxels of the surface (rasterised dense samples, dilated).
    pts, _ = trimesh.sample.sample_surface(mesh, n_samples, seed=0)
    pts = np.concatenate([np.asarray(pts), mesh.vertices, c])
    near = np.zeros(tuple(n), dtype=bool)
    idx = np.rint((pts - glo) / h).astype(int)
    near[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    near = ndimage.binary_dilation(near, iterations=2)
    gi = np.argwhere(near)
    gp = glo + gi * h

    field = np.where(inside, -3.0 * h, 3.0 * h)
    udf = SurfaceDistance(mesh, n_samples=n_samples // 2)(gp)
    f_near = np.where(inside[near], -udf, udf)
    if sheet.any():
        sheet_mesh = trimesh.Trimesh(mesh.vertices, mesh.faces[sheet], process=False)
        udf_sheet = SurfaceDistance(sheet_mesh, n_samples=max(1000, int(n_samples * sheet_mesh.area / mesh.area)))(gp)
        f_near = np.minimum(f_near, udf_sheet - h)
    field[near] = f_near
    field[field == 0] = 1e-12
    out = marching_cubes(field, level=0.0, spacing=h, origin=glo, gradient_direction="descent")
    if out.volume < 0:
        out.invert()
    parts = out.split(only_watertight=False)
    if len(parts) > 1:  # drop specks left by voting noise
        keep = [p for p in parts if abs(p.volume) >= 8 * h**3]
        if keep:
            out = trimesh.util.concatenate(keep)
    return out


class MeshShape(Shape):
    """A shape given by a triangle mesh, normalised to the canonical frame and repaired where needed.

    Args:
        mesh: the mesh, in its file's frame.
        rotation: :math:`(3, 3)` rotation from the file's frame to y up, front +z (default identity).
        source: where the mesh came from (for messages).
        repair_resolution: grid points along the longest side for :func:`repair_mesh`.

    Attributes:
        raw: the normalised input mesh (before any repair).
        center, scale: the normalisation, :math:`p = s (R p_\text{file} - c)`.
        rotation: :math:`R`.
        repaired: whether the input was not a closed surface and :attr:`mesh` comes from :func:`repair_mesh`.
    """

    def __init__(
        self,
        mesh: trimesh.Trimesh,
        rotation: np.ndarray | None = None,
        source: str | Path | None = None,
        repair_resolution: int = 128,
    ):
        self.source = str(source) if source is not None else "<mesh>"
        if len(mesh.faces) == 0:
            raise DataError(f"{self.source}: expected a triangle mesh with at least one face, found none")
        self.rotation = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
        self.raw, self.center, self.scale = normalize_mesh(mesh, self.rotation)
        self.repair_resolution = int(repair_resolution)
        self.repaired = not _is_closed(self.raw)

    @functools.cached_property
    def mesh(self) -> trimesh.Trimesh:
        if not self.repaired:
            m = self.raw.copy()
            if m.volume < 0:
                m.invert()
            return m
        return repair_mesh(self.raw, resolution=self.repair_resolution)

    @functools.cached_property
    def _distance(self) -> SurfaceDistance:
        return SurfaceDistance(self.mesh)

    def occupancy(self, points: torch.Tensor) -> torch.Tensor:
        check_shape(points, ["N", "3"], "points")
        inside = self.mesh.contains(points.detach().cpu().double().numpy())
        return torch.as_tensor(inside, device=points.device)

    def sdf(self, points: torch.Tensor) -> torch.Tensor:
        check_shape(points, ["N", "3"], "points")
        p = points.detach().cpu().double().numpy()
        d = self._distance(p)
        d = np.where(self.mesh.contains(p), -d, d)
        return torch.as_tensor(d, dtype=points.dtype, device=points.device)

    def __repr__(self) -> str:
        return f"MeshShape({self.source!r}, faces={len(self.raw.faces)}, repaired={self.repaired})"


def _is_closed(mesh: trimesh.Trimesh) -> bool:
    """Watertight and consistently wound (inward-facing closed meshes are turned outwards, not repaired)."""
    return bool(mesh.is_watertight and mesh.is_winding_consistent and abs(mesh.volume) > 0)


def load_mesh_shape(path: str | Path, rotation: np.ndarray | None = None, repair_resolution: int = 128) -> MeshShape:
    """Read a mesh file into a :class:`MeshShape` (canonical frame, repaired if not closed).

    Raises:
        DataError: missing or unreadable file, or a mesh without faces (the message names the file).
    """
    return MeshShape(load_mesh(path), rotation=rotation, source=path, repair_resolution=repair_resolution)
