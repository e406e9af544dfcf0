r"""Training :math:`F_0`, the DeepSDF auto-decoder, with its latent table (Park et al., CVPR 2019).

Each training shape :math:`i` owns a code :math:`\mathbf z_i \in \mathbb R^{64}` (``nn.Embedding``, initialised
:math:`N(0, 0.01^2)`) trained jointly with the decoder. A batch holds ``shapes_per_batch`` shapes with
``n_points_per_item`` SDF samples each (half inside, half outside); the loss is

.. math::
    \frac1{BP}\sum_{b,p} \big|\mathrm{clamp}(F_0(x_{bp}, \mathbf z_b), \pm\delta)
    - \mathrm{clamp}(s_{bp}, \pm\delta)\big| + \lambda\, r(t)\, \frac1B \sum_b \lVert \mathbf z_b \rVert^2,

DeepSDF's clamped L1 and the code regulariser (the Gaussian prior :math:`\lambda = \sigma^{-2}` up to the
normalisation, DeepSDF's :math:`10^{-4}`), with DeepSDF's ramp :math:`r(t) = \min(1, t / T)` over
``code_reg_ramp_steps`` steps (0: constant). The decoder and the codes are separate parameter groups with
their own learning rates (``lr_net``, ``lr_codes``).

Why :math:`\delta = 0.1`: our shapes have a unit bounding-box diagonal, so 0.1 is a tenth of the object;
every near-surface training sample (perturbations of standard deviation 0.05 and 0.016) lies inside the
band, the legs and slats (0.02-0.05 thick) are resolved with room to spare, and the coarse stage of the
mapper (the rendering residuals turn the SDF into occupancy over a transition of a few centimetres, and
free-space hinges see SDFs up to the band) needs a field that is metric some way off the surface. DeepSDF
uses 0.1 for shapes in the unit sphere (twice our size), so this is a slightly wider band relative to the
shape (a narrower band was not tried: the shipped run reaches the Chamfer-L1 target with this one).

Validation reconstructs ``n_val_shapes`` shapes of the ``val`` cache by latent optimisation
(:func:`objmap.networks.latent.fit_latent`), logs ``val/sdf_l1`` (the clamped L1 of the fit) and
``val/chamfer_l1`` against the ground-truth chair meshes, and to TensorBoard a slice of the fitted and true
SDFs (the plane ``z = 0``) and the first reconstructed mesh.

``python train.py task=deepsdf`` trains it (``experiment=deepsdf_ship`` for the shipped weights).
"""

from __future__ import annotations

import math
import os
from typing import Any, Callable, Mapping

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset, RandomSampler

from objmap.data.training_sets import SdfSamplesDataset
from objmap.metrics.surface import chamfer_l1
from objmap.networks.latent import clamped_l1, fit_latent, sdf_mesh
from objmap.training.base import LatentTable, NetModule, make_grid_image
from objmap.training.caches import CachedDataModule, CacheSpec
from objmap.world.shapes.chairs import make_chair

__all__ = ["ResidentSdfSamples", "DeepSDFDataModule", "DeepSDFModule", "deepsdf_loss"]


class ResidentSdfSamples(SdfSamplesDataset):
    """:class:`~objmap.data.training_sets.SdfSamplesDataset` that keeps every shape file in memory once read.

    The base class keeps a few files open per worker; a training epoch visits every shape, so each step
    would decompress its shapes again (~5 ms a shape here). 300 shapes of 20k samples take ~100 MB.
    """

    def _arrays(self, name: str) -> dict:
        if name not in self._open:
            with np.load(self.directory / name) as z:
                self._open[name] = {k: z[k] for k in z.files}
        return self._open[name]


class _WithSeed(Dataset):
    """Adds ``shape_seed`` (from the manifest) to the items of the first ``n`` shapes of a dataset."""

    def __init__(self, dataset: SdfSamplesDataset, n: int):
        self.dataset, self.n = dataset, min(int(n), len(dataset))

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        item = dict(self.dataset[i])
        item["shape_seed"] = torch.tensor(int(self.dataset.files[i]["shape_seed"]))
        return item


