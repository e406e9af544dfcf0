r"""The shapes of a cache: procedural chairs by seed, or the real models of folders of meshes.

An item is a chair's seed, or ``(folder index, MeshModel)`` for a real model (:func:`shape_items`); its position
in the list is its ``shape_index``. A manifest's ``files`` entry gives its shape back (:func:`entry_shape`).
"""

from __future__ import annotations

import functools
import hashlib
import re
from typing import Any

import numpy as np

from objmap.world.shapes.chairs import ProceduralChair, chair_split, make_chair

__all__ = ["Item", "shape_items", "shape_file", "item_file", "entry_seed", "entry_shape"]


@functools.lru_cache(maxsize=4)
def _chair(seed: int, voxel: float) -> ProceduralChair:
    chair = make_chair(seed, voxel=voxel)
    _ = chair.mesh  # build once, cached on the object
    return chair


def _folders(cfg: Any) -> list[str]:
    """The folders of ``cfg.shapes`` (a comma-separated string), ``[]`` without ``shapes``."""
    if cfg.shapes is None:
        return []
    return [f.strip() for f in str(cfg.shapes).split(",") if f.strip()]


def _mesh_folders(cfg: Any) -> list:
    from objmap.data.mesh_folders import MeshFolder

    return [MeshFolder(f, up=cfg.shapes_up) for f in _folders(cfg)]


#: A shape of a cache: a procedural chair's seed, or ``(folder index, MeshModel)`` for a real model.
Item = Any


def shape_items(cfg: Any) -> list[Item]:
    """The shapes of ``cfg``'s cache in order (the position is the ``shape_index``), the first ``limit``.

    Without ``shapes``: the seeds of ``chair_split(split)``. With ``shapes``: every readable model of the
    folders (in folder order, then by key) as ``(folder index, MeshModel)``; with ``shapes_ratio`` ``r < 1``
    the first ``round(n_real (1 - r) / r)`` procedural seeds of the split are interleaved evenly with them
    (each list spread over ``[0, 1)`` and merged), so every prefix (``limit``) holds about the same ratio.
    """
    seeds = chair_split(cfg.split)
    if cfg.shapes is None:
        items: list = seeds
    else:
        real = [(i, m) for i, folder in enumerate(_mesh_folders(cfg)) for m in folder.models]
        r = float(cfg.shapes_ratio)
        n_proc = 0 if r >= 1 else min(len(seeds), int(round(len(real) * (1 - r) / r)))
        keyed = [((k + 0.5) / len(real), 0, k) for k in range(len(real))]
        keyed += [((j + 0.5) / n_proc, 1, j) for j in range(n_proc)]
        items = [real[k] if kind == 0 else seeds[k] for _, kind, k in sorted(keyed)]
    return items if cfg.limit is None else items[: cfg.limit]


def _is_real(item: Item) -> bool:
    return isinstance(item, tuple)


def shape_file(seed: int) -> str:
    return f"shape_{int(seed):05d}.npz"


def item_file(item: Item) -> str:
    """The cache file of a shape: ``shape_<seed>.npz``, or ``mesh_<folder index>_<key>.npz`` (the key's
    characters other than letters, digits, ``.``, ``-`` and ``_`` replaced by ``_``)."""
    if not _is_real(item):
        return shape_file(item)
    i, model = item
    return f"mesh_{i}_{re.sub(r'[^A-Za-z0-9._-]+', '_', model.key)}.npz"


def _item_seed(item: Item) -> int:
    """The integer that seeds a shape's generator: its seed, or for a real model a 48-bit hash of its key
    (offset past the procedural seeds)."""
    if not _is_real(item):
        return int(item)
    return 1_000_000 + int(hashlib.sha256(item[1].key.encode()).hexdigest()[:12], 16)


def _ids(item: Item, index: int) -> dict[str, np.ndarray]:
    """``shape_seed`` (-1 for a real model), ``shape_index`` and, for a real model, ``shape_key``."""
    if not _is_real(item):
        return dict(shape_seed=np.int64(item), shape_index=np.int64(index))
    return dict(shape_seed=np.int64(-1), shape_index=np.int64(index), shape_key=np.array(item[1].key))


@functools.lru_cache(maxsize=4)
def _real_shape(model: Any):
    from objmap.data.mesh_folders import _load

    shape = _load(model)
    _ = shape.mesh  # repair once
    return shape


def _shape(cfg: Any, item: Item):
    """The :class:`~objmap.world.shapes.base.Shape` of a shape item (canonical frame, watertight mesh)."""
    return _real_shape(item[1]) if _is_real(item) else _chair(int(item), float(cfg.mesh_voxel))


def entry_seed(entry: dict) -> int:
    """The integer that identifies one ``files`` entry of a manifest for seeding (its ``shape_seed``, or for a
    real model the hash of its key, as the generators use it)."""
    if "shape_key" not in entry:
        return int(entry["shape_seed"])
    return 1_000_000 + int(hashlib.sha256(str(entry["shape_key"]).encode()).hexdigest()[:12], 16)


@functools.lru_cache(maxsize=4)
def _entry_mesh_shape(folder: str, key: str, up: str):
    from objmap.data.mesh_folders import load_model

    shape = load_model(folder, key, up=up)
    _ = shape.mesh
    return shape


def entry_shape(manifest: dict, entry: dict):
    """The ground-truth shape of one ``files`` entry of a manifest: the procedural chair of its seed, or the
    real model of its ``shape_folder`` / ``shape_key``, canonicalised as when the cache was built."""
    if "shape_key" not in entry:
        return make_chair(int(entry["shape_seed"]))
    up = manifest.get("config", {}).get("shapes_up", "auto")
    return _entry_mesh_shape(str(entry["shape_folder"]), str(entry["shape_key"]), str(up))
