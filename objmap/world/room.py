r"""A box room (floor, four walls, optional ceiling) with procedural textures by world coordinates.

The room is y-up and centred on the world origin in x and z: ``x in [-sx/2, sx/2]``, ``z in [-sz/2, sz/2]``,
floor at ``y = 0``, ceiling at ``y = height``. Each plane is two triangles with normals pointing into the
room. Textures are functions of the world point (so they stay put while the camera moves):

* floor: a checkerboard of ``checker_size`` squares in (x, z), two colours, times ``0.75 + 0.25 n`` with
  :math:`n` fine value noise (8 cells per metre, 3 octaves);
* walls: the wall colour times ``0.6 + 0.4 n`` with :math:`n` value noise (3 cells per metre, 3 octaves),
  a plaster-like texture the photometric tracker can lock on;
* ceiling: the ceiling colour times ``0.9 + 0.1 n``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import trimesh

from objmap.world.textures import value_noise

__all__ = ["Room", "FLOOR", "WALL", "CEILING"]

FLOOR, WALL, CEILING = 0, 1, 2


@dataclass(frozen=True)
class Room:
    """A textured box room.

    Attributes:
        size: ``(sx, sz)`` floor extent in metres along world x and z.
        height: wall height in metres.
        ceiling: whether the room has a ceiling (without one, upward rays get no return).
        floor_colors: the two checker colours, RGB in ``[0, 1]``.
        wall_color, ceiling_color: RGB in ``[0, 1]``.
        checker_size: side of a floor square in metres.
        texture_seed: seed of the noise fields.
    """

    size: tuple[float, float] = (6.0, 6.0)
    height: float = 3.0
    ceiling: bool = True
    floor_colors: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (0.78, 0.74, 0.66),
        (0.36, 0.30, 0.25),
    )
    wall_color: tuple[float, float, float] = (0.82, 0.80, 0.72)
    ceiling_color: tuple[float, float, float] = (0.92, 0.92, 0.92)
    checker_size: float = 0.5
    texture_seed: int = 0

    def __post_init__(self):
        if len(self.size) != 2 or min(self.size) <= 0:
            raise ValueError(f"size: expected two positive extents (sx, sz) in metres, got {self.size!r}")
        if not self.height > 0:
            raise ValueError(f"height: expected a positive wall height in metres, got {self.height!r}")
        if not self.checker_size > 0:
            raise ValueError(f"checker_size: expected a positive length, got {self.checker_size!r}")

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)`` corners :math:`(3,)` of the room's box."""
        sx, sz = self.size
        return np.array([-sx / 2, 0.0, -sz / 2]), np.array([sx / 2, self.height, sz / 2])

    @functools.cached_property
    def _geometry(self) -> tuple[trimesh.Trimesh, np.ndarray]:
        (x0, y0, z0), (x1, y1, z1) = self.bounds
        # Four corners per plane, ordered so that (c1 - c0) x (c2 - c0) points into the room.
        planes = [
            (FLOOR, [(x0, y0, z0), (x0, y0, z1), (x1, y0, z1), (x1, y0, z0)]),  # +y
            (WALL, [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0)]),  # +z
            (WALL, [(x1, y0, z1), (x0, y0, z1), (x0, y1, z1), (x1, y1, z1)]),  # -z
            (WALL, [(x0, y0, z1), (x0, y0, z0), (x0, y1, z0), (x0, y1, z1)]),  # +x
            (WALL, [(x1, y0, z0), (x1, y0, z1), (x1, y1, z1), (x1, y1, z0)]),  # -x
        ]
        if self.ceiling:
            planes.append((CEILING, [(x0, y1, z0), (x1, y1, z0), (x1, y1, z1), (x0, y1, z1)]))  # -y
        verts, faces, material = [], [], []
        for i, (mat, quad) in enumerate(planes):
            verts.extend(quad)
            b = 4 * i
            faces.extend([(b, b + 1, b + 2), (b, b + 2, b + 3)])
            material.extend([mat, mat])
        mesh = trimesh.Trimesh(np.array(verts, np.float64), np.array(faces, np.int64), process=False)
        return mesh, np.array(material, np.int64)

    @property
    def mesh(self) -> trimesh.Trimesh:
        """The room's triangles (12 with a ceiling, 10 without), normals into the room; built once."""
        return self._geometry[0]

    @property
    def face_material(self) -> np.ndarray:
        """:math:`(F,)` material per face of :attr:`mesh`: ``FLOOR``, ``WALL`` or ``CEILING``."""
        return self._geometry[1]

    def albedo(self, points: np.ndarray, material: np.ndarray) -> np.ndarray:
        """Albedo :math:`(N, 3)` in ``[0, 1]`` at world points :math:`(N, 3)` of the given materials :math:`(N,)`."""
        p = np.asarray(points, np.float64)
        material = np.asarray(material)
        out = np.empty((len(p), 3))
        seed = self.texture_seed
        sel = material == FLOOR
        if sel.any():
            q = p[sel]
            ij = np.floor(q[:, 0] / self.checker_size) + np.floor(q[:, 2] / self.checker_size)
            base = np.where((ij.astype(np.int64) % 2 == 0)[:, None], self.floor_colors[0], self.floor_colors[1])
            out[sel] = base * (0.75 + 0.25 * value_noise(q, seed, 8.0, 3))[:, None]
        sel = material == WALL
        if sel.any():
            out[sel] = np.asarray(self.wall_color) * (0.6 + 0.4 * value_noise(p[sel], seed + 1, 3.0, 3))[:, None]
        sel = material == CEILING
        if sel.any():
            out[sel] = np.asarray(self.ceiling_color) * (0.9 + 0.1 * value_noise(p[sel], seed + 2, 2.0, 2))[:, None]
        return out
