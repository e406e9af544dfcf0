r"""Data association of the frame's detections with the map's objects (Sec. III-A).

Each visible object's model is rendered into the current view as a mask; the detections and rendered masks
are compared by intersection over union, and the pairing that maximises the total IoU is found by Hungarian
assignment (``scipy.optimize.linear_sum_assignment``) under two gates: a pair may only match if both have the
same class and its IoU is at least ``iou_threshold`` (and above zero). Among the pairings that respect the
gates the result has the largest total IoU, so a gate never costs another pair its match. A detection left
unmatched that lies mostly inside an unmatched model's projection is that object seen in part
(:func:`associate_partial`). Unmatched detections of a mapped class start new objects; unmatched models were
not seen (occluded, or lost).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

__all__ = ["Association", "associate", "associate_iou", "associate_partial", "mask_iou"]


class Association(NamedTuple):
    """The result of :func:`associate`.

    Attributes:
        matches: ``(det_idx, model_idx)`` pairs, sorted by ``det_idx``.
        unmatched_dets: detection indices with no match, increasing.
        unmatched_models: model indices with no match, increasing.
    """

    matches: list[tuple[int, int]]
    unmatched_dets: list[int]
    unmatched_models: list[int]


def _check_masks(m: torch.Tensor, name: str) -> None:
    if not isinstance(m, torch.Tensor) or m.dim() != 3:
        got = f"shape {list(m.shape)}" if isinstance(m, torch.Tensor) else type(m).__name__
        raise ValueError(f"{name}: expected a (K, H, W) tensor of masks, got {got}")
    if m.dtype != torch.bool:
        raise TypeError(f"{name}: expected torch.bool masks, got {m.dtype}")


def mask_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    r"""Intersection over union of every pair of masks.

    Args:
        a: :math:`(K, H, W)` bool.
        b: :math:`(M, H, W)` bool, same ``H, W`` and device.

    Returns:
        :math:`(K, M)` float32, ``|a_k & b_m| / |a_k | b_m|``, 0 where both masks are empty. Pixel counts are
        exact (accumulated in float64 above :math:`2^{24}` pixels).
    """
    _check_masks(a, "a")
    _check_masks(b, "b")
    if a.shape[1:] != b.shape[1:]:
        raise ValueError(f"b: expected masks of size {list(a.shape[1:])} like a, got {list(b.shape[1:])}")
    K, M = a.shape[0], b.shape[0]
    n = a.shape[1] * a.shape[2]
    if K == 0 or M == 0 or n == 0:
        return torch.zeros(K, M, dtype=torch.float32, device=a.device)
    dt = torch.float32 if n < 2**24 else torch.float64
    af, bf = a.reshape(K, n).to(dt), b.reshape(M, n).to(dt)
    inter = af @ bf.T
    union = af.sum(1)[:, None] + bf.sum(1)[None, :] - inter
    iou = torch.where(union > 0, inter / union.clamp_min(1), torch.zeros_like(inter))
    return iou.to(torch.float32)


def associate_iou(
    iou: torch.Tensor | np.ndarray,
    det_classes: Sequence[str],
    model_classes: Sequence[str],
    iou_threshold: float = 0.3,
) -> Association:
    r"""Hungarian assignment on a precomputed IoU matrix (the mapper keeps the matrix for its lost-object test).

    Args:
        iou: :math:`(K, M)` IoU of detection ``k`` with model ``m``, finite.
        det_classes: ``K`` class names; model_classes: ``M`` class names (compared as strings).
        iou_threshold: the least IoU of a match, in ``[0, 1]``.
    """
    if isinstance(iou_threshold, bool) or not isinstance(iou_threshold, (int, float)) or not 0 <= iou_threshold <= 1:
        raise ValueError(f"iou_threshold: expected a number in [0, 1], got {iou_threshold!r}")
    w = iou.detach().cpu().double().numpy() if isinstance(iou, torch.Tensor) else np.asarray(iou, np.float64)
    K, M = len(det_classes), len(model_classes)
    if w.shape != (K, M):
        raise ValueError(f"iou: expected shape [{K}, {M}] (detections x models), got {list(w.shape)}")
    if not np.all(np.isfinite(w)):
        raise ValueError("iou: expected finite values")
    same = np.asarray(det_classes, dtype=object)[:, None] == np.asarray(model_classes, dtype=object)[None, :]
    allowed = same.reshape(K, M) & (w >= iou_threshold) & (w > 0)
    matches: list[tuple[int, int]] = []
    if allowed.any():
        gain = np.where(allowed, w, 0.0)
        rows, cols = linear_sum_assignment(gain, maximize=True)
        matches = sorted((int(r), int(c)) for r, c in zip(rows, cols) if allowed[r, c])
    md, mm = {r for r, _ in matches}, {c for _, c in matches}
    return Association(matches, [k for k in range(K) if k not in md], [m for m in range(M) if m not in mm])


def associate(
    det_masks: torch.Tensor,
    det_classes: Sequence[str],
    model_masks: torch.Tensor,
    model_classes: Sequence[str],
    iou_threshold: float = 0.3,
) -> Association:
    r"""Match detections to rendered object masks: maximum total IoU over same-class pairs with
    ``IoU >= iou_threshold``.

    Args:
        det_masks: :math:`(K, H, W)` bool detection masks.
        det_classes: ``K`` class names.
        model_masks: :math:`(M, H, W)` bool masks of the visible objects rendered from their models.
        model_classes: ``M`` class names.
        iou_threshold: the least IoU of a match (the paper's association threshold; in config).

    Returns:
        ``(matches, unmatched_dets, unmatched_models)``, an :class:`Association`.

    Example:
        >>> a = torch.zeros(1, 4, 4, dtype=torch.bool); a[0, :2] = True
        >>> associate(a, ["chair"], a.clone(), ["chair"])
        Association(matches=[(0, 0)], unmatched_dets=[], unmatched_models=[])
    """
    _check_masks(det_masks, "det_masks")
    _check_masks(model_masks, "model_masks")
    if len(det_classes) != det_masks.shape[0]:
        raise ValueError(f"det_classes: expected {det_masks.shape[0]} names (one per mask), got {len(det_classes)}")
    if len(model_classes) != model_masks.shape[0]:
        raise ValueError(
            f"model_classes: expected {model_masks.shape[0]} names (one per mask), got {len(model_classes)}"
        )
    if det_masks.shape[1:] != model_masks.shape[1:]:
        raise ValueError(
            f"model_masks: expected masks of size {list(det_masks.shape[1:])} like det_masks, "
            f"got {list(model_masks.shape[1:])}"
        )
    return associate_iou(mask_iou(det_masks, model_masks), det_classes, model_classes, iou_threshold)


def associate_partial(
    assoc: Association,
    det_masks: torch.Tensor,
    det_classes: Sequence[str],
    model_masks: torch.Tensor,
    model_classes: Sequence[str],
    containment: float,
) -> tuple[Association, list[tuple[float, int, int]]]:
    r"""Add to ``assoc`` the detections that IoU left unmatched but that lie by ``containment`` of their pixels
    inside one unmatched model's projection (same class): the object seen in part (hidden or cut). Each such
    model takes the detection most inside it.

    Args:
        assoc: the IoU association of ``det_masks`` with ``model_masks``.
        det_masks: :math:`(K, H, W)` bool; det_classes: ``K`` class names.
        model_masks: :math:`(M, H, W)` bool; model_classes: ``M`` class names.
        containment: the least fraction of a detection's pixels inside the model's projection; 1 or more: off.

    Returns:
        The association with those pairs added (``assoc`` itself when none is), and the pairs added as
        ``(fraction inside, det_idx, model_idx)``, most inside first.
    """
    c = containment
    if c >= 1.0 or not assoc.unmatched_dets or not len(model_classes):
        return assoc, []
    free = [mi for mi in range(len(model_classes)) if mi not in {m for _, m in assoc.matches}]
    pairs = []
    for di in assoc.unmatched_dets:
        n = float(det_masks[di].sum())
        for mi in free:
            if model_classes[mi] != det_classes[di] or n == 0:
                continue
            inside = float((det_masks[di] & model_masks[mi]).sum()) / n
            if inside >= c:
                pairs.append((inside, di, mi))
    added, used_d, used_m = [], set(), set()
    for inside, di, mi in sorted(pairs, reverse=True):
        if di not in used_d and mi not in used_m:
            added.append((inside, di, mi))
            used_d.add(di)
            used_m.add(mi)
    if not added:
        return assoc, []
    new = assoc._replace(
        matches=sorted(list(assoc.matches) + [(di, mi) for _, di, mi in added]),
        unmatched_dets=[d for d in assoc.unmatched_dets if d not in used_d],
        unmatched_models=[m for m in assoc.unmatched_models if m not in used_m],
    )
    return new, added
