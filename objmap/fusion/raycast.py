r"""Raycasting a TSDF volume: depth, normals and validity of its zero level set as seen from a pinhole camera.

For each pixel :math:`(u, v)` the ray :math:`x(t) = o + t\,A K^{-1}[u, v, 1]^\top` (camera centre ``o`` and
:math:`A = sR`, the top-left block of :math:`T_{vol,cam}`) is marched through the volume's cube, where ``t``
is the camera z-depth of the point (the direction has unit z in the camera frame). The surface is the first
**+ to -** zero crossing of the trilinearly sampled TSDF (:func:`objmap.fusion.sampling.tsdf_sample`, conventions in
:mod:`objmap.fusion.tsdf`):

* **Range.** The ray is clipped to the cube shrunk by half a voxel (where the trilinear stencil lies in the
  grid; :func:`objmap.geometry.aabb.ray_aabb`), and to ``[near, far]`` in camera depth.
* **Stepping.** From sample value :math:`f` (normalised TSDF) the next sample is
  :math:`\max(0.8 f\,\tau,\ step \cdot voxel)` further in volume units (:math:`\tau` the truncation): a step of
  :math:`0.8\tau` in free or unobserved space (:math:`f = 1`), shrinking to ``step`` voxels at the surface.
  Projective TSDFs over-estimate the distance along oblique rays, so a step can land behind the surface; the
  sign change is still caught, since the negative band behind a surface is at least :math:`\tau` thick.
  Rays that have stopped are dropped from the batch every step (compaction).
* **Crossing.** When :math:`f_{k} > 0 \ge f_{k+1}`, the depth is interpolated linearly between the two samples
  and refined by ``refine`` regula-falsi steps (a sample at the estimate, then interpolation inside the
  bracket that keeps the sign change). A ray whose first sample is already :math:`\le 0` (its start lies
  behind a surface) stops without a hit.
* **Observed voxels only.** Unobserved voxels read +1, like free space, so a crossing found by the march is
  re-read with an interpolation over the *observed* voxels of each stencil (``weight > min_weight``):
  :math:`\sum_i c_i o_i f_i / \sum_i c_i o_i`. It counts when that field still changes sign across the
  bracket and the observed trilinear mass :math:`\sum_i c_i o_i` is at least ``min_observed`` at both ends
  and at the hit (a crossing between an observed negative voxel and unobserved space is no surface;
  scattered unobserved voxels, from holes in the depth, do not void a hit). The refinement and the normal use
  the same field; the normal is its normalised central-difference gradient (one voxel either side), which
  points to free space, i.e. towards the camera, rotated into the camera frame. A hit whose normal faces
  away from the camera (a gradient spoilt by unobserved voxels) is dropped.

With ``hint_depth`` (e.g. the depth image measured at this viewpoint, as the camera tracker passes it) a ray
is first marched over ``hint +- hint_margin`` only, a few steps instead of the whole cube; rays without a
hint, and hinted rays that found no surface there, are then marched over the full range (``fallback=True``) or
reported invalid (``fallback=False``).

Speed (one thread, loaded 2-core machine): 160 x 120 rays into the demo's 128^3 background volume take about
50 ms CPU with depth hints, 55 ms without (the march is cheap; the hit refinement over observed voxels and
the normals are half of it). ``bench/bench_camera_tracking.py`` times it inside the tracker.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F

from objmap.fusion.volume import TSDFVolume
from objmap.geometry.aabb import ray_aabb
from objmap.geometry.camera import pixel_rays
from objmap.geometry.checks import check_finite, check_floating, check_intrinsics, check_shape, check_transform

__all__ = ["RaycastResult", "raycast_tsdf", "raycast_rays"]

_FREE_STEP = 0.8  # fraction of the truncation stepped where the TSDF reads +1


class RaycastResult(NamedTuple):
    """What :func:`raycast_tsdf` returns (unpacks as ``depth, normals, valid``).

    Attributes:
        depth: :math:`(H, W)` camera z-depth of the surface, 0 where ``valid`` is False.
        normals: :math:`(H, W, 3)` unit normals in the camera frame, pointing towards free space (the camera);
            0 where invalid.
        valid: :math:`(H, W)` bool, a surface was found.
    """

    depth: torch.Tensor
    normals: torch.Tensor
    valid: torch.Tensor


class _Grid:
    """Trilinear access to one volume: ``grid_sample`` for the march, an observed-only interpolation for hits."""

    def __init__(self, tsdf: torch.Tensor, weight: torch.Tensor, size: float, min_weight: float = 0.0):
        self.R = tsdf.shape[0]
        self.size = size
        self.vs = size / self.R
        self.vol = tsdf[None, None]
        self.tsdf_flat = tsdf.reshape(-1)
        self.weight_flat = weight.reshape(-1)
        self.min_weight = min_weight
        R = self.R
        self.offsets = torch.tensor(
            [a * R * R + b * R + c for a in (0, 1) for b in (0, 1) for c in (0, 1)], device=tsdf.device
        )
        self.half = self.vs * (R / 2 - 0.5)  # the centres' hull: [-half, half]^3

    def sample(self, p: torch.Tensor) -> torch.Tensor:
        """Normalised TSDF at volume points ``p`` :math:`(N, 3)` inside the centres' hull: :math:`(N,)`."""
        g = (p * (2.0 / self.size)).flip(-1).view(1, -1, 1, 1, 3)
        return F.grid_sample(self.vol, g, mode="bilinear", padding_mode="border", align_corners=False).view(-1)

    def sample_observed(self, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        r"""Trilinear TSDF over the observed voxels of the stencil only, and the observed mass.

        :math:`f = \sum_i c_i o_i f_i / \sum_i c_i o_i` and :math:`\sum_i c_i o_i` with trilinear coefficients
        :math:`c_i` and :math:`o_i = [w_i > \text{min\_weight}]`; ``f`` is 1 where nothing is observed.
        """
        R = self.R
        x = p.clamp(-self.half, self.half) / self.vs + (R / 2 - 0.5)
        i0 = x.floor().clamp_(0, R - 2)
        fr = x - i0
        i0 = i0.long()
        base = (i0[:, 0] * R + i0[:, 1]) * R + i0[:, 2]
        idx = (base[:, None] + self.offsets).view(-1)  # (N * 8) in (a, b, c) order
        f = self.tsdf_flat.index_select(0, idx).view(-1, 8)
        o = self.weight_flat.index_select(0, idx).view(-1, 8) > self.min_weight
        fx, fy, fz = fr.unbind(-1)
        cxy = (torch.stack([1 - fx, fx], -1)[:, :, None] * torch.stack([1 - fy, fy], -1)[:, None, :]).view(-1, 4, 1)
        c = (cxy * torch.stack([1 - fz, fz], -1)[:, None, :]).view(-1, 8)
        c = torch.where(o, c, torch.zeros_like(c))
        mass = c.sum(-1)
        val = torch.where(mass > 0, (c * f).sum(-1) / mass.clamp_min(1e-12), torch.ones_like(mass))
        return val, mass

    def gradient(self, p: torch.Tensor, observed_only: torch.Tensor) -> torch.Tensor:
        """Central-difference gradient (one voxel either side) of the TSDF: :math:`(N, 3)`; over observed voxels
        only at the points flagged by ``observed_only`` :math:`(N,)` (plain trilinear elsewhere, faster)."""
        e = torch.eye(3, dtype=p.dtype, device=p.device) * self.vs
        q = torch.cat([p[:, None] + e, p[:, None] - e], 1).clamp(-self.half, self.half)  # (N, 6, 3)
        f = self.sample(q.reshape(-1, 3)).view(-1, 6)
        sel = torch.nonzero(observed_only).view(-1)
        if sel.numel():
            f_obs, _ = self.sample_observed(q[sel].reshape(-1, 3))
            f[sel] = f_obs.view(-1, 6)
        # at the cube's border a sample is clamped onto the hull: divide by the actual spacing (one-sided there)
        span = (q[:, :3] - q[:, 3:]).diagonal(dim1=1, dim2=2).clamp_min(1e-3 * self.vs)
        return (f[:, :3] - f[:, 3:]) * (2 * self.vs / span)


def raycast_rays(
    tsdf: torch.Tensor,
    weight: torch.Tensor,
    size: float,
    truncation: float,
    origins: torch.Tensor,
    directions: torch.Tensor,
    near: torch.Tensor,
    far: torch.Tensor,
    step: float = 0.5,
    refine: int = 2,
    min_weight: float = 0.0,
    min_observed: float = 0.5,
    max_steps: int | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    r"""March rays in the volume frame and return their first + to - crossing (module docstring for the maths).

    Args:
        tsdf: :math:`(R, R, R)` normalised TSDF.
        weight: :math:`(R, R, R)` weights.
        size: side of the cube (volume units).
        truncation: truncation of the TSDF (volume units).
        origins: :math:`(N, 3)` ray origins in the volume frame.
        directions: :math:`(N, 3)` ray directions in the volume frame; ``t`` counts multiples of them.
        near: :math:`(N,)` start of each ray's range in ``t``.
        far: :math:`(N,)` end of each ray's range; a ray with ``far <= near`` is not marched.
        step: smallest step, in voxels.
        refine: regula-falsi refinements of each crossing.
        min_weight: a voxel counts as observed with a weight above this.
        min_observed: a hit needs at least this trilinear mass of observed voxels around it (1: all eight).
        max_steps: most samples per ray (default: enough for the longest range at the smallest step).

    Returns:
        ``(t, normals, hit)``: :math:`(N,)` the ray parameter of the surface (0 where no hit),
        :math:`(N, 3)` unit normals in the volume frame (0 where no hit), :math:`(N,)` bool.
    """
    dt, dev = tsdf.dtype, tsdf.device
    N = origins.shape[0]
    grid = _Grid(tsdf, weight, float(size), float(min_weight))
    vs = grid.vs
    o = origins.to(dt)
    d = directions.to(dt)
    dnorm = d.norm(dim=-1).clamp_min(1e-12)  # volume units per unit t
    t_out = torch.zeros(N, dtype=dt, device=dev)
    hit_out = torch.zeros(N, dtype=torch.bool, device=dev)
    n_out = torch.zeros(N, 3, dtype=dt, device=dev)

    # clip to the cube shrunk by half a voxel, then to [near, far]
    half = vs * (grid.R / 2 - 0.5)
    lo = torch.full((3,), -half, dtype=dt, device=dev)
    t0, t1, inside = ray_aabb(o, d, lo, -lo)
    t0 = torch.maximum(t0, near.to(dt))
    t1 = torch.minimum(t1, far.to(dt))
    idx = torch.nonzero(inside & (t1 > t0)).view(-1)
    if idx.numel() == 0:
        return t_out, n_out, hit_out
    min_step_vol = step * vs
    free_step_vol = max(_FREE_STEP * truncation, min_step_vol)
    if max_steps is None:
        longest = float(((t1 - t0)[idx] * dnorm[idx]).max())
        max_steps = int(math.ceil(longest / min_step_vol)) + 2

    o_a, d_a, dn_a, t_a, tend_a = o[idx], d[idx], dnorm[idx], t0[idx], t1[idx]
    f_a = grid.sample(o_a + t_a[:, None] * d_a)
    keep = f_a > 0  # a ray that starts behind a surface stops
    o_a, d_a, dn_a, t_a, tend_a, f_a, idx = (x[keep] for x in (o_a, d_a, dn_a, t_a, tend_a, f_a, idx))
    hits_t0, hits_t1, hits_f0, hits_f1, hits_idx = [], [], [], [], []
    for _ in range(max_steps):
        if idx.numel() == 0:
            break
        step_vol = torch.clamp(_FREE_STEP * truncation * f_a, min=min_step_vol, max=free_step_vol)
        t_new = torch.minimum(t_a + step_vol / dn_a, tend_a)
        f_new = grid.sample(o_a + t_new[:, None] * d_a)
        crossed = f_new <= 0
        if bool(crossed.any()):
            hits_t0.append(t_a[crossed])
            hits_t1.append(t_new[crossed])
            hits_f0.append(f_a[crossed])
            hits_f1.append(f_new[crossed])
            hits_idx.append(idx[crossed])
        go = ~crossed & (t_new < tend_a)
        o_a, d_a, dn_a, tend_a, idx = o_a[go], d_a[go], dn_a[go], tend_a[go], idx[go]
        t_a, f_a = t_new[go], f_new[go]
    if not hits_idx:
        return t_out, n_out, hit_out

    ta, tb, fa, fb, hidx = (torch.cat(x) for x in (hits_t0, hits_t1, hits_f0, hits_f1, hits_idx))
    oh, dh = o[hidx], d[hidx]
    # re-read both ends of the bracket over observed voxels only: a sign change made by unobserved voxels
    # (tsdf 1) is no surface
    fa, ma = grid.sample_observed(oh + ta[:, None] * dh)
    fb, mb = grid.sample_observed(oh + tb[:, None] * dh)
    # Unobserved voxels only raise the plain field (it is >= the observed-only one), so the observed-only field
    # may cross zero before ``ta``: step back a voxel at a time (at most a truncation) to bracket it.
    need = torch.nonzero(fa <= 0).view(-1)
    for _ in range(int(math.ceil(truncation / vs))):
        if need.numel() == 0:
            break
        t_back = ta[need] - vs / dnorm[hidx[need]]
        f_back, m_back = grid.sample_observed(oh[need] + t_back[:, None] * dh[need])
        found = f_back > 0
        fnd = need[found]
        tb[fnd], fb[fnd], mb[fnd] = ta[fnd], fa[fnd], ma[fnd]
        ta[need], fa[need], ma[need] = t_back, f_back, m_back
        need = need[~found]
    ok = (fa > 0) & (fb <= 0) & (ma >= min_observed) & (mb >= min_observed)
    t_hit = ta + (tb - ta) * fa / (fa - fb).clamp_min(1e-12)
    for _ in range(refine):
        f_hit, _ = grid.sample_observed(oh + t_hit[:, None] * dh)
        pos = f_hit > 0
        ta = torch.where(pos, t_hit, ta)
        fa = torch.where(pos, f_hit, fa)
        tb = torch.where(pos, tb, t_hit)
        fb = torch.where(pos, fb, f_hit)
        denom = fa - fb
        t_hit = torch.where(denom > 0, ta + (tb - ta) * fa / denom.clamp_min(1e-12), t_hit)
    p_hit = oh + t_hit[:, None] * dh
    _, m_hit = grid.sample_observed(p_hit)
    # the +-1 voxel stencils of the gradient reach one voxel further than the hit's own: any unobserved voxel
    # within 1.5 voxels makes its gradient use observed voxels only
    g = grid.gradient(p_hit, m_hit < 1.0 - 1e-6)
    gn = g.norm(dim=-1)
    facing = (g * dh).sum(-1) < 0  # the normal points back along the ray, to free space
    ok = ok & (m_hit >= min_observed) & (gn > 1e-6) & facing & torch.isfinite(t_hit)
    t_out[hidx] = torch.where(ok, t_hit, torch.zeros_like(t_hit))
    hit_out[hidx] = ok
    n_out[hidx] = torch.where(ok[:, None], g / gn.clamp_min(1e-12)[:, None], torch.zeros_like(g))
    return t_out, n_out, hit_out


@torch.no_grad()
def raycast_tsdf(
    volume: TSDFVolume,
    K: torch.Tensor,
    T_vol_cam: torch.Tensor,
    height: int,
    width: int,
    step: float = 0.5,
    near: float = 0.0,
    far: float = float("inf"),
    hint_depth: torch.Tensor | None = None,
    hint_margin: float | None = None,
    fallback: bool = True,
    refine: int = 2,
    min_weight: float = 0.0,
    min_observed: float = 0.5,
) -> RaycastResult:
    r"""Render depth, normals and validity of a TSDF volume's surface from a pinhole camera.

    Args:
        volume: the :class:`~objmap.fusion.TSDFVolume` to render.
        K: :math:`(3, 3)` intrinsics of the rendered image.
        T_vol_cam: :math:`(4, 4)` rigid or Sim(3) pose of the camera in the volume frame, :math:`T_{vol,cam}`.
        height, width: image size.
        step: smallest marching step, in voxels (the step near the surface).
        near, far: the depth range in camera metres.
        hint_depth: optional :math:`(H, W)` expected depth per pixel (0 or non-finite: no hint), e.g. the depth
            measured from this pose; hinted rays are marched over ``hint +- hint_margin`` first.
        hint_margin: half-width of the hinted range in camera metres (default: 2 truncations, in camera units).
        fallback: march the rays without a hint, and the hinted rays that found no surface in their range, over
            the full range (``False``: report them invalid; faster).
        refine: regula-falsi refinements of each crossing.
        min_weight: a voxel counts as observed with a weight above this.
        min_observed: a hit needs at least this trilinear mass of observed voxels around it (0.5 by default;
            1 demands all eight voxels of its stencil).

    Returns:
        :class:`RaycastResult` ``(depth, normals, valid)``; ``depth`` :math:`(H, W)`, ``normals``
        :math:`(H, W, 3)` in the camera frame, ``valid`` :math:`(H, W)`, in the volume's dtype.

    Raises:
        ShapeError, TypeError, ValueError: malformed ``K``, ``T_vol_cam``, ``hint_depth`` or sizes.
    """
    if not isinstance(volume, TSDFVolume):
        raise TypeError(f"volume: expected an objmap.fusion.TSDFVolume, got {type(volume).__name__}")
    check_intrinsics(K, "K")
    check_shape(K, ["3", "3"], "K")
    check_transform(T_vol_cam, "T_vol_cam")
    check_shape(T_vol_cam, ["4", "4"], "T_vol_cam")
    if not (int(height) == height > 0 and int(width) == width > 0):
        raise ValueError(f"height, width: expected positive ints, got {height} and {width}")
    if not (step > 0 and near >= 0 and far > near):
        raise ValueError(f"step > 0 and 0 <= near < far expected, got step={step}, near={near}, far={far}")
    H, W = int(height), int(width)
    dt, dev = volume.tsdf.dtype, volume.tsdf.device
    T = T_vol_cam.to(dt).to(dev)
    A, c = T[:3, :3], T[:3, 3]
    scale = float(torch.det(A).abs() ** (1.0 / 3.0))
    if not scale > 0:
        raise ValueError("T_vol_cam: expected a rigid or Sim(3) transform with positive scale")
    dirs_cam = pixel_rays(K.to(dev), H, W, dt).reshape(-1, 3)
    dirs = dirs_cam @ A.T
    origins = c.expand_as(dirs)
    n = H * W
    near_t = torch.full((n,), float(near), dtype=dt, device=dev)
    far_t = torch.full((n,), float(far), dtype=dt, device=dev)
    args = (volume.tsdf, volume.weight, volume.size, volume.truncation)
    kw = dict(step=step, refine=refine, min_weight=min_weight, min_observed=min_observed)

    if hint_depth is not None:
        check_shape(hint_depth, [H, W], "hint_depth")
        check_floating(hint_depth, "hint_depth")
        margin = 2.0 * volume.truncation / scale if hint_margin is None else float(hint_margin)
        if not margin > 0:
            raise ValueError(f"hint_margin: expected > 0 metres, got {hint_margin}")
        h = hint_depth.to(dt).to(dev).reshape(-1)
        hinted = torch.isfinite(h) & (h > 0)
        hs = torch.where(hinted, h, torch.zeros_like(h))
        t, nrm, hit = raycast_rays(
            *args,
            origins,
            dirs,
            torch.where(hinted, torch.clamp(hs - margin, min=float(near)), far_t),
            torch.where(hinted, torch.clamp(hs + margin, max=float(far)), near_t),
            **kw,
        )
        redo = torch.nonzero(~hit).view(-1) if fallback else torch.zeros(0, dtype=torch.long, device=dev)
    else:
        t = torch.zeros(n, dtype=dt, device=dev)
        nrm = torch.zeros(n, 3, dtype=dt, device=dev)
        hit = torch.zeros(n, dtype=torch.bool, device=dev)
        redo = torch.arange(n, device=dev)
    if redo.numel():
        t2, n2, h2 = raycast_rays(*args, origins[redo], dirs[redo], near_t[redo], far_t[redo], **kw)
        t[redo], nrm[redo], hit[redo] = t2, n2, h2

    # normals back to the camera frame: n_cam = R^T n_vol (the scale does not change directions)
    R = A / scale
    normals = nrm @ R
    normals = torch.where(hit[:, None], normals, torch.zeros_like(normals))
    depth = torch.where(hit, t, torch.zeros_like(t))
    check_finite(depth, "raycast depth")
    return RaycastResult(depth.view(H, W), normals.view(H, W, 3), hit.view(H, W))
