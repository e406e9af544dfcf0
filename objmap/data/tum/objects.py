r"""The object ground truth of a synthetic TUM sequence (``objects/``, this project's extension).

Layout::

    objects/<id>/groundtruth.txt  TUM lines of T_world_object
    objects/<id>/meta.json        {"class": ..., "scale": s, "source": ..., "seed": ...}
    objects/<id>/mesh.ply         canonical mesh; a canonical point p lands in the world at T_world_object (s p)
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from objmap.data.frame import DataError
from objmap.data.tum.association import _nearest
from objmap.data.tum.textfiles import _is_folder, _read_json_object, read_tum_trajectory

__all__ = ["ObjectInfo", "read_objects"]

_META_KEYS = ("class", "scale", "source", "seed")


class ObjectInfo(NamedTuple):
    r"""Ground truth of one object of a synthetic sequence (``objects/<id>/``).

    Attributes:
        id: the object's id, the value its pixels have in ``masks/``.
        cls: class name (``meta.json`` "class").
        scale: uniform scale ``s`` from the canonical mesh to the world.
        source: where the shape came from (``meta.json`` "source").
        seed: the generator's seed, or ``None``.
        mesh_path: path of the canonical mesh ``mesh.ply`` (not loaded).
        timestamps: times of the object poses :math:`(M,)`, float64 seconds.
        T_world_object: object-to-world rigid poses :math:`(M, 4, 4)`, float64. A canonical point ``p`` lands
            in the world at ``T_world_object @ (s * p)``; see :attr:`T_world_canonical`.
    """

    id: int
    cls: str
    scale: float
    source: str
    seed: int | None
    mesh_path: Path
    timestamps: torch.Tensor
    T_world_object: torch.Tensor

    @property
    def T_world_canonical(self) -> torch.Tensor:
        r"""Similarity canonical-to-world :math:`(M, 4, 4)`: ``T_world_object @ diag(s, s, s, 1)``."""
        S = torch.diag(torch.tensor([self.scale, self.scale, self.scale, 1.0], dtype=torch.float64))
        return self.T_world_object @ S

    def pose_at(self, timestamp: float, max_difference: float = 0.02) -> torch.Tensor | None:
        """``T_world_object`` :math:`(4, 4)` at the pose time nearest ``timestamp`` if closer than
        ``max_difference``, else ``None``."""
        j = _nearest(np.array([timestamp]), self.timestamps.numpy(), max_difference)[0]
        return None if j < 0 else self.T_world_object[j].clone()


def read_objects(root: Path, instance_classes: dict[int, str] | None) -> dict[int, ObjectInfo]:
    """``root/objects/``: each object's metadata and pose trajectory, sorted by id (empty without the folder).

    Args:
        root: the sequence folder.
        instance_classes: ``{id: class}`` of ``masks/instances.json``, or ``None``; when given, every object
            must be listed there with the class of its ``meta.json``.

    Raises:
        DataError: naming the file that is missing or malformed.
    """
    objects_dir = root / "objects"
    if not objects_dir.exists():
        return {}
    if not objects_dir.is_dir():
        raise DataError(f"{objects_dir}: expected a folder of objects/<id>/, got a file")
    objects: dict[int, ObjectInfo] = {}
    for d in sorted(p for p in objects_dir.iterdir() if p.is_dir()):
        if not d.name.isdigit() or int(d.name) == 0:
            raise DataError(f"{d}: expected object folders named by their instance id (1, 2, ...)")
        obj_id = int(d.name)
        for part in ("groundtruth.txt", "meta.json", "mesh.ply"):
            _is_folder(d / part, f"a file ({part} of object {obj_id})")
            if not (d / part).is_file():
                raise DataError(
                    f"{d / part}: not found; objects/<id>/ holds groundtruth.txt (TUM lines of "
                    f"T_world_object), meta.json and mesh.ply"
                )
        meta = _read_meta(d / "meta.json")
        if instance_classes is not None:
            inst_json = root / "masks" / "instances.json"
            if obj_id not in instance_classes:
                raise DataError(f"{d}: object id {obj_id} is not listed in {inst_json}")
            if instance_classes[obj_id] != meta["class"]:
                raise DataError(
                    f"{d / 'meta.json'}: class {meta['class']!r} differs from {inst_json}'s "
                    f"{instance_classes[obj_id]!r} for id {obj_id}"
                )
        t, T = read_tum_trajectory(d / "groundtruth.txt")
        objects[obj_id] = ObjectInfo(
            id=obj_id,
            cls=meta["class"],
            scale=float(meta["scale"]),
            source=meta["source"],
            seed=meta["seed"],
            mesh_path=d / "mesh.ply",
            timestamps=torch.from_numpy(t),
            T_world_object=torch.from_numpy(T),
        )
    return dict(sorted(objects.items()))


def _read_meta(path: Path) -> dict:
    fmt = '{"class": "<class>", "scale": s, "source": "<source>", "seed": <int or null>}'
    meta = _read_json_object(path, _META_KEYS, fmt)
    s = meta["scale"]
    if isinstance(s, bool) or not isinstance(s, (int, float)) or not (math.isfinite(s) and s > 0):
        raise DataError(f"{path}: 'scale' must be a positive number, got {s!r}")
    if not isinstance(meta["class"], str) or not isinstance(meta["source"], str):
        raise DataError(f"{path}: 'class' and 'source' must be strings")
    seed = meta["seed"]
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
        raise DataError(f"{path}: 'seed' must be an integer or null, got {seed!r}")
    return meta
