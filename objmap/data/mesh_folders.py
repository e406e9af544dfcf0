r"""A reader for folders of meshes (loose ``.obj`` / ``.off`` / ``.ply`` files, or ShapeNet model folders),
bringing every model into objmap's canonical frame (y up, front +z, bounding box centred, unit diagonal).

Layouts (both may be mixed in one folder):

- loose mesh files anywhere under the folder (``**/*.obj``, ``**/*.off``, ``**/*.ply``), e.g. ModelNet's
  ``chair/train/chair_0001.off``;
- ShapeNet models, ``<folder>/<id>/models/model_normalized.obj`` (v2) or ``<folder>/<id>/model.obj`` (v1): found
  and rotated by :mod:`objmap.data.shapenet` (its documented per-layout rotation; the front rule below is not
  applied to them unless ``front="rule"``).

Each model has a stable **key**, its file path relative to the folder (POSIX separators; a ShapeNet model's is
``<id>/models/model_normalized.obj``); models are sorted by key, so a model's index in its folder is stable as
long as the folder's content is.

**Canonicalisation rule** (:func:`canonical_rotation`), applied to loose files:

1. *Up.* ``up="y"`` (the default; IKEA, ShapeNet, objmap's own files) keeps the file's axes; ``up="z"`` (ModelNet)
   maps :math:`(x, y, z) \to (x, z, -y)`, so a ModelNet chair facing -y faces +z
   (:data:`~objmap.world.shapes.mesh_shape.Z_UP_FRONT_MINUS_Y`); ``up="auto"`` takes ``z`` when any part of the
   folder's path contains ``modelnet`` (case-insensitive) and ``y`` otherwise.
2. *Front, found from the shape* (:func:`front_rotation`): after the up fix the mesh is normalised (bounding box
   centred, unit diagonal) and ``n_samples`` points are drawn uniformly over its surface. The **upper part** is the
   samples in the top ``upper_fraction`` (30%) of the height, i.e. above a chair's seat (at 40% the seat of a chair
   with a low back falls into it, and its front half outweighs thin back posts). Its centroid minus the
   centroid of all samples, projected on the horizontal plane, is the displacement :math:`d`; for a chair the
   backrest is the tall part, at the back, so :math:`d` points backwards. Of the four directions
   :math:`\pm x, \pm z`, the one with the largest :math:`d \cdot u` is the back; the front is the opposite one and
   a rotation about y by a multiple of 90 degrees turns it onto +z. If :math:`\max_u d \cdot u` is below
   ``min_displacement`` (0.01 of the unit diagonal) the shape gives no front and the up-fixed file orientation is
   kept (``ambiguous``).
3. Centred on its bounding box and scaled to unit diagonal, then repaired to a watertight mesh where it is not
   closed (:class:`~objmap.world.shapes.mesh_shape.MeshShape`): the repaired mesh gives the ground-truth occupancy.

Failure modes of the front rule: a shape without a backrest (a stool, a bench) or with a symmetric upper part is
ambiguous and keeps the file's orientation (right for ModelNet's usual -y front, arbitrary otherwise); the front
is only resolved to the nearest of the four axis directions, so a model turned by 45 degrees in its file stays
turned (by up to 45 degrees); a shape whose upper mass is elsewhere than at the back (a rocking chair with a tall
front rocker, a chaise longue with a high footrest, a chair with a large headrest cantilevered forward, a model
with a tall part left in by mistake) is turned wrongly; a wrong ``up`` cannot be found by the rule (it only looks
at horizontal directions). Incomplete part sets (some IKEA models) are canonicalised from the parts present.

Measured on the 966 ModelNet10 chairs of the shared data (``up="z"``): 947 come out as ModelNet's usual -y front
(rule front +z; all 97 of ``test/``), 9 are ambiguous (kept as in the file, i.e. the usual front), 10 are turned
(not checked one by one: ModelNet says some chairs do not face -y). With the top 40% instead, 920 agree, 28 are
ambiguous and 18 turned; two of those, checked by eye, were wrong (``test/chair_0915``, a chaise longue with a raised
end at one side; ``test/chair_0941``, a low back of two posts with the seat in the top 40%) and are right at 30%.
On the procedural chairs with a back (25 of seeds 0-29) it is always right. On the 57 IKEA chairs (y up, fronts
vary) it finds a front for 44 and 13 are ambiguous (not checked by eye).

Unreadable files (not a mesh, no faces, non-finite vertices) are skipped when the folder is read: they are listed
in :attr:`MeshFolder.skipped` and named in one warning, never raised.
"""

