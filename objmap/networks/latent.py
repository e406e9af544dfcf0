r"""Test-time use of the DeepSDF prior F0: codes by latent optimisation, and the mesh of a code.

- :func:`fit_latent`: codes :math:`\mathbf z` of several shapes at once from SDF samples, by Adam on the codes
  with the network frozen, minimising DeepSDF's clamped L1 loss plus the code regulariser
  :math:`\lambda \lVert\mathbf z\rVert^2` (the same objective as training, :func:`clamped_l1`).
- :func:`fit_latent_partial`: codes from one partial view (DSP-SLAM / IGR style): the observed surface points
  have SDF 0; points on the camera rays in front of the surface are free space, so their SDF lies in
  :math:`[0, d]` with :math:`d` the distance to the ray's surface hit (or :math:`[0, \infty)` on rays that
  hit nothing): two hinges. The DeepSDF evaluation's ``partial_view_samples`` makes these samples from a
  depth map.
- :func:`sdf_grid`, :func:`sdf_mesh`: :math:`F_0(\cdot, \mathbf z)` on a grid over the cube :math:`[-b, b]^3`,
  evaluated coarse to fine (exact for a 1-Lipschitz field: only points near the surface are evaluated at full
  resolution), and its zero level by marching cubes (:func:`objmap.geometry.meshing.marching_cubes`).

Used by the DeepSDF training's validation (:mod:`objmap.training.deepsdf`) and its evaluation on the test
split (``python -m objmap.eval.nets net=deepsdf``). Everything here runs the network under
``torch.autocast(device, bfloat16)`` when ``bf16=True`` (what training used; see ``bench/bench_deepsdf.py``),
with the losses in float32.
"""

from __future__ import annotations

import contextlib
import math
from typing import Iterator

import torch
import torch.nn.functional as F
import trimesh
from torch import nn

from objmap.geometry.checks import check_shape
from objmap.geometry.meshing import marching_cubes

__all__ = ["clamped_l1", "fit_latent", "fit_latent_partial", "sdf_grid", "sdf_mesh"]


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
    sdf = sdf_grid(net, z, resolution, bound, refine=refine, chunk=chunk, bf16=bf16).cpu().numpy()
    step = 2 * bound / (resolution - 1)
    # "descent" orients the triangles towards increasing SDF: outwards
    return marching_cubes(sdf, 0.0, spacing=step, origin=-bound, gradient_direction="descent")
