r"""Reading a TSDF volume at points: trilinear samples of the normalised TSDF and the weight (conventions in
:mod:`objmap.fusion.tsdf`)."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from objmap.geometry.checks import check_floating, check_shape

__all__ = ["tsdf_sample"]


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
