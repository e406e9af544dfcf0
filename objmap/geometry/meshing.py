r"""Meshes of fields on regular grids: the one marching-cubes helper and the mesher of an occupancy logit field.

- :func:`marching_cubes`: :func:`skimage.measure.marching_cubes` of a field sampled on a regular grid (its
  spacing and origin given), as a ``trimesh.Trimesh``; an empty mesh when the field does not cross the
  level. Every mesh extraction of the project goes through it (the TSDF volume's, the shapes' reference
  meshes, the networks' meshes).
- :func:`occupancy_grid`, :func:`occupancy_mesh`: an occupancy logit function (:math:`F_1`, the ConvONet
  baseline) evaluated on a grid over a centred cube, coarse to fine, and its level-0 mesh.

The meshes of a DeepSDF code are in :mod:`objmap.networks.latent` (:func:`~objmap.networks.latent.sdf_mesh`).
Imports nothing else of objmap.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
import torch
import torch.nn.functional as F
import trimesh

__all__ = ["marching_cubes", "occupancy_grid", "occupancy_mesh"]

_DIRECTIONS = ("descent", "ascent")


def marching_cubes(
    field: np.ndarray,
    level: float = 0.0,
    spacing: float | Sequence[float] = 1.0,
    origin: float | Sequence[float] | np.ndarray = 0.0,
    gradient_direction: str = "descent",
) -> trimesh.Trimesh:
    r"""The ``level`` set of a field on a regular grid by marching cubes (Lewiner, scikit-image).

    Grid point ``[i, j, k]`` of ``field`` lies at ``origin + (i, j, k) * spacing``; the vertices are
    interpolated linearly along the grid edges that the level crosses.

    Args:
        field: :math:`(X, Y, Z)` values, at least 2 a side (a tensor is taken as its NumPy values).
        level: the iso value.
        spacing: grid step, one for all axes or one per axis.
        origin: position of grid point ``[0, 0, 0]``, one for all axes or one per axis (added to the
            vertices as given: a NumPy array or a float).
        gradient_direction: ``"descent"`` winds the triangles (their normals) towards increasing values, as
            for an SDF (negative inside): outward; ``"ascent"`` towards decreasing values, as for an
            occupancy logit (positive inside).

    Returns:
        The mesh (``process=False``: the vertices and faces as marching cubes returns them); an empty
        ``Trimesh`` (no vertices, no faces) when the field does not cross ``level`` (nowhere below it or
        nowhere above it).

    Raises:
        ValueError: a ``field`` that is not 3-D or under 2 a side, or an unknown ``gradient_direction``.
    """
    from skimage.measure import marching_cubes as _skimage_marching_cubes

    if isinstance(field, torch.Tensor):
        field = field.detach().cpu().numpy()
    field = np.asarray(field)
    if field.ndim != 3 or min(field.shape) < 2:
        raise ValueError(f"field: expected a 3-D grid of at least 2 a side, got shape {field.shape}")
    if gradient_direction not in _DIRECTIONS:
        raise ValueError(f"gradient_direction: expected one of {', '.join(_DIRECTIONS)}, got {gradient_direction!r}")
    if not (field.min() < level < field.max()):
        return trimesh.Trimesh()
    steps = tuple(float(s) for s in np.broadcast_to(np.asarray(spacing, dtype=np.float64), (3,)))
    verts, faces, _, _ = _skimage_marching_cubes(
        field, level=level, spacing=steps, gradient_direction=gradient_direction
    )
    return trimesh.Trimesh(verts + origin, faces, process=False)


def _grid_points(size: float, resolution: int, device=None) -> torch.Tensor:
    """Centres :math:`(R^3, 3)` of an ``R``:sup:`3` grid over the cube of side ``size`` (first index along x)."""
    g = (torch.arange(resolution, dtype=torch.float32, device=device) + 0.5) * (size / resolution) - size / 2
    return torch.stack(torch.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)


@torch.no_grad()
def occupancy_grid(
    logit_fn: Callable[[torch.Tensor], torch.Tensor],
    size: float,
    resolution: int = 64,
    chunk: int = 65536,
    device: torch.device | str | None = None,
    coarse_to_fine: bool = True,
    margin: float = 3.0,
) -> torch.Tensor:
    """Logits :math:`(R, R, R)` at the centres of an ``R``:sup:`3` grid over the cube (first index along x).

    With ``coarse_to_fine`` (even ``R``) the field is first evaluated on every second grid point; a fine
    point is evaluated only where the coarse points within two coarse steps hold a logit of magnitude below
    ``margin`` or of both signs (near the surface); elsewhere it takes its nearest coarse value, whose sign
    it shares with every point around it. The zero level set is that of the dense grid unless the field
    crosses zero and comes back, with ``|logit| >= margin`` all around, between two coarse points
    (a feature under two fine steps thick with steep logits on both sides); the test suite compares both.
    """
    R = int(resolution)
    pts = _grid_points(size, R, device)

    def run(p: torch.Tensor) -> torch.Tensor:
        if len(p) == 0:
            return torch.zeros(0)
        return torch.cat([logit_fn(c).float().cpu() for c in p.split(chunk)])

    if not coarse_to_fine or R % 2 or R < 8:
        return run(pts).reshape(R, R, R)
    grid = pts.reshape(R, R, R, 3)
    coarse = run(grid[::2, ::2, ::2].reshape(-1, 3)).reshape(R // 2, R // 2, R // 2)
    c = coarse[None, None]
    near = (c.abs() < margin).float()
    pos, neg = (c > 0).float(), (c <= 0).float()
    k = dict(kernel_size=5, stride=1, padding=2)  # two coarse steps around each coarse point
    mixed = (F.max_pool3d(pos, **k) > 0) & (F.max_pool3d(neg, **k) > 0)
    active = (F.max_pool3d(near, **k) > 0) | mixed
    up = lambda x: x[0, 0].repeat_interleave(2, 0).repeat_interleave(2, 1).repeat_interleave(2, 2)  # noqa: E731
    vals = up(c).clone()
    act = up(active.float()) > 0
    vals[act] = run(grid[act.to(grid.device)].reshape(-1, 3))
    return vals


@torch.no_grad()
def occupancy_mesh(
    logit_fn: Callable[[torch.Tensor], torch.Tensor],
    size: float,
    resolution: int = 64,
    chunk: int = 65536,
    device: torch.device | str | None = None,
    coarse_to_fine: bool = True,
) -> trimesh.Trimesh:
    """Marching cubes (level 0) of an occupancy logit field over the cube of side ``size`` centred at the origin.

    The field is evaluated at the centres of a ``resolution``:sup:`3` grid (:func:`occupancy_grid`, coarse
    to fine by default), padded by one layer of "outside" so the mesh closes where the shape reaches the
    cube's border.

    Args:
        logit_fn: canonical points :math:`(N, 3)` -> logits :math:`(N,)`.
        size: side of the cube.
        resolution: grid points a side.
        chunk: points per call of ``logit_fn``.
        device: where the points are made.
        coarse_to_fine: evaluate densely only near the surface (see :func:`occupancy_grid`).

    Returns:
        The mesh in canonical coordinates (outward normals); empty when the field does not cross 0.
    """
    vals = occupancy_grid(logit_fn, size, resolution, chunk, device, coarse_to_fine).numpy()
    vol = np.pad(vals, 1, constant_values=-1e3)
    step = size / resolution
    # index 0 of the padded grid is one step before the first centre; logits are positive inside
    return marching_cubes(vol, 0.0, spacing=step, origin=-size / 2 + step / 2 - step, gradient_direction="ascent")
