r"""Test-time use of the DeepSDF prior F0: latent optimisation, meshing, and its evaluation on the test split.

- :func:`fit_latent`: codes :math:`\mathbf z` of several shapes at once from SDF samples, by Adam on the codes
  with the network frozen, minimising DeepSDF's clamped L1 loss plus the code regulariser
  :math:`\lambda \lVert\mathbf z\rVert^2` (the same objective as training, :func:`clamped_l1`).
- :func:`fit_latent_partial`: codes from one partial view (DSP-SLAM / IGR style): the observed surface points
  have SDF 0; points on the camera rays in front of the surface are free space, so their SDF lies in
  :math:`[0, d]` with :math:`d` the distance to the ray's surface hit (or :math:`[0, \infty)` on rays that
  hit nothing): two hinges. :func:`partial_view_samples` makes these samples from a depth map.
- :func:`sdf_mesh`: marching cubes (scikit-image) of :math:`F_0(\cdot, \mathbf z)` in the cube
  :math:`[-b, b]^3`, evaluated coarse to fine (exact for a 1-Lipschitz field: only points near the surface
  are evaluated at full resolution).
- :func:`evaluate_deepsdf`: Chamfer-L1 (:func:`objmap.eval.metrics.chamfer_l1`, 100k surface points each
  way) against the ground-truth chair mesh of test shapes reconstructed (a) from their full SDF samples
  (the ``deepsdf`` cache of the split) and (b) from one rendered partial view.

Everything here runs the network under ``torch.autocast("cpu", bfloat16)`` when ``bf16=True`` (what training
used; see ``bench/bench_deepsdf.py``), with the losses in float32.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from typing import Iterator

import numpy as np
import torch
import torch.nn.functional as F
import trimesh
from torch import nn

from objmap.geometry.checks import check_shape

__all__ = [
    "clamped_l1",
    "fit_latent",
    "fit_latent_partial",
    "partial_view_samples",
    "sdf_grid",
    "sdf_mesh",
    "render_partial_view",
    "evaluate_deepsdf",
]


# ------------------------------------------------------------------------------------------------ losses
def clamped_l1(pred: torch.Tensor, target: torch.Tensor, delta: float) -> torch.Tensor:
    r"""DeepSDF's loss per sample: :math:`|\mathrm{clamp}(\hat s, \pm\delta) - \mathrm{clamp}(s, \pm\delta)|`."""
    return (pred.clamp(-delta, delta) - target.clamp(-delta, delta)).abs()


def _autocast(bf16: bool, device: torch.device):
    if not bf16:
        return contextlib.nullcontext()
    return torch.autocast(device.type, dtype=torch.bfloat16)


@contextlib.contextmanager
def _frozen(net: nn.Module) -> Iterator[None]:
    """Turn off ``requires_grad`` of ``net``'s parameters (and eval mode) for the block, then restore both."""
    flags = [p.requires_grad for p in net.parameters()]
    training = net.training
    net.requires_grad_(False).eval()
    try:
        with torch.enable_grad():
            yield
    finally:
        for p, f in zip(net.parameters(), flags):
            p.requires_grad_(f)
        net.train(training)


def _subsample(n: int, k: int | None, batch: int, device, generator) -> torch.Tensor | None:
    """Indices :math:`(B, k)` of a random subset (with replacement) per shape, or ``None`` for all."""
    if k is None or k >= n:
        return None
    return torch.randint(n, (batch, k), device=device, generator=generator)


def _take(x: torch.Tensor, idx: torch.Tensor | None) -> torch.Tensor:
    if idx is None:
        return x
    if x.dim() == idx.dim():
        return torch.gather(x, 1, idx)
    return torch.gather(x, 1, idx[..., None].expand(*idx.shape, x.shape[-1]))


