r"""Weighted Umeyama: the similarity transform that best maps one point set onto another.

Solves

.. math::
    \min_{s, R, t} \sum_i w_i \, \| d_i - (s R\, p_i + t) \|^2, \qquad R \in SO(3),\ s > 0

in closed form (Umeyama, PAMI 1991) with an SVD of the weighted cross-covariance. This is eq. (init loss)
of the paper; the correspondence network :math:`F_n` is trained through it, so it is differentiable and
guards against the inputs for which the solution is not unique.
"""

from __future__ import annotations

import torch
from torch import nn

from objmap.geometry.checks import ShapeError, check_finite, check_floating, check_shape

__all__ = ["DegenerateInputError", "umeyama", "Umeyama"]


class DegenerateInputError(ValueError):
    """The weighted point sets do not determine a unique similarity transform."""


def umeyama(
    src: torch.Tensor,
    dst: torch.Tensor,
    weights: torch.Tensor | None = None,
    *,
    allow_degenerate: bool = False,
    return_valid: bool = False,
    rank_tol: float = 1e-6,
    with_scale: bool = True,
):
    r"""Weighted least-squares similarity transform from ``src`` to ``dst``.

    Args:
        src: :math:`(N, 3)` or :math:`(B, N, 3)` source points :math:`p_i`.
        dst: same shape as ``src``, target points :math:`d_i`.
        weights: :math:`(N,)` or :math:`(B, N)` non-negative weights :math:`w_i` (default: all ones).
            They are normalised internally, so only their ratios matter.
        allow_degenerate: what to do when a problem is degenerate (fewer than 3 points with positive
            weight, all weights zero, or points that are collinear or coincident, so the rotation is not
            unique). ``False`` (default) raises :class:`DegenerateInputError` naming the batch elements.
            ``True`` returns, for those elements only, ``scale = 1``, ``R = I`` and the translation between
            the weighted centroids (or zero), all finite with finite (zero-rotation) gradients; pass
            ``return_valid=True`` to learn which elements these were.
        return_valid: also return a bool mask :math:`()` or :math:`(B,)` of non-degenerate problems.
        rank_tol: relative threshold on the second singular value of the weighted covariances below which a
            problem counts as collinear.
        with_scale: ``False``: the rigid solve (Kabsch), ``scale = 1``.

    Returns:
        ``(scale, R, t)`` with shapes :math:`()`, :math:`(3, 3)`, :math:`(3,)` — or :math:`(B,)`,
        :math:`(B, 3, 3)`, :math:`(B, 3)` — such that :math:`d \approx s R p + t`; ``R`` is always a proper
        rotation (:math:`\det R = +1`, also for mirror-like data). With ``return_valid`` a fourth element.

    Raises:
        ShapeError, TypeError, ValueError: malformed ``src``, ``dst`` or ``weights``.
        DegenerateInputError: a degenerate problem and ``allow_degenerate=False``.

    Example:
        >>> s, R, t = umeyama(src, dst)
        >>> aligned = s * src @ R.T + t
    """
    unbatched = src.dim() == 2
    dims = check_shape(src, ["B", "N", "3"] if not unbatched else ["N", "3"], "src")
    check_shape(dst, ["B", "N", "3"] if not unbatched else ["N", "3"], "dst")
    if dst.shape != src.shape:
        raise ShapeError(f"dst: expected the shape of src {list(src.shape)}, got {list(dst.shape)}")
    check_floating(src, "src")
    check_floating(dst, "dst")
    check_finite(src, "src")
    check_finite(dst, "dst")
    if unbatched:
        src, dst = src[None], dst[None]
    B, N = src.shape[0], dims["N"]
    if weights is None:
        w = torch.ones(B, N, dtype=src.dtype, device=src.device)
    else:
        want = ["N"] if unbatched else ["B", "N"]
        got = check_shape(weights, want, "weights")
        if got["N"] != N or (not unbatched and got["B"] != B):
            raise ShapeError(f"weights: expected shape {[N] if unbatched else [B, N]}, got {list(weights.shape)}")
        check_floating(weights, "weights")
        check_finite(weights, "weights")
        if bool((weights < 0).any()):
            raise ValueError("weights: expected non-negative weights")
        w = weights[None] if unbatched else weights
        w = w.to(src.dtype)

    w_sum = w.sum(-1, keepdim=True)  # (B, 1)
    n_pos = (w > 0).sum(-1)
    has_mass = w_sum[:, 0] > 0
    wn = w / torch.where(w_sum > 0, w_sum, torch.ones_like(w_sum))  # (B, N), sums to 1 (or 0)

    mu_s = (wn[..., None] * src).sum(1)  # (B, 3)
    mu_d = (wn[..., None] * dst).sum(1)
    xs = src - mu_s[:, None]
    xd = dst - mu_d[:, None]
    cov = (wn[..., None] * xd).transpose(1, 2) @ xs  # (B, 3, 3) = sum w (d - mu_d)(p - mu_p)^T
    var_s = (wn * (xs * xs).sum(-1)).sum(-1)  # (B,)
    cov_s = (wn[..., None] * xs).transpose(1, 2) @ xs

    # Degeneracy: rank of the source spread and of the cross-covariance must be at least 2.
    with torch.no_grad():
        sv_src = torch.linalg.svdvals(cov_s)
        sv_x = torch.linalg.svdvals(cov)
        eps = torch.finfo(src.dtype).eps
        scale_ref = sv_src[:, 0].clamp_min(eps)
        rank_ok = (sv_src[:, 1] > rank_tol * scale_ref) & (sv_x[:, 1] > rank_tol * sv_x[:, 0].clamp_min(eps))
        valid = has_mass & (n_pos >= 3) & rank_ok & (var_s > eps * 10)

    if not allow_degenerate and not bool(valid.all()):
        bad = (~valid).nonzero().flatten().tolist()
        where = "" if unbatched else f" (batch elements {bad[:10]}{'...' if len(bad) > 10 else ''})"
        raise DegenerateInputError(
            "umeyama: the weighted points do not determine a unique similarity transform"
            f"{where}: need at least 3 non-collinear points with positive weight. "
            "Pass allow_degenerate=True to get identity rotation and unit scale for such input."
        )

    # Replace degenerate problems by a well-posed dummy so that neither the SVD nor its gradient blows up.
    eye = torch.eye(3, dtype=src.dtype, device=src.device).expand(B, 3, 3)
    vmask = valid[:, None, None]
    cov_safe = torch.where(vmask, cov, eye * torch.tensor([3.0, 2.0, 1.0], dtype=src.dtype, device=src.device))
    U, S, Vh = torch.linalg.svd(cov_safe)
    d = torch.sign(torch.det(U) * torch.det(Vh))
    d = torch.where(d == 0, torch.ones_like(d), d)
    D = torch.stack([torch.ones_like(d), torch.ones_like(d), d], -1)  # (B, 3)
    R = U @ (D[..., None] * Vh)
    var_safe = torch.where(valid, var_s, torch.ones_like(var_s))
    scale = (S * D).sum(-1) / var_safe if with_scale else torch.ones_like(var_safe)
    R = torch.where(vmask, R, eye)
    scale = torch.where(valid, scale, torch.ones_like(scale))
    t = mu_d - scale[:, None] * (R @ mu_s[..., None])[..., 0]

    if unbatched:
        scale, R, t, valid = scale[0], R[0], t[0], valid[0]
    return (scale, R, t, valid) if return_valid else (scale, R, t)


class Umeyama(nn.Module):
    """Module form of :func:`umeyama`: ``forward(src, dst, weights=None) -> (scale, R, t)``.

    Args:
        allow_degenerate: see :func:`umeyama`; a training loop usually wants ``True`` together with
            ``return_valid=True`` to mask degenerate samples out of the loss.
        return_valid: see :func:`umeyama`.
    """

    def __init__(self, allow_degenerate: bool = False, return_valid: bool = False):
        super().__init__()
        self.allow_degenerate = allow_degenerate
        self.return_valid = return_valid

    def forward(self, src: torch.Tensor, dst: torch.Tensor, weights: torch.Tensor | None = None):
        return umeyama(src, dst, weights, allow_degenerate=self.allow_degenerate, return_valid=self.return_valid)
