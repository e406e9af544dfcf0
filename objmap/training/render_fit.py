r"""Fit a coordinate SDF to depth images through the ray-marched rendering loss, under Lightning.

The foundation stages composed end to end: pixel rays (:func:`~objmap.rendering.rays_from_pixels`) clipped to
the scene box (:func:`~objmap.geometry.aabb.ray_aabb`), the network's SDF turned into occupancy
(:func:`~objmap.rendering.sdf_to_occupancy`, eq. sdf_to_occ), expected depth by ray marching
(:class:`~objmap.rendering.RayMarcher`) and the rendering loss (:class:`~objmap.rendering.RenderLoss`, eq.
render_loss), plus the SDF loss on back-projected points (eq. sdf_loss). Gradients flow from the depth maps to
the network weights; ``val/chamfer_l1`` is measured against the exact surface of the analytic scene.

``python train.py task=render_fit`` runs it.
"""

from __future__ import annotations

from typing import Callable

import lightning as L
import numpy as np
import torch
import trimesh
from torch.utils.data import DataLoader, Dataset

from objmap.geometry.aabb import ray_aabb
from objmap.geometry.camera import backproject_depth, pixel_grid
from objmap.geometry.lie import transform_points
from objmap.geometry.meshing import marching_cubes
from objmap.metrics.surface import chamfer_l1
from objmap.rendering import RayBundle, RayMarcher, RenderLoss, rays_from_pixels, render_depth, sdf_to_occupancy
from objmap.world.analytic import CameraSpec, OrbitSpec, orbit_poses, render_sdf_depth, sdf_to_mesh

__all__ = ["RayBatches", "AnalyticDepthDataModule", "RenderFitModule"]


class RayBatches(Dataset):
    """Random batches of pixel rays with their measured depth, and random surface points.

    Each item is one batch (the dataset draws it), so a DataLoader with ``batch_size=None`` yields them.
    """

    def __init__(
        self, rays: dict[str, torch.Tensor], surface: torch.Tensor, rays_per_batch: int, n_batches: int, seed: int
    ):
        self.rays, self.surface = rays, surface
        self.rays_per_batch, self.n_batches, self.seed = rays_per_batch, n_batches, seed

    def __len__(self) -> int:
        return self.n_batches

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + i)
        n = len(self.rays["depth"])
        idx = torch.randint(n, (self.rays_per_batch,), generator=g)
        sidx = torch.randint(len(self.surface), (self.rays_per_batch,), generator=g)
        batch = {k: v[idx] for k, v in self.rays.items()}
        batch["surface"] = self.surface[sidx]
        return batch


class AnalyticDepthDataModule(L.LightningDataModule):
    """Depth images of an analytic scene from an orbit of known cameras, served as ray batches.

    Only rays that cross the scene box are kept. A ray whose pixel has no depth is a free-space ray: its
    target is the box's exit depth, which is what the renderer gives a ray that never terminates.

    Args:
        shape: factory of the analytic scene (``sdf(points)``, ``bounds()``), e.g. ``toy_chair``.
        box_size: side of the cube (centred on the origin) that contains the scene.
        camera, orbit: images and views (:class:`~objmap.world.analytic.CameraSpec`,
            :class:`~objmap.world.analytic.OrbitSpec`).
        rays_per_batch, train_batches, val_batches: ray batches per step and per epoch.
        seed: seed of the batch sampling.
    """

    def __init__(
        self,
        shape: Callable,
        box_size: float = 1.2,
        camera: CameraSpec | None = None,
        orbit: OrbitSpec | None = None,
        rays_per_batch: int = 512,
        train_batches: int = 100,
        val_batches: int = 4,
        seed: int = 0,
    ) -> None:
        super().__init__()
        self.shape_factory = shape
        self.box_size = box_size
        self.camera = camera or CameraSpec()
        self.orbit = orbit or OrbitSpec()
        self.rays_per_batch, self.train_batches, self.val_batches, self.seed = (
            rays_per_batch,
            train_batches,
            val_batches,
            seed,
        )
        self.shape = None

    def setup(self, stage: str | None = None) -> None:
        if self.shape is not None:
            return
        self.shape = self.shape_factory() if callable(self.shape_factory) else self.shape_factory
        cam, K = self.camera, self.camera.K()
        poses = orbit_poses(self.orbit.n_views, self.orbit.radius, self.orbit.elevation_deg)
        pixels = pixel_grid(cam.height, cam.width).reshape(-1, 2)
        half = torch.full((3,), self.box_size / 2)
        keys = ("origins", "directions", "near", "far", "depth")
        rays: dict[str, list] = {k: [] for k in keys}
        surface, images = [], []
        for T in poses:
            depth = render_sdf_depth(self.shape.sdf, K, T, cam.height, cam.width)
            images.append(depth)
            pts, valid = backproject_depth(depth, K)
            surface.append(transform_points(T, pts[valid]))
            r = rays_from_pixels(pixels, K, T)
            near, far, hit = ray_aabb(r.origins, r.directions, -half, half)
            d = depth.reshape(-1)
            target = torch.where(d > 0, d, far)
            for k, x in zip(keys, (r.origins, r.directions, near, far, target)):
                rays[k].append(x[hit])
        self.rays = {k: torch.cat(v) for k, v in rays.items()}
        self.surface = torch.cat(surface)
        self.images, self.poses, self.K = torch.stack(images), poses, K

    def train_dataloader(self) -> DataLoader:
        ds = RayBatches(self.rays, self.surface, self.rays_per_batch, self.train_batches, self.seed)
        return DataLoader(ds, batch_size=None, shuffle=True)

    def val_dataloader(self) -> DataLoader:
        ds = RayBatches(self.rays, self.surface, self.rays_per_batch, self.val_batches, self.seed + 1)
        return DataLoader(ds, batch_size=None)


