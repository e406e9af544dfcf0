r"""Association of timestamps (rgb with depth, frames with ground-truth poses), as TUM's ``associate.py``.

Candidate pairs with ``|a - (b + offset)| < max_difference`` are taken greedily by smallest difference, each
stamp used at most once, and returned sorted by the first stamp.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

__all__ = ["associate"]


def _stamps(x, name: str) -> np.ndarray:
    a = x.detach().cpu().double().numpy() if isinstance(x, torch.Tensor) else np.asarray(x, dtype=np.float64)
    if a.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D sequence of timestamps, got shape {list(a.shape)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected finite timestamps")
    return a


def associate(
    stamps_a: Sequence[float] | np.ndarray | torch.Tensor,
    stamps_b: Sequence[float] | np.ndarray | torch.Tensor,
    max_difference: float = 0.02,
    offset: float = 0.0,
) -> list[tuple[int, int]]:
    r"""Match two lists of timestamps as TUM's ``associate.py`` does.

    Candidate pairs are those with ``|a - (b + offset)| < max_difference``; they are taken greedily by
    increasing difference (ties by ``a``, then ``b``), each stamp at most once.

    Args:
        stamps_a: :math:`(N_a,)` seconds (e.g. rgb).
        stamps_b: :math:`(N_b,)` seconds (e.g. depth).
        max_difference: the largest difference accepted (exclusive), seconds.
        offset: added to every ``stamps_b`` before comparing, seconds.

    Returns:
        Index pairs ``(i, j)`` into ``stamps_a`` and ``stamps_b``, sorted by ``stamps_a[i]``.
    """
    a = _stamps(stamps_a, "stamps_a")
    b = _stamps(stamps_b, "stamps_b")
    if not (math.isfinite(max_difference) and max_difference >= 0):
        raise ValueError(f"max_difference: expected a finite number >= 0, got {max_difference}")
    if not math.isfinite(offset):
        raise ValueError(f"offset: expected a finite number, got {offset}")
    if a.size == 0 or b.size == 0 or max_difference == 0:
        return []
    order_b = np.argsort(b, kind="stable")
    shifted = b[order_b] + offset
    # A window twice as wide as needed, so float rounding cannot drop a candidate; the exact test follows.
    lo = np.searchsorted(shifted, a - 2 * max_difference, side="left")
    hi = np.searchsorted(shifted, a + 2 * max_difference, side="right")
    counts = hi - lo
    total = int(counts.sum())
    if total == 0:
        return []
    ii = np.repeat(np.arange(a.size), counts)
    starts = np.repeat(lo - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts)
    jj = order_b[starts + np.arange(total)]
    diff = np.abs(a[ii] - (b[jj] + offset))
    keep = diff < max_difference
    ii, jj, diff = ii[keep], jj[keep], diff[keep]
    order = np.lexsort((jj, ii, b[jj], a[ii], diff))
    used_a = np.zeros(a.size, dtype=bool)
    used_b = np.zeros(b.size, dtype=bool)
    matches = []
    for k in order:
        i, j = int(ii[k]), int(jj[k])
        if not used_a[i] and not used_b[j]:
            used_a[i] = used_b[j] = True
            matches.append((i, j))
    matches.sort(key=lambda m: (a[m[0]], b[m[1]], m[0], m[1]))
    return matches


def _nearest(query: np.ndarray, ref: np.ndarray, max_difference: float) -> np.ndarray:
    """Per query time the index of the nearest ``ref`` time if closer than ``max_difference``, else -1."""
    out = np.full(query.shape, -1, dtype=np.int64)
    if ref.size == 0 or query.size == 0:
        return out
    order = np.argsort(ref, kind="stable")
    r = ref[order]
    pos = np.searchsorted(r, query)
    left = np.clip(pos - 1, 0, r.size - 1)
    right = np.clip(pos, 0, r.size - 1)
    d_left, d_right = np.abs(query - r[left]), np.abs(query - r[right])
    best = np.where(d_left <= d_right, left, right)
    ok = np.minimum(d_left, d_right) < max_difference
    out[ok] = order[best[ok]]
    return out
