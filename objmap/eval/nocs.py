r"""Evaluation of :math:`F_n` + weighted Umeyama on a cached ``nocs`` split, with and without outliers.

The cache holds every sample with ``outlier_fraction`` (0.1) of its valid points replaced by outliers, and
flags them (``is_outlier``). For a requested fraction :math:`f` below the cache's, the same samples are used
with just enough of their outliers marked invalid (the first ones in point order) that the remaining outliers
are :math:`f` of the remaining points; :math:`f = 0` drops them all and :math:`f` equal to the cache's uses
the cache as generated. The network never sees ``is_outlier``.

Metrics per fraction (:func:`evaluate_nocs`): median and mean rotation error (degrees), translation error as a
fraction of the object's size (the ground-truth scale :math:`s`, the object's metric bounding-box diagonal)
and in metres, scale error :math:`|s/s_{gt} - 1|`, success rate at 10 degrees and 5 cm, and how ``w``
separates outliers from inliers (mean ``w`` of each, and the area under the ROC curve of ``w`` as an inlier
score).
"""

from __future__ import annotations

import os
from typing import Sequence

import torch
from torch import nn

from objmap.data.training_sets import NocsDataset
from objmap.networks.nocs import pose_errors, pose_from_correspondences

__all__ = ["evaluate_nocs", "drop_outliers", "summarise", "auroc"]


def drop_outliers(valid: torch.Tensor, is_outlier: torch.Tensor, fraction: float) -> torch.Tensor:
    r"""The ``valid`` mask with outliers removed until at most ``fraction`` of the valid points are outliers.

    Keeps :math:`k = \lfloor f\, n_{in} / (1 - f) + 1/2 \rfloor` outliers (the first in point order) of a
    cloud with :math:`n_{in}` inliers, or all of them if it has fewer.

    Args:
        valid, is_outlier: :math:`(B, N)` bool.
        fraction: :math:`f \in [0, 1)`.

    Returns:
        :math:`(B, N)` bool.
    """
    if not 0 <= fraction < 1:
        raise ValueError(f"fraction: expected an outlier fraction in [0, 1), got {fraction}")
    out = valid & is_outlier
    n_in = (valid & ~is_outlier).sum(1, keepdim=True).to(torch.float64)
    keep = torch.floor(fraction * n_in / (1 - fraction) + 0.5).long()
    rank = out.long().cumsum(1)  # 1-based rank of each outlier in point order
    keep_out = out & (rank <= keep)
    return (valid & ~is_outlier) | keep_out


