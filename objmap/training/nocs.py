r"""Training :math:`F_n` end to end through weighted Umeyama (the paper's Training Setup).

Per batch of partial point clouds (the ``nocs`` cache: back-projected chair views with 10% injected outliers):

1. augmentation: a random rotation about the camera's optical axis, applied to the points and to the
   ground-truth pose together (:math:`x' = R_z x`, :math:`R' = R_z R`, :math:`t' = R_z t`), and a random
   subset of the points (a random count per batch, so the net sees several densities);
2. :math:`F_n` gives :math:`v, w` per point; weighted Umeyama solves :math:`x_{cam} \approx s R v + t`
   (:func:`~objmap.networks.nocs.pose_from_correspondences`, in float64);
3. the Sim(3) loss against the augmented ground truth: geodesic rotation angle (radians, the numerically safe
   ``atan2`` form), :math:`\|t - t_{gt}\| / s_{gt}` (a fraction of the object's size) and
   :math:`|\log s - \log s_{gt}|`; plus a smooth-L1 correspondence loss of ``v`` against ``canonical`` over
   every valid point, or (``corr_outliers=False``) over the object's own points only.

``w`` is never supervised: it is to learn to down-weight outliers from the pose loss alone (validation reports how
well it separates them). It does not, here: with ``corr_outliers=True`` (the default, the shipped weights) the
injected outliers get a correspondence target too (the inverse ground-truth Sim(3) of their position), so they are
consistent with the pose and the pose loss has no reason to down-weight them (AUROC of ``w`` for inlier vs outlier
0.27: ``w`` grows with the distance from the cloud's centre, where outliers lie). With ``corr_outliers=False`` an
outlier's ``v`` is left to the pose loss (``is_outlier`` selects the points that have a canonical target; it never
enters ``w``), but measured after the same 3000 steps nothing changed: AUROC 0.272, median rotation 6.00 deg,
translation 2.41%, scale 1.85% at 10% outliers (against 6.13 deg, 2.39%, 2.03%): the net still predicts consistent
coordinates for the outliers from the whole cloud, so they help the solve rather than hurt it. The pose loss is
switched on after ``pose_warmup_start`` steps and ramped up linearly over ``pose_warmup_steps`` (the SVD's
gradients are unreliable while ``v`` is still random); degenerate Umeyama problems are masked out of it; gradient
clipping comes from the trainer (``trainer.gradient_clip_val``).

Validation logs ``val/loss`` and its terms, ``val/rot_median_deg``, ``val/trans_median`` (fraction of the
object's size), ``val/scale_median`` (:math:`|s/s_{gt} - 1|`), ``val/success_10deg_5cm``, the same with the
outliers removed (suffix ``_0pct``), the mean ``w`` of inliers and of outliers, and TensorBoard histograms of
the pose errors.

``python train.py task=nocs`` trains it (``experiment=nocs_ship`` for the shipped weights).
"""

from __future__ import annotations

import math
import os
from typing import Any, Callable, Mapping, Sequence

import torch
from torch import nn
from torch.utils.data import ConcatDataset, DataLoader, Dataset

from objmap.data.training_sets import NocsDataset
from objmap.networks.nocs import NocsInit, pose_errors, pose_from_correspondences, rotation_angle
from objmap.training.base import NetModule
from objmap.training.caches import CachedDataModule, CacheSpec, extra_spec

__all__ = ["InMemoryNocs", "NocsDataModule", "NocsModule", "nocs_losses", "augment_batch"]

_KEYS = ("points", "canonical", "valid", "is_outlier", "R", "t", "s")


class InMemoryNocs(Dataset):
    """A :class:`~objmap.data.training_sets.NocsDataset` read once into stacked tensors (~27 KB a sample)."""

    def __init__(self, dataset: Dataset):
        items = [dataset[i] for i in range(len(dataset))]
        if not items:
            raise ValueError("dataset: expected at least one sample")
        self.data = {k: torch.stack([it[k] for it in items]) for k in _KEYS}

    def __len__(self) -> int:
        return len(self.data["points"])

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {k: v[i] for k, v in self.data.items()}


