r"""A dense TSDF volume: its conventions and the projective KinectFusion integration. Its trilinear sampling
(:func:`~objmap.fusion.sampling.tsdf_sample`) and marching-cubes meshes
(:func:`~objmap.fusion.meshing.tsdf_extract_mesh`) live beside it and are re-exported here.

Conventions (used by every function here, by :mod:`objmap.fusion.sampling`, :mod:`objmap.fusion.meshing`,
:class:`objmap.fusion.TSDFFusion` and :class:`objmap.fusion.TSDFVolume`):

* **Grid.** A cube of side ``size`` (metres of the volume frame) centred on the origin of the volume frame,
  split into ``R**3`` voxels of side ``voxel_size = size / R``. ``tsdf[i, j, k]`` holds the value at the voxel
  centre :math:`(x_i, y_j, z_k)` with :math:`x_i = -size/2 + (i + 1/2)\,voxel\_size` (same for ``y_j``,
  ``z_k``): the first index runs along x, the second along y, the third along z. This is Open3D's
  ``UniformTSDFVolume`` layout (``origin = (-size/2,) * 3``, its flat voxel index ``x * R * R + y * R + z``).
* **Values.** ``tsdf`` is the signed distance divided by ``truncation`` and clipped to :math:`[-1, 1]`:
  positive in front of the observed surface (free space), negative behind it; unobserved voxels hold 1 with
  weight 0. ``weight`` counts the observations fused into a voxel, capped at ``max_weight``.
* **Cameras.** OpenCV pinhole (x right, y down, z forward), ``K`` a :math:`(3, 3)` matrix, pixel ``(u, v)``
  centred at integer coordinates; a voxel takes the depth of the pixel nearest to its projection.
* **Poses and scale.** ``cam_to_vol`` is :math:`T_{vol,cam}`, mapping camera points into the volume frame:
  rigid, or Sim(3) with :math:`s R` in its top-left block (an object's canonical frame need not be metric).
  A volume point :math:`p` is seen by the camera at :math:`T_{vol,cam}^{-1} p`. Lengths measured in the camera
  (depth, :math:`z`) are multiplied by :math:`s = \det(sR)^{1/3}` to give volume units, so the signed distance
  of a voxel is :math:`s\,(d(u, v) - z_{cam})` in volume units and ``truncation`` is in volume units too. A
  sphere of radius 0.6 m seen through a pose with ``s = 0.5`` fuses as a sphere of radius 0.3. (With the
  object pose :math:`T_{cam,vol}` of scale :math:`\sigma = 1/s`, camera metres are divided by :math:`\sigma`.)
* **Projective SDF.** ``sdf = d(u, v) - z_cam`` (KinectFusion); ``along_ray=True`` multiplies it by the length
  of the pixel's ray at unit depth, :math:`\lVert K^{-1}(u, v, 1)^T \rVert`, which is Open3D's choice.
* **Update.** Where a voxel has a measurement and ``sdf > -truncation``, the running average
  ``tsdf <- tsdf + (min(sdf / truncation, 1) - tsdf) / (weight + 1)``, ``weight <- min(weight + 1,
  max_weight)`` (colour averaged with the same weights). Pixels with depth 0, NaN or infinity, and pixels
  outside ``mask``, are no measurement; a voxel behind the camera or projecting outside the image is untouched.

Speed (CPU): voxels are processed in bricks of :math:`B \times B \times L` (4 x 4 x 8 for ``R`` = 64 and 128,
``L`` along the contiguous k axis; :mod:`objmap.fusion.bricks`). On the host, the brick corners are projected and
a brick is skipped when it lies behind the camera, outside the image, or behind every depth in its footprint by
more than the truncation (a max-pyramid of the depth image bounds the depth over the footprint); the test is
conservative, the result is the unpruned one. The voxels of the other bricks are then projected with one
broadcast sum, their depths fetched with one nearest-neighbour ``grid_sample`` and their rows of ``L`` voxels
gathered, updated (float-valued indicators instead of bool masks, which are slow on the CPU) and scattered back,
in chunks, in reusable scratch buffers. The integration runs on one CPU thread by default (``num_threads``): its
ops are small, and on shared cores a parallel op can wait a scheduler time slice for its second thread.
"""

