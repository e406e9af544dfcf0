r"""F0, the category-level shape prior: a DeepSDF auto-decoder (Park et al., CVPR 2019), eq. (deepsdf).

:math:`s = F_0(\mathbf v, \mathbf z_0)`: a latent code :math:`\mathbf z_0 \in \mathbb R^{64}` and a canonical
point :math:`\mathbf v` are concatenated into :math:`[\mathbf z_0, \mathbf v]` and mapped by ``n_layers``
fully connected hidden layers with one skip (the input concatenated again to the input of layer
``skip_at``, 0-based; DeepSDF's ``latent_in = [4]``) and a linear output layer to the signed distance,
bounded by ``tanh`` as DeepSDF's output non-linearity. The codes themselves live in the training module's
latent table (:class:`objmap.training.deepsdf.DeepSDFModule`) or are optimised at test time
(:func:`objmap.networks.latent.fit_latent`); this module only decodes.

The forward pass is a pure function of its inputs (no in-place ops, no value-dependent branches), so the
mapper can take Jacobians through it with ``torch.func.vmap(torch.func.jacrev(...))``.

Width and activation were chosen by measurement (``bench/bench_deepsdf.py``; numbers in its docstring):
width 256 with ReLU, trained under bf16 autocast on CPU.
"""

from __future__ import annotations

import torch
from torch import nn

from objmap.geometry.checks import check_shape
from objmap.networks.blocks import MLP

__all__ = ["DeepSDF", "decode_sdf"]


def decode_sdf(mlp: nn.Module, points: torch.Tensor, z: torch.Tensor, tanh: bool = True) -> torch.Tensor:
    r"""Evaluate an SDF decoder on ``[z, x]`` with one code broadcast over the points.

    Args:
        mlp: maps :math:`(*, D + 3)` to :math:`(*, 1)`.
        points: :math:`(*B, P, 3)` canonical points.
        z: :math:`(*B, D)` latent codes (the batch dimensions broadcast against those of ``points``).
        tanh: bound the output with ``tanh``.

    Returns:
        SDF :math:`(*B', P)` with :math:`B'` the broadcast batch shape.
    """
    batch = torch.broadcast_shapes(points.shape[:-2], z.shape[:-1])
    n = points.shape[-2]
    x = points.expand(*batch, n, 3)
    code = z[..., None, :].expand(*batch, n, z.shape[-1])
    out = mlp(torch.cat([code, x], -1))[..., 0]
    return torch.tanh(out) if tanh else out


class DeepSDF(nn.Module):
    r"""DeepSDF decoder :math:`F_0(\mathbf v, \mathbf z)`.

    Args:
        latent_dim: size of the code :math:`\mathbf z` (64 in the paper).
        hidden: width of every hidden layer.
        n_layers: hidden fully connected layers (8 as DeepSDF); an output layer follows.
        skip_at: 0-based index of the hidden layer whose input is concatenated with ``[z, x]`` again (its
            input width is ``hidden + latent_dim + 3``).
        activation: ``"relu"``, ``"softplus"`` (beta 100) or ``"silu"``.
        weight_norm: weight-normalise every linear layer (DeepSDF's setting).
        tanh: bound the output with ``tanh``.

    Example:
        >>> net = DeepSDF()
        >>> net(torch.rand(2, 100, 3) - 0.5, torch.zeros(2, 64)).shape
        torch.Size([2, 100])
    """

    def __init__(
        self,
        latent_dim: int = 64,
        hidden: int = 256,
        n_layers: int = 8,
        skip_at: int = 4,
        activation: str = "relu",
        weight_norm: bool = False,
        tanh: bool = True,
    ) -> None:
        super().__init__()
        if latent_dim < 1:
            raise ValueError(f"latent_dim: expected >= 1, got {latent_dim}")
        if hidden < 1:
            raise ValueError(f"hidden: expected >= 1, got {hidden}")
        if n_layers < 2:
            raise ValueError(f"n_layers: expected at least 2 hidden layers, got {n_layers}")
        if not 0 < skip_at < n_layers:
            raise ValueError(f"skip_at: expected a hidden layer index in [1, {n_layers - 1}], got {skip_at}")
        self.config = dict(
            latent_dim=int(latent_dim),
            hidden=int(hidden),
            n_layers=int(n_layers),
            skip_at=int(skip_at),
            activation=str(activation),
            weight_norm=bool(weight_norm),
            tanh=bool(tanh),
        )
        self.latent_dim = int(latent_dim)
        self.tanh = bool(tanh)
        self.mlp = MLP(latent_dim + 3, hidden, 1, n_layers + 1, activation, skip_at=(skip_at,))
        if weight_norm:
            for layer in self.mlp.layers:
                nn.utils.parametrizations.weight_norm(layer)

    @property
    def layers(self) -> nn.ModuleList:
        """The linear layers (``n_layers`` hidden ones, then the output layer)."""
        return self.mlp.layers

    def forward(self, points: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        r"""SDF of ``points`` under code ``z``.

        Args:
            points: :math:`(*B, P, 3)` canonical points.
            z: :math:`(*B, D)` codes, one per batch element (broadcast over its ``P`` points; the batch shapes
                broadcast, so one code :math:`(D,)` serves every batch element).

        Returns:
            SDF :math:`(*B, P)`.
        """
        check_shape(points, ["*", "P", "3"], "points")
        check_shape(z, ["*", self.latent_dim], "z")
        return decode_sdf(self.mlp, points, z.to(points.dtype), self.tanh)