def auroc(scores: torch.Tensor, positive: torch.Tensor) -> float:
    """Area under the ROC curve of ``scores`` for the labels ``positive`` (ties count half); NaN if one class
    is empty. (The probability that a random positive scores above a random negative.)"""
    scores, positive = scores.flatten().double(), positive.flatten().bool()
    n_pos, n_neg = int(positive.sum()), int((~positive).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    order = torch.argsort(scores)
    s = scores[order]
    ranks = torch.empty_like(s)
    ranks[order] = torch.arange(1, len(s) + 1, dtype=s.dtype)
    # average ranks over ties
    uniq, inv, counts = torch.unique(s, return_inverse=True, return_counts=True)
    if len(uniq) < len(s):
        sums = torch.zeros(len(uniq), dtype=s.dtype).index_add_(0, inv, torch.arange(1, len(s) + 1, dtype=s.dtype))
        avg = sums / counts
        ranks[order] = avg[inv]
    r_pos = ranks[positive].sum()
    return float((r_pos - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def summarise(errors: dict[str, torch.Tensor], success_deg: float = 10.0, success_m: float = 0.05) -> dict[str, float]:
    """Medians, means and success rate of per-sample :func:`~objmap.networks.nocs.pose_errors`."""
    rot, tr, tr_m, sc = errors["rot_deg"], errors["trans_rel"], errors["trans"], errors["scale_rel"]
    return {
        "rot_median_deg": float(rot.median()),
        "rot_mean_deg": float(rot.mean()),
        "trans_median": float(tr.median()),
        "trans_mean": float(tr.mean()),
        "trans_median_m": float(tr_m.median()),
        "trans_mean_m": float(tr_m.mean()),
        "scale_median": float(sc.median()),
        "scale_mean": float(sc.mean()),
        "success_10deg_5cm": float(((rot < success_deg) & (tr_m < success_m)).double().mean()),
    }


@torch.no_grad()
def evaluate_nocs(
    net: nn.Module,
    root: str | os.PathLike,
    split: str = "test",
    outliers: Sequence[float] = (0.0, 0.1),
    batch_size: int = 32,
    device: str | torch.device = "cpu",
    success_deg: float = 10.0,
    success_m: float = 0.05,
) -> dict:
    r"""Pose accuracy of ``net`` + weighted Umeyama on the ``nocs`` cache ``root/nocs/<split>``.

    Args:
        net: ``forward(points, valid) -> (v, w)`` (:class:`~objmap.networks.nocs.NocsNet`), used in eval mode.
        root: the cache root (the ``out=`` of ``python -m objmap.data.prepare task=nocs``).
        split: the cached split.
        outliers: outlier fractions to evaluate, each at most the cache's ``outlier_fraction``.
        batch_size: clouds per forward pass.
        device: where the network runs.
        success_deg, success_m: thresholds of ``success_10deg_5cm`` (degrees, metres).

    Returns:
        JSON-able dict: ``split``, ``n_samples``, ``cache_outlier_fraction`` and per fraction
        ``"outliers_<percent>pct"`` a dict of floats: ``rot_median_deg``, ``rot_mean_deg``, ``trans_median`` /
        ``trans_mean`` (fraction of the object's size), ``trans_median_m`` / ``trans_mean_m`` (metres),
        ``scale_median`` / ``scale_mean`` (:math:`|s/s_{gt} - 1|`), ``success_10deg_5cm``, ``outlier_fraction``
        (measured), ``degenerate`` (fraction of Umeyama failures), ``w_inlier_mean``, ``w_outlier_mean``,
        ``w_auroc`` (``None`` where there are no outliers).

    Raises:
        DataError: the cache is missing, incomplete or stale. ValueError: a fraction above the cache's.
    """
    ds = NocsDataset(root, split)
    cache_f = float(ds.manifest["config"].get("outlier_fraction", 0.0))
    fractions = [float(f) for f in outliers]
    for f in fractions:
        if not 0 <= f <= cache_f + 1e-9:
            raise ValueError(
                f"outliers: fraction {f} not available: the {split} cache was made with outlier_fraction {cache_f}; "
                f"expected fractions in [0, {cache_f}]"
            )
    was_training = net.training
    net.eval()
    loader = torch.utils.data.DataLoader(ds, batch_size=batch_size)
    acc: dict[float, dict[str, list]] = {f: {} for f in fractions}
    try:
        for batch in loader:
            b = {k: v.to(device) for k, v in batch.items()}
            for f in fractions:
                valid = b["valid"] if f >= cache_f - 1e-9 else drop_outliers(b["valid"], b["is_outlier"], f)
                v, w = net(b["points"], valid)
                w = torch.where(valid, w, torch.zeros_like(w))
                s, R, t, ok = pose_from_correspondences(v, b["points"], w)
                e = pose_errors(s, R, t, b["s"], b["R"], b["t"])
                e["ok"] = ok
                inl, outl = valid & ~b["is_outlier"], valid & b["is_outlier"]
                e["n_valid"], e["n_out"] = valid.sum(1), outl.sum(1)
                a = acc[f]
                for k, x in e.items():
                    a.setdefault(k, []).append(x.detach().cpu())
                a.setdefault("w_in", []).append(w[inl].cpu())
                a.setdefault("w_out", []).append(w[outl].cpu())
    finally:
        net.train(was_training)
    result: dict = {"split": split, "n_samples": len(ds), "cache_outlier_fraction": cache_f}
    for f in fractions:
        a = {k: torch.cat(x) for k, x in acc[f].items()}
        r = summarise(a, success_deg, success_m)
        w_in, w_out = a["w_in"], a["w_out"]
        r.update(
            outlier_fraction=float(a["n_out"].sum() / a["n_valid"].sum().clamp_min(1)),
            degenerate=float((~a["ok"]).double().mean()),
            w_inlier_mean=float(w_in.mean()) if len(w_in) else None,
            w_outlier_mean=float(w_out.mean()) if len(w_out) else None,
        )
        auc = auroc(torch.cat([w_in, w_out]), torch.cat([torch.ones(len(w_in)), torch.zeros(len(w_out))]).bool())
        r["w_auroc"] = None if auc != auc else auc
        result[f"outliers_{round(100 * f)}pct"] = r
    return result
