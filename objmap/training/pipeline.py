r"""End-to-end training of the object branch (``python train.py task=pipeline``).

The networks :math:`F_n` and :math:`F_1` are trained offline on their own caches: :math:`F_1` on volumes fused
once with the true poses. In the mapper they meet volumes fused over many frames with *estimated* poses. This
task trains them through the mapper's own stages, on snippets of 1-``frames`` frames of a moving chair seen by a
moving camera with depth noise (the ``pipeline`` cache of :mod:`objmap.data.prepare`). Per snippet, per frame:

1. back-projection (:class:`~objmap.geometry.camera.BackProject`) of the chair's mask;
2. initialisation (:class:`~objmap.networks.nocs.NocsInit`: :math:`F_n` and the weighted Umeyama Sim(3)),
   giving :math:`P_{init}` (camera to canonical);
3. the coarse Gauss–Newton solve with :math:`F_0` (:meth:`objmap.tracking.objects.ObjectEstimator.coarse`, 7
   dof, no gradient through the solver): its correction enters as :math:`P = \exp(\delta) P_{init}` with
   :math:`\exp(\delta) = P_{coarse} P_{init}^{-1}` detached, so the pose has the solver's value and its gradient
   still reaches :math:`F_n` through Umeyama;
4. fusion of the frame into the snippet's canonical volume with that estimated pose
   (:class:`~objmap.fusion.TSDFFusion`, differentiable in the pose and the depth).

Then :math:`F_1` completes the volume, and the losses are

- ``occ``: binary cross-entropy of :math:`F_1`'s occupancy (code :math:`z_1 = 0`, where the mapper starts)
  against the true occupancy of the shape's query points, expressed in the *estimated* canonical frame (the
  first fused frame's: :math:`P_0 P_{0,true}^{-1}` maps true canonical points there), so that :math:`F_1`
  learns the shape where the mapper will ask for it;
- ``render``: :class:`~objmap.rendering.loss.RenderLoss` of the depth that
  :class:`~objmap.rendering.raymarch.RayMarcher` renders from :math:`F_1`'s occupancy along sampled rays of
  the mask, against the observed depth (each frame's rays through that frame's estimated pose);
- ``nocs``: :math:`F_n`'s correspondence loss (smooth L1 against the true canonical coordinates) and its Sim(3)
  pose loss (rotation angle, translation over the true scale, log scale), as in :mod:`objmap.training.nocs`;
- ``replay`` (with ``data.replay``, weight ``lambda_replay``): the offline occupancy loss of :math:`F_1`
  (code 0) on a batch of its own offline training set (volumes fused once with the true poses, the
  ``completion`` cache of :mod:`objmap.training.completion`), drawn beside every batch of snippets, so that
  fine-tuning for the mapper's volumes does not forget the offline ones (rehearsal).

Gradients reach :math:`F_1` and, through fusion and Umeyama, :math:`F_n`; :math:`F_0` is frozen. The stages are
those of the mapper, built from the same settings (:class:`~objmap.tracking.objects.ObjectEstimatorConfig`, the
volume's resolution, size and truncation). The checkpoint holds both trained networks;
``python -m objmap.training.export net=completion`` (or ``net=nocs``) writes either as a weights file.
"""

from __future__ import annotations

import os
from dataclasses import fields
from typing import Any, Callable, Mapping

import numpy as np
import torch
import torch.nn.functional as F
from lightning.pytorch.utilities import CombinedLoader
from omegaconf import DictConfig, OmegaConf
from torch import nn
from torch.utils.data import DataLoader, RandomSampler

from objmap.data.training_sets import PipelineDataset
from objmap.fusion import TSDFFusion, tsdf_sample
from objmap.geometry.camera import BackProject, pixel_grid
from objmap.geometry.meshing import occupancy_mesh
from objmap.metrics.surface import occupancy_iou
from objmap.networks.io import load_weights, net_spec
from objmap.networks.nocs import rotation_angle
from objmap.rendering.rays import RayBundle, rays_from_pixels
from objmap.tracking.objects import ObjectEstimator, ObjectEstimatorConfig, observe, sim3_to_pose
from objmap.training.base import NetModule, make_grid_image
from objmap.training.caches import CachedDataModule, CacheSpec
from objmap.training.completion import CompletionDataModule, occupancy_bce

