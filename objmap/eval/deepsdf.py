r"""The DeepSDF prior F0 on the test split: partial views, their samples, and the reconstructions' Chamfer-L1.

- :func:`partial_view_samples`: surface and free-space samples of one depth view, what
  :func:`~objmap.networks.latent.fit_latent_partial` fits a code to.
- :func:`render_partial_view`: one seeded depth view of a canonical chair.
- :func:`evaluate_deepsdf`: Chamfer-L1 (:func:`objmap.metrics.surface.chamfer_l1`, 100k surface points each
  way) against the ground-truth chair mesh of test shapes reconstructed (a) from their full SDF samples
  (the ``deepsdf`` cache of the split) and (b) from one rendered partial view.

The latent fits and the meshing of a code (:func:`clamped_l1`, :func:`fit_latent`, :func:`fit_latent_partial`,
:func:`sdf_grid`, :func:`sdf_mesh`) are in :mod:`objmap.networks.latent`, re-exported here for old imports.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np
import torch
import trimesh
from torch import nn

from objmap.geometry.camera import pixel_rays
from objmap.geometry.checks import check_shape
from objmap.metrics.surface import chamfer_l1
from objmap.networks.latent import clamped_l1, fit_latent, fit_latent_partial, sdf_grid, sdf_mesh  # re-export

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


# ------------------------------------------------------------------------------------------------ samples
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
    d_cam = pixel_rays(K, H, W, dtype)[~mask.bool()]  # (M, 3)
    n_bg = n_free - n_obj
    free_bg = torch.zeros(0, 3, dtype=dtype)
    if len(d_cam) and n_bg:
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


# ------------------------------------------------------------------------------------------------ evaluation
def render_partial_view(shape_seed: int, mesh: trimesh.Trimesh, width: int = 160, height: int = 120, seed: int = 0):
    r"""One depth view of a canonical chair (unit scale, at the origin) from a seeded camera.

    The camera is at distance 1.3-2.0 (canonical units) at an azimuth uniform on the circle and an elevation
    of 10-45 degrees, looking at the origin (the ``nocs`` / ``completion`` caches' range of placements).

    Returns:
        ``(depth (H, W), mask (H, W), K (3, 3), T_can_cam (4, 4))`` as float64 / bool tensors.
    """
    from objmap.geometry.camera import look_at
    from objmap.world.render import SceneObject, default_intrinsics, render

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
    :func:`~objmap.data.prepare.entry_shape`) by :func:`~objmap.metrics.surface.chamfer_l1`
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
