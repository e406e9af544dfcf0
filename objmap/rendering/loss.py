r"""The rendering loss (paper eq. ``render_loss``).

The paper writes :math:`E_\mathrm{render} = \sum_{\mathbf u \in B_n} D[\mathbf u] - \tilde D[\mathbf u]`, a
sum of depth differences over the pixels of the object's 2D box, meant as a sum of squared (or robust)
residuals.
Here that is split into

- :func:`render_residuals`: per-pixel residuals :math:`r = D - \tilde D`, zero where there is no measurement,
  the form Gauss-Newton consumes (a fixed-size residual vector, no boolean indexing);
- :func:`render_loss`: a scalar :math:`\rho(r)` reduced over the valid pixels, with :math:`\rho` one of
  ``"l2"`` (:math:`r^2`, like ``F.mse_loss``), ``"huber"`` (``F.huber_loss``: :math:`r^2/2` for
  :math:`|r| \le \delta`, :math:`\delta(|r| - \delta/2)` beyond) or ``"l1"`` (:math:`|r|`).

A pixel is valid where the measured depth is finite and > 0 (0 is the "no depth" value of depth maps) and,
if given, ``valid_mask`` is true.
"""

from __future__ import annotations

import torch
from torch import nn

from objmap.geometry.checks import check_floating, check_shape

__all__ = ["render_residuals", "render_loss", "RenderLoss"]

_KINDS = ("l2", "huber", "l1")
_REDUCTIONS = ("mean", "sum", "none")


