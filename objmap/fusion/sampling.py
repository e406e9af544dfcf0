r"""Reading a TSDF volume at points (conventions in :mod:`objmap.fusion.tsdf`): the grid's voxel centres,
trilinear samples of the normalised TSDF and the weight, a volume resampled into another frame, and a
completion's occupancy made to keep the fused surface."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from objmap.geometry.checks import check_floating, check_shape

__all__ = ["fused_logits", "tsdf_sample", "tsdf_transform", "voxel_centers"]


def voxel_centers(
    resolution: int, size: float, dtype: torch.dtype = torch.float32, device: torch.device | str | None = None
) -> torch.Tensor:
    r"""Coordinates of the voxel centres along one axis, :math:`-size/2 + (i + 1/2)\,size/R`.

    Args:
        resolution: voxels along the axis, ``R``.
        size: side of the cube.
        dtype: dtype of the result.
        device: device of the result.

    Returns:
        :math:`(R,)` the same for x (first index), y (second) and z (third).
    """
    vs = size / resolution
    return -size / 2 + (torch.arange(resolution, dtype=dtype, device=device) + 0.5) * vs


def tsdf_sample(
    tsdf: torch.Tensor, weight: torch.Tensor, points: torch.Tensor, size: float, observed_only: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""Trilinear lookup of the normalised TSDF and the weight at points of the volume frame.

    Voxel values sit at the voxel centres (``grid_sample`` with ``align_corners=False``). Beyond the outermost
    centres the grid is continued by ``tsdf = 1, weight = 0`` (unobserved space) and interpolated towards it:
    points more than half a voxel outside the cube read exactly ``(1, 0)``. Differentiable with respect to
    ``points`` and to the volume.

    Args:
        tsdf: :math:`(R, R, R)` normalised TSDF.
        weight: :math:`(R, R, R)` weights.
        points: :math:`(*, N, 3)` points in volume units (metres of the volume frame).
        size: side of the volume cube.
        observed_only: where at least half of a point's trilinear stencil is observed (weight > 0), interpolate
            the TSDF over the observed voxels only (their coefficients renormalised), so that an observed
            surface next to unobserved space is not pulled towards the unobserved ``tsdf = 1`` (for resampling a
            volume: thin observed parts survive); elsewhere, and for the weight, the plain interpolation.

    Returns:
        ``(tsdf, weight)``, each :math:`(*, N)` in the volume's dtype; multiply ``tsdf`` by the truncation for
        a distance.
    """
    check_shape(points, ["*", "N", "3"], "points")
    check_floating(points, "points")
    check_shape(tsdf, ["R", "R", "R"], "tsdf")
    R = tsdf.shape[0]
    lead = points.shape[:-1]
    p = points.to(tsdf.dtype).reshape(-1, 3)
    grid = (p * (2.0 / size)).flip(-1).view(1, -1, 1, 1, 3)  # grid_sample wants (z, y, x) for (D=x, H=y, W=z)
    gs = dict(mode="bilinear", padding_mode="zeros", align_corners=False)
    w = F.grid_sample(weight.to(tsdf.dtype)[None, None], grid, **gs).view(-1)
    if observed_only:
        seen = (weight > 0).to(tsdf.dtype)
        both = F.grid_sample(torch.stack([tsdf * seen, seen])[None], grid, **gs).view(2, -1)
        num, mass = both[0], both[1]
        # the unobserved part of the stencil, in or beyond the grid, reads tsdf = 1 in the plain interpolation
        t = torch.where(mass >= 0.5, num / mass.clamp_min(0.5), num + (1 - mass))
        return t.view(lead), w.view(lead)
    t = F.grid_sample(tsdf[None, None], grid, **gs).view(-1)
    # mass of the trilinear stencil that falls inside the grid; the rest reads tsdf = 1
    idx = p / (size / R) + (R / 2 - 0.5)
    inside = torch.minimum(idx + 1, R - idx).clamp(0, 1).prod(-1)
    return (t + (1 - inside)).view(lead), w.view(lead)


