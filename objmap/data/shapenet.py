r"""A reader for ShapeNetCore folders: the models of one synset, in the v1 or v2 layout, with split files.

Layouts (found per model, both may be mixed in one folder):

- v1: ``<root>/<synset>/<model_id>/model.obj``
- v2: ``<root>/<synset>/<model_id>/models/model_normalized.obj``

Split files:

- ConvONet style: ``<root>/<synset>/<split>.lst`` (``train``, ``val``, ``test``), one model id per line;
- DeepSDF style: a JSON file ``{"ShapeNetV2": {"03001627": [ids...]}}`` (any top-level key), passed as
  ``split_file``.

**Orientation.** Both layouts are y up, but they differ in where the front is. ShapeNet documents v2 OBJ files
as "up +Y, front -Z" and notes right-left flipping in some v1 OBJ files. The real v1 chair in the shared data
(``03001627/21bfb150cfc23accb01c58badc8bbc39``) has its back at -x and its seat open towards +x, i.e. v1 chairs
face **+x**. The canonical frame of objmap faces **+z** (:mod:`objmap.world.shapes`), so by default
(``rotation="auto"``) v1 models are turned by -90 degrees about y (:data:`SHAPENET_V1_TO_CANONICAL`, +x -> +z;
checked on the real mesh) and v2 models by 180 degrees about y (:data:`SHAPENET_V2_TO_CANONICAL`, -z -> +z;
from ShapeNet's documentation, not checked on a real v2 file). ``rotation=None`` keeps the file's frame;
any 3x3 rotation may be given instead. Chairs are mostly left-right symmetric, so v1's flipping hardly matters
for them. After the rotation each model is centred and scaled to a unit bounding-box diagonal and
repaired to a watertight mesh (:class:`~objmap.world.shapes.mesh_shape.MeshShape`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import numpy as np

from objmap.data.frame import DataError
from objmap.world.shapes.mesh_shape import MeshShape, load_mesh_shape
from objmap.world.shapes.primitives import rotation_y

__all__ = [
    "CHAIR_SYNSET",
    "SHAPENET_V1_TO_CANONICAL",
    "SHAPENET_V2_TO_CANONICAL",
    "ShapeNetModel",
    "ShapeNetReader",
    "find_model",
    "read_split_file",
]

CHAIR_SYNSET = "03001627"
#: v1 faces +x: rotate -90 degrees about y (+x -> +z).
SHAPENET_V1_TO_CANONICAL = rotation_y(-90.0)
#: v2 faces -z (ShapeNet's documentation): rotate 180 degrees about y (-z -> +z).
SHAPENET_V2_TO_CANONICAL = rotation_y(180.0)

_LAYOUTS = (("v2", ("models", "model_normalized.obj")), ("v1", ("model.obj",)))


class ShapeNetModel(NamedTuple):
    """One model of a synset folder."""

    synset: str
    model_id: str
    path: Path
    layout: str  # "v1" or "v2"


def find_model(synset_dir: str | Path, model_id: str) -> ShapeNetModel | None:
    """The model ``model_id`` of ``synset_dir`` in the v2 or v1 layout, or ``None`` if neither file exists."""
    synset_dir = Path(synset_dir)
    for layout, parts in _LAYOUTS:
        path = synset_dir.joinpath(model_id, *parts)
        if path.is_file():
            return ShapeNetModel(synset_dir.name, model_id, path, layout)
    return None


def read_split_file(path: str | Path, synset: str) -> list[str]:
    """Model ids of a split file: a ``.lst`` (one id per line) or a DeepSDF JSON (``{dataset: {synset: ids}}``).

    Raises:
        DataError: missing or malformed file, the synset absent from a JSON file, or no ids.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: split file not found; expected one model id per line (.lst) or a DeepSDF JSON")
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise DataError(f"{path}: expected a DeepSDF split JSON {{dataset: {{synset: [ids]}}}} ({exc})") from exc
        if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
            raise DataError(f"{path}: expected a DeepSDF split JSON {{dataset: {{synset: [ids]}}}}")
        lists = [v[synset] for v in data.values() if synset in v]
        if not lists:
            listed = sorted(k for v in data.values() for k in v)
            raise DataError(f"{path}: synset {synset} not found; the file lists {listed}")
        ids = [str(i) for ids in lists for i in ids]
    else:
        ids = [line.strip() for line in path.read_text().splitlines() if line.strip()]
    if not ids:
        raise DataError(f"{path}: the split is empty; expected at least one model id of synset {synset}")
    return ids


