r"""Turn a ``train.py`` checkpoint into a shipped weights file with its model card.

::

    python -m objmap.training.export ckpt=outputs/train/nocs/RUN/checkpoints/last.ckpt net=nocs \
        [out=objmap/weights/nocs.pt] [eval=EVAL.json] [command="python train.py experiment=nocs_ship"] \
        [config=RUN/config.yaml]

Writes ``out`` (the network only, see :mod:`objmap.networks.io`) and ``out`` with suffix ``.md``: the model
card (network and config, training command and run config, data caches with their seeds and the real models'
licences, wall time, the validation metrics at the checkpoint, and the test metrics of ``python -m
objmap.eval.nets`` when ``eval=`` names its JSON). The run config comes from the checkpoint itself (``train.py``
writes it into every checkpoint), else from the checkpoint's run folder; a checkpoint with neither (one copied
out of an older run) needs ``config=``, and without it is refused, naming the places looked in: a card that
does not know the data would claim the procedural world only.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch
import yaml

from objmap.cli import fail, run_main
from objmap.networks.io import NETS, WeightsError, build_net, default_weights, load_weights, save_weights

__all__ = ["export_checkpoint", "model_card", "main"]


def _run_config(ckpt: Path, spec: dict, config: str | Path | None = None) -> dict:
    """The config of the run that wrote ``ckpt``: the file ``config`` if given, else the one the checkpoint
    carries (``train.py`` writes it into every checkpoint), else ``<run_dir>/config.yaml`` or
    ``<run_dir>/.hydra/config.yaml``, else a Hydra output folder under ``outputs/train`` whose ``run_dir`` is the
    checkpoint's run folder. None of them: a :class:`WeightsError` (the card would not know what data the
    weights saw, nor under which licences)."""
    if config is not None:
        f = Path(config)
        if not f.is_file():
            raise WeightsError(f"config: no run config at {f} (train.py writes <run_dir>/config.yaml)")
        cfg = yaml.safe_load(f.read_text())
        if not isinstance(cfg, dict):
            raise WeightsError(f"config: {f} is not a YAML mapping (train.py writes <run_dir>/config.yaml)")
        return cfg
    if isinstance(spec.get("run_config"), dict):
        return spec["run_config"]
    run_dir = ckpt.resolve().parent.parent
    looked = [run_dir / "config.yaml", run_dir / ".hydra" / "config.yaml"]
    for f in looked:
        if f.is_file():
            return yaml.safe_load(f.read_text())
    for f in sorted(Path("outputs/train").glob("*/*/.hydra/config.yaml")):
        cfg = yaml.safe_load(f.read_text())
        if cfg and str(Path(str(cfg.get("run_dir", ""))).resolve()) == str(run_dir):
            return cfg
    raise WeightsError(
        f"{ckpt}: no run config in the checkpoint, at {looked[0]} or {looked[1]}, nor a run under outputs/train "
        "with this run folder (a copied checkpoint?); the model card needs it for the data the weights saw: pass "
        "config=<run_dir>/config.yaml"
    )


_TASK_OF_NET = {"nocs": "nocs", "deepsdf": "deepsdf", "completion": "completion", "conet": "completion"}


def _cache_task(run_cfg: dict, net: str) -> str:
    """The cache task the run read: its data module's (``pipeline`` for ``task=pipeline``), else ``net``'s."""
    target = str((run_cfg.get("data") or {}).get("_target_", ""))
    return "pipeline" if target.endswith("PipelineDataModule") else _TASK_OF_NET[net]


def _caches(run_cfg: dict, net: str) -> list[dict]:
    """Manifests (split, shapes, seeds, config hash) of the caches of ``net``'s task that the run read."""
    from omegaconf import DictConfig, OmegaConf

    oc = OmegaConf.create(run_cfg)

    def get(key):
        return OmegaConf.select(oc, f"data.{key}", throw_on_resolution_failure=False)

    task = _cache_task(run_cfg, net)
    splits = {get(k) for k in ("train_split", "val_split", "split")} - {None}
    extra = [r.get("root") if isinstance(r, (dict, DictConfig)) else r for r in (get("extra_train_roots") or [])]
    roots = [(get("root"), splits)] + [(r, {get("train_split") or "train"}) for r in extra]
    if get("val_root") and get("val_split"):
        roots.append((get("val_root"), {get("val_split")}))
    roots = [(root, wanted, task) for root, wanted in roots]
    replay = get("replay")  # task=pipeline's offline items (data.replay): a completion cache
    if replay is not None and replay.get("root"):
        roots.append((replay.get("root"), {replay.get("split") or "train"}, "completion"))
    out, seen = [], set()
    for root, wanted, task in roots:
        if not root:
            continue
        for manifest in sorted(Path(str(root)).glob(f"{task}/*/manifest.json")):
            m = json.loads(manifest.read_text())
            if m.get("split") not in wanted or manifest.resolve() in seen:  # val_root may be root itself
                continue
            seen.add(manifest.resolve())
            files = m.get("files", [])
            seeds = [f["shape_seed"] for f in files if f["shape_seed"] >= 0]
            real = [f for f in files if f["shape_seed"] < 0]
            out.append(
                {
                    "task": m["task"],
                    "split": m["split"],
                    "root": str(root),
                    "shapes": len(files),
                    "real": len(real),
                    "real_folders": sorted({str(f.get("shape_folder", "")) for f in real}),
                    "samples": m["counts"]["samples"],
                    "seeds": f"{min(seeds)}-{max(seeds)}" if seeds else "",
                    "config_hash": m["config_hash"],
                    "config": m["config"],
                }
            )
    return out


