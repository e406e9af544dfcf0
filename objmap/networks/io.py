r"""Network weights on disk: the files the package ships and the mapper loads.

A weights file is a ``torch.save`` dict with only tensors and plain data (it loads with
``weights_only=True``)::

    {"format": "objmap-weights", "version": 1, "net": "deepsdf",      # which of the paper's networks
     "class": "objmap.networks.deepsdf.DeepSDF", "config": {...},     # constructor keyword arguments
     "state_dict": {...}, "meta": {...}}                              # meta: training run, metrics, seeds

Networks record their constructor arguments in ``self.config`` (a dict of plain values), so a file rebuilds
its network without the training code. Shipped files live in ``objmap/weights/<net>.pt`` beside a model card
``<net>.md``; :func:`default_weights` finds them. Every failure names the file and what did not match:
:class:`WeightsError`.
"""

from __future__ import annotations

import importlib
import json
import os
from pathlib import Path
from typing import Any

import torch
from torch import nn

__all__ = [
    "WeightsError",
    "NETS",
    "net_spec",
    "save_weights",
    "load_weights",
    "default_weights",
    "resolve_weights",
    "build_net",
]

FORMAT = "objmap-weights"
VERSION = 1
#: The networks of the paper and of the baseline, by the name a weights file records.
NETS = {
    "deepsdf": "objmap.networks.deepsdf.DeepSDF",
    "nocs": "objmap.networks.nocs.NocsNet",
    "completion": "objmap.networks.completion.CompletionNet",
    "conet": "objmap.networks.completion.ConvONet",
}
_WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"


class WeightsError(RuntimeError):
    """A weights file or checkpoint that is missing, unreadable, of another network or of another shape."""


def net_spec(net: nn.Module) -> dict[str, Any]:
    """``{"class": dotted path, "config": constructor kwargs}`` of a network that records ``self.config``."""
    config = getattr(net, "config", None)
    if not isinstance(config, dict):
        raise TypeError(f"{type(net).__name__}: expected a `config` dict of its constructor arguments")
    return {"class": f"{type(net).__module__}.{type(net).__qualname__}", "config": dict(config)}


def build_net(cls_path: str, config: dict, source: str = "") -> nn.Module:
    """Instantiate ``cls_path(**config)``; :class:`WeightsError` naming ``source`` if that fails."""
    module, _, name = cls_path.rpartition(".")
    try:
        cls = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as e:
        raise WeightsError(f"{source}: network class {cls_path!r} not found ({e})") from None
    try:
        return cls(**config)
    except TypeError as e:
        raise WeightsError(f"{source}: config does not fit {cls_path} ({e})") from None


