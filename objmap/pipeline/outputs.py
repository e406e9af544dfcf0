r"""The run's outputs on disk, and the in-memory map they are written from.

The mapper fills a :class:`MapState` (camera poses, one :class:`ObjectRecord` per object, metrics, timing) and
hands it to a :class:`MapWriter`, which writes the run folder::

    camera.txt                      TUM lines of T_world_camera (world = the first camera), one per frame done
    objects/<id>/trajectory.txt     TUM lines of T_world_object, one per frame the object was tracked
    objects/<id>/mesh_tsdf.ply      the fused TSDF mesh, in the object's canonical frame
    objects/<id>/mesh_completed.ply the completed mesh (F1), in the object's canonical frame
    objects/<id>/meta.json          class, scale, first/last frame, frames tracked, status, mesh info
    metrics.json, timing.json       when the state has them

Conventions are those of the ground truth the synthetic sequences ship (``objects/<id>/`` of
:mod:`objmap.data.tum`): a canonical mesh vertex :math:`p` lands in the world at :math:`T_{wo}\,(s\,p)`, with
:math:`T_{wo}` rigid (the trajectory) and :math:`s` the object's scale (``meta.json``).

**Crash safety.** Every file is written atomically (a temporary file in the same folder, then ``os.replace``),
so a file on disk is always either the previous complete version or the new complete one. The mapper calls
:meth:`MapWriter.step` once per frame (a full :meth:`~MapWriter.flush` every ``flush_every`` frames) and wraps
its loop in :meth:`MapWriter.autoflush`, which flushes once more on exit — normal, exception or Ctrl-C — so an
interrupted run leaves valid trajectories and meshes for the frames done so far. A mesh that is missing,
empty or non-finite is never written as a valid-looking ``.ply``: it is skipped and ``meta.json`` says why
(a file written by an earlier flush is kept and marked ``stale``). An object that leaves the map (the mapper
deletes it from ``state.objects``) has its folder removed at the next flush, so no duplicate survives on disk.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import trimesh

from objmap.data.tum import write_tum_trajectory
from objmap.pipeline.timing import Timer

__all__ = ["MapState", "MapWriter", "ObjectRecord", "PoseLike", "write_json_atomic"]

log = logging.getLogger(__name__)

PoseLike = Any  # (4, 4) torch.Tensor or numpy array
MESH_NAMES = ("mesh_tsdf", "mesh_completed")
_ORTHO_REPAIR = 1e-3  # rotations this close to orthonormal are projected onto SO(3); further off is an error


def _rigid(T: PoseLike, name: str) -> np.ndarray:
    """``T`` as a float64 (4, 4) numpy rigid transform (re-orthonormalised if within 1e-3 of a rotation)."""
    if isinstance(T, torch.Tensor):
        T = T.detach().cpu().to(torch.float64).numpy()
    a = np.array(T, dtype=np.float64, copy=True)
    if a.shape != (4, 4):
        raise ValueError(f"{name}: expected a (4, 4) transform, got shape {list(a.shape)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected finite values, got NaN or infinity")
    if np.abs(a[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-9:
        raise ValueError(f"{name}: expected last row [0, 0, 0, 1], got {a[3].tolist()}")
    R = a[:3, :3]
    err = np.abs(R.T @ R - np.eye(3)).max()
    if err > _ORTHO_REPAIR or np.linalg.det(R) <= 0:
        raise ValueError(
            f"{name}: expected a rigid transform (rotation block with R^T R = I, det +1; |R^T R - I| = {err:.2g}); "
            f"a Sim(3) pose goes in as its rigid part plus the object's scale"
        )
    if err > 1e-10:
        U, _, Vt = np.linalg.svd(R)
        a[:3, :3] = U @ Vt
    return a


def _trajectory_arrays(traj: Mapping[int, tuple[float, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    idx = np.array(sorted(traj), dtype=np.int64)
    t = np.array([traj[i][0] for i in idx], dtype=np.float64)
    T = np.stack([traj[i][1] for i in idx]) if len(idx) else np.zeros((0, 4, 4))
    return idx, t, T


@dataclass
class ObjectRecord:
    r"""One object of the map, as the writer sees it.

    Attributes:
        id: the mapper's object id (``>= 1``; not the ground-truth id), the folder name ``objects/<id>/``.
        cls: class name (COCO vocabulary, e.g. ``"chair"``).
        scale: the Sim(3) scale :math:`s > 0` from canonical units to metres (its current estimate).
        trajectory: frame index -> ``(timestamp seconds, T_world_object (4, 4) float64 rigid)`` for every frame
            the object was tracked; fill it with :meth:`add_pose`.
        mesh_tsdf: the TSDF mesh in the canonical frame, or ``None`` if none was extracted yet.
        mesh_completed: the completed mesh in the canonical frame, or ``None``.
        status: free-form state for ``meta.json``, e.g. ``"tracked"``, ``"lost"``, ``"relocalised"``.
        extra: more JSON-ready entries for ``meta.json`` (e.g. the latent code norm, the last IoU).
    """

    id: int
    cls: str
    scale: float
    trajectory: dict[int, tuple[float, np.ndarray]] = field(default_factory=dict)
    mesh_tsdf: trimesh.Trimesh | None = None
    mesh_completed: trimesh.Trimesh | None = None
    status: str = "tracked"
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if isinstance(self.id, bool) or not isinstance(self.id, (int, np.integer)) or int(self.id) < 1:
            raise ValueError(f"id: expected an integer >= 1, got {self.id!r}")
        self.id = int(self.id)
        if not isinstance(self.cls, str) or not self.cls:
            raise ValueError(f"cls: expected a class name, got {self.cls!r}")
        self.scale = _check_scale(self.scale, f"object {self.id}: scale")
        traj, self.trajectory = self.trajectory, {}
        for i, (t, T) in dict(traj).items():
            self.add_pose(i, t, T)

    def add_pose(self, frame_index: int, timestamp: float, T_world_object: PoseLike) -> None:
        r"""Record the object's rigid pose :math:`(4, 4)` at a frame (replacing any earlier pose of that frame).

        A rotation within 1e-3 of orthonormal (float32 round-off, a Gauss–Newton step) is projected onto SO(3);
        anything further off, non-finite, or not (4, 4) raises ``ValueError`` here rather than at the write.
        """
        t = float(timestamp)
        if not math.isfinite(t):
            raise ValueError(f"object {self.id}: timestamp of frame {frame_index} must be finite, got {timestamp!r}")
        self.trajectory[int(frame_index)] = (t, _rigid(T_world_object, f"object {self.id}: T_world_object"))

    @property
    def first_frame(self) -> int | None:
        return min(self.trajectory) if self.trajectory else None

    @property
    def last_frame(self) -> int | None:
        return max(self.trajectory) if self.trajectory else None

    @property
    def n_frames(self) -> int:
        return len(self.trajectory)

    def poses(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(frame indices (N,), timestamps (N,), T_world_object (N, 4, 4))`` in frame order."""
        return _trajectory_arrays(self.trajectory)

    def pose_at(self, frame_index: int | None = None) -> np.ndarray | None:
        """``T_world_object`` at ``frame_index`` if tracked then, else at the last frame before it (the last
        frame overall for ``None``); ``None`` if the object has no pose up to that frame."""
        frames = [i for i in self.trajectory if frame_index is None or i <= frame_index]
        return None if not frames else self.trajectory[max(frames)][1].copy()


