r"""PointNet and PointNet++ building blocks in plain torch: batched, with a validity mask for padded points.

Point clouds of different sizes travel as one padded tensor :math:`(B, N, 3)` with a bool mask
:math:`(B, N)` of the real points. Every op here ignores padded points: they are never sampled as centres,
never found by a ball query, never pooled, and never move a centroid or a scale. So the values stored at
padded positions (zeros, garbage, another cloud) cannot change the output at the real points.

Ops (pure functions):

- :func:`masked_mean`, :func:`masked_max`: reductions over real points only.
- :func:`farthest_point_sample`: iterative farthest-point sampling (PointNet++, Qi et al. 2017), started at
  the real point farthest from the centroid so that the result does not depend on the order of the points.
- :func:`ball_query`: up to ``k`` nearest real points within ``radius`` of each centre.
- :func:`gather_points`: index features by per-batch indices.
- :func:`interpolate_features`: inverse-distance interpolation from centres to points (PointNet++'s feature
  propagation).

Modules: :class:`PointMLP` (shared per-point MLP), :class:`PointNetEncoder` (per-point local feature and
masked max-pooled global feature, PointNet, Qi et al. 2017) and :class:`SetAbstraction` (FPS centres, ball
query, grouped mini-PointNet, PointNet++).
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from objmap.geometry.checks import ShapeError, check_floating, check_shape

__all__ = [
    "masked_mean",
    "masked_max",
    "farthest_point_sample",
    "ball_query",
    "gather_points",
    "interpolate_features",
    "PointMLP",
    "PointNetEncoder",
    "SetAbstraction",
]


def _check_points_valid(points: torch.Tensor, valid: torch.Tensor | None, name: str = "points") -> torch.Tensor:
    dims = check_shape(points, ["B", "N", "3"], name)
    check_floating(points, name)
    if valid is None:
        return torch.ones(points.shape[:2], dtype=torch.bool, device=points.device)
    got = check_shape(valid, ["B", "N"], "valid")
    if got != dims:
        raise ShapeError(f"valid: expected shape {[dims['B'], dims['N']]} (that of {name}), got {list(valid.shape)}")
    if valid.dtype != torch.bool:
        raise TypeError(f"valid: expected a bool mask, got {valid.dtype}")
    return valid


def masked_mean(x: torch.Tensor, mask: torch.Tensor, dim: int = 1) -> torch.Tensor:
    """Mean of ``x`` over ``dim`` counting only entries where ``mask`` is true (zero where none is).

    Args:
        x: :math:`(B, N, C)` values (``dim=1``), or any tensor whose ``dim`` matches ``mask``'s last dim.
        mask: :math:`(B, N)` bool.
        dim: the reduced dimension of ``x``.
    """
    m = mask.to(x.dtype)
    while m.dim() < x.dim():
        m = m[..., None]
    return (x * m).sum(dim) / m.sum(dim).clamp_min(1.0)


def masked_max(x: torch.Tensor, mask: torch.Tensor, dim: int = 1) -> torch.Tensor:
    """Max of ``x`` over ``dim`` taking only entries where ``mask`` is true (zero where none is).

    Args:
        x: :math:`(..., N, C)` features reduced over the point dimension ``dim``.
        mask: bool, broadcastable to ``x`` without its last (channel) dimension.
    """
    m = mask[..., None]
    low = torch.finfo(x.dtype).min
    out = torch.where(m, x, torch.full_like(x, low)).amax(dim)
    any_ = m.any(dim)
    return torch.where(any_, out, torch.zeros_like(out))


def farthest_point_sample(points: torch.Tensor, n_samples: int, valid: torch.Tensor | None = None) -> torch.Tensor:
    r"""Farthest-point sampling: ``n_samples`` well-spread real points of each cloud.

    The first centre is the real point farthest from the masked centroid; each next one is the real point
    whose distance to the centres chosen so far is largest (ties: the lowest index). A cloud with fewer real
    points than ``n_samples`` repeats its points (each distinct point appears before any repetition).

    Args:
        points: :math:`(B, N, 3)`.
        n_samples: :math:`M`, the number of centres, at least 1.
        valid: :math:`(B, N)` bool mask of real points (default: all). Every cloud needs one real point.

    Returns:
        :math:`(B, M)` long indices into ``N`` (always of real points).

    Raises:
        ShapeError, TypeError: malformed input. ValueError: ``n_samples < 1`` or a cloud without real points.
    """
    valid = _check_points_valid(points, valid)
    if n_samples < 1:
        raise ValueError(f"n_samples: expected at least 1, got {n_samples}")
    if not bool(valid.any(1).all()):
        bad = (~valid.any(1)).nonzero().flatten().tolist()[:10]
        raise ValueError(f"valid: every cloud needs at least one real point (batch elements {bad} have none)")
    B, N, _ = points.shape
    with torch.no_grad():
        x = points.detach()
        neg = torch.tensor(-1.0, dtype=x.dtype, device=x.device)
        centroid = masked_mean(x, valid)
        d0 = ((x - centroid[:, None]) ** 2).sum(-1)
        first = torch.where(valid, d0, neg).argmax(1)
        idx = torch.empty(B, n_samples, dtype=torch.long, device=x.device)
        idx[:, 0] = first
        dist = torch.full((B, N), float("inf"), dtype=x.dtype, device=x.device)
        ar = torch.arange(B, device=x.device)
        cur = first
        for i in range(1, n_samples):
            c = x[ar, cur]  # (B, 3)
            dist = torch.minimum(dist, ((x - c[:, None]) ** 2).sum(-1))
            cur = torch.where(valid, dist, neg).argmax(1)
            idx[:, i] = cur
    return idx


def gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``x[b, idx[b, ...]]``: features :math:`(B, N, C)` at indices :math:`(B, *)` -> :math:`(B, *, C)`."""
    B = x.shape[0]
    flat = idx.reshape(B, -1)
    out = torch.gather(x, 1, flat[..., None].expand(-1, -1, x.shape[-1]))
    return out.reshape(*idx.shape, x.shape[-1])