__all__ = ["PipelineDataModule", "PipelineModule"]


class PipelineDataModule(CachedDataModule):
    """Snippets of the ``pipeline`` caches (built in ``prepare_data`` when missing or short).

    Args:
        root: the cache root (``python -m objmap.data.prepare task=pipeline out=ROOT split=train|val``).
        split, val_split: training and validation splits (``None``: no validation).
        n_points: query points per training item.
        batch_size: snippets per batch (each runs the whole object branch: a few frames of solves).
        num_workers: DataLoader workers.
        cache_shapes, val_cache_shapes: shapes of the caches (``None``: as they are, never built).
        cache_settings: prepare settings beyond the defaults (:class:`~objmap.data.prepare.PipelineConfig`).
        build_missing, overwrite_cache: see :class:`~objmap.training.caches.CachedDataModule`.
        replay: ``None``, or the settings of a :class:`~objmap.training.completion.CompletionDataModule` (its
            ``root``, ``cache_shapes``, ``cache_settings``, ``n_points``, ``batch_size``, ``mirror_prob``,
            ``pose_jitter``, ...; no validation) whose training items come beside every batch of snippets:
            a training batch is then ``{"snippets": ..., "replay": ...}``, the replay items drawn at random
            (with replacement), as many batches as the snippets have. Its caches are built like the snippets'.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        split: str = "train",
        val_split: str | None = "val",
        n_points: int = 2048,
        batch_size: int = 2,
        num_workers: int = 0,
        cache_shapes: int | None = 100,
        val_cache_shapes: int | None = 10,
        cache_settings: Mapping[str, Any] | None = None,
        build_missing: bool = True,
        overwrite_cache: bool = False,
        replay: Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__(build_missing, overwrite_cache)
        if n_points < 1 or batch_size < 1 or num_workers < 0:
            raise ValueError(
                f"n_points, batch_size: expected >= 1 and num_workers >= 0, got {n_points}, {batch_size}, {num_workers}"
            )
        self.root, self.split, self.val_split = root, split, val_split
        self.n_points, self.batch_size, self.num_workers = int(n_points), int(batch_size), int(num_workers)
        self.train_cache = CacheSpec("pipeline", root, split, cache_shapes, cache_settings, "cache_shapes")
        self.val_cache = None
        if val_split is not None:
            self.val_cache = CacheSpec(
                "pipeline", root, val_split, val_cache_shapes, cache_settings, "val_cache_shapes"
            )
        self.train_set: PipelineDataset | None = None
        self.val_set: PipelineDataset | None = None
        self.replay: CompletionDataModule | None = None
        if replay is not None:
            if isinstance(replay, DictConfig):
                replay = OmegaConf.to_container(replay, resolve=True)
            if not isinstance(replay, Mapping) or "root" not in replay:
                raise ValueError(
                    f"replay: expected null or the settings of a completion data module with its root, got {replay!r}"
                )
            args = {"build_missing": build_missing, "overwrite_cache": overwrite_cache, **replay, "val_split": None}
            try:
                self.replay = CompletionDataModule(**args)
            except TypeError as e:
                raise ValueError(f"replay: {e}") from None

    def caches(self) -> list[CacheSpec]:
        own = [self.train_cache] + ([self.val_cache] if self.val_cache is not None else [])
        return own + (self.replay.caches() if self.replay is not None else [])

    def setup(self, stage: str | None = None) -> None:
        if self.replay is not None:
            self.replay.setup(stage)
        if self.train_set is None:
            self.train_set = PipelineDataset(self.root, self.split, self.n_points, **self.train_cache.dataset_args())
        if self.val_set is None and self.val_cache is not None:
            self.val_set = PipelineDataset(self.root, self.val_split, None, **self.val_cache.dataset_args())

    def train_dataloader(self) -> DataLoader | CombinedLoader:
        snippets = DataLoader(
            self.train_set, batch_size=self.batch_size, shuffle=True, drop_last=True, num_workers=self.num_workers,
            persistent_workers=self.num_workers > 0,
        )  # fmt: skip
        if self.replay is None:
            return snippets
        rp = self.replay
        sampler = RandomSampler(rp.train_set, replacement=True, num_samples=len(snippets) * rp.batch_size)
        replay = DataLoader(rp.train_set, batch_size=rp.batch_size, sampler=sampler, drop_last=True,
                            num_workers=rp.num_workers, persistent_workers=rp.num_workers > 0)  # fmt: skip
        return CombinedLoader({"snippets": snippets, "replay": replay}, mode="min_size")

    def val_dataloader(self) -> DataLoader:
        if self.val_set is None:
            return []
        return DataLoader(self.val_set, batch_size=1, shuffle=False, num_workers=0)


class PipelineModule(NetModule):
    r"""The object branch trained end to end (see the module docstring).

    Args:
        net: :math:`F_1`, a :class:`~objmap.networks.completion.CompletionNet` (``init_weights=shipped`` starts
            it from the shipped weights).
        nocs_weights, deepsdf_weights: :math:`F_n` and :math:`F_0` (a weights file or checkpoint; ``shipped``).
        estimator: :class:`~objmap.tracking.objects.ObjectEstimatorConfig` settings (the mapper's
            ``mapper.estimator``), e.g. ``coarse_iters``.
        truncation_voxels, interpolation, max_weight: the fusion (the mapper's volume settings; the
            resolution and size are :math:`F_1`'s). ``interpolation="edge_aware"`` (bilinear, continuous in
            the pose, except across depth edges) gives volumes like the mapper's nearest-pixel ones; plain
            ``bilinear`` interpolates depth across silhouettes and self-occlusions.
        train_nocs: train :math:`F_n` too (else it is frozen like :math:`F_0`).
        lr_net, lr_nocs: learning rates of :math:`F_1` and :math:`F_n`.
        lambda_occ, lambda_render, lambda_nocs: weights of the three losses.
        lambda_replay: weight of the offline occupancy loss on the replay batch (``data.replay``; unused
            without it).
        render_rays, render_band: rays per frame of the rendering loss, and their half interval around the
            measured depth (metres).
        corr_beta: smooth-L1 transition of :math:`F_n`'s correspondence loss (canonical units).
        min_points: frames with fewer valid mask points are skipped (no decision on missing evidence).
        optimizer, scheduler, scheduler_interval: see :class:`~objmap.training.base.NetModule`.
    """

    net_name = "completion"

    def __init__(
        self,
        net: nn.Module,
        nocs_weights: str = "shipped",
        deepsdf_weights: str = "shipped",
        estimator: Mapping[str, Any] | None = None,
        truncation_voxels: float = 1.5,
        interpolation: str = "edge_aware",
        max_weight: float = 64.0,
        train_nocs: bool = True,
        lr_net: float = 2.0e-4,
        lr_nocs: float = 1.0e-4,
        lambda_occ: float = 1.0,
        lambda_render: float = 1.0,
        lambda_nocs: float = 0.1,
        lambda_replay: float = 1.0,
        render_rays: int = 128,
        render_band: float = 0.05,
        corr_beta: float = 0.02,
        min_points: int = 50,
        optimizer: Callable | None = None,
        scheduler: Callable | None = None,
        scheduler_interval: str = "epoch",
    ) -> None:
        super().__init__(net, optimizer, scheduler, scheduler_interval)
        if isinstance(estimator, DictConfig):  # plain values in the checkpoint (weights_only loading)
            estimator = OmegaConf.to_container(estimator, resolve=True)
        self.save_hyperparameters(logger=False, ignore=["net", "optimizer", "scheduler"])
        known = {f.name for f in fields(ObjectEstimatorConfig)}
        est = dict(estimator or {})
        unknown = sorted(set(est) - known)
        if unknown:
            raise ValueError(f"estimator: unknown settings {unknown}; expected ObjectEstimatorConfig fields")
        self.nocs = load_weights(None if str(nocs_weights) == "shipped" else nocs_weights, "nocs")
        self.deepsdf = load_weights(None if str(deepsdf_weights) == "shipped" else deepsdf_weights, "deepsdf")
        self.nocs.requires_grad_(bool(train_nocs))
        self.deepsdf.requires_grad_(False)
        R, size = int(net.resolution), float(net.volume_size)
        self.fusion = TSDFFusion(truncation_voxels * size / R, size, max_weight, interpolation)
        self.backproject = BackProject()
        # the stages of the mapper's estimator (not registered: its networks are this module's)
        self.__dict__["estimator"] = ObjectEstimator(self.nocs, self.deepsdf, self.net, ObjectEstimatorConfig(**est))
        self._val: dict[str, list] = {}

    def train(self, mode: bool = True):
        super().train(mode)
        self.deepsdf.eval()  # frozen: the coarse solve sees the F0 the mapper sees
        if not self.hparams.train_nocs:
            self.nocs.eval()
        return self

    def parameter_groups(self):
        groups = [{"params": list(self.net.parameters()), "lr": self.hparams.lr_net}]
        if self.hparams.train_nocs:
            groups.append({"params": list(self.nocs.parameters()), "lr": self.hparams.lr_nocs})
        return groups

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        super().on_save_checkpoint(checkpoint)
        # the second trained network, for `python -m objmap.training.export net=nocs`
        checkpoint["objmap"]["parts"] = {"nocs": {"prefix": "nocs.", **net_spec(self.nocs)}}

    # ------------------------------------------------------------------ the object branch on one snippet
    def snippet(self, item: dict[str, torch.Tensor], seed: int = 0) -> dict[str, Any] | None:
        """Run the object branch on one snippet; the loss terms and diagnostics, ``None`` if no frame was usable."""
        hp, est = self.hparams, self.estimator
        K = item["K"].double()
        R, dt, dev = int(self.net.resolution), torch.float32, self.device
        tsdf = torch.ones(R, R, R, dtype=dt, device=dev)
        weight = torch.zeros(R, R, R, dtype=dt, device=dev)
        g = torch.Generator().manual_seed(int(seed))
        frames, corr, pose, rot_init, rot_coarse = [], [], [], [], []
        for k in range(int(item["n_frames"])):
            depth, mask, P_true = item["depth"][k], item["mask"][k], item["cam_to_vol"][k].double()
            pts, valid = self.backproject(depth.double(), K)
            x = pts[mask & valid]
            if len(x) < max(hp.min_points, est.cfg.min_points):
                continue
            x = x[torch.randperm(len(x), generator=g)[: est.cfg.init_points].to(x.device)]
            init = est.init(x.float()[None])
            T_true, s_true = sim3_to_pose(P_true)
            R_true, t_true = T_true[:3, :3], T_true[:3, 3]
            v_true = (x @ P_true[:3, :3].T + P_true[:3, 3]).to(init.v.dtype)
            corr.append(F.smooth_l1_loss(init.v[0], v_true, beta=hp.corr_beta, reduction="none").sum(-1).mean())
            rot = rotation_angle(init.R[0].double(), R_true)
            trans = (init.t[0].double() - t_true).norm() / s_true
            pose.append(rot + trans + (init.s[0].double().clamp_min(1e-6).log() - s_true.log()).abs())
            A = torch.eye(4, dtype=torch.float64, device=dev)
            A = torch.cat([torch.cat([init.s[0].double() * init.R[0].double(), init.t[0].double()[:, None]], 1), A[3:]])
            P_init = torch.linalg.inv(A)  # out of place (pose_to_sim3 writes in place): F_n's gradient flows through
            with torch.no_grad():
                obs = observe(depth, K, mask, est.cfg, P_init.detach(), seed=int(seed) * 97 + k)
                if obs is None:
                    continue
                z0 = torch.zeros(est.z0_dim, dtype=torch.float64, device=dev)
                P_c, _, _ = est.coarse(P_init.detach(), z0, obs, pose_dof=7)
                if not bool(torch.isfinite(P_c).all()):
                    continue  # a failed solve decides nothing
                step = P_c @ torch.linalg.inv(P_init.detach())  # exp(delta), detached
            P = step @ P_init  # the solver's value, F_n's gradient through Umeyama
            tsdf, weight, _ = self.fusion(tsdf, weight, depth.to(dt), K.to(dt), P.to(dt), mask)
            rot_init.append(float(rot.detach()))
            rot_coarse.append(float(rotation_angle(sim3_to_pose(P_c)[0][:3, :3], R_true)))
            frames.append((P, P_true, obs))
        if not frames:
            return None
        features = self.net.encode(tsdf, weight)
        P0, P0_true, _ = frames[0]
        M = P0 @ torch.linalg.inv(P0_true)  # true canonical -> estimated canonical
        q = item["points"].double() @ M[:3, :3].T + M[:3, 3]
        logits = self.net.decode(features, q.to(dt)[None])[0]
        occ = item["occ"].float()
        render = [self._render_term(features, P, obs, g) for P, _, obs in frames]
        render = [r for r in render if r is not None]
        zero = logits.sum() * 0.0
        return {
            "occ": occupancy_bce(logits[None], occ[None]),
            "render": torch.stack(render).mean() if render else zero,
            "nocs": torch.stack(corr).mean() + torch.stack(pose).mean().to(logits.dtype),
            "iou": occupancy_iou((logits > 0)[None], (occ > 0.5)[None])[0],
            "frames": len(frames),
            "rot_init_deg": float(np.degrees(np.mean(rot_init))),
            "rot_coarse_deg": float(np.degrees(np.mean(rot_coarse))),
            "volume": (tsdf, weight),
            "features": features,
            "first": frames[0],
        }

    def occupancy_fn(self, features, P: torch.Tensor):
        """:math:`F_1`'s occupancy (code 0) at camera points :math:`(*, S, 3)` seen through ``P``."""

        def occ(x: torch.Tensor) -> torch.Tensor:
            v = x.to(P.dtype) @ P[:3, :3].T + P[:3, 3]
            logits = self.net.decode(features, v.reshape(1, -1, 3).to(torch.float32))[0]
            return torch.sigmoid(logits).reshape(x.shape[:-1]).to(x.dtype)

        return occ

    def _render_term(self, features, P: torch.Tensor, obs, g: torch.Generator) -> torch.Tensor | None:
        """The rendering loss of one frame: rays of the mask (measured depth), rendered through ``P``."""
        est, band = self.estimator, float(self.hparams.render_band)
        measured = torch.isfinite(obs.ray_depth)
        dirs, target = obs.ray_dirs[measured], obs.ray_depth[measured]
        if len(dirs) == 0:
            return None
        pick = torch.randperm(len(dirs), generator=g)[: self.hparams.render_rays].to(dirs.device)
        dirs, target = dirs[pick], target[pick]
        rays = RayBundle(torch.zeros_like(dirs), dirs, (target - band).clamp_min(1e-3), target + band)
        depth = est.marcher(self.occupancy_fn(features, P), rays).depth
        return est.render_loss(depth, target)

    def _total(self, out: dict) -> torch.Tensor:
        hp = self.hparams
        render, nocs = out["render"].float(), out["nocs"].float()
        return hp.lambda_occ * out["occ"] + hp.lambda_render * render + hp.lambda_nocs * nocs

    def _batch(self, batch: dict, seed: int) -> tuple[list[dict], torch.Tensor]:
        items = [{k: v[b] for k, v in batch.items()} for b in range(len(batch["n_frames"]))]
        outs = [o for b, item in enumerate(items) if (o := self.snippet(item, seed * 1000 + b)) is not None]
        if not outs:  # nothing observed: a zero loss on every trained parameter (DDP needs all of them)
            return [], sum(p.sum() for p in self.parameters() if p.requires_grad) * 0.0
        return outs, torch.stack([self._total(o) for o in outs]).mean()

    def setup(self, stage: str | None = None) -> None:
        dm = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        replay = getattr(dm, "replay", None)
        if replay is not None and replay.train_parts:  # the data module's setup runs first
            cfg = replay.train_parts[0].manifest["config"]
            R, size = int(cfg["resolution"]), float(cfg["volume_size"])
            if R != int(self.net.resolution) or not np.isclose(size, float(self.net.volume_size)):
                raise ValueError(
                    f"data.replay: its volumes are {R}^3 over a cube of {size} but F1 reads {self.net.resolution}^3 "
                    f"over {self.net.volume_size}; give a replay cache of F1's resolution and cube"
                )

    def replay_loss(self, batch: dict) -> torch.Tensor:
        """The offline occupancy loss of :math:`F_1` (code 0, as in the snippets) on a replay batch."""
        logits = self.net(batch["tsdf"], batch["weight"], batch["points"])
        return occupancy_bce(logits, batch["occ"])

    def training_step(self, batch, batch_idx):
        replay = None
        if "snippets" in batch:  # data.replay: a batch of snippets and one of offline items
            batch, replay = batch["snippets"], batch["replay"]
        outs, loss = self._batch(batch, self.global_step)
        bs = len(batch["n_frames"])
        if replay is not None:
            r = self.replay_loss(replay)
            self.log("train/replay", r.detach(), batch_size=len(replay["occ"]))
            loss = loss + self.hparams.lambda_replay * r
        self.log("train/loss", loss, prog_bar=True, batch_size=bs)
        for key in ("occ", "render", "nocs"):
            if outs:
                self.log(f"train/{key}", torch.stack([o[key].detach().float() for o in outs]).mean(), batch_size=bs)
        if outs:
            self.log("train/iou", float(np.mean([float(o["iou"]) for o in outs])), batch_size=bs)
            self.log("train/frames", float(np.mean([o["frames"] for o in outs])), batch_size=bs)
        return loss

    def on_validation_epoch_start(self) -> None:
        self._val = {k: [] for k in ("iou", "occ", "render", "rot_init_deg", "rot_coarse_deg")}

    def validation_step(self, batch, batch_idx):
        outs, loss = self._batch(batch, 10_000 + batch_idx)
        for o in outs:
            for k in self._val:
                self._val[k].append(float(o[k]))
        self.log("val/loss", loss, batch_size=len(batch["n_frames"]))
        if batch_idx == 0 and outs and not self.trainer.sanity_checking:
            self._log_pictures(batch, outs[0])

    def on_validation_epoch_end(self) -> None:
        if not self._val.get("iou"):
            return
        self.log("val/iou", float(np.mean(self._val["iou"])), prog_bar=True, sync_dist=True)
        for k in ("occ", "render", "rot_init_deg", "rot_coarse_deg"):
            self.log(f"val/{k}", float(np.mean(self._val[k])), sync_dist=True)

    def _log_pictures(self, batch: dict, out: dict) -> None:
        """A slice of the fused volume (tsdf, weight, prediction), the first frame's rendered against its
        observed depth, and the completed mesh."""
        writer = self.tb()
        if writer is None:
            return
        size, res = float(self.net.volume_size), 64
        half = size / 2
        grid = (torch.arange(res, dtype=torch.float32) + 0.5) / res * size - half
        y, z = torch.meshgrid(grid.flip(0), grid, indexing="ij")
        plane = torch.stack([torch.zeros_like(y), y, z], -1).reshape(-1, 3).to(self.device)
        tsdf, weight = out["volume"]
        with torch.no_grad():
            t, w = tsdf_sample(tsdf.detach(), weight.detach(), plane, size)
            pred = torch.sigmoid(self.net.decode(out["features"], plane[None])[0])
            w_max = float(getattr(self.net, "weight_max", 10.0))
            slices = torch.stack([(t + 1) / 2, (w / w_max).clamp(0, 1), pred]).reshape(3, res, res)
            writer.add_image("val/x0_tsdf_weight_pred", make_grid_image(slices, 0.0, 1.0), self.global_step)
            P, _, _ = out["first"]
            depth, K = batch["depth"][0][0], batch["K"][0].double()
            H, W = depth.shape
            grid = pixel_grid(H, W, dtype=torch.float64)[::2, ::2]
            obs = depth[::2, ::2].reshape(-1).double()
            pixels = grid.reshape(-1, 2)
            rays = rays_from_pixels(pixels, K, near=0.1, far=float(obs.max()) + 0.5)
            rays = RayBundle(*(r.to(self.device) for r in rays))
            far = rays.far
            rendered = self.estimator.marcher(self.occupancy_fn(out["features"], P), rays).depth
            hi = float(far[0])
            img = torch.stack([obs, torch.where(rendered < hi - 1e-3, rendered, 0.0)]).reshape(2, *grid.shape[:2])
            writer.add_image("val/depth_observed_rendered", make_grid_image(img.float(), 0.0, hi), self.global_step)
            mesh = occupancy_mesh(lambda p: self.net.decode(out["features"], p[None])[0], size, resolution=48,
                                  device=self.device)  # fmt: skip
        if len(mesh.faces):
            writer.add_mesh(
                "val/mesh",
                vertices=torch.as_tensor(np.asarray(mesh.vertices), dtype=torch.float32)[None],
                faces=torch.as_tensor(np.asarray(mesh.faces), dtype=torch.int32)[None],
                global_step=self.global_step,
            )
