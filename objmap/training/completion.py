r"""Training :math:`F_1`, the TSDF-conditioned completion network, and the ConvONet-style baseline.

Both learn occupancy from the ``completion`` caches (:mod:`objmap.data.prepare`): each item is one partial
observation of a training chair (a TSDF volume fused from 1-10 consecutive views, its weights, the partial
point cloud of the same views) with query points and their true occupancy. The loss is the paper's binary
cross-entropy (eq. occupied) between the predicted occupancy :math:`o_v = \sigma(\text{logit})` and the truth,
averaged over the query points.

:class:`CompletionModule` (:math:`F_1`) also owns a latent table: one code :math:`z_1 \in \mathbb R^{32}` per
training shape (``nn.Embedding``, :math:`N(0, \text{code\_init\_std}^2)`), shared by every observation of
that shape as the paper's Training Setup says, trained jointly with a DeepSDF-style code regulariser
:math:`\lambda \lVert z \rVert^2`. The mapper and the evaluation start from :math:`z_1 = 0` (the paper's zero
initialisation) and may optimise it later, so the network must complete shapes well with a zero code: with
*latent dropout*, a fraction ``latent_dropout`` of the items of every batch gets :math:`z_1 = 0`, so the zero
code is trained as the "any chair" code while the others still learn to carry instance detail. Validation
always uses :math:`z_1 = 0` (validation shapes have no code).

:class:`ConvONetModule` trains :class:`~objmap.networks.completion.ConvONet` on the same items (the cloud
inputs), with the same loss and optimiser settings: no TSDF, no weight, no latent code.

Validation logs ``val/loss`` (BCE), ``val/iou`` (IoU of ``logit > 0`` against the truth over all query points
of an observation, mean over observations), ``val/iou_uniform`` (over the uniform query points only: the
paper's IoU, up to the box) and ``val/iou_uniform_few`` (observations of at most 3 views), and to TensorBoard
the plane :math:`x = 0` (the chairs' symmetry plane) of the first observation: TSDF, normalised weight,
predicted and true occupancy side by side, and the predicted mesh.

``python train.py task=completion`` / ``task=conet`` train them (``experiment=completion_ship`` /
``conet_ship`` for the shipped weights).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.data import ConcatDataset, DataLoader

from objmap.data.training_sets import CompletionDataset
from objmap.fusion.sampling import tsdf_sample, tsdf_transform
from objmap.geometry.lie import so3_exp
from objmap.geometry.meshing import occupancy_mesh
from objmap.metrics.surface import occupancy_iou
from objmap.training.base import LatentTable, NetModule, make_grid_image
from objmap.training.caches import CachedDataModule, CacheSpec, extra_spec
from objmap.world.shapes.chairs import make_chair

__all__ = [
    "ResidentCompletionDataset",
    "CompletionQueries",
    "mirror_item",
    "PoseJitter",
    "jitter_item",
    "jitter_volume",
    "CompletionDataModule",
    "SHARED_SETTINGS",
    "CompletionModule",
    "ConvONetModule",
    "occupancy_bce",
]


class ResidentCompletionDataset(CompletionDataset):
    """:class:`~objmap.data.training_sets.CompletionDataset` that keeps every shape file in memory once read.

    The base class keeps 8 files open; an epoch visits the shapes in random order, so each item would
    decompress its file again (~10 ms). 400 shapes at 32^3 take ~300 MB.

    With ``mirror_prob > 0`` an item is mirrored across the plane :math:`x = 0` with that probability: the
    volumes flipped along their first (x) index, the query points and the cloud with :math:`x \to -x`. The
    procedural chairs are mirror-symmetric in x (:mod:`objmap.world.shapes.chairs`) and the grid's voxel
    centres are symmetric about 0, so the mirrored item is exactly the observation of the same chair from the
    mirrored cameras: twice the distinct observations for free, the same latent code.
    """

    def __init__(
        self,
        root,
        split,
        n_points,
        config=None,
        mirror_prob: float = 0.0,
        shapes: int | None = None,
        pose_jitter: PoseJitter | Mapping[str, float] | None = None,
    ):
        super().__init__(root, split, n_points, config, shapes)
        if not 0.0 <= mirror_prob <= 1.0:
            raise ValueError(f"mirror_prob: expected a probability in [0, 1], got {mirror_prob}")
        self.mirror_prob = float(mirror_prob)
        self.pose_jitter = PoseJitter.make(pose_jitter)
        self.volume_size = float(self.manifest["config"]["volume_size"])

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        item = super().__getitem__(i)
        if self.mirror_prob > 0 and torch.rand(()).item() < self.mirror_prob:
            item = mirror_item(item)
        jitter = self.pose_jitter
        if jitter.prob > 0 and torch.rand(()).item() < jitter.prob:
            item = jitter_item(item, *jitter.draw(), self.volume_size)
        return item

    def _arrays(self, name: str) -> dict:
        if name not in self._open:
            with np.load(self.directory / name) as z:
                self._open[name] = {k: z[k] for k in z.files}
        return self._open[name]


def mirror_item(item: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The item mirrored across :math:`x = 0`: ``tsdf`` / ``weight`` flipped along x, ``points`` and ``cloud``
    with x negated (other entries unchanged)."""
    out = dict(item)
    out["tsdf"], out["weight"] = item["tsdf"].flip(0), item["weight"].flip(0)
    flip = torch.tensor([-1.0, 1.0, 1.0])
    out["points"], out["cloud"] = item["points"] * flip, item["cloud"] * flip
    return out