from __future__ import annotations

import contextlib
import math
import threading
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F

from objmap.fusion.bricks import brick_offsets, brick_shape, visible_bricks
from objmap.fusion.meshing import tsdf_extract_mesh  # re-export
from objmap.fusion.sampling import tsdf_sample, voxel_centers  # re-export
from objmap.geometry.camera import pixel_rays
from objmap.geometry.checks import check_floating, check_shape

__all__ = [
    "TSDFState",
    "tsdf_extract_mesh",
    "tsdf_integrate",
    "tsdf_sample",
    "voxel_centers",
]

DEFAULT_MAX_WEIGHT = 64.0
_NO_DEPTH = -1e30  # depth, in truncation units, of pixels without a measurement
INTERPOLATIONS = ("nearest", "bilinear", "edge_aware")
#: ``edge_aware``: a footprint whose depths spread more than this many truncation distances straddles a depth
#: edge (or the border of the measurements) and is read from its nearest pixel
EDGE_JUMP = 1.0


def check_interpolation(interpolation: str) -> None:
    """Raise ``ValueError`` unless ``interpolation`` is one of :data:`INTERPOLATIONS`."""
    if interpolation not in INTERPOLATIONS:
        raise ValueError(f"interpolation: expected one of {', '.join(INTERPOLATIONS)}, got {interpolation!r}")


def depth_spread(lookup: torch.Tensor) -> torch.Tensor:
    """``edge_aware``'s edge image: the spread (max - min) of the measured depth (channel 0 of ``lookup``,
    truncation units, :data:`_NO_DEPTH` where none) over each pixel's 3x3 neighbourhood, :math:`(1, 1, H, W)`
    like ``lookup``. The neighbourhood of the nearest pixel holds the four pixels a bilinear look-up reads."""
    m = lookup[:, :1].detach()
    return F.max_pool2d(m, 3, 1, 1) + F.max_pool2d(-m, 3, 1, 1)


def depth_lookup(
    image: torch.Tensor, grid: torch.Tensor, interpolation: str, spread: torch.Tensor | None = None
) -> torch.Tensor:
    """Read ``image`` :math:`(1, C, H, W)` at ``grid`` (``grid_sample``'s, ``align_corners=True``, border
    padding): ``nearest``, ``bilinear`` or ``edge_aware`` (bilinear where the footprint's depths agree within
    :data:`EDGE_JUMP` truncation distances, ``spread`` from :func:`depth_spread`; else the nearest pixel, so
    no depth is interpolated across an object's silhouette or a self-occlusion, and the pixels next to the
    border of the measurements are read as ``nearest`` reads them). Differentiable in ``grid`` and ``image``
    where bilinear."""
    gs = dict(padding_mode="border", align_corners=True)
    if interpolation != "edge_aware":
        return F.grid_sample(image, grid, mode=interpolation, **gs)
    near = F.grid_sample(image, grid, mode="nearest", **gs)
    bil = F.grid_sample(image, grid, mode="bilinear", **gs)
    edge = F.grid_sample(spread, grid.detach(), mode="nearest", **gs) > EDGE_JUMP
    return torch.where(edge, near, bil)


_BIG = 1e30  # clamp((x + 1) * _BIG, 0, 1) is the indicator of x > -1 (float32-safe)


class TSDFState(NamedTuple):
    """The buffers of a TSDF volume, as returned by :func:`tsdf_integrate`.

    Attributes:
        tsdf: :math:`(R, R, R)` normalised truncated signed distance in :math:`[-1, 1]`.
        weight: :math:`(R, R, R)` observation count.
        color: :math:`(R, R, R, 3)` mean colour in :math:`[0, 1]`, or ``None`` when colour is not fused.
    """

    tsdf: torch.Tensor
    weight: torch.Tensor
    color: torch.Tensor | None


# ---------------------------------------------------------------------------------------------------------
# Integration
# ---------------------------------------------------------------------------------------------------------


