r"""``summary.png``: one picture of a run — the frame with its masks, the object meshes seen from the camera and
from above, and the camera and object trajectories from above.

Layout (a fixed :data:`SUMMARY_SIZE` of 1280 x 960 pixels, 2 x 2 panels)::

    +-------------------------+-------------------------+
    | frame + coloured masks  | meshes from the camera  |
    +-------------------------+-------------------------+
    | meshes from above       | trajectories, top view  |
    +-------------------------+-------------------------+

Meshes are rendered with the project's renderer (:func:`objmap.world.render.render`, one
:class:`~objmap.world.render.SceneObject` per object) and shaded by their normals, one colour per object id
(the same colour in every panel). "Above" is the direction ``up`` (by default the first camera's ``-y``,
i.e. up for a level first camera in the OpenCV convention); the top view looks down along ``-up`` with the
first camera's viewing direction pointing up the image, and the trajectory plot uses the same axes.
matplotlib is used with its Agg backend only, and only inside this module.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
import trimesh

from objmap.geometry.camera import look_at
from objmap.world.render import SceneObject, render

__all__ = [
    "SUMMARY_SIZE",
    "SummaryObject",
    "id_color",
    "render_objects",
    "summary_objects",
    "top_down_camera",
    "write_summary_png",
]

SUMMARY_SIZE = (1280, 960)
"""``(width, height)`` of ``summary.png`` in pixels."""
_DPI = 100

_PALETTE = np.array(
    [
        [0.122, 0.467, 0.706],
        [1.000, 0.498, 0.055],
        [0.173, 0.627, 0.173],
        [0.839, 0.153, 0.157],
        [0.580, 0.404, 0.741],
        [0.549, 0.337, 0.294],
        [0.890, 0.467, 0.761],
        [0.498, 0.498, 0.498],
        [0.737, 0.741, 0.133],
        [0.090, 0.745, 0.812],
    ]
)  # fmt: skip  (matplotlib's tab10)


def id_color(i: int) -> np.ndarray:
    """RGB in ``[0, 1]`` of object/instance id ``i`` (tab10, cycling)."""
    return _PALETTE[(int(i) - 1) % len(_PALETTE)]


class SummaryObject(NamedTuple):
    r"""One object to draw.

    Attributes:
        id: its id (colour and label).
        cls: class name.
        mesh: canonical mesh (or ``None``: only its trajectory is drawn).
        T_world_object: :math:`(4, 4)` rigid pose at the frame shown (or ``None``).
        scale: Sim(3) scale; a canonical point ``p`` lands at ``T_world_object (s p)``.
        trajectory: :math:`(M, 4, 4)` poses over the run (for the top view), or ``None``.
    """

    id: int
    cls: str
    mesh: trimesh.Trimesh | None
    T_world_object: Any
    scale: float
    trajectory: Any = None


def summary_objects(records: Mapping[int, Any], frame_index: int | None = None) -> list[SummaryObject]:
    """:class:`SummaryObject` s from the map's :class:`~objmap.pipeline.outputs.ObjectRecord` s: the completed
    mesh where there is one (else the TSDF mesh), posed at ``frame_index`` (or the last pose before it)."""
    out = []
    for oid, rec in records.items():
        mesh = rec.mesh_completed if _drawable(rec.mesh_completed) else rec.mesh_tsdf
        _, _, traj = rec.poses()
        mesh = mesh if _drawable(mesh) else None
        out.append(SummaryObject(int(oid), rec.cls, mesh, rec.pose_at(frame_index), rec.scale, traj))
    return out


def _drawable(mesh: Any) -> bool:
    return isinstance(mesh, trimesh.Trimesh) and len(mesh.faces) > 0 and bool(np.isfinite(mesh.vertices).all())


def _np(x: Any, dtype=np.float64) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype)


def _scene_objects(objects: Sequence[SummaryObject]) -> list[SceneObject]:
    scene = []
    for o in objects:
        if o.mesh is None or o.T_world_object is None or not _drawable(o.mesh):
            continue
        scene.append(SceneObject(o.mesh, _np(o.T_world_object), scale=float(o.scale), instance_id=int(o.id), cls=o.cls))
    return scene


def render_objects(
    objects: Sequence[SummaryObject], K: Any, T_world_camera: Any, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    r"""Render the objects' meshes from a camera, shaded by their normals in their id colour.

    Args:
        objects: what to draw (objects without a mesh or pose are skipped).
        K: :math:`(3, 3)` intrinsics; T_world_camera: :math:`(4, 4)` rigid camera-to-world pose.
        width, height: image size.

    Returns:
        ``(rgb (H, W, 3) uint8, instance (H, W) int32)``: black and 0 where no object is hit.
    """
    scene = _scene_objects(objects)
    H, W = int(height), int(width)
    if not scene:
        return np.zeros((H, W, 3), np.uint8), np.zeros((H, W), np.int32)
    out = render(None, scene, [], K, _np(T_world_camera), width=W, height=H, ambient=1.0)
    inst = out.instance.astype(np.int32)
    shade = 0.3 + 0.7 * np.abs(out.normals[..., 2]).astype(np.float64)  # facing the camera = bright
    rgb = np.zeros((H, W, 3))
    for i in np.unique(inst):
        if i == 0:
            continue
        sel = inst == i
        rgb[sel] = id_color(i)[None] * shade[sel][:, None]
    return np.round(np.clip(rgb, 0, 1) * 255).astype(np.uint8), inst


def _up_vector(camera_trajectory: np.ndarray, up: Any) -> np.ndarray:
    if up is not None:
        u = _np(up).reshape(3)
    elif len(camera_trajectory):
        u = -camera_trajectory[0, :3, 1]
    else:
        u = np.array([0.0, -1.0, 0.0])
    n = np.linalg.norm(u)
    if not (np.isfinite(n) and n > 0):
        raise ValueError(f"up: expected a non-zero 3-vector, got {u.tolist()}")
    return u / n


def _ground_axes(u: np.ndarray, camera_trajectory: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(right, forward)``: an orthonormal basis of the plane orthogonal to ``u``; forward follows the first
    camera's viewing direction where it is not vertical."""
    f = camera_trajectory[0, :3, 2] if len(camera_trajectory) else np.array([0.0, 0.0, 1.0])
    f = f - u * (f @ u)
    if np.linalg.norm(f) < 1e-6:
        f = np.eye(3)[np.argmin(np.abs(u))]
        f = f - u * (f @ u)
    f /= np.linalg.norm(f)
    r = np.cross(f, u)
    return r, f