from __future__ import annotations

import functools
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from objmap.data.frame import DataError
from objmap.data.shapenet import SHAPENET_V1_TO_CANONICAL, SHAPENET_V2_TO_CANONICAL, find_model
from objmap.world.shapes.mesh_shape import Z_UP_FRONT_MINUS_Y, MeshShape, load_mesh, normalize_mesh
from objmap.world.shapes.primitives import rotation_y

__all__ = [
    "MESH_SUFFIXES",
    "UP_ROTATIONS",
    "MeshModel",
    "MeshFolder",
    "canonical_rotation",
    "front_rotation",
    "folder_up",
    "load_model",
    "read_folders",
]

MESH_SUFFIXES = (".obj", ".off", ".ply")
#: File frame to y up, per ``up`` setting.
UP_ROTATIONS = {"y": np.eye(3), "z": Z_UP_FRONT_MINUS_Y}
#: Rotation about y turning each horizontal front direction onto +z.
_TURN = {"+z": rotation_y(0.0), "-z": rotation_y(180.0), "+x": rotation_y(-90.0), "-x": rotation_y(90.0)}
_DIRS = {
    "+x": np.array([1.0, 0.0]),
    "-x": np.array([-1.0, 0.0]),
    "+z": np.array([0.0, 1.0]),
    "-z": np.array([0.0, -1.0]),
}
_OPPOSITE = {"+x": "-x", "-x": "+x", "+z": "-z", "-z": "+z"}


def folder_up(folder: str | os.PathLike, up: str = "auto") -> str:
    """The ``up`` axis (``"y"`` or ``"z"``) of a folder: ``up`` itself, or for ``"auto"`` ``"z"`` when a part of
    the folder's path contains ``modelnet`` (ModelNet is z up) and ``"y"`` otherwise."""
    if up == "auto":
        parts = Path(os.path.abspath(folder)).parts
        return "z" if any("modelnet" in p.lower() for p in parts) else "y"
    if up not in UP_ROTATIONS:
        raise ValueError(f"up: expected one of auto, y, z, got {up!r}")
    return up


def front_rotation(
    mesh: trimesh.Trimesh,
    upper_fraction: float = 0.3,
    n_samples: int = 20000,
    min_displacement: float = 0.01,
) -> tuple[np.ndarray, str, float]:
    """The rotation about y turning the front of a y-up chair mesh onto +z (the rule of the module docstring).

    Args:
        mesh: a y-up mesh (any scale: it is normalised here).
        upper_fraction: the top fraction of the height taken as the upper part (the backrest).
        n_samples: surface samples (area-uniform, fixed seed: the result is deterministic).
        min_displacement: below this horizontal displacement (units of the bbox diagonal) the front is
            ambiguous and the identity is returned.

    Returns:
        ``(R, front, displacement)``: :math:`(3, 3)` rotation, the front direction found in the mesh's frame
        (``"+x"``, ``"-x"``, ``"+z"``, ``"-z"`` or ``"ambiguous"``), and the displacement along the back direction.
    """
    m, _, _ = normalize_mesh(mesh)
    pts, _ = trimesh.sample.sample_surface(m, int(n_samples), seed=0)
    pts = np.asarray(pts)
    y = pts[:, 1]
    lo, hi = float(m.bounds[0, 1]), float(m.bounds[1, 1])
    upper = pts[y >= hi - upper_fraction * (hi - lo)]
    if len(upper) == 0:
        return np.eye(3), "ambiguous", 0.0
    d = (upper.mean(0) - pts.mean(0))[[0, 2]]
    scores = {k: float(d @ u) for k, u in _DIRS.items()}
    back = max(scores, key=scores.get)
    if scores[back] < min_displacement:
        return np.eye(3), "ambiguous", scores[back]
    front = _OPPOSITE[back]
    return _TURN[front].copy(), front, scores[back]


