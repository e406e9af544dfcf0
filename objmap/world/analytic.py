r"""Analytic scenes: exact signed distance functions of primitives and a sphere tracer that renders them.

These give depth maps whose surface is known exactly, so the fusion and rendering stages can be checked
against an analytic reference, and the demo can report a real reconstruction error.

All SDFs take points :math:`(*, 3)` and return :math:`(*)`, negative inside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
import trimesh

from objmap.geometry.camera import look_at, pixel_rays
from objmap.geometry.checks import check_intrinsics, check_shape, check_transform
from objmap.geometry.lie import split_transform
from objmap.geometry.meshing import marching_cubes

__all__ = [
    "CameraSpec",
    "OrbitSpec",
    "sphere_sdf",
    "box_sdf",
    "BoxUnion",
    "toy_chair",
    "sphere_trace",
    "render_sdf_depth",
    "orbit_poses",
    "sdf_to_mesh",
]


@dataclass
class CameraSpec:
    """Image size and pinhole intrinsics of the analytic scenes' camera."""

    width: int = 320
    height: int = 240
    fx: float = 300.0
    fy: float = 300.0
    cx: float = 159.5
    cy: float = 119.5

    def K(self, dtype=torch.float32) -> torch.Tensor:
        return torch.tensor([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], dtype=dtype)


@dataclass
class OrbitSpec:
    """A circle of cameras around the origin (y up), all looking at it."""

    n_views: int = 12
    radius: float = 1.6
    elevation_deg: float = 30.0


def sphere_sdf(points: torch.Tensor, center: torch.Tensor, radius: float) -> torch.Tensor:
    """Exact SDF of a sphere."""
    return (points - center).norm(dim=-1) - radius


def box_sdf(points: torch.Tensor, center: torch.Tensor, half_extents: torch.Tensor) -> torch.Tensor:
    """Exact SDF of an axis-aligned box (inside distances are exact too)."""
    q = (points - center).abs() - half_extents
    outside = q.clamp_min(0).norm(dim=-1)
    inside = q.max(dim=-1).values.clamp_max(0)
    return outside + inside


@dataclass
class BoxUnion:
    """A union of axis-aligned boxes; its SDF is exact outside and a lower bound inside (min of exact SDFs).

    Args:
        centers: ``(M, 3)`` box centres in metres.
        half_extents: ``(M, 3)`` half sizes.
    """

    centers: torch.Tensor
    half_extents: torch.Tensor
    name: str = field(default="boxes")

    def __post_init__(self):
        check_shape(self.centers, ["M", "3"], "centers")
        check_shape(self.half_extents, ["M", "3"], "half_extents")

    def sdf(self, points: torch.Tensor) -> torch.Tensor:
        c = self.centers.to(points)
        h = self.half_extents.to(points)
        d = box_sdf(points[..., None, :], c, h)  # (*, M)
        return d.min(dim=-1).values

    def bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        return (self.centers - self.half_extents).min(0).values, (self.centers + self.half_extents).max(0).values


def toy_chair(dtype: torch.dtype = torch.float32) -> BoxUnion:
    """A chair of seven boxes (seat, back, four legs, a back rail), y up, front towards +z, about 0.8 m tall."""
    boxes = [  # centre (x, y, z), half extents
        ((0.0, 0.00, 0.0), (0.22, 0.025, 0.22)),  # seat
        ((0.0, 0.38, -0.20), (0.22, 0.16, 0.02)),  # back panel
        ((0.0, 0.12, -0.20), (0.20, 0.02, 0.015)),  # back rail
        ((-0.19, -0.21, -0.19), (0.025, 0.19, 0.025)),  # legs
        ((0.19, -0.21, -0.19), (0.025, 0.19, 0.025)),
        ((-0.19, -0.21, 0.19), (0.025, 0.19, 0.025)),
        ((0.19, -0.21, 0.19), (0.025, 0.19, 0.025)),
    ]
    c = torch.tensor([b[0] for b in boxes], dtype=dtype)
    h = torch.tensor([b[1] for b in boxes], dtype=dtype)
    return BoxUnion(c, h, name="toy_chair")


