r"""Image pyramids and sampling for the camera tracker: depth and intensity pyramids, intrinsics of a resized
image, luma, blur, gradients and bilinear sampling.

Conventions of :mod:`objmap.geometry.camera`: integer pixel coordinates are pixel centres, so halving an image
maps a centre :math:`c` to :math:`(c + 0.5) / 2 - 0.5` (:func:`scale_intrinsics`). Images are :math:`(H, W)`
tensors, finest level first in every pyramid.
"""

from __future__ import annotations

import math

import kornia
import torch
import torch.nn.functional as F

__all__ = [
    "scale_intrinsics",
    "depth_pyramid",
    "box_smooth_depth",
    "to_gray",
    "gaussian_blur",
    "image_pyramid",
    "with_gradients",
    "sample_bilinear",
]


def scale_intrinsics(K: torch.Tensor, sx: float, sy: float | None = None) -> torch.Tensor:
    r"""Intrinsics of the image resized by ``(sx, sy)`` with pixel centres kept: :math:`c' = (c + 0.5) s - 0.5`."""
    sy = sx if sy is None else sy
    K2 = K.clone()
    K2[0, 0] = K[0, 0] * sx
    K2[0, 1] = K[0, 1] * sx
    K2[1, 1] = K[1, 1] * sy
    K2[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K2[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K2


def depth_pyramid(depth: torch.Tensor, mask: torch.Tensor, levels: int, rel_tol: float = 0.03) -> list:
    r"""Depth pyramid by 2 x 2 block means of consistent valid depths, finest level first.

    A coarse pixel is valid when at least two of its four fine pixels are valid (``mask``) and the spread
    :math:`\max - \min` of the valid ones is at most ``rel_tol`` times their mean (no averaging across depth
    edges); its depth is their mean. Odd sizes drop the last row / column.

    Args:
        depth: :math:`(H, W)` depth, finite where ``mask``.
        mask: :math:`(H, W)` bool, the usable pixels.
        levels: number of levels (1 = the input).
        rel_tol: relative depth spread tolerated inside a block.

    Returns:
        A list of ``(depth, mask)`` pairs, level 0 the input, level ``l`` of size :math:`(H / 2^l, W / 2^l)`.
    """
    out = [(torch.where(mask, depth, torch.zeros_like(depth)), mask)]
    for _ in range(1, levels):
        d, m = out[-1]
        H, W = (d.shape[0] // 2) * 2, (d.shape[1] // 2) * 2

        db, mb = _blocks(d, H, W), _blocks(m, H, W)
        n = mb.sum(-1)
        mean = db.sum(-1) / n.clamp_min(1)  # invalid pixels hold 0
        hi = torch.where(mb, db, torch.full_like(db, -math.inf)).amax(-1)
        lo = torch.where(mb, db, torch.full_like(db, math.inf)).amin(-1)
        ok = (n >= 2) & (hi - lo <= rel_tol * mean)
        out.append((torch.where(ok, mean, torch.zeros_like(mean)), ok))
    return out


def _blocks(x: torch.Tensor, H: int, W: int) -> torch.Tensor:
    """The 2 x 2 blocks of ``x[:H, :W]`` (``H``, ``W`` even) as :math:`(H / 2, W / 2, 4)`."""
    return x[:H, :W].reshape(H // 2, 2, W // 2, 2).permute(0, 2, 1, 3).reshape(H // 2, W // 2, 4)


def box_smooth_depth(depth: torch.Tensor, mask: torch.Tensor, radius: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Normalised box filter of the valid depths: ``(smoothed, valid)``, holes inside the box filled."""
    if radius <= 0:
        return depth, mask
    k = 2 * radius + 1
    m = mask.to(depth.dtype)[None, None]
    num = F.avg_pool2d((depth * mask)[None, None], k, 1, radius, count_include_pad=False)[0, 0]
    den = F.avg_pool2d(m, k, 1, radius, count_include_pad=False)[0, 0]
    ok = den > 0.3
    return torch.where(ok, num / den.clamp_min(1e-6), torch.zeros_like(depth)), ok


def to_gray(rgb: torch.Tensor) -> torch.Tensor:
    """Luma in [0, 1] of an :math:`(H, W, 3)` uint8 or [0, 1] float image (kornia, ITU-R BT.601 weights)."""
    x = rgb.float() / 255.0 if rgb.dtype == torch.uint8 else rgb.float()
    return kornia.color.rgb_to_grayscale(x.movedim(-1, 0))[0]


def gaussian_blur(img: torch.Tensor, sigma: float) -> torch.Tensor:
    """Gaussian blur of an :math:`(H, W)` image (kornia; radius ``ceil(2 sigma)``, replicated border)."""
    if sigma <= 0:
        return img
    r = max(1, int(math.ceil(2 * sigma)))
    return kornia.filters.gaussian_blur2d(img[None, None], 2 * r + 1, (sigma, sigma), border_type="replicate")[0, 0]


def image_pyramid(img: torch.Tensor, levels: int, blur: float = 0.0) -> list[torch.Tensor]:
    """Blurred by ``blur`` pixels, then 2 x 2 block means, finest first: level ``l`` is :math:`(H/2^l, W/2^l)`.

    Not kornia's ``build_pyramid``: its ``pyrdown`` blurs every level again with a 5 x 5 binomial kernel before
    halving, so its levels are not these (on the demo's first image, intensities in [0, 1]: up to 0.07 apart
    at level 1 and 0.14 at level 2, 0.005 and 0.012 on average). The demo's tracking was as good with it
    (``bench/bench_camera_tracking.py``, 60 frames: ATE 0.29 / 0.45 cm RMSE / max either way), so it is kept
    for an unchanged behaviour, not for accuracy.
    """
    out = [gaussian_blur(img, blur)]
    for _ in range(1, levels):
        out.append(F.avg_pool2d(out[-1][None, None], 2)[0, 0])
    return out


def with_gradients(img: torch.Tensor) -> torch.Tensor:
    """:math:`(3, H, W)`: the image and its central-difference gradients along u and v (per pixel).

    kornia's ``spatial_gradient`` in ``"diff"`` mode, normalised: :math:`(I(u + 1) - I(u - 1)) / 2`, the border
    replicated."""
    g = kornia.filters.spatial_gradient(img[None, None], mode="diff")[0, 0]
    return torch.cat([img[None], g])


def sample_bilinear(img: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Sample :math:`(C, H, W)` at pixel coordinates ``u``, ``v`` :math:`(N,)` (border clamped): :math:`(N, C)`."""
    C, H, W = img.shape
    gx = (2 * u + 1) / W - 1
    gy = (2 * v + 1) / H - 1
    grid = torch.stack([gx, gy], -1).view(1, 1, -1, 2).to(img.dtype)
    out = F.grid_sample(img[None], grid, mode="bilinear", padding_mode="border", align_corners=False)
    return out[0, :, 0].T