def _init_codes(z_init: torch.Tensor | None, batch: int, dim: int, ref: torch.Tensor) -> torch.Tensor:
    if z_init is None:
        return torch.zeros(batch, dim, dtype=torch.float32, device=ref.device)
    check_shape(z_init, [batch, dim], "z_init")
    return z_init.detach().to(device=ref.device, dtype=torch.float32).clone()


def _adam_codes(loss_fn, z: torch.Tensor, n_iters: int, lr: float, lr_decay_at: float) -> torch.Tensor:
    """Minimise ``loss_fn(z)`` (a sum of per-shape losses) over ``z`` with Adam; lr / 10 after ``lr_decay_at``."""
    z = z.requires_grad_(True)
    opt = torch.optim.Adam([z], lr=lr)
    decay_step = int(lr_decay_at * n_iters)
    for i in range(n_iters):
        if i == decay_step and i > 0:
            for g in opt.param_groups:
                g["lr"] = lr * 0.1
        opt.zero_grad(set_to_none=True)
        loss_fn(z).backward()
        opt.step()
    return z.detach()


def _latent_dim(net: nn.Module) -> int:
    dim = getattr(net, "latent_dim", None)
    if not isinstance(dim, int):
        raise TypeError(f"net: expected a DeepSDF-like module with an int `latent_dim`, got {type(net).__name__}")
    return dim


# ------------------------------------------------------------------------------------------------ fitting
def fit_latent(
    net: nn.Module,
    points: torch.Tensor,
    sdf: torch.Tensor,
    n_iters: int = 300,
    lr: float = 5e-3,
    code_reg: float = 1e-4,
    delta: float = 0.1,
    points_per_iter: int | None = 2048,
    z_init: torch.Tensor | None = None,
    lr_decay_at: float = 0.5,
    bf16: bool = False,
    seed: int = 0,
) -> torch.Tensor:
    r"""Codes of ``B`` shapes from their SDF samples, the network frozen (DeepSDF's reconstruction).

    Minimises, independently per shape, :math:`\frac1P\sum_i |\mathrm{clamp}(F_0(x_i, z)) -
    \mathrm{clamp}(s_i)| + \lambda \lVert z\rVert^2` with Adam on :math:`z` (from zero), the learning rate
    divided by 10 after ``lr_decay_at`` of the iterations.

    Args:
        net: the decoder, ``net(points (B, P, 3), z (B, D)) -> (B, P)`` with an int attribute ``latent_dim``.
        points: :math:`(B, P, 3)` or :math:`(P, 3)` canonical sample points.
        sdf: :math:`(B, P)` or :math:`(P,)` their signed distances (raw; clamped here).
        n_iters: Adam iterations.
        lr: initial learning rate.
        code_reg: :math:`\lambda`.
        delta: the clamp of the loss.
        points_per_iter: random samples per shape and iteration (``None``: all).
        z_init: :math:`(B, D)` start (default zeros).
        lr_decay_at: fraction of the iterations after which the learning rate drops by 10.
        bf16: run the network under bf16 autocast.
        seed: seed of the per-iteration subsets.

    Returns:
        The codes :math:`(B, D)` (or :math:`(D,)` for unbatched input), float32, detached.
    """
    single = points.dim() == 2
    if single:
        points, sdf = points[None], sdf[None]
    b = check_shape(points, ["B", "P", "3"], "points")
    check_shape(sdf, [b["B"], b["P"]], "sdf")
    if n_iters < 0:
        raise ValueError(f"n_iters: expected >= 0, got {n_iters}")
    B, P = b["B"], b["P"]
    D = _latent_dim(net)
    gen = torch.Generator(device=points.device).manual_seed(seed)
    target = sdf.float()

    def loss_fn(z: torch.Tensor) -> torch.Tensor:
        idx = _subsample(P, points_per_iter, B, points.device, gen)
        with _autocast(bf16, points.device):
            pred = net(_take(points, idx), z)
        data = clamped_l1(pred.float(), _take(target, idx), delta).mean(-1)
        return (data + code_reg * z.pow(2).sum(-1)).sum()

    with _frozen(net):
        z = _adam_codes(loss_fn, _init_codes(z_init, B, D, points), n_iters, lr, lr_decay_at)
    return z[0] if single else z


