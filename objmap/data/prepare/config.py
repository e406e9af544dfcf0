r"""The settings of the training-set caches: one dataclass per task, their checks, and the config hash.

The hash covers what changes the data: every field except ``split``, ``limit`` and ``workers`` (and the
``shapes*`` fields only when ``shapes`` is set), plus the task and :data:`FORMAT_VERSION`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

from objmap.data.prepare.shapes import _folders, _mesh_folders

__all__ = [
    "FORMAT_VERSION",
    "TASKS",
    "NocsConfig",
    "DeepSdfConfig",
    "CompletionConfig",
    "PipelineConfig",
    "validate",
    "make_config",
    "config_hash",
    "task_dir",
    "prepare_command",
]


#: Bumped whenever the arrays stored per shape change meaning or layout.
FORMAT_VERSION = 2  # 2: completion caches hold the partial point cloud (cloud, cloud_valid)


_NOT_HASHED = ("split", "limit", "workers")


_TASK_IDS = {"nocs": 1, "deepsdf": 2, "completion": 3, "pipeline": 4}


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