def save_weights(path: str | os.PathLike, net: nn.Module, name: str, meta: dict | None = None) -> Path:
    """Write ``net`` as a weights file for network ``name`` (one of :data:`NETS`), atomically."""
    if name not in NETS:
        raise ValueError(f"name: expected one of {sorted(NETS)}, got {name!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "net": name,
        **net_spec(net),
        "state_dict": {k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()},
        # plain JSON types only, so that the file loads with weights_only=True
        "meta": json.loads(json.dumps(dict(meta or {}), default=str)),
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def default_weights(name: str) -> Path:
    """The shipped weights file of network ``name`` (``objmap/weights/<name>.pt``)."""
    if name not in NETS:
        raise ValueError(f"name: expected one of {sorted(NETS)}, got {name!r}")
    return _WEIGHTS_DIR / f"{name}.pt"


def resolve_weights(path: str | os.PathLike | None, name: str) -> Path:
    """The weights file ``path`` names: the shipped ``objmap/weights/<name>.pt`` for ``None``; a bare file name
    (no folder) that is not a file here but is one in ``objmap/weights/`` is that shipped file (so
    ``mapper.weights.completion=completion_real64_jitter.pt`` works from any folder); any other path as given."""
    if path is None:
        return default_weights(name)
    path = Path(path)
    if not path.is_file() and path.parent == Path(".") and (_WEIGHTS_DIR / path).is_file():
        return _WEIGHTS_DIR / path
    return path


def _read(path: Path) -> dict:
    if not path.is_file():
        raise WeightsError(f"{path}: no such weights file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated, not a torch file, pickled objects
        raise WeightsError(f"{path}: not a readable objmap weights file ({type(e).__name__}: {e})") from None
    if not isinstance(payload, dict):
        raise WeightsError(f"{path}: expected a dict, got {type(payload).__name__}")
    return payload


def _from_lightning(payload: dict, path: Path, name: str | None = None) -> dict:
    """The weights-file view of a Lightning checkpoint written by an objmap training module: its network, or
    network ``name`` where the checkpoint records it as one of its other trained parts (``objmap.parts``, e.g.
    the ``nocs`` of a ``task=pipeline`` checkpoint)."""
    spec = payload.get("objmap")
    if not isinstance(spec, dict):
        raise WeightsError(f"{path}: a Lightning checkpoint without objmap's network record (not from train.py?)")
    prefix = "net."
    part = (spec.get("parts") or {}).get(name) if name is not None and name != spec.get("net") else None
    if isinstance(part, dict):
        spec, prefix = {"net": name, **part}, str(part["prefix"])
    state = {k[len(prefix) :]: v for k, v in payload["state_dict"].items() if k.startswith(prefix)}
    return {
        "format": FORMAT,
        "version": VERSION,
        "net": spec["net"],
        "class": spec["class"],
        "config": spec["config"],
        "state_dict": state,
        "meta": {"lightning_checkpoint": str(path)},
    }


def load_weights(
    path: str | os.PathLike | None, name: str, device: str | torch.device = "cpu", with_meta: bool = False
) -> nn.Module | tuple[nn.Module, dict]:
    """Load network ``name`` from a weights file or a ``train.py`` checkpoint (``None``: the shipped file; a bare
    file name: one of the shipped files, :func:`resolve_weights`).

    The network is returned in eval mode with ``requires_grad`` off.

    Raises:
        WeightsError: the file is missing or unreadable, holds another network than ``name``, or its tensors
            do not match the network its config builds (missing, unexpected or differently shaped keys).
    """
    path = resolve_weights(path, name)
    payload = _read(path)
    if "state_dict" in payload and "pytorch-lightning_version" in payload:
        payload = _from_lightning(payload, path, name)
    if payload.get("format") != FORMAT:
        raise WeightsError(f"{path}: not an objmap weights file (format {payload.get('format')!r})")
    if payload.get("version") != VERSION:
        raise WeightsError(f"{path}: weights format version {payload.get('version')}, this code reads {VERSION}")
    if payload.get("net") != name:
        raise WeightsError(
            f"{path}: holds the {payload.get('net')!r} network, expected {name!r}; "
            f"pass the {name} weights (shipped: {default_weights(name)})"
        )
    net = build_net(payload["class"], payload["config"], str(path))
    own = net.state_dict()
    theirs = payload["state_dict"]
    missing = sorted(set(own) - set(theirs))
    unexpected = sorted(set(theirs) - set(own))
    shapes = [
        f"{k}: file {tuple(theirs[k].shape)} vs net {tuple(own[k].shape)}"
        for k in own
        if k in theirs and own[k].shape != theirs[k].shape
    ]
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"missing {missing[:5]}")
        if unexpected:
            parts.append(f"unexpected {unexpected[:5]}")
        if shapes:
            parts.append("shape mismatch " + "; ".join(shapes[:5]))
        raise WeightsError(f"{path}: tensors do not match {payload['class']}({payload['config']}): {', '.join(parts)}")
    net.load_state_dict(theirs)
    net.eval().requires_grad_(False)
    net.to(device)
    return (net, payload.get("meta", {})) if with_meta else net
