"""Entry point: ``python train.py task=NAME [hydra overrides]``.

Tasks (``conf/task/*.yaml``): ``deepsdf`` (F0), ``nocs`` (F_n), ``completion`` (F1), ``conet`` (the
ConvONet-style baseline), ``render_fit`` (the foundation's rendering-loss demo). Composes ``conf/train.yaml``,
instantiates the task's data module, model, callbacks, trainer and logger, and fits; ``ckpt_path=...``
resumes (``<run_dir>/checkpoints/last.ckpt`` is written every epoch). Several devices or machines go
through Lightning's strategies: ``trainer.strategy=ddp trainer.devices=N trainer.num_nodes=M``.
TensorBoard: ``tensorboard --logdir outputs/train``.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import hydra
import lightning as L
from hydra.utils import instantiate
from omegaconf import DictConfig

log = logging.getLogger("objmap.train")
CONF = Path(__file__).resolve().parent / "conf"


def available(group: str) -> list[str]:
    """The options of a config group (``conf/<group>/*.yaml``)."""
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


def check_choices(argv: list[str]) -> None:
    """Fail early, with the list of options, on an unknown ``task=`` or ``experiment=``."""
    for arg in argv:
        key, _, value = arg.partition("=")
        key = key.lstrip("+~")
        if key in ("task", "experiment") and value and value != "null" and value not in available(key):
            raise SystemExit(f"train.py: unknown {key} {value!r}; expected one of: {', '.join(available(key))}")


def _save_config(cfg: DictConfig) -> None:
    """Write the resolved config to ``<run_dir>/config.yaml`` (the model card of an export reads it)."""
    from omegaconf import OmegaConf

    try:
        run_dir = Path(cfg.run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        OmegaConf.save(cfg, run_dir / "config.yaml", resolve=True)
    except Exception as e:  # an unresolvable interpolation must not stop training
        log.warning("could not save the run config: %s", e)


def train(cfg: DictConfig) -> dict:
    """Fit the task that ``cfg`` describes; returns the final logged metrics."""
    if cfg.get("data") is None or cfg.get("model") is None:
        raise ValueError(f"the config has no data or model; choose a task (task=one of {', '.join(available('task'))})")
    if cfg.ckpt_path is not None and not Path(cfg.ckpt_path).is_file():
        raise FileNotFoundError(f"ckpt_path: no checkpoint at {cfg.ckpt_path}")
    L.seed_everything(cfg.seed, workers=True)
    _save_config(cfg)
    datamodule = instantiate(cfg.data)
    model = instantiate(cfg.model)
    logger = instantiate(cfg.logger) if cfg.get("logger") else None
    callbacks = [instantiate(c) for c in (cfg.get("callbacks") or {}).values()]
    if logger is None:
        callbacks = [c for c in callbacks if not isinstance(c, L.pytorch.callbacks.LearningRateMonitor)]
    trainer = instantiate(cfg.trainer, logger=logger, callbacks=callbacks)
    trainer.fit(model, datamodule=datamodule, ckpt_path=cfg.ckpt_path)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
    log.info("final metrics: %s", metrics)
    return metrics


@hydra.main(config_path="conf", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    return train(cfg)


if __name__ == "__main__":
    check_choices(sys.argv[1:])
    main()