def sphere_trace(
    sdf_fn,
    origins: torch.Tensor,
    directions: torch.Tensor,
    near: float = 0.0,
    far: float = 10.0,
    n_iters: int = 96,
    eps: float = 1e-6,
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""March rays through an SDF until it drops below ``eps``.

    Args:
        sdf_fn: callable mapping points :math:`(N, 3)` to SDF :math:`(N,)`. It must be a true distance bound
            (|sdf| no larger than the distance to the surface) for the trace to be exact.
        origins, directions: :math:`(N, 3)` rays; ``directions`` need not be unit length — the returned ``t``
            is in units of ``directions`` (so with unit-z directions it is the camera z-depth).
        near, far: search range for ``t``.

    Returns:
        ``t`` :math:`(N,)` and ``hit`` :math:`(N,)` (``t`` is 0 where there is no hit).
    """
    scale = directions.norm(dim=-1)
    t = torch.full_like(scale, near)
    idx = torch.arange(len(t), device=t.device)  # rays still marching
    for _ in range(n_iters):
        if len(idx) == 0:
            break
        ti = t[idx]
        d = sdf_fn(origins[idx] + ti[:, None] * directions[idx])
        ti = ti + d / scale[idx]
        t[idx] = ti
        idx = idx[(d > eps) & (ti < far)]
    d = sdf_fn(origins + t[:, None] * directions)
    hit = (d.abs() < 10 * eps) & (t < far) & (t > near)
    return torch.where(hit, t, torch.zeros_like(t)), hit


@torch.no_grad()
def render_sdf_depth(
    sdf_fn, K: torch.Tensor, T_world_cam: torch.Tensor, height: int, width: int, far: float = 10.0
) -> torch.Tensor:
    r"""Exact z-depth map :math:`(H, W)` of an SDF seen by a pinhole camera (0 where no surface is hit).

    Args:
        sdf_fn: SDF in the world frame, points :math:`(N, 3)` to :math:`(N,)`.
        K: :math:`(3, 3)` intrinsics.
        T_world_cam: :math:`(4, 4)` camera-to-world pose (OpenCV axes).
    """
    check_intrinsics(K)
    check_transform(T_world_cam, "T_world_cam")
    dtype = K.dtype
    dirs_cam = pixel_rays(K, height, width, dtype).reshape(-1, 3)
    R, t = split_transform(T_world_cam.to(dtype))
    dirs = dirs_cam @ R.T
    origins = t.expand_as(dirs)
    depth, _ = sphere_trace(sdf_fn, origins, dirs, far=far)
    return depth.reshape(height, width)


def orbit_poses(
    n: int, radius: float, elevation_deg: float = 30.0, target=(0.0, 0.0, 0.0), dtype=torch.float32
) -> torch.Tensor:
    """``n`` camera-to-world poses :math:`(n, 4, 4)` on a circle around ``target`` (y up), looking at it."""
    target_t = torch.tensor(target, dtype=dtype)
    el = math.radians(elevation_deg)
    poses = []
    for i in range(n):
        az = 2 * math.pi * i / n
        eye = target_t + radius * torch.tensor(
            [math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)], dtype=dtype
        )
        poses.append(look_at(eye, target_t, torch.tensor([0.0, 1.0, 0.0], dtype=dtype)))
    return torch.stack(poses)


@torch.no_grad()
def sdf_to_mesh(
    sdf_fn, lo: torch.Tensor, hi: torch.Tensor, resolution: int = 192, chunk: int = 2**18
) -> trimesh.Trimesh:
    """A reference mesh of an SDF's zero level set by marching cubes on a dense grid over ``[lo, hi]``."""
    axes = [torch.linspace(float(lo[i]), float(hi[i]), resolution, dtype=torch.float64) for i in range(3)]
    grid = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    vals = torch.cat([sdf_fn(grid[i : i + chunk].to(lo.dtype)).double() for i in range(0, len(grid), chunk)])
    vol = vals.reshape(resolution, resolution, resolution).numpy()
    spacing = [float(axes[i][1] - axes[i][0]) for i in range(3)]
    origin = np.array([float(lo[i]) for i in range(3)])
    return marching_cubes(vol, level=0.0, spacing=spacing, origin=origin, gradient_direction="descent")
