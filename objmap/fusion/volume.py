r"""A TSDF volume with its buffers: what the mapper keeps per object and the camera tracker for the background."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import nn

from objmap.fusion.integration import TSDFFusion
from objmap.fusion.meshing import tsdf_extract_mesh
from objmap.fusion.sampling import tsdf_sample, tsdf_transform
from objmap.fusion.tsdf import DEFAULT_MAX_WEIGHT

if TYPE_CHECKING:
    import trimesh

__all__ = ["TSDFVolume"]


class TSDFVolume(nn.Module):
    r"""A dense TSDF volume in an object's (or the scene's) frame; conventions in :mod:`objmap.fusion.tsdf`.

    Buffers: ``tsdf`` :math:`(R, R, R)` initialised to 1, ``weight`` :math:`(R, R, R)` initialised to 0 and,
    with ``color=True``, ``color`` :math:`(R, R, R, 3)` in :math:`[0, 1]`. ``tsdf[i, j, k]`` is the voxel centred
    at :math:`(x_i, y_j, z_k)`, :math:`x_i = -size/2 + (i + 1/2)\,size/R`.

    ``forward(points)`` is :meth:`sample`; :meth:`integrate` updates the buffers in place (under
    ``torch.no_grad``) with its :class:`~objmap.fusion.TSDFFusion` stage, ``self.fusion``.

    Args:
        resolution: voxels along each axis, ``R``.
        size: side of the cube in volume units (metres of the volume frame), centred on its origin.
        truncation: truncation distance in volume units (typically 2-5 voxels).
        color: also fuse colour.
        dtype: dtype of the buffers.
        device: device of the buffers.
        num_threads: CPU threads for :meth:`integrate`, see :func:`~objmap.fusion.tsdf.tsdf_integrate`
            (default 1; ``None`` keeps torch's setting).
        interpolation: the depth look-up of the fusion, ``"nearest"`` or ``"bilinear"``.
        max_weight: the default weight cap of :meth:`integrate`.

    Example:
        >>> vol = TSDFVolume(64, 1.0, 0.05)
        >>> vol.integrate(depth, K, cam_to_vol)  # doctest: +SKIP
        >>> mesh = vol.extract_mesh()  # doctest: +SKIP
    """

    tsdf: torch.Tensor
    weight: torch.Tensor
    color: torch.Tensor | None

    def __init__(
        self,
        resolution: int,
        size: float,
        truncation: float,
        color: bool = False,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
        num_threads: int | None = 1,
        interpolation: str = "nearest",
        max_weight: float = DEFAULT_MAX_WEIGHT,
    ) -> None:
        super().__init__()
        if int(resolution) != resolution or resolution < 2:
            raise ValueError(f"resolution: expected an integer >= 2, got {resolution}")
        if not (size > 0 and truncation > 0):
            raise ValueError(f"size and truncation must be positive, got {size} and {truncation}")
        if not dtype.is_floating_point:
            raise TypeError(f"dtype: expected a floating-point dtype, got {dtype}")
        self.resolution = int(resolution)
        self.fusion = TSDFFusion(truncation, size, max_weight, interpolation, num_threads=num_threads)
        R = self.resolution
        self.register_buffer("tsdf", torch.ones(R, R, R, dtype=dtype, device=device))
        self.register_buffer("weight", torch.zeros(R, R, R, dtype=dtype, device=device))
        color_buffer = torch.zeros(R, R, R, 3, dtype=dtype, device=device) if color else None
        self.register_buffer("color", color_buffer)

    @property
    def size(self) -> float:
        """Side of the cube, volume units."""
        return self.fusion.size

    @property
    def truncation(self) -> float:
        """Truncation distance, volume units."""
        return self.fusion.truncation

    @property
    def voxel_size(self) -> float:
        """Side of a voxel, ``size / resolution``."""
        return self.size / self.resolution

    def extra_repr(self) -> str:
        return f"resolution={self.resolution}, color={self.color is not None}"

    def reset(self) -> None:
        """Forget every observation: tsdf 1, weight 0, colour 0."""
        self.tsdf.fill_(1.0)
        self.weight.zero_()
        if self.color is not None:
            self.color.zero_()

    @torch.no_grad()
    def integrate(
        self,
        depth: torch.Tensor,
        K: torch.Tensor,
        cam_to_vol: torch.Tensor,
        mask: torch.Tensor | None = None,
        color: torch.Tensor | None = None,
        max_weight: float | None = None,
        along_ray: bool | None = None,
    ) -> None:
        r"""Fuse one depth image in place (see :func:`~objmap.fusion.tsdf.tsdf_integrate` for the maths and the
        errors).

        An all-invalid depth image or an empty ``mask`` integrates nothing.

        Args:
            depth: :math:`(H, W)` float depth in metres; 0, NaN, inf = no measurement; negative is an error.
            K: :math:`(3, 3)` pinhole intrinsics.
            cam_to_vol: :math:`(4, 4)` rigid or Sim(3) :math:`T_{vol,cam}`.
            mask: :math:`(H, W)` bool, the pixels to use.
            color: :math:`(H, W, 3)` float in :math:`[0, 1]` or uint8; only for a volume made with
                ``color=True`` (without it, the colours are left as they are for this frame).
            max_weight: cap of the weight (``None``: the volume's).
            along_ray: measure the SDF along the pixel ray (Open3D) instead of along z (``None``: the volume's
                fusion setting).
        """
        f = self.fusion
        f.integrate_(self.tsdf, self.weight, depth, K, cam_to_vol, mask, color, self.color, max_weight, along_ray)

    def sample(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        r"""Trilinear ``(tsdf, weight)`` at points :math:`(*, N, 3)` of the volume frame; see
        :func:`~objmap.fusion.sampling.tsdf_sample`.

        Returns:
            ``(tsdf, weight)``, each :math:`(*, N)`; ``(1, 0)`` half a voxel or more outside the cube.
        """
        return tsdf_sample(self.tsdf, self.weight, points, self.size)

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Same as :meth:`sample`."""
        return self.sample(points)

    @torch.no_grad()
    def turn_about_y_(self, quarter_turns: int) -> TSDFVolume:
        r"""Turn the volume's contents in place by ``quarter_turns`` :math:`\times 90°` about its y axis
        (right-handed: a quarter turn takes +z to +x), so that the value at :math:`p` moves to :math:`R_y p`.
        Exact: the grid is centred on the origin, so a quarter turn maps voxel centres onto voxel centres
        (an index permutation, no resampling). Returns the volume."""
        for _ in range(int(quarter_turns) % 4):
            # V'[i, j, k] = V[R-1-k, j, i]: the value at R_y^-1 (x, y, z) = (-z, y, x)
            self.tsdf = self.tsdf.flip(0).permute(2, 1, 0).contiguous()
            self.weight = self.weight.flip(0).permute(2, 1, 0).contiguous()
            if self.color is not None:
                self.color = self.color.flip(0).permute(2, 1, 0, 3).contiguous()
        return self

    @torch.no_grad()
    def transform_(self, R: torch.Tensor, t: torch.Tensor, s: float) -> TSDFVolume:
        r"""Take the contents in place into the frame :math:`p' = s R p + t` (the same grid; trilinear
        resampling over the observed voxels, :func:`~objmap.fusion.sampling.tsdf_transform`): what was at
        :math:`p` is then at :math:`p'`. Colour is not resampled: a colour volume is an error. Returns the
        volume."""
        if self.color is not None:
            raise ValueError("transform_: a volume that fuses colour cannot be resampled")
        self.tsdf, self.weight = tsdf_transform(self.tsdf, self.weight, R, t, float(s), self.size)
        return self

    def extract_mesh(self) -> trimesh.Trimesh:
        """The zero level set as a ``trimesh.Trimesh`` in the volume frame; see
        :func:`~objmap.fusion.meshing.tsdf_extract_mesh`.

        Vertex colours when the volume fuses colour. An empty ``Trimesh`` when nothing observed crosses zero.
        """
        return tsdf_extract_mesh(self.tsdf, self.weight, self.size, self.color)
