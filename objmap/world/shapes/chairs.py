r"""A procedural chair category: seeded, varied, with an exact SDF, a watertight mesh and part labels.

Every chair is built in metres with the floor at :math:`y = 0` and the seat centred over the origin: x
across the seat (the chair is mirror-symmetric in x), y up, and the front (the side a person sits down from)
towards +z; the back, where there is one, is at -z. It is then normalised into the **canonical frame** used by every
shape in objmap (the frame of ShapeNet-style normalised models, with the front towards +z):

- y up, front towards +z, the chair symmetric about the plane x = 0;
- the axis-aligned bounding box centred at the origin;
- the bounding box diagonal of length 1.

With :math:`c` the centre of the metric bounding box and :math:`s = 1 / \text{diagonal}`, a canonical point
is :math:`p = s (p_m - c)` and the SDF is scaled by the same factor:
:math:`\mathrm{sdf}(p) = s\,\mathrm{sdf}_m(p / s + c)`, so it stays a distance in canonical units. The floor
is the plane :math:`y = \text{lo}_y` (the bottom of the bounding box); legs, runners, casters or the base
touch it.

The SDF is a union (minimum) of the exact primitives of :mod:`objmap.world.shapes.primitives`, so it is exact
outside the chair and a lower bound of the depth inside. The mesh is marching cubes of that SDF on a grid of
spacing ``voxel`` (1/256 of the diagonal by default: 3.9 mm at unit scale, ~200 voxels along the height); each
face is labelled with the part of the primitive nearest its centroid (``face_part``, names in ``PART_NAMES``).

Families (``FAMILIES``) and the parameters drawn for each (all in :class:`ChairParams`):

- ``dining``: four legs (round, tapered, or square), splay, stretchers (none / side / H / box), a back panel
  on the seat or raised on two posts, tilt, rounded corners.
- ``stool``: no back; round or square seat, three or four splayed legs, none / ring / polygon footrest,
  seat heights from dining to bar stool.
- ``armchair``: wide, low, thick (cushion) seat, short legs, a thick tall back, arms on posts or side panels.
- ``office``: star base (four or five arms with casters) or disc base, gas-lift column, seat mechanism, a
  back panel on a spine, optional T arms.
- ``sled``: tubular frame — sled (two floor runners with bent uprights) or cantilever (runners, a front
  bend, tubes under the seat, rear bends into the back posts) — with a panel or rail back.
- ``slatback``: four legs, the rear ones continuing up as back posts, with vertical slats, spindles,
  horizontal (ladder) slats or an open frame (top rail only).

Seeds: ``make_chair(seed)`` is deterministic (the family is ``FAMILIES[seed % 6]``, the parameters come from
``numpy.random.default_rng([seed, family index])``). The splits are fixed and disjoint: ``train`` = seeds
0-999, ``val`` = 1000-1099, ``test`` = 1100-1199 (:func:`chair_split`).

Seed to chair in three steps, one module each: the parameters are drawn in
:mod:`objmap.world.shapes.chair_params` (:func:`sample_chair_params`), the primitives built from them in
:mod:`objmap.world.shapes.chair_parts` (:func:`build_chair_primitives`), and the shape (SDF, mesh, part
labels, surface samples) is :class:`ProceduralChair`, here.
"""

from __future__ import annotations

import functools

import numpy as np
import torch
import trimesh

from objmap.geometry.checks import check_shape
from objmap.world.shapes.base import Shape, _sample_mesh, mesh_from_sdf
from objmap.world.shapes.chair_params import FAMILIES, ChairParams, sample_chair_params  # re-export
from objmap.world.shapes.chair_parts import (  # re-export (the part ids too)
    ARMS,  # noqa: F401
    BACK,  # noqa: F401
    BASE,  # noqa: F401
    LEGS,  # noqa: F401
    PART_NAMES,
    SEAT,  # noqa: F401
    STRETCHERS,  # noqa: F401
    build_chair_primitives,
)
from objmap.world.shapes.primitives import PrimitiveUnion

__all__ = [
    "FAMILIES",
    "PART_NAMES",
    "SPLITS",
    "ChairParams",
    "ProceduralChair",
    "chair_split",
    "sample_chair_params",
    "build_chair_primitives",
    "make_chair",
]


#: Seed ranges of the fixed splits.
SPLITS: dict[str, range] = {"train": range(0, 1000), "val": range(1000, 1100), "test": range(1100, 1200)}


def chair_split(name: str) -> list[int]:
    """The seeds of split ``name`` (``"train"``: 1,000 seeds, ``"val"``: 100, ``"test"``: 100)."""
    if name not in SPLITS:
        raise ValueError(f"chair_split: expected one of {sorted(SPLITS)}, got {name!r}")
    return list(SPLITS[name])