def tsdf_integrate(
    tsdf: torch.Tensor,
    weight: torch.Tensor,
    depth: torch.Tensor,
    K: torch.Tensor,
    cam_to_vol: torch.Tensor,
    truncation: float,
    size: float,
    mask: torch.Tensor | None = None,
    color: torch.Tensor | None = None,
    color_volume: torch.Tensor | None = None,
    max_weight: float = DEFAULT_MAX_WEIGHT,
    along_ray: bool = False,
    prune: bool = True,
    num_threads: int | None = 1,
    interpolation: str = "nearest",
) -> TSDFState:
    r"""Fuse one depth image into a TSDF volume, returning new tensors (the inputs are not modified).

    The conventions (grid, normalisation, Sim(3) scale, masking) are those of the module docstring
    (:mod:`objmap.fusion.tsdf`). The result is differentiable with respect to ``tsdf``, ``weight``,
    ``color_volume``, ``depth`` and ``color`` (almost everywhere; not with respect to ``K`` or ``cam_to_vol``,
    whose per-frame maths runs on the host). Where no brick can change (no valid pixel, an empty ``mask``,
    the volume out of view) the inputs themselves are returned. Without ``color``, ``color_volume`` is left
    as it is while the weights still count the frame. The choice of bricks to update is made on the host from
    the data (see the module docstring), so this is not a function to ``vmap``.

    Args:
        tsdf: :math:`(R, R, R)` normalised TSDF.
        weight: :math:`(R, R, R)` weights, same dtype and device as ``tsdf``.
        depth: :math:`(H, W)` floating-point depth in metres along the camera z axis; 0, NaN and infinity
            mean no measurement. Negative depth is an error.
        K: :math:`(3, 3)` pinhole intrinsics.
        cam_to_vol: :math:`(4, 4)` rigid or Sim(3) transform :math:`T_{vol,cam}`.
        truncation: truncation distance in volume units (metres of the volume frame).
        size: side of the volume cube in volume units.
        mask: :math:`(H, W)` bool, the pixels to use (default: all).
        color: :math:`(H, W, 3)` colour image, float in :math:`[0, 1]` or ``uint8``; needs ``color_volume``.
        color_volume: :math:`(R, R, R, 3)` mean colours, updated with the same weights as ``tsdf``.
        max_weight: cap of the weight (the running average then keeps adapting at rate
            :math:`1 / (max\_weight + 1)`). ``float("inf")`` for a plain mean, like Open3D.
        along_ray: measure the SDF along the pixel ray rather than along z (Open3D's convention).
        prune: skip bricks of voxels that cannot change; ``False`` processes every brick (same result).
        num_threads: CPU threads for the integration (``torch.set_num_threads`` for the duration of the call,
            then restored); ``None`` keeps torch's setting. The default 1 runs its few dozen small ops
            serially: as fast as two threads at 64^3, and on cores shared with other processes every
            parallel op can wait a whole scheduler time slice for its second thread (measured: 20x slower).
        interpolation: how a voxel reads the depth image at its projection: ``"nearest"`` (the nearest pixel,
            Open3D's and KinectFusion's choice), ``"bilinear"`` (the four pixels around it, all of them
            valid, else no measurement; continuous in the pose, the form :class:`objmap.fusion.TSDFFusion`
            differentiates) or ``"edge_aware"`` (bilinear within a surface, the nearest pixel where the
            footprint straddles a depth edge or the border of the measurements: :func:`depth_lookup`).

    Returns:
        :class:`TSDFState` ``(tsdf, weight, color)``; ``color`` is ``None`` when ``color_volume`` is.

    Raises:
        objmap.geometry.checks.ShapeError: an argument has the wrong shape (the argument is named).
        TypeError: ``depth`` is not floating point, ``mask`` is not bool, ...
        ValueError: ``depth`` holds negative values, ``K`` or ``cam_to_vol`` is not a valid matrix.
    """
    _check_volume(tsdf, weight, color_volume)
    _check_frame(depth, K, cam_to_vol, mask, color, color_volume is not None, truncation, size)
    return _integrate(
        tsdf,
        weight,
        color_volume,
        depth,
        K,
        cam_to_vol,
        float(truncation),
        float(size),
        mask,
        color,
        float(max_weight),
        along_ray,
        prune,
        inplace=False,
        num_threads=num_threads,
        interpolation=interpolation,
    )


