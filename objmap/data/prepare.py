r"""Training sets for the three networks, generated from chair seeds and cached on disk (out of git).

Tasks (each with a settings dataclass; the CLI merges ``key=value`` arguments onto it):

- ``nocs`` (:class:`NocsConfig`, for :math:`F_n`): a chair at a random Sim(3) pose in front of a camera
  (yaw a full circle, a tilt about a random horizontal axis, scale in ``[scale_min, scale_max]``), rendered
  at ``width x height`` without room; the masked depth is back-projected and subsampled / padded to
  ``n_points`` with a ``valid`` mask. ``canonical`` is the exact canonical point of each camera point,
  :math:`x_{can} = (T_{cam,obj}\,\mathrm{diag}(s))^{-1} x_{cam}` (the render's hits are exact on the mesh).
  A fraction ``outlier_fraction`` of the valid points is replaced by outliers: uniform points in the
  object's bounding box padded by ``outlier_bbox_pad`` (a fraction of its extent) or, with probability
  ``outlier_spike_prob``, depth spikes along the point's own ray. ``is_outlier`` flags them, for evaluation
  only (a network must not take it as input); an outlier's ``canonical`` is its camera point mapped by the
  same inverse Sim(3), so the relation above holds for every valid point. With ``depth_noise=true`` the
  points come from the noisy depth and ``canonical`` from the exact hit of the same pixel.
- ``deepsdf`` (:class:`DeepSdfConfig`, for :math:`F_0`): per shape ``n_points`` SDF samples in the DeepSDF
  recipe: surface samples perturbed by two isotropic Gaussians (variances ``sigma2_coarse``,
  ``sigma2_fine``, half each) plus ``uniform_fraction`` uniform samples in the bounding box padded by
  ``uniform_pad``. Raw SDF (canonical units, unclamped: the trainer clamps).
- ``completion`` (:class:`CompletionConfig`, for :math:`F_1`): per shape a pool of ``view_pool`` depth views
  around the chair (azimuths spread over the circle); each of ``samples_per_shape`` observations fuses
  ``n_views`` (uniform in ``[min_views, max_views]``) views consecutive in azimuth (a partial observation)
  into a canonical :class:`~objmap.fusion.tsdf.TSDFVolume` (a cube of side ``volume_size``, ``resolution``
  voxels a side, truncation ``truncation_voxels`` voxels) with ``cam_to_vol`` the Sim(3) camera-to-canonical
  map. Per shape ``n_query`` query points (``query_uniform_fraction`` uniform in the cube, the rest surface
  samples perturbed by :math:`N(0, \text{query_sigma}^2)`) with ground-truth occupancy. Every observation of
  one shape carries that shape's index (its latent code). Keep the truncation below the thickness of the
  chair's parts: a band thicker than a leg or a seat, seen from both sides, pushes the fused zero crossing
  outwards (measured at 32^3 with 5 views: 90% of the crossings within 0.35 voxel of the true surface at
  1.5 voxels of truncation, 0.8 voxel at 2, 1.5 voxels at 3).
- ``pipeline`` (:class:`PipelineConfig`, for the end-to-end training of the object branch,
  :mod:`objmap.training.pipeline`): per shape ``samples_per_shape`` snippets of ``frames`` frames of the chair
  moving on the floor while the camera orbits it, with depth noise: the depth, the chair's mask and the true
  camera-to-canonical Sim(3) of every frame, and ``n_query`` canonical query points with their occupancy (as
  ``completion``'s).

Cache layout: ``OUT/<task>/<split>/shape_<seed>.npz`` (one per shape, written atomically, each holding its
config hash) and ``OUT/<task>/<split>/manifest.json`` written **last** (config, config hash, objmap version,
:data:`FORMAT_VERSION`, files, counts, timings). A rerun skips the shapes whose file exists with the same
hash and format (so an interrupted run resumes); the manifest of the previous run is removed first, so a
cache without a manifest is incomplete. ``shape_index`` is the position of the shape in its split
(``chair_split(split)[shape_index] == shape_seed``), the index of its latent code.

The config hash covers what changes the data: every field except ``split``, ``limit`` and ``workers``.

**Real models** (``shapes=DIR[,DIR...]``): the shapes are the readable models of folders of meshes
(:mod:`objmap.data.mesh_folders`: loose ``.obj``/``.off``/``.ply`` files or ShapeNet model folders, brought into the
canonical frame by its up setting, ``shapes_up`` (``auto``: ``z`` for a ModelNet path), and its front rule, and
repaired to a watertight mesh that gives the SDF and the occupancy) instead of the procedural chairs:
every model of every folder, in folder order and by key (the file path relative to its folder), which is the
shape's ``shape_index``. ``shapes_ratio`` ``r`` in ``(0, 1]`` is the fraction of real models: for ``r < 1`` the
first ``round(n_real (1 - r) / r)`` procedural seeds of ``split`` are interleaved evenly with the real models, so
every ``limit`` prefix holds about that ratio (:func:`shape_items`). With ``shapes``, ``split`` only names the
cache folder: a folder is a split by itself (ModelNet's ``modelnet10/train`` for training, ``modelnet10/test``
for evaluation). A real model's file is ``mesh_<folder index>_<key>.npz``, its arrays hold ``shape_seed = -1``
and ``shape_key``, and its manifest entry ``shape_folder`` / ``shape_key`` (:func:`entry_shape` gives its
ground truth back); the folders, the ratio, ``shapes_up`` and the keys and fronts of the models found are part
of the config hash, so a cache of other shapes is refused. Without ``shapes`` these fields are left out of the
hash and the manifest: procedural caches are unchanged. E.g.::

    python -m objmap.data.prepare task=deepsdf out=.cache/objmap/modelnet shapes=../shared/data/chairs/modelnet10/train
    python -m objmap.data.prepare task=completion out=.cache/objmap/mix shapes=DIR shapes_ratio=0.5

:func:`ensure_cache` is what ``train.py`` runs (the data modules' ``prepare_data``, :mod:`objmap.training.caches`):
it leaves a complete cache with the settings asked for alone, builds a missing one, resumes an interrupted one and
extends a short one (the shapes already written are kept), and refuses, naming the settings, to regenerate shape
files made with other settings unless ``overwrite_cache=True``.

Per-shape generation time (measured with the CLI, defaults, one process on this 2-core machine when it was
quiet; under load from other jobs everything ran 3-10x slower): the chair mesh (``mesh_voxel = 1/256``)
takes ~0.5 s; ``nocs`` 1.1-2.5 s a shape (8 renders at 160 x 120, ~0.1 s each), ``deepsdf`` ~0.6 s (20k
samples: mostly the mesh and the surface sampling), ``completion`` 2-3 s (16 renders, 4 fusions at 32^3;
64^3 costs about the same). Compressed on disk: ``completion`` ~140 KB a shape at 32^3, ~240 KB at 64^3.
Each manifest records the measured mean (``seconds_per_shape``). ``workers=2`` runs shapes in two spawned
processes (each builds its own meshes). Measured again (2026-12, ``limit=2``, first / second shape, load ~1):
``deepsdf`` 1.0 / 0.56 s, ``nocs`` 3.1 / 1.9 s, ``completion`` 4.9 / 3.3 s (:data:`SECONDS_PER_SHAPE`).

CLI::

    python -m objmap.data.prepare task=nocs out=DIR [split=train] [limit=10] [samples_per_shape=4] ...

(a progress bar over the shapes on stderr; the CLI regenerates shape files of other settings, as asked).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import logging
import math
import os
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch
from tqdm import tqdm

import objmap
from objmap.data.frame import DataError
from objmap.fusion import TSDFVolume
from objmap.geometry.camera import backproject_depth, look_at
from objmap.geometry.lie import so3_exp
from objmap.world.render import DepthNoise, SceneObject, default_intrinsics, render
from objmap.world.shapes.chairs import ProceduralChair, chair_split, make_chair

__all__ = [
    "FORMAT_VERSION",
    "TASKS",
    "NocsConfig",
    "DeepSdfConfig",
    "CompletionConfig",
    "PipelineConfig",
    "config_hash",
    "task_dir",
    "make_config",
    "prepare",
    "ensure_cache",
    "entry_seed",
    "entry_shape",
    "shape_items",
    "item_file",
    "SECONDS_PER_SHAPE",
    "generate_nocs_shape",
    "generate_deepsdf_shape",
    "generate_completion_shape",
    "generate_pipeline_shape",
    "main",
]

#: Bumped whenever the arrays stored per shape change meaning or layout.
FORMAT_VERSION = 2  # 2: completion caches hold the partial point cloud (cloud, cloud_valid)
MANIFEST = "manifest.json"
log = logging.getLogger(__name__)
_NOT_HASHED = ("split", "limit", "workers")
_TASK_IDS = {"nocs": 1, "deepsdf": 2, "completion": 3, "pipeline": 4}


# ------------------------------------------------------------------------------------------------ configs
@dataclass
class _Common:
    """Settings shared by every task.

    Attributes:
        split: ``train``, ``val`` or ``test`` (seeds from :func:`~objmap.world.shapes.chairs.chair_split`).
        limit: the first ``limit`` shapes of the split (``None``: all).
        seed: base seed; a shape's generator is ``default_rng([seed, task id, shape seed])``.
        mesh_voxel: marching-cubes spacing of the chair meshes (canonical units).
        workers: processes generating shapes in parallel (1: in this process).
        shapes: folders of real meshes (comma-separated; :mod:`objmap.data.mesh_folders`), ``None``: the
            procedural chairs only (see "Real models" in the module docstring).
        shapes_ratio: the fraction of real models among the shapes, in ``(0, 1]`` (with ``shapes``).
        shapes_up: the up axis of the folders, ``auto`` (``z`` for a ModelNet path), ``y`` or ``z``.
    """

    split: str = "train"
    limit: Optional[int] = None
    seed: int = 0
    mesh_voxel: float = 1.0 / 256
    workers: int = 1
    shapes: Optional[str] = None
    shapes_ratio: float = 1.0
    shapes_up: str = "auto"


@dataclass
class _Camera:
    """Rendering settings: image size, field of view, camera placement around the object.

    Distances are in units of the object's scale ``s`` (the canonical shape has a unit bbox diagonal, so
    ``s`` is the object's metric diagonal); elevations are above the object's horizontal plane.
    """

    width: int = 160
    height: int = 120
    fov_x_deg: float = 60.0
    scale_min: float = 0.8
    scale_max: float = 1.4
    distance_min: float = 1.3
    distance_max: float = 2.5
    elevation_min_deg: float = 0.0
    elevation_max_deg: float = 50.0
    target_jitter: float = 0.05
    depth_noise: bool = False


@dataclass
class NocsConfig(_Camera, _Common):
    """Settings of the ``nocs`` task (see the module docstring)."""

    samples_per_shape: int = 8
    n_points: int = 1024
    min_points: int = 64
    tilt_deg: float = 10.0
    outlier_fraction: float = 0.1
    outlier_spike_prob: float = 0.5
    outlier_bbox_pad: float = 0.2
    spike_min: float = 0.05
    spike_max: float = 0.5
    max_tries: int = 20


@dataclass
class DeepSdfConfig(_Common):
    """Settings of the ``deepsdf`` task (see the module docstring)."""

    n_points: int = 20000
    uniform_fraction: float = 0.1
    sigma2_coarse: float = 0.0025
    sigma2_fine: float = 0.00025
    uniform_pad: float = 0.05


@dataclass
class CompletionConfig(_Camera, _Common):
    """Settings of the ``completion`` task (see the module docstring)."""

    samples_per_shape: int = 4
    min_views: int = 1
    max_views: int = 10
    view_pool: int = 16
    resolution: int = 32
    volume_size: float = 1.1
    truncation_voxels: float = 1.5
    n_query: int = 10000
    query_uniform_fraction: float = 0.5
    query_sigma: float = 0.02
    cloud_points: int = 2048
    views: Optional[str] = None


@dataclass
class PipelineConfig(_Camera, _Common):
    """Settings of the ``pipeline`` task (see the module docstring): snippets for the end-to-end training.

    Each of ``samples_per_shape`` snippets is ``frames`` frames (the training uses the first ``n_frames``,
    uniform in ``[min_frames, frames]``) of the chair moving on the floor (``trans_per_frame`` of its scale and
    ``rot_per_frame_deg`` about the vertical, per frame, in a random direction) and of the camera orbiting it
    (``orbit_deg_per_frame``, at a distance and elevation drawn once per snippet), rendered at ``width x height``
    with Kinect-like depth noise (``depth_noise``).
    """

    depth_noise: bool = True
    samples_per_shape: int = 2
    frames: int = 6
    min_frames: int = 1
    trans_per_frame: float = 0.01
    rot_per_frame_deg: float = 3.0
    orbit_deg_per_frame: float = 3.0
    n_query: int = 4096
    query_uniform_fraction: float = 0.5
    query_sigma: float = 0.02
    volume_size: float = 1.1


TASKS: dict[str, type] = {
    "nocs": NocsConfig,
    "deepsdf": DeepSdfConfig,
    "completion": CompletionConfig,
    "pipeline": PipelineConfig,
}


def _task_of(cfg: Any) -> str:
    for name, cls in TASKS.items():
        if type(cfg) is cls:
            return name
    raise TypeError(f"expected one of {[c.__name__ for c in TASKS.values()]}, got {type(cfg).__name__}")


def validate(cfg: Any) -> None:
    """Raise ``ValueError`` naming the first invalid setting of ``cfg``."""

    def bad(key: str, want: str) -> None:
        raise ValueError(f"{key}: expected {want}, got {getattr(cfg, key)!r}")

    if cfg.split not in ("train", "val", "test"):
        bad("split", "one of train, val, test")
    if cfg.limit is not None and cfg.limit < 1:
        bad("limit", "a positive number of shapes (or null for all)")
    if cfg.workers < 1:
        bad("workers", ">= 1")
    if not cfg.mesh_voxel > 0:
        bad("mesh_voxel", "> 0")
    if cfg.shapes is not None:
        if not 0 < cfg.shapes_ratio <= 1:
            bad("shapes_ratio", "a fraction of real models in (0, 1]")
        if cfg.shapes_up not in ("auto", "y", "z"):
            bad("shapes_up", "one of auto, y, z")
        for folder in _folders(cfg):
            if not Path(folder).is_dir():
                bad("shapes", f"existing folders of meshes ({folder} not found)")
    if isinstance(cfg, _Camera):
        if not 0 < cfg.scale_min <= cfg.scale_max:
            bad("scale_min", "0 < scale_min <= scale_max")
        if not 0.75 < cfg.distance_min <= cfg.distance_max:
            bad("distance_min", "0.75 < distance_min <= distance_max (the camera outside the object)")
        if not -90 < cfg.elevation_min_deg <= cfg.elevation_max_deg < 90:
            bad("elevation_min_deg", "-90 < elevation_min_deg <= elevation_max_deg < 90")
    if isinstance(cfg, NocsConfig):
        if cfg.samples_per_shape < 1:
            bad("samples_per_shape", ">= 1")
        if cfg.n_points < 1 or cfg.min_points < 1:
            bad("n_points", "n_points >= 1 and min_points >= 1")
        if not 0 <= cfg.outlier_fraction < 1:
            bad("outlier_fraction", "a fraction in [0, 1)")
        if not 0 <= cfg.outlier_spike_prob <= 1:
            bad("outlier_spike_prob", "a probability")
        if not 0 < cfg.spike_min <= cfg.spike_max:
            bad("spike_min", "0 < spike_min <= spike_max")
    if isinstance(cfg, DeepSdfConfig):
        if cfg.n_points < 10:
            bad("n_points", ">= 10")
        if not 0 <= cfg.uniform_fraction <= 1:
            bad("uniform_fraction", "a fraction in [0, 1]")
        if not (cfg.sigma2_coarse > 0 and cfg.sigma2_fine > 0):
            bad("sigma2_coarse", "positive variances")
    if isinstance(cfg, CompletionConfig):
        if cfg.samples_per_shape < 1:
            bad("samples_per_shape", ">= 1")
        if cfg.cloud_points < 1:
            bad("cloud_points", ">= 1")
        _fixed_views(cfg)
        if not 1 <= cfg.min_views <= cfg.max_views <= cfg.view_pool:
            bad("max_views", "1 <= min_views <= max_views <= view_pool")
        if cfg.resolution < 4:
            bad("resolution", ">= 4")
        if not (cfg.volume_size > 1.0 and cfg.truncation_voxels > 0):
            bad("volume_size", "a cube larger than the unit-diagonal shape (> 1) and truncation_voxels > 0")
        if not 0 <= cfg.query_uniform_fraction <= 1:
            bad("query_uniform_fraction", "a fraction in [0, 1]")
    if isinstance(cfg, PipelineConfig):
        if cfg.samples_per_shape < 1:
            bad("samples_per_shape", ">= 1")
        if not 1 <= cfg.min_frames <= cfg.frames:
            bad("min_frames", "1 <= min_frames <= frames")
        if cfg.n_query < 1:
            bad("n_query", ">= 1")
        if not 0 <= cfg.query_uniform_fraction <= 1:
            bad("query_uniform_fraction", "a fraction in [0, 1]")
        if not cfg.volume_size > 1.0:
            bad("volume_size", "a cube larger than the unit-diagonal shape (> 1)")
        if cfg.trans_per_frame < 0 or cfg.rot_per_frame_deg < 0 or cfg.orbit_deg_per_frame < 0:
            bad("trans_per_frame", "trans_per_frame, rot_per_frame_deg, orbit_deg_per_frame >= 0")


def _check_task(task: str) -> None:
    if task not in TASKS:
        raise ValueError(f"task: unknown task {task!r}; expected one of {', '.join(TASKS)}")


def make_config(task: str, **settings: Any) -> Any:
    """The validated settings of ``task``: its dataclass's defaults with ``settings`` merged on.

    Values are converted to the field types as the CLI converts its ``key=value`` arguments (``0`` for a float
    field becomes ``0.0``, so the config hash is the CLI's); a list for ``views`` is joined with commas.

    Args:
        task: ``nocs``, ``deepsdf``, ``completion`` or ``pipeline``.
        **settings: fields of :class:`NocsConfig` / :class:`DeepSdfConfig` / :class:`CompletionConfig`
            (``split``, ``limit``, ``seed``, ...).

    Returns:
        The config dataclass.

    Raises:
        ValueError: an unknown task or key, a value of the wrong type, or an invalid setting (named).
    """
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    _check_task(task)
    cls = TASKS[task]
    valid_keys = [f.name for f in dataclasses.fields(cls)]
    unknown = [k for k in settings if k not in valid_keys]
    if unknown:
        raise ValueError(f"unknown key {unknown[0]!r} for task {task}; valid keys: {', '.join(valid_keys)}")
    if isinstance(settings.get("views"), (list, tuple)):  # views=1,1,2,3 on Hydra's command line is a list
        settings = {**settings, "views": ",".join(str(v) for v in settings["views"])}
    if isinstance(settings.get("shapes"), (list, tuple)):  # shapes=A,B on the command line is a list
        settings = {**settings, "shapes": ",".join(str(v) for v in settings["shapes"])}
    try:
        cfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(cls), settings))
    except OmegaConfBaseException as e:
        key = getattr(e, "full_key", None)
        raise ValueError(f"bad setting {key or ''} for task {task}: {str(e).splitlines()[0]}") from None
    validate(cfg)
    return cfg


_SHAPES_FIELDS = ("shapes", "shapes_ratio", "shapes_up")


def _config_dict(cfg: Any) -> dict:
    """The settings as a dict; without the ``shapes*`` fields when ``shapes`` is not set (so procedural caches
    keep the hash and manifest they had before those fields existed)."""
    d = dataclasses.asdict(cfg)
    if d.get("shapes") is None:
        for k in _SHAPES_FIELDS:
            d.pop(k, None)
    return d


def _hashed_fields(cfg: Any) -> dict:
    return {k: v for k, v in sorted(_config_dict(cfg).items()) if k not in _NOT_HASHED}


def config_hash(cfg: Any) -> str:
    """Hash (16 hex digits) of the task and every setting that changes the data (not split/limit/workers).

    With ``shapes``, the folders, the ratio, the up setting and the keys (and fronts) of the models found
    in the folders are part of it, so a cache of other shapes is refused."""
    payload = {"task": _task_of(cfg), "format": FORMAT_VERSION, **_hashed_fields(cfg)}
    if cfg.shapes is not None:
        models = [f"{m.key}:{m.front}" for folder in _mesh_folders(cfg) for m in folder.models]
        payload["shapes_models"] = hashlib.sha256("\n".join(models).encode()).hexdigest()
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


def task_dir(out: str | os.PathLike, task: str, split: str) -> Path:
    """``out/<task>/<split>``, the folder of one cache."""
    return Path(out) / task / split


def prepare_command(task: str, out: str | os.PathLike, split: str, cfg: Any = None) -> str:
    """The command line that (re)builds a cache, with the settings of ``cfg`` that differ from the defaults."""
    args = [f"task={task}", f"out={out}", f"split={split}"]
    if cfg is not None:
        default = dataclasses.asdict(type(cfg)())
        for k, v in _config_dict(cfg).items():
            if k != "split" and v != default[k]:
                args.append(f"{k}={'null' if v is None else v}")
    return "python -m objmap.data.prepare " + " ".join(args)


# ------------------------------------------------------------------------------------------------ helpers
@functools.lru_cache(maxsize=4)
def _chair(seed: int, voxel: float) -> ProceduralChair:
    chair = make_chair(seed, voxel=voxel)
    _ = chair.mesh  # build once, cached on the object
    return chair


# ------------------------------------------------------------------------------------------------ real models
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


def _rng(cfg: Any, shape_seed: int) -> np.random.Generator:
    return np.random.default_rng([int(cfg.seed), _TASK_IDS[_task_of(cfg)], int(shape_seed)])


def _rot(axis_angle: np.ndarray) -> np.ndarray:
    return so3_exp(torch.as_tensor(axis_angle, dtype=torch.float64)).numpy()


def _camera_pose(cfg: _Camera, rng: np.random.Generator, s: float, azimuth: float) -> np.ndarray:
    """Camera-to-world :math:`(4, 4)` looking at the object (at the world origin, y up) from ``azimuth``."""
    el = math.radians(rng.uniform(cfg.elevation_min_deg, cfg.elevation_max_deg))
    dist = rng.uniform(cfg.distance_min, cfg.distance_max) * s
    eye = dist * np.array([math.cos(el) * math.sin(azimuth), math.sin(el), math.cos(el) * math.cos(azimuth)])
    target = rng.uniform(-1, 1, 3) * cfg.target_jitter * s
    T = look_at(torch.as_tensor(eye), torch.as_tensor(target), torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))
    return T.numpy()


def _render_object(cfg: _Camera, chair: ProceduralChair, T_wo: np.ndarray, s: float, T_wc: np.ndarray, rng):
    K = default_intrinsics(cfg.width, cfg.height, cfg.fov_x_deg)
    obj = SceneObject(chair.mesh, T_wo, scale=s, instance_id=1, cls="chair")
    noise = DepthNoise() if cfg.depth_noise else None
    out = render(None, [obj], [], K, T_wc, cfg.width, cfg.height, noise=noise, rng=rng)
    return out, K


def _backproject(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera points :math:`(H, W, 3)` float64 of a depth map."""
    pts, _ = backproject_depth(torch.as_tensor(depth, dtype=torch.float64), torch.as_tensor(K))
    return pts.numpy()


# ------------------------------------------------------------------------------------------------ nocs
def generate_nocs_shape(cfg: NocsConfig, shape_seed: int, shape_index: int) -> dict[str, np.ndarray]:
    """The ``nocs`` arrays of one shape (``samples_per_shape`` samples); see the module docstring.

    Returns:
        ``points`` :math:`(S, N, 3)` float32 camera frame, ``canonical`` :math:`(S, N, 3)` float32,
        ``valid`` / ``is_outlier`` :math:`(S, N)` bool, ``R`` :math:`(S, 3, 3)`, ``t`` :math:`(S, 3)`,
        ``s`` :math:`(S,)` float64 (the object pose in the camera: :math:`x_{cam} = s R x_{can} + t`), ``K``
        :math:`(3, 3)`, ``shape_seed``, ``shape_index``.
    """
    rng = _rng(cfg, _item_seed(shape_seed))
    chair = _shape(cfg, shape_seed)
    lo, hi = chair.bounds
    pad = cfg.outlier_bbox_pad * (hi - lo)
    S, N = cfg.samples_per_shape, cfg.n_points
    out = dict(
        points=np.zeros((S, N, 3), np.float32),
        canonical=np.zeros((S, N, 3), np.float32),
        valid=np.zeros((S, N), bool),
        is_outlier=np.zeros((S, N), bool),
        R=np.zeros((S, 3, 3)),
        t=np.zeros((S, 3)),
        s=np.zeros(S),
    )
    K = default_intrinsics(cfg.width, cfg.height, cfg.fov_x_deg)
    for i in range(S):
        for _ in range(cfg.max_tries):
            s = rng.uniform(cfg.scale_min, cfg.scale_max)
            yaw = rng.uniform(0, 2 * math.pi)
            phi = rng.uniform(0, 2 * math.pi)
            tilt = math.radians(rng.uniform(-cfg.tilt_deg, cfg.tilt_deg))
            R_wo = _rot(tilt * np.array([math.cos(phi), 0.0, math.sin(phi)])) @ _rot(np.array([0.0, yaw, 0.0]))
            T_wo = np.eye(4)
            T_wo[:3, :3] = R_wo
            T_wc = _camera_pose(cfg, rng, s, rng.uniform(0, 2 * math.pi))
            res, _ = _render_object(cfg, chair, T_wo, s, T_wc, rng)
            mask = (res.instance == 1) & (res.depth > 0) & (res.depth_exact > 0)
            if mask.sum() >= cfg.min_points:
                break
        else:
            raise RuntimeError(f"nocs: shape {shape_seed}: fewer than {cfg.min_points} points in {cfg.max_tries} views")
        T_co = np.linalg.inv(T_wc) @ T_wo
        R, t = T_co[:3, :3], T_co[:3, 3]
        x_cam = _backproject(res.depth, K)[mask]
        x_exact = _backproject(res.depth_exact, K)[mask]
        n_valid = min(N, len(x_cam))
        sel = rng.choice(len(x_cam), n_valid, replace=False)
        pts, exact = x_cam[sel], x_exact[sel]
        can = (exact - t) @ R / s
        # outliers
        n_out = int(round(cfg.outlier_fraction * n_valid))
        out_idx = rng.choice(n_valid, n_out, replace=False)
        spike = rng.random(n_out) < cfg.outlier_spike_prob
        for j, is_spike in zip(out_idx, spike):
            if is_spike:
                z = pts[j, 2]
                dz = rng.uniform(cfg.spike_min, cfg.spike_max) * s * rng.choice([-1.0, 1.0])
                z_new = max(z + dz, 0.5 * z)
                pts[j] = pts[j] * (z_new / z)
            else:
                p = rng.uniform(lo - pad, hi + pad)
                pts[j] = s * (R @ p) + t
            can[j] = (pts[j] - t) @ R / s
        out["points"][i, :n_valid] = pts
        out["canonical"][i, :n_valid] = can
        out["valid"][i, :n_valid] = True
        out["is_outlier"][i, out_idx] = True
        out["R"][i], out["t"][i], out["s"][i] = R, t, s
    out.update(K=K, **_ids(shape_seed, shape_index))
    return out


# ------------------------------------------------------------------------------------------------ deepsdf
def generate_deepsdf_shape(cfg: DeepSdfConfig, shape_seed: int, shape_index: int) -> dict[str, np.ndarray]:
    """The ``deepsdf`` arrays of one shape.

    Returns:
        ``points`` :math:`(P, 3)` float32 canonical, ``sdf`` :math:`(P,)` float32 (raw, the exact SDF at the
        stored float32 points), ``kind`` :math:`(P,)` uint8 (0: coarse near-surface, 1: fine near-surface,
        2: uniform), ``shape_seed``, ``shape_index``.
    """
    rng = _rng(cfg, _item_seed(shape_seed))
    chair = _shape(cfg, shape_seed)
    n_uni = int(round(cfg.uniform_fraction * cfg.n_points))
    n_near = cfg.n_points - n_uni
    n_coarse = n_near // 2
    n_fine = n_near - n_coarse
    surf, _ = chair.sample_surface(n_near, seed=int(rng.integers(2**31)), dtype=torch.float64)
    surf = surf.numpy()
    sig = np.concatenate([np.full(n_coarse, math.sqrt(cfg.sigma2_coarse)), np.full(n_fine, math.sqrt(cfg.sigma2_fine))])
    near = surf + rng.normal(size=surf.shape) * sig[:, None]
    lo, hi = chair.bounds
    uni = rng.uniform(lo - cfg.uniform_pad, hi + cfg.uniform_pad, (n_uni, 3))
    points = np.concatenate([near, uni]).astype(np.float32)
    kind = np.concatenate([np.zeros(n_coarse), np.ones(n_fine), np.full(n_uni, 2)]).astype(np.uint8)
    sdf = chair.sdf(torch.as_tensor(points, dtype=torch.float64)).numpy().astype(np.float32)
    return dict(points=points, sdf=sdf, kind=kind, **_ids(shape_seed, shape_index))


# ------------------------------------------------------------------------------------------------ completion
def _fixed_views(cfg: CompletionConfig) -> list[int]:
    """The view counts of ``cfg.views`` (``"1,2,5,10"``: one observation per count), or ``[]``."""
    if cfg.views is None:
        return []
    try:
        counts = [int(v) for v in str(cfg.views).replace(" ", "").split(",") if v]
    except ValueError:
        counts = []
    if not counts or any(not 1 <= n <= cfg.view_pool for n in counts):
        raise ValueError(
            f"views: expected comma-separated view counts in [1, view_pool={cfg.view_pool}], got {cfg.views!r}"
        )
    return counts


def generate_completion_shape(cfg: CompletionConfig, shape_seed: int, shape_index: int) -> dict[str, np.ndarray]:
    r"""The ``completion`` arrays of one shape (``samples_per_shape`` observations).

    Returns:
        ``tsdf`` / ``weight`` :math:`(S, R, R, R)` float16 (canonical volume, conventions of
        :mod:`objmap.fusion.tsdf`), ``n_views`` :math:`(S,)`, ``view_ids`` :math:`(S, max\_views)` (into
        the pool, -1 padded), ``cam_to_vol`` :math:`(P, 4, 4)` float64 (Sim(3) of each pool view),
        ``K``, ``scale`` (the object's metric scale), ``points`` :math:`(Q, 3)` float32 canonical query
        points, ``occ`` :math:`(Q,)` bool, ``truncation``, ``volume_size``, ``shape_seed``, ``shape_index``.
    """
    rng = _rng(cfg, _item_seed(shape_seed))
    chair = _shape(cfg, shape_seed)
    s = rng.uniform(cfg.scale_min, cfg.scale_max)
    T_wo = np.eye(4)  # the world is the canonical frame scaled by s
    P = cfg.view_pool
    az0 = rng.uniform(0, 2 * math.pi)
    depths, masks, cam_to_vol = [], [], np.zeros((P, 4, 4))
    for k in range(P):
        az = az0 + 2 * math.pi * (k + rng.uniform(-0.4, 0.4)) / P
        T_wc = _camera_pose(cfg, rng, s, az)
        res, K = _render_object(cfg, chair, T_wo, s, T_wc, rng)
        depths.append(torch.as_tensor(res.depth, dtype=torch.float32))
        masks.append(torch.as_tensor(res.instance == 1))
        A = np.diag([1 / s] * 3 + [1.0])  # canonical = world / s
        cam_to_vol[k] = A @ T_wc
    R = cfg.resolution
    trunc = cfg.truncation_voxels * cfg.volume_size / R
    fixed = _fixed_views(cfg)
    S = len(fixed) if fixed else cfg.samples_per_shape
    tsdf = np.zeros((S, R, R, R), np.float16)
    weight = np.zeros((S, R, R, R), np.float16)
    n_views = np.zeros(S, np.int64)
    view_ids = np.full((S, max(fixed) if fixed else cfg.max_views), -1, np.int64)
    C = cfg.cloud_points
    cloud = np.zeros((S, C, 3), np.float32)
    cloud_valid = np.zeros((S, C), bool)
    view_points = []
    for k in range(P):
        pts = _backproject(depths[k].numpy().astype(np.float64), K)[masks[k].numpy() & (depths[k].numpy() > 0)]
        view_points.append(pts @ cam_to_vol[k][:3, :3].T + cam_to_vol[k][:3, 3])
    for j in range(S):
        n = fixed[j] if fixed else int(rng.integers(cfg.min_views, cfg.max_views + 1))
        ids = (int(rng.integers(P)) + np.arange(n)) % P
        vol = TSDFVolume(R, cfg.volume_size, trunc)
        for k in ids:
            vol.integrate(depths[k], torch.as_tensor(K), torch.as_tensor(cam_to_vol[k]), mask=masks[k])
        tsdf[j], weight[j] = vol.tsdf.numpy(), vol.weight.numpy()
        n_views[j], view_ids[j, :n] = n, ids
        acc = np.concatenate([view_points[k] for k in ids])
        if len(acc):
            sel = rng.choice(len(acc), min(C, len(acc)), replace=False)
            cloud[j, : len(sel)], cloud_valid[j, : len(sel)] = acc[sel], True
    points, occ = _occupancy_queries(cfg, chair, rng, cfg.volume_size / 2)
    return dict(
        tsdf=tsdf,
        weight=weight,
        n_views=n_views,
        view_ids=view_ids,
        cam_to_vol=cam_to_vol,
        K=K,
        scale=np.float64(s),
        points=points,
        occ=occ,
        cloud=cloud,
        cloud_valid=cloud_valid,
        truncation=np.float64(trunc),
        volume_size=np.float64(cfg.volume_size),
        **_ids(shape_seed, shape_index),
    )


def _occupancy_queries(cfg, chair, rng, half: float) -> tuple[np.ndarray, np.ndarray]:
    """``n_query`` canonical query points (``query_uniform_fraction`` uniform in the cube of half side ``half``,
    the rest surface samples perturbed by ``query_sigma``) and their ground-truth occupancy."""
    n_uni = int(round(cfg.query_uniform_fraction * cfg.n_query))
    surf, _ = chair.sample_surface(cfg.n_query - n_uni, seed=int(rng.integers(2**31)), dtype=torch.float64)
    near = surf.numpy() + rng.normal(size=surf.shape) * cfg.query_sigma
    points = np.concatenate([rng.uniform(-half, half, (n_uni, 3)), near]).astype(np.float32)
    return points, chair.occupancy(torch.as_tensor(points, dtype=torch.float64)).numpy()


def generate_pipeline_shape(cfg: PipelineConfig, shape_seed: int, shape_index: int) -> dict[str, np.ndarray]:
    r"""The ``pipeline`` arrays of one shape (``samples_per_shape`` snippets of a moving chair and camera).

    Returns:
        ``depth`` :math:`(S, T, H, W)` float16 metres (noisy; 0 = none), ``mask`` :math:`(S, T, H, W)` bool
        (the chair's pixels), ``cam_to_vol`` :math:`(S, T, 4, 4)` float64 (the true camera-to-canonical Sim(3)
        of each frame), ``n_frames`` :math:`(S,)`, ``K``, ``scale``, ``points`` :math:`(Q, 3)` float32
        canonical query points with ``occ`` :math:`(Q,)` bool, ``volume_size``, ``shape_seed``, ``shape_index``.
    """
    rng = _rng(cfg, _item_seed(shape_seed))
    chair = _shape(cfg, shape_seed)
    S, T = cfg.samples_per_shape, cfg.frames
    depth = np.zeros((S, T, cfg.height, cfg.width), np.float16)
    mask = np.zeros((S, T, cfg.height, cfg.width), bool)
    cam_to_vol = np.zeros((S, T, 4, 4))
    n_frames = rng.integers(cfg.min_frames, T + 1, S)
    s = rng.uniform(cfg.scale_min, cfg.scale_max)
    up = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    K = None
    for j in range(S):
        el = math.radians(rng.uniform(cfg.elevation_min_deg, cfg.elevation_max_deg))
        dist = rng.uniform(cfg.distance_min, cfg.distance_max) * s
        az0, yaw0 = rng.uniform(0, 2 * math.pi, 2)
        orbit, spin = np.radians(rng.uniform(-1, 1, 2) * [cfg.orbit_deg_per_frame, cfg.rot_per_frame_deg])
        heading = rng.uniform(0, 2 * math.pi)
        step = cfg.trans_per_frame * s * np.array([math.cos(heading), 0.0, math.sin(heading)])
        target = rng.uniform(-1, 1, 3) * cfg.target_jitter * s
        for k in range(T):
            T_wo = np.eye(4)
            T_wo[:3, :3] = _rot(np.array([0.0, yaw0 + k * spin, 0.0]))
            T_wo[:3, 3] = (k - (T - 1) / 2) * step
            az = az0 + k * orbit
            eye = dist * np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
            T_wc = look_at(torch.as_tensor(eye), torch.as_tensor(target), up).numpy()
            res, K = _render_object(cfg, chair, T_wo, s, T_wc, rng)
            depth[j, k], mask[j, k] = res.depth, res.instance == 1
            T_ow = np.linalg.inv(T_wo)
            cam_to_vol[j, k] = np.diag([1 / s] * 3 + [1.0]) @ T_ow @ T_wc  # canonical = T_wo^-1 world / s
    points, occ = _occupancy_queries(cfg, chair, rng, cfg.volume_size / 2)
    return dict(
        depth=depth, mask=mask, cam_to_vol=cam_to_vol, n_frames=n_frames, K=K, scale=np.float64(s),
        points=points, occ=occ, volume_size=np.float64(cfg.volume_size), **_ids(shape_seed, shape_index),
    )  # fmt: skip


_GENERATORS = {
    "nocs": generate_nocs_shape,
    "deepsdf": generate_deepsdf_shape,
    "completion": generate_completion_shape,
    "pipeline": generate_pipeline_shape,
}
_N_SAMPLES = {
    "nocs": lambda a: len(a["R"]),
    "deepsdf": lambda a: 1,
    "completion": lambda a: len(a["n_views"]),
    "pipeline": lambda a: len(a["n_frames"]),
}


# ------------------------------------------------------------------------------------------------ cache
def shape_file(seed: int) -> str:
    return f"shape_{int(seed):05d}.npz"


def _meta(cfg: Any) -> str:
    return json.dumps({"format_version": FORMAT_VERSION, "config_hash": config_hash(cfg)})


def _existing_ok(path: Path, cfg: Any) -> int | None:
    """The sample count of an existing shape file made with the same format and config, else ``None``."""
    if not path.is_file():
        return None
    try:
        with np.load(path) as z:
            if str(z["meta"]) != _meta(cfg):
                return None
            return int(z["n_samples"])
    except Exception:  # a truncated or foreign file: regenerate it
        return None


def _generate_one(args: tuple) -> tuple[str, int, int, float, bool]:
    cfg, directory, index, seed = args
    path = Path(directory) / item_file(seed)
    n = _existing_ok(path, cfg)
    if n is not None:
        return path.name, seed, index, 0.0, False
    t0 = time.perf_counter()
    arrays = _GENERATORS[_task_of(cfg)](cfg, seed, index)
    n = _N_SAMPLES[_task_of(cfg)](arrays)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp.npz")  # per process: two builders never share one
    np.savez_compressed(tmp, meta=np.array(_meta(cfg)), n_samples=np.int64(n), **arrays)
    os.replace(tmp, path)
    return path.name, seed, index, time.perf_counter() - t0, True


def _init_worker() -> None:
    torch.set_num_threads(1)


def prepare(cfg: Any, out: str | os.PathLike, progress: bool = False) -> dict:
    """Generate (or resume) the cache of ``cfg``'s task and split under ``out``; write the manifest last.

    A shape whose file exists with the same config hash and format is kept (so an interrupted run resumes);
    any other file of the shapes asked for is regenerated (:func:`ensure_cache` refuses to do that to a file
    made with other settings unless told to).

    Args:
        cfg: a :class:`NocsConfig`, :class:`DeepSdfConfig` or :class:`CompletionConfig`.
        out: the cache root (``out/<task>/<split>/`` is written).
        progress: show a progress bar (tqdm, on stderr) over the shapes.

    Returns:
        The manifest (also written to ``out/<task>/<split>/manifest.json``) with ``generated`` and
        ``skipped`` counts of this run added.
    """
    validate(cfg)
    task = _task_of(cfg)
    directory = task_dir(out, task, cfg.split)
    directory.mkdir(parents=True, exist_ok=True)
    manifest_path = directory / MANIFEST
    if manifest_path.exists():
        manifest_path.unlink()  # the cache is incomplete until this run's manifest is written
    seeds = shape_items(cfg)
    jobs = [(cfg, str(directory), i, seed) for i, seed in enumerate(seeds)]
    done = {i for i, seed in enumerate(seeds) if _existing_ok(directory / item_file(seed), cfg) is not None}
    results = [(item_file(seed), seed, i, 0.0, False) for i, seed in enumerate(seeds) if i in done]
    todo = [job for job in jobs if job[2] not in done]
    bar = tqdm(
        total=len(jobs),
        initial=len(done),
        desc=f"{task}/{cfg.split}",
        unit="shape",
        disable=not progress,
        file=sys.stderr,
        dynamic_ncols=True,
    )
    with bar:
        if cfg.workers > 1 and len(todo) > 1:
            import multiprocessing as mp

            with mp.get_context("spawn").Pool(cfg.workers, initializer=_init_worker) as pool:
                for r in pool.imap(_generate_one, todo):
                    results.append(r)
                    bar.update()
        else:
            for job in todo:
                results.append(_generate_one(job))
                bar.update()
    results.sort(key=lambda r: r[2])
    files = []
    for name, seed, index, _, _ in results:
        with np.load(directory / name) as z:
            n = int(z["n_samples"])
        if _is_real(seed):
            entry = {"file": name, "shape_seed": -1, "shape_folder": seed[1].folder, "shape_key": seed[1].key}
            files.append({**entry, "shape_index": int(index), "n_samples": n})
        else:
            files.append({"file": name, "shape_seed": int(seed), "shape_index": int(index), "n_samples": n})
    times = [r[3] for r in results if r[4]]
    manifest = {
        "task": task,
        "split": cfg.split,
        "format_version": FORMAT_VERSION,
        "objmap_version": objmap.__version__,
        "config": _config_dict(cfg),
        "config_hash": config_hash(cfg),
        "files": files,
        "counts": {"shapes": len(files), "samples": sum(f["n_samples"] for f in files)},
        "seconds_per_shape": (sum(times) / len(times)) if times else None,
    }
    tmp = manifest_path.with_name(f"{MANIFEST}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(manifest, indent=2))
    os.replace(tmp, manifest_path)
    return {**manifest, "generated": sum(r[4] for r in results), "skipped": sum(not r[4] for r in results)}


#: Seconds to generate one shape with each task's default settings, measured with the CLI (``limit=2``, one
#: process, ``OMP_NUM_THREADS=1``) on the 2-core AMD EPYC (KVM) machine of the README, lightly loaded; the
#: first shape of a run costs more (imports, first mesh). Used only for the estimate :func:`ensure_cache` logs.
SECONDS_PER_SHAPE = {"deepsdf": 0.8, "nocs": 2.5, "completion": 4.0, "pipeline": 3.0}


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _settings_diff(theirs: dict, cfg: Any) -> str:
    diff = [
        f"{k}: cache {theirs.get(k)!r} vs asked {v!r}" for k, v in _hashed_fields(cfg).items() if theirs.get(k) != v
    ]
    return "; ".join(diff) or "config hash differs"


def _file_meta(path: Path) -> str | None:
    """The ``meta`` of a shape file (``None``: no file, or one that cannot be read: safe to regenerate)."""
    if not path.is_file():
        return None
    try:
        with np.load(path) as z:
            return str(z["meta"])
    except Exception:
        return None


def _duration(seconds: float) -> str:
    return (
        f"{seconds:.0f} s"
        if seconds < 90
        else f"{seconds / 60:.0f} min"
        if seconds < 5400
        else f"{seconds / 3600:.1f} h"
    )


def ensure_cache(
    task: str,
    root: str | os.PathLike,
    split: str = "train",
    limit: int | None = None,
    *,
    build_missing: bool = True,
    overwrite_cache: bool = False,
    progress: bool = True,
    **settings: Any,
) -> dict:
    """Make sure the cache of ``task`` / ``split`` under ``root`` holds the first ``limit`` shapes made with
    ``settings``, building or extending it with :func:`prepare` (the code of the CLI) when it does not.

    - A complete cache with the same settings and at least ``limit`` shapes: nothing is done.
    - No cache, an interrupted one (no manifest) or one with fewer shapes, with the same settings: the missing
      shapes are generated (with a progress bar), the others kept, so an interrupted build continues where it
      stopped; a line is logged with the number of shapes to generate and a rough time
      (:data:`SECONDS_PER_SHAPE`, or the cache's own measured time).
    - Shape files made with other settings or an older format where the asked shapes go: refused (a
      :class:`~objmap.data.frame.DataError` naming the differing settings and the fix) unless
      ``overwrite_cache``, which regenerates them. Nothing is ever deleted otherwise.

    Args:
        task: ``nocs``, ``deepsdf``, ``completion`` or ``pipeline``.
        root: the cache root (the ``out=`` of the CLI).
        split: ``train``, ``val`` or ``test``.
        limit: the number of shapes needed, the first of the split (``None``: the whole split).
        build_missing: generate what is missing; ``False``: raise a ``DataError`` naming the command instead.
        overwrite_cache: regenerate shape files made with other settings (the data there is replaced).
        progress: show a progress bar while generating.
        **settings: the task's settings (see :func:`make_config`), e.g. ``seed=1``, ``n_points=5000``,
            ``workers=2`` (processes; not part of the data's settings).

    Returns:
        The cache's manifest (with ``generated`` / ``skipped`` counts when this call built anything).

    Raises:
        DataError: the cache is missing or short and ``build_missing`` is false, or it was made with other
            settings (and ``overwrite_cache`` is false); one line naming the folder, the cause and the fix.
        ValueError: an unknown or invalid setting, or a ``limit`` beyond the split.
    """
    cfg = make_config(task, split=split, limit=limit, **settings)
    seeds = shape_items(dataclasses.replace(cfg, limit=None))
    if limit is not None and limit > len(seeds):
        raise ValueError(f"limit: the {split} split has {len(seeds)} shapes, asked for {limit}")
    seeds = seeds if limit is None else seeds[:limit]
    directory = task_dir(root, task, split)
    fix = prepare_command(task, root, split, cfg)
    manifest = _read_json(directory / MANIFEST)
    same = manifest is not None and manifest.get("config_hash") == config_hash(cfg) and manifest.get("task") == task
    if same:
        listed = [f["file"] for f in manifest.get("files", [])]
        if set(map(item_file, seeds)) <= set(listed) and all((directory / f).is_file() for f in listed):
            return manifest
        # keep every shape the manifest listed in the rebuilt one
        cfg = dataclasses.replace(cfg, limit=max(len(seeds), len(listed)))
    ours = _meta(cfg)
    metas = {item_file(seed): _file_meta(directory / item_file(seed)) for seed in seeds}
    foreign = [seed for seed, m in metas.items() if m is not None and m != ours]
    n_todo = sum(m != ours for m in metas.values())
    if foreign and not overwrite_cache:
        if manifest is not None and manifest.get("format_version") == FORMAT_VERSION and not same:
            why = f"built with other settings ({_settings_diff(manifest.get('config', {}), cfg)})"
        elif manifest is not None and manifest.get("format_version") != FORMAT_VERSION:
            why = f"stale cache (format version {manifest.get('format_version')}, this code writes {FORMAT_VERSION})"
        else:
            why = f"{len(foreign)} shape files made with other settings or another format (no manifest to name them)"
        raise DataError(
            f"{directory}: {why}; not overwritten: ask for the cache's settings, use another root, set "
            f"overwrite_cache=true to regenerate its {len(foreign)} shapes, or rebuild it with `{fix}`"
        )
    if not build_missing:
        what = "no cache" if not directory.is_dir() else f"{n_todo} of the {len(seeds)} shapes asked for are missing"
        raise DataError(
            f"{directory}: {what} for task {task!r}, split {split!r} (build_missing=false); build it with `{fix}`"
        )
    per_shape = (manifest or {}).get("seconds_per_shape") if same else None
    source = "as measured for this cache" if per_shape else "for the default settings on a 2-core machine"
    per_shape = per_shape or SECONDS_PER_SHAPE[task]
    workers = max(1, min(cfg.workers, os.cpu_count() or 1))
    log.info(
        "%s/%s cache %s: generating %d of %d shapes (%d kept), about %.1f s a shape (%s) -> ~%s%s; an "
        "interrupted build resumes where it stopped (build_missing=false turns building off)",
        task,
        split,
        directory,
        n_todo,
        len(seeds),
        len(seeds) - n_todo,
        per_shape,
        source,
        _duration(n_todo * per_shape / workers),
        f" on {workers} processes" if workers > 1 else "",
    )
    if foreign:
        log.warning(
            "%s: overwriting %d shape files made with other settings (overwrite_cache=true)", directory, len(foreign)
        )
    return prepare(cfg, root, progress=progress)


def read_manifest(root: str | os.PathLike, task: str, split: str, cfg: Any = None) -> tuple[Path, dict]:
    """The folder and manifest of a cache, checked: present, complete, current format, same config.

    Args:
        root: the cache root (the ``out=`` of the prepare command).
        task, split: which cache.
        cfg: the settings the caller expects (``None``: accept any config of the current format).

    Raises:
        DataError: missing cache or manifest, stale format or objmap version, another config, a listed file
            missing; the message names the folder and the command that rebuilds it.
    """
    if task not in TASKS:
        raise ValueError(f"task: expected one of {sorted(TASKS)}, got {task!r}")
    directory = task_dir(root, task, split)
    fix = prepare_command(task, root, split, cfg)
    path = directory / MANIFEST
    if not path.is_file():
        what = "no cache" if not directory.is_dir() else "no manifest.json (generation incomplete or interrupted)"
        raise DataError(f"{directory}: {what} for task {task!r}, split {split!r}; build it with `{fix}`")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DataError(f"{path}: unreadable manifest ({e}); rebuild the cache with `{fix}`") from None
    if manifest.get("format_version") != FORMAT_VERSION or manifest.get("task") != task:
        raise DataError(
            f"{path}: stale cache (format version {manifest.get('format_version')}, this code reads "
            f"{FORMAT_VERSION}); rebuild it with `{fix}`"
        )
    if cfg is not None and manifest.get("config_hash") != config_hash(cfg):
        theirs = manifest.get("config", {})
        diff = [
            f"{k}: cache {theirs.get(k)!r} vs asked {v!r}" for k, v in _hashed_fields(cfg).items() if theirs.get(k) != v
        ]
        raise DataError(
            f"{path}: stale cache, built with other settings ({'; '.join(diff) or 'config hash differs'}); "
            f"rebuild it with `{fix}`"
        )
    for f in manifest.get("files", []):
        if not (directory / f["file"]).is_file():
            raise DataError(f"{directory / f['file']}: listed in the manifest but missing; rebuild with `{fix}`")
    return directory, manifest


# ------------------------------------------------------------------------------------------------ CLI
_USAGE = (
    "usage: python -m objmap.data.prepare task=nocs|deepsdf|completion|pipeline out=DIR [key=value ...]\n"
    "  keys per task: see objmap.data.prepare.NocsConfig / DeepSdfConfig / CompletionConfig / PipelineConfig"
)


def parse_args(argv: list[str]) -> tuple[Any, str]:
    """``(config, out)`` from ``key=value`` arguments; ``ValueError`` with a clear message on a bad one."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    task = out = None
    rest = []
    for a in argv:
        if "=" not in a:
            raise ValueError(f"argument {a!r}: expected key=value")
        k, v = a.split("=", 1)
        if k == "task":
            task = v
        elif k == "out":
            out = v
        else:
            rest.append(a)
    if task is None or out is None:
        raise ValueError("task= and out= are required")
    _check_task(task)
    valid_keys = [f.name for f in dataclasses.fields(TASKS[task])]
    for a in rest:
        if a.split("=", 1)[0] not in valid_keys:
            raise ValueError(f"unknown key {a.split('=', 1)[0]!r} for task {task}; valid keys: {', '.join(valid_keys)}")
    try:
        settings = OmegaConf.to_container(OmegaConf.from_dotlist(rest))
    except OmegaConfBaseException as e:
        raise ValueError(f"bad arguments for task {task}: {str(e).splitlines()[0]}") from None
    return make_config(task, **settings), out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print(_USAGE)
        return 0 if argv else 2
    try:
        cfg, out = parse_args(argv)
    except ValueError as e:
        from objmap.cli import fail, one_line

        return fail("objmap.data.prepare", f"{e}; {one_line(_USAGE)}")
    t0 = time.perf_counter()
    m = prepare(cfg, out, progress=True)
    print(
        f"{m['task']}/{m['split']}: {m['counts']['shapes']} shapes, {m['counts']['samples']} samples "
        f"({m['generated']} generated, {m['skipped']} cached) in {time.perf_counter() - t0:.1f} s -> "
        f"{task_dir(out, m['task'], m['split'])}"
    )
    return 0


if __name__ == "__main__":
    from objmap.cli import run_main

    sys.exit(run_main("objmap.data.prepare", main))
