"""Entry point: ``python train.py task=NAME [hydra overrides]``.

Composes ``conf/train.yaml``, instantiates the task's data module, model, trainer and logger, and fits;
``ckpt_path=...`` resumes. TensorBoard: ``tensorboard --logdir outputs/train``.
"""

from __future__ import annotations

import logging

import hydra
import lightning as L
from hydra.utils import instantiate
from omegaconf import DictConfig

log = logging.getLogger("objmap.train")


def train(cfg: DictConfig) -> dict:
    """Fit the task that ``cfg`` describes; returns the final logged metrics."""
    L.seed_everything(cfg.seed, workers=True)
    datamodule = instantiate(cfg.data)
    model = instantiate(cfg.model)
    logger = instantiate(cfg.logger) if cfg.get("logger") else None
    callbacks = [L.pytorch.callbacks.ModelCheckpoint(dirpath=f"{cfg.run_dir}/checkpoints", save_last=True)]
    trainer = instantiate(cfg.trainer, logger=logger, callbacks=callbacks)
    trainer.fit(model, datamodule=datamodule, ckpt_path=cfg.ckpt_path)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
    log.info("final metrics: %s", metrics)
    return metrics


@hydra.main(config_path="conf", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    return train(cfg)


if __name__ == "__main__":
    main()
