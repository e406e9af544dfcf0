r"""A small 3D UNet (Çiçek et al., MICCAI 2016) for feature volumes over a TSDF grid.

``L`` levels with ``channels[l]`` feature maps each; every level is ``convs_per_level`` blocks of
``Conv3d(3x3x3) -> norm -> ReLU``; max-pooling by 2 between levels, up-sampling by 2 (nearest or
trilinear) and concatenation with the encoder's features on the way back, a final ``1x1x1`` convolution to
``out_channels``; optionally a space-to-depth stem (``patch``) that runs the whole net on a coarser grid, and
optionally coarser *context* levels below the deepest one whose output is added to the deepest level's
features through a zero-initialised ``1x1x1`` convolution, so that a net grown by context levels starts as
the net without them (a trained UNet gains a wider receptive field without losing what it learnt).
The output has the input's spatial size, so its voxels are the input's voxels (the layout of
:mod:`objmap.fusion.tsdf` is kept: the first spatial axis runs along x).

Cost on one CPU core (measured with a 32^3 input, batch 16, forward and backward, float32, torch 2.13, on a
2-core machine shared with ~8 other jobs, so absolute times are inflated): ``channels=(16, 32, 64)`` with
``convs_per_level=(1, 2, 2)`` at full resolution ~3.4 s, the same behind a ``patch=2`` space-to-depth stem
~1.0 s; trilinear up-sampling costs ~10% more than nearest. :mod:`objmap.networks.completion` uses the stem.
"""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from objmap.geometry.checks import check_shape

__all__ = ["UNet3D", "conv_block"]


def _norm(kind: str, channels: int, groups: int) -> nn.Module:
    if kind == "group":
        g = min(groups, channels)
        while channels % g:
            g -= 1
        return nn.GroupNorm(g, channels)
    if kind == "batch":
        return nn.BatchNorm3d(channels)
    if kind == "none":
        return nn.Identity()
    raise ValueError(f"norm: expected 'group', 'batch' or 'none', got {kind!r}")


def conv_block(
    in_channels: int, out_channels: int, n_convs: int, norm: str = "group", groups: int = 8
) -> nn.Sequential:
    """``n_convs`` times ``Conv3d(3, padding=1) -> norm -> ReLU``, the first from ``in_channels``."""
    layers: list[nn.Module] = []
    for i in range(n_convs):
        c_in = in_channels if i == 0 else out_channels
        layers += [
            nn.Conv3d(c_in, out_channels, 3, padding=1, bias=norm == "none"),
            _norm(norm, out_channels, groups),
            nn.ReLU(inplace=True),
        ]
    return nn.Sequential(*layers)


