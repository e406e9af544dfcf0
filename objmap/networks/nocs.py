r"""The canonical correspondence network :math:`F_n` (eq. nocs_regression) and the pose it gives (eq. init loss).

:math:`F_n` maps the back-projected points of one detected object, in the camera frame, to a canonical
coordinate :math:`v \in \mathbb{R}^3` (the object's canonical frame: bounding-box diagonal 1, centred, y up)
and a confidence :math:`w \in (0, 1)` per point. The weighted Umeyama solution of the correspondences
:math:`v \mapsto x_{cam}` is the object's Sim(3) pose, :math:`x_{cam} = s R v + t`
(:func:`pose_from_correspondences`). The network is trained end to end through that solution
(:mod:`objmap.training.nocs`), so ``w`` learns to down-weight outliers without labels.

Architecture (:class:`NocsNet`): the input is normalised inside the network (masked centroid, masked median
distance to it), which makes ``v`` and ``w`` invariant to a translation and a scale of the input. Features
per point: a PointNet local feature, the PointNet global (masked max-pooled) feature and PointNet++
set-abstraction features (FPS centres, multi-scale ball-query groups) interpolated back to every point;
an MLP head gives ``v`` and the logit of ``w``. Padded points (``valid`` false) take no part and get
``v = 0``, ``w = 0`` exactly.

Pose errors shared by training and evaluation: :func:`rotation_angle` (geodesic, numerically safe),
:func:`pose_errors`.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import torch
from torch import nn

from objmap.geometry.checks import ShapeError, check_floating, check_shape
from objmap.geometry.lie import vee
from objmap.geometry.umeyama import Umeyama
from objmap.networks.pointnet import (
    PointMLP,
    PointNetEncoder,
    SetAbstraction,
    interpolate_features,
    masked_mean,
)

__all__ = [
    "NocsInit",
    "NocsInitOutput",
    "NocsNet",
    "normalise_cloud",
    "pose_from_correspondences",
    "rotation_angle",
    "pose_errors",
]


_UMEYAMA = Umeyama(allow_degenerate=True, return_valid=True)


def _check_input(points: torch.Tensor, valid: torch.Tensor | None) -> torch.Tensor:
    dims = check_shape(points, ["B", "N", "3"], "points")
    check_floating(points, "points")
    if valid is None:
        valid = torch.ones(points.shape[:2], dtype=torch.bool, device=points.device)
    got = check_shape(valid, ["B", "N"], "valid")
    if got != dims:
        raise ShapeError(f"valid: expected shape {[dims['B'], dims['N']]} (that of points), got {list(valid.shape)}")
    if valid.dtype != torch.bool:
        raise TypeError(f"valid: expected a bool mask, got {valid.dtype}")
    return valid


def normalise_cloud(points: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    r"""Centre and scale each cloud by statistics of its real points only.

    :math:`\hat x = (x - c) / r` with :math:`c` the masked centroid and :math:`r` the masked median of
    :math:`\|x - c\|` (robust to a minority of outliers). Padded points are set to 0.

    Args:
        points: :math:`(B, N, 3)`; valid: :math:`(B, N)` bool, at least one real point per cloud.

    Returns:
        ``(normalised, centre, radius)``: :math:`(B, N, 3)`, :math:`(B, 3)`, :math:`(B,)`.
    """
    x = torch.where(valid[..., None], points, torch.zeros_like(points))
    centre = masked_mean(x, valid)
    d = (x - centre[:, None]).norm(dim=-1)
    d = torch.where(valid, d, torch.full_like(d, float("inf")))
    n_valid = valid.sum(1)
    k = ((n_valid - 1).clamp_min(0) // 2)[:, None]
    radius = d.sort(dim=1).values.gather(1, k)[:, 0]
    radius = radius.clamp_min(torch.finfo(points.dtype).eps).nan_to_num(1.0, 1.0, 1.0)
    out = (x - centre[:, None]) / radius[:, None, None]
    return torch.where(valid[..., None], out, torch.zeros_like(out)), centre, radius


class NocsNet(nn.Module):
    """:math:`F_n`: camera-frame points -> canonical coordinates ``v`` and confidences ``w``.

    Args:
        local_widths: PointNet per-point MLP (last width: the local feature).
        global_widths: PointNet MLP before the global max-pool (last width: the global feature).
        n_centres: set-abstraction FPS centres.
        radii: set-abstraction ball radii, in units of the cloud's median radius (multi-scale grouping).
        n_neighbours: neighbours per ball, one per radius.
        sa_widths: layers of each set-abstraction group MLP.
        n_interpolate: nearest centres used to interpolate set-abstraction features back to the points.
        head_widths: hidden layers of the per-point head (output: 3 coordinates + 1 confidence logit).

    ``self.config`` holds these keyword arguments (plain values) so that a weights file rebuilds the net.

    Example:
        >>> net = NocsNet()
        >>> v, w = net(points, valid)            # (B, N, 3), (B, N)
        >>> s, R, t, v, w = net.estimate_pose(points, valid)  # points ~ s * v @ R.T + t
    """

    def __init__(
        self,
        local_widths: Sequence[int] = (64, 64),
        global_widths: Sequence[int] = (128, 256),
        n_centres: int = 128,
        radii: Sequence[float] = (0.25, 0.5),
        n_neighbours: Sequence[int] = (16, 32),
        sa_widths: Sequence[int] = (64, 128),
        n_interpolate: int = 3,
        head_widths: Sequence[int] = (256, 128),
    ) -> None:
        super().__init__()
        self.config = {
            "local_widths": [int(x) for x in local_widths],
            "global_widths": [int(x) for x in global_widths],
            "n_centres": int(n_centres),
            "radii": [float(x) for x in radii],
            "n_neighbours": [int(x) for x in n_neighbours],
            "sa_widths": [int(x) for x in sa_widths],
            "n_interpolate": int(n_interpolate),
            "head_widths": [int(x) for x in head_widths],
        }
        c = self.config
        if len(c["head_widths"]) < 1:
            raise ValueError("head_widths: expected at least one hidden layer width")
        if c["n_centres"] < 1 or c["n_interpolate"] < 1:
            raise ValueError(f"n_centres, n_interpolate: expected >= 1, got {n_centres}, {n_interpolate}")
        self.encoder = PointNetEncoder(3, c["local_widths"], c["global_widths"])
        self.sa = SetAbstraction(self.encoder.local_dim, c["n_centres"], c["radii"], c["n_neighbours"], c["sa_widths"])
        h0 = c["head_widths"][0]
        # The first head layer acts on [local, set abstraction, global]: split so the global part is computed
        # once per cloud (the same as concatenating the broadcast global feature to every point).
        self.head_point = nn.Linear(self.encoder.local_dim + self.sa.out_dim, h0)
        self.head_global = nn.Linear(self.encoder.global_dim, h0, bias=False)
        self.head = nn.Sequential(
            nn.ReLU(),
            *([PointMLP(h0, c["head_widths"][1:])] if len(c["head_widths"]) > 1 else []),
            nn.Linear(c["head_widths"][-1], 4),
        )

    def forward(self, points: torch.Tensor, valid: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Canonical coordinates and confidences of every point.

        Args:
            points: :math:`(B, N, 3)` camera-frame points (values at padded positions are ignored).
            valid: :math:`(B, N)` bool mask of real points (default: all); at least one per cloud.

        Returns:
            ``(v, w)``: :math:`(B, N, 3)` canonical coordinates and :math:`(B, N)` confidences in (0, 1);
            both exactly 0 at padded points.
        """
        valid = _check_input(points, valid)
        if not bool(valid.any(1).all()):
            bad = (~valid.any(1)).nonzero().flatten().tolist()[:10]
            raise ValueError(f"valid: every cloud needs at least one real point (batch elements {bad} have none)")
        dtype = self.head_point.weight.dtype
        x, _, _ = normalise_cloud(points.to(dtype), valid)
        local, glob = self.encoder(x, valid)
        centres, cfeat = self.sa(x, local, valid)
        sa = interpolate_features(x, centres, cfeat, k=self.config["n_interpolate"])
        h = self.head_point(torch.cat([local, sa], -1)) + self.head_global(glob)[:, None]
        out = self.head(h)
        v = torch.where(valid[..., None], out[..., :3], torch.zeros_like(out[..., :3]))
        w = torch.where(valid, torch.sigmoid(out[..., 3]), torch.zeros_like(out[..., 3]))
        return v, w

    def estimate_pose(self, points: torch.Tensor, valid: torch.Tensor | None = None):
        """The object pose from the network's correspondences (eq. init loss): :class:`NocsInit` of this net.

        Returns:
            ``(s, R, t, v, w)`` (see :class:`NocsInitOutput`).
        """
        return tuple(NocsInit(self)(points, valid))[:5]