class ShapeNetReader:
    """The models of one ShapeNetCore synset, optionally restricted to a split; items are :class:`MeshShape`.

    Args:
        root: the ShapeNetCore folder (holding ``<synset>/``).
        synset: WordNet synset id, default chair ``03001627``.
        split: ``"train"``, ``"val"`` or ``"test"`` to read ``<root>/<synset>/<split>.lst``; ``None`` for every
            model found in the folder (sorted by id) unless ``split_file`` is given.
        split_file: an explicit ``.lst`` or DeepSDF ``.json`` split file (takes precedence over ``split``).
        rotation: ``"auto"`` (per layout, see the module docstring), ``None`` (keep the file's frame) or a 3x3
            rotation for every model.
        repair_resolution: grid resolution used to repair non-watertight models.

    Raises:
        DataError: missing synset folder, missing or empty split, a listed id without a model file (the
            message names the paths expected), or a synset folder without models.
    """

    def __init__(
        self,
        root: str | Path,
        synset: str = CHAIR_SYNSET,
        split: str | None = None,
        split_file: str | Path | None = None,
        rotation: str | np.ndarray | None = "auto",
        repair_resolution: int = 128,
    ):
        self.root = Path(root)
        self.synset = str(synset)
        self.synset_dir = self.root / self.synset
        if not self.synset_dir.is_dir():
            raise DataError(
                f"{self.synset_dir}: synset folder not found; expected <root>/<synset>/<model_id>/model.obj (v1) "
                "or .../models/model_normalized.obj (v2)"
            )
        if isinstance(rotation, str) and rotation != "auto":
            raise ValueError(f"rotation: expected 'auto', None or a 3x3 rotation, got {rotation!r}")
        self.rotation = rotation
        self.repair_resolution = int(repair_resolution)
        if split_file is None and split is not None:
            split_file = self.synset_dir / f"{split}.lst"
        self.split_file = None if split_file is None else Path(split_file)
        if self.split_file is not None:
            self.models = []
            for model_id in read_split_file(self.split_file, self.synset):
                model = find_model(self.synset_dir, model_id)
                if model is None:
                    raise DataError(
                        f"{self.synset_dir / model_id / 'model.obj'}: model {model_id} is listed in "
                        f"{self.split_file} but has no mesh; expected that file (v1) or "
                        f"{self.synset_dir / model_id / 'models' / 'model_normalized.obj'} (v2)"
                    )
                self.models.append(model)
        else:
            found = (find_model(self.synset_dir, d.name) for d in sorted(self.synset_dir.iterdir()) if d.is_dir())
            self.models = [m for m in found if m is not None]
            if not self.models:
                raise DataError(
                    f"{self.synset_dir}: no models found; expected <model_id>/model.obj (v1) or "
                    "<model_id>/models/model_normalized.obj (v2)"
                )

    @property
    def ids(self) -> list[str]:
        return [m.model_id for m in self.models]

    def __len__(self) -> int:
        return len(self.models)

    def __getitem__(self, i: int) -> MeshShape:
        return self.load(self.models[i])

    def rotation_for(self, model: ShapeNetModel) -> np.ndarray | None:
        """The rotation applied to ``model`` (file frame to canonical)."""
        if isinstance(self.rotation, str):
            return SHAPENET_V1_TO_CANONICAL if model.layout == "v1" else SHAPENET_V2_TO_CANONICAL
        return self.rotation

    def load(self, model: ShapeNetModel | str) -> MeshShape:
        """The :class:`MeshShape` of a model (or model id) of this synset."""
        if isinstance(model, str):
            found = find_model(self.synset_dir, model)
            if found is None:
                raise DataError(
                    f"{self.synset_dir / model}: no model.obj (v1) or models/model_normalized.obj (v2) for {model}"
                )
            model = found
        return load_mesh_shape(model.path, rotation=self.rotation_for(model), repair_resolution=self.repair_resolution)

    def __repr__(self) -> str:
        return f"ShapeNetReader({str(self.synset_dir)!r}, models={len(self)})"