class UNet3D(nn.Module):
    r"""3D UNet: :math:`(B, C_{in}, D, H, W) \to (B, C_{out}, D, H, W)`.

    Args:
        in_channels: input channels.
        out_channels: output channels (a final ``1x1x1`` convolution, no activation).
        channels: feature maps per level, finest first (``len(channels)`` levels, at least 1).
        convs_per_level: convolutions per encoder block, an int for every level or one per level (finest
            first).
        decoder_convs_per_level: convolutions per decoder block (levels ``0 .. L-2``, finest first), an int
            or one per level; ``None``: as the encoder. 0 is allowed: that level only concatenates the
            up-sampled features with its skip (at the finest level the ``1x1x1`` head then mixes them, which
            saves the most expensive convolution of the net).
        norm: ``"group"`` (GroupNorm, independent of the batch: the mapper runs one volume at a time),
            ``"batch"`` or ``"none"``.
        groups: GroupNorm groups (at most the channels of the layer).
        up_mode: ``"nearest"`` or ``"trilinear"`` up-sampling (nearest is several times cheaper on the CPU).
        context_channels: feature maps of extra levels below the deepest one (finest first; empty: none).
            Each is max-pooling by 2 and ``convs_per_level[-1]`` convolutions; on the way back each is
            up-sampled, concatenated with the level above and convolved, and the result enters the deepest
            level as a residual, ``h + conv1x1(context)``, with the ``1x1x1`` weights starting at zero. At 64^3
            behind ``patch=2``, three levels end at 8^3 voxels, where a 3x3x3 kernel spans an eighth of the
            cube; one context level of 4^3 sees all of it.
        patch: side ``p`` of a space-to-depth stem: the input's ``p x p x p`` blocks of voxels become the
            ``p^3 C_in`` channels of one voxel of the first level, and the head's ``p^3 C_out`` channels are put
            back into ``p x p x p`` output voxels (pixel shuffle), so the output keeps the input's resolution
            while the convolutions run on a grid ``p`` times coarser (``p^3`` times fewer voxels).

    Raises:
        ValueError: an empty ``channels``, a non-positive count, an unknown ``norm``.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        channels: Sequence[int] = (16, 32, 64),
        convs_per_level: int | Sequence[int] = 2,
        norm: str = "group",
        groups: int = 8,
        decoder_convs_per_level: int | Sequence[int] | None = None,
        up_mode: str = "nearest",
        patch: int = 1,
        context_channels: Sequence[int] = (),
    ) -> None:
        super().__init__()
        channels = [int(c) for c in channels]
        if not channels or min(channels) < 1 or in_channels < 1 or out_channels < 1:
            raise ValueError(
                f"channels: expected a non-empty list of positive channel counts and positive in/out channels, "
                f"got channels={channels}, in_channels={in_channels}, out_channels={out_channels}"
            )
        n = len(channels)

        def per_level(value, count: int, name: str, minimum: int) -> list[int]:
            out = [int(value)] * count if isinstance(value, int) else [int(c) for c in value]
            if len(out) != count or (out and min(out) < minimum):
                raise ValueError(f"{name}: expected an int >= {minimum} or {count} of them, got {value}")
            return out

        convs = per_level(convs_per_level, n, "convs_per_level", 1)
        dec = convs[: n - 1] if decoder_convs_per_level is None else decoder_convs_per_level
        dec = per_level(dec, n - 1, "decoder_convs_per_level", 0)
        if up_mode not in ("nearest", "trilinear"):
            raise ValueError(f"up_mode: expected 'nearest' or 'trilinear', got {up_mode!r}")
        _norm(norm, channels[0], groups)  # validates the kind
        if int(patch) < 1:
            raise ValueError(f"patch: expected an integer >= 1, got {patch}")
        self.levels, self.up_mode, self.patch, self.out_channels = n, up_mode, int(patch), int(out_channels)
        self.down = nn.ModuleList()
        c_prev = in_channels * self.patch**3
        for c, k in zip(channels, convs):
            self.down.append(conv_block(c_prev, c, k, norm, groups))
            c_prev = c
        self.up = nn.ModuleList()
        for lvl in range(n - 2, -1, -1):
            c_in = c_prev + channels[lvl]
            if dec[lvl] == 0:
                self.up.append(nn.Identity())
                c_prev = c_in
            else:
                self.up.append(conv_block(c_in, channels[lvl], dec[lvl], norm, groups))
                c_prev = channels[lvl]
        self.head = nn.Conv3d(c_prev, out_channels * self.patch**3, 1)
        context = [int(c) for c in context_channels]
        if context and min(context) < 1:
            raise ValueError(f"context_channels: expected positive channel counts, got {context}")
        self.context_down, self.context_up = nn.ModuleList(), nn.ModuleList()
        self.context_out = None
        if context:
            widths = [channels[-1], *context]
            for c_in, c in zip(widths[:-1], widths[1:]):
                self.context_down.append(conv_block(c_in, c, convs[-1], norm, groups))
            for lvl in range(len(context) - 1, 0, -1):  # back up to the finest context level
                self.context_up.append(conv_block(context[lvl] + context[lvl - 1], context[lvl - 1], 1, norm, groups))
            self.context_out = nn.Conv3d(context[0], channels[-1], 1)
            nn.init.zeros_(self.context_out.weight)
            nn.init.zeros_(self.context_out.bias)
        self.context_levels = len(context)

    @property
    def divisor(self) -> int:
        """The spatial sizes must be multiples of this (``patch * 2 ** (levels - 1 + context levels)``)."""
        return self.patch * 2 ** (self.levels - 1 + self.context_levels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        r""":math:`(B, C_{in}, D, H, W) \to (B, C_{out}, D, H, W)`, ``D, H, W`` multiples of :attr:`divisor`."""
        check_shape(x, ["B", "C", "D", "H", "W"], "x")
        if any(s % self.divisor for s in x.shape[2:]):
            raise ValueError(
                f"x: expected spatial sizes that are multiples of {self.divisor} for {self.levels} levels, "
                f"got {tuple(x.shape[2:])}"
            )
        p = self.patch
        B, C, D, H, W = x.shape
        h = x
        if p > 1:  # space to depth: (B, C, D, H, W) -> (B, C p^3, D/p, H/p, W/p)
            h = h.reshape(B, C, D // p, p, H // p, p, W // p, p).permute(0, 1, 3, 5, 7, 2, 4, 6)
            h = h.reshape(B, C * p**3, D // p, H // p, W // p)
        skips = []
        for i, block in enumerate(self.down):
            if i > 0:
                h = F.max_pool3d(h, 2)
            h = block(h)
            skips.append(h)
        if self.context_out is not None:
            ctx = [h]
            for block in self.context_down:
                ctx.append(block(F.max_pool3d(ctx[-1], 2)))
            c = ctx[-1]
            for j, block in enumerate(self.context_up):
                skip = ctx[-2 - j]
                c = block(torch.cat([F.interpolate(c, size=skip.shape[2:], mode="nearest"), skip], 1))
            c = F.interpolate(c, size=h.shape[2:], mode="nearest")
            h = h + self.context_out(c)
        for j, block in enumerate(self.up):
            skip = skips[-2 - j]
            if self.up_mode == "nearest":
                h = F.interpolate(h, size=skip.shape[2:], mode="nearest")
            else:
                h = F.interpolate(h, size=skip.shape[2:], mode="trilinear", align_corners=False)
            h = block(torch.cat([h, skip], 1))
        h = self.head(h)
        if p > 1:  # depth to space, the inverse of the stem's reshape
            C = self.out_channels
            h = h.reshape(B, C, p, p, p, D // p, H // p, W // p).permute(0, 1, 5, 2, 6, 3, 7, 4)
            h = h.reshape(B, C, D, H, W)
        return h
