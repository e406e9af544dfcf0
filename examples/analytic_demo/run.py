"""Example: fuse an analytic scene seen from known cameras and measure the mesh against the exact surface.

``python examples/analytic_demo/run.py [hydra overrides]`` (config ``conf/analytic_demo.yaml`` beside this script,
with its ``scene`` and ``volume`` groups; e.g. ``volume=tsdf64 orbit.n_views=6 depth_noise=0.002``). Every frame is
rendered exactly from an analytic SDF (:mod:`objmap.world.analytic`), optionally corrupted with depth noise, fused
into a :class:`~objmap.fusion.TSDFVolume`, and the extracted mesh is compared with a dense marching-cubes mesh of
the same SDF (Chamfer-L1, accuracy, completeness). Outputs go to the Hydra run directory: ``mesh_tsdf.ply``,
``mesh_reference.ply``, ``metrics.json``, ``timing.json``.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import hydra
import numpy as np
import torch
import trimesh
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from tqdm import tqdm

from objmap.cli import guard, run_main
from objmap.fusion import TSDFVolume
from objmap.metrics.surface import chamfer_l1
from objmap.world.analytic import CameraSpec, OrbitSpec, orbit_poses, render_sdf_depth, sdf_to_mesh

PROG = "examples/analytic_demo/run.py"
log = logging.getLogger("objmap.analytic_demo")


@dataclass
class DemoResult:
    mesh: trimesh.Trimesh
    reference: trimesh.Trimesh
    T_world_camera: torch.Tensor
    metrics: dict
    timing: dict


def fuse_analytic_scene(
    shape,
    volume: TSDFVolume,
    camera: CameraSpec | None = None,
    orbit: OrbitSpec | None = None,
    depth_noise: float = 0.0,
    seed: int = 0,
    progress=None,
) -> DemoResult:
    """Render ``shape`` (anything with ``sdf(points)`` and ``bounds()``) from an orbit, fuse, extract, evaluate.

    Args:
        shape: the analytic scene; its frame is the volume frame.
        volume: an empty TSDF volume centred on the scene.
        camera: image size and intrinsics (default :class:`CameraSpec`).
        orbit: camera circle around the origin (default :class:`OrbitSpec`).
        depth_noise: standard deviation (metres) of Gaussian noise added to valid depth.
        seed: seed for the noise.
        progress: optional wrapper for the frame iterator (e.g. ``tqdm``).
    """
    camera = camera or CameraSpec()
    orbit = orbit or OrbitSpec()
    K = camera.K()
    poses = orbit_poses(orbit.n_views, orbit.radius, orbit.elevation_deg)
    gen = torch.Generator().manual_seed(seed)
    t_render = t_fuse = 0.0
    frames = range(len(poses)) if progress is None else progress(range(len(poses)))
    for i in frames:
        t0 = time.perf_counter()
        depth = render_sdf_depth(shape.sdf, K, poses[i], camera.height, camera.width)
        if depth_noise > 0:
            noise = depth_noise * torch.randn(depth.shape, generator=gen)
            depth = torch.where(depth > 0, (depth + noise).clamp_min(1e-3), depth)
        t1 = time.perf_counter()
        volume.integrate(depth, K, poses[i])
        t_fuse += time.perf_counter() - t1
        t_render += t1 - t0
    t0 = time.perf_counter()
    mesh = volume.extract_mesh()
    t_mesh = time.perf_counter() - t0
    lo, hi = shape.bounds()
    pad = 2 * volume.size / volume.resolution
    reference = sdf_to_mesh(shape.sdf, lo - pad, hi + pad, resolution=192)
    metrics = chamfer_l1(mesh, reference)
    metrics["voxel_size"] = volume.size / volume.resolution
    metrics["n_views"] = orbit.n_views
    metrics["n_faces"] = int(len(mesh.faces))
    n = max(len(poses), 1)
    timing = {
        "render_ms_per_frame": 1e3 * t_render / n,
        "integrate_ms_per_frame": 1e3 * t_fuse / n,
        "extract_mesh_ms": 1e3 * t_mesh,
    }
    return DemoResult(
        mesh,
        reference,
        poses,
        {k: float(v) if isinstance(v, (float, np.floating)) else v for k, v in metrics.items()},
        timing,
    )


def run(cfg, out):
    """Run the analytic fusion demo that ``cfg`` (``conf/analytic_demo.yaml``) describes; write into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    result = fuse_analytic_scene(
        instantiate(cfg.scene),
        instantiate(cfg.volume),
        camera=instantiate(cfg.camera),
        orbit=instantiate(cfg.orbit),
        depth_noise=cfg.depth_noise,
        seed=cfg.seed,
        progress=lambda it: tqdm(it, desc="fusing frames", unit="frame"),
    )
    result.mesh.export(out / "mesh_tsdf.ply")
    result.reference.export(out / "mesh_reference.ply")
    (out / "metrics.json").write_text(json.dumps(result.metrics, indent=2))
    (out / "timing.json").write_text(json.dumps(result.timing, indent=2))
    m = result.metrics
    log.info(
        "TSDF mesh vs exact surface: Chamfer-L1 %.2f mm (voxel %.1f mm); outputs in %s",
        1e3 * m["chamfer_l1"],
        1e3 * m["voxel_size"],
        out,
    )
    return m


@hydra.main(config_path="conf", config_name="analytic_demo", version_base="1.3")
def main(cfg):
    return guard(PROG, run, cfg, Path(HydraConfig.get().runtime.output_dir))


if __name__ == "__main__":
    sys.exit(run_main(PROG, main))