def export_checkpoint(
    ckpt: str | Path,
    net: str,
    out: str | Path | None = None,
    eval_json: str | Path | None = None,
    command: str | None = None,
    config: str | Path | None = None,
) -> Path:
    """Write the weights file and model card of network ``net`` from a Lightning checkpoint; returns ``out``.
    ``config``: the run's config file, for a checkpoint that neither carries it nor sits in its run folder."""
    ckpt = Path(ckpt)
    out = default_weights(net) if out is None else Path(out)
    model = load_weights(ckpt, net)  # checks the checkpoint is of `net` and its tensors fit
    payload = torch.load(ckpt, map_location="cpu", weights_only=True)
    spec = payload["objmap"]
    part = (spec.get("parts") or {}).get(net)
    if net != spec.get("net") and isinstance(part, dict):  # another network the run trained (task=pipeline: nocs)
        spec = {**spec, **part, "net": net}
    run_cfg = _run_config(ckpt, spec, config)
    test_metrics = json.loads(Path(eval_json).read_text()) if eval_json else None
    if test_metrics and isinstance(test_metrics.get("metrics"), dict):  # the means; per-shape rows stay in the JSON
        test_metrics["metrics"] = {k: v for k, v in test_metrics["metrics"].items() if k != "per_shape"}
    meta = {
        "checkpoint": str(ckpt),
        "epoch": int(payload.get("epoch", -1)),
        "global_step": int(payload.get("global_step", -1)),
        "train_seconds": float(spec.get("train_seconds", 0.0)),
        "val_metrics": spec.get("metrics", {}),
        "test_metrics": test_metrics,
        "command": command,
        "run_config": run_cfg,
        "caches": _caches(run_cfg, net),
        "lightning_version": payload.get("pytorch-lightning_version"),
        "torch_version": torch.__version__,
    }
    save_weights(out, model, net, meta)
    out.with_suffix(".md").write_text(model_card(net, spec, meta, out))
    return out


