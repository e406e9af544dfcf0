"""SDF to occupancy (paper eq. ``sdf_to_occ``).

The paper writes :math:`o_i = -\\frac{1}{2\\sigma} F_0(\\cdot)`; as in DSP-SLAM (Wang et al. 3DV 2021), which
it cites, that linear map is shifted by one half and clamped so that :math:`o` is a probability:

.. math::

    o = \\operatorname{clamp}\\left(\\frac12 - \\frac{s}{2\\sigma}, 0, 1\\right)

i.e. 1 deeper than :math:`\\sigma` inside the surface, 0 farther than :math:`\\sigma` outside, 0.5 on it, and
linear in between (slope :math:`-1/(2\\sigma)`, zero gradient in the clamped regions).
"""

from __future__ import annotations

import numbers

import torch
from torch import nn

from objmap.geometry.checks import check_floating, is_concrete

__all__ = ["sdf_to_occupancy", "SdfToOccupancy"]


def sdf_to_occupancy(sdf: torch.Tensor, sigma: float | torch.Tensor) -> torch.Tensor:
    """Map signed distances (negative inside) to occupancy probabilities.

    Args:
        sdf: :math:`(*)` signed distance values, any shape.
        sigma: transition half-width :math:`\\sigma > 0` (the truncation distance), a float or a tensor
            broadcastable to ``sdf`` (a tensor ``sigma`` may be optimised; its gradient flows).

    Returns:
        :math:`(*)` occupancy in ``[0, 1]``, the broadcast shape of ``sdf`` and ``sigma``.

    Raises:
        ValueError: if ``sigma <= 0`` (checked for a float, and for a tensor outside ``torch.func``
            transforms).
        TypeError: if ``sdf`` is not floating point.

    Example:
        >>> sdf_to_occupancy(torch.tensor([-1.0, 0.0, 0.05, 1.0]), sigma=0.1)
        tensor([1.0000, 0.5000, 0.2500, 0.0000])
    """
    if not isinstance(sdf, torch.Tensor):
        raise TypeError(f"sdf: expected a torch.Tensor, got {type(sdf).__name__}")
    check_floating(sdf, "sdf")
    _check_sigma(sigma)
    return (0.5 - sdf / (2.0 * sigma)).clamp(0.0, 1.0)


class SdfToOccupancy(nn.Module):
    """Module form of :func:`sdf_to_occupancy` with a fixed ``sigma``.

    ``sigma`` is stored as a plain float attribute (not a parameter or buffer): the module has no state.

    Args:
        sigma: transition half-width, > 0.

    Example:
        >>> to_occ = SdfToOccupancy(sigma=0.01)
        >>> occ = to_occ(prior_sdf(points))
    """

    def __init__(self, sigma: float) -> None:
        super().__init__()
        _check_sigma(sigma)
        self.sigma = float(sigma)

    def forward(self, sdf: torch.Tensor) -> torch.Tensor:
        """See :func:`sdf_to_occupancy`."""
        return sdf_to_occupancy(sdf, self.sigma)

    def extra_repr(self) -> str:
        return f"sigma={self.sigma}"


def _check_sigma(sigma: float | torch.Tensor) -> None:
    if isinstance(sigma, torch.Tensor):
        if not is_concrete(sigma):
            return  # reading the value would be data-dependent control flow under torch.func
        if not bool((sigma > 0).all()):
            raise ValueError(f"sigma: expected a positive value, got {sigma}")
    elif isinstance(sigma, numbers.Real) and not isinstance(sigma, bool):
        if not sigma > 0:  # also rejects NaN
            raise ValueError(f"sigma: expected a positive value, got {sigma}")
    else:
        raise TypeError(f"sigma: expected a float or a tensor, got {type(sigma).__name__}")