def _check_volume(tsdf: torch.Tensor, weight: torch.Tensor, color_volume: torch.Tensor | None) -> None:
    dims = check_shape(tsdf, ["R", "R", "R"], "tsdf")
    check_floating(tsdf, "tsdf")
    check_shape(weight, [dims["R"]] * 3, "weight")
    if weight.dtype != tsdf.dtype or weight.device != tsdf.device:
        raise TypeError(f"weight: expected {tsdf.dtype} on {tsdf.device} like tsdf, got {weight.dtype}")
    if color_volume is not None:
        check_shape(color_volume, [dims["R"]] * 3 + [3], "color_volume")
        check_floating(color_volume, "color_volume")


def _check_frame(
    depth: torch.Tensor,
    K: torch.Tensor,
    cam_to_vol: torch.Tensor,
    mask: torch.Tensor | None,
    color: torch.Tensor | None,
    want_color: bool,
    truncation: float,
    size: float,
) -> None:
    """Shapes and dtypes of one frame. The values (negative depth, finite ``K`` with positive focal lengths,
    a homogeneous ``cam_to_vol`` with positive scale) are checked where the integration first reads them,
    before anything is written (see :func:`_frame_constants`)."""
    dims = check_shape(depth, ["H", "W"], "depth")
    if not torch.is_floating_point(depth):
        raise TypeError(
            f"depth: expected floating-point depth in metres, got {depth.dtype} "
            "(convert integer millimetres with depth.float() / 1000)"
        )
    check_shape(K, ["3", "3"], "K")
    check_floating(K, "K")
    check_shape(cam_to_vol, ["4", "4"], "cam_to_vol")
    check_floating(cam_to_vol, "cam_to_vol")
    if mask is not None:
        check_shape(mask, [dims["H"], dims["W"]], "mask")
        if mask.dtype != torch.bool:
            raise TypeError(f"mask: expected a bool tensor, got {mask.dtype}")
    if color is not None:
        if not want_color:
            raise ValueError("color: this volume does not fuse colour (create it with color=True)")
        check_shape(color, [dims["H"], dims["W"], 3], "color")
        if not (torch.is_floating_point(color) or color.dtype == torch.uint8):
            raise TypeError(f"color: expected float in [0, 1] or uint8, got {color.dtype}")
    if not (truncation > 0 and size > 0):
        raise ValueError(f"truncation and size must be positive, got {truncation} and {size}")


_CHUNK = 1 << 17  # voxels processed per step: bounded scratch memory


class _Scratch(threading.local):
    """Per-thread reusable buffers for the in-place path (fresh allocations page-fault on every frame)."""

    def __init__(self) -> None:
        self.buffers: dict = {}

    def __call__(self, slot: str, shape: tuple[int, ...], like: torch.Tensor) -> torch.Tensor:
        key = (slot, like.dtype, like.device)
        n = math.prod(shape)
        buf = self.buffers.get(key)
        if buf is None or buf.numel() < n:
            buf = self.buffers[key] = torch.empty(n, dtype=like.dtype, device=like.device)
        return buf[:n].view(shape)


_SCRATCH = _Scratch()


_BIG_T: dict = {}


def _big(like: torch.Tensor) -> torch.Tensor:
    key = (like.dtype, like.device)
    if key not in _BIG_T:
        _BIG_T[key] = torch.tensor(_BIG, dtype=like.dtype, device=like.device)
    return _BIG_T[key]


def _no_scratch(slot: str, shape: tuple[int, ...], like: torch.Tensor) -> None:
    """Scratch for the differentiable path: ``out=None``, every op allocates."""
    return None


