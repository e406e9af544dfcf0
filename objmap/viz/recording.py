r"""Record a mapping run into a Rerun ``.rrd`` file (``python infer.py viz=rerun``; the ``viz`` extra).

:class:`RerunRecorder` streams, per frame on the ``frame`` timeline (and the ``time`` timeline in seconds):

- ``world/camera``: the camera pose :math:`T_{W,C}` with its pinhole model, and under
  ``world/camera/image``: ``rgb``, ``depth`` (metres) and ``detections`` (a segmentation image: 0 background,
  ``k + 1`` the ``k``-th detection of the frame);
- ``world/objects/<id>``: each tracked object's pose :math:`T_{W,O}\,\mathrm{diag}(s)` (its canonical frame
  scaled to metres) and, whenever the mapper re-meshes it, ``mesh`` (the completed mesh, canonical
  coordinates; the TSDF mesh where there is no completed one);
- ``world/trajectories/camera`` and ``world/trajectories/<id>``: the positions so far, as line strips.

The world is the first camera's frame (x right, y down, z forward: rerun's ``RIGHT_HAND_Y_DOWN``).
Open the file with ``rerun FILE.rrd``. Data are written as they are logged (a file sink), so an interrupted
run leaves a readable recording of the frames done.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

__all__ = ["RerunRecorder", "rerun_available", "require_rerun"]


def rerun_available() -> bool:
    """Whether ``rerun-sdk`` can be imported."""
    try:
        import rerun  # noqa: F401
    except ImportError:
        return False
    return True


def require_rerun():
    """The ``rerun`` module, or ``ImportError`` naming the extra to install."""
    try:
        import rerun
    except ImportError as e:
        raise ImportError("viz=rerun needs rerun-sdk: pip install 'objmap[viz]' (or pip install rerun-sdk)") from e
    return rerun


def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


class RerunRecorder:
    """Writes a mapping run to ``path`` (see the module docstring).

    Args:
        path: the ``.rrd`` file to write (its folder is created).
        trajectory_every: frames between re-logging the trajectories' line strips (and at :meth:`close`).
        application_id: the recording's application id in the viewer.

    Raises:
        ImportError: ``rerun-sdk`` is not installed (the message names the extra to install).
    """

    def __init__(self, path: str | Path, trajectory_every: int = 10, application_id: str = "objmap") -> None:
        rr = require_rerun()
        if trajectory_every < 1:
            raise ValueError(f"trajectory_every: expected >= 1, got {trajectory_every}")
        self.rr = rr
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rec = rr.RecordingStream(application_id, recording_id=self.path.stem)
        self.rec.save(str(self.path))
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Y_DOWN, static=True)
        self.trajectory_every = int(trajectory_every)
        self._camera: list[np.ndarray] = []
        self._objects: dict[int, list[np.ndarray]] = {}
        self._mesh_frame: dict[int, int] = {}
        self._n = 0

    def log_frame(self, frame, T_wc: torch.Tensor, detections, objects: dict) -> None:
        """Log one mapped frame.

        Args:
            frame: the :class:`~objmap.data.frame.Frame` just mapped.
            T_wc: :math:`(4, 4)` the camera's estimated pose.
            detections: the frame's :class:`~objmap.segmentation.base.Detections` (or ``None``).
            objects: the mapper's objects (``ObjectMapper.objects``: id -> ``MappedObject``).
        """
        rr, rec = self.rr, self.rec
        rec.set_time("frame", sequence=int(frame.index))
        rec.set_time("time", duration=float(frame.timestamp))
        T = _np(T_wc).astype(np.float64)
        rec.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        H, W = frame.depth.shape
        rec.log("world/camera/image", rr.Pinhole(image_from_camera=_np(frame.K), width=W, height=H))
        rec.log("world/camera/image/rgb", rr.Image(_np(frame.rgb)))
        depth = np.nan_to_num(_np(frame.depth).astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
        rec.log("world/camera/image/depth", rr.DepthImage(depth, meter=1.0))
        seg = np.zeros((H, W), np.uint16)
        if detections is not None and len(detections):
            for k, m in enumerate(_np(detections.masks)):
                seg[m] = k + 1
        rec.log("world/camera/image/detections", rr.SegmentationImage(seg))
        self._camera.append(T[:3, 3].copy())
        for oid, obj in objects.items():
            if obj.last_frame != frame.index:
                continue  # not tracked in this frame
            A = _np(obj.T_world_object).astype(np.float64).copy()
            rec.log(
                f"world/objects/{oid}",
                rr.Transform3D(translation=A[:3, 3], mat3x3=A[:3, :3] * float(obj.scale)),
            )
            self._objects.setdefault(oid, []).append(A[:3, 3].copy())
        self.log_meshes({oid: o for oid, o in objects.items() if o.last_frame == frame.index})
        self._n += 1
        if self._n % self.trajectory_every == 0:
            self._log_trajectories()

    def log_meshes(self, objects: dict) -> None:
        """Log the meshes of ``objects`` that changed since they were last logged (at the current time)."""
        rr = self.rr
        for oid, obj in objects.items():
            mesh = obj.mesh_completed if obj.mesh_completed is not None and len(obj.mesh_completed.faces) else None
            mesh = mesh if mesh is not None else obj.mesh_tsdf
            if mesh is None or not len(mesh.faces) or self._mesh_frame.get(oid) == obj.mesh_frame:
                continue
            self._mesh_frame[oid] = obj.mesh_frame
            self.rec.log(
                f"world/objects/{oid}/mesh",
                rr.Mesh3D(
                    vertex_positions=np.asarray(mesh.vertices, np.float32),
                    triangle_indices=np.asarray(mesh.faces, np.uint32),
                    vertex_normals=np.asarray(mesh.vertex_normals, np.float32),
                ),
            )

    def _log_trajectories(self) -> None:
        rr, rec = self.rr, self.rec
        if len(self._camera) > 1:
            rec.log("world/trajectories/camera", rr.LineStrips3D([np.stack(self._camera)]))
        for oid, pts in self._objects.items():
            if len(pts) > 1:
                rec.log(f"world/trajectories/{oid}", rr.LineStrips3D([np.stack(pts)]))

    def close(self) -> None:
        """Log the final trajectories and flush the file."""
        self._log_trajectories()
        self.rec.flush()
        self.rec.disconnect()
