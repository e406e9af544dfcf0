"""Entry point: ``python train.py task=NAME [hydra overrides]``.

Tasks (``conf/task/*.yaml``): ``deepsdf`` (F0), ``nocs`` (F_n), ``completion`` (F1), ``conet`` (the
ConvONet-style baseline), ``render_fit`` (the foundation's rendering-loss demo). Composes ``conf/train.yaml``,
instantiates the task's data module, model, callbacks, trainer and logger, and fits; ``ckpt_path=...``
resumes (``<run_dir>/checkpoints/last.ckpt`` is written every epoch). Several devices or machines go
through Lightning's strategies: ``trainer.strategy=ddp trainer.devices=N trainer.num_nodes=M``.
TensorBoard: ``tensorboard --logdir outputs/train``. A bad input or setting ends it with one line,
``train.py: error: ...`` (:mod:`objmap.cli`; ``OBJMAP_DEBUG=1`` for the traceback).
"""

from __future__ import annotations

import logging
import re
import sys
from pathlib import Path

import hydra
from hydra.utils import instantiate
from omegaconf import DictConfig

from objmap.cli import guard, run_main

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
            raise ValueError(f"unknown {key} {value!r}; expected one of: {', '.join(available(key))}")


def _save_config(cfg: DictConfig) -> dict | None:
    """Write the resolved config to ``<run_dir>/config.yaml`` and return it as a dict (the model card of an
    export reads it; the checkpoints carry it too, so a copied checkpoint still says what data it saw)."""
    from omegaconf import OmegaConf

    try:
        resolved = OmegaConf.to_container(cfg, resolve=True)
    except Exception as e:  # an unresolvable interpolation must not stop training
        log.warning("could not resolve the run config: %s", e)
        return None
    try:
        run_dir = Path(cfg.run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        OmegaConf.save(OmegaConf.create(resolved), run_dir / "config.yaml")
    except Exception as e:
        log.warning("could not save the run config: %s", e)
    return resolved


def describe_machine() -> str:
    """The CPU (or GPU) and whether it runs bf16 natively, in a few words for the log."""
    import torch

    from objmap.runtime import describe

    d = describe("cuda" if torch.cuda.is_available() else "cpu")
    return f"{d.get('gpu', d['cpu'])}, {d['cpu_capability']}, native bf16: {d['native_bf16']}"


#: ``trainer.*`` counts: the smallest value Lightning accepts, whether ``null`` is one, what the value means.
TRAINER_COUNTS = {
    "max_epochs": (-1, True, "-1: no limit"),
    "max_steps": (-1, False, "-1: no limit"),
    "num_nodes": (1, False, "machines"),
    "log_every_n_steps": (1, False, "steps"),
    "check_val_every_n_epoch": (1, True, "epochs"),
    "accumulate_grad_batches": (1, False, "batches"),
}


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def check_trainer(trainer_cfg: DictConfig) -> None:
    """Raise ``ValueError`` naming the setting for a ``trainer.*`` value of the wrong kind, which Lightning
    would reject with a traceback (``max_steps=x``, ``devices=two``) or take and fail on later in an assertion
    (``max_epochs=zero``, ``max_epochs=1.5``)."""

    def bad(key: str, expected: str):
        return ValueError(f"trainer.{key}: expected {expected}, got {trainer_cfg.get(key)!r}")

    for key, (low, nullable, meaning) in TRAINER_COUNTS.items():
        value = trainer_cfg.get(key)
        if key not in trainer_cfg or (value is None and nullable):
            continue
        if not _is_int(value) or value < low:
            raise bad(key, f"an integer >= {low} ({meaning}){' or null' if nullable else ''}")
    for key in ("limit_train_batches", "limit_val_batches", "limit_test_batches", "limit_predict_batches"):
        value = trainer_cfg.get(key)
        if value is None:
            continue
        if not (_is_int(value) and value >= 0) and not (isinstance(value, float) and 0.0 <= value <= 1.0):
            raise bad(key, "a count of batches (an integer >= 0), a fraction in [0, 1], or null")
    value = trainer_cfg.get("gradient_clip_val")
    if value is not None and not ((_is_int(value) or isinstance(value, float)) and value >= 0):
        raise bad("gradient_clip_val", "a number >= 0 or null")
    value = trainer_cfg.get("max_time")
    if value is not None and not (isinstance(value, str) and re.fullmatch(r"\d+(:\d+){3}", value.strip())):
        raise bad("max_time", 'a duration "DD:HH:MM:SS" (e.g. "00:00:40:00") or null')
    value = trainer_cfg.get("devices", "auto")
    ok = value == "auto" or (_is_int(value) and (value >= 1 or value == -1))
    ok = ok or (isinstance(value, str) and re.fullmatch(r"\d+(,\d+)*,?", value.replace(" ", "")) is not None)
    ok = ok or (
        not isinstance(value, str)
        and hasattr(value, "__iter__")
        and len(value) > 0
        and all(_is_int(v) and v >= 0 for v in value)
    )
    if not ok:
        raise bad("devices", 'auto, a count >= 1 (-1: all), or device indices ("0,1" or [0, 1])')


def build_trainer(trainer_cfg: DictConfig, **kwargs):
    """The Lightning ``Trainer`` of ``trainer_cfg`` (its values checked by :func:`check_trainer`) with
    ``precision: auto`` resolved for this machine: ``bf16-mixed`` only where the accelerator runs bf16 natively
    (:mod:`objmap.runtime`), else ``32-true``."""
    from objmap.runtime import resolve_trainer_precision

    check_trainer(trainer_cfg)

    asked = trainer_cfg.get("precision", "32-true")
    precision = resolve_trainer_precision(asked, trainer_cfg.get("accelerator", "auto"))
    if str(asked) == "auto":
        log.info("trainer.precision=auto: %s on this machine (%s)", precision, describe_machine())
    return instantiate(trainer_cfg, precision=precision, **kwargs)


#: Network settings that :func:`init_net` lets differ from the weights' (none of the tensors' shapes depends on
#: them): the volume resolution of the completion networks.
FREE_SETTINGS = frozenset({"resolution"})

#: Settings that add layers which start as the identity (zero-initialised residuals) or inputs whose kernels
#: start at zero: weights trained without them start a network with them that computes what the weights did;
#: the new layers' tensors start as built, the new input channels' kernels at zero.
GROWN_SETTINGS = frozenset({"context_channels", "mirror_input"})


def _widen_inputs(theirs: dict, ours: dict) -> tuple[dict, list[str]]:
    """``theirs`` with every tensor that has fewer input channels (dim 1) than ``ours``'s of the same name padded
    with zeros at the end of dim 1 (new inputs are appended after the old ones); the names widened."""
    import torch

    out, widened = dict(theirs), []
    for k, v in theirs.items():
        w = ours.get(k)
        if w is not None and v.dim() > 1 and w.dim() == v.dim() and w.shape[1] > v.shape[1]:
            if w.shape[:1] + w.shape[2:] == v.shape[:1] + v.shape[2:]:
                pad = torch.zeros_like(w)
                pad[:, : v.shape[1]] = v
                out[k], widened = pad, widened + [k]
    return out, widened


def init_net(model, weights: str) -> None:
    """Start ``model.net`` from a weights file or a ``train.py`` checkpoint (``shipped``: the file shipped in
    :mod:`objmap.weights`) for fine-tuning; the latent table and the optimiser start afresh. The file must hold
    the task's network with the same config (:class:`~objmap.networks.io.WeightsError` naming the difference),
    except for the settings in :data:`FREE_SETTINGS`, which no tensor's shape depends on: a fully convolutional
    network trained on 32^3 volumes starts one for 64^3 volumes (its kernels then span half the distance); and
    the settings in :data:`GROWN_SETTINGS` where the weights have none: their layers start as built (an
    identity) and every other tensor comes from the file."""
    from objmap.networks.io import WeightsError, load_weights, net_spec

    name = getattr(model, "net_name", None)
    if not name:
        raise ValueError(f"init_weights: the task's model ({type(model).__name__}) has no network to start from")
    net = load_weights(None if str(weights) == "shipped" else weights, name)
    ours, theirs = net_spec(model.net)["config"], net_spec(net)["config"]
    grown = sorted(k for k in GROWN_SETTINGS if ours.get(k) and not theirs.get(k))
    diff = sorted(
        k for k in set(ours) | set(theirs) if ours.get(k) != theirs.get(k) and k not in FREE_SETTINGS and k not in grown
    )
    if diff:
        raise WeightsError(
            f"init_weights={weights}: the {name} network there differs from model.net in "
            + ", ".join(f"{k} ({theirs.get(k)!r} vs {ours.get(k)!r})" for k in diff[:5])
        )
    state, widened = _widen_inputs(net.state_dict(), model.net.state_dict()) if grown else (net.state_dict(), [])
    missing, unexpected = model.net.load_state_dict(state, strict=not grown)
    stray = [k for k in missing if ".context_" not in k]  # strict=False lets only the grown layers' tensors miss
    if unexpected or stray:
        raise WeightsError(
            f"init_weights={weights}: tensors do not match: missing {stray[:5]}, unexpected {unexpected[:5]}"
        )
    if widened:
        log.info("init_weights: %d tensors widened by inputs starting at zero: %s", len(widened), ", ".join(widened))
    log.info("init_weights: %s network started from %s", name, weights)
    for k in grown:
        log.info("init_weights: %s %r added (%d tensors start as built)", k, ours.get(k), len(missing))
    for k in sorted(FREE_SETTINGS & (set(ours) | set(theirs))):
        if ours.get(k) != theirs.get(k):
            log.info("init_weights: %s %r there, %r here", k, theirs.get(k), ours.get(k))


def train(cfg: DictConfig) -> dict:
    """Fit the task that ``cfg`` describes; returns the final logged metrics."""
    import lightning as L  # here, so that a bad command line is reported without importing Lightning

    if cfg.get("data") is None or cfg.get("model") is None:
        raise ValueError(f"the config has no data or model; choose a task (task=one of {', '.join(available('task'))})")
    if cfg.ckpt_path is not None and not Path(cfg.ckpt_path).is_file():
        raise FileNotFoundError(f"ckpt_path: no checkpoint at {cfg.ckpt_path}")
    check_trainer(cfg.trainer)  # before building the data and the model
    L.seed_everything(cfg.seed, workers=True)
    run_config = _save_config(cfg)
    datamodule = instantiate(cfg.data)
    model = instantiate(cfg.model)
    if hasattr(model, "run_config"):
        model.run_config = run_config
    logger = instantiate(cfg.logger) if cfg.get("logger") else None
    callbacks = [instantiate(c) for c in (cfg.get("callbacks") or {}).values()]
    if logger is None:
        callbacks = [c for c in callbacks if not isinstance(c, L.pytorch.callbacks.LearningRateMonitor)]
    if cfg.get("init_weights") is not None and cfg.ckpt_path is None:
        init_net(model, cfg.init_weights)
    trainer = build_trainer(cfg.trainer, logger=logger, callbacks=callbacks)
    if cfg.get("validate_only"):  # the validation metrics of the starting (or ckpt_path's) weights, no training
        trainer.validate(model, datamodule=datamodule, ckpt_path=cfg.ckpt_path)
    else:
        trainer.fit(model, datamodule=datamodule, ckpt_path=cfg.ckpt_path)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
    log.info("final metrics: %s", metrics)
    return metrics


@hydra.main(config_path="conf", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    return guard("train.py", train, cfg)


def cli() -> None:
    """The command line: check ``task=`` / ``experiment=`` first, then compose and train."""
    check_choices(sys.argv[1:])
    main()


if __name__ == "__main__":
    sys.exit(run_main("train.py", cli))