class NocsDataModule(CachedDataModule):
    """Batches of the ``nocs`` caches under ``root`` (``python -m objmap.data.prepare task=nocs out=ROOT``).

    ``prepare_data`` builds the caches when they are missing or short (:mod:`objmap.training.caches`).

    Args:
        root: the cache root.
        train_split, val_split: the splits to fit on and to validate on.
        batch_size: clouds per batch.
        num_workers: DataLoader workers.
        in_memory: read each split once into memory (~27 KB a sample) instead of per item.
        extra_train_roots: further caches whose ``train_split`` is trained on too, e.g. a cache made with
            other outlier settings (``outlier_fraction=0 seed=1``) so the net does not come to rely on the
            outliers of the main cache being there. Each is a root (the cache used as it is) or a mapping
            ``{root: ..., cache_shapes: N, cache_settings: {...}}`` (built when missing, like the main cache, with
            the main cache's ``cache_settings`` and its own on top).
        cache_shapes: shapes of the training cache, the first of the split (the prepare command's ``limit``;
            ``None``: the cache as it is, never built).
        val_cache_shapes: shapes of the validation cache (``None``: as it is).
        cache_settings: prepare settings of both caches beyond the defaults
            (:class:`~objmap.data.prepare.NocsConfig`, e.g. ``{"outlier_fraction": 0.2}``).
        build_missing, overwrite_cache: see :class:`~objmap.training.caches.CachedDataModule`.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        train_split: str = "train",
        val_split: str = "val",
        batch_size: int = 16,
        num_workers: int = 0,
        in_memory: bool = True,
        extra_train_roots: Sequence[str | os.PathLike | Mapping[str, Any]] = (),
        cache_shapes: int | None = None,
        val_cache_shapes: int | None = None,
        cache_settings: Mapping[str, Any] | None = None,
        build_missing: bool = True,
        overwrite_cache: bool = False,
    ) -> None:
        super().__init__(build_missing, overwrite_cache)
        if batch_size < 1:
            raise ValueError(f"batch_size: expected >= 1, got {batch_size}")
        self.root, self.train_split, self.val_split = root, train_split, val_split
        self.batch_size, self.num_workers, self.in_memory = int(batch_size), int(num_workers), bool(in_memory)
        self.train_caches = [CacheSpec("nocs", root, train_split, cache_shapes, cache_settings, "cache_shapes")]
        self.train_caches += [
            extra_spec(e, "nocs", train_split, i, cache_settings) for i, e in enumerate(extra_train_roots or ())
        ]
        self.extra_train_roots = [spec.root for spec in self.train_caches[1:]]
        self.val_cache = CacheSpec("nocs", root, val_split, val_cache_shapes, cache_settings, "val_cache_shapes")
        self.train_set = self.val_set = None

    def caches(self) -> list[CacheSpec]:
        return [*self.train_caches, self.val_cache]

    def _load(self, spec: CacheSpec) -> Dataset:
        ds = NocsDataset(spec.root, spec.split, **spec.dataset_args())
        return InMemoryNocs(ds) if self.in_memory else ds

    def setup(self, stage: str | None = None) -> None:
        if stage in (None, "fit") and self.train_set is None:
            parts = [self._load(spec) for spec in self.train_caches]
            self.train_set = parts[0] if len(parts) == 1 else ConcatDataset(parts)
        if stage in (None, "fit", "validate") and self.val_set is None:
            self.val_set = self._load(self.val_cache)

    def train_dataloader(self) -> DataLoader:
        return DataLoader(self.train_set, batch_size=self.batch_size, shuffle=True, drop_last=True,
                          num_workers=self.num_workers, persistent_workers=self.num_workers > 0)

    def val_dataloader(self) -> DataLoader:
        return DataLoader(self.val_set, batch_size=self.batch_size, num_workers=self.num_workers)


def _rot_z(angle: torch.Tensor) -> torch.Tensor:
    c, s = angle.cos(), angle.sin()
    o, i = torch.zeros_like(c), torch.ones_like(c)
    return torch.stack([c, -s, o, s, c, o, o, o, i], -1).reshape(*angle.shape, 3, 3)


def augment_batch(
    batch: dict[str, torch.Tensor], roll_deg: float, n_points: int | None, generator: torch.Generator | None = None
) -> dict[str, torch.Tensor]:
    r"""Random roll about the optical axis (points and pose together) and a random subset of the points.

    Args:
        batch: ``points`` :math:`(B, N, 3)`, ``canonical``, ``valid``, ``R``, ``t``, ``s`` (and optionally
            ``is_outlier``), with :math:`x_{cam} = s R x_{can} + t`.
        roll_deg: roll angles are uniform in :math:`[-roll, roll]` degrees (0: none).
        n_points: keep this many points per cloud, real ones first in random order (``None``: all).
        generator: random source (default: torch's global one).

    Returns:
        A new batch; the relation :math:`x_{cam} = s R x_{can} + t` holds for it as for the input.
    """
    out = dict(batch)
    pts = batch["points"]
    B, N, _ = pts.shape
    dev = pts.device
    if roll_deg > 0:
        ang = (torch.rand(B, generator=generator, device="cpu").to(dev) * 2 - 1) * math.radians(roll_deg)
        Rz = _rot_z(ang).to(pts.dtype)
        out["points"] = pts @ Rz.transpose(1, 2)
        out["R"] = Rz @ batch["R"]
        out["t"] = (Rz @ batch["t"][..., None])[..., 0]
    if n_points is not None and n_points < N:
        score = torch.rand(B, N, generator=generator, device="cpu").to(dev) + 2.0 * batch["valid"].to(pts.dtype)
        idx = score.topk(int(n_points), dim=1).indices
        for k in ("points", "canonical", "valid", "is_outlier"):
            if k in out:
                x = out[k]
                ix = idx[..., None].expand(-1, -1, 3) if x.dim() == 3 else idx
                out[k] = torch.gather(x, 1, ix)
    return out


def nocs_losses(
    v: torch.Tensor,
    w: torch.Tensor,
    batch: dict[str, torch.Tensor],
    corr_beta: float = 0.02,
    corr_outliers: bool = True,
    pose: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
) -> dict[str, torch.Tensor]:
    r"""Correspondence and Sim(3) pose losses of one batch of network outputs.

    Args:
        v: :math:`(B, N, 3)` predicted canonical coordinates; w: :math:`(B, N)` confidences.
        batch: ``points``, ``canonical``, ``valid``, ``R``, ``t``, ``s`` (ground truth
            :math:`x_{cam} = s R x_{can} + t`).
        corr_beta: transition of the smooth-L1 correspondence loss (canonical units).
        corr_outliers: also apply the correspondence loss to the points ``batch["is_outlier"]`` marks.
        pose: ``(s, R, t, ok)`` already solved from ``v, w`` (by :class:`~objmap.networks.nocs.NocsInit`);
            ``None`` solves it here.

    Returns:
        dict of scalars ``corr``, ``rot`` (radians), ``trans`` (fraction of :math:`s_{gt}`), ``scale``
        (:math:`|\log s/s_{gt}|`), ``pose_valid`` (fraction of non-degenerate problems), and per-sample
        ``errors`` (:func:`~objmap.networks.nocs.pose_errors`, detached) with the estimate ``ok`` mask.
    """
    valid = batch["valid"]
    if not corr_outliers and "is_outlier" in batch:
        valid = valid & ~batch["is_outlier"]
    m = valid.to(v.dtype)
    target = batch["canonical"].to(v.dtype)
    per_point = nn.functional.smooth_l1_loss(v, target, beta=corr_beta, reduction="none").sum(-1)
    corr = ((per_point * m).sum(1) / m.sum(1).clamp_min(1.0)).mean()
    s, R, t, ok = pose_from_correspondences(v, batch["points"], w) if pose is None else pose
    s_gt, R_gt, t_gt = batch["s"].to(s.dtype), batch["R"].to(R.dtype), batch["t"].to(t.dtype)
    okf = ok.to(v.dtype)
    n_ok = okf.sum().clamp_min(1.0)
    rot = rotation_angle(R, R_gt)
    trans = (((t - t_gt) ** 2).sum(-1) + 1e-12).sqrt() / s_gt
    scale = (s.clamp_min(1e-6).log() - s_gt.log()).abs()
    with torch.no_grad():
        errors = {k: e.detach() for k, e in pose_errors(s, R, t, s_gt, R_gt, t_gt).items()}
        errors["ok"] = ok
    return {
        "corr": corr,
        "rot": (rot * okf).sum() / n_ok,
        "trans": (trans * okf).sum() / n_ok,
        "scale": (scale * okf).sum() / n_ok,
        "pose_valid": okf.mean(),
        "errors": errors,
    }


class NocsModule(NetModule):
    r"""Lightning module of :math:`F_n` (see the module docstring for the loss).

    Args:
        net: the :class:`~objmap.networks.nocs.NocsNet` (``forward(points, valid) -> (v, w)``).
        optimizer, scheduler, scheduler_interval: see :class:`~objmap.training.base.NetModule`.
        lambda_corr: weight of the correspondence loss.
        lambda_pose: weight of the pose loss after the warm-up; its terms are weighted by ``lambda_rot``,
            ``lambda_trans``, ``lambda_scale``.
        pose_warmup_start, pose_warmup_steps: the pose loss is off before step ``pose_warmup_start`` and
            ramps up linearly over the next ``pose_warmup_steps`` steps.
        corr_beta: smooth-L1 transition of the correspondence loss.
        corr_outliers: apply the correspondence loss to the injected outliers too (see the module docstring).
        roll_deg: augmentation: roll about the optical axis, uniform in :math:`\pm` ``roll_deg``.
        min_points, max_points: augmentation: each training batch keeps a random number of points in
            ``[min_points, max_points]`` per cloud (``null`` max: all of them).
        success_deg, success_m: thresholds of ``val/success_10deg_5cm``.
    """

    net_name = "nocs"

    def __init__(
        self,
        net: nn.Module,
        optimizer: Callable | None = None,
        scheduler: Callable | None = None,
        scheduler_interval: str = "step",
        lambda_corr: float = 1.0,
        lambda_pose: float = 1.0,
        lambda_rot: float = 1.0,
        lambda_trans: float = 1.0,
        lambda_scale: float = 1.0,
        pose_warmup_start: int = 200,
        pose_warmup_steps: int = 300,
        corr_beta: float = 0.02,
        corr_outliers: bool = True,
        roll_deg: float = 15.0,
        min_points: int = 512,
        max_points: int | None = 1024,
        success_deg: float = 10.0,
        success_m: float = 0.05,
    ) -> None:
        super().__init__(net, optimizer, scheduler, scheduler_interval)
        self.save_hyperparameters(logger=False, ignore=["net", "optimizer", "scheduler"])
        if min_points < 3 or (max_points is not None and max_points < min_points):
            raise ValueError(
                f"min_points, max_points: expected 3 <= min_points <= max_points, got {min_points}, {max_points}"
            )
        if pose_warmup_start < 0 or pose_warmup_steps < 0:
            raise ValueError("pose_warmup_start, pose_warmup_steps: expected >= 0")
        self._val_errors: list[dict[str, torch.Tensor]] = []

    def pose_weight(self, step: int | None = None) -> float:
        """The weight of the pose loss at ``step`` (default: the current global step)."""
        hp = self.hparams
        step = self.global_step if step is None else step
        if step < hp.pose_warmup_start:
            return 0.0
        ramp = 1.0 if hp.pose_warmup_steps == 0 else min(1.0, (step - hp.pose_warmup_start + 1) / hp.pose_warmup_steps)
        return hp.lambda_pose * ramp

    def _step(self, batch: dict[str, torch.Tensor], pose_weight: float) -> dict[str, torch.Tensor]:
        hp = self.hparams
        init = NocsInit(self.net)(batch["points"], batch["valid"])  # the mapper's initialisation stage
        v, w = init.v, init.w
        pose = (init.s, init.R, init.t, init.ok)
        out = nocs_losses(v, w, batch, hp.corr_beta, hp.get("corr_outliers", True), pose=pose)
        pose = hp.lambda_rot * out["rot"] + hp.lambda_trans * out["trans"] + hp.lambda_scale * out["scale"]
        out["pose"] = pose
        out["loss"] = hp.lambda_corr * out["corr"] + pose_weight * pose
        out["w"] = w
        return out

    def training_step(self, batch, batch_idx):
        hp = self.hparams
        n_max = batch["points"].shape[1] if hp.max_points is None else min(hp.max_points, batch["points"].shape[1])
        n_min = min(hp.min_points, n_max)
        n = int(torch.randint(n_min, n_max + 1, ()).item())
        batch = augment_batch(batch, hp.roll_deg, n)
        pw = self.pose_weight()
        out = self._step(batch, pw)
        bs = len(batch["points"])
        self.log_dict({f"train/{k}": out[k] for k in ("loss", "corr", "rot", "trans", "scale", "pose", "pose_valid")},
                      prog_bar=False, batch_size=bs)
        self.log("train/pose_weight", pw, batch_size=bs)
        self.log("train/rot_median_deg", out["errors"]["rot_deg"].median(), prog_bar=True, batch_size=bs)
        return out["loss"]

    def validation_step(self, batch, batch_idx):
        out = self._step(batch, self.hparams.lambda_pose)
        bs = len(batch["points"])
        self.log_dict({f"val/{k}": out[k] for k in ("loss", "corr", "rot", "trans", "scale", "pose")},
                      batch_size=bs, sync_dist=True)
        e = dict(out["errors"])
        inl = batch["valid"] & ~batch["is_outlier"]  # evaluation only
        outl = batch["valid"] & batch["is_outlier"]
        e["w_in_sum"], e["w_in_n"] = (out["w"] * inl).sum()[None], inl.sum()[None]
        e["w_out_sum"], e["w_out_n"] = (out["w"] * outl).sum()[None], outl.sum()[None]
        # the same clouds with their outliers removed (evaluation only)
        clean = {**batch, "valid": inl}
        e.update({f"{k}_0pct": x for k, x in self._step(clean, self.hparams.lambda_pose)["errors"].items()})
        self._val_errors.append({k: x.detach().cpu() for k, x in e.items()})

    def on_validation_epoch_end(self) -> None:
        if not self._val_errors:
            return
        e = {k: torch.cat([d[k] for d in self._val_errors]) for k in self._val_errors[0]}
        self._val_errors.clear()
        hp = self.hparams
        metrics = {
            "val/w_inlier": e["w_in_sum"].sum() / e["w_in_n"].sum().clamp_min(1),
            "val/w_outlier": e["w_out_sum"].sum() / e["w_out_n"].sum().clamp_min(1),
        }
        for suffix in ("", "_0pct"):
            rot, tr, tr_m, sc = (e[k + suffix] for k in ("rot_deg", "trans_rel", "trans", "scale_rel"))
            metrics.update({
                f"val/rot_median_deg{suffix}": rot.median(),
                f"val/trans_median{suffix}": tr.median(),
                f"val/scale_median{suffix}": sc.median(),
                f"val/rot_mean_deg{suffix}": rot.mean(),
                f"val/success_10deg_5cm{suffix}": ((rot < hp.success_deg) & (tr_m < hp.success_m)).float().mean(),
            })
        self.log_dict({k: float(v) for k, v in metrics.items()}, sync_dist=True)  # DDP: the mean over ranks
        writer = self.tb()
        if writer is not None and not self.trainer.sanity_checking:
            writer.add_histogram("val/rot_err_deg", e["rot_deg"], self.global_step)
            writer.add_histogram("val/trans_err_rel", e["trans_rel"], self.global_step)
            writer.add_histogram("val/scale_err_rel", e["scale_rel"], self.global_step)
            writer.add_histogram("val/rot_err_deg_0pct", e["rot_deg_0pct"], self.global_step)