class NocsInitOutput(NamedTuple):
    r"""What :class:`NocsInit` returns.

    Attributes:
        s, R, t: :math:`(B,)`, :math:`(B, 3, 3)`, :math:`(B, 3)` with :math:`x_{cam} \approx s R v + t`, in
            the dtype of the points (``s = 1``, ``R = I`` where the problem was degenerate).
        v, w: the network's :math:`(B, N, 3)` canonical coordinates and :math:`(B, N)` confidences.
        ok: :math:`(B,)` bool, false where the problem was degenerate (fewer than 3 points with weight).
    """

    s: torch.Tensor
    R: torch.Tensor
    t: torch.Tensor
    v: torch.Tensor
    w: torch.Tensor
    ok: torch.Tensor


class NocsInit(nn.Module):
    r"""The initialisation stage (paper eq. nocs_regression and the init loss): :math:`F_n` regresses canonical
    coordinates and confidences of the object's points, the weighted Umeyama solve (:class:`Umeyama`, float64,
    differentiable) turns them into the Sim(3) pose. The mapper initialises objects with it and the training of
    :math:`F_n` backpropagates its pose loss through it.

    Args:
        net: :math:`F_n`, a :class:`NocsNet`.

    Example:
        >>> s, R, t, v, w, ok = NocsInit(NocsNet())(points, valid)  # points ~ s * v @ R.T + t
    """

    def __init__(self, net: NocsNet) -> None:
        super().__init__()
        self.net = net
        self.umeyama = Umeyama(allow_degenerate=True, return_valid=True)

    def forward(self, points: torch.Tensor, valid: torch.Tensor | None = None) -> NocsInitOutput:
        """Pose of each cloud :math:`(B, N, 3)` (``valid`` :math:`(B, N)` bool, default all)."""
        valid = _check_input(points, valid)
        v, w = self.net(points, valid)
        s, R, t, ok = self.solve(v, points, w)
        return NocsInitOutput(s, R, t, v, w, ok)

    def solve(self, v: torch.Tensor, points: torch.Tensor, w: torch.Tensor):
        r"""``(s, R, t, ok)`` of the weighted Umeyama of :math:`v \mapsto x_{cam}`, in the points' dtype."""
        return pose_from_correspondences(v, points, w, self.umeyama)