class DeepSDFDataModule(CachedDataModule):
    """SDF samples of the ``deepsdf`` caches, ``shapes_per_batch`` shapes a batch.

    ``prepare_data`` builds the caches when they are missing or short (:mod:`objmap.training.caches`).

    Args:
        root: the cache root (``python -m objmap.data.prepare task=deepsdf out=ROOT split=train``).
        split: training split.
        val_split: validation split (``None``: no validation).
        n_points_per_item: samples per shape and batch.
        shapes_per_batch: shapes per batch.
        epoch_repeats: passes over the training shapes per epoch (epochs of a useful length for checkpoints
            and validation; the order is reshuffled each pass).
        n_val_shapes: validation shapes (the first of the split).
        val_points: SDF samples per validation shape given to the latent fit.
        num_workers: DataLoader workers (0: in the training process, one core).
        cache_shapes: shapes of the training cache, the first of the split (the prepare command's ``limit``;
            ``None``: the cache as it is, never built).
        val_cache_shapes: shapes of the validation cache (``None``: as it is).
        cache_settings: prepare settings of both caches beyond the defaults
            (:class:`~objmap.data.prepare.DeepSdfConfig`, e.g. ``{"n_points": 5000}``).
        val_root, val_cache_settings: root and prepare settings of the validation cache (``None``: ``root`` and
            ``cache_settings``), e.g. the procedural validation chairs for a cache of real models, whose folder
            is a split by itself.
        build_missing, overwrite_cache: see :class:`~objmap.training.caches.CachedDataModule`.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        split: str = "train",
        val_split: str | None = "val",
        n_points_per_item: int = 2048,
        shapes_per_batch: int = 16,
        epoch_repeats: int = 1,
        n_val_shapes: int = 4,
        val_points: int = 8192,
        num_workers: int = 0,
        cache_shapes: int | None = None,
        val_cache_shapes: int | None = None,
        cache_settings: Mapping[str, Any] | None = None,
        build_missing: bool = True,
        overwrite_cache: bool = False,
        val_root: str | os.PathLike | None = None,
        val_cache_settings: Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__(build_missing, overwrite_cache)
        if shapes_per_batch < 1 or epoch_repeats < 1 or n_val_shapes < 1:
            raise ValueError(
                "shapes_per_batch, epoch_repeats, n_val_shapes: expected >= 1, got "
                f"{shapes_per_batch}, {epoch_repeats}, {n_val_shapes}"
            )
        self.root, self.split, self.val_split = root, split, val_split
        self.n_points, self.shapes_per_batch, self.epoch_repeats = n_points_per_item, shapes_per_batch, epoch_repeats
        self.n_val_shapes, self.val_points, self.num_workers = n_val_shapes, val_points, num_workers
        self.val_root = root if val_root is None else val_root
        self.train_cache = CacheSpec("deepsdf", root, split, cache_shapes, cache_settings, "cache_shapes")
        self.val_cache = None
        if val_split is not None:
            settings = cache_settings if val_cache_settings is None else val_cache_settings
            self.val_cache = CacheSpec(
                "deepsdf", self.val_root, val_split, val_cache_shapes, settings, "val_cache_shapes"
            )
        self.train_set: ResidentSdfSamples | None = None
        self.val_set: Dataset | None = None

    @property
    def n_shapes(self) -> int:
        """Size of the latent table: one code per ``shape_index`` of the training cache."""
        if self.train_set is None:
            self.setup("fit")
        return 1 + max(int(f["shape_index"]) for f in self.train_set.files)

    def caches(self) -> list[CacheSpec]:
        return [self.train_cache] + ([self.val_cache] if self.val_cache is not None else [])

    def setup(self, stage: str | None = None) -> None:
        if self.train_set is None:
            self.train_set = ResidentSdfSamples(
                self.root, self.split, self.n_points, balanced=True, **self.train_cache.dataset_args()
            )
        if self.val_set is None and self.val_cache is not None:
            val = SdfSamplesDataset(
                self.val_root, self.val_split, self.val_points, balanced=True, **self.val_cache.dataset_args()
            )
            self.val_set = _WithSeed(val, self.n_val_shapes)

    def train_dataloader(self) -> DataLoader:
        sampler = RandomSampler(self.train_set, num_samples=len(self.train_set) * self.epoch_repeats)
        return DataLoader(
            self.train_set,
            batch_size=self.shapes_per_batch,
            sampler=sampler,
            drop_last=False,
            num_workers=self.num_workers,
            persistent_workers=self.num_workers > 0,
        )

    def val_dataloader(self) -> DataLoader:
        if self.val_set is None:
            return []
        return DataLoader(self.val_set, batch_size=len(self.val_set), shuffle=False, num_workers=0)


def deepsdf_loss(
    pred: torch.Tensor, sdf: torch.Tensor, codes: torch.Tensor, delta: float, code_reg: float
) -> dict[str, torch.Tensor]:
    r"""DeepSDF's training loss of one batch.

    Args:
        pred, sdf: :math:`(B, P)` predicted and true (raw) SDF.
        codes: :math:`(B, D)` the batch's codes.
        delta: the clamp; code_reg: :math:`\lambda r(t)` (the ramp already applied).

    Returns:
        ``loss`` (the total), ``sdf_l1`` (mean clamped L1) and ``code_reg`` (:math:`\lambda r(t)` times the mean
        squared code norm).
    """
    sdf_l1 = clamped_l1(pred.float(), sdf.float(), delta).mean()
    reg = code_reg * codes.float().pow(2).sum(-1).mean()
    return {"loss": sdf_l1 + reg, "sdf_l1": sdf_l1, "code_reg": reg}


class DeepSDFModule(LatentTable, NetModule):
    """Auto-decoder training of :class:`~objmap.networks.deepsdf.DeepSDF` with its latent table.

    Args:
        net: the decoder.
        optimizer: partial optimizer called with two parameter groups (decoder, codes) whose ``lr`` are set.
        scheduler, scheduler_interval: see :class:`~objmap.training.base.NetModule`.
        n_shapes: size of the latent table (``None``: taken from the data module's ``n_shapes`` at setup).
        lr_net, lr_codes: learning rates of the decoder and of the codes.
        delta: clamp of the L1 loss.
        code_reg: :math:`\\lambda`; code_reg_ramp_steps: steps of DeepSDF's linear ramp (0: constant).
        code_init_std: standard deviation of the initial codes.
        val_fit_iters, val_fit_lr, val_fit_points: the validation latent fit (:func:`fit_latent`).
        val_mesh_resolution: marching-cubes grid of the validation meshes.
        val_chamfer_points: surface samples each way for ``val/chamfer_l1``.
    """

    net_name = "deepsdf"

    def __init__(
        self,
        net: nn.Module,
        optimizer: Callable | None = None,
        scheduler: Callable | None = None,
        scheduler_interval: str = "epoch",
        n_shapes: int | None = None,
        lr_net: float = 5e-4,
        lr_codes: float = 1e-3,
        delta: float = 0.1,
        code_reg: float = 1e-4,
        code_reg_ramp_steps: int = 0,
        code_init_std: float = 0.01,
        val_fit_iters: int = 200,
        val_fit_lr: float = 5e-3,
        val_fit_points: int = 2048,
        val_mesh_resolution: int = 65,
        val_chamfer_points: int = 30_000,
    ) -> None:
        super().__init__(net, optimizer, scheduler, scheduler_interval)
        self.save_hyperparameters(logger=False, ignore=["net", "optimizer", "scheduler"])
        if not delta > 0:
            raise ValueError(f"delta: expected > 0, got {delta}")
        if code_reg < 0 or code_reg_ramp_steps < 0:
            raise ValueError(f"code_reg, code_reg_ramp_steps: expected >= 0, got {code_reg}, {code_reg_ramp_steps}")
        self.codes: nn.Embedding | None = None
        if n_shapes is not None:
            self._make_codes(int(n_shapes))
        self._val_meshes: dict[int, object] = {}

    # ------------------------------------------------------------------ latent table
    def setup(self, stage: str | None = None) -> None:
        self.setup_codes()

    def parameter_groups(self):
        if self.codes is None:
            raise RuntimeError("the latent table is built at setup(); call trainer.fit or pass n_shapes")
        return [
            {"params": list(self.net.parameters()), "lr": self.hparams.lr_net, "name": "net"},
            {"params": list(self.codes.parameters()), "lr": self.hparams.lr_codes, "name": "codes"},
        ]

    def code_reg_weight(self, step: int | None = None) -> float:
        """:math:`\\lambda r(t)` at global step ``step`` (default: the current one)."""
        step = self.global_step if step is None else step
        ramp = self.hparams.code_reg_ramp_steps
        return self.hparams.code_reg * (1.0 if ramp == 0 else min(1.0, step / ramp))

    # ------------------------------------------------------------------ training
    def losses(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The loss terms of a batch (``points`` (B, P, 3), ``sdf`` (B, P), ``shape_index`` (B,))."""
        z = self.codes(batch["shape_index"].long())
        pred = self.net(batch["points"], z)
        return deepsdf_loss(pred, batch["sdf"], z, self.hparams.delta, self.code_reg_weight())

    def training_step(self, batch, batch_idx):
        out = self.losses(batch)
        bs = len(batch["sdf"])
        self.log("train/loss", out["loss"], prog_bar=True, batch_size=bs)
        self.log_dict({"train/sdf_l1": out["sdf_l1"], "train/code_reg": out["code_reg"]}, batch_size=bs)
        self.log("train/code_norm", self.codes.weight.detach().norm(dim=-1).mean(), batch_size=bs)
        return out["loss"]

    # ------------------------------------------------------------------ validation
    def _gt_mesh(self, seed: int):
        if seed not in self._val_meshes:
            self._val_meshes[seed] = make_chair(seed).mesh
        return self._val_meshes[seed]

    def validation_step(self, batch, batch_idx):
        hp = self.hparams
        with torch.inference_mode(False):
            points, sdf = batch["points"].clone(), batch["sdf"].clone()
            z = fit_latent(
                self.net,
                points,
                sdf,
                hp.val_fit_iters,
                hp.val_fit_lr,
                hp.code_reg,
                hp.delta,
                hp.val_fit_points,
                seed=batch_idx,
            )
        with torch.no_grad():
            fit = clamped_l1(self.net(points, z).float(), sdf.float(), hp.delta).mean()
        seeds = [int(s) for s in batch["shape_seed"]]
        cds, meshes = [], []
        for j, seed in enumerate(seeds):
            mesh = sdf_mesh(self.net, z[j].float(), hp.val_mesh_resolution)
            meshes.append(mesh)
            # a real model (shape_seed -1, a cache of `shapes`) has no procedural ground truth here: NaN
            cds.append(
                chamfer_l1(mesh, self._gt_mesh(seed), n=hp.val_chamfer_points)["chamfer_l1"]
                if len(mesh.faces) and seed >= 0
                else math.nan
            )
        finite = [c for c in cds if math.isfinite(c)]
        bs = len(seeds)
        self.log("val/sdf_l1", fit, batch_size=bs)
        self.log("val/chamfer_l1", float(np.mean(finite)) if finite else 1.0, prog_bar=True, batch_size=bs)
        self.log(
            "val/chamfer_l1_median", float(np.median([c if math.isfinite(c) else 1.0 for c in cds])), batch_size=bs
        )
        if batch_idx == 0 and not self.trainer.sanity_checking:
            self._log_pictures(z, seeds, meshes)

    def _log_pictures(self, z: torch.Tensor, seeds: list[int], meshes: list) -> None:
        writer = self.tb()
        if writer is None:
            return
        res, bound, delta = 96, 0.55, self.hparams.delta
        g = torch.linspace(-bound, bound, res, device=z.device)
        y, x = torch.meshgrid(g.flip(0), g, indexing="ij")  # image rows top-down = +y down
        plane = torch.stack([x, y, torch.zeros_like(x)], -1).reshape(-1, 3)  # the plane z = 0
        with torch.no_grad():
            pred = self.net(plane[None].expand(len(seeds), -1, -1), z.float()).reshape(len(seeds), res, res)
        true = torch.stack([make_chair(s).sdf(plane.double().cpu()).float().reshape(res, res) for s in seeds])
        rows = torch.cat([pred.cpu(), true], 1)  # top: fitted, bottom: ground truth
        writer.add_image("val/sdf_slice_fit_vs_true", make_grid_image(rows, -delta, delta), self.global_step)
        mesh = meshes[0]
        if len(mesh.faces):
            writer.add_mesh(
                "val/mesh",
                vertices=torch.as_tensor(np.asarray(mesh.vertices), dtype=torch.float32)[None],
                faces=torch.as_tensor(np.asarray(mesh.faces), dtype=torch.int32)[None],
                global_step=self.global_step,
            )
