r"""Ray-marched expected depth from an occupancy field (paper eq. ``render_loss``; Sucar et al. 3DV 2020).

Along a ray with depth samples :math:`d_1 < \dots < d_S` and occupancies :math:`o_i \in [0, 1]`, the
termination probability of sample :math:`i` is :math:`w_i = o_i \prod_{j<i} (1 - o_j)` and the expected depth
is :math:`D = \sum_i w_i d_i`.

**Non-terminating rays.** :math:`\sum_i w_i = 1 - \prod_i (1 - o_i) \le 1`; the remaining mass
:math:`1 - \sum_i w_i` is put at a background depth :math:`b` (the ray's far bound by default, as in iMAP /
Sucar et al.), so :math:`D = \sum_i w_i d_i + (1 - \sum_i w_i)\,b` is always finite and differentiable. A ray
that crosses an object's box without hitting the object therefore renders the box's exit depth.

**Misses.** A ray with an empty interval (``far <= near``; :func:`objmap.geometry.aabb.ray_aabb` returns
``near = far = 0`` for rays that miss the box) has all weights 0, ``acc = 0`` and renders :math:`D = b`: with
the default that is ``far``, i.e. 0 for a box miss, the same "no depth" value as a depth map; pass
``background_depth`` to choose another. Such rays carry no gradient; mask them out of a loss with
``acc > 0`` or with the ``hit`` of :func:`~objmap.geometry.aabb.ray_aabb`.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import torch
from torch import nn

from objmap.geometry.checks import ShapeError, check_floating, check_shape
from objmap.rendering.rays import RayBundle, _sample_along_rays

__all__ = ["termination_weights", "render_depth", "RenderOutput", "RayMarcher"]

OccupancyFn = Callable[[torch.Tensor], torch.Tensor]


class RenderOutput(NamedTuple):
    """What :func:`render_depth` returns (a tuple: ``depth, weights, acc = render_depth(...)``).

    Attributes:
        depth: :math:`(*, N)` expected camera z-depth per ray.
        weights: :math:`(*, N, S)` termination probabilities :math:`w_i` of the samples.
        acc: :math:`(*, N)` accumulated termination probability :math:`\\sum_i w_i \\in [0, 1]` (an opacity).
    """

    depth: torch.Tensor
    weights: torch.Tensor
    acc: torch.Tensor


def termination_weights(occ: torch.Tensor) -> torch.Tensor:
    r"""Ray-termination probabilities :math:`w_i = o_i \prod_{j<i} (1 - o_j)`.

    Computed with an exclusive cumulative product (no log-space trick, so ``o = 1`` is exact and its gradient
    finite), without in-place ops or data-dependent branches: safe under ``torch.func.vmap`` / ``jacrev``.

    Args:
        occ: :math:`(*, S)` occupancies in ``[0, 1]``, samples ordered front to back along the last dim.

    Returns:
        :math:`(*, S)` weights, with :math:`\sum_i w_i = 1 - \prod_i (1 - o_i) \le 1`.

    Example:
        >>> termination_weights(torch.tensor([0.5, 0.5, 1.0]))
        tensor([0.5000, 0.2500, 0.2500])
    """
    check_shape(occ, ["*", "S"], "occ")
    check_floating(occ, "occ")
    return _termination_weights(occ)


def _termination_weights(occ: torch.Tensor) -> torch.Tensor:
    free = 1.0 - occ
    transmittance = torch.cumprod(free, dim=-1)
    exclusive = torch.cat([torch.ones_like(free[..., :1]), transmittance[..., :-1]], dim=-1)
    return occ * exclusive


def render_depth(
    occupancy_fn: OccupancyFn,
    rays: RayBundle,
    n_samples: int,
    stratified: bool = False,
    generator: torch.Generator | None = None,
    background_depth: float | torch.Tensor | None = None,
) -> RenderOutput:
    r"""Render the expected depth of an occupancy field along rays.

    Samples :math:`S` depths in ``[near, far]`` (:func:`~objmap.rendering.rays.sample_along_rays`), queries
    ``occupancy_fn`` at the points ``origins + d * directions`` and composites
    :math:`D = \sum_i w_i d_i + (1 - \sum_i w_i)\,b` (see the module docstring for :math:`b` and misses).
    Differentiable with respect to everything ``occupancy_fn`` depends on (latent code, network weights, an
    object pose applied inside it) and with respect to the rays (a pose applied to them, and near/far through
    the sample depths). With ``stratified=False`` it is deterministic and works under
    ``torch.func.vmap(torch.func.jacrev(...))``.

    Args:
        occupancy_fn: maps points :math:`(*, N, S, 3)`, in the frame the rays are expressed in, to occupancy
            :math:`(*, N, S)` in ``[0, 1]`` (e.g. ``lambda x: sdf_to_occupancy(F0(x, z0), sigma)``, the
            completion network, a TSDF sampler). It is called on every sample of every ray, misses included
            (their samples collapse onto ``origins + near * directions``), and must broadcast over leading
            dims. Its output is cast to the rays' dtype before compositing (so a bf16-autocast network
            still composites in float32).
        rays: a :class:`~objmap.rendering.rays.RayBundle`: origins, directions :math:`(*, N, 3)`, near, far
            :math:`(*, N)`. Directions scaled to unit camera z make ``depth`` the camera z-depth.
        n_samples: :math:`S`, number of samples per ray.
        stratified: jitter the samples inside their bins (training); ``False`` takes bin centres.
        generator: random generator for the jitter.
        background_depth: depth :math:`b` given to the non-terminated mass and to misses: ``None`` (default)
            for each ray's ``far``; a float or a tensor broadcastable to :math:`(*, N)` otherwise.

    Returns:
        :class:`RenderOutput` ``(depth (*, N), weights (*, N, S), acc (*, N))``, all finite for finite inputs.

    Raises:
        ShapeError: if the rays' fields disagree in shape or ``occupancy_fn`` returns the wrong shape.
        ValueError: if ``n_samples < 1``.
    """
    _check_rays(rays)
    if int(n_samples) < 1:
        raise ValueError(f"n_samples: expected a positive integer, got {n_samples}")
    return _render_depth(occupancy_fn, rays, int(n_samples), stratified, generator, background_depth)


def _render_depth(
    occupancy_fn: OccupancyFn,
    rays: RayBundle,
    n_samples: int,
    stratified: bool,
    generator: torch.Generator | None,
    background_depth: float | torch.Tensor | None,
) -> RenderOutput:
    origins, directions, near, far = rays
    hit = far > near  # (*, N)
    t = _sample_along_rays(near, far, n_samples, stratified, generator)  # (*, N, S)
    points = origins.unsqueeze(-2) + t.unsqueeze(-1) * directions.unsqueeze(-2)  # (*, N, S, 3)
    occ = occupancy_fn(points)
    if not isinstance(occ, torch.Tensor) or tuple(occ.shape) != tuple(points.shape[:-1]):
        got = list(occ.shape) if isinstance(occ, torch.Tensor) else type(occ).__name__
        raise ShapeError(f"occupancy_fn: expected output of shape {list(points.shape[:-1])}, got {got}")
    # Composite in the rays' dtype: under bf16 autocast the network's output is bf16, and a cumulative
    # product of 64 bf16 factors would lose most of its precision.
    occ = occ.to(t.dtype)
    occ = torch.where(hit.unsqueeze(-1), occ, torch.zeros_like(occ))
    weights = _termination_weights(occ)
    acc = weights.sum(dim=-1)
    b = far if background_depth is None else background_depth
    depth = (weights * t).sum(dim=-1) + (1.0 - acc) * b
    return RenderOutput(depth, weights, acc)


def _check_rays(rays: RayBundle) -> None:
    if not isinstance(rays, tuple) or len(rays) != 4:
        raise TypeError(f"rays: expected a RayBundle(origins, directions, near, far), got {type(rays).__name__}")
    origins, directions, near, far = rays
    check_shape(origins, ["*", "N", "3"], "rays.origins")
    check_shape(directions, [str(s) for s in origins.shape], "rays.directions")
    check_shape(near, [str(s) for s in origins.shape[:-1]], "rays.near")
    check_shape(far, [str(s) for s in origins.shape[:-1]], "rays.far")
    for name, x in (
        ("rays.origins", origins),
        ("rays.directions", directions),
        ("rays.near", near),
        ("rays.far", far),
    ):
        check_floating(x, name)


class RayMarcher(nn.Module):
    """Module form of :func:`render_depth` with fixed sampling settings; stateless.

    Args:
        n_samples: samples per ray.
        stratified: jitter samples inside their bins (set for training; keep ``False`` inside Gauss-Newton
            and under ``torch.func``, where random ops need ``vmap(..., randomness=...)``).
        background_depth: see :func:`render_depth`.

    Example:
        >>> marcher = RayMarcher(n_samples=64)
        >>> depth, weights, acc = marcher(lambda x: sdf_to_occupancy(sdf(x), 0.01), rays)
    """

    def __init__(self, n_samples: int, stratified: bool = False, background_depth: float | None = None) -> None:
        super().__init__()
        if int(n_samples) < 1:
            raise ValueError(f"n_samples: expected a positive integer, got {n_samples}")
        self.n_samples = int(n_samples)
        self.stratified = bool(stratified)
        self.background_depth = background_depth

    def forward(
        self, occupancy_fn: OccupancyFn, rays: RayBundle, generator: torch.Generator | None = None
    ) -> RenderOutput:
        """See :func:`render_depth`."""
        return render_depth(occupancy_fn, rays, self.n_samples, self.stratified, generator, self.background_depth)

    def extra_repr(self) -> str:
        return f"n_samples={self.n_samples}, stratified={self.stratified}, background_depth={self.background_depth}"
