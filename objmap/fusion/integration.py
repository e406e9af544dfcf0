r"""TSDF fusion as a module: differentiable with respect to the depth and the camera-to-volume Sim(3).

:class:`TSDFFusion` is the one integration stage of objmap (the mapper's object volumes, the camera tracker's
background volume, the offline training caches, the end-to-end training of the object branch). Its maths is
the projective update of :mod:`objmap.fusion.tsdf` (KinectFusion's, with the conventions listed there): a
voxel :math:`p` of the volume frame is seen by the camera at :math:`x = T_{vol,cam}^{-1} p`, reads the depth
:math:`D(\pi(x))` of its projection, and where that is a measurement and
:math:`\phi = s\,(D(\pi(x)) - x_z) / \tau > -1` (:math:`s` the scale of :math:`T_{vol,cam}`, :math:`\tau` the
truncation) its value becomes the running mean

.. math::

    \mathrm{tsdf} \leftarrow \mathrm{tsdf} + \frac{\min(\phi, 1) - \mathrm{tsdf}}{w + 1}, \qquad
    w \leftarrow \min(w + 1, w_{max}).

Two paths compute it, chosen by what the caller needs:

- **with gradients** (autograd on and the pose, ``K``, the depth or the volume requiring grad): every voxel
  at once, in torch ops only (:func:`tsdf_integrate_dense`): the output is differentiable almost everywhere
  with respect to the depth, ``K`` and ``cam_to_vol`` (through the projection, the bilinear depth look-up and
  the scale :math:`s`) and to the input volume. Which voxels update (:math:`\phi > -1`, a measurement) is a
  discrete choice and carries no gradient. Use ``interpolation="bilinear"`` or ``"edge_aware"`` (bilinear
  except across depth edges, where it reads the nearest pixel and, there, only :math:`x_z` carries the pose's
  gradient): with the nearest pixel everywhere the depth look-up is piecewise constant in the pose.
- **without** (``torch.no_grad``, or nothing requires grad): the brick-culled integration of
  :func:`objmap.fusion.tsdf.tsdf_integrate`, many times faster on the CPU, the same result.

Example:
    >>> fusion = TSDFFusion(truncation=0.04, size=1.1, interpolation="bilinear")
    >>> tsdf, weight = torch.ones(32, 32, 32), torch.zeros(32, 32, 32)
    >>> tsdf, weight, _ = fusion(tsdf, weight, depth, K, P)  # doctest: +SKIP
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from objmap.fusion.tsdf import (
    _NO_DEPTH,
    DEFAULT_MAX_WEIGHT,
    TSDFState,
    _check_frame,
    _check_volume,
    _frame_constants,
    _integrate,
    check_interpolation,
    depth_lookup,
    depth_spread,
    voxel_centers,
)
from objmap.geometry.camera import pixel_rays

__all__ = ["TSDFFusion", "tsdf_integrate_dense"]


def tsdf_integrate_dense(
    tsdf: torch.Tensor,
    weight: torch.Tensor,
    depth: torch.Tensor,
    K: torch.Tensor,
    cam_to_vol: torch.Tensor,
    truncation: float,
    size: float,
    mask: torch.Tensor | None = None,
    max_weight: float = DEFAULT_MAX_WEIGHT,
    along_ray: bool = False,
    interpolation: str = "bilinear",
) -> TSDFState:
    r"""Fuse one depth image into every voxel with torch ops only: differentiable in the pose and the depth.

    The same maths and arguments as :func:`objmap.fusion.tsdf.tsdf_integrate` (no colour), without its brick
    culling, so its cost grows with :math:`R^3` whatever the camera sees: the path for training, where
    gradients must reach the pose (``cam_to_vol`` and ``K``) and the depth.

    Returns:
        :class:`~objmap.fusion.tsdf.TSDFState` ``(tsdf, weight, None)``: new tensors, the inputs unchanged.
    """
    _check_volume(tsdf, weight, None)
    _check_frame(depth, K, cam_to_vol, mask, None, False, truncation, size)
    check_interpolation(interpolation)
    R, (H, W) = tsdf.shape[0], depth.shape
    _frame_constants(K.detach(), cam_to_vol.detach(), truncation, size, R, H, W)  # the value checks
    dt, dev = tsdf.dtype, tsdf.device
    d = torch.nan_to_num(depth.to(device=dev, dtype=dt), nan=0.0, posinf=0.0, neginf=0.0)
    if float(d.detach().min()) < 0:
        raise ValueError("depth: expected depth >= 0 in metres (0, NaN or inf = no measurement)")
    valid = d > 0
    if mask is not None:
        valid = valid & mask.to(dev)

    T = cam_to_vol.to(device=dev, dtype=dt)
    A, t = T[:3, :3], T[:3, 3]
    kappa = torch.linalg.det(A) ** (1.0 / 3.0) / truncation  # camera metres -> truncation units
    Kt = K.to(device=dev, dtype=dt)
    c = voxel_centers(R, size, dt, dev)
    X = torch.stack(torch.meshgrid(c, c, c, indexing="ij"), -1).view(-1, 3)
    x = torch.linalg.solve(A, (X - t).T).T  # camera coordinates of the voxel centres
    z = x[:, 2]
    front = z > 1e-9
    zs = torch.where(front, z, torch.ones_like(z))
    uvw = x @ Kt.T
    u, v = uvw[:, 0] / zs, uvw[:, 1] / zs

    # the measurement image in truncation units, no measurement (and the one-pixel border) a huge negative
    meas = torch.where(valid, d * kappa, torch.full_like(d, _NO_DEPTH))
    channels = [meas]
    if along_ray:
        ray = torch.linalg.norm(pixel_rays(Kt, H, W, dt), dim=-1)
        channels = [torch.where(valid, meas * ray, meas), ray]
    pads = [_NO_DEPTH, 0.0]
    lookup = torch.stack([F.pad(ch, (1, 1, 1, 1), value=pads[i]) for i, ch in enumerate(channels)])[None]
    grid = torch.stack([(u + 1) * (2.0 / (W + 1)) - 1, (v + 1) * (2.0 / (H + 1)) - 1], -1).view(1, -1, 1, 2)
    spread = depth_spread(lookup) if interpolation == "edge_aware" else None
    looked = depth_lookup(lookup, grid, interpolation, spread).view(len(channels), -1)
    zk = z * kappa
    sdf = looked[0] - (zk * looked[1] if along_ray else zk)
    inc = ((sdf.detach() > -1) & front).to(dt)

    t_old, w_old = tsdf.reshape(-1), weight.reshape(-1)
    rate = inc / (w_old + 1)
    t_new = t_old + rate * (torch.where(inc > 0, sdf, t_old).clamp(max=1.0) - t_old)
    w_new = (w_old + inc).clamp(max=max_weight)
    return TSDFState(t_new.view(R, R, R), w_new.view(R, R, R), None)


class TSDFFusion(nn.Module):
    r"""The TSDF integration stage (see the module docstring); stateless: the volume is passed in and out.

    Args:
        truncation: truncation distance :math:`\tau` in volume units.
        size: side of the volume cube in volume units, centred on the volume frame's origin.
        max_weight: cap :math:`w_{max}` of the weights.
        interpolation: ``"nearest"`` (Open3D's), ``"bilinear"`` or ``"edge_aware"`` depth look-ups (see
            :func:`objmap.fusion.tsdf.tsdf_integrate`).
        along_ray: the signed distance along the pixel ray instead of along z.
        num_threads: CPU threads for the no-grad path (see :func:`~objmap.fusion.tsdf.tsdf_integrate`).
    """

    def __init__(
        self,
        truncation: float,
        size: float,
        max_weight: float = DEFAULT_MAX_WEIGHT,
        interpolation: str = "nearest",
        along_ray: bool = False,
        num_threads: int | None = 1,
    ) -> None:
        super().__init__()
        if not (truncation > 0 and size > 0):
            raise ValueError(f"truncation and size must be positive, got {truncation} and {size}")
        if not max_weight > 0:
            raise ValueError(f"max_weight: expected a positive cap, got {max_weight}")
        check_interpolation(interpolation)
        self.truncation, self.size, self.max_weight = float(truncation), float(size), float(max_weight)
        self.interpolation, self.along_ray, self.num_threads = interpolation, bool(along_ray), num_threads

    def extra_repr(self) -> str:
        return (
            f"truncation={self.truncation}, size={self.size}, max_weight={self.max_weight}, "
            f"interpolation={self.interpolation!r}, along_ray={self.along_ray}"
        )

    def forward(
        self,
        tsdf: torch.Tensor,
        weight: torch.Tensor,
        depth: torch.Tensor,
        K: torch.Tensor,
        cam_to_vol: torch.Tensor,
        mask: torch.Tensor | None = None,
    ) -> TSDFState:
        r"""Fuse one frame: ``(tsdf, weight)`` :math:`(R, R, R)` and depth :math:`(H, W)` seen through ``K``
        from ``cam_to_vol`` (:math:`T_{vol,cam}`, rigid or Sim(3)); new tensors, the inputs unchanged.

        The differentiable path runs when autograd is on and one of the inputs requires grad, the brick-culled
        one otherwise (same result).
        """
        grad = torch.is_grad_enabled() and any(x.requires_grad for x in (tsdf, weight, depth, K, cam_to_vol))
        if grad:
            return tsdf_integrate_dense(
                tsdf, weight, depth, K, cam_to_vol, self.truncation, self.size, mask,
                self.max_weight, self.along_ray, self.interpolation,
            )  # fmt: skip
        _check_volume(tsdf, weight, None)
        _check_frame(depth, K, cam_to_vol, mask, None, False, self.truncation, self.size)
        return self._bricks(tsdf, weight, None, depth, K, cam_to_vol, mask, None, None, None, False)

    @torch.no_grad()
    def integrate_(
        self,
        tsdf: torch.Tensor,
        weight: torch.Tensor,
        depth: torch.Tensor,
        K: torch.Tensor,
        cam_to_vol: torch.Tensor,
        mask: torch.Tensor | None = None,
        color: torch.Tensor | None = None,
        color_volume: torch.Tensor | None = None,
        max_weight: float | None = None,
        along_ray: bool | None = None,
    ) -> None:
        """Fuse one frame in place into ``tsdf``, ``weight`` (and ``color_volume`` with ``color``), the
        brick-culled path with reusable scratch memory: what :meth:`objmap.fusion.TSDFVolume.integrate` runs.
        ``max_weight`` and ``along_ray`` override the module's settings for this frame."""
        _check_volume(tsdf, weight, color_volume)
        _check_frame(depth, K, cam_to_vol, mask, color, color_volume is not None, self.truncation, self.size)
        self._bricks(tsdf, weight, color_volume, depth, K, cam_to_vol, mask, color, max_weight, along_ray, True)

    def _bricks(self, tsdf, weight, color_volume, depth, K, cam_to_vol, mask, color, max_weight, along_ray, inplace):
        cap = self.max_weight if max_weight is None else float(max_weight)
        ray = self.along_ray if along_ray is None else bool(along_ray)
        return _integrate(
            tsdf, weight, color_volume, depth, K, cam_to_vol, self.truncation, self.size, mask, color, cap,
            ray, prune=True, inplace=inplace, num_threads=self.num_threads,
            interpolation=self.interpolation,
        )  # fmt: skip
