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
  into a canonical :class:`~objmap.fusion.TSDFVolume` (a cube of side ``volume_size``, ``resolution``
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

Modules, one concern each (every public name is importable from here): :mod:`~objmap.data.prepare.config`
(the settings and their hash), :mod:`~objmap.data.prepare.shapes` (which shapes a cache holds),
:mod:`~objmap.data.prepare.views` (what the tasks share), one module per task (:mod:`~objmap.data.prepare.nocs`,
:mod:`~objmap.data.prepare.deepsdf`, :mod:`~objmap.data.prepare.completion`, :mod:`~objmap.data.prepare.pipeline`),
:mod:`~objmap.data.prepare.cache` (building, resuming and reading a cache and its manifest) and
:mod:`~objmap.data.prepare.cli`.
"""

from objmap.data.prepare.cache import MANIFEST, SECONDS_PER_SHAPE, ensure_cache, prepare, read_manifest
from objmap.data.prepare.cli import main, parse_args
from objmap.data.prepare.completion import generate_completion_shape
from objmap.data.prepare.config import (
    FORMAT_VERSION,
    TASKS,
    CompletionConfig,
    DeepSdfConfig,
    NocsConfig,
    PipelineConfig,
    config_hash,
    make_config,
    prepare_command,
    task_dir,
    validate,
)
from objmap.data.prepare.deepsdf import generate_deepsdf_shape
from objmap.data.prepare.nocs import generate_nocs_shape
from objmap.data.prepare.pipeline import generate_pipeline_shape
from objmap.data.prepare.shapes import entry_seed, entry_shape, item_file, shape_file, shape_items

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
    "parse_args",
    "validate",
    "prepare_command",
    "read_manifest",
    "shape_file",
    "MANIFEST",
]
