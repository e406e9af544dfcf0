r"""The bricks of the brick-culled TSDF integration (:func:`objmap.fusion.tsdf.tsdf_integrate`, whose module
docstring says how they are used): their shape, the offsets of their voxels, and the host-side (numpy) test of
which bricks a frame can change."""

from __future__ import annotations

import math

import numpy as np
import torch

__all__ = ["brick_offsets", "brick_shape", "visible_bricks"]


def brick_shape(resolution: int) -> tuple[int, int]:
    """Bricks of ``B x B x L`` voxels (``L`` along k, the contiguous axis): ``B`` the divisor of ``R`` nearest
    ``max(4, R / 32)``, ``L`` the divisor nearest ``2 B`` (longer rows gather and scatter faster; 4 x 4 x 8 was
    the fastest at 64^3 and 128^3 here). A resolution without a divisor is one brick."""

    def nearest(target: float) -> int:
        divisors = [b for b in range(2, resolution // 2 + 1) if resolution % b == 0]
        if not divisors:
            return resolution
        return min(divisors, key=lambda b: (abs(math.log(b / target)), -b))

    B = nearest(max(4.0, resolution / 32))
    return B, (nearest(2.0 * B) if B < resolution else B)


_OFFSETS: dict = {}


def brick_offsets(B: int, L: int, R: int, Gq: np.ndarray, dt: torch.dtype, dev: torch.device):
    """Offsets of the voxels of a ``B x B x L`` brick, in (i, j, k) order, from its first voxel:
    :math:`(3, B^2 L)` in ``grid_sample`` space (times z), and the :math:`(B^2,)` offsets of its rows."""
    key = (B, L, R, str(dev))
    if key not in _OFFSETS:
        ijk = np.stack(np.meshgrid(np.arange(B), np.arange(B), np.arange(L), indexing="ij")).reshape(3, -1)
        li, lj = np.meshgrid(np.arange(B), np.arange(B), indexing="ij")
        rows = torch.from_numpy(((li * R + lj) * (R // L)).reshape(-1)).to(dev)
        _OFFSETS[key] = (ijk.astype(np.float64), rows)
    ijk, local_row = _OFFSETS[key]
    return torch.from_numpy(Gq @ ijk).to(device=dev, dtype=dt), local_row


def visible_bricks(dk: np.ndarray, Gp: np.ndarray, gp0: np.ndarray, R: int, B: int, L: int) -> tuple[np.ndarray, bool]:
    """Flat indices of the bricks that may hold a voxel to update, and whether one may lie behind the camera.

    Runs on the host. A brick is kept when it is not wholly behind the camera and its projected bounding box
    (one pixel wider) holds a valid pixel whose depth exceeds the nearest z of the brick minus the truncation.
    The maximum depth over the box is read from a max-pyramid of the image (cells of 4, 8, 16, ... pixels) at
    the level where the box spans at most two cells in each direction.

    Args:
        dk: :math:`(H, W)` depth in truncation units, 0 where no measurement.
        Gp, gp0: voxel index -> ``kappa * (z u, z v, z)``, :math:`(3, 3)` and :math:`(3,)`.
        R, B, L: the grid and its bricks of ``B x B x L`` voxels.

    Returns:
        The flat indices (in the ``(R / B, R / B, R / L)`` grid of bricks) of the bricks to update, and whether
        one of them reaches behind the camera (then the voxels need a test of ``z > 0``).
    """
    H, W = dk.shape
    # brick boundaries (voxel index b * B - 1/2 along i and j, b * L - 1/2 along k) bound the voxel centres of
    # each brick: project that lattice to (u, v, z), then take the min / max over the 8 corners of each brick
    e_ij, e_k = np.arange(R // B + 1) * B - 0.5, np.arange(R // L + 1) * L - 0.5
    Ei, Ej, Ek = e_ij[None, :] * Gp[:, 0:1], e_ij[None, :] * Gp[:, 1:2], e_k[None, :] * Gp[:, 2:3] + gp0[:, None]
    Ei, Ej, Ek = Ei.astype(np.float32), Ej.astype(np.float32), Ek.astype(np.float32)  # margins cover the rounding
    P = Ei[:, :, None, None] + Ej[:, None, :, None] + Ek[:, None, None, :]  # (u z, v z, z) on the lattice
    with np.errstate(divide="ignore", invalid="ignore"):
        P[:2] /= P[2]
    lo, hi = _brick_reduce(P, np.minimum), _brick_reduce(P, np.maximum)  # (3, bricks): u, v, z
    zmin, zmax = lo[2], hi[2]
    in_front = zmin > 1e-9  # else the brick may cross the image plane: take the whole image
    # pixel range with one pixel of margin against rounding (the voxels take the nearest pixel); numpy
    # reductions over short axes are slow, hence one array per coordinate
    u0 = np.where(in_front, np.floor(np.clip(lo[0], -1, W) - 0.5), 0.0)
    u1 = np.where(in_front, np.floor(np.clip(hi[0], -1, W) + 1.5), W - 1.0)
    v0 = np.where(in_front, np.floor(np.clip(lo[1], -1, H) - 0.5), 0.0)
    v1 = np.where(in_front, np.floor(np.clip(hi[1], -1, H) + 1.5), H - 1.0)
    seen = (zmax > 0) & (u1 >= 0) & (u0 <= W - 1) & (v1 >= 0) & (v0 <= H - 1)
    u0, u1 = np.clip(u0, 0, W - 1).astype(np.int32), np.clip(u1, 0, W - 1).astype(np.int32)
    v0, v1 = np.clip(v0, 0, H - 1).astype(np.int32), np.clip(v1, 0, H - 1).astype(np.int32)
    # max-pyramid of the depth, cells of 4 x 4 pixels at level 0
    levels = [_max_pool2(_max_pool2(dk))]
    while levels[-1].size > 1:
        levels.append(_max_pool2(levels[-1]))
    offsets = np.cumsum([0] + [lv.size for lv in levels[:-1]]).astype(np.int32)
    widths = np.array([lv.shape[1] for lv in levels], dtype=np.int32)
    pyr = np.concatenate([lv.reshape(-1) for lv in levels])
    span = np.maximum(u1 - u0, v1 - v0)
    lvl = np.minimum(np.maximum(np.frexp(span.astype(np.float32))[1] - 2, 0), len(levels) - 1)
    sh = lvl + 2  # cells of 2**sh > span pixels: the box covers at most two in each direction
    off, wl = offsets[lvl], widths[lvl]
    r0, r1, x0, x1 = off + (v0 >> sh) * wl, off + (v1 >> sh) * wl, u0 >> sh, u1 >> sh
    box = np.maximum(np.maximum(pyr[r0 + x0], pyr[r0 + x1]), np.maximum(pyr[r1 + x0], pyr[r1 + x1]))
    sel = np.flatnonzero(seen & (box > np.maximum(zmin - 1.0 - 1e-3, 0.0)))
    return sel, bool((zmin[sel] <= 1e-9).any())


def _brick_reduce(a: np.ndarray, op) -> np.ndarray:
    """Reduce a :math:`(C, a + 1, b + 1, c + 1)` lattice over the 8 corners of each of its :math:`abc` cells."""
    a = op(a[:, :-1], a[:, 1:])
    a = op(a[:, :, :-1], a[:, :, 1:])
    return op(a[:, :, :, :-1], a[:, :, :, 1:]).reshape(a.shape[0], -1)


def _max_pool2(a: np.ndarray) -> np.ndarray:
    """2 x 2 max pooling of a non-negative image, the last row / column alone when the size is odd."""
    if a.shape[0] % 2:
        a = np.concatenate([a, np.zeros((1, a.shape[1]), a.dtype)], 0)
    if a.shape[1] % 2:
        a = np.concatenate([a, np.zeros((a.shape[0], 1), a.dtype)], 1)
    r = np.maximum(a[0::2], a[1::2])
    return np.maximum(r[:, 0::2], r[:, 1::2])