def _check_scale(s: Any, name: str) -> float:
    if isinstance(s, torch.Tensor):
        s = float(s.detach().cpu().reshape(()))
    if isinstance(s, bool) or not isinstance(s, (int, float, np.floating)) or not (math.isfinite(s) and s > 0):
        raise ValueError(f"{name}: expected a positive finite number, got {s!r}")
    return float(s)


@dataclass
class MapState:
    """Everything the writer writes: the map at some frame.

    Attributes:
        camera: frame index -> ``(timestamp, T_world_camera (4, 4) float64 rigid)``; fill with
            :meth:`add_camera_pose`.
        objects: object id -> :class:`ObjectRecord`.
        metrics: JSON-ready metrics (``metrics.json``), or ``None`` (no ground truth, or not computed yet).
        timing: a :class:`~objmap.pipeline.timing.Timer` or its ``to_dict()`` (``timing.json``), or ``None``.
        runtime: the machine and the choices made on it (:func:`objmap.runtime.describe`), written into
            ``timing.json`` as its ``"runtime"`` entry.
    """

    camera: dict[int, tuple[float, np.ndarray]] = field(default_factory=dict)
    objects: dict[int, ObjectRecord] = field(default_factory=dict)
    metrics: dict[str, Any] | None = None
    timing: Timer | dict[str, Any] | None = None
    runtime: dict[str, Any] | None = None

    def add_camera_pose(self, frame_index: int, timestamp: float, T_world_camera: PoseLike) -> None:
        """Record the camera's rigid pose at a frame (same checks as :meth:`ObjectRecord.add_pose`)."""
        t = float(timestamp)
        if not math.isfinite(t):
            raise ValueError(f"camera: timestamp of frame {frame_index} must be finite, got {timestamp!r}")
        self.camera[int(frame_index)] = (t, _rigid(T_world_camera, f"frame {frame_index}: T_world_camera"))

    def camera_poses(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(frame indices (N,), timestamps (N,), T_world_camera (N, 4, 4))`` in frame order."""
        return _trajectory_arrays(self.camera)

    def add_object(self, record: ObjectRecord) -> ObjectRecord:
        """Add a new object; its id must be unused."""
        if record.id in self.objects:
            raise ValueError(f"object id {record.id} is already in the map")
        self.objects[record.id] = record
        return record

    @property
    def frames_done(self) -> int:
        return len(self.camera)


# ------------------------------------------------------------------------------------------------- files
def _write_all(f, data: bytes) -> None:
    f.write(data)


def _write_atomic(path: Path, data: bytes | str) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and ``os.replace``: a failure at
    any point leaves the previous file (or no file) in place, and no temporary file behind."""
    if isinstance(data, str):
        data = data.encode("utf-8")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            _write_all(f, data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _json_ready(x: Any) -> Any:
    """Plain JSON types: numpy/torch scalars and arrays to numbers and lists, NaN and infinities to ``None``."""
    if isinstance(x, Mapping):
        return {str(k): _json_ready(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_ready(v) for v in x]
    if isinstance(x, torch.Tensor):
        return _json_ready(x.detach().cpu().tolist())
    if isinstance(x, np.ndarray):
        return _json_ready(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, (str, type(None))):
        return x
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"cannot write {type(x).__name__} {x!r} to JSON")


def write_json_atomic(path: str | os.PathLike, obj: Any) -> None:
    """``obj`` as indented JSON (NaN/inf written as ``null``), atomically."""
    text = json.dumps(_json_ready(obj), indent=2, allow_nan=False) + "\n"
    _write_atomic(Path(path), text)


def _mesh_problem(mesh: Any) -> str | None:
    """Why ``mesh`` cannot be written (``None`` if it can)."""
    if mesh is None:
        return "not available: the mapper has not produced this mesh"
    if not isinstance(mesh, trimesh.Trimesh):
        return f"not a trimesh.Trimesh ({type(mesh).__name__})"
    if len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        return "empty: no surface extracted (0 faces)"
    if not np.all(np.isfinite(np.asarray(mesh.vertices))):
        return "invalid: non-finite vertex coordinates"
    f = np.asarray(mesh.faces)
    if f.min() < 0 or f.max() >= len(mesh.vertices):
        return "invalid: face indices out of range"
    return None


def _mesh_digest(mesh: trimesh.Trimesh) -> str:
    h = hashlib.blake2b(digest_size=16)
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    vc = getattr(mesh.visual, "vertex_colors", None) if mesh.visual.kind == "vertex" else None
    if vc is not None:
        h.update(np.ascontiguousarray(vc).tobytes())
    return h.hexdigest()


def _ply_bytes(mesh: trimesh.Trimesh) -> bytes:
    return trimesh.exchange.ply.export_ply(mesh, encoding="binary")


class MapWriter:
    """Writes a :class:`MapState` into ``out_dir`` (see the module docstring for the layout).

    Args:
        out_dir: the run folder (created).
        flush_every: :meth:`step` flushes every this many frames (``>= 1``).
    """

    def __init__(self, out_dir: str | os.PathLike, flush_every: int = 10):
        if isinstance(flush_every, bool) or not isinstance(flush_every, int) or flush_every < 1:
            raise ValueError(f"flush_every: expected an integer >= 1, got {flush_every!r}")
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.flush_every = int(flush_every)
        self.n_flushes = 0
        self._since_flush = 0
        self._written_objects: set[int] = set()
        self._mesh_info: dict[tuple[int, str], dict[str, Any]] = {}  # what is on disk, per (object, mesh)
        self._mesh_digests: dict[tuple[int, str], str] = {}

    @property
    def camera_path(self) -> Path:
        return self.out_dir / "camera.txt"

    def object_dir(self, object_id: int) -> Path:
        return self.out_dir / "objects" / str(int(object_id))

    # ----------------------------------------------------------------------------------------- writing
    def flush(self, state: MapState) -> None:
        """Write every output of ``state`` now (files whose content did not change are rewritten except meshes,
        which are skipped when identical to the last one written)."""
        if not isinstance(state, MapState):
            raise TypeError(f"state: expected a MapState, got {type(state).__name__}")
        if state.camera:
            _, t, T = state.camera_poses()
            write_tum_trajectory(self.camera_path, t, T)
        for oid, rec in state.objects.items():
            if oid != rec.id:
                raise ValueError(f"state.objects: key {oid} holds the record of object {rec.id}")
            self._write_object(rec)
        for gone in sorted(self._written_objects - set(state.objects)):
            shutil.rmtree(self.object_dir(gone), ignore_errors=True)
            self._written_objects.discard(gone)
            for name in MESH_NAMES:
                self._mesh_info.pop((gone, name), None)
                self._mesh_digests.pop((gone, name), None)
        if state.metrics is not None:
            write_json_atomic(self.out_dir / "metrics.json", state.metrics)
        if state.timing is not None:
            timing = state.timing.to_dict() if isinstance(state.timing, Timer) else dict(state.timing)
            if state.runtime is not None:
                timing["runtime"] = state.runtime
            write_json_atomic(self.out_dir / "timing.json", timing)
        self.n_flushes += 1
        self._since_flush = 0

    def _write_object(self, rec: ObjectRecord) -> None:
        d = self.object_dir(rec.id)
        d.mkdir(parents=True, exist_ok=True)
        self._written_objects.add(rec.id)
        if rec.trajectory:
            _, t, T = rec.poses()
            write_tum_trajectory(d / "trajectory.txt", t, T)
        meshes: dict[str, Any] = {}
        for name in MESH_NAMES:
            mesh = getattr(rec, name)
            key = (rec.id, name)
            problem = _mesh_problem(mesh)
            if problem is None:
                digest = _mesh_digest(mesh)
                if self._mesh_digests.get(key) != digest or not (d / f"{name}.ply").is_file():
                    _write_atomic(d / f"{name}.ply", _ply_bytes(mesh))
                    self._mesh_digests[key] = digest
                    self._mesh_info[key] = {
                        "file": f"{name}.ply",
                        "vertices": int(len(mesh.vertices)),
                        "faces": int(len(mesh.faces)),
                        "written_at_frame": rec.last_frame,
                    }
                meshes[name] = dict(self._mesh_info[key])
            elif key in self._mesh_info:
                meshes[name] = {**self._mesh_info[key], "stale": True, "reason": f"current mesh {problem}"}
            else:
                meshes[name] = {"file": None, "reason": problem}
        idx, t, _ = rec.poses()
        meta = {
            "id": rec.id,
            "class": rec.cls,
            "scale": rec.scale,
            "first_frame": rec.first_frame,
            "last_frame": rec.last_frame,
            "first_timestamp": float(t[0]) if len(t) else None,
            "last_timestamp": float(t[-1]) if len(t) else None,
            "n_frames": rec.n_frames,
            "status": rec.status,
            "frame": "canonical: a mesh vertex p lands in the world at T_world_object @ (scale * p)",
            "trajectory": "trajectory.txt" if rec.trajectory else None,
            "meshes": meshes,
        }
        for k, v in rec.extra.items():
            if k in meta:
                raise ValueError(f"object {rec.id}: extra key {k!r} would overwrite the meta.json entry of that name")
            meta[k] = v
        write_json_atomic(d / "meta.json", meta)

    def step(self, state: MapState, prepare: Callable[[MapState], None] | None = None) -> bool:
        """Count one frame done; every ``flush_every`` frames call ``prepare(state)`` (e.g. extract the meshes)
        and :meth:`flush`. Returns whether it flushed."""
        self._since_flush += 1
        if self._since_flush < self.flush_every:
            return False
        if prepare is not None:
            prepare(state)
        self.flush(state)
        return True

    @contextlib.contextmanager
    def autoflush(
        self, get_state: Callable[[], MapState], prepare: Callable[[MapState], None] | None = None
    ) -> Iterator[MapWriter]:
        """Flush ``get_state()`` when the block exits, however it exits (normally, by an exception, by
        ``KeyboardInterrupt``); the exception is re-raised after the flush. A failure of the final flush
        itself is logged and does not hide the original exception.

        Example::

            with writer.autoflush(lambda: mapper.state, prepare=mapper.extract_meshes):
                for frame in sequence:
                    mapper.step(frame)
                    writer.step(mapper.state, prepare=mapper.extract_meshes)
        """
        try:
            yield self
        except BaseException:
            try:
                state = get_state()
                if prepare is not None:
                    prepare(state)
                self.flush(state)
                log.warning("run interrupted: outputs flushed to %s (%d frames)", self.out_dir, state.frames_done)
            except Exception:
                log.exception("the final flush of %s failed after the run was interrupted", self.out_dir)
            raise
        else:
            state = get_state()
            if prepare is not None:
                prepare(state)
            self.flush(state)
