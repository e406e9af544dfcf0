"""Ray / axis-aligned bounding box intersection (the slab test).

The paper uses an AABB ray test (Majercik et al., JCGT 2018) to find which object models are visible from the
current viewpoint and to bound the ray-marched rendering of each object to its 3D box. This is the slab test
of that paper written for batched tensors: one ``1 / d`` per component, the entry and exit distances of the
three slabs, entry = max of the per-slab entries and exit = min of the per-slab exits.

A direction component that is exactly zero (a ray parallel to a pair of faces) is handled explicitly instead
of relying on ``0 * inf`` arithmetic: the slab then admits the whole line when the origin lies between its two
faces (faces included) and nothing otherwise. So no NaN appears, neither in the values nor in the gradients.
"""

from __future__ import annotations

import torch
from torch import nn

from objmap.geometry.checks import check_floating, check_shape

__all__ = ["ray_aabb", "RayAABB"]


def ray_aabb(
    origins: torch.Tensor,
    directions: torch.Tensor,
    box_min: torch.Tensor,
    box_max: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    r"""Intersect rays with axis-aligned boxes.

    A ray is :math:`\mathbf x(t) = \mathbf o + t\,\mathbf d`, :math:`t \ge 0`. The distances are in units of
    ``directions`` (so with the z-normalised directions of :func:`objmap.rendering.rays_from_pixels` they are
    camera z-depths). The box is closed: a ray grazing a face or an edge counts as a miss only when the
    segment inside the box has zero length.

    Args:
        origins: ray origins, :math:`(*, N, 3)`.
        directions: ray directions, :math:`(*, N, 3)` (leading dims broadcast with ``origins``), need not be
            unit length. A component equal to zero means the ray is parallel to that pair of faces.
            An all-zero direction is degenerate and reported as a miss.
        box_min: lower corner of the box, :math:`(*, 3)`, one box per batch of rays, broadcast against the
            leading dimensions of ``origins``.
        box_max: upper corner of the box, :math:`(*, 3)`, same as ``box_min``.

    Returns:
        A tuple ``(near, far, hit)``:

        - ``near``: :math:`(*, N)` distance at which the ray enters the box, clamped at 0 so that an origin
          inside the box gives ``near = 0``.
        - ``far``: :math:`(*, N)` distance at which the ray leaves the box.
        - ``hit``: :math:`(*, N)` bool, ``far > near`` (which implies ``far > 0``: a box behind the origin is
          a miss).

        For misses ``near = far = 0`` so that every output is finite, and a consumer that treats
        ``far <= near`` as "no interval" (as :func:`objmap.rendering.render_depth` does) needs no extra mask.

    Raises:
        ShapeError: if an argument does not have the shape above.
        TypeError: if an argument is not floating point.

    Example:
        >>> o = torch.tensor([[0.0, 0.0, -2.0]])
        >>> d = torch.tensor([[0.0, 0.0, 1.0]])
        >>> ray_aabb(o, d, -torch.ones(3), torch.ones(3))
        (tensor([1.]), tensor([3.]), tensor([True]))
    """
    n = check_shape(origins, ["*", "N", "3"], "origins")["N"]
    check_shape(directions, ["*", str(n), "3"], "directions")
    check_shape(box_min, ["*", "3"], "box_min")
    check_shape(box_max, ["*", "3"], "box_max")
    for name, x in (
        ("origins", origins),
        ("directions", directions),
        ("box_min", box_min),
        ("box_max", box_max),
    ):
        check_floating(x, name)
    return _ray_aabb(origins, directions, box_min, box_max)


def _ray_aabb(
    origins: torch.Tensor, directions: torch.Tensor, box_min: torch.Tensor, box_max: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The slab test without input checks (shapes as in :func:`ray_aabb`)."""
    lo = box_min.unsqueeze(-2)  # (*, 1, 3)
    hi = box_max.unsqueeze(-2)
    parallel = directions == 0
    # A safe denominator keeps both the values and the gradients finite on the parallel components; those
    # components are replaced below, and torch.where sends them no gradient.
    d_safe = torch.where(parallel, torch.ones_like(directions), directions)
    t_lo = (lo - origins) / d_safe
    t_hi = (hi - origins) / d_safe
    t_enter = torch.minimum(t_lo, t_hi)
    t_exit = torch.maximum(t_lo, t_hi)
    inf = torch.full_like(t_enter, float("inf"))
    inside_slab = (origins >= lo) & (origins <= hi)
    t_enter = torch.where(parallel, torch.where(inside_slab, -inf, inf), t_enter)
    t_exit = torch.where(parallel, torch.where(inside_slab, inf, -inf), t_exit)
    near = t_enter.amax(dim=-1).clamp(min=0.0)
    far = t_exit.amin(dim=-1)
    # isfinite(far) rejects the all-zero direction (every slab parallel): then far = +inf.
    hit = (far > near) & torch.isfinite(far)
    zero = torch.zeros_like(near)
    return torch.where(hit, near, zero), torch.where(hit, far, zero), hit


class RayAABB(nn.Module):
    """Module form of :func:`ray_aabb`; stateless, ``forward`` calls the function.

    Example:
        >>> near, far, hit = RayAABB()(origins, directions, box_min, box_max)
    """

    def forward(
        self,
        origins: torch.Tensor,
        directions: torch.Tensor,
        box_min: torch.Tensor,
        box_max: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """See :func:`ray_aabb`."""
        return ray_aabb(origins, directions, box_min, box_max)