class RenderFitModule(L.LightningModule):
    """Train ``net`` (points -> SDF) with :math:`\\lambda_r E_{render} + \\lambda_s E_{SDF}`.

    Args:
        net: the SDF network, ``(*, 3) -> (*)``.
        optimizer: partial optimizer (Hydra ``_partial_: true``), called with the parameters.
        scheduler: optional partial LR scheduler.
        sigma: SDF-to-occupancy transition (eq. sdf_to_occ).
        n_samples: samples per ray.
        lambda_render, lambda_sdf: loss weights.
        mesh_resolution: marching-cubes grid for the validation mesh.
    """

    def __init__(
        self,
        net: torch.nn.Module,
        optimizer: Callable,
        scheduler: Callable | None = None,
        sigma: float = 0.02,
        n_samples: int = 48,
        lambda_render: float = 1.0,
        lambda_sdf: float = 1.0,
        mesh_resolution: int = 64,
    ) -> None:
        super().__init__()
        # Only plain values go into the checkpoint's hyperparameters (partials do not load with weights_only).
        self.save_hyperparameters(logger=False, ignore=["net", "optimizer", "scheduler"])
        self.net = net
        self.optimizer_factory, self.scheduler_factory = optimizer, scheduler
        self.marcher = RayMarcher(n_samples, stratified=True)
        self.render_loss = RenderLoss(kind="l1")

    def _losses(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        rays = RayBundle(batch["origins"], batch["directions"], batch["near"], batch["far"])
        sigma = self.hparams.sigma
        depth, _, _ = self.marcher(lambda x: sdf_to_occupancy(self.net(x), sigma), rays)
        render = self.render_loss(depth, batch["depth"])
        sdf = self.net(batch["surface"]).abs().mean()
        total = self.hparams.lambda_render * render + self.hparams.lambda_sdf * sdf
        return {"loss": total, "render": render, "sdf": sdf}

    def training_step(self, batch, batch_idx):
        losses = self._losses(batch)
        self.log_dict({f"train/{k}": v for k, v in losses.items()}, prog_bar=True, batch_size=len(batch["depth"]))
        return losses["loss"]

    def validation_step(self, batch, batch_idx):
        losses = self._losses(batch)
        self.log_dict({f"val/{k}": v for k, v in losses.items()}, batch_size=len(batch["depth"]))

    @torch.no_grad()
    def extract_mesh(self, box_size: float, resolution: int) -> trimesh.Trimesh:
        """Marching cubes of the network's SDF over the centred cube of side ``box_size``."""
        g = torch.linspace(-box_size / 2, box_size / 2, resolution, device=self.device)
        grid = torch.stack(torch.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
        sdf = torch.cat([self.net(c) for c in grid.split(2**16)]).reshape(resolution, resolution, resolution)
        step = box_size / (resolution - 1)
        return marching_cubes(sdf.cpu().numpy(), 0.0, spacing=step, origin=-box_size / 2, gradient_direction="descent")

    def on_validation_epoch_end(self) -> None:
        dm = self.trainer.datamodule
        if dm is None or self.trainer.sanity_checking:
            return
        mesh = self.extract_mesh(dm.box_size, self.hparams.mesh_resolution)
        if len(mesh.faces) == 0:
            self.log("val/chamfer_l1", float("inf"))
            return
        if not hasattr(self, "_reference"):
            lo, hi = dm.shape.bounds()
            self._reference = sdf_to_mesh(dm.shape.sdf, lo - 0.05, hi + 0.05, resolution=128)
        self.log("val/chamfer_l1", chamfer_l1(mesh, self._reference, n=20_000)["chamfer_l1"])
        self._log_pictures(dm, mesh)

    def _log_pictures(self, dm: AnalyticDepthDataModule, mesh: trimesh.Trimesh) -> None:
        writer = getattr(self.logger, "experiment", None)
        if writer is None or not hasattr(writer, "add_image"):
            return
        cam = dm.camera
        pixels = pixel_grid(cam.height, cam.width, self.device).reshape(-1, 2)
        half = torch.full((3,), dm.box_size / 2, device=self.device)
        r = rays_from_pixels(pixels, dm.K.to(self.device), dm.poses[0].to(self.device))
        near, far, _ = ray_aabb(r.origins, r.directions, -half, half)
        with torch.no_grad():
            depth = torch.cat(
                [
                    render_depth(
                        lambda x: sdf_to_occupancy(self.net(x), self.hparams.sigma),
                        RayBundle(o, d, n, f),
                        self.hparams.n_samples,
                    ).depth
                    for o, d, n, f in zip(*(t.split(8192) for t in (r.origins, r.directions, near, far)))
                ]
            ).reshape(cam.height, cam.width)
        measured = dm.images[0].to(self.device)
        pair = torch.cat([measured, depth * (measured > 0)], 1)
        scale = pair.max().clamp_min(1e-6)
        writer.add_image("val/depth_measured_vs_rendered", (pair / scale)[None], self.global_step)
        writer.add_mesh(
            "val/mesh",
            vertices=torch.as_tensor(np.asarray(mesh.vertices), dtype=torch.float32)[None],
            faces=torch.as_tensor(np.asarray(mesh.faces), dtype=torch.int32)[None],
            global_step=self.global_step,
        )

    def configure_optimizers(self):
        opt = self.optimizer_factory(params=self.parameters())
        if self.scheduler_factory is None:
            return opt
        scheduler = self.scheduler_factory(optimizer=opt)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}