def canonical_rotation(mesh: trimesh.Trimesh, up: str = "y", front: str = "rule") -> tuple[np.ndarray, str]:
    """File frame to canonical :math:`(3, 3)` for a loose mesh: the ``up`` fix, then (``front="rule"``) the
    front found by :func:`front_rotation` (``front="keep"``: none). Returns the rotation and the front found."""
    R_up = UP_ROTATIONS[up]
    if front == "keep":
        return R_up.copy(), "kept"
    if front != "rule":
        raise ValueError(f"front: expected rule or keep, got {front!r}")
    upright = trimesh.Trimesh(np.asarray(mesh.vertices) @ R_up.T, np.asarray(mesh.faces), process=False)
    R_front, found, _ = front_rotation(upright)
    return R_front @ R_up, found


@dataclass(frozen=True)
class MeshModel:
    """One model of a mesh folder.

    Attributes:
        folder: the folder it was found in.
        key: its path relative to the folder (POSIX), the model's stable cache key.
        path: the mesh file.
        layout: ``"file"`` (a loose mesh), ``"v1"`` or ``"v2"`` (ShapeNet).
        rotation: file frame to canonical, :math:`(3, 3)` as nested tuples.
        front: the front found by the rule in the up-fixed file frame (``"+x"``, ..., ``"ambiguous"``), or
            ``"shapenet"`` / ``"kept"``.
    """

    folder: str
    key: str
    path: str
    layout: str
    rotation: tuple
    front: str


def _model_rotation(mesh: trimesh.Trimesh, layout: str, up: str, front: str) -> tuple[np.ndarray, str]:
    if layout in ("v1", "v2") and front == "auto":
        return (SHAPENET_V1_TO_CANONICAL if layout == "v1" else SHAPENET_V2_TO_CANONICAL), "shapenet"
    return canonical_rotation(mesh, "y" if layout in ("v1", "v2") else up, "keep" if front == "keep" else "rule")


def _scan(folder: Path) -> list[tuple[str, Path, str]]:
    """``(key, path, layout)`` of every candidate model under ``folder``, sorted by key."""
    found: dict[str, tuple[Path, str]] = {}
    shapenet_dirs = []
    for d in sorted(p for p in folder.iterdir() if p.is_dir()):
        model = find_model(folder, d.name)
        if model is not None:
            found[model.path.relative_to(folder).as_posix()] = (model.path, model.layout)
            shapenet_dirs.append(d)
    for p in folder.rglob("*"):
        if p.suffix.lower() in MESH_SUFFIXES and p.is_file() and not any(d in p.parents for d in shapenet_dirs):
            found.setdefault(p.relative_to(folder).as_posix(), (p, "file"))
    return [(k, *found[k]) for k in sorted(found)]


@functools.lru_cache(maxsize=16)
def _read_folder(folder: str, up: str, front: str) -> tuple[tuple[MeshModel, ...], tuple[tuple[str, str], ...]]:
    root = Path(folder)
    models, skipped = [], []
    for key, path, layout in _scan(root):
        try:
            mesh = load_mesh(path)
            R, found = _model_rotation(mesh, layout, up, front)
        except (DataError, ValueError) as exc:
            skipped.append((str(path), str(exc)))
            continue
        models.append(MeshModel(folder, key, str(path), layout, tuple(map(tuple, R.tolist())), found))
    return tuple(models), tuple(skipped)


