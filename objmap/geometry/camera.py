r"""Pinhole camera: pixel grids and rays, back-projection of depth maps, projection with its analytic Jacobian,
normals from depth.

Camera axes follow OpenCV: x right, y down, z forward. ``K`` is the :math:`3 \times 3` pinhole matrix
``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``; pixel ``(u, v)`` is column ``u``, row ``v``, and the centre of
the top-left pixel is ``(0, 0)``. Depth is the z coordinate in metres, ``0`` or non-finite meaning
"no measurement".
"""

from __future__ import annotations

import kornia
import torch
import torch.nn.functional as F
from torch import nn

from objmap.geometry.checks import check_floating, check_intrinsics, check_shape, is_concrete

__all__ = [
    "pixel_grid",
    "pixel_directions",
    "pixel_rays",
    "valid_depth_mask",
    "backproject_depth",
    "backproject_pixels",
    "project_points",
    "dx_project_points",
    "normals_from_depth",
    "look_at",
    "BackProject",
    "Project",
    "DepthToNormals",
]


def pixel_grid(
    height: int, width: int, device: torch.device | str | None = None, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    r"""The pixel coordinates ``(u, v)`` of every pixel of an image, :math:`(H, W, 2)`: ``grid[v, u] = (u, v)``.

    Integer coordinates are pixel centres (the module's convention); an integer ``dtype`` gives indices. It is
    kornia's ``create_meshgrid(height, width, normalized_coordinates=False)`` without the batch axis, the one
    grid of pixel coordinates of the package.
    """
    return kornia.geometry.create_meshgrid(height, width, False, device, dtype)[0]


def pixel_directions(uv: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    r"""Camera-frame ray directions with unit z through pixels, :math:`K^{-1}[u, v, 1]^\top`.

    A skew term ``K[0, 1]`` is honoured (kornia's ``normalize_points_with_intrinsics`` and ``unproject_meshgrid``
    drop it, hence this function).

    Args:
        uv: :math:`(*, N, 2)` pixel coordinates.
        K: :math:`(*, 3, 3)` intrinsics, broadcast against the leading dimensions of ``uv``.

    Returns:
        :math:`(*, N, 3)` directions, z component 1.
    """
    fx, fy = K[..., 0, 0, None], K[..., 1, 1, None]
    cx, cy = K[..., 0, 2, None], K[..., 1, 2, None]
    y = (uv[..., 1] - cy) / fy
    x = (uv[..., 0] - cx - K[..., 0, 1, None] * y) / fx
    return torch.stack([x, y, torch.ones_like(x)], dim=-1)


def pixel_rays(K: torch.Tensor, height: int, width: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    r"""The grid of pixel rays: :func:`pixel_directions` of every pixel of :func:`pixel_grid`, :math:`(*, H, W, 3)`.

    Args:
        K: :math:`(*, 3, 3)` intrinsics (cast to ``dtype``).
        height, width: image size.
        dtype: floating dtype of the result.
    """
    if is_concrete(K):
        check_intrinsics(K)
    K = K.to(dtype)
    uv = pixel_grid(height, width, K.device, dtype).reshape(-1, 2)
    return pixel_directions(uv, K).reshape(K.shape[:-2] + (height, width, 3))


def valid_depth_mask(depth: torch.Tensor) -> torch.Tensor:
    """Pixels that hold a measurement: finite and strictly positive."""
    return torch.isfinite(depth) & (depth > 0)


def _check_depth(depth: torch.Tensor, name: str = "depth") -> None:
    check_shape(depth, ["*", "H", "W"], name)
    check_floating(depth, name)
    if bool((depth < 0).any()):
        raise ValueError(f"{name}: expected depth >= 0 in metres (0 = no measurement), found negative values")


def backproject_depth(depth: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    r"""Back-project a depth map to camera-frame points.

    Args:
        depth: :math:`(*, H, W)` z-depth in metres; ``0``, NaN and inf mark missing measurements.
        K: :math:`(*, 3, 3)` intrinsics, broadcastable with the leading dimensions of ``depth``.

    Returns:
        points :math:`(*, H, W, 3)` in the camera frame (zero where there is no measurement) and the
        validity mask :math:`(*, H, W)`.
    """
    _check_depth(depth)
    check_intrinsics(K)
    valid = valid_depth_mask(depth)
    d = torch.where(valid, depth, torch.zeros_like(depth))
    lead = torch.broadcast_shapes(d.shape[:-2], K.shape[:-2])
    H, W = d.shape[-2:]
    d_flat = d.expand(lead + (H, W)).reshape(-1, 1, H, W)
    K_flat = K.expand(lead + (3, 3)).reshape(-1, 3, 3).to(d.dtype)
    points = kornia.geometry.depth.depth_to_3d_v2(d_flat[:, 0], K_flat)  # (B, H, W, 3)
    return points.reshape(lead + (H, W, 3)), valid.expand(lead + (H, W))


def backproject_pixels(uv: torch.Tensor, depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    r"""Back-project pixels with known depth: :math:`p = d\,K^{-1}[u, v, 1]^\top`.

    Args:
        uv: :math:`(*, N, 2)` pixel coordinates.
        depth: :math:`(*, N)` z-depth.
        K: :math:`(*, 3, 3)` intrinsics.

    Returns:
        :math:`(*, N, 3)` camera-frame points.
    """
    check_shape(uv, ["*", "N", "2"], "uv")
    check_shape(depth, ["*", "N"], "depth")
    check_intrinsics(K)
    fx, fy = K[..., 0, 0, None], K[..., 1, 1, None]
    cx, cy = K[..., 0, 2, None], K[..., 1, 2, None]
    x = (uv[..., 0] - cx) / fx * depth
    y = (uv[..., 1] - cy) / fy * depth
    return torch.stack([x, y, depth], -1)


def project_points(points: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    r"""Project camera-frame points to pixels: :math:`u = f_x x / z + c_x`, :math:`v = f_y y / z + c_y`.

    Args:
        points: :math:`(*, N, 3)` points in the camera frame, ``z > 0`` for a meaningful result.
        K: :math:`(*, 3, 3)` intrinsics.

    Returns:
        :math:`(*, N, 2)` pixel coordinates.
    """
    check_shape(points, ["*", "N", "3"], "points")
    check_intrinsics(K)
    x, y, z = points.unbind(-1)
    u = K[..., 0, 0, None] * x / z + K[..., 0, 2, None]
    v = K[..., 1, 1, None] * y / z + K[..., 1, 2, None]
    return torch.stack([u, v], -1)


def dx_project_points(points: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    r"""Analytic Jacobian of :func:`project_points` with respect to the point, :math:`(*, N, 2, 3)`.

    .. math::
        \frac{\partial (u, v)}{\partial (x, y, z)} =
        \begin{bmatrix} f_x/z & 0 & -f_x x/z^2 \\ 0 & f_y/z & -f_y y/z^2 \end{bmatrix}
    """
    check_shape(points, ["*", "N", "3"], "points")
    check_intrinsics(K)
    x, y, z = points.unbind(-1)
    fx, fy = K[..., 0, 0, None], K[..., 1, 1, None]
    zero = torch.zeros_like(x)
    row_u = torch.stack([fx / z, zero, -fx * x / (z * z)], -1)
    row_v = torch.stack([zero, fy / z, -fy * y / (z * z)], -1)
    return torch.stack([row_u, row_v], -2)


def normals_from_depth(depth: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    r"""Camera-frame surface normals from a depth map, pointing towards the camera.

    The normal at a pixel is the normalised cross product of central differences of the back-projected
    points (kornia's ``spatial_gradient(mode="diff", normalized=False)``). It is marked valid only where the
    pixel and its four neighbours all hold a measurement (so no normal is made up across a hole or the image
    border).

    Not kornia's ``depth_to_normals``: its Sobel tangents mix in all eight neighbours, holes included (their
    points sit at the camera centre), and it neither masks nor orients its normals. On a tilted plane with 2 %
    of the pixels invalid (``tests/geometry/test_camera.py::TestNormals::test_kornia_depth_to_normals``), at
    the pixels valid here its normals are off by up to 114 degrees, these by 1e-6 degrees; with no hole the
    two agree.

    Args:
        depth: :math:`(*, H, W)` z-depth in metres.
        K: :math:`(*, 3, 3)` intrinsics.

    Returns:
        normals :math:`(*, H, W, 3)` (zero where invalid) and the validity mask :math:`(*, H, W)`.
    """
    points, valid = backproject_depth(depth, K)
    lead, (H, W) = points.shape[:-3], points.shape[-3:-1]
    p = points.reshape((-1, H, W, 3)).permute(0, 3, 1, 2)  # (B, 3, H, W)
    # p(u + 1) - p(u - 1) and p(v + 1) - p(v - 1), the border replicated
    du, dv = kornia.filters.spatial_gradient(p, mode="diff", normalized=False).unbind(2)
    n = torch.cross(du, dv, dim=1)
    norm = n.norm(dim=1, keepdim=True)
    # Orient towards the camera: n . p < 0.
    flip = torch.where((n * p).sum(1, keepdim=True) > 0, -1.0, 1.0).to(n.dtype)
    n = flip * n / norm.clamp_min(1e-12)
    v = valid.reshape((-1, 1, H, W)).to(p.dtype)
    # A pixel is valid when it and its 4-neighbours are (min-pool over a cross; border counts as invalid).
    vp = F.pad(v, (1, 1, 1, 1), value=0.0)
    nb = torch.stack(
        [vp[..., 1:-1, 1:-1], vp[..., 1:-1, 2:], vp[..., 1:-1, :-2], vp[..., 2:, 1:-1], vp[..., :-2, 1:-1]]
    )
    ok = (nb.amin(0) > 0) & (norm > 0)
    n = torch.where(ok, n, torch.zeros_like(n))
    return n.permute(0, 2, 3, 1).reshape(lead + (H, W, 3)), ok[:, 0].reshape(lead + (H, W))


def look_at(eye: torch.Tensor, target: torch.Tensor, up: torch.Tensor) -> torch.Tensor:
    r"""Camera-to-world pose :math:`(*, 4, 4)` of a camera at ``eye`` looking at ``target`` (OpenCV axes).

    The camera's z axis points at the target, its y axis points down (against ``up``), x to the right.

    Args:
        eye, target, up: :math:`(*, 3)`; ``up`` must not be parallel to ``target - eye``.
    """
    check_shape(eye, ["*", "3"], "eye")
    z = F.normalize(target - eye, dim=-1)
    x = torch.cross(z, up.expand_as(z), dim=-1)
    if bool((x.norm(dim=-1) < 1e-8).any()):
        raise ValueError("up: expected a vector not parallel to the viewing direction target - eye")
    x = F.normalize(x, dim=-1)
    y = torch.cross(z, x, dim=-1)
    T = torch.zeros(eye.shape[:-1] + (4, 4), dtype=eye.dtype, device=eye.device)
    T[..., :3, 0], T[..., :3, 1], T[..., :3, 2], T[..., :3, 3] = x, y, z, eye
    T[..., 3, 3] = 1
    return T


class BackProject(nn.Module):
    """Module form of :func:`backproject_depth`: ``forward(depth, K) -> (points, valid)``."""

    def forward(self, depth: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return backproject_depth(depth, K)


class Project(nn.Module):
    """Module form of :func:`project_points`: ``forward(points, K) -> uv``."""

    def forward(self, points: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
        return project_points(points, K)


class DepthToNormals(nn.Module):
    """Module form of :func:`normals_from_depth`: ``forward(depth, K) -> (normals, valid)``."""

    def forward(self, depth: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return normals_from_depth(depth, K)
