r"""Robust losses for iteratively reweighted least squares (IRLS).

A robust loss :math:`\rho(s)` acts on the norm :math:`s = \|r_i\|` of one residual (a scalar residual's
absolute value, a vector residual's Euclidean norm, before the block weight). The solver minimises
:math:`\sum_i w_i \rho(\|r_i\|)` by Gauss–Newton on :math:`\sum_i w_i \omega_i \|r_i\|^2` with the IRLS weight

.. math::
    \omega(s) = \frac{\rho'(s)}{2 s},

recomputed at every linearisation. The plain square is :math:`\rho(s) = s^2`, :math:`\omega = 1`.

Each loss is a small frozen dataclass with two pure tensor methods, ``weight(s)`` and ``cost(s)``, that are
finite at :math:`s = 0` and for every finite :math:`s` (no data-dependent Python branching, so they run
under ``torch.func``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import torch

__all__ = ["RobustLoss", "L2", "Huber", "Cauchy", "huber_weight", "huber_cost"]


@runtime_checkable
class RobustLoss(Protocol):
    """What the solver needs from a robust loss: the IRLS weight and the cost, both of the residual norm."""

    def weight(self, s: torch.Tensor) -> torch.Tensor:
        """IRLS weight :math:`\\omega(s) = \\rho'(s) / (2s)` of residual norms ``s`` :math:`(*)`."""
        ...

    def cost(self, s: torch.Tensor) -> torch.Tensor:
        """Loss :math:`\\rho(s)` of residual norms ``s`` :math:`(*)`, :math:`\\approx s^2` near 0."""
        ...


def huber_weight(s: torch.Tensor, k: float) -> torch.Tensor:
    r"""Huber IRLS weight :math:`\omega = \min(1, k / |s|)` of norms ``s`` :math:`(*)`, finite at 0."""
    s = s.abs()
    return torch.where(s > k, k / s.clamp_min(k), torch.ones_like(s))


def huber_cost(s: torch.Tensor, k: float) -> torch.Tensor:
    r"""Huber :math:`\rho(s) = s^2` for :math:`|s| \le k`, :math:`2k|s| - k^2` above; ``s``: :math:`(*)`."""
    s = s.abs()
    return torch.where(s > k, 2 * k * s - k * k, s * s)


def _check_scale(k: float, name: str) -> None:
    if not (isinstance(k, (int, float)) and k > 0 and k == k and k != float("inf")):
        raise ValueError(f"{name}: expected a positive finite threshold k, got {k!r}")


@dataclass(frozen=True)
class L2:
    """The plain square :math:`\\rho(s) = s^2` (weight 1): use it to exempt a block from ``huber_k``."""

    def weight(self, s: torch.Tensor) -> torch.Tensor:
        return torch.ones_like(s)

    def cost(self, s: torch.Tensor) -> torch.Tensor:
        return s * s


@dataclass(frozen=True)
class Huber:
    """Huber loss with threshold ``k`` (in residual units): quadratic below ``k``, linear above."""

    k: float

    def __post_init__(self) -> None:
        _check_scale(self.k, "Huber.k")

    def weight(self, s: torch.Tensor) -> torch.Tensor:
        return huber_weight(s, self.k)

    def cost(self, s: torch.Tensor) -> torch.Tensor:
        return huber_cost(s, self.k)


@dataclass(frozen=True)
class Cauchy:
    r"""Cauchy (Lorentzian) loss :math:`\rho(s) = k^2 \log(1 + s^2/k^2)`, weight :math:`1 / (1 + s^2/k^2)`.

    Redescending: gross outliers get a weight that tends to zero, unlike Huber's :math:`k/s`.
    """

    k: float

    def __post_init__(self) -> None:
        _check_scale(self.k, "Cauchy.k")

    def weight(self, s: torch.Tensor) -> torch.Tensor:
        return 1.0 / (1.0 + (s / self.k) ** 2)

    def cost(self, s: torch.Tensor) -> torch.Tensor:
        return self.k**2 * torch.log1p((s / self.k) ** 2)