class MeshFolder:
    """The models of a folder of meshes, canonicalised by the rule of the module docstring; items are
    :class:`~objmap.world.shapes.mesh_shape.MeshShape` (repaired, on first use of ``.mesh``).

    Reading the folder loads every file once (to skip unreadable ones and to find each front); the result is
    cached per process for the same folder and settings.

    Args:
        folder: the folder.
        up: ``"auto"`` (default: ``z`` for a ModelNet path, else ``y``), ``"y"`` or ``"z"``.
        front: ``"auto"`` (the rule for loose files, ShapeNet's documented rotation for ShapeNet models),
            ``"rule"`` (the rule for every model) or ``"keep"`` (no front turn).
        repair_resolution: grid points along the longest side for the repair of non-watertight meshes.

    Attributes:
        models: the readable models, sorted by key.
        skipped: ``(file, reason)`` of every file that could not be read.

    Raises:
        DataError: a missing folder, or one without any readable model.
    """

    def __init__(self, folder: str | os.PathLike, up: str = "auto", front: str = "auto", repair_resolution: int = 128):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise DataError(f"{self.folder}: mesh folder not found; expected a folder of .obj/.off/.ply files")
        if front not in ("auto", "rule", "keep"):
            raise ValueError(f"front: expected auto, rule or keep, got {front!r}")
        self.up = folder_up(self.folder, up)
        self.front = front
        self.repair_resolution = int(repair_resolution)
        models, skipped = _read_folder(os.path.abspath(self.folder), self.up, front)
        self.models, self.skipped = list(models), list(skipped)
        if self.skipped:
            names = ", ".join(Path(p).name for p, _ in self.skipped)
            warnings.warn(
                f"{self.folder}: skipped {len(self.skipped)} unreadable file(s): {names}", UserWarning, stacklevel=2
            )
        if not self.models:
            raise DataError(
                f"{self.folder}: no readable model found; expected .obj/.off/.ply files or "
                "<id>/models/model_normalized.obj (ShapeNet)"
            )

    @property
    def keys(self) -> list[str]:
        return [m.key for m in self.models]

    def __len__(self) -> int:
        return len(self.models)

    def __getitem__(self, i: int) -> MeshShape:
        return self.load(self.models[i])

    def load(self, model: MeshModel | str) -> MeshShape:
        """The :class:`MeshShape` of a model (or key) of this folder."""
        if isinstance(model, str):
            by_key = {m.key: m for m in self.models}
            if model not in by_key:
                raise DataError(f"{self.folder / model}: not a readable model of this folder")
            model = by_key[model]
        return _load(model, self.repair_resolution)

    def __repr__(self) -> str:
        return f"MeshFolder({str(self.folder)!r}, models={len(self)}, up={self.up!r}, skipped={len(self.skipped)})"


def _load(model: MeshModel, repair_resolution: int = 128) -> MeshShape:
    return MeshShape(
        load_mesh(model.path), rotation=np.array(model.rotation), source=model.path, repair_resolution=repair_resolution
    )


def load_model(
    folder: str | os.PathLike, key: str, up: str = "auto", front: str = "auto", repair_resolution: int = 128
) -> MeshShape:
    """One model of a folder by key, canonicalised exactly as :class:`MeshFolder` does, without reading the
    rest of the folder (what a cache reader uses to get a model's ground truth back)."""
    folder = Path(folder)
    path = folder / key
    layout = "file"
    if path.name == "model_normalized.obj" and path.parent.name == "models":
        layout = "v2"
    elif path.name == "model.obj" and find_model(folder, path.parent.name) is not None:
        layout = find_model(folder, path.parent.name).layout
    mesh = load_mesh(path)
    R, found = _model_rotation(mesh, layout, folder_up(folder, up), front)
    return MeshShape(mesh, rotation=R, source=path, repair_resolution=repair_resolution)


def read_folders(folders: str | list, up: str = "auto", front: str = "auto") -> list[MeshFolder]:
    """:class:`MeshFolder` of each of ``folders`` (a list, or a comma-separated string)."""
    if isinstance(folders, str):
        folders = [f for f in folders.split(",") if f.strip()]
    return [MeshFolder(f.strip() if isinstance(f, str) else f, up=up, front=front) for f in folders]