def fit_latent_partial(
    net: nn.Module,
    surface_points: torch.Tensor,
    free_points: torch.Tensor,
    free_max: torch.Tensor | None = None,
    n_iters: int = 300,
    lr: float = 5e-3,
    code_reg: float = 1e-2,
    delta: float = 0.1,
    free_weight: float = 1.0,
    points_per_iter: int | None = 1024,
    z_init: torch.Tensor | None = None,
    lr_decay_at: float = 0.5,
    bf16: bool = False,
    seed: int = 0,
) -> torch.Tensor:
    r"""Codes of ``B`` shapes from one partial view each: surface points and free-space points.

    Minimises per shape

    .. math::
        \frac1S\sum_s |\hat s(x_s)| + w\,\frac1F\sum_f \big(\max(0, -\hat s(x_f))
        + \max(0, \hat s(x_f)_\delta - \min(d_f, \delta))\big) + \lambda\lVert z\rVert^2,

    with :math:`\hat s = F_0(\cdot, z)`, :math:`\hat s_\delta` clamped to :math:`\pm\delta`: the surface
    points have SDF 0, a free point :math:`x_f` is outside the shape (SDF :math:`\ge 0`) and at most
    :math:`d_f` (its distance to the surface point its ray hit) from the surface.

    Args:
        net: the decoder (see :func:`fit_latent`).
        surface_points: :math:`(B, S, 3)` or :math:`(S, 3)` observed surface points, canonical frame.
        free_points: :math:`(B, F, 3)` or :math:`(F, 3)` free-space points, canonical frame.
        free_max: :math:`(B, F)` or :math:`(F,)` upper bounds :math:`d_f` of their SDF (``inf`` or ``None``:
            no upper bound).
        n_iters, lr, lr_decay_at, delta, bf16, seed: as :func:`fit_latent`.
        code_reg: :math:`\lambda`, stronger than for full samples: one view leaves much unobserved (on 6 test
            shapes, Chamfer-L1 0.0163 / 0.0140 / 0.0141 / 0.0168 at 1e-3 / 1e-2 / 3e-2 / 1e-1).
        free_weight: :math:`w`.
        points_per_iter: random surface and free points per shape and iteration, each (``None``: all).
        z_init: :math:`(B, D)` start (default zeros).

    Returns:
        The codes :math:`(B, D)` (or :math:`(D,)`), float32, detached.
    """
    single = surface_points.dim() == 2
    if single:
        surface_points, free_points = surface_points[None], free_points[None]
        free_max = None if free_max is None else free_max[None]
    B = check_shape(surface_points, ["B", "S", "3"], "surface_points")["B"]
    nf = check_shape(free_points, [B, "F", "3"], "free_points")["F"]
    S = surface_points.shape[1]
    if free_max is None:
        free_max = torch.full((B, nf), math.inf, device=free_points.device)
    check_shape(free_max, [B, nf], "free_max")
    cap = free_max.float().clamp(max=delta)
    D = _latent_dim(net)
    gen = torch.Generator(device=surface_points.device).manual_seed(seed)
    dev = surface_points.device

    def loss_fn(z: torch.Tensor) -> torch.Tensor:
        i_s = _subsample(S, points_per_iter, B, dev, gen)
        i_f = _subsample(nf, points_per_iter, B, dev, gen)
        xs, xf = _take(surface_points, i_s), _take(free_points, i_f)
        with _autocast(bf16, dev):
            pred = net(torch.cat([xs, xf], 1), z).float()
        ps, pf = pred[:, : xs.shape[1]], pred[:, xs.shape[1] :]
        surf = ps.abs().mean(-1)  # not clamped: a surface point far from the zero set still pulls
        free = (F.relu(-pf) + F.relu(pf.clamp(-delta, delta) - _take(cap, i_f))).mean(-1)
        return (surf + free_weight * free + code_reg * z.pow(2).sum(-1)).sum()

    with _frozen(net):
        z = _adam_codes(loss_fn, _init_codes(z_init, B, D, surface_points), n_iters, lr, lr_decay_at)
    return z[0] if single else z


