r"""The shape completion network :math:`F_1` (eq. conv-onet) and the ConvONet-style baseline.

:class:`CompletionNet` is the paper's posterior node: a fused partial TSDF volume and its weight volume
(canonical frame, conventions of :mod:`objmap.fusion.tsdf`) are encoded by two 3D UNets
(:class:`~objmap.networks.unet3d.UNet3D`) into a feature volume :math:`\theta_t` (32 channels) and a
confidence volume :math:`\theta_c` (1 channel); at a canonical query point :math:`v` both are sampled
trilinearly and concatenated with :math:`v` and the instance latent code :math:`z_1 \in \mathbb{R}^{32}`; three
fully connected ResNet blocks decode the occupancy logit,

.. math:: o = F_1(v, \theta_t[v], \theta_c[v], z_1) = \sigma(\text{logit}).

:meth:`CompletionNet.encode` runs the UNets once per volume and :meth:`CompletionNet.decode` queries the
features at any number of points (the mapper encodes once per frame and decodes for every residual).

:class:`ConvONet` is the learned baseline of the paper's experiments (Peng et al., ECCV 2020, the grid
variant): the accumulated partial point cloud alone (no TSDF, no weight, no latent code) -> PointNet with
local pooling -> per-point features averaged into the voxels of the same grid -> 3D UNet -> trilinear sampling
-> the same decoder.

Grid layout (both nets): a cube of side ``volume_size`` centred at the canonical origin, ``resolution``
voxels a side, values at the voxel centres, the first array axis along x, the second along y, the third along z
(Open3D's layout, as :mod:`objmap.fusion.tsdf`); :func:`sample_volume` reads it like
:func:`~objmap.fusion.sampling.tsdf_sample` (``grid_sample`` with ``align_corners=False`` and the coordinates
reversed to ``(z, y, x)``), continuing the grid by its border values outside the cube.

Unobserved voxels of a fused volume hold ``tsdf = 1`` (the value of free space) with ``weight = 0``; the
weight is the only thing that tells them apart, which is why :math:`\theta_c` exists. The weight enters
normalised, :math:`\min(w, w_{max}) / w_{max}`.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from objmap.geometry.checks import check_floating, check_shape
from objmap.networks.blocks import FourierFeatures
from objmap.networks.unet3d import UNet3D

__all__ = [
    "CompletionFeatures",
    "CompletionNet",
    "ConvONet",
    "LocalPointNet",
    "OccupancyDecoder",
    "ResnetBlockFC",
    "sample_volume",
    "scatter_mean_to_grid",
    "voxel_index",
]


# ------------------------------------------------------------------------------------------------ functions
def sample_volume(volume: torch.Tensor, points: torch.Tensor, size: float) -> torch.Tensor:
    r"""Trilinear lookup of a feature volume at points of its cube (values at the voxel centres).

    Args:
        volume: :math:`(B, C, R, R, R)` features, ``volume[b, :, i, j, k]`` at the centre of voxel
            :math:`(x_i, y_j, z_k)`, :math:`x_i = -size/2 + (i + 1/2)\,size/R` (the layout of
            :mod:`objmap.fusion.tsdf`).
        points: :math:`(B, N, 3)` points in the volume's frame.
        size: side of the cube (centred at the origin).

    Returns:
        :math:`(B, N, C)` features; beyond the outermost voxel centres the border values are continued.
    """
    B, C = volume.shape[:2]
    N = points.shape[1]
    dt = torch.promote_types(volume.dtype, torch.float32)  # never sample at bfloat16 coordinates (autocast)
    grid = (points.to(dt) * (2.0 / size)).flip(-1).reshape(B, N, 1, 1, 3)
    out = F.grid_sample(volume.to(dt), grid, mode="bilinear", padding_mode="border", align_corners=False)
    return out.reshape(B, C, N).transpose(1, 2)


def voxel_index(points: torch.Tensor, resolution: int, size: float) -> torch.Tensor:
    """Flat index ``(i * R + j) * R + k`` of the voxel holding each point :math:`(*, 3)` (clamped into the grid)."""
    ijk = torch.floor((points + size / 2) * (resolution / size)).long().clamp(0, resolution - 1)
    return (ijk[..., 0] * resolution + ijk[..., 1]) * resolution + ijk[..., 2]


def scatter_mean_to_grid(
    features: torch.Tensor, index: torch.Tensor, valid: torch.Tensor, n_cells: int
) -> torch.Tensor:
    r"""Mean of the valid points' features per cell, channels first.

    Args:
        features: :math:`(B, N, C)`.
        index: :math:`(B, N)` cell of each point in ``[0, n_cells)``.
        valid: :math:`(B, N)` bool, the points that count (the others may hold anything, NaN included).
        n_cells: number of cells.

    Returns:
        :math:`(B, C, n\_cells)`, zero in cells without a valid point.
    """
    sums, counts = _scatter_sum(features, index, valid, n_cells)
    return sums / counts.clamp_min(1.0)[:, None, :]


def _scatter_sum(features: torch.Tensor, index: torch.Tensor, valid: torch.Tensor, n_cells: int):
    r"""Per-cell sums :math:`(B, C, n\_cells)` of the valid points' features and counts :math:`(B, n\_cells)`."""
    features = features.to(torch.promote_types(features.dtype, torch.float32))  # exact counts and sums
    B, N, C = features.shape
    zero = torch.zeros((), dtype=features.dtype, device=features.device)
    src = torch.where(valid[..., None], features, zero).transpose(1, 2)  # (B, C, N)
    idx = torch.where(valid, index, torch.zeros_like(index))
    sums = features.new_zeros(B, C, n_cells).scatter_add_(2, idx[:, None, :].expand(B, C, N), src)
    counts = features.new_zeros(B, n_cells).scatter_add_(1, idx, valid.to(features.dtype))
    return sums, counts