def _world_points(objects: Sequence[SummaryObject], camera_trajectory: np.ndarray) -> np.ndarray:
    """Points to frame: the posed meshes and the object trajectories (the camera path where there is none)."""
    pts = []
    for o in objects:
        if o.trajectory is not None and len(o.trajectory):
            pts.append(_np(o.trajectory)[:, :3, 3])
        if o.mesh is not None and o.T_world_object is not None and _drawable(o.mesh):
            T = _np(o.T_world_object)
            v = np.asarray(o.mesh.vertices, np.float64)
            v = v[:: max(1, len(v) // 2000)]
            pts.append((o.scale * v) @ T[:3, :3].T + T[:3, 3])
    if not pts and len(camera_trajectory):
        pts.append(camera_trajectory[:, :3, 3])
    return np.concatenate(pts) if pts else np.zeros((1, 3))


def top_down_camera(
    objects: Sequence[SummaryObject],
    camera_trajectory: Any,
    width: int,
    height: int,
    up: Any = None,
    fov_x_deg: float = 60.0,
    margin: float = 1.15,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    r"""A pinhole camera above the scene looking down ``-up``, framing every posed mesh and object trajectory
    (the camera trajectory where there is no object).

    Returns:
        ``(K (3, 3), T_world_camera (4, 4), right (3,), forward (3,))``: the image's x axis points along
        ``right`` and its upward direction along ``forward`` (both orthogonal to ``up``).
    """
    cams = _np(camera_trajectory).reshape(-1, 4, 4)
    u = _up_vector(cams, up)
    r, f = _ground_axes(u, cams)
    P = _world_points(objects, cams)
    a, b, h = P @ r, P @ f, P @ u
    centre = r * (a.min() + a.max()) / 2 + f * (b.min() + b.max()) / 2
    half_w = max((a.max() - a.min()) / 2, 0.25) * margin
    half_h = max((b.max() - b.min()) / 2, 0.25) * margin
    fx = 0.5 * width / math.tan(math.radians(fov_x_deg) / 2)
    # Distance that fits the half extents horizontally and vertically (square pixels).
    dist = max(half_w * fx / (width / 2), half_h * fx / (height / 2))
    eye = centre + u * (h.max() + dist)
    target = centre + u * h.min()
    T = look_at(torch.from_numpy(eye), torch.from_numpy(target), torch.from_numpy(f)).numpy()
    K = np.array([[fx, 0, (width - 1) / 2], [0, fx, (height - 1) / 2], [0, 0, 1]], np.float64)
    return K, T, r, f


def _mask_layers(masks: Any, labels: Sequence[int] | None, shape: tuple[int, int]):
    """``[(id, bool mask (H, W), text)]`` from Detections, (K, H, W) bool masks or an (H, W) instance image."""
    from objmap.segmentation.base import Detections  # the segmentation container, read only

    if masks is None:
        return []
    if isinstance(masks, Detections):
        m = masks.masks.cpu().numpy()
        ids = list(labels) if labels is not None else list(range(1, len(masks) + 1))
        texts = [f"{c} {float(s):.2f}" for c, s in zip(masks.classes, masks.scores.cpu().tolist())]
    else:
        a = _np(masks, dtype=np.int64) if not (isinstance(masks, torch.Tensor) and masks.dtype == torch.bool) else None
        if a is not None and a.ndim == 2:
            ids = [int(v) for v in np.unique(a) if v != 0]
            m = np.stack([a == v for v in ids]) if ids else np.zeros((0, *a.shape), bool)
            texts = [str(v) for v in ids]
        else:
            m = _np(masks, dtype=bool)
            if m.ndim != 3:
                raise ValueError(
                    f"masks: expected Detections, (K, H, W) bool masks or an (H, W) instance image, "
                    f"got shape {list(m.shape)}"
                )
            ids = list(labels) if labels is not None else list(range(1, len(m) + 1))
            texts = [str(i) for i in ids]
    if m.shape[1:] != shape:
        raise ValueError(f"masks: expected masks of size {list(shape)} like rgb, got {list(m.shape[1:])}")
    if len(ids) != len(m):
        raise ValueError(f"mask_labels: expected {len(m)} ids (one per mask), got {len(ids)}")
    return list(zip(ids, m, texts))


def write_summary_png(
    path: str | os.PathLike,
    rgb: Any,
    masks: Any,
    objects: Sequence[SummaryObject],
    K: Any,
    T_world_camera: Any,
    camera_trajectory: Any,
    mask_labels: Sequence[int] | None = None,
    up: Any = None,
    title: str | None = None,
) -> Path:
    r"""Write ``summary.png`` (see the module docstring), atomically.

    Args:
        path: the PNG to write.
        rgb: :math:`(H, W, 3)` uint8 frame.
        masks: the frame's :class:`~objmap.segmentation.base.Detections`, :math:`(K, H, W)` bool masks, or an
            :math:`(H, W)` int instance image (0 = background; its values are the ids, coloured like the objects).
        objects: the map's objects (:func:`summary_objects` builds them from the map's records).
        K: :math:`(3, 3)` intrinsics of the frame; T_world_camera: :math:`(4, 4)` its camera pose (``None``
            leaves the camera-view panel dark).
        camera_trajectory: :math:`(N, 4, 4)` camera poses of the run (may be empty).
        mask_labels: ids colouring ``masks`` (e.g. the matched object ids of the detections); default 1..K.
        up: the world's up direction (3,), default the first camera's ``-y``.
        title: a line of text on top (sequence, frame).

    Returns:
        ``path`` as a :class:`~pathlib.Path`.
    """
    # The Agg canvas directly: no pyplot, no global backend switch, no display needed.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    img = _np(rgb, dtype=np.float64)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"rgb: expected an (H, W, 3) uint8 image, got shape {list(img.shape)}")
    H, W = img.shape[:2]
    img = img / 255.0
    cams = _np(camera_trajectory).reshape(-1, 4, 4)
    layers = _mask_layers(masks, mask_labels, (H, W))

    # Panel 1: the frame with its masks.
    over = img.copy()
    for i, m, _ in layers:
        over[m] = 0.45 * over[m] + 0.55 * id_color(i)
    # Panel 2: the meshes from the camera, over a dimmed frame.
    if T_world_camera is None:  # camera tracking failed on this frame: no view to render from
        cam_rgb, cam_inst = np.zeros((H, W, 3), np.uint8), np.zeros((H, W), np.int32)
    else:
        cam_rgb, cam_inst = render_objects(objects, K, T_world_camera, W, H)
    cam_view = np.where(cam_inst[..., None] > 0, cam_rgb / 255.0, 0.25 * img)
    # Panel 3: the meshes from above.
    Kt, Tt, right, fwd = top_down_camera(objects, cams, W, H, up=up)
    top_rgb, top_inst = render_objects(objects, Kt, Tt, W, H)
    top_view = np.where(top_inst[..., None] > 0, top_rgb / 255.0, 0.08)

    fig = Figure(figsize=(SUMMARY_SIZE[0] / _DPI, SUMMARY_SIZE[1] / _DPI), dpi=_DPI)
    FigureCanvasAgg(fig)
    row_h = 0.42 if title else 0.44  # each row: panel + its title; the title line takes the rest
    boxes = [
        (0.01, 0.51, 0.48, row_h),
        (0.51, 0.51, 0.48, row_h),
        (0.01, 0.02, 0.48, row_h),
        (0.58, 0.07, 0.39, row_h - 0.06),
    ]
    axes = [fig.add_axes(b) for b in boxes]
    names = ("frame + masks", "meshes from the camera", "meshes from above")
    for ax, im, name in zip(axes[:3], (over, cam_view, top_view), names):
        ax.imshow(np.clip(im, 0, 1), interpolation="nearest")
        ax.set_title(name, fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
    for i, m, text in layers:
        ys, xs = np.nonzero(m)
        if len(xs):
            axes[0].text(xs.mean(), ys.mean(), text, color="white", fontsize=7, ha="center", va="center",
                         bbox={"facecolor": id_color(i), "alpha": 0.7, "pad": 1, "linewidth": 0})  # fmt: skip
    ax = axes[3]
    if len(cams):
        p = cams[:, :3, 3]
        ax.plot(p @ right, p @ fwd, "-", color="black", lw=1.2, label="camera")
        ax.plot(p[-1] @ right, p[-1] @ fwd, "o", color="black", ms=4)
    for o in objects:
        if o.trajectory is None or not len(o.trajectory):
            continue
        q = _np(o.trajectory)[:, :3, 3]
        c = id_color(o.id)
        ax.plot(q @ right, q @ fwd, "-", color=c, lw=1.2, label=f"{o.id} {o.cls}")
        ax.plot(q[-1] @ right, q[-1] @ fwd, "s", color=c, ms=4)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("trajectories from above (m)", fontsize=10)
    ax.set_xlabel("right (m)", fontsize=8)
    ax.set_ylabel("forward (m)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(True, lw=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="best")
    if title:
        fig.text(0.5, 0.985, title, ha="center", va="top", fontsize=12)

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            fig.savefig(f, format="png", dpi=_DPI)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path