def tsdf_transform(
    tsdf: torch.Tensor, weight: torch.Tensor, R: torch.Tensor, t: torch.Tensor, s: float, size: float
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""The volumes in the frame :math:`p' = s R p + t`: resampled at the voxel centres :math:`c` of the same
    grid, ``tsdf'(c) = s * tsdf(R^T (c - t) / s)`` clipped to :math:`[-1, 1]` (a distance scales by ``s``, the
    truncation, in volume units, is the grid's) and the weight alike, by :func:`tsdf_sample` over the observed
    voxels only (thin observed parts are not eaten by the unobserved space beside them); a voxel whose
    stencil is less than half observed, and what falls outside the old cube, is unobserved (``tsdf = 1,
    weight = 0``).

    Args:
        tsdf, weight: :math:`(R, R, R)` the normalised TSDF and its weights.
        R, t, s: rotation :math:`(3, 3)`, translation :math:`(3,)` (volume units of the new frame) and scale.
        size: side of the cube (both frames).

    Returns:
        ``(tsdf', weight')``, each :math:`(R, R, R)` in ``tsdf``'s dtype and device.
    """
    res = tsdf.shape[0]
    axis = voxel_centers(res, size, tsdf.dtype, tsdf.device)
    centres = torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    R, t = R.to(centres), t.to(centres)
    back = ((centres - t) @ R) / s  # row vectors: (c - t) @ R = R^T (c - t)
    moved, w = tsdf_sample(tsdf, weight, back, size, observed_only=True)
    # the observed share of each stencil (outside the cube unobserved): under half, the voxel is unobserved,
    # else the edge of an observed band (a band of -1 behind a surface, then unobserved space) would read a
    # mix of the two with a positive weight, a surface that is not there
    unseen, _ = tsdf_sample((weight <= 0).to(tsdf.dtype), weight, back, size)
    seen = unseen <= 0.5
    moved = torch.where(seen, (moved * s).clamp(-1.0, 1.0), torch.ones_like(moved))
    w = torch.where(seen, w, torch.zeros_like(w))
    return moved.view(res, res, res), w.view(res, res, res)


#: the fused surface's occupancy logit per unit of normalised TSDF in :func:`fused_logits` (|tsdf| = 0.1, a tenth
#: of the truncation from the surface, reads as a logit of 1)
FUSED_LOGIT_SCALE = 10.0


def fused_logits(
    logits: torch.Tensor,
    tsdf: torch.Tensor,
    weight: torch.Tensor,
    points: torch.Tensor,
    size: float,
    full: float,
    depth: float = 0.5,
) -> torch.Tensor:
    r"""A completion's occupancy logits at ``points`` made to keep the fused surface where the volume saw it:
    where the weight is at least ``full`` and the normalised TSDF within ``(-depth, 1)`` (in front of the
    surface inside the truncation band, or up to ``depth`` truncations behind it), ``max(logits, -10 * tsdf)``;
    elsewhere ``logits`` unchanged (the TSDF and the weight read by :func:`tsdf_sample`). So the seen surface and
    a shell of ``depth`` truncations behind it are inside whatever the completion says, and the completion adds
    what the camera did not see; nothing it calls inside is removed. The shell is thinner than the band
    (``depth`` < 1) because the band behind a surface is not the object's thickness: a thin part seen from one
    side would grow to the whole band.

    Args:
        logits: :math:`(*, N)` occupancy logits (positive inside) at ``points``.
        tsdf, weight: :math:`(R, R, R)` the normalised TSDF and its weights.
        points: :math:`(*, N, 3)` points of the volume frame.
        size: side of the volume cube.
        full: the weight (observations) from which the fused surface is kept (> 0).
        depth: the shell kept behind the fused surface, in truncations (0 to 1).

    Returns:
        :math:`(*, N)` logits, ``logits``' dtype and device.
    """
    if not full > 0:
        raise ValueError(f"full: expected a weight > 0, got {full!r}")
    if not 0 <= depth <= 1:
        raise ValueError(f"depth: expected a fraction of the truncation in [0, 1], got {depth!r}")
    t, w = tsdf_sample(tsdf, weight, points.to(tsdf.device), size)
    t, w = t.to(logits), w.to(logits)
    seen = (w >= full) & (t > -depth) & (t < 1)
    return torch.where(seen, torch.maximum(logits, -FUSED_LOGIT_SCALE * t), logits)