# ---------------------------------------------------------------------------------------------------------------
# The shape


class ProceduralChair(Shape):
    """A procedural chair in the canonical frame (see the module docstring).

    Args:
        params: its parameters.
        voxel: marching-cubes grid spacing of :attr:`mesh`, canonical units.

    Attributes:
        params: the parameters.
        union: the primitives, in metres.
        center: :math:`(3,)` centre of the metric bounding box.
        scale: canonical units per metre (1 / the metric bounding-box diagonal).
    """

    part_names = PART_NAMES

    def __init__(self, params: ChairParams, voxel: float = 1.0 / 256):
        self.params = params
        self.voxel = float(voxel)
        self.union = PrimitiveUnion(build_chair_primitives(params))
        lo, hi = self.union.bounds()
        self.center = 0.5 * (lo + hi)
        self.scale = 1.0 / float(np.linalg.norm(hi - lo))
        self._lo, self._hi = (lo - self.center) * self.scale, (hi - self.center) * self.scale

    @property
    def family(self) -> str:
        return self.params.family

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact canonical bounds ``(lo, hi)`` (from the primitives' support functions)."""
        return self._lo.copy(), self._hi.copy()

    def to_metric(self, points: torch.Tensor) -> torch.Tensor:
        """Canonical points :math:`(N, 3)` to the metric frame the primitives are built in."""
        return points / self.scale + points.new_tensor(self.center)

    def sdf_and_part(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        r"""SDF :math:`(N,)` (canonical units) and part index :math:`(N,)` of the nearest primitive."""
        check_shape(points, ["N", "3"], "points")
        d, part = self.union.sdf_and_part(self.to_metric(points))
        return d * self.scale, part

    def sdf(self, points: torch.Tensor) -> torch.Tensor:
        check_shape(points, ["N", "3"], "points")
        return self.union.sdf(self.to_metric(points)) * self.scale

    @functools.cached_property
    def _mesh_and_parts(self) -> tuple[trimesh.Trimesh, np.ndarray]:
        mesh = mesh_from_sdf(lambda q: self.sdf(q), self._lo, self._hi, self.voxel)
        centroids = torch.as_tensor(np.array(mesh.triangles_center))
        _, part = self.sdf_and_part(centroids)
        face_part = part.numpy().astype(np.int64)
        mesh.metadata["face_part"] = face_part
        mesh.metadata["part_names"] = PART_NAMES
        return mesh, face_part

    @property
    def mesh(self) -> trimesh.Trimesh:
        return self._mesh_and_parts[0]

    @property
    def face_part(self) -> np.ndarray:
        return self._mesh_and_parts[1]

    def sample_surface(
        self, n: int, seed: int = 0, dtype: torch.dtype = torch.float32
    ) -> tuple[torch.Tensor, torch.Tensor]:
        r"""``n`` surface points and outward normals :math:`(n, 3)`: mesh samples moved onto the exact zero
        level set by two Newton steps :math:`p \leftarrow p - \mathrm{sdf}(p) \nabla \mathrm{sdf}(p)`, normals
        the SDF gradient (the mesh's face normal where the gradient is undefined)."""
        points, normals, _ = _sample_mesh(self.mesh, n, seed)
        p = torch.as_tensor(points, dtype=torch.float64)
        for _ in range(2):
            p = p.detach().requires_grad_(True)
            d = self.sdf(p)
            (g,) = torch.autograd.grad(d.sum(), p)
            p = p - d[:, None] * g
        p = p.detach().requires_grad_(True)
        (g,) = torch.autograd.grad(self.sdf(p).sum(), p)
        g_norm = g.norm(dim=-1, keepdim=True)
        fallback = torch.as_tensor(normals, dtype=torch.float64)
        good = torch.isfinite(g).all(-1, keepdim=True) & (g_norm > 0.5)
        nrm = torch.where(good, g / g_norm.clamp_min(1e-12), fallback)
        p = torch.where(torch.isfinite(p), p.detach(), torch.as_tensor(points))
        return p.to(dtype), nrm.to(dtype)

    def __repr__(self) -> str:
        return f"ProceduralChair(family={self.family!r}, primitives={len(self.union.primitives)})"


def make_chair(seed: int, family: str | None = None, voxel: float = 1.0 / 256) -> ProceduralChair:
    """Chair ``seed`` (deterministic: the same seed gives the same parameters and mesh).

    Args:
        seed: any integer; :func:`chair_split` gives the seeds of the fixed splits.
        family: force a family (default ``FAMILIES[seed % 6]``).
        voxel: marching-cubes spacing of the mesh, canonical units.
    """
    return ProceduralChair(sample_chair_params(seed, family), voxel=voxel)
