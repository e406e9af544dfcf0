r"""What every network's LightningModule shares: an injected network, optimizer and scheduler from config,
and a checkpoint that records which network it trains (and the run's config, when ``train.py`` gives it) so
that :func:`objmap.networks.io.load_weights` and ``python -m objmap.training.export`` can read it.

Optimizer and scheduler arrive as Hydra partials (``_partial_: true``) and are kept out of
``save_hyperparameters``: torch's ``weights_only`` checkpoint loading rejects pickled partials, and resuming
with ``ckpt_path=`` must work.
"""

from __future__ import annotations

import time
from typing import Callable, Iterable

import lightning as L
import torch
from torch import nn

from objmap.networks.io import NETS, net_spec

__all__ = ["NetModule", "LatentTable", "make_grid_image"]


class NetModule(L.LightningModule):
    """Base of the training modules of :data:`~objmap.networks.io.NETS`.

    Subclasses set ``net_name`` and call ``super().__init__(net, optimizer, scheduler)`` before their own
    ``save_hyperparameters(ignore=[...])``; parameters beyond the network (latent tables) are trained too
    (everything returned by :meth:`parameter_groups`).

    Args:
        net: the network (its ``config`` dict is written into every checkpoint).
        optimizer: partial optimizer, called with the parameter groups.
        scheduler: optional partial LR scheduler (stepped per epoch unless it is ``OneCycleLR``-like:
            ``scheduler_interval`` decides).
        scheduler_interval: ``"epoch"`` or ``"step"``.
    """

    net_name = ""

    def __init__(
        self,
        net: nn.Module,
        optimizer: Callable[..., torch.optim.Optimizer] | None = None,
        scheduler: Callable | None = None,
        scheduler_interval: str = "epoch",
    ) -> None:
        super().__init__()
        if self.net_name not in NETS:
            raise TypeError(f"{type(self).__name__}.net_name: expected one of {sorted(NETS)}, got {self.net_name!r}")
        if scheduler_interval not in ("epoch", "step"):
            raise ValueError(f"scheduler_interval: expected 'epoch' or 'step', got {scheduler_interval!r}")
        self.net = net
        self.optimizer_factory = optimizer or (lambda params: torch.optim.Adam(params, lr=1e-3))
        self.scheduler_factory = scheduler
        self.scheduler_interval = scheduler_interval
        self._train_seconds_before = 0.0
        self._fit_t0: float | None = None
        #: the resolved run config (``train.py`` sets it), written into every checkpoint for the model card
        self.run_config: dict | None = None

    def parameter_groups(self) -> Iterable:
        """What the optimizer trains; default: every parameter of the module."""
        return self.parameters()

    def configure_optimizers(self):
        opt = self.optimizer_factory(self.parameter_groups())
        if self.scheduler_factory is None:
            return opt
        return {
            "optimizer": opt,
            "lr_scheduler": {"scheduler": self.scheduler_factory(opt), "interval": self.scheduler_interval},
        }

    def on_fit_start(self) -> None:
        self._fit_t0 = time.perf_counter()

    def train_seconds(self) -> float:
        """Wall time spent fitting, summed over resumed runs."""
        now = 0.0 if self._fit_t0 is None else time.perf_counter() - self._fit_t0
        return self._train_seconds_before + now

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        metrics = {}
        if self._trainer is not None:
            for k, v in self.trainer.callback_metrics.items():
                try:
                    metrics[k] = float(v)
                except (TypeError, ValueError):
                    pass
        checkpoint["objmap"] = {
            "net": self.net_name,
            **net_spec(self.net),
            "train_seconds": self.train_seconds(),
            "metrics": metrics,
        }
        if self.run_config is not None:
            checkpoint["objmap"]["run_config"] = self.run_config

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        spec = checkpoint.get("objmap")
        if spec is not None and spec.get("net") != self.net_name:
            raise ValueError(
                f"checkpoint of the {spec.get('net')!r} network given to the {self.net_name!r} task; "
                f"resume it with task={spec.get('net')} or pass a checkpoint of this task"
            )
        if spec is not None and spec.get("config") != net_spec(self.net)["config"]:
            raise ValueError(
                f"checkpoint network config {spec.get('config')} differs from this run's "
                f"{net_spec(self.net)['config']}; resume with the same model settings"
            )
        if spec is not None:
            self._train_seconds_before = float(spec.get("train_seconds", 0.0))

    def tb(self):
        """The TensorBoard ``SummaryWriter`` when the logger is TensorBoard, else ``None``."""
        exp = getattr(self.logger, "experiment", None)
        return exp if hasattr(exp, "add_image") else None


class LatentTable:
    """Mixin of the auto-decoder modules (F0, F1): one latent code per training shape, ``self.codes``.

    The table is built from ``n_shapes`` when given, else at :meth:`setup_codes` from the data module's
    ``n_shapes``; the modules need ``self.net.latent_dim`` and ``hparams.code_init_std``.
    """

    codes: nn.Embedding | None

    def _make_codes(self, n: int) -> None:
        if n < 1:
            raise ValueError(f"n_shapes: expected >= 1, got {n}")
        self.codes = nn.Embedding(n, self.net.latent_dim)
        nn.init.normal_(self.codes.weight, 0.0, self.hparams.code_init_std)

    def setup_codes(self):
        """Build or check the table against the data module; returns the data module (or ``None``)."""
        dm = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        n = getattr(dm, "n_shapes", None)
        if self.codes is None:
            if n is None:
                raise ValueError("n_shapes: not given and the data module has no `n_shapes`; pass model.n_shapes")
            self._make_codes(int(n))
        elif n is not None and int(n) > self.codes.num_embeddings:
            raise ValueError(
                f"n_shapes: the latent table has {self.codes.num_embeddings} codes but the training cache has "
                f"{n} shapes; set model.n_shapes={n} (or null)"
            )
        return dm


def make_grid_image(slices: torch.Tensor, vmin: float, vmax: float) -> torch.Tensor:
    """Tile ``slices`` :math:`(n, H, W)` side by side into one ``(3, H, n W)`` image in [0, 1] (grey ramp,
    NaN drawn red) for ``SummaryWriter.add_image``."""
    x = slices.detach().float().cpu()
    nan = torch.isnan(x)
    x = ((x.nan_to_num(vmin) - vmin) / max(vmax - vmin, 1e-12)).clamp(0, 1)
    img = torch.cat(list(x), dim=-1)
    nan = torch.cat(list(nan), dim=-1)
    rgb = img[None].repeat(3, 1, 1)
    rgb[0][nan], rgb[1][nan], rgb[2][nan] = 1.0, 0.0, 0.0
    return rgb