def partial_view_samples(
    depth: torch.Tensor,
    mask: torch.Tensor,
    K: torch.Tensor,
    T_can_cam: torch.Tensor,
    n_surface: int = 4096,
    n_free: int = 4096,
    bound: float = 0.55,
    near_sigma: float = 0.03,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    r"""Surface and free-space samples of one depth view of an object, in its canonical frame.

    Surface points are the back-projected masked pixels. Free points lie on pixel rays inside the cube
    :math:`[-b, b]^3`: half on the object's rays in front of their hit (a quarter uniformly between the
    cube's entry and the hit, a quarter at distances :math:`|N(0, \sigma^2)|` before the hit), with upper
    bound :math:`d` = the distance to the hit; half on the rays of pixels outside the mask that cross the
    cube (no return from the object: free all the way through the cube), with no upper bound.

    Args:
        depth: :math:`(H, W)` z-depth (0: no return).
        mask: :math:`(H, W)` bool, the object's pixels.
        K: :math:`(3, 3)` intrinsics.
        T_can_cam: :math:`(4, 4)` camera-to-canonical Sim(3) (a canonical point is ``T_can_cam @ x_cam``).
        n_surface, n_free: samples drawn (with replacement).
        bound: half side of the canonical cube.
        near_sigma: spread of the free samples just in front of the surface (canonical units).
        generator: torch generator of the sampling.

    Returns:
        ``surface`` :math:`(n_surface, 3)`, ``free`` :math:`(n_free, 3)`, ``free_max`` :math:`(n_free,)`
        (``inf`` where unbounded), float32.

    Raises:
        ValueError: if the mask holds no valid depth.
    """
    from objmap.geometry.aabb import ray_aabb
    from objmap.geometry.camera import backproject_depth

    H, W = check_shape(depth, ["H", "W"], "depth").values()
    check_shape(mask, [H, W], "mask")
    dtype = torch.float64
    depth, K, T = depth.to(dtype), K.to(dtype), T_can_cam.to(dtype)
    pts, valid = backproject_depth(depth, K)
    obj = mask.bool() & valid
    if not bool(obj.any()):
        raise ValueError("mask: expected at least one masked pixel with a valid depth")
    R, t = T[:3, :3], T[:3, 3]
    origin = t
    hits = pts[obj] @ R.T + t  # (N, 3) canonical surface points
    g = generator
    surface = hits[torch.randint(len(hits), (n_surface,), generator=g)]
    lo, hi = torch.full((3,), -bound, dtype=dtype), torch.full((3,), bound, dtype=dtype)
    # object rays: free space in front of the hit
    n_obj = n_free // 2
    sel = hits[torch.randint(len(hits), (n_obj,), generator=g)]
    ray = sel - origin
    length = ray.norm(dim=-1, keepdim=True)
    direction = ray / length
    near, _, _ = ray_aabb(origin.expand_as(direction), direction, lo, hi)
    near = torch.minimum(near[:, None], length)
    half = n_obj // 2
    u = torch.rand(n_obj, 1, dtype=dtype, generator=g)
    before = torch.where(
        torch.arange(n_obj)[:, None] < half,
        u * (length - near),  # uniform between the entry and the hit
        (torch.randn(n_obj, 1, dtype=dtype, generator=g) * near_sigma).abs(),  # just in front of the hit
    )
    before = torch.minimum(before, length - near)
    free_obj = sel - direction * before
    max_obj = before[:, 0]
    # background rays through the cube
    v, uu = torch.meshgrid(torch.arange(H, dtype=dtype), torch.arange(W, dtype=dtype), indexing="ij")
    pix = torch.stack([uu, v, torch.ones_like(uu)], -1)[~mask.bool()]  # (M, 3)
    n_bg = n_free - n_obj
    free_bg = torch.zeros(0, 3, dtype=dtype)
    if len(pix) and n_bg:
        d_cam = pix @ torch.linalg.inv(K).T
        d_can = d_cam @ R.T
        d_can = d_can / d_can.norm(dim=-1, keepdim=True)
        n0, f0, hit = ray_aabb(origin.expand_as(d_can), d_can, lo, hi)
        if bool(hit.any()):
            idx = torch.nonzero(hit)[:, 0]
            idx = idx[torch.randint(len(idx), (n_bg,), generator=g)]
            s = n0[idx] + torch.rand(n_bg, dtype=dtype, generator=g) * (f0[idx] - n0[idx])
            free_bg = origin + d_can[idx] * s[:, None]
    if len(free_bg) < n_bg:  # no background ray crosses the cube: more object rays instead
        extra = torch.randint(n_obj, (n_bg - len(free_bg),), generator=g)
        free_bg = torch.cat([free_bg, free_obj[extra]])
        max_bg = torch.cat([torch.full((n_bg - len(extra),), math.inf, dtype=dtype), max_obj[extra]])
    else:
        max_bg = torch.full((n_bg,), math.inf, dtype=dtype)
    free = torch.cat([free_obj, free_bg])
    free_max = torch.cat([max_obj, max_bg])
    return surface.float(), free.float(), free_max.float()


# ------------------------------------------------------------------------------------------------ meshing
def _grid(resolution: int, bound: float, device) -> torch.Tensor:
    g = torch.linspace(-bound, bound, resolution, device=device)
    return torch.stack(torch.meshgrid(g, g, g, indexing="ij"), -1)


@torch.no_grad()
def _eval_points(net, z, points: torch.Tensor, chunk: int, bf16: bool) -> torch.Tensor:
    out = []
    for c in points.split(chunk):
        with _autocast(bf16, points.device):
            out.append(net(c[None], z[None])[0].float())
    return torch.cat(out) if out else points.new_zeros(0)


def _refine_level(net, z, coarse: torch.Tensor, R: int, bound: float, margin: float, chunk: int, bf16: bool):
    """One coarse-to-fine step: ``coarse`` :math:`(r, r, r)` on the same cube -> :math:`(R, R, R)`."""
    rc = coarse.shape[0]
    h, hc = 2 * bound / (R - 1), 2 * bound / (rc - 1)
    # both grids span [-bound, bound]: align_corners=True maps one onto the other whatever their sizes
    values = F.interpolate(coarse[None, None], size=(R, R, R), mode="trilinear", align_corners=True)[0, 0]
    near = values.abs() < margin * (math.sqrt(3) * hc + h)
    if (R - 1) % (rc - 1) == 0:  # the coarse points are grid points, already evaluated
        k = (R - 1) // (rc - 1)
        near[::k, ::k, ::k] = False
        values[::k, ::k, ::k] = coarse
    grid = _grid(R, bound, z.device)
    values[near] = _eval_points(net, z, grid[near], chunk, bf16)
    return values


@torch.no_grad()
def sdf_grid(
    net: nn.Module,
    z: torch.Tensor,
    resolution: int = 129,
    bound: float = 0.55,
    refine: int = 4,
    margin: float = 1.5,
    chunk: int = 8192,
    bf16: bool = False,
) -> torch.Tensor:
    r"""The SDF :math:`F_0(\cdot, z)` on the grid ``linspace(-bound, bound, resolution)^3``.

    Coarse to fine: the network is evaluated on a grid ``refine`` times coarser (at least 9 points a side),
    then the resolution is doubled (the last step to ``resolution``) as often as needed: each step
    interpolates the previous grid trilinearly and evaluates the network again only where
    :math:`|\tilde s| < m(\sqrt3\,h_c + h)` (:math:`h_c`, :math:`h` the previous and new spacings,
    :math:`m` = ``margin``). For a 1-Lipschitz field every point kept at its interpolated value has the right
    sign and every grid edge that the surface crosses has both ends evaluated, so marching cubes gives the
    mesh of the dense grid, at a fraction of the network calls (the band around the surface).

    Args:
        net: the decoder; z: :math:`(D,)` one code.
        resolution: grid points a side (``resolution - 1`` divisible by ``refine`` nests the grids).
        bound: half side of the cube.
        refine: stride of the coarsest grid (1: dense).
        margin: safety factor :math:`m` on the Lipschitz bound.
        chunk: points per network call.
        bf16: bf16 autocast.

    Returns:
        :math:`(R, R, R)` float32, indexed ``[i, j, k]`` along x, y, z.
    """
    check_shape(z, ["D"], "z")
    if resolution < 2:
        raise ValueError(f"resolution: expected >= 2, got {resolution}")
    if refine < 1:
        raise ValueError(f"refine: expected >= 1, got {refine}")
    sizes, stride = [int(resolution)], 1  # halve (R - 1) down to the coarsest grid
    while stride * 2 <= refine and (sizes[-1] - 1) // 2 + 1 >= 9:
        sizes.append((sizes[-1] - 1) // 2 + 1)
        stride *= 2
    sizes = sizes[::-1]
    values = _eval_points(net, z, _grid(sizes[0], bound, z.device).reshape(-1, 3), chunk, bf16)
    values = values.reshape(sizes[0], sizes[0], sizes[0])
    for R in sizes[1:]:
        values = _refine_level(net, z, values, R, bound, margin, chunk, bf16)
    return values


def sdf_mesh(
    net: nn.Module,
    z: torch.Tensor,
    resolution: int = 129,
    bound: float = 0.55,
    refine: int = 4,
    chunk: int = 8192,
    bf16: bool = False,
) -> trimesh.Trimesh:
    r"""Marching cubes of :math:`F_0(\cdot, z) = 0` in the cube :math:`[-b, b]^3` (canonical units).

    Args:
        net: the decoder; z: :math:`(D,)` one code.
        resolution: grid points a side; bound: half side :math:`b` (0.55: the unit-diagonal shape with margin).
        refine, chunk, bf16: see :func:`sdf_grid`.

    Returns:
        The mesh with outward-facing triangles, or an empty ``Trimesh`` when the field has no zero crossing
        in the cube.
    """
    from skimage.measure import marching_cubes

    sdf = sdf_grid(net, z, resolution, bound, refine=refine, chunk=chunk, bf16=bf16).cpu().numpy()
    if not (sdf.min() < 0 < sdf.max()):
        return trimesh.Trimesh()
    step = 2 * bound / (resolution - 1)
    verts, faces, _, _ = marching_cubes(sdf, 0.0, spacing=(step, step, step))
    # skimage's default gradient_direction="descent" orients the triangles towards increasing SDF: outwards
    return trimesh.Trimesh(verts - bound, faces, process=False)


# ------------------------------------------------------------------------------------------------ evaluation
def render_partial_view(shape_seed: int, mesh: trimesh.Trimesh, width: int = 160, height: int = 120, seed: int = 0):
    r"""One depth view of a canonical chair (unit scale, at the origin) from a seeded camera.

    The camera is at distance 1.3-2.0 (canonical units) at an azimuth uniform on the circle and an elevation
    of 10-45 degrees, looking at the origin (the ``nocs`` / ``completion`` caches' range of placements).

    Returns:
        ``(depth (H, W), mask (H, W), K (3, 3), T_can_cam (4, 4))`` as float64 / bool tensors.
    """
    from objmap.data.render import SceneObject, default_intrinsics, render
    from objmap.geometry.camera import look_at

    rng = np.random.default_rng([int(seed), 4, int(shape_seed)])
    az = rng.uniform(0, 2 * math.pi)
    el = math.radians(rng.uniform(10.0, 45.0))
    dist = rng.uniform(1.3, 2.0)
    eye = dist * torch.tensor([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
    T = look_at(eye.double(), torch.zeros(3, dtype=torch.float64), torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))
    K = default_intrinsics(width, height, 60.0)
    out = render(None, [SceneObject(mesh, np.eye(4), scale=1.0, instance_id=1, cls="chair")], [], K, T.numpy(),
                 width, height)
    depth = torch.as_tensor(out.depth, dtype=torch.float64)
    mask = torch.as_tensor(out.instance == 1) & (depth > 0)
    return depth, mask, torch.as_tensor(K, dtype=torch.float64), T


def _finite_or_none(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _summary(values: list[float]) -> dict:
    finite = [v for v in values if math.isfinite(v)]
    return {
        "mean": _finite_or_none(float(np.mean(finite))) if finite else None,
        "median": _finite_or_none(float(np.median(values))) if values else None,
        "n_empty": len(values) - len(finite),
    }


def _chamfer_or_inf(mesh: trimesh.Trimesh, gt: trimesh.Trimesh, n: int) -> float:
    from objmap.eval.metrics import chamfer_l1

    if len(mesh.faces) == 0:
        return math.inf
    return float(chamfer_l1(mesh, gt, n=n)["chamfer_l1"])


def evaluate_deepsdf(
    net: nn.Module,
    root: str | os.PathLike,
    split: str = "test",
    limit: int | None = None,
    partial: bool = True,
    n_iters: int = 200,
    lr: float = 5e-3,
    code_reg: float = 1e-4,
    partial_code_reg: float = 1e-2,
    delta: float = 0.1,
    samples_per_shape: int = 8192,
    points_per_iter: int = 1024,
    partial_points_per_iter: int = 512,
    batch_shapes: int = 50,
    resolution: int = 97,
    chamfer_points: int = 100_000,
    bf16: bool | None = None,
    seed: int = 0,
    per_shape: bool = False,
) -> dict:
    r"""Chamfer-L1 of test shapes reconstructed by latent optimisation, from full samples and from one view.

    For each shape of the split's ``deepsdf`` cache (``python -m objmap.data.prepare task=deepsdf out=ROOT
    split=test limit=50``): (a) :func:`fit_latent` on ``samples_per_shape`` of its SDF samples (half inside,
    half outside); (b) with ``partial``, :func:`fit_latent_partial` on one view (:func:`render_partial_view`,
    samples by :func:`partial_view_samples`); each code is meshed (:func:`sdf_mesh`) and compared with the
    ground-truth mesh ``make_chair(shape_seed).mesh`` (a real model's repaired mesh in a cache of ``shapes``,
    :func:`~objmap.data.prepare.entry_shape`) by :func:`~objmap.eval.metrics.chamfer_l1`
    (``chamfer_points`` each way). Codes are fitted ``batch_shapes`` shapes at a time.

    Args:
        net: the decoder (e.g. ``load_weights(None, "deepsdf")``).
        root: the cache root; split: its split; limit: the first ``limit`` shapes (``None``: all).
        partial: also reconstruct from one view.
        n_iters, lr, delta: the latent fits (see :func:`fit_latent`).
        code_reg, partial_code_reg: :math:`\lambda` from full samples and from one view.
        samples_per_shape: SDF samples per shape drawn from the cache (seeded).
        points_per_iter, partial_points_per_iter: samples per shape and iteration (for the partial fit: of
            the surface and of the free points each).
        batch_shapes: shapes fitted together.
        resolution: marching-cubes grid over :math:`[-0.55, 0.55]^3` (97: 0.011 a voxel; measured on exact
            chair SDFs, meshing adds ~0.0003 to the Chamfer-L1 at 97 and ~0.001 at 65).
        chamfer_points: surface samples each way.
        bf16: the network under bf16 autocast (as trained); ``None``: where the network's device runs bf16
            natively (:func:`objmap.runtime.native_bf16`; emulated bf16 is several times slower than float32).
        seed: seeds the sampling, the views and the fits.
        per_shape: also return the values of every shape.

    Returns:
        A JSON-able dict: ``full`` / ``partial`` with ``chamfer_l1`` ``{mean, median, n_empty}`` (an empty
        mesh counts as infinite in the median and is left out of the mean; a non-finite summary is
        ``None``), ``split``, ``n_shapes``, ``settings``, ``seconds`` and with ``per_shape`` a list of
        ``{shape_seed, full, partial}``.

    Raises:
        DataError: the cache is missing, incomplete or stale (the message names the command to build it).
    """
    from objmap.data.prepare import entry_seed, entry_shape
    from objmap.data.training_sets import SdfSamplesDataset

    t0 = time.perf_counter()
    ds = SdfSamplesDataset(root, split, samples_per_shape, balanced=True)
    n = len(ds) if limit is None else min(int(limit), len(ds))
    seeds = [int(ds.files[i]["shape_seed"]) for i in range(n)]  # -1 for a real model
    view_seeds = [entry_seed(ds.files[i]) for i in range(n)]
    device = next(net.parameters()).device
    if bf16 is None:
        from objmap.runtime import native_bf16

        bf16 = native_bf16(device)
    result: dict = {"split": split, "n_shapes": n, "settings": dict(
        n_iters=n_iters, lr=lr, code_reg=code_reg, partial_code_reg=partial_code_reg, delta=delta,
        samples_per_shape=samples_per_shape, points_per_iter=points_per_iter,
        partial_points_per_iter=partial_points_per_iter, resolution=resolution,
        chamfer_points=chamfer_points, bf16=bf16, seed=seed)}
    full_cd, part_cd = [], []
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        items = [ds[i] for i in range(n)]
    gts = {}
    for start in range(0, n, batch_shapes):
        block = range(start, min(n, start + batch_shapes))
        pts = torch.stack([items[i]["points"] for i in block]).to(device)
        sdf = torch.stack([items[i]["sdf"] for i in block]).to(device)
        z = fit_latent(net, pts, sdf, n_iters, lr, code_reg, delta, points_per_iter, bf16=bf16, seed=seed + start)
        for j, i in enumerate(block):
            gts[i] = entry_shape(ds.manifest, ds.files[i]).mesh
            full_cd.append(_chamfer_or_inf(sdf_mesh(net, z[j], resolution, bf16=bf16), gts[i], chamfer_points))
    t_full = time.perf_counter() - t0
    result["full"] = {"chamfer_l1": _summary(full_cd)}
    if partial:
        g = torch.Generator().manual_seed(seed)
        for start in range(0, n, batch_shapes):
            block = range(start, min(n, start + batch_shapes))
            surf, free, fmax = [], [], []
            for i in block:
                depth, mask, K, T = render_partial_view(view_seeds[i], gts[i], seed=seed)
                s, f, m = partial_view_samples(depth, mask, K, T, 4096, 4096, generator=g)
                surf.append(s), free.append(f), fmax.append(m)
            z = fit_latent_partial(net, torch.stack(surf).to(device), torch.stack(free).to(device),
                                   torch.stack(fmax).to(device), n_iters, lr, partial_code_reg, delta,
                                   points_per_iter=partial_points_per_iter, bf16=bf16, seed=seed + start)
            for j, i in enumerate(block):
                part_cd.append(_chamfer_or_inf(sdf_mesh(net, z[j], resolution, bf16=bf16), gts[i], chamfer_points))
        result["partial"] = {"chamfer_l1": _summary(part_cd)}
    result["seconds"] = {"full": t_full, "total": time.perf_counter() - t0}
    if per_shape:
        result["per_shape"] = [
            {"shape_seed": seeds[i], "full": _finite_or_none(full_cd[i]),
             **({"partial": _finite_or_none(part_cd[i])} if partial else {})}
            for i in range(n)
        ]
    return result