def render_residuals(
    rendered_depth: torch.Tensor,
    measured_depth: torch.Tensor,
    valid_mask: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-pixel depth residuals :math:`r = D - \\tilde D`, zeroed where there is no measurement.

    Args:
        rendered_depth: :math:`(*, N)` rendered depths :math:`D`.
        measured_depth: :math:`(*, N)` measured depths :math:`\\tilde D`; 0, negative or non-finite
            means none.
        valid_mask: optional :math:`(*, N)` bool mask of the pixels to use (e.g. rays that hit the box).

    Returns:
        ``(residuals, mask)``: :math:`(*, N)` residuals (exactly 0 and with zero gradient where invalid,
        never NaN) and the :math:`(*, N)` bool mask of valid pixels.

    Raises:
        ShapeError: if the shapes differ.
        TypeError: if the depths are not floating point or the mask is not bool.
    """
    _check_inputs(rendered_depth, measured_depth, valid_mask)
    return _render_residuals(rendered_depth, measured_depth, valid_mask)


def _render_residuals(
    rendered: torch.Tensor, measured: torch.Tensor, valid_mask: torch.Tensor | None
) -> tuple[torch.Tensor, torch.Tensor]:
    mask = torch.isfinite(measured) & (measured > 0)
    if valid_mask is not None:
        mask = mask & valid_mask
    measured_safe = torch.where(mask, measured, torch.zeros_like(measured))
    r = torch.where(mask, rendered - measured_safe, torch.zeros_like(rendered))
    return r, mask


def render_loss(
    rendered_depth: torch.Tensor,
    measured_depth: torch.Tensor,
    valid_mask: torch.Tensor | None = None,
    reduction: str = "mean",
    kind: str = "l2",
    delta: float = 0.05,
) -> torch.Tensor:
    """Rendering loss :math:`\\rho(D - \\tilde D)` over the valid pixels.

    Args:
        rendered_depth: :math:`(*, N)` rendered depths.
        measured_depth: :math:`(*, N)` measured depths (0 / non-finite = no measurement).
        valid_mask: optional :math:`(*, N)` bool mask of the pixels to use.
        reduction: ``"mean"`` over the valid pixels (0 when there are none), ``"sum"``, or ``"none"`` for the
            :math:`(*, N)` per-pixel values (0 where invalid).
        kind: ``"l2"``, ``"huber"`` or ``"l1"`` (see the module docstring).
        delta: Huber threshold, in depth units (metres); used by ``"huber"`` only.

    Returns:
        A scalar, or :math:`(*, N)` for ``reduction="none"``.

    Raises:
        ShapeError: if the shapes differ.
        ValueError: for an unknown ``reduction`` or ``kind``, or ``delta <= 0``.

    Example:
        >>> # the middle pixel has no measurement
        >>> render_loss(torch.tensor([1.0, 2.0, 3.0]), torch.tensor([1.5, 0.0, 2.0]))
        tensor(0.6250)
    """
    _check_inputs(rendered_depth, measured_depth, valid_mask)
    _check_options(reduction, kind, delta)
    return _render_loss(rendered_depth, measured_depth, valid_mask, reduction, kind, delta)


def _render_loss(
    rendered: torch.Tensor,
    measured: torch.Tensor,
    valid_mask: torch.Tensor | None,
    reduction: str,
    kind: str,
    delta: float,
) -> torch.Tensor:
    r, mask = _render_residuals(rendered, measured, valid_mask)
    if kind == "l2":
        per_pixel = r * r
    elif kind == "l1":
        per_pixel = r.abs()
    else:
        a = r.abs()
        per_pixel = torch.where(a <= delta, 0.5 * r * r, delta * (a - 0.5 * delta))
    if reduction == "none":
        return per_pixel
    total = per_pixel.sum()
    if reduction == "sum":
        return total
    return total / mask.sum().clamp(min=1).to(per_pixel.dtype)


class RenderLoss(nn.Module):
    """Module form of :func:`render_loss` with fixed options; stateless.

    Args:
        reduction: ``"mean"``, ``"sum"`` or ``"none"``.
        kind: ``"l2"``, ``"huber"`` or ``"l1"``.
        delta: Huber threshold.

    Example:
        >>> loss = RenderLoss(kind="huber", delta=0.02)(depth, measured, valid_mask=hit)
    """

    def __init__(self, reduction: str = "mean", kind: str = "l2", delta: float = 0.05) -> None:
        super().__init__()
        _check_options(reduction, kind, delta)
        self.reduction = reduction
        self.kind = kind
        self.delta = float(delta)

    def forward(
        self,
        rendered_depth: torch.Tensor,
        measured_depth: torch.Tensor,
        valid_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """See :func:`render_loss`."""
        return render_loss(rendered_depth, measured_depth, valid_mask, self.reduction, self.kind, self.delta)

    def residuals(
        self,
        rendered_depth: torch.Tensor,
        measured_depth: torch.Tensor,
        valid_mask: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        r"""The loss as residuals for Gauss–Newton: ``(r, mask)`` with :math:`\sum r^2` the ``"sum"`` loss.

        ``"l2"``: :math:`r = D - \tilde D` (:func:`render_residuals`); ``"huber"``:
        :math:`\operatorname{sign}(D - \tilde D)\sqrt{\rho_\delta(D - \tilde D)}` (smooth: :math:`r/\sqrt 2`
        inside :math:`\delta`). ``"l1"`` has no such form with a finite Jacobian at 0 and is refused.
        ``torch.func``-friendly (no boolean indexing); 0 where there is no measurement.

        Raises:
            ValueError: for ``kind="l1"``.
        """
        _check_inputs(rendered_depth, measured_depth, valid_mask)
        r, mask = _render_residuals(rendered_depth, measured_depth, valid_mask)
        if self.kind == "l1":
            raise ValueError("RenderLoss(kind='l1') has no Gauss-Newton residuals; use 'l2' or 'huber'")
        if self.kind == "huber":
            a, d = r.abs(), self.delta
            r = torch.where(a <= d, r * 0.5**0.5, torch.sign(r) * (d * (a - 0.5 * d)).clamp_min(0).sqrt())
        return r, mask

    def extra_repr(self) -> str:
        return f"reduction={self.reduction!r}, kind={self.kind!r}, delta={self.delta}"


def _check_inputs(rendered: torch.Tensor, measured: torch.Tensor, valid_mask: torch.Tensor | None) -> None:
    check_shape(rendered, ["*", "N"], "rendered_depth")
    check_floating(rendered, "rendered_depth")
    same = [str(s) for s in rendered.shape]
    check_shape(measured, same, "measured_depth")
    check_floating(measured, "measured_depth")
    if valid_mask is not None:
        check_shape(valid_mask, same, "valid_mask")
        if valid_mask.dtype != torch.bool:
            raise TypeError(f"valid_mask: expected a bool tensor, got {valid_mask.dtype}")


def _check_options(reduction: str, kind: str, delta: float) -> None:
    if reduction not in _REDUCTIONS:
        raise ValueError(f"reduction: expected one of {_REDUCTIONS}, got {reduction!r}")
    if kind not in _KINDS:
        raise ValueError(f"kind: expected one of {_KINDS}, got {kind!r}")
    if not float(delta) > 0:
        raise ValueError(f"delta: expected a positive Huber threshold, got {delta}")