def _local_mean(features: torch.Tensor, cell: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """:math:`(B, N, C)`: at each point, the mean of the valid points' features over its cell.

    ``cell`` :math:`(B N,)` is a compact cell id per point (from ``torch.unique(..., return_inverse=True)``),
    so the sums live in a table of the occupied cells only, not in a dense grid.
    """
    features = features.to(torch.promote_types(features.dtype, torch.float32))  # exact counts and sums
    B, N, C = features.shape
    n = int(cell.max()) + 1 if cell.numel() else 0
    w = valid.reshape(-1, 1).to(features.dtype)
    flat = torch.where(valid.reshape(-1, 1), features.reshape(-1, C), torch.zeros((), dtype=features.dtype))
    sums = features.new_zeros(n, C).index_add_(0, cell, flat)
    counts = features.new_zeros(n, 1).index_add_(0, cell, w)
    return (sums / counts.clamp_min(1.0))[cell].reshape(B, N, C)


# ------------------------------------------------------------------------------------------------ blocks
class ResnetBlockFC(nn.Module):
    """Fully connected ResNet block ``x + fc1(relu(fc0(relu(x))))`` (a linear shortcut when widths differ)."""

    def __init__(self, in_dim: int, out_dim: int | None = None, hidden: int | None = None) -> None:
        super().__init__()
        out_dim = in_dim if out_dim is None else out_dim
        hidden = min(in_dim, out_dim) if hidden is None else hidden
        self.fc0 = nn.Linear(in_dim, hidden)
        self.fc1 = nn.Linear(hidden, out_dim)
        self.shortcut = nn.Linear(in_dim, out_dim, bias=False) if in_dim != out_dim else None
        nn.init.zeros_(self.fc1.weight)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        dx = self.fc1(F.relu(self.fc0(F.relu(x))))
        return (x if self.shortcut is None else self.shortcut(x)) + dx


class OccupancyDecoder(nn.Module):
    r"""Occupancy logit from a per-point conditioning vector, :math:`(*, D) \to (*)`.

    ``n_blocks`` :class:`ResnetBlockFC` of width ``hidden``; before each block the input vector is projected
    and added (ConvONet's local decoder, with the concatenated inputs as its conditioning).
    """

    def __init__(self, in_dim: int, hidden: int = 64, n_blocks: int = 3) -> None:
        super().__init__()
        if n_blocks < 1 or hidden < 1:
            raise ValueError(f"n_blocks and hidden: expected positive, got {n_blocks} and {hidden}")
        self.fc_c = nn.ModuleList(nn.Linear(in_dim, hidden) for _ in range(n_blocks))
        self.blocks = nn.ModuleList(ResnetBlockFC(hidden) for _ in range(n_blocks))
        self.fc_out = nn.Linear(hidden, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.fc_c[0](x)
        for i, block in enumerate(self.blocks):
            if i > 0:
                h = h + self.fc_c[i](x)
            h = block(h)
        return self.fc_out(F.relu(h))[..., 0]


class LocalPointNet(nn.Module):
    r"""ConvONet's ResNet PointNet with local pooling: per-point features, after each block concatenated with
    the mean of the block's features over the point's voxel, :math:`(B, N, 3) \to (B, N, C)`.

    Args:
        out_dim: features per point.
        hidden: width of the blocks.
        n_blocks: ResNet blocks.
        resolution, size: the pooling grid.
    """

    def __init__(self, out_dim: int, hidden: int = 32, n_blocks: int = 3, resolution: int = 32, size: float = 1.1):
        super().__init__()
        self.resolution, self.size = int(resolution), float(size)
        self.fc_pos = nn.Linear(3, 2 * hidden)
        self.blocks = nn.ModuleList(ResnetBlockFC(2 * hidden, hidden) for _ in range(n_blocks))
        self.fc_out = nn.Linear(hidden, out_dim)

    def forward(self, points: torch.Tensor, valid: torch.Tensor, index: torch.Tensor | None = None) -> torch.Tensor:
        """``points`` :math:`(B, N, 3)`, ``valid`` :math:`(B, N)` bool (invalid points are not pooled), optional
        voxel ``index`` :math:`(B, N)` -> :math:`(B, N, C)`."""
        if index is None:
            index = voxel_index(points, self.resolution, self.size)
        n_cells = self.resolution**3
        batch = torch.arange(points.shape[0], device=points.device)[:, None] * n_cells
        cell = torch.where(valid, index + batch, torch.full_like(index, -1)).reshape(-1)
        cell = torch.unique(cell, return_inverse=True)[1]  # compact ids of the occupied cells
        h = self.fc_pos(points)
        for i, block in enumerate(self.blocks):
            if i > 0:
                h = torch.cat([h, _local_mean(h, cell, valid)], -1)
            h = block(h)
        return self.fc_out(h)


# ------------------------------------------------------------------------------------------------ F1
class CompletionFeatures(NamedTuple):
    r"""The encoded posterior node of one or more objects.

    Attributes:
        theta_t: :math:`(B, 32, R, R, R)` TSDF feature volume.
        theta_c: :math:`(B, 1, R, R, R)` TSDF confidence volume.
    """

    theta_t: torch.Tensor
    theta_c: torch.Tensor


def _batch_volume(x: torch.Tensor, name: str, resolution: int) -> tuple[torch.Tensor, bool]:
    """``(B, R, R, R)`` view of a ``(R, R, R)`` or ``(B, R, R, R)`` volume, and whether it was unbatched."""
    check_floating(x, name)
    if x.dim() == 3:
        check_shape(x, [resolution] * 3, name)
        return x[None], True
    check_shape(x, ["B", resolution, resolution, resolution], name)
    return x, False


def _encoding(n_frequencies: int) -> tuple[nn.Module | None, int]:
    if n_frequencies < 0:
        raise ValueError(f"n_frequencies: expected >= 0, got {n_frequencies}")
    if n_frequencies == 0:
        return None, 3
    enc = FourierFeatures(n_frequencies)
    return enc, enc.out_dim


class CompletionNet(nn.Module):
    r""":math:`F_1`: occupancy of a canonical point from the fused TSDF, its weights and a latent code.

    Args:
        resolution: voxels a side of the input volumes (a multiple of ``2 ** (len(channels) - 1)``).
        volume_size: side of the canonical cube the volumes cover (centred at the origin).
        feature_dim: channels of :math:`\theta_t` (32 in the paper).
        confidence_dim: channels of :math:`\theta_c` (1 in the paper).
        latent_dim: size of :math:`z_1` (32 in the paper).
        channels, convs_per_level, decoder_convs_per_level: the TSDF UNet (see
            :class:`~objmap.networks.unet3d.UNet3D`).
        weight_channels, weight_convs_per_level: the weight UNet.
        patch: space-to-depth stem of both UNets (2: their convolutions run at half the resolution, the
            outputs keep the full one; 8 times cheaper than ``patch=1`` for the same channels).
        hidden, n_blocks: the decoder (``n_blocks`` fully connected ResNet blocks of width ``hidden``).
        n_frequencies: Fourier features of :math:`v` in the decoder input (0: :math:`v` itself).
        weight_max: the weight enters as :math:`\min(w, w_{max}) / w_{max}`.
        observed_channel: also give the TSDF UNet the observed mask (``weight > 0``) as a second channel
            (off: the paper's split, where only :math:`\theta_c` sees the weights). Measured with the
            shipped recipe (``experiment=completion_ship``): on, the 50 test chairs' IoU at one view went from
            0.622 to 0.643 (unobserved voxels hold ``tsdf = 1`` like observed free space, and only the
            1-channel :math:`\theta_c` tells them apart otherwise), but in the mapper's volumes (many frames
            fused with estimated poses) its completions fell below the raw TSDF on two of three demo chairs, so
            the shipped weights keep it off.
        norm: normalisation of the UNets (``"group"``, ``"batch"``, ``"none"``).
        context_channels: coarser context levels of the TSDF UNet below its deepest (see
            :class:`~objmap.networks.unet3d.UNet3D`; empty: none). Their output enters through a
            zero-initialised convolution, so weights trained without them start a net with them unchanged
            (``train.py init_weights=...`` allows adding them).
        mirror_input: also give both UNets the input mirrored in x (the canonical frame's left-right axis,
            the first array axis) as a second channel: most chairs are symmetric about the plane ``x = 0`` of
            the canonical frame (bounding-box centre, front +z), so one view's far side is often its near
            side mirrored; the UNets learn where to trust it. Weights trained without it start a net with it
            unchanged (``train.py init_weights=...`` starts the mirrored channels' kernels at zero).

    Example:
        >>> net = CompletionNet()
        >>> feats = net.encode(tsdf, weight)  # doctest: +SKIP
        >>> logits = net.decode(feats, points, z1)  # doctest: +SKIP
    """

    def __init__(
        self,
        resolution: int = 32,
        volume_size: float = 1.1,
        feature_dim: int = 32,
        confidence_dim: int = 1,
        latent_dim: int = 32,
        channels: Sequence[int] = (16, 32, 64),
        convs_per_level: int | Sequence[int] = (1, 2, 2),
        decoder_convs_per_level: int | Sequence[int] | None = 1,
        weight_channels: Sequence[int] = (8, 16),
        weight_convs_per_level: int | Sequence[int] = 1,
        patch: int = 2,
        hidden: int = 64,
        n_blocks: int = 3,
        n_frequencies: int = 0,
        weight_max: float = 10.0,
        observed_channel: bool = False,
        norm: str = "group",
        context_channels: Sequence[int] = (),
        mirror_input: bool = False,
    ) -> None:
        super().__init__()
        if not volume_size > 0:
            raise ValueError(f"volume_size: expected > 0, got {volume_size}")
        if not weight_max > 0:
            raise ValueError(f"weight_max: expected > 0, got {weight_max}")
        if not isinstance(mirror_input, bool):
            raise ValueError(f"mirror_input: expected true or false, got {mirror_input!r}")
        if latent_dim < 0 or feature_dim < 1 or confidence_dim < 1:
            raise ValueError(
                f"feature_dim, confidence_dim, latent_dim: expected >= 1, >= 1, >= 0, got "
                f"{feature_dim}, {confidence_dim}, {latent_dim}"
            )
        as_list = lambda c: c if isinstance(c, int) else [int(x) for x in c]  # noqa: E731
        self.config = dict(
            resolution=int(resolution),
            volume_size=float(volume_size),
            feature_dim=int(feature_dim),
            confidence_dim=int(confidence_dim),
            latent_dim=int(latent_dim),
            channels=[int(c) for c in channels],
            convs_per_level=as_list(convs_per_level),
            decoder_convs_per_level=None if decoder_convs_per_level is None else as_list(decoder_convs_per_level),
            weight_channels=[int(c) for c in weight_channels],
            weight_convs_per_level=as_list(weight_convs_per_level),
            patch=int(patch),
            hidden=int(hidden),
            n_blocks=int(n_blocks),
            n_frequencies=int(n_frequencies),
            weight_max=float(weight_max),
            observed_channel=bool(observed_channel),
            norm=str(norm),
        )
        if context_channels:  # recorded only where used, so weights files written before it read the same
            self.config["context_channels"] = [int(c) for c in context_channels]
        if mirror_input:  # the same
            self.config["mirror_input"] = True
        self.mirror_input = bool(mirror_input)
        copies = 2 if mirror_input else 1
        self.resolution, self.volume_size = int(resolution), float(volume_size)
        self.latent_dim, self.weight_max, self.observed_channel = int(latent_dim), float(weight_max), observed_channel
        self.tsdf_unet = UNet3D(
            (2 if observed_channel else 1) * copies,
            feature_dim,
            channels,
            convs_per_level,
            norm,
            decoder_convs_per_level=decoder_convs_per_level,
            patch=patch,
            context_channels=context_channels,
        )
        self.weight_unet = UNet3D(copies, confidence_dim, weight_channels, weight_convs_per_level, norm, patch=patch)
        for unet in (self.tsdf_unet, self.weight_unet):
            if self.resolution % unet.divisor:
                raise ValueError(f"resolution: expected a multiple of {unet.divisor} for the UNets, got {resolution}")
        self.encoding, pos_dim = _encoding(int(n_frequencies))
        self.decoder = OccupancyDecoder(pos_dim + feature_dim + confidence_dim + self.latent_dim, hidden, n_blocks)

    def encode(self, tsdf: torch.Tensor, weight: torch.Tensor) -> CompletionFeatures:
        r"""Encode fused volumes into :math:`(\theta_t, \theta_c)`.

        Args:
            tsdf: :math:`(B, R, R, R)` or :math:`(R, R, R)` normalised TSDF (1 where unobserved).
            weight: same shape, the fusion weights (0 where unobserved).

        Returns:
            :class:`CompletionFeatures` with a batch dimension (1 for unbatched input).
        """
        t, _ = _batch_volume(tsdf, "tsdf", self.resolution)
        w, _ = _batch_volume(weight, "weight", self.resolution)
        if t.shape[0] != w.shape[0]:
            raise ValueError(f"weight: expected the batch size of tsdf ({t.shape[0]}), got {w.shape[0]}")
        w = w.to(t.dtype)
        wn = w.clamp(0, self.weight_max) / self.weight_max
        x_t = torch.stack([t, (w > 0).to(t.dtype)], 1) if self.observed_channel else t[:, None]
        x_w = wn[:, None]
        if self.mirror_input:  # (B, C, X, Y, Z): x -> -x is a flip of axis 2 (the grid is centred at the origin)
            x_t, x_w = torch.cat([x_t, x_t.flip(2)], 1), torch.cat([x_w, x_w.flip(2)], 1)
        return CompletionFeatures(self.tsdf_unet(x_t), self.weight_unet(x_w))

    def decode(
        self, features: CompletionFeatures, points: torch.Tensor, z1: torch.Tensor | None = None
    ) -> torch.Tensor:
        r"""Occupancy logits at canonical points.

        Args:
            features: from :meth:`encode`, batch ``B``.
            points: :math:`(B, N, 3)` canonical points (or :math:`(N, 3)` when ``B = 1``).
            z1: :math:`(B, L)` latent codes (or :math:`(L,)`); ``None``: zeros.

        Returns:
            :math:`(B, N)` logits (:math:`(N,)` for unbatched ``points``); occupancy is their sigmoid.
        """
        theta_t, theta_c = features
        B = theta_t.shape[0]
        check_floating(points, "points")
        unbatched = points.dim() == 2
        p = points[None] if unbatched else points
        check_shape(p, [B, "N", "3"], "points")
        N = p.shape[1]
        parts = [p if self.encoding is None else self.encoding(p)]
        parts += [sample_volume(theta_t, p, self.volume_size), sample_volume(theta_c, p, self.volume_size)]
        if self.latent_dim:
            if z1 is None:
                z = p.new_zeros(B, self.latent_dim)
            else:
                z = z1[None] if z1.dim() == 1 else z1
                check_shape(z, [B, self.latent_dim], "z1")
            parts.append(z[:, None, :].to(p.dtype).expand(B, N, self.latent_dim))
        logits = self.decoder(torch.cat(parts, -1))
        return logits[0] if unbatched else logits

    def forward(
        self, tsdf: torch.Tensor, weight: torch.Tensor, points: torch.Tensor, z1: torch.Tensor | None = None
    ) -> torch.Tensor:
        """:meth:`decode` of :meth:`encode`: logits :math:`(B, N)` (or :math:`(N,)` for unbatched input)."""
        return self.decode(self.encode(tsdf, weight), points, z1)


# ------------------------------------------------------------------------------------------------ baseline
class ConvONet(nn.Module):
    r"""ConvONet-style completion from a partial point cloud alone (the paper's learned baseline).

    Args:
        resolution, volume_size: the feature grid (the same cube as the TSDF volumes).
        feature_dim: channels of the UNet output (the features the decoder samples).
        point_dim: channels of the point features averaged into the grid (the UNet's input).
        point_hidden, point_blocks: the local-pooling PointNet.
        channels, convs_per_level, decoder_convs_per_level, patch, norm: the UNet (see
            :class:`~objmap.networks.unet3d.UNet3D` and :class:`CompletionNet`).
        hidden, n_blocks, n_frequencies: the decoder, as in :class:`CompletionNet`.
    """

    def __init__(
        self,
        resolution: int = 32,
        volume_size: float = 1.1,
        feature_dim: int = 32,
        point_dim: int = 8,
        point_hidden: int = 32,
        point_blocks: int = 3,
        channels: Sequence[int] = (16, 32, 64),
        convs_per_level: int | Sequence[int] = (1, 2, 2),
        decoder_convs_per_level: int | Sequence[int] | None = 1,
        patch: int = 2,
        hidden: int = 64,
        n_blocks: int = 3,
        n_frequencies: int = 0,
        norm: str = "group",
    ) -> None:
        super().__init__()
        if not volume_size > 0:
            raise ValueError(f"volume_size: expected > 0, got {volume_size}")
        as_list = lambda c: c if isinstance(c, int) else [int(x) for x in c]  # noqa: E731
        self.config = dict(
            resolution=int(resolution),
            volume_size=float(volume_size),
            feature_dim=int(feature_dim),
            point_dim=int(point_dim),
            point_hidden=int(point_hidden),
            point_blocks=int(point_blocks),
            channels=[int(c) for c in channels],
            convs_per_level=as_list(convs_per_level),
            decoder_convs_per_level=None if decoder_convs_per_level is None else as_list(decoder_convs_per_level),
            patch=int(patch),
            hidden=int(hidden),
            n_blocks=int(n_blocks),
            n_frequencies=int(n_frequencies),
            norm=str(norm),
        )
        self.resolution, self.volume_size = int(resolution), float(volume_size)
        self.pointnet = LocalPointNet(point_dim, point_hidden, point_blocks, resolution, volume_size)
        self.unet = UNet3D(
            point_dim,
            feature_dim,
            channels,
            convs_per_level,
            norm,
            decoder_convs_per_level=decoder_convs_per_level,
            patch=patch,
        )
        if self.resolution % self.unet.divisor:
            raise ValueError(f"resolution: expected a multiple of {self.unet.divisor} for the UNet, got {resolution}")
        self.encoding, pos_dim = _encoding(int(n_frequencies))
        self.decoder = OccupancyDecoder(pos_dim + feature_dim, hidden, n_blocks)

    def encode(self, cloud: torch.Tensor, cloud_valid: torch.Tensor) -> torch.Tensor:
        r"""Feature volume :math:`(B, C, R, R, R)` of point clouds :math:`(B, M, 3)` (canonical) with a valid mask
        :math:`(B, M)` bool; invalid points (padding) do not count."""
        check_floating(cloud, "cloud")
        dims = check_shape(cloud, ["B", "M", "3"], "cloud")
        check_shape(cloud_valid, [dims["B"], dims["M"]], "cloud_valid")
        if cloud_valid.dtype != torch.bool:
            raise TypeError(f"cloud_valid: expected a bool tensor, got {cloud_valid.dtype}")
        R = self.resolution
        pts = torch.where(cloud_valid[..., None], cloud, torch.zeros((), dtype=cloud.dtype, device=cloud.device))
        index = voxel_index(pts, R, self.volume_size)
        feats = self.pointnet(pts, cloud_valid, index)
        grid = scatter_mean_to_grid(feats, index, cloud_valid, R**3)  # (B, C, R^3)
        return self.unet(grid.reshape(*grid.shape[:2], R, R, R))

    def decode(self, volume: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """Occupancy logits :math:`(B, N)` at canonical points :math:`(B, N, 3)` from :meth:`encode`'s volume."""
        check_floating(points, "points")
        check_shape(points, [volume.shape[0], "N", "3"], "points")
        pos = points if self.encoding is None else self.encoding(points)
        return self.decoder(torch.cat([pos, sample_volume(volume, points, self.volume_size)], -1))

    def forward(self, cloud: torch.Tensor, cloud_valid: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """Logits :math:`(B, N)` at ``points`` :math:`(B, N, 3)` from ``cloud`` :math:`(B, M, 3)`, ``cloud_valid``."""
        return self.decode(self.encode(cloud, cloud_valid), points)