@dataclass(frozen=True)
class PoseJitter:
    r"""A random similarity :math:`p' = s R p + t` of the canonical frame, drawn per training item: the errors
    of the mapper's object poses, under which its volumes are fused (issue 13: F1 meets, in the mapper, volumes
    fused with estimated poses, not with the truth).

    Args:
        prob: probability that an item is jittered (0: never).
        rotation_deg: standard deviation of the rotation angle about a uniformly random axis, degrees.
        translation: standard deviation of each translation component, canonical units (the chair's diagonal
            is 1).
        scale: standard deviation of :math:`\log s`.
    """

    prob: float = 0.0
    rotation_deg: float = 3.0
    translation: float = 0.02
    scale: float = 0.03

    def __post_init__(self) -> None:
        if not 0.0 <= self.prob <= 1.0:
            raise ValueError(f"pose_jitter.prob: expected a probability in [0, 1], got {self.prob}")
        for key in ("rotation_deg", "translation", "scale"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"pose_jitter.{key}: expected a finite number >= 0, got {value!r}")

    @classmethod
    def make(cls, value: PoseJitter | Mapping[str, float] | None) -> PoseJitter:
        """From a mapping (a Hydra node) or ``None`` (no jitter); unknown keys are a ``ValueError``."""
        if value is None or isinstance(value, PoseJitter):
            return value or cls()
        if not isinstance(value, Mapping):
            raise ValueError(f"pose_jitter: expected a mapping of {list(cls.__dataclass_fields__)}, got {value!r}")
        unknown = sorted(set(value) - set(cls.__dataclass_fields__))
        if unknown:
            raise ValueError(f"pose_jitter: unknown keys {unknown}; expected some of {list(cls.__dataclass_fields__)}")
        fields = {}
        for key, v in value.items():
            try:
                fields[key] = float(v)
            except (TypeError, ValueError):
                raise ValueError(f"pose_jitter.{key}: expected a number, got {v!r}") from None
        return cls(**fields)

    def draw(self, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor, float]:
        """One draw: ``(R (3, 3), t (3,), s)``."""
        axis = F.normalize(torch.randn(3, generator=generator), dim=0)
        angle = math.radians(self.rotation_deg) * torch.randn((), generator=generator)
        t = self.translation * torch.randn(3, generator=generator)
        s = math.exp(self.scale * torch.randn((), generator=generator).item())
        return so3_exp(axis * angle), t, s


def jitter_item(
    item: dict[str, torch.Tensor], R: torch.Tensor, t: torch.Tensor, s: float, size: float
) -> dict[str, torch.Tensor]:
    r"""The item in the frame :math:`p' = s R p + t`: the volumes resampled at the voxel centres :math:`c`
    (``tsdf'(c) = s * tsdf(R^T (c - t) / s)``, clipped to 1, the weight alike, by the volume sampler
    :func:`~objmap.fusion.sampling.tsdf_sample` over the observed voxels only, so that thin observed parts are
    not eaten by the unobserved space beside them; unobserved beyond the cube), ``points`` and ``cloud`` moved,
    ``occ`` kept (other entries unchanged). ``size``: the cube's side."""
    out = dict(item)
    out["tsdf"], out["weight"] = jitter_volume(item["tsdf"], item["weight"], R, t, s, size)
    out["points"] = s * item["points"] @ R.T + t
    out["cloud"] = s * item["cloud"] @ R.T + t
    return out