def ball_query(
    points: torch.Tensor,
    centres: torch.Tensor,
    radius: float,
    k: int,
    valid: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""The up to ``k`` nearest real points within ``radius`` of each centre.

    Args:
        points: :math:`(B, N, 3)`.
        centres: :math:`(B, M, 3)`.
        radius: ball radius (> 0), in the units of ``points``.
        k: neighbours per centre, at most ``N``.
        valid: :math:`(B, N)` bool mask of real points (default: all).

    Returns:
        ``(idx, found)``: :math:`(B, M, K)` long indices into ``N`` sorted by distance, and :math:`(B, M, K)`
        bool, true where the entry is a real point within the radius. Entries that are not found repeat the
        nearest found point of that centre (or the nearest real point if none is within the radius), so
        max-pooling over the group needs no mask.
    """
    valid = _check_points_valid(points, valid)
    dims = check_shape(centres, ["B", "M", "3"], "centres")
    if dims["B"] != points.shape[0]:
        raise ShapeError(f"centres: expected batch size {points.shape[0]}, got {dims['B']}")
    if not radius > 0:
        raise ValueError(f"radius: expected > 0, got {radius}")
    N = points.shape[1]
    if not 1 <= k <= N:
        raise ValueError(f"k: expected 1 <= k <= N={N}, got {k}")
    with torch.no_grad():
        d2 = torch.cdist(centres.detach(), points.detach()) ** 2  # (B, M, N)
        d2 = torch.where(valid[:, None], d2, torch.full_like(d2, float("inf")))
        dk, idx = torch.topk(d2, k, dim=-1, largest=False, sorted=True)
        found = dk <= radius * radius
        idx = torch.where(found, idx, idx[..., :1])
    return idx, found


def interpolate_features(
    points: torch.Tensor, centres: torch.Tensor, features: torch.Tensor, k: int = 3, eps: float = 1e-8
) -> torch.Tensor:
    r"""Inverse-distance interpolation of centre features at points (PointNet++ feature propagation).

    .. math:: f(x) = \sum_{j \in kNN(x)} \frac{1 / (d_j^2 + \epsilon)}{\sum_l 1 / (d_l^2 + \epsilon)} f_j

    Args:
        points: :math:`(B, N, 3)` where to interpolate.
        centres: :math:`(B, M, 3)`.
        features: :math:`(B, M, C)` at the centres.
        k: nearest centres used (at most ``M``).

    Returns:
        :math:`(B, N, C)`.
    """
    check_shape(points, ["B", "N", "3"], "points")
    dims = check_shape(centres, ["B", "M", "3"], "centres")
    got = check_shape(features, ["B", "M", "C"], "features")
    if got["B"] != dims["B"] or got["M"] != dims["M"]:
        raise ShapeError(f"features: expected shape [{dims['B']}, {dims['M']}, C], got {list(features.shape)}")
    k = min(k, dims["M"])
    with torch.no_grad():
        d2 = torch.cdist(points.detach(), centres.detach()) ** 2  # (B, N, M)
        dk, idx = torch.topk(d2, k, dim=-1, largest=False, sorted=True)
        inv = 1.0 / (dk + eps)
        wts = inv / inv.sum(-1, keepdim=True)
    return (gather_points(features, idx) * wts[..., None].to(features.dtype)).sum(-2)


class PointMLP(nn.Module):
    """A shared per-point MLP: ``Linear -> ReLU`` for every layer (no normalisation, so padding is inert).

    Args:
        in_dim: input channels.
        widths: output channels of each layer.
    """

    def __init__(self, in_dim: int, widths: Sequence[int]) -> None:
        super().__init__()
        if len(widths) < 1:
            raise ValueError("widths: expected at least one layer width")
        layers: list[nn.Module] = []
        d = in_dim
        for w in widths:
            layers += [nn.Linear(d, int(w)), nn.ReLU()]
            d = int(w)
        self.net = nn.Sequential(*layers)
        self.out_dim = d

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """:math:`(*, C_{in})` -> :math:`(*, C_{out})`."""
        return self.net(x)


class PointNetEncoder(nn.Module):
    """PointNet: a per-point local feature and a masked max-pooled global feature.

    Args:
        in_dim: per-point input channels (3 for coordinates).
        local_widths: layers of the per-point local MLP (its last width is the local feature).
        global_widths: layers applied to the local feature before the max-pool (its last width is the
            global feature).
    """

    def __init__(
        self, in_dim: int = 3, local_widths: Sequence[int] = (64, 64), global_widths: Sequence[int] = (128, 256)
    ) -> None:
        super().__init__()
        self.local = PointMLP(in_dim, local_widths)
        self.glob = PointMLP(self.local.out_dim, global_widths)
        self.local_dim, self.global_dim = self.local.out_dim, self.glob.out_dim

    def forward(self, x: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``x`` :math:`(B, N, C_{in})`, ``valid`` :math:`(B, N)` -> local :math:`(B, N, C_l)`, global
        :math:`(B, C_g)` (pooled over real points only)."""
        local = self.local(x)
        return local, masked_max(self.glob(local), valid, dim=1)


class SetAbstraction(nn.Module):
    r"""PointNet++ set abstraction: FPS centres, ball-query groups, a mini-PointNet per group.

    Each group feeds ``[(x_j - c) / radius, f_j]`` through a shared MLP and max-pools over the group; with
    several radii (multi-scale grouping) the pooled features are concatenated.

    Args:
        in_dim: per-point feature channels :math:`C` (0: coordinates only).
        n_centres: :math:`M` FPS centres.
        radii: ball radii (one group per radius).
        n_neighbours: neighbours per group, one per radius (or one for all).
        widths: layers of the group MLP (one MLP per radius).
    """

    def __init__(
        self,
        in_dim: int,
        n_centres: int = 128,
        radii: Sequence[float] = (0.4,),
        n_neighbours: int | Sequence[int] = 32,
        widths: Sequence[int] = (64, 128),
    ) -> None:
        super().__init__()
        self.radii = tuple(float(r) for r in radii)
        if not self.radii or any(r <= 0 for r in self.radii):
            raise ValueError(f"radii: expected positive radii, got {radii}")
        ks = [n_neighbours] * len(self.radii) if isinstance(n_neighbours, int) else list(n_neighbours)
        if len(ks) != len(self.radii):
            raise ValueError(f"n_neighbours: expected one count per radius ({len(self.radii)}), got {n_neighbours}")
        self.n_neighbours = tuple(int(k) for k in ks)
        self.n_centres = int(n_centres)
        self.mlps = nn.ModuleList(PointMLP(3 + in_dim, widths) for _ in self.radii)
        self.out_dim = sum(m.out_dim for m in self.mlps)

    def forward(
        self, points: torch.Tensor, features: torch.Tensor | None, valid: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Abstract a cloud into centres with features.

        Args:
            points: :math:`(B, N, 3)`.
            features: :math:`(B, N, C)` or ``None``.
            valid: :math:`(B, N)` bool.

        Returns:
            ``(centres, centre_features)``: :math:`(B, M, 3)` and :math:`(B, M, C_{out})`.
        """
        N = points.shape[1]
        cidx = farthest_point_sample(points, self.n_centres, valid)
        centres = gather_points(points, cidx)
        outs = []
        for radius, k, mlp in zip(self.radii, self.n_neighbours, self.mlps):
            idx, _ = ball_query(points, centres, radius, min(k, N), valid)
            rel = (gather_points(points, idx) - centres[:, :, None]) / radius  # (B, M, K, 3)
            g = rel if features is None else torch.cat([rel, gather_points(features, idx)], -1)
            outs.append(mlp(g).amax(2))  # padding entries repeat a found point: no mask needed
        return centres, torch.cat(outs, -1)