def pose_from_correspondences(
    v: torch.Tensor, points: torch.Tensor, w: torch.Tensor, umeyama: Umeyama | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    r"""Weighted Umeyama of :math:`v \mapsto x_{cam}` in float64, differentiable: :math:`x \approx s R v + t`.

    Args:
        v: :math:`(B, N, 3)` canonical coordinates; points: :math:`(B, N, 3)` camera points;
        w: :math:`(B, N)` non-negative weights (0 at padded points).
        umeyama: the :class:`~objmap.geometry.umeyama.Umeyama` stage to solve with (default: one that allows
            degenerate problems and returns their mask, as :class:`NocsInit` holds).

    Returns:
        ``(s, R, t, ok)`` in the dtype of ``points``: :math:`(B,)`, :math:`(B, 3, 3)`, :math:`(B, 3)` and a
        bool :math:`(B,)` false where the problem was degenerate (then ``s = 1, R = I``).
    """
    s, R, t, ok = (_UMEYAMA if umeyama is None else umeyama)(v.double(), points.double(), w.double())
    dt = points.dtype
    return s.to(dt), R.to(dt), t.to(dt), ok


def rotation_angle(R_a: torch.Tensor, R_b: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    r"""Geodesic angle (radians) between rotations, with finite gradients everywhere.

    :math:`\theta = \operatorname{atan2}(\sqrt{\|\sin\theta\, a\|^2 + \epsilon}, \cos\theta)` from
    :math:`M = R_a^\top R_b` (:math:`\cos\theta = (\operatorname{tr} M - 1)/2`, :math:`\sin\theta\, a =
    \operatorname{vee}(M)`): unlike :math:`\arccos`, its gradient stays finite at 0 and at :math:`\pi`.

    Args:
        R_a, R_b: :math:`(*, 3, 3)`.

    Returns:
        :math:`(*)` in :math:`[0, \pi]` (about :math:`\sqrt\epsilon` for equal rotations).
    """
    M = R_a.transpose(-1, -2) @ R_b
    cos = (M.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    sin = ((vee(M) ** 2).sum(-1) + eps).sqrt()
    return torch.atan2(sin, cos)


def pose_errors(
    s: torch.Tensor, R: torch.Tensor, t: torch.Tensor, s_gt: torch.Tensor, R_gt: torch.Tensor, t_gt: torch.Tensor
) -> dict[str, torch.Tensor]:
    r"""Errors of Sim(3) poses :math:`x = s R v + t` against the ground truth, per batch element.

    Returns:
        dict of :math:`(B,)`: ``rot_deg`` (geodesic), ``trans`` (metric :math:`\|t - t_{gt}\|`), ``trans_rel``
        (``trans`` / :math:`s_{gt}`: a fraction of the object's size, its bounding-box diagonal), ``scale_rel``
        (:math:`|s / s_{gt} - 1|`).
    """
    trans = (t - t_gt).norm(dim=-1)
    return {
        "rot_deg": torch.rad2deg(rotation_angle(R, R_gt)),
        "trans": trans,
        "trans_rel": trans / s_gt,
        "scale_rel": (s / s_gt - 1).abs(),
    }