def jitter_volume(
    tsdf: torch.Tensor, weight: torch.Tensor, R: torch.Tensor, t: torch.Tensor, s: float, size: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``(tsdf, weight)`` volumes of :func:`jitter_item` alone (the evaluation's ``pose_jitter`` uses it):
    :func:`~objmap.fusion.sampling.tsdf_transform`."""
    return tsdf_transform(tsdf, weight, R, t, s, size)


class CompletionQueries(ResidentCompletionDataset):
    """Validation items: every query point of the observation in file order, with ``uniform`` :math:`(Q,)`
    (the points drawn uniformly in the cube, the first ``round(query_uniform_fraction * n_query)`` of each
    file) and ``shape_seed``.

    Args:
        root, split: the cache.
        limit: the first ``limit`` observations (``None``: all).
        config, shapes: as for :class:`~objmap.data.training_sets.CompletionDataset`.
    """

    def __init__(
        self, root: str | os.PathLike, split: str, limit: int | None = None, config=None, shapes: int | None = None
    ):
        super().__init__(root, split, n_points=1, config=config, shapes=shapes)
        self.mirror_prob = 0.0
        if limit is not None:
            self.index = self.index[: int(limit)]
        cfg = self.manifest["config"]
        self.n_uniform = int(round(cfg["query_uniform_fraction"] * cfg["n_query"]))

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        name, j = self.index[i]
        a = self._arrays(name)
        q = len(a["points"])
        uniform = torch.zeros(q, dtype=torch.bool)
        uniform[: self.n_uniform] = True
        return {
            "tsdf": torch.from_numpy(a["tsdf"][j].astype(np.float32)),
            "weight": torch.from_numpy(a["weight"][j].astype(np.float32)),
            "points": torch.from_numpy(a["points"]),
            "occ": torch.from_numpy(a["occ"]).float(),
            "uniform": uniform,
            "shape_index": torch.tensor(int(a["shape_index"])),
            "shape_seed": torch.tensor(int(a["shape_seed"])),
            "n_views": torch.tensor(int(a["n_views"][j])),
            "cloud": torch.from_numpy(a["cloud"][j]),
            "cloud_valid": torch.from_numpy(a["cloud_valid"][j]),
        }


#: The settings an extra training cache must share with the main one: the volumes' grid, cube and truncation
#: (what F1 reads), the cloud size (batched with the main cache's) and the shapes (the split's seeds).
SHARED_SETTINGS = ("resolution", "volume_size", "truncation_voxels", "cloud_points", "mesh_voxel")


class CompletionDataModule(CachedDataModule):
    """Partial observations of the ``completion`` caches.

    ``prepare_data`` builds the caches when they are missing or short (:mod:`objmap.training.caches`).

    Args:
        root: the cache root (``python -m objmap.data.prepare task=completion out=ROOT split=train|val``).
        split: training split.
        val_split: validation split (``None``: no validation).
        n_points: query points per training item (drawn afresh each time).
        batch_size: training items per batch.
        val_batch_size: validation items per batch (each with all its query points).
        val_limit: validation observations (the first of the split; ``None``: all).
        num_workers: DataLoader workers (0: in the training process, one core).
        mirror_prob: probability that a training item is mirrored across :math:`x = 0`
            (:class:`ResidentCompletionDataset`); validation items never are.
        pose_jitter: a random similarity of the canonical frame per training item (:class:`PoseJitter`, or a
            mapping of its fields; ``None``: none), after the mirroring; validation items never are.
        extra_train_roots: further caches whose ``completion/<split>`` observations are trained on too, e.g.
            a cache of few-view observations of the same shapes
            (``python -m objmap.data.prepare task=completion out=ROOT/few_views seed=1 views=1,1,2,3``). The split is
            the same, so an observation of a shape uses that shape's latent code whichever cache it comes from.
            Their volumes and clouds must match the main cache's (:data:`SHARED_SETTINGS`), or a ``ValueError``
            names the cache and the setting. Each is a root (the cache used as it is) or a mapping
            ``{root: ..., cache_shapes: N, cache_settings: {seed: 1, views: "1,1,2,3"}}`` (built when missing, like
            the main cache, with the main cache's ``cache_settings`` and its own on top).
        cache_shapes: shapes of the training cache, the first of the split (the prepare command's ``limit``;
            ``None``: the cache as it is, never built).
        val_cache_shapes: shapes of the validation cache (``None``: as it is).
        val_root, val_cache_settings: root and prepare settings of the validation cache (``None``: ``root`` and
            ``cache_settings``), e.g. the procedural validation chairs for a cache of real models, whose folder
            is a split by itself.
        cache_settings: prepare settings of both caches beyond the defaults
            (:class:`~objmap.data.prepare.CompletionConfig`, e.g. ``{"resolution": 64}``).
        build_missing, overwrite_cache: see :class:`~objmap.training.caches.CachedDataModule`.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        split: str = "train",
        val_split: str | None = "val",
        n_points: int = 2048,
        batch_size: int = 16,
        val_batch_size: int = 4,
        val_limit: int | None = None,
        num_workers: int = 0,
        mirror_prob: float = 0.0,
        extra_train_roots: Sequence[str | os.PathLike | Mapping[str, Any]] = (),
        cache_shapes: int | None = None,
        val_cache_shapes: int | None = None,
        cache_settings: Mapping[str, Any] | None = None,
        build_missing: bool = True,
        overwrite_cache: bool = False,
        val_root: str | os.PathLike | None = None,
        val_cache_settings: Mapping[str, Any] | None = None,
        pose_jitter: PoseJitter | Mapping[str, float] | None = None,
    ) -> None:
        super().__init__(build_missing, overwrite_cache)
        if n_points < 1 or batch_size < 1 or val_batch_size < 1 or num_workers < 0:
            raise ValueError(
                "n_points, batch_size, val_batch_size: expected >= 1 and num_workers >= 0, got "
                f"{n_points}, {batch_size}, {val_batch_size}, {num_workers}"
            )
        self.root, self.split, self.val_split = root, split, val_split
        self.n_points, self.batch_size, self.val_batch_size = int(n_points), int(batch_size), int(val_batch_size)
        self.val_limit, self.num_workers = val_limit, int(num_workers)
        if not 0.0 <= mirror_prob <= 1.0:
            raise ValueError(f"mirror_prob: expected a probability in [0, 1], got {mirror_prob}")
        self.mirror_prob = float(mirror_prob)
        self.pose_jitter = PoseJitter.make(pose_jitter)
        self.train_caches = [CacheSpec("completion", root, split, cache_shapes, cache_settings, "cache_shapes")]
        self.train_caches += [
            extra_spec(e, "completion", split, i, cache_settings) for i, e in enumerate(extra_train_roots or ())
        ]
        self.extra_train_roots = [spec.root for spec in self.train_caches[1:]]
        self.val_cache = None
        self.val_root = root if val_root is None else val_root
        if val_split is not None:
            settings = cache_settings if val_cache_settings is None else val_cache_settings
            self.val_cache = CacheSpec(
                "completion", self.val_root, val_split, val_cache_shapes, settings, "val_cache_shapes"
            )
        self.train_parts: list[ResidentCompletionDataset] = []
        self.train_set: ResidentCompletionDataset | ConcatDataset | None = None
        self.val_set: CompletionQueries | None = None

    @property
    def n_shapes(self) -> int:
        """Size of the latent table: one code per ``shape_index`` of the training cache."""
        if self.train_set is None:
            self.setup("fit")
        return 1 + max(int(f["shape_index"]) for part in self.train_parts for f in part.files)

    @property
    def volume_size(self) -> float:
        """Side of the cube of the training volumes (from the cache's manifest)."""
        if self.train_set is None:
            self.setup("fit")
        return float(self.train_parts[0].manifest["config"]["volume_size"])

    def caches(self) -> list[CacheSpec]:
        return self.train_caches + ([self.val_cache] if self.val_cache is not None else [])

    def setup(self, stage: str | None = None) -> None:
        if self.train_set is None:
            parts = [
                ResidentCompletionDataset(
                    spec.root,
                    self.split,
                    self.n_points,
                    mirror_prob=self.mirror_prob,
                    pose_jitter=self.pose_jitter,
                    **spec.dataset_args(),
                )
                for spec in self.train_caches
            ]
            main = parts[0].manifest["config"]
            for part in parts[1:]:
                cfg = part.manifest["config"]
                for key in SHARED_SETTINGS:
                    if cfg.get(key) != main.get(key):
                        raise ValueError(
                            f"extra_train_roots: the cache {part.directory} has {key}={cfg.get(key)!r} but the main "
                            f"cache {parts[0].directory} has {key}={main.get(key)!r}; rebuild it with {key}="
                            f"{main.get(key)!r}"
                        )
            self.train_parts = parts
            self.train_set = parts[0] if len(parts) == 1 else ConcatDataset(parts)
        if self.val_set is None and self.val_cache is not None:
            args = self.val_cache.dataset_args()
            self.val_set = CompletionQueries(self.val_root, self.val_split, self.val_limit, **args)

    def train_dataloader(self) -> DataLoader:
        return DataLoader(
            self.train_set,
            batch_size=self.batch_size,
            shuffle=True,
            drop_last=True,
            num_workers=self.num_workers,
            persistent_workers=self.num_workers > 0,
        )

    def val_dataloader(self) -> DataLoader:
        if self.val_set is None:
            return []
        return DataLoader(self.val_set, batch_size=self.val_batch_size, shuffle=False, num_workers=0)


def occupancy_bce(logits: torch.Tensor, occ: torch.Tensor) -> torch.Tensor:
    r"""The paper's occupancy loss (eq. occupied), the mean binary cross-entropy of :math:`\sigma(\text{logit})`
    against the true occupancy ``occ`` in :math:`[0, 1]`, both :math:`(B, N)`."""
    return F.binary_cross_entropy_with_logits(logits.float(), occ.float())


class _OccupancyModule(NetModule):
    """What :class:`CompletionModule` and :class:`ConvONetModule` share: the loss, validation and pictures.

    Subclasses implement ``logits(batch, train)`` (:math:`(B, N)`) and ``decode_one(batch, i, points)``.
    """

    def __init__(self, net, optimizer=None, scheduler=None, scheduler_interval="epoch"):
        super().__init__(net, optimizer, scheduler, scheduler_interval)
        self._val: dict[str, list] = {}

    def logits(self, batch: dict, train: bool) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Logits :math:`(B, N)` of the batch's query points and the extra loss terms (abstract)."""
        raise NotImplementedError(f"{type(self).__name__} must implement logits")

    def decode_one(self, batch: dict, i: int, points: torch.Tensor) -> torch.Tensor:
        """Logits :math:`(N,)` of observation ``i`` of ``batch`` at ``points`` :math:`(N, 3)` (z1 = 0)."""
        raise NotImplementedError(f"{type(self).__name__} must implement decode_one")

    def training_step(self, batch, batch_idx):
        logits, extra = self.logits(batch, train=True)
        bce = occupancy_bce(logits, batch["occ"])
        loss = bce + sum(extra.values()) if extra else bce
        bs = len(batch["occ"])
        self.log("train/loss", loss, prog_bar=True, batch_size=bs)
        self.log("train/bce", bce, batch_size=bs)
        for k, v in extra.items():
            self.log(f"train/{k}", v, batch_size=bs)
        with torch.no_grad():
            self.log("train/iou", occupancy_iou(logits > 0, batch["occ"] > 0.5).mean(), batch_size=bs)
        return loss

    def on_validation_epoch_start(self) -> None:
        self._val = {"iou": [], "iou_uniform": [], "n_views": []}

    def validation_step(self, batch, batch_idx):
        logits, _ = self.logits(batch, train=False)
        occ = batch["occ"] > 0.5
        pred = logits > 0
        bs = len(occ)
        self.log("val/loss", occupancy_bce(logits, batch["occ"]), batch_size=bs)
        self._val["iou"].append(occupancy_iou(pred, occ).cpu())
        uni = batch["uniform"]
        self._val["iou_uniform"].append(occupancy_iou(pred & uni, occ & uni).cpu())
        self._val["n_views"].append(batch["n_views"].cpu())
        if batch_idx == 0 and not self.trainer.sanity_checking:
            self._log_pictures(batch)

    def on_validation_epoch_end(self) -> None:
        if not self._val.get("iou"):
            return
        iou, iou_u, nv = (torch.cat(self._val[k]).float() for k in ("iou", "iou_uniform", "n_views"))
        self.log("val/iou", iou.mean(), prog_bar=True)
        self.log("val/iou_uniform", iou_u.mean())
        few = nv <= 3
        if few.any():
            self.log("val/iou_uniform_few", iou_u[few].mean())

    # ------------------------------------------------------------------ pictures
    def _log_pictures(self, batch: dict) -> None:
        writer = self.tb()
        if writer is None:
            return
        size = float(self.net.volume_size)
        res, half = 64, size / 2
        g = (torch.arange(res, dtype=torch.float32) + 0.5) / res * size - half
        y, z = torch.meshgrid(g.flip(0), g, indexing="ij")  # rows top-down: +y up; columns: +z (the front)
        plane = torch.stack([torch.zeros_like(y), y, z], -1).reshape(-1, 3).to(self.device)
        tsdf, weight = batch["tsdf"][0].float(), batch["weight"][0].float()
        t, w = tsdf_sample(tsdf, weight, plane, size)
        with torch.no_grad():
            pred = torch.sigmoid(self.decode_one(batch, 0, plane)).float()
        seed = int(batch["shape_seed"][0])  # -1: a real model (a cache of `shapes`), no procedural truth: blank
        true = make_chair(seed).occupancy(plane.double().cpu()).float() if seed >= 0 else torch.zeros(len(plane))
        w_max = float(getattr(self.net, "weight_max", 10.0))
        slices = torch.stack([(t.cpu() + 1) / 2, (w.cpu() / w_max).clamp(0, 1), pred.cpu(), true]).reshape(4, res, res)
        writer.add_image("val/x0_tsdf_weight_pred_true", make_grid_image(slices, 0.0, 1.0), self.global_step)
        with torch.no_grad():
            mesh = occupancy_mesh(lambda p: self.decode_one(batch, 0, p), size, resolution=48, device=self.device)
        if len(mesh.faces):
            writer.add_mesh(
                "val/mesh",
                vertices=torch.as_tensor(np.asarray(mesh.vertices), dtype=torch.float32)[None],
                faces=torch.as_tensor(np.asarray(mesh.faces), dtype=torch.int32)[None],
                global_step=self.global_step,
            )


class CompletionModule(LatentTable, _OccupancyModule):
    r"""Training of :class:`~objmap.networks.completion.CompletionNet` with its latent table.

    Args:
        net: the completion network.
        optimizer: partial optimizer, called with two parameter groups (network, codes) whose ``lr`` are set.
        scheduler, scheduler_interval: see :class:`~objmap.training.base.NetModule`.
        n_shapes: size of the latent table (``None``: the data module's ``n_shapes`` at setup).
        lr_net, lr_codes: learning rates of the network and of the codes.
        code_reg: :math:`\lambda` of the code regulariser :math:`\lambda \frac1B \sum_b \lVert z_b \rVert^2`.
        code_init_std: standard deviation of the initial codes.
        latent_dropout: fraction of the training items whose code is replaced by zero (the test-time start).
    """

    net_name = "completion"

    def __init__(
        self,
        net: nn.Module,
        optimizer: Callable | None = None,
        scheduler: Callable | None = None,
        scheduler_interval: str = "epoch",
        n_shapes: int | None = None,
        lr_net: float = 1e-3,
        lr_codes: float = 1e-3,
        code_reg: float = 1e-4,
        code_init_std: float = 0.01,
        latent_dropout: float = 0.5,
    ) -> None:
        super().__init__(net, optimizer, scheduler, scheduler_interval)
        self.save_hyperparameters(logger=False, ignore=["net", "optimizer", "scheduler"])
        if not 0 <= latent_dropout <= 1:
            raise ValueError(f"latent_dropout: expected a fraction in [0, 1], got {latent_dropout}")
        if code_reg < 0 or code_init_std < 0:
            raise ValueError(f"code_reg, code_init_std: expected >= 0, got {code_reg}, {code_init_std}")
        self.codes: nn.Embedding | None = None
        if n_shapes is not None:
            self._make_codes(int(n_shapes))

    def setup(self, stage: str | None = None) -> None:
        dm = self.setup_codes()
        size = getattr(dm, "volume_size", None)
        if size is not None and not math.isclose(float(size), float(self.net.volume_size), rel_tol=1e-6):
            raise ValueError(
                f"net.volume_size: the network covers a cube of {self.net.volume_size} but the cache's volumes "
                f"cover {size}; set model.net.volume_size={size}"
            )

    def parameter_groups(self):
        if self.codes is None:
            raise RuntimeError("the latent table is built at setup(); call trainer.fit or pass n_shapes")
        return [
            {"params": list(self.net.parameters()), "lr": self.hparams.lr_net, "name": "net"},
            {"params": list(self.codes.parameters()), "lr": self.hparams.lr_codes, "name": "codes"},
        ]

    def batch_codes(self, shape_index: torch.Tensor, train: bool) -> torch.Tensor:
        """The codes :math:`(B, L)` of a batch: the table's with latent dropout when training, zeros otherwise."""
        if not train:
            return torch.zeros(len(shape_index), self.net.latent_dim, device=shape_index.device)
        idx = shape_index.long()
        if int(idx.max()) >= self.codes.num_embeddings:
            raise ValueError(f"shape_index {int(idx.max())} >= n_shapes {self.codes.num_embeddings}")
        z = self.codes(idx)
        keep = torch.rand(len(idx), device=z.device) >= self.hparams.latent_dropout
        return z * keep[:, None].to(z.dtype)

    def logits(self, batch, train):
        z = self.batch_codes(batch["shape_index"], train)
        logits = self.net(batch["tsdf"], batch["weight"], batch["points"], z)
        extra = {}
        if train and self.hparams.code_reg > 0:
            extra["code_reg"] = self.hparams.code_reg * z.float().pow(2).sum(-1).mean()
        return logits, extra

    def decode_one(self, batch, i, points):
        feats = self.net.encode(batch["tsdf"][i : i + 1], batch["weight"][i : i + 1])
        return self.net.decode(feats, points[None])[0]

    def training_step(self, batch, batch_idx):
        loss = super().training_step(batch, batch_idx)
        self.log("train/code_norm", self.codes.weight.detach().norm(dim=-1).mean(), batch_size=len(batch["occ"]))
        return loss


class ConvONetModule(_OccupancyModule):
    """Training of the ConvONet-style baseline (:class:`~objmap.networks.completion.ConvONet`) on the partial
    point clouds of the same ``completion`` items, with the same loss.

    Args:
        net: the baseline network.
        optimizer: partial optimizer called with one parameter group whose ``lr`` is set.
        scheduler, scheduler_interval: see :class:`~objmap.training.base.NetModule`.
        lr_net: learning rate.
    """

    net_name = "conet"

    def __init__(
        self,
        net: nn.Module,
        optimizer: Callable | None = None,
        scheduler: Callable | None = None,
        scheduler_interval: str = "epoch",
        lr_net: float = 1e-3,
    ) -> None:
        super().__init__(net, optimizer, scheduler, scheduler_interval)
        self.save_hyperparameters(logger=False, ignore=["net", "optimizer", "scheduler"])

    def setup(self, stage: str | None = None) -> None:
        dm = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        size = getattr(dm, "volume_size", None)
        if size is not None and not math.isclose(float(size), float(self.net.volume_size), rel_tol=1e-6):
            raise ValueError(
                f"net.volume_size: the network covers a cube of {self.net.volume_size} but the cache's clouds "
                f"are normalised to a cube of {size}; set model.net.volume_size={size}"
            )

    def parameter_groups(self):
        return [{"params": list(self.net.parameters()), "lr": self.hparams.lr_net, "name": "net"}]

    def logits(self, batch, train):
        return self.net(batch["cloud"], batch["cloud_valid"], batch["points"]), {}

    def decode_one(self, batch, i, points):
        volume = self.net.encode(batch["cloud"][i : i + 1], batch["cloud_valid"][i : i + 1])
        return self.net.decode(volume, points[None])[0]