def _fmt(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def _flatten(d: dict, prefix: str = "") -> list[tuple[str, object]]:
    rows = []
    for k, v in d.items():
        if isinstance(v, dict):
            rows += _flatten(v, f"{prefix}{k}.")
        else:
            rows.append((f"{prefix}{k}", v))
    return rows


def _licences(folders: list[str]) -> list[str]:
    """What the terms of the real-model folders a network saw say about the weights (from the data's README)."""
    out = []
    low = " ".join(folders).lower()
    if "modelnet" in low:
        out.append(
            "ModelNet10 (Princeton ModelNet, Wu et al. 2015): free for academic research use only; weights "
            "trained on it inherit these terms (research use only)."
        )
    if "ikea" in low:
        out.append(
            "IKEA chair models (IKEA-Manuals-at-Work, NeurIPS 2024 datasets track): CC-BY 4.0, cite the dataset."
        )
    others = [f for f in folders if "modelnet" not in f.lower() and "ikea" not in f.lower()]
    if others:
        out.append("other folders (" + ", ".join(others) + "): check their own licences.")
    return out


def model_card(net: str, spec: dict, meta: dict, out: Path) -> str:
    """The markdown model card of one weights file."""
    n_params = sum(v.numel() for v in build_net(spec["class"], spec["config"]).state_dict().values())
    lines = [
        f"# Model card: `{net}` ({spec['class']})",
        "",
        f"Weights: `{out.name}` ({n_params:,} parameters, float32). Trained in this repository on "
        + (
            "real chair models and the procedural chair world (see Data and Data licences below"
            if any(c.get("real") for c in meta.get("caches", []))
            else "the procedural chair world (no ShapeNet"
        )
        + "; no pretrained weights). Every number below was measured, not copied.",
        "",
        "## Network config",
        "```json",
        json.dumps(spec["config"], indent=2),
        "```",
        "## Training",
        f"- command: `{meta.get('command') or 'python train.py ...'}`",
        f"- epochs {meta['epoch'] + 1}, steps {meta['global_step']}, wall time {meta['train_seconds'] / 60:.1f} min "
        "(on the machine that trained it: see the README)",
        f"- torch {meta['torch_version']}, lightning {meta['lightning_version']}",
    ]
    for c in meta.get("caches", []):
        what = f"{c['shapes']} shapes (seeds {c['seeds']})"
        if c.get("real"):
            n_proc = c["shapes"] - c["real"]
            what = f"{c['real']} real models from {', '.join(c['real_folders'])}" + (
                f" and {n_proc} procedural chairs (seeds {c['seeds']})" if n_proc else ""
            )
        lines.append(
            f"- data: `{c['task']}/{c['split']}` cache ({Path(c['root']).name}), {what}, {c['samples']} samples, "
            f"config hash `{c['config_hash']}`"
        )
    licences = _licences([f for c in meta.get("caches", []) for f in c.get("real_folders", [])])
    if licences:
        lines += ["", "## Data licences", ""] + [f"- {x}" for x in licences]
    lines += ["", "## Validation metrics at this checkpoint", "", "| metric | value |", "|---|---|"]
    lines += [f"| {k} | {_fmt(v)} |" for k, v in sorted(meta.get("val_metrics", {}).items())]
    if meta.get("test_metrics"):
        lines += ["", "## Test split (`python -m objmap.eval.nets`)", "", "| metric | value |", "|---|---|"]
        flat = _flatten(meta["test_metrics"])  # the means; the per-shape rows stay in the evaluation's JSON
        lines += [f"| {k} | {_fmt(v)} |" for k, v in flat if not k.split(".")[-1] == "per_shape"]
    run_cfg = meta.get("run_config") or {}
    if run_cfg:
        lines += ["", "## Run config", "```yaml", yaml.safe_dump(run_cfg, sort_keys=False).rstrip(), "```"]
    return "\n".join(lines) + "\n"


PROG = "objmap.training.export"
_USAGE = (
    "usage: python -m objmap.training.export ckpt=PATH net="
    + "|".join(NETS)
    + " [out=PATH] [eval=JSON] [command=...] [config=YAML]"
)


def main(argv: list[str] | None = None) -> int:
    """The command line; returns the exit status, 2 with one line on stderr for a bad argument or checkpoint."""
    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in argv):
        print(_USAGE)
        return 0
    args = {}
    for a in argv:
        if "=" not in a:
            return fail(PROG, f"argument {a!r}: expected key=value; {_USAGE}")
        k, v = a.split("=", 1)
        args[k] = v
    unknown = sorted(set(args) - {"ckpt", "net", "out", "eval", "command", "config"})
    if unknown:
        return fail(PROG, f"unknown key(s) {', '.join(unknown)}; {_USAGE}")
    if "ckpt" not in args or args.get("net") not in NETS:
        return fail(PROG, f"need ckpt= and net= (one of {', '.join(NETS)}); {_USAGE}")
    if not Path(args["ckpt"]).is_file():
        return fail(PROG, f"ckpt: no checkpoint at {args['ckpt']} (train.py writes <run_dir>/checkpoints/last.ckpt)")
    try:
        out = export_checkpoint(
            args["ckpt"], args["net"], args.get("out"), args.get("eval"), args.get("command"), args.get("config")
        )
    except WeightsError as e:
        return fail(PROG, e)
    print(f"wrote {out} and {out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(PROG, main))
