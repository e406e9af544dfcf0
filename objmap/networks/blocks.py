"""Shared network blocks: a plain MLP with optional input skip, Fourier features, a coordinate SDF network."""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import nn

from objmap.geometry.checks import check_shape

__all__ = ["MLP", "FourierFeatures", "CoordinateSDF"]

_ACTIVATIONS = {"relu": nn.ReLU, "softplus": lambda: nn.Softplus(beta=100), "silu": nn.SiLU}


class MLP(nn.Module):
    """Fully connected layers with an optional re-concatenation of the input (DeepSDF's skip).

    Args:
        in_dim: input features.
        hidden: width of every hidden layer.
        out_dim: output features.
        n_layers: number of linear layers (hidden layers + the output layer), at least 1.
        activation: ``"relu"``, ``"softplus"`` (beta 100) or ``"silu"``.
        skip_at: indices of linear layers whose input is concatenated with the network input.
    """

    def __init__(
        self,
        in_dim: int,
        hidden: int,
        out_dim: int,
        n_layers: int,
        activation: str = "relu",
        skip_at: Sequence[int] = (),
    ) -> None:
        super().__init__()
        if n_layers < 1:
            raise ValueError(f"n_layers: expected at least 1, got {n_layers}")
        if activation not in _ACTIVATIONS:
            raise ValueError(f"activation: expected one of {sorted(_ACTIVATIONS)}, got {activation!r}")
        self.skip_at = tuple(int(i) for i in skip_at)
        self.config = dict(in_dim=in_dim, hidden=hidden, out_dim=out_dim, n_layers=n_layers, activation=activation,
                           skip_at=list(self.skip_at))
        layers = []
        for i in range(n_layers):
            d_in = in_dim if i == 0 else hidden
            if i in self.skip_at and i > 0:
                d_in += in_dim
            layers.append(nn.Linear(d_in, out_dim if i == n_layers - 1 else hidden))
        self.layers = nn.ModuleList(layers)
        self.act = _ACTIVATIONS[activation]()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` :math:`(*, in)` -> :math:`(*, out)`."""
        h = x
        for i, layer in enumerate(self.layers):
            if i in self.skip_at and i > 0:
                h = torch.cat([h, x], -1)
            h = layer(h)
            if i < len(self.layers) - 1:
                h = self.act(h)
        return h


class FourierFeatures(nn.Module):
    r"""NeRF positional encoding :math:`[x, \sin(2^k \pi x), \cos(2^k \pi x)]_{k < L}`, :math:`(*, 3 + 6L)`."""

    def __init__(self, n_frequencies: int, scale: float = 1.0) -> None:
        super().__init__()
        self.register_buffer("freqs", math.pi * scale * 2.0 ** torch.arange(n_frequencies, dtype=torch.float32))

    @property
    def out_dim(self) -> int:
        return 3 + 6 * len(self.freqs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        xf = x[..., None] * self.freqs.to(x.dtype)  # (*, 3, L)
        return torch.cat([x, xf.sin().flatten(-2), xf.cos().flatten(-2)], -1)


class CoordinateSDF(nn.Module):
    """A signed distance field as a network of the point: :math:`(*, 3) -> (*)`.

    Initialised to the SDF of a sphere of radius ``init_radius`` (geometric initialisation of SAL, Atzmon &
    Lipman 2020, applied to the last layer), so fitting starts from a closed surface.

    Args:
        hidden: width; n_layers: linear layers; n_frequencies: Fourier features of the input (0 for none);
        activation: see :class:`MLP`; init_radius: radius of the initial sphere (in input units).
    """

    def __init__(
        self,
        hidden: int = 128,
        n_layers: int = 5,
        n_frequencies: int = 4,
        activation: str = "softplus",
        init_radius: float = 0.3,
    ) -> None:
        super().__init__()
        self.encoding = FourierFeatures(n_frequencies) if n_frequencies > 0 else None
        in_dim = self.encoding.out_dim if self.encoding is not None else 3
        self.mlp = MLP(in_dim, hidden, 1, n_layers, activation)
        self.init_radius = float(init_radius)
        with torch.no_grad():
            last = self.mlp.layers[-1]
            last.weight.mul_(1e-2)
            last.bias.zero_()

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """``points`` :math:`(*, 3)` -> SDF :math:`(*)`."""
        check_shape(points, ["*", "3"], "points")
        feats = self.encoding(points) if self.encoding is not None else points
        return points.norm(dim=-1) - self.init_radius + self.mlp(feats)[..., 0]