@contextlib.contextmanager
def _intra_op_threads(n: int | None):
    """Run with ``n`` intra-op threads (``None``: unchanged), restoring torch's setting afterwards."""
    before = torch.get_num_threads()
    if n is None or n == before:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _integrate(
    tsdf: torch.Tensor,
    weight: torch.Tensor,
    color_volume: torch.Tensor | None,
    depth: torch.Tensor,
    K: torch.Tensor,
    cam_to_vol: torch.Tensor,
    truncation: float,
    size: float,
    mask: torch.Tensor | None,
    color: torch.Tensor | None,
    max_weight: float,
    along_ray: bool,
    prune: bool,
    inplace: bool,
    num_threads: int | None,
    interpolation: str = "nearest",
) -> TSDFState:
    """The integration shared by :func:`tsdf_integrate` (``inplace=False``, on copies of the volume, with
    autograd) and :class:`objmap.fusion.TSDFFusion` (``inplace=True``, into the buffers of a
    :class:`objmap.fusion.TSDFVolume`, with reusable scratch memory)."""
    check_interpolation(interpolation)
    with _intra_op_threads(num_threads):
        R = tsdf.shape[0]
        H, W = depth.shape
        dt, dev = tsdf.dtype, tsdf.device
        B, L = brick_shape(R)
        ni, nk = R // B, R // L  # bricks along i and j, along k
        unchanged = TSDFState(tsdf, weight, color_volume)
        kappa, Gp, gp0, Gq, gq0 = _frame_constants(K, cam_to_vol, truncation, size, R, H, W)
        grad = torch.is_grad_enabled() and any(
            t is not None and t.requires_grad for t in (tsdf, weight, color_volume, depth, color)
        )
        scratch = _no_scratch if grad else _SCRATCH

        # --- measurements in truncation units: dk (0 where none) and the lookup image -------------------------
        d = depth.to(device=dev, dtype=dt)
        dk = torch.nan_to_num(d, nan=0.0, posinf=0.0, neginf=0.0, out=scratch("dk", (H, W), d))
        lowest = float(dk.detach().min())
        if lowest < 0:
            raise ValueError(f"depth: expected depth >= 0 in metres (0, NaN or inf = no measurement), min {lowest}")
        if mask is not None:
            dk = dk.mul_(mask.to(dev))
        dk = dk.mul_(kappa)
        # no measurement -> a sentinel so negative that every voxel reading it fails sdf > -1; this and the
        # float-valued indicators below avoid bool tensors, several times slower than floats on the CPU
        if along_ray or scratch is _no_scratch:
            meas = torch.sign(dk).mul_(-_NO_DEPTH).add_(_NO_DEPTH).add_(dk)
            if along_ray:
                ray = pixel_rays(K.detach().to("cpu", torch.float64), H, W, torch.float64).norm(dim=-1)
                ray = ray.to(device=dev, dtype=dt)
                lookup = torch.stack([F.pad(meas * ray, (1, 1, 1, 1), value=_NO_DEPTH), F.pad(ray, (1, 1, 1, 1))])[None]
            else:
                lookup = F.pad(meas, (1, 1, 1, 1), value=_NO_DEPTH)[None, None]
        else:  # the same, written straight into a reusable padded buffer
            lookup = scratch("lookup", (1, 1, H + 2, W + 2), d)
            inner = lookup[0, 0, 1:-1, 1:-1]
            torch.sign(dk, out=inner).mul_(-_NO_DEPTH).add_(_NO_DEPTH).add_(dk)
            for edge in (lookup[0, 0, 0], lookup[0, 0, -1], lookup[0, 0, :, 0], lookup[0, 0, :, -1]):
                edge.fill_(_NO_DEPTH)
        # lookup: (1, C, H + 2, W + 2)
        spread = depth_spread(lookup) if interpolation == "edge_aware" else None
        image = None
        if color_volume is not None and color is not None:
            image = color.to(device=dev)
            image = image.to(dt) / 255 if image.dtype == torch.uint8 else image.to(dt)
            image = F.pad(image.permute(2, 0, 1)[None], (1, 1, 1, 1))

        # --- bricks that may change (all of them when not pruning, or when R has no divisor: one brick) --------
        if prune and B < R:
            sel, near = visible_bricks(dk.detach().to("cpu", torch.float32).numpy(), Gp, gp0, R, B, L)
            if len(sel) == 0:
                return unchanged
        else:
            sel, near = np.arange(ni * ni * nk), True
        bi, bj, bk = sel // (ni * nk), (sel // nk) % ni, sel % nk
        bijk = np.stack([bi * B, bj * B, bk * L])  # (3, nsel) first voxel of each brick
        base_q = torch.from_numpy(Gq @ bijk + gq0[:, None]).to(device=dev, dtype=dt)  # (3, nsel)
        base_row = torch.from_numpy((bi * B * R + bj * B) * nk + bk).to(dev)
        local_q, local_row = brick_offsets(B, L, R, Gq, dt, dev)

        if not inplace:
            fmt = torch.contiguous_format
            tsdf, weight = tsdf.clone(memory_format=fmt), weight.clone(memory_format=fmt)
            color_volume = color_volume.clone(memory_format=fmt) if color_volume is not None else None
        # rows of L voxels contiguous along k: a brick is B * B rows, gathered and scattered as such
        rows = (tsdf.view(-1, L), weight.view(-1, L), None if color_volume is None else color_volume.view(-1, 3 * L))
        step = max(1, _CHUNK // (B * B * L))
        for s in range(0, len(sel), step):
            _update_bricks(
                rows,
                lookup,
                image,
                base_q[:, s : s + step],
                base_row[s : s + step],
                local_q,
                local_row,
                near,
                along_ray,
                max_weight,
                scratch,
                interpolation,
                spread,
            )
        return TSDFState(tsdf, weight, color_volume)


def _update_bricks(
    rows: tuple[torch.Tensor, torch.Tensor, torch.Tensor | None],
    lookup: torch.Tensor,
    image: torch.Tensor | None,
    base_q: torch.Tensor,
    base_row: torch.Tensor,
    local_q: torch.Tensor,
    local_row: torch.Tensor,
    near: bool,
    along_ray: bool,
    max_weight: float,
    scratch,
    interpolation: str = "nearest",
    spread: torch.Tensor | None = None,
) -> None:
    """Projective TSDF update of a set of bricks, in place in ``rows`` (the volume viewed as rows of ``L``).

    Args:
        lookup: :math:`(1, C, H + 2, W + 2)` measured depth in truncation units (about -1e30 where none, on
            the border too); with ``along_ray`` a second channel holds the ray length.
        base_q: :math:`(3, n)` ``kappa * (z gx, z gy, z)`` of the first voxel of each brick.
        base_row: :math:`(n,)` row of that voxel.
        local_q: :math:`(3, B^2 L)` offsets of the voxels of a brick; ``local_row`` :math:`(B^2,)` their rows.
    """
    t_rows, w_rows, c_rows = rows
    L, nr = t_rows.shape[1], local_row.shape[0]  # row length, rows per brick
    n, b3 = base_q.shape[1], local_q.shape[1]
    m = n * b3
    like = base_q
    # component-major (3, n, B^2 L): every elementwise loop runs along the voxels of a brick
    q = torch.add(base_q[:, :, None], local_q[:, None, :], out=scratch("q", (3, n, b3), like))
    z = q[2].view(-1)
    grid = torch.div(q[:2], q[2], out=scratch("grid", (2, n, b3), like))
    grid = grid.view(2, 1, m, 1).permute(1, 2, 3, 0)  # (1, m, 1, 2), a strided view
    # bilinear: a footprint with a pixel of no measurement (the sentinel) reads hugely negative, i.e. none
    looked = depth_lookup(lookup, grid, interpolation, spread).view(-1, m)
    if along_ray:
        sdf = torch.mul(z, looked[1], out=scratch("sdf", (m,), like))
        sdf = torch.sub(looked[0], sdf, out=sdf if scratch is not _no_scratch else None)
    else:
        sdf = torch.sub(looked[0], z, out=scratch("sdf", (m,), like))
    # inc = 1 where sdf > -1 (measured, within the truncation band or in front), 0 elsewhere
    inc = torch.add(_big(like), sdf.detach(), alpha=_BIG, out=scratch("inc", (m,), like)).clamp_(0, 1)
    if near:  # a voxel may lie behind the camera: inc = 0 where z <= 0
        inc.mul_(torch.mul(z.detach(), _BIG, out=scratch("zpos", (m,), like)).clamp_(0, 1))

    rid = torch.add(base_row[:, None], local_row[None, :], out=scratch("rid", (n, nr), base_row)).view(-1)
    t_old = torch.index_select(t_rows, 0, rid, out=scratch("t_old", (n * nr, L), like)).view(-1)
    w_old = torch.index_select(w_rows, 0, rid, out=scratch("w_old", (n * nr, L), like)).view(-1)
    rate = torch.add(w_old, 1, out=scratch("rate", (m,), like))
    rate = torch.div(inc, rate, out=rate if scratch is not _no_scratch else None)  # inc / (w + 1)
    obs = sdf.clamp(max=1.0) if scratch is _no_scratch else sdf.clamp_(max=1.0)
    t_new = torch.lerp(t_old, obs, rate, out=scratch("t_new", (m,), like))
    w_new = w_old.add_(inc)
    if max_weight < math.inf:
        w_new = w_new.clamp_(max=max_weight)
    if c_rows is not None and image is not None:
        c_obs = depth_lookup(image, grid, interpolation, spread)[0, :, :, 0].T  # (m, 3), the depth's footprint
        c_old = torch.index_select(c_rows, 0, rid, out=scratch("c_old", (n * nr, 3 * L), like)).view(m, 3)
        c_new = torch.lerp(c_old, c_obs, rate[:, None], out=scratch("c_new", (m, 3), like))
        c_rows.index_copy_(0, rid, c_new.view(-1, 3 * L))
    t_rows.index_copy_(0, rid, t_new.view(-1, L))
    w_rows.index_copy_(0, rid, w_new.view(-1, L))


def _frame_constants(K: torch.Tensor, cam_to_vol: torch.Tensor, truncation: float, size: float, R: int, H: int, W: int):
    """Check the values of ``K`` and ``cam_to_vol`` and compute the per-frame affine maps, on the host.

    Returns ``kappa`` (camera metres -> truncation units of the volume, ``s / truncation``), ``Gp, gp0`` with
    ``Gp @ (i, j, k) + gp0 = kappa * (z u, z v, z)`` in pixels, and ``Gq, gq0``, the same in the
    ``grid_sample`` coordinates of the image padded by one pixel (``align_corners=True``).

    The checks are those of ``check_intrinsics`` and ``check_transform`` (plus a positive determinant), done
    here on the host copies in float64: as tensor ops they would cost a fifth of a 64^3 integration.
    """
    Kl, Tl = K.tolist(), cam_to_vol.tolist()
    if not all(math.isfinite(x) for row in Kl for x in row):
        raise ValueError("K: expected finite values, found NaN or infinite entries")
    if not (Kl[0][0] > 0 and Kl[1][1] > 0):
        raise ValueError("K: expected positive focal lengths K[0,0] and K[1,1]")
    if not all(math.isfinite(x) for row in Tl for x in row):
        raise ValueError("cam_to_vol: expected finite values, found NaN or infinite entries")
    if max(abs(x - y) for x, y in zip(Tl[3], (0.0, 0.0, 0.0, 1.0))) > 1e-5:
        raise ValueError("cam_to_vol: expected a homogeneous 4x4 transform with last row [0, 0, 0, 1]")
    Kd = np.array(Kl, dtype=np.float64)
    (a, b, c, tx), (d, e, f, ty), (g, h, i, tz) = Tl[:3]
    cof = [e * i - f * h, f * g - d * i, d * h - e * g]
    det = a * cof[0] + b * cof[1] + c * cof[2]
    if not det > 0:
        raise ValueError(f"cam_to_vol: expected a rigid or Sim(3) transform (s R with s > 0), got det {det:.3g}")
    adj = [
        [cof[0], c * h - b * i, b * f - c * e],
        [cof[1], a * i - c * g, c * d - a * f],
        [cof[2], b * g - a * h, a * e - b * d],
    ]
    inv = np.array(adj) / det
    kappa = det ** (1.0 / 3.0) / truncation
    vs = size / R
    Pm = kappa * (Kd @ np.concatenate([inv, -inv @ np.array([[tx], [ty], [tz]])], 1))  # kappa K T_cam_vol[:3]
    Gp = Pm[:, :3] * vs
    gp0 = Pm[:, :3].sum(1) * (-size / 2 + vs / 2) + Pm[:, 3]
    A = np.array([[2 / (W + 1), 0, 2 / (W + 1) - 1], [0, 2 / (H + 1), 2 / (H + 1) - 1], [0, 0, 1]])
    return kappa, Gp, gp0, A @ Gp, A @ gp0
