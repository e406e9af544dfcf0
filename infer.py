"""Entry point: ``python infer.py [hydra overrides]`` — map an RGB-D sequence into objects.

Composes ``conf/infer.yaml``. With no arguments it maps the demo sequence of the synthetic world (built once
into the cache) with the shipped networks, by default ``profile=clean64`` (``conf/profile/``: 64³ object volumes
and the licence-clean 64³ F1; ``profile=proc32``: the 32³ F1 of before); ``data.root=DIR`` maps any folder in
the TUM layout. Outputs go to the Hydra run directory (``hydra.run.dir=DIR`` moves it): ``camera.txt``,
``objects/<id>/``, ``metrics.json`` (with ground truth), ``timing.json``, ``summary.png``, TensorBoard events.
See :mod:`objmap.pipeline.run`.
The foundation's analytic fusion demo is ``python examples/analytic_demo/run.py``. A bad input or setting
ends it with one line, ``infer.py: error: ...`` (:mod:`objmap.cli`; ``OBJMAP_DEBUG=1`` for the traceback).
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from objmap.cli import guard, run_main

log = logging.getLogger("objmap.infer")


def run(cfg: DictConfig, out: Path) -> dict:
    """Map the sequence ``cfg`` names and write the outputs into ``out``; returns the metrics."""
    from objmap.pipeline.run import run_sequence

    return run_sequence(cfg, Path(out))


@hydra.main(config_path="conf", config_name="infer", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    return guard("infer.py", run, cfg, Path(HydraConfig.get().runtime.output_dir))


if __name__ == "__main__":
    sys.exit(run_main("infer.py", main))
