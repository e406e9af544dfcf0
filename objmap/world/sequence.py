r"""Synthetic dynamic RGB-D sequences: chairs moving on the floor of a room, a walking person, a moving camera.

:class:`~objmap.world.sequence_config.SequenceConfig` holds the knobs; :func:`~objmap.world.simulation.simulate`
turns them into poses (camera, chairs, person) for every frame (layout, motion and camera are described in
:mod:`objmap.world.simulation`); :func:`write_sequence`, here, renders them with
:func:`objmap.world.render.render` and writes a folder in the TUM RGB-D layout with this project's synthetic
extension, exactly as :class:`objmap.data.tum.TUMSequence` reads it::

    rgb/<t>.png, depth/<t>.png      8-bit colour, 16-bit depth (5000 units per metre); t = "%.6f" seconds
    rgb.txt, depth.txt              "t rgb/<t>.png" / "t depth/<t>.png" (rgb and depth share a stamp)
    groundtruth.txt                 T_world_camera per frame (OpenCV axes)
    camera.json                     {"width", "height", "fx", "fy", "cx", "cy", "depth_factor": 5000}
    masks/<t>.png, masks/instances.json   16-bit instance image per frame (0 = room), {"<id>": "<class>"}
    objects/<id>/groundtruth.txt, meta.json, mesh.ply   T_world_object per frame, {"class", "scale",
                                    "source", "seed"}, the canonical mesh: p lands at T_world_object (s p)

Frames are at ``fps`` (30 Hz) from ``t = 0``. The **world is the first camera** (``world="first_camera"``,
the default): every pose is expressed relative to frame 0's camera, so the first line of ``groundtruth.txt``
is the identity, and the floor is *not* ``y = 0`` in that frame. ``world="room"`` keeps the room frame (y up,
floor ``y = 0``, room centred on the origin).

Chairs (ids 1..n_chairs, class ``"chair"``, source ``"procedural_chair"``, seed = the chair's seed) are
:func:`~objmap.world.shapes.chairs.make_chair` meshes, scaled by :math:`s \sim U(\text{scale\_range})` (the
canonical bounding-box diagonal is 1, so :math:`s` is the chair's diagonal in metres) and resting on the floor
(their lowest vertex at ``y = 0``). The mesh written to ``mesh.ply`` is the one rendered (vertices rounded to
float32 first, as PLY stores them). The person (id n_chairs + 1, class ``"human"``) is articulated, so no
single canonical mesh describes it: it appears in ``masks/`` and ``instances.json`` only, without an
``objects/<id>/`` entry (the reader would take ``objects/<id>/mesh.ply`` as a rigid shape).

A manifest ``sequence.json`` (the config) is written last; the whole folder is written as ``<out>.tmp`` and
renamed when complete.

Presets (:data:`PRESETS`, :mod:`objmap.world.presets`): ``tracking`` (Sec. IV-B), ``reconstruction``
(Sec. IV-A), ``demo``, ``long`` (600 frames, the camera panning chairs out of the view and back), ``cluttered``
(scenes like real rooms: five chairs around a table, one pulled out, clutter, a person, three real models);
:func:`preset_sequence` builds one once into a cache folder.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict
from pathlib import Path

import numpy as np
from PIL import Image

from objmap.data.tum import CameraIntrinsics, write_camera_json, write_tum_trajectory
from objmap.world.depth_noise import DepthNoise
from objmap.world.presets import (  # re-export
    PRESETS,
    cluttered_preset,
    default_chair_models,  # noqa: F401
    demo_preset,
    long_preset,  # noqa: F401
    reconstruction_preset,
    tracking_preset,
)
from objmap.world.render import SceneObject, render
from objmap.world.sequence_config import CAMERA_MOTIONS, LAYOUTS, WORLDS, SequenceConfig  # noqa: F401 (re-export)
from objmap.world.simulation import (  # re-export
    ChairSpec,
    FurnitureSpec,  # noqa: F401
    SimulatedSequence,
    chair_trajectories,  # noqa: F401
    mesh_centre,  # noqa: F401
    simulate,
)

__all__ = [
    "SequenceConfig",
    "preset_sequence",
    "tracking_preset",
    "reconstruction_preset",
    "demo_preset",
    "cluttered_preset",
    "PRESETS",
    "ChairSpec",
    "SimulatedSequence",
    "simulate",
    "write_sequence",
]

DEPTH_FACTOR = 5000.0


# ------------------------------------------------------------------------------------------------ writing
def _save_png(path: Path, array: np.ndarray) -> None:
    Image.fromarray(array).save(path, format="PNG", compress_level=6)


def _to_uint16(depth: np.ndarray) -> np.ndarray:
    d = np.round(np.asarray(depth, np.float64) * DEPTH_FACTOR)
    return np.clip(d, 0, 65535).astype(np.uint16)


def write_sequence(cfg: SequenceConfig, out: str | os.PathLike, overwrite: bool = False, log=None) -> Path:
    """Simulate, render and write a sequence folder (layout in the module docstring).

    The folder is written as ``<out>.tmp`` and renamed to ``out`` only once complete, so an interrupted run
    leaves no folder at ``out`` (a stale ``<out>.tmp`` is removed by the next run).

    Args:
        cfg: the knobs (validated first).
        out: the folder to create.
        overwrite: replace an existing ``out`` (else it is an error).
        log: optional ``callable(str)`` for progress lines.

    Returns:
        The folder's path.

    Raises:
        ValueError: an invalid knob, or ``out`` exists and ``overwrite`` is false.
    """
    cfg.validate()
    out = Path(out)
    if out.exists() and not overwrite:
        raise ValueError(f"out={str(out)!r}: already exists (pass overwrite=true to replace it)")
    sim = simulate(cfg)
    tmp = out.parent / (out.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        _write(sim, tmp, log)
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _write(sim: SimulatedSequence, root: Path, log) -> None:
    cfg = sim.config
    for sub in ("rgb", "depth", "masks", "objects"):
        (root / sub).mkdir()
    W = sim.T_world_room
    noise = DepthNoise() if cfg.noise else None
    names = [f"{t:.6f}.png" for t in sim.timestamps]
    classes = {c.instance_id: "chair" for c in sim.chairs}
    if sim.human is not None:
        classes[sim.human_id] = "human"
    classes.update({f.instance_id: f.item.cls for f in sim.furniture})
    furniture = [
        SceneObject(f.item.mesh, f.T_room_object, 1.0, f.instance_id, f.item.cls, f.item.face_part,
                    texture_seed=int(cfg.seed) * 1000 + f.instance_id, texture_frequency=4.0)
        for f in sim.furniture
    ]  # fmt: skip
    for i, name in enumerate(names):
        objects = [
            SceneObject(
                c.mesh, c.T_room_object[i], c.scale, c.instance_id, "chair", c.face_part,
                texture_seed=c.seed if c.seed is not None else int(cfg.seed) * 1000 + c.instance_id,
            )
            for c in sim.chairs
        ] + furniture  # fmt: skip
        if sim.human is not None:
            objects.append(sim.human.scene_object(float(sim.timestamps[i]), sim.human_id, texture_seed=cfg.seed))
        r = render(
            sim.room, objects, sim.lights, sim.K, sim.T_room_camera[i], cfg.width, cfg.height, noise=noise,
            rng=np.random.default_rng([int(cfg.seed), i, 77]), shadows=cfg.shadows,
        )  # fmt: skip
        _save_png(root / "rgb" / name, r.rgb)
        _save_png(root / "depth" / name, _to_uint16(r.depth))
        _save_png(root / "masks" / name, r.instance.astype(np.uint16))
        if log is not None and (i % 20 == 0 or i == len(names) - 1):
            log(f"frame {i + 1}/{len(names)}")
    stamps = [f"{t:.6f}" for t in sim.timestamps]
    for kind in ("rgb", "depth"):
        lines = [f"# {kind} images of a synthetic objmap sequence\n", "# timestamp filename\n"]
        lines += [f"{s} {kind}/{n}\n" for s, n in zip(stamps, names)]
        (root / f"{kind}.txt").write_text("".join(lines))
    write_tum_trajectory(root / "groundtruth.txt", sim.timestamps, W @ sim.T_room_camera)
    write_camera_json(root / "camera.json", CameraIntrinsics.from_K(sim.K, cfg.width, cfg.height, DEPTH_FACTOR))
    (root / "masks" / "instances.json").write_text(json.dumps({str(k): v for k, v in classes.items()}) + "\n")
    for c in sim.chairs:
        d = root / "objects" / str(c.instance_id)
        d.mkdir()
        write_tum_trajectory(d / "groundtruth.txt", sim.timestamps, W @ c.T_room_object)
        meta = {"class": "chair", "scale": c.scale, "source": c.source, "seed": c.seed}
        (d / "meta.json").write_text(json.dumps(meta) + "\n")
        (d / "mesh.ply").write_bytes(c.mesh.export(file_type="ply"))
    for f in sim.furniture:  # static: the same pose every frame
        d = root / "objects" / str(f.instance_id)
        d.mkdir()
        write_tum_trajectory(d / "groundtruth.txt", sim.timestamps, W @ np.tile(f.T_room_object, (len(names), 1, 1)))
        meta = {"class": f.item.cls, "scale": 1.0, "source": "furniture", "seed": None}
        (d / "meta.json").write_text(json.dumps(meta) + "\n")
        (d / "mesh.ply").write_bytes(f.item.mesh.export(file_type="ply"))
    manifest = {"config": asdict(cfg), "human_id": sim.human_id, "frames": len(names)}
    (root / "sequence.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")


def preset_sequence(cache: str | os.PathLike, preset: str, seed: int, log=None) -> Path:
    """The sequence of ``preset`` (:data:`PRESETS`) and ``seed``, built once into ``<cache>/<preset>_seed<seed>``
    (where ``infer.py`` and the benchmarks find it); ``log``: an optional ``callable(str)`` told when it is built.

    Raises:
        ValueError: an unknown preset (named, with the valid ones).
    """
    if preset not in PRESETS:
        raise ValueError(f"preset: expected one of {', '.join(PRESETS)}, got {preset!r}")
    folder = Path(cache) / f"{preset}_seed{int(seed)}"
    if not (folder / "sequence.json").is_file():
        if log is not None:
            log(f"building the {preset} sequence of seed {seed} (once) in {folder}")
        cfg = PRESETS[preset]()
        cfg.seed = int(seed)
        write_sequence(cfg, folder, overwrite=True)
    return folder
