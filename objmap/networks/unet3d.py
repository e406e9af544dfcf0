r"""A small 3D UNet (Çiçek et al., MICCAI 2016) for feature volumes over a TSDF grid.

``L`` levels with ``channels[l]`` feature maps each; every level is ``convs_per_level`` blocks of
``Conv3d(3x3x3) -> norm -> ReLU``; max-pooling by 2 between levels, trilinear up-sampling by 2 and
concatenation with the encoder's features on the way back, a final ``1x1x1`` convolution to ``out_channels``.
The output has the input's spatial size, so its voxels are the input's voxels (the layout of
:mod:`objmap.fusion.tsdf` is kept: the first spatial axis runs along x).

Cost on one CPU core (measured with a 32^3 input, batch 16, forward and backward, torch 2.13, shared machine):
``channels=(16, 32, 64)`` with two convolutions per level is ~0.5 s a volume; one convolution per level at the
full resolution level and ``(8, 16, 32)`` brings it under 0.1 s (see :mod:`objmap.networks.completion` for
the settings the shipped networks use).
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


def conv_block(in_channels: int, out_channels: int, n_convs: int, norm: str = "group", groups: int = 8) -> nn.Sequential:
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
        convs_per_level: convolutions per block, an int for every level or one per level (finest first);
            the decoder block of a level has as many as its encoder block.
        norm: ``"group"`` (GroupNorm, independent of the batch: the mapper runs one volume at a time),
            ``"batch"`` or ``"none"``.
        groups: GroupNorm groups (at most the channels of the layer).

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
    ) -> None:
        super().__init__()
        channels = [int(c) for c in channels]
        if not channels or min(channels) < 1 or in_channels < 1 or out_channels < 1:
            raise ValueError(
                f"channels: expected a non-empty list of positive channel counts and positive in/out channels, "
                f"got channels={channels}, in_channels={in_channels}, out_channels={out_channels}"
            )
        n = len(channels)
        convs = [int(convs_per_level)] * n if isinstance(convs_per_level, int) else [int(c) for c in convs_per_level]
        if len(convs) != n or min(convs) < 1:
            raise ValueError(f"convs_per_level: expected a positive int or {n} positive ints, got {convs_per_level}")
        _norm(norm, channels[0], groups)  # validates the kind
        self.levels = n
        self.down = nn.ModuleList()
        c_prev = in_channels
        for c, k in zip(channels, convs):
            self.down.append(conv_block(c_prev, c, k, norm, groups))
            c_prev = c
        self.up = nn.ModuleList()
        for lvl in range(n - 2, -1, -1):
            self.up.append(conv_block(channels[lvl + 1] + channels[lvl], channels[lvl], convs[lvl], norm, groups))
        self.head = nn.Conv3d(channels[0], out_channels, 1)

    @property
    def divisor(self) -> int:
        """The spatial sizes must be multiples of this (``2 ** (levels - 1)``)."""
        return 2 ** (self.levels - 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` :math:`(B, C_{in}, D, H, W)`, ``D, H, W`` multiples of :attr:`divisor` -> :math:`(B, C_{out}, D, H, W)`."""
        check_shape(x, ["B", "C", "D", "H", "W"], "x")
        if any(s % self.divisor for s in x.shape[2:]):
            raise ValueError(
                f"x: expected spatial sizes that are multiples of {self.divisor} for {self.levels} levels, "
                f"got {tuple(x.shape[2:])}"
            )
        skips = []
        h = x
        for i, block in enumerate(self.down):
            if i > 0:
                h = F.max_pool3d(h, 2)
            h = block(h)
            skips.append(h)
        for j, block in enumerate(self.up):
            skip = skips[-2 - j]
            h = F.interpolate(h, size=skip.shape[2:], mode="trilinear", align_corners=False)
            h = block(torch.cat([h, skip], 1))
        return self.head(h)
