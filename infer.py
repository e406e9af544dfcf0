"""Entry point: ``python infer.py [hydra overrides]``.

Composes ``conf/infer.yaml``, builds the scene and the volume it names, runs the job and writes its outputs
to the Hydra run directory (``hydra.run.dir=DIR`` moves it).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig
from tqdm import tqdm

from objmap.pipeline.analytic_demo import fuse_analytic_scene

log = logging.getLogger("objmap.infer")


def run(cfg: DictConfig, out: Path) -> dict:
    """Run the job that ``cfg`` describes, writing its outputs into ``out``; returns the metrics."""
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
    m, t = result.metrics, result.timing
    log.info(
        "TSDF mesh vs exact surface: Chamfer-L1 %.2f mm (accuracy %.2f mm, completeness %.2f mm; voxel %.1f mm)",
        1e3 * m["chamfer_l1"],
        1e3 * m["accuracy"],
        1e3 * m["completeness"],
        1e3 * m["voxel_size"],
    )
    log.info(
        "per frame: render %.0f ms, integrate %.1f ms; mesh extraction %.0f ms",
        t["render_ms_per_frame"],
        t["integrate_ms_per_frame"],
        t["extract_mesh_ms"],
    )
    log.info("outputs in %s", out)
    return m


@hydra.main(config_path="conf", config_name="infer", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    return run(cfg, Path(HydraConfig.get().runtime.output_dir))


if __name__ == "__main__":
    main()
