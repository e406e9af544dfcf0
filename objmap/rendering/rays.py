"""Rays through pixels and depth samples along them.

Convention used throughout ``objmap.rendering``: a ray direction has **unit z component in the camera frame**
(:math:`\\mathbf d_C = K^{-1} [u, v, 1]^\\top`), not unit length. The ray parameter :math:`t` of a point
:math:`\\mathbf o + t\\,\\mathbf d` is then that point's camera z-depth, so depths sampled along a ray, the
expected depth :math:`D = \\sum_i w_i d_i` of :func:`objmap.rendering.render_depth` and a measured depth map
:math:`\\tilde D` are all the same quantity and compare directly. This holds in any frame the rays are
expressed in, as long as directions are mapped by the full linear part of the transform (including the scale
of a Sim(3)), which :func:`rays_from_pixels` and :func:`transform_rays` do.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from objmap.geometry.camera import pixel_directions
from objmap.geometry.checks import check_floating, check_intrinsics, check_shape, check_transform, is_concrete

__all__ = ["RayBundle", "rays_from_pixels", "transform_rays", "sample_along_rays"]


class RayBundle(NamedTuple):
    """A set of rays with a depth interval each.

    A point on ray ``n`` is ``origins[..., n, :] + t * directions[..., n, :]`` with
    ``near[..., n] <= t <= far[..., n]``. An empty interval (``far <= near``, e.g. ``near = far = 0`` as
    returned by :func:`objmap.geometry.aabb.ray_aabb` for a miss) means the ray sees nothing.

    Attributes:
        origins: :math:`(*, N, 3)` ray origins (the camera centre for pixel rays).
        directions: :math:`(*, N, 3)` directions, scaled so that ``t`` is the camera z-depth (see the module
            docstring); not unit length.
        near: :math:`(*, N)` start of the depth interval.
        far: :math:`(*, N)` end of the depth interval.
    """

    origins: torch.Tensor
    directions: torch.Tensor
    near: torch.Tensor
    far: torch.Tensor


def rays_from_pixels(
    pixels: torch.Tensor,
    K: torch.Tensor,
    T_world_cam: torch.Tensor | None = None,
    near: float | torch.Tensor = 0.0,
    far: float | torch.Tensor = 10.0,
) -> RayBundle:
    r"""Back-project pixels to rays in the world frame (OpenCV camera: x right, y down, z forward).

    The direction of pixel :math:`(u, v)` is :math:`\mathbf d = R\,K^{-1}[u, v, 1]^\top` where :math:`R` is
    the top-left 3x3 block of ``T_world_cam`` (``s R`` for a Sim(3)); its camera z component is 1, so the ray
    parameter :math:`t` equals camera z-depth and a rendered depth compares to a depth map directly.
    Pixel coordinates follow OpenCV: integer values are pixel centres (no half-pixel offset is added).

    Args:
        pixels: :math:`(*, N, 2)` pixel coordinates ``(u, v)``.
        K: :math:`(*, 3, 3)` intrinsics, broadcast against the leading dims of ``pixels``. A skew term
            ``K[0, 1]`` is honoured.
        T_world_cam: :math:`(*, 4, 4)` camera-to-world transform, or ``None`` for rays in the camera frame.
        near: start of the depth interval, a float or a tensor broadcastable to :math:`(*, N)`.
        far: end of the depth interval, same as ``near``; keep it finite (samples are spread over it).

    Returns:
        A :class:`RayBundle` with origins, directions :math:`(*, N, 3)` and near, far :math:`(*, N)`, where
        ``*`` is the broadcast of the leading dims of all inputs.

    Raises:
        ShapeError: if an argument has the wrong shape.
        TypeError: if ``pixels``, ``K`` or ``T_world_cam`` is not floating point.
        ValueError: for non-finite ``K`` / ``T_world_cam``, non-positive focal lengths or a transform whose
            last row is not ``[0, 0, 0, 1]`` (these value checks are skipped under ``torch.func`` transforms,
            where they would be data-dependent control flow).

    Example:
        >>> K = torch.tensor([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
        >>> rays = rays_from_pixels(torch.tensor([[320.0, 240.0]]), K)
        >>> rays.directions
        tensor([[0., 0., 1.]])
    """
    check_shape(pixels, ["*", "N", "2"], "pixels")
    check_floating(pixels, "pixels")
    check_shape(K, ["*", "3", "3"], "K")
    check_floating(K, "K")
    if is_concrete(K):
        check_intrinsics(K, "K")
    if T_world_cam is not None:
        check_shape(T_world_cam, ["*", "4", "4"], "T_world_cam")
        check_floating(T_world_cam, "T_world_cam")
        if is_concrete(T_world_cam):
            check_transform(T_world_cam, "T_world_cam")

    d_cam = pixel_directions(pixels, K)  # (*, N, 3)
    if T_world_cam is None:
        origins = torch.zeros_like(d_cam)
        directions = d_cam
    else:
        A = T_world_cam[..., None, :3, :3]
        directions = (A @ d_cam.unsqueeze(-1)).squeeze(-1)
        origins = T_world_cam[..., None, :3, 3].expand_as(directions)
    lead = directions.shape[:-1]
    near_t = torch.as_tensor(near, dtype=directions.dtype, device=directions.device).expand(lead)
    far_t = torch.as_tensor(far, dtype=directions.dtype, device=directions.device).expand(lead)
    origins = origins.expand_as(directions)
    return RayBundle(origins, directions, near_t, far_t)


def transform_rays(rays: RayBundle, T_b_a: torch.Tensor) -> RayBundle:
    """Express rays given in frame ``a`` in frame ``b``, keeping ``t`` (hence near, far) unchanged.

    Origins map as points and directions by the full linear part of ``T_b_a`` (so under a Sim(3) the
    direction is rescaled and ``t`` stays the camera z-depth). Use it to bring camera or world rays into an
    object's canonical frame, e.g. ``transform_rays(rays, T_obj_world)``, before clipping them to the object's
    box with :func:`objmap.geometry.aabb.ray_aabb`.

    Args:
        rays: a :class:`RayBundle` in frame ``a``, origins and directions :math:`(*, N, 3)`.
        T_b_a: :math:`(*, 4, 4)` transform mapping points in ``a`` to ``b``, broadcast against the leading
            dims.

    Returns:
        The :class:`RayBundle` in frame ``b``.
    """
    check_shape(rays.origins, ["*", "N", "3"], "rays.origins")
    check_shape(rays.directions, ["*", "N", "3"], "rays.directions")
    check_shape(T_b_a, ["*", "4", "4"], "T_b_a")
    check_floating(T_b_a, "T_b_a")
    A = T_b_a[..., None, :3, :3]
    b = T_b_a[..., None, :3, 3]
    origins = (A @ rays.origins.unsqueeze(-1)).squeeze(-1) + b
    directions = (A @ rays.directions.unsqueeze(-1)).squeeze(-1)
    return RayBundle(origins, directions, rays.near, rays.far)


def sample_along_rays(
    near: torch.Tensor,
    far: torch.Tensor,
    n_samples: int,
    stratified: bool = False,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    r"""Sample depths in ``n_samples`` equal bins of ``[near, far]``.

    Bin :math:`i` is :math:`[n + i\Delta, n + (i+1)\Delta]` with :math:`\Delta = (f - n) / S`. Without
    ``stratified`` the sample is the bin centre (deterministic: use this inside Gauss-Newton and under
    ``torch.func``); with it, a uniform random position inside the bin (training). Depths are differentiable
    with respect to ``near`` and ``far``. An empty interval (``far <= near``) gives samples between the two
    bounds as written; :func:`objmap.rendering.render_depth` masks those rays.

    Args:
        near: :math:`(*, N)` start of each interval.
        far: :math:`(*, N)` end of each interval, same shape as ``near``.
        n_samples: :math:`S`, number of samples per ray (> 0).
        stratified: jitter each sample uniformly inside its bin.
        generator: optional random generator for the jitter.

    Returns:
        :math:`(*, N, S)` depths, increasing along the last dim for a non-empty interval.

    Raises:
        ShapeError: if ``near`` and ``far`` differ in shape.
        ValueError: if ``n_samples < 1``.
    """
    check_shape(near, ["*", "N"], "near")
    check_shape(far, [str(s) for s in near.shape], "far")
    if int(n_samples) < 1:
        raise ValueError(f"n_samples: expected a positive integer, got {n_samples}")
    return _sample_along_rays(near, far, int(n_samples), stratified, generator)


def _sample_along_rays(
    near: torch.Tensor,
    far: torch.Tensor,
    n_samples: int,
    stratified: bool,
    generator: torch.Generator | None,
) -> torch.Tensor:
    i = torch.arange(n_samples, dtype=near.dtype, device=near.device)
    if stratified:
        shape = near.shape + (n_samples,)
        offset = torch.rand(shape, dtype=near.dtype, device=near.device, generator=generator)
    else:
        offset = torch.full_like(i, 0.5)
    frac = (i + offset) / n_samples  # (S,) or (*, N, S)
    return near.unsqueeze(-1) + (far - near).unsqueeze(-1) * frac
