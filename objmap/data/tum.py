r"""TUM RGB-D sequences: the reader, its association of rgb/depth/ground truth, and the trajectory format.

A sequence folder is laid out as the TUM RGB-D benchmark lays one out::

    rgb.txt, depth.txt          "timestamp filename" per line ("#" comments and blank lines skipped; any
                                order: frames are sorted by time; a repeated timestamp is an error)
    rgb/*.png                   8-bit colour
    depth/*.png                 16-bit depth, metres = value / depth_factor (default 5000), 0 = no measurement;
                                or 32-bit float depth in metres (PIL mode "F", e.g. a TIFF), NaN / inf = no
                                measurement (read as 0), negative values refused
    groundtruth.txt             optional, "timestamp tx ty tz qx qy qz qw" of T_world_camera
    camera.json                 optional, {"width", "height", "fx", "fy", "cx", "cy", "depth_factor"}

and, for the synthetic sequences of this project and for the output of a detector (the ``gt`` segmentation
backend reads ``masks/``)::

    masks/<depth file name>     instance image per frame, 8-bit (PIL mode L, or P: the palette index is the id)
                                or 16-bit, 0 = background, else the object id
    masks/<depth file stem>.json  optional, per frame: {"<id>": {"class": "chair", "score": 0.93}, ...} (score
                                in [0, 1], default 1); gives that frame's classes and scores and takes
                                precedence over instances.json
    masks/instances.json        {"<id>": "<class>"} (score 1); optional when every frame has its JSON
    objects/<id>/groundtruth.txt  TUM lines of T_world_object
    objects/<id>/meta.json      {"class": ..., "scale": s, "source": ..., "seed": ...}
    objects/<id>/mesh.ply       canonical mesh; a canonical point p lands in the world at T_world_object (s p)

Intrinsics come from, in this order: the ``intrinsics=`` argument, ``camera.json``, or the fr1/fr2/fr3 preset
named by the folder (``freiburg1``..``freiburg3`` or ``fr1``..``fr3`` in its name); with none of these the
reader refuses rather than guess. Everything that does not fit the layout raises :class:`DataError` naming the
file and what was expected: at open time for what the lists, the JSON files and the image headers tell (a
missing, empty, binary or malformed list, a folder where a file should be, an image of the wrong mode or size,
a truncated PNG, rgb and depth that cannot be associated), when a frame is read for its pixels.

Association follows TUM's ``associate.py``: candidate pairs with ``|a - (b + offset)| < max_difference``,
taken greedily by smallest difference, each stamp used at most once, returned sorted by the first stamp.
"""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from PIL import Image, UnidentifiedImageError
from scipy.spatial.transform import Rotation

from objmap.data.frame import DataError, Frame
from objmap.geometry.checks import check_intrinsics, check_shape

__all__ = [
    "DEFAULT_DEPTH_FACTOR",
    "TUM_PRESETS",
    "CameraIntrinsics",
    "ObjectInfo",
    "TUMSequence",
    "associate",
    "infer_preset",
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "read_camera_json",
    "read_image_list",
    "read_tum_trajectory",
    "tum_intrinsics",
    "write_camera_json",
    "write_tum_trajectory",
]

DEFAULT_DEPTH_FACTOR = 5000.0
"""Depth PNG units per metre in TUM RGB-D."""

TUM_PRESETS: dict[str, tuple[float, float, float, float]] = {
    "fr1": (517.3, 516.5, 318.6, 239.5),
    "fr2": (520.9, 521.0, 325.1, 249.7),
    "fr3": (535.4, 539.2, 320.1, 247.6),
    "default": (525.0, 525.0, 319.5, 239.5),
}
"""``(fx, fy, cx, cy)`` of the TUM RGB-D cameras (640x480); ``default`` is the ROS default calibration."""

PRESET_SIZE = (640, 480)
_PRESET_ALIASES = {
    "fr1": "fr1", "freiburg1": "fr1",
    "fr2": "fr2", "freiburg2": "fr2",
    "fr3": "fr3", "freiburg3": "fr3",
    "default": "default", "ros": "default",
}  # fmt: skip
_CAMERA_KEYS = ("width", "height", "fx", "fy", "cx", "cy", "depth_factor")
_CAMERA_FORMAT = '{"width": W, "height": H, "fx": ..., "fy": ..., "cx": ..., "cy": ..., "depth_factor": 5000}'
_TUM_LINE = "'timestamp tx ty tz qx qy qz qw'"
_META_KEYS = ("class", "scale", "source", "seed")


# ----------------------------------------------------------------------------------------------------
# Containers
# ----------------------------------------------------------------------------------------------------


class CameraIntrinsics(NamedTuple):
    """A pinhole camera as ``camera.json`` stores it: image size in pixels, focal lengths and principal point
    in pixels, and the depth PNG units per metre."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    depth_factor: float = DEFAULT_DEPTH_FACTOR

    @property
    def K(self) -> torch.Tensor:
        """Intrinsic matrix :math:`(3, 3)`, float64."""
        return torch.tensor([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=torch.float64)

    @classmethod
    def from_K(
        cls, K: torch.Tensor | np.ndarray, width: int, height: int, depth_factor: float = DEFAULT_DEPTH_FACTOR
    ) -> CameraIntrinsics:
        """Build from an intrinsic matrix :math:`(3, 3)` (any skew is dropped: TUM cameras have none)."""
        K = torch.as_tensor(K, dtype=torch.float64)
        check_shape(K, ["3", "3"], "K")
        fx, fy, cx, cy = (float(v) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))
        return cls(int(width), int(height), fx, fy, cx, cy, float(depth_factor))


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


# ----------------------------------------------------------------------------------------------------
# Rotations and trajectories
# ----------------------------------------------------------------------------------------------------


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    r"""Rotation matrices from Hamilton quaternions in TUM order ``(qx, qy, qz, qw)``, normalised first.

    Args:
        q: :math:`(*, 4)`, non-zero.

    Returns:
        :math:`(*, 3, 3)` float64.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise ValueError(f"q: expected shape [*, 4] (qx, qy, qz, qw), got {list(q.shape)}")
    flat = q.reshape(-1, 4)
    norms = np.linalg.norm(flat, axis=1)
    if not np.all(np.isfinite(norms) & (norms > 0)):
        raise ValueError("q: expected finite, non-zero quaternions")
    R = Rotation.from_quat(flat / norms[:, None]).as_matrix()
    return R.reshape(*q.shape[:-1], 3, 3)


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    r"""Unit Hamilton quaternions ``(qx, qy, qz, qw)`` with ``qw >= 0`` from rotation matrices.

    Args:
        R: :math:`(*, 3, 3)` rotation matrices.

    Returns:
        :math:`(*, 4)` float64.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"R: expected shape [*, 3, 3], got {list(R.shape)}")
    q = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0
    return q.reshape(*R.shape[:-2], 4)


def _split_fields(line: str) -> list[str]:
    # TUM's own tools accept spaces, tabs and commas as separators.
    return line.replace(",", " ").split()


def _content_lines(path: Path) -> Iterator[tuple[int, str]]:
    with open(path, encoding="utf-8-sig") as f:
        lineno = 0
        try:
            for lineno, raw in enumerate(f, start=1):
                line = raw.strip()
                if line and not line.startswith("#"):
                    yield lineno, line
        except UnicodeDecodeError as e:
            raise DataError(f"{path}:{lineno + 1}: not a text file ({e.reason} at byte {e.start} of a line)") from None


def _is_folder(path: Path, expected: str) -> None:
    """A DataError if ``path`` is a folder where a file (``expected``) should be."""
    if path.is_dir():
        raise DataError(f"{path}: is a folder, expected {expected}")


def read_tum_trajectory(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    r"""Read a TUM trajectory file (``timestamp tx ty tz qx qy qz qw`` per line).

    Comment lines (``#``) and blank lines are skipped; quaternions are normalised.

    Returns:
        ``(timestamps, poses)``: :math:`(N,)` float64 seconds in file order and :math:`(N, 4, 4)` float64
        rigid transforms (for ``groundtruth.txt``, ``T_world_camera``).

    Raises:
        DataError: the file is missing, holds no pose, or a line is not 8 finite numbers with a non-zero
            quaternion (the message gives the file and line number).
    """
    path = Path(path)
    _is_folder(path, f"a trajectory file of lines {_TUM_LINE}")
    if not path.is_file():
        raise DataError(f"{path}: trajectory file not found (expected lines {_TUM_LINE})")
    rows = []
    for lineno, line in _content_lines(path):
        fields = _split_fields(line)
        if len(fields) != 8:
            raise DataError(f"{path}:{lineno}: expected 8 numbers {_TUM_LINE}, got {len(fields)}: {line!r}")
        try:
            values = [float(x) for x in fields]
        except ValueError:
            raise DataError(f"{path}:{lineno}: expected 8 numbers {_TUM_LINE}, got {line!r}") from None
        if not all(math.isfinite(v) for v in values):
            raise DataError(f"{path}:{lineno}: expected finite numbers, got {line!r}")
        if math.hypot(*values[4:]) == 0.0:
            raise DataError(f"{path}:{lineno}: the quaternion (qx qy qz qw) is zero: {line!r}")
        rows.append(values)
    if not rows:
        raise DataError(f"{path}: no poses (expected lines {_TUM_LINE})")
    mat = np.asarray(rows, dtype=np.float64)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :3] = quaternion_to_matrix(mat[:, 4:8])
    poses[:, :3, 3] = mat[:, 1:4]
    return mat[:, 0].copy(), poses


def _as_float64_tensor(x, name: str) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x.detach().to(device="cpu", dtype=torch.float64)
    try:
        return torch.as_tensor(np.asarray(x, dtype=np.float64))
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected an array or tensor of numbers, got {type(x).__name__}") from None


def write_tum_trajectory(
    path: str | os.PathLike, timestamps: torch.Tensor | np.ndarray, poses: torch.Tensor | np.ndarray
) -> None:
    r"""Write poses as a TUM trajectory file, atomically (a temporary file in the same folder, then a rename).

    Numbers are written with Python's shortest round-trip representation, so reading the file back gives the
    same timestamps and translations bit for bit; rotations are written as unit quaternions with ``qw >= 0``.

    Args:
        path: the file to write (its folder must exist).
        timestamps: :math:`(N,)` seconds.
        poses: :math:`(N, 4, 4)` rigid transforms (e.g. ``T_world_camera``).

    Raises:
        ShapeError: wrong shapes or ``N`` differs between the two.
        ValueError: non-finite values, a last row other than ``[0, 0, 0, 1]``, or a non-rotation block.
    """
    t = _as_float64_tensor(timestamps, "timestamps")
    T = _as_float64_tensor(poses, "poses")
    n = check_shape(t, ["N"], "timestamps")["N"]
    check_shape(T, [n, "4", "4"], "poses")
    t_np, T_np = t.numpy(), T.numpy()
    if not (np.all(np.isfinite(t_np)) and np.all(np.isfinite(T_np))):
        raise ValueError("timestamps, poses: expected finite values")
    last = np.abs(T_np[:, 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1) if n else np.zeros(0)
    R = T_np[:, :3, :3]
    ortho = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2)) if n else np.zeros(0)
    det = np.linalg.det(R) if n else np.zeros(0)
    bad = np.flatnonzero((last > 1e-9) | (ortho > 1e-6) | (det <= 0))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"poses[{i}]: expected a rigid transform (rotation block with R^T R = I, det +1, last row "
            f"[0, 0, 0, 1]); {bad.size} of {n} poses are not"
        )
    q = matrix_to_quaternion(R) if n else np.zeros((0, 4))
    lines = ["# timestamp tx ty tz qx qy qz qw\n"]
    for i in range(n):
        values = [t_np[i], *T_np[i, :3, 3], *q[i]]
        lines.append(" ".join(repr(float(v)) for v in values) + "\n")
    _write_atomic(Path(path), "".join(lines))


def _write_atomic(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def read_image_list(path: str | os.PathLike) -> tuple[np.ndarray, list[str]]:
    r"""Read a TUM image list (``rgb.txt``, ``depth.txt``): ``timestamp filename`` per line.

    Returns:
        ``(timestamps, filenames)``: :math:`(N,)` float64 seconds and the N file names (relative to the
        sequence folder), in file order (:class:`TUMSequence` sorts the frames by time).

    Raises:
        DataError: the file is missing or a folder, lists nothing, is not text, a line is malformed or repeats
            a timestamp (file and line number given).
    """
    path = Path(path)
    _is_folder(path, "a text file of 'timestamp filename' lines")
    if not path.is_file():
        raise DataError(f"{path}: not found (a TUM sequence lists its images as 'timestamp filename' lines)")
    stamps, names = [], []
    seen: dict[float, int] = {}
    for lineno, line in _content_lines(path):
        fields = _split_fields(line)
        try:
            if len(fields) < 2:
                raise ValueError
            stamp = float(fields[0])
            if not math.isfinite(stamp):
                raise ValueError
        except ValueError:
            raise DataError(f"{path}:{lineno}: expected 'timestamp filename', got {line!r}") from None
        if stamp in seen:
            raise DataError(
                f"{path}:{lineno}: timestamp {fields[0]} repeats line {seen[stamp]}; expected one image per timestamp"
            )
        seen[stamp] = lineno
        stamps.append(stamp)
        names.append(fields[1])
    if not stamps:
        raise DataError(f"{path}: lists no images (expected 'timestamp filename' lines)")
    return np.asarray(stamps, dtype=np.float64), names


# ----------------------------------------------------------------------------------------------------
# Association
# ----------------------------------------------------------------------------------------------------


def _stamps(x, name: str) -> np.ndarray:
    a = x.detach().cpu().double().numpy() if isinstance(x, torch.Tensor) else np.asarray(x, dtype=np.float64)
    if a.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D sequence of timestamps, got shape {list(a.shape)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected finite timestamps")
    return a


def associate(
    stamps_a: Sequence[float] | np.ndarray | torch.Tensor,
    stamps_b: Sequence[float] | np.ndarray | torch.Tensor,
    max_difference: float = 0.02,
    offset: float = 0.0,
) -> list[tuple[int, int]]:
    r"""Match two lists of timestamps as TUM's ``associate.py`` does.

    Candidate pairs are those with ``|a - (b + offset)| < max_difference``; they are taken greedily by
    increasing difference (ties by ``a``, then ``b``), each stamp at most once.

    Args:
        stamps_a: :math:`(N_a,)` seconds (e.g. rgb).
        stamps_b: :math:`(N_b,)` seconds (e.g. depth).
        max_difference: the largest difference accepted (exclusive), seconds.
        offset: added to every ``stamps_b`` before comparing, seconds.

    Returns:
        Index pairs ``(i, j)`` into ``stamps_a`` and ``stamps_b``, sorted by ``stamps_a[i]``.
    """
    a = _stamps(stamps_a, "stamps_a")
    b = _stamps(stamps_b, "stamps_b")
    if not (math.isfinite(max_difference) and max_difference >= 0):
        raise ValueError(f"max_difference: expected a finite number >= 0, got {max_difference}")
    if not math.isfinite(offset):
        raise ValueError(f"offset: expected a finite number, got {offset}")
    if a.size == 0 or b.size == 0 or max_difference == 0:
        return []
    order_b = np.argsort(b, kind="stable")
    shifted = b[order_b] + offset
    # A window twice as wide as needed, so float rounding cannot drop a candidate; the exact test follows.
    lo = np.searchsorted(shifted, a - 2 * max_difference, side="left")
    hi = np.searchsorted(shifted, a + 2 * max_difference, side="right")
    counts = hi - lo
    total = int(counts.sum())
    if total == 0:
        return []
    ii = np.repeat(np.arange(a.size), counts)
    starts = np.repeat(lo - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts)
    jj = order_b[starts + np.arange(total)]
    diff = np.abs(a[ii] - (b[jj] + offset))
    keep = diff < max_difference
    ii, jj, diff = ii[keep], jj[keep], diff[keep]
    order = np.lexsort((jj, ii, b[jj], a[ii], diff))
    used_a = np.zeros(a.size, dtype=bool)
    used_b = np.zeros(b.size, dtype=bool)
    matches = []
    for k in order:
        i, j = int(ii[k]), int(jj[k])
        if not used_a[i] and not used_b[j]:
            used_a[i] = used_b[j] = True
            matches.append((i, j))
    matches.sort(key=lambda m: (a[m[0]], b[m[1]], m[0], m[1]))
    return matches


def _nearest(query: np.ndarray, ref: np.ndarray, max_difference: float) -> np.ndarray:
    """Per query time the index of the nearest ``ref`` time if closer than ``max_difference``, else -1."""
    out = np.full(query.shape, -1, dtype=np.int64)
    if ref.size == 0 or query.size == 0:
        return out
    order = np.argsort(ref, kind="stable")
    r = ref[order]
    pos = np.searchsorted(r, query)
    left = np.clip(pos - 1, 0, r.size - 1)
    right = np.clip(pos, 0, r.size - 1)
    d_left, d_right = np.abs(query - r[left]), np.abs(query - r[right])
    best = np.where(d_left <= d_right, left, right)
    ok = np.minimum(d_left, d_right) < max_difference
    out[ok] = order[best[ok]]
    return out


# ----------------------------------------------------------------------------------------------------
# Intrinsics
# ----------------------------------------------------------------------------------------------------


def tum_intrinsics(name: str) -> CameraIntrinsics:
    """The 640x480 camera of a TUM preset: ``"fr1"``, ``"fr2"``, ``"fr3"`` (or ``"freiburg1"``...) or
    ``"default"`` (ROS: 525, 525, 319.5, 239.5), with depth factor 5000."""
    key = _PRESET_ALIASES.get(str(name).lower())
    if key is None:
        raise ValueError(f"intrinsics: unknown TUM preset {name!r}; expected one of {sorted(_PRESET_ALIASES)}")
    return CameraIntrinsics(*PRESET_SIZE, *TUM_PRESETS[key], DEFAULT_DEPTH_FACTOR)


_PRESET_IN_NAME = re.compile(r"(?<![a-z])(?:freiburg|fr)_?([123])(?![0-9])", re.IGNORECASE)


def infer_preset(folder_name: str) -> str | None:
    """The preset (``"fr1"``, ``"fr2"``, ``"fr3"``) a folder name points at (``rgbd_dataset_freiburg1_xyz``,
    ``tum_fr1_xyz_10``), or ``None`` when it names none or several."""
    found = {f"fr{m}" for m in _PRESET_IN_NAME.findall(folder_name)}
    return found.pop() if len(found) == 1 else None


def _check_principal_point(cam: CameraIntrinsics, where: str) -> None:
    if not (0 <= cam.cx < cam.width and 0 <= cam.cy < cam.height):
        raise DataError(
            f"{where}: principal point (cx={cam.cx}, cy={cam.cy}) lies outside the {cam.width}x{cam.height} "
            f"image (expected 0 <= cx < width and 0 <= cy < height)"
        )


def read_camera_json(path: str | os.PathLike) -> CameraIntrinsics:
    """Read ``camera.json``: ``{"width": W, "height": H, "fx": ..., "fy": ..., "cx": ..., "cy": ...,
    "depth_factor": 5000}`` (all keys required; other keys are ignored).

    Raises:
        DataError: the file is missing, is not that JSON object, misses a key, holds a value of the wrong
            type, or a principal point outside the image.
    """
    path = Path(path)
    _is_folder(path, f"a file {_CAMERA_FORMAT}")
    if not path.is_file():
        raise DataError(f"{path}: not found (expected {_CAMERA_FORMAT})")
    data = _read_json_object(path, _CAMERA_KEYS, _CAMERA_FORMAT)
    for k in ("width", "height"):
        v = data[k]
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise DataError(f"{path}: {k!r} must be a positive integer, got {v!r}")
    for k in ("fx", "fy", "cx", "cy", "depth_factor"):
        v = data[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise DataError(f"{path}: {k!r} must be a finite number, got {v!r}")
    for k in ("fx", "fy", "depth_factor"):
        if data[k] <= 0:
            raise DataError(f"{path}: {k!r} must be positive, got {data[k]!r}")
    cam = CameraIntrinsics(*(data[k] for k in _CAMERA_KEYS[:2]), *(float(data[k]) for k in _CAMERA_KEYS[2:]))
    _check_principal_point(cam, str(path))
    return cam


def _read_json_object(path: Path, keys, fmt: str) -> dict:
    """A JSON object with at least ``keys``, or a DataError naming ``path`` and the expected format ``fmt``."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DataError(f"{path}: not valid JSON ({e}); expected {fmt}") from None
    if not isinstance(data, dict):
        raise DataError(f"{path}: expected a JSON object {fmt}, got {type(data).__name__}")
    missing = [k for k in keys if k not in data]
    if missing:
        raise DataError(f"{path}: missing key(s) {', '.join(map(repr, missing))}; expected {fmt}")
    return data


def write_camera_json(path: str | os.PathLike, camera: CameraIntrinsics) -> None:
    """Write ``camera.json`` in the format :func:`read_camera_json` reads, atomically."""
    cam = CameraIntrinsics(*camera)
    _check_principal_point(cam, "camera")
    if not (cam.fx > 0 and cam.fy > 0 and cam.depth_factor > 0):
        raise ValueError(f"camera: expected positive fx, fy and depth_factor, got {cam}")
    data = {"width": int(cam.width), "height": int(cam.height)}
    data.update({k: float(getattr(cam, k)) for k in _CAMERA_KEYS[2:]})
    factor = data["depth_factor"]
    data["depth_factor"] = int(factor) if factor.is_integer() else factor  # {"depth_factor": 5000}, as specified
    _write_atomic(Path(path), json.dumps(data) + "\n")


# ----------------------------------------------------------------------------------------------------
# Images
# ----------------------------------------------------------------------------------------------------


def _open(path: Path, what: str) -> Image.Image:
    """Open an image lazily (header only), turning every failure into a DataError naming the file."""
    _is_folder(path, f"the {what} (an image file)")
    if not path.is_file():
        raise DataError(f"{path}: {what} not found")
    try:
        return Image.open(path)
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as e:
        raise DataError(f"{path}: cannot read the {what} ({e})") from None


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_END = b"IEND\xaeB`\x82"


def _probe(path: Path, what: str) -> tuple[str, tuple[int, int]]:
    """``(mode, (width, height))`` from the image header, and for a PNG a check that the file is complete
    (its last chunk, IEND, is there: a truncated PNG fails here rather than when its pixels are decoded)."""
    with _open(path, what) as im:
        mode, size, fmt = im.mode, im.size, im.format
    if fmt == "PNG":
        with open(path, "rb") as f:
            head = f.read(len(_PNG_SIGNATURE))
            f.seek(0, os.SEEK_END)
            n = f.tell()
            f.seek(max(0, n - 1024))
            tail = f.read()
        if head == _PNG_SIGNATURE and _PNG_END not in tail:
            raise DataError(f"{path}: truncated {what} ({n} bytes, no PNG end chunk): the file is incomplete")
    return mode, size


def _pixels(path: Path, im: Image.Image, what: str) -> np.ndarray:
    try:
        return np.array(im)
    except (OSError, ValueError, SyntaxError) as e:  # truncated or corrupt data
        raise DataError(f"{path}: cannot read the {what} ({e})") from None


_SIXTEEN_BIT = ("I;16", "I;16L", "I;16B", "I;16N", "I")
_EIGHT_BIT = ("L", "P", "1", "LA", "PA")
_FLOAT_DEPTH = ("F",)
_MASK_MODES = ("L", "P", *_SIXTEEN_BIT)


def _check_depth_mode(path: Path, mode: str) -> None:
    if mode in _SIXTEEN_BIT or mode in _FLOAT_DEPTH:
        return
    got = "8-bit" if mode in _EIGHT_BIT else f"mode {mode}"
    raise DataError(
        f"{path}: expected 16-bit depth, got {got} (a depth image holds depth_factor units per metre in 16 bits, "
        f"or metres as 32-bit floats)"
    )


def _check_mask_mode(path: Path, mode: str) -> None:
    if mode not in _MASK_MODES:
        raise DataError(
            f"{path}: expected an 8- or 16-bit instance mask (one channel, mode L, P or I;16: 0 = background, "
            f"else the instance id), got mode {mode}"
        )


def _check_rgb_mode(path: Path, mode: str) -> None:
    if mode not in ("RGB", "RGBA"):
        raise DataError(f"{path}: expected an 8-bit colour image (RGB), got mode {mode}")


def _as_uint16(path: Path, a: np.ndarray, what: str) -> np.ndarray:
    if a.dtype != np.uint16:
        if a.min(initial=0) < 0 or a.max(initial=0) > 65535:
            raise DataError(f"{path}: expected 16-bit {what} values in [0, 65535]")
        a = a.astype(np.uint16)
    return a


def _depth_metres(path: Path, im: Image.Image, depth_factor: float) -> np.ndarray:
    """The depth image in metres, float32 :math:`(H, W)`, 0 where there is no measurement.

    16-bit images hold ``depth_factor`` units per metre; 32-bit float images (mode ``F``, e.g. a TIFF) hold
    metres, NaN and infinities meaning no measurement (written as 0); negative depths are refused.
    """
    _check_depth_mode(path, im.mode)
    if im.mode in _FLOAT_DEPTH:
        a = _pixels(path, im, "depth image").astype(np.float32)
        finite = np.isfinite(a)
        if np.any(a[finite] < 0):
            raise DataError(f"{path}: expected depth >= 0 in metres (0, NaN or inf = no measurement), found negative")
        a[~finite] = 0.0
        return a
    raw = _as_uint16(path, _pixels(path, im, "depth image"), "depth")
    return (raw.astype(np.float64) / depth_factor).astype(np.float32)


_FRAME_JSON_FORMAT = '{"<id>": {"class": "<class>", "score": <0..1>}, ...}'


def _instance_id(path: Path, key) -> int:
    if not (isinstance(key, str) and key.isdigit() and 0 < int(key) <= 65535):
        raise DataError(
            f"{path}: key {key!r} is not an instance id (expected an integer 1..65535; 0 is the background)"
        )
    return int(key)


def _read_frame_instances(path: Path) -> dict[int, tuple[str, float]]:
    """A per-frame JSON of a detector, ``masks/<depth file stem>.json``: ``{id: (class, score)}``."""
    _is_folder(path, f"a JSON file {_FRAME_JSON_FORMAT}")
    data = _read_json_object(path, (), _FRAME_JSON_FORMAT)
    out: dict[int, tuple[str, float]] = {}
    for key, entry in data.items():
        i = _instance_id(path, key)
        if not isinstance(entry, dict) or not isinstance(entry.get("class"), str) or not entry["class"].strip():
            raise DataError(f'{path}: id {key}: expected {{"class": "<class>", "score": <0..1>}}, got {entry!r}')
        score = entry.get("score", 1.0)
        if isinstance(score, bool) or not isinstance(score, (int, float)) or not (0.0 <= score <= 1.0):
            raise DataError(f"{path}: id {key}: 'score' must be a number in [0, 1], got {score!r}")
        out[i] = (entry["class"], float(score))
    return out


# ----------------------------------------------------------------------------------------------------
# The sequence
# ----------------------------------------------------------------------------------------------------


class TUMSequence:
    r"""A TUM RGB-D sequence folder (real, or synthetic with ``masks/`` and ``objects/``), read lazily.

    Lists, calibration, ground truth and object metadata are read and checked when the sequence is built;
    images are read when a frame is indexed.

    Args:
        root: the sequence folder.
        depth_factor: depth PNG units per metre; default: ``camera.json``'s, else 5000.
        intrinsics: a preset name (``"fr1"``, ``"fr2"``, ``"fr3"``, ``"default"``), a
            :class:`CameraIntrinsics` or a :math:`(3, 3)` matrix; takes precedence over ``camera.json`` and
            the folder name.
        max_difference: largest rgb/depth (and frame/ground-truth) time difference accepted, seconds.
        offset: added to the depth timestamps before associating them with the rgb ones, seconds.

    Attributes:
        root: the folder.
        timestamps: frame (rgb) times :math:`(N,)`, float64.
        depth_timestamps: times of the associated depth images :math:`(N,)`, float64.
        rgb_paths, depth_paths: the N image files.
        mask_paths: the N instance masks, or ``None`` without ``masks/``.
        K: intrinsics :math:`(3, 3)`, float64. ``camera``: the same as :class:`CameraIntrinsics`.
        width, height: image size in pixels.
        depth_factor: depth PNG units per metre in use.
        gt_poses: ground-truth ``T_world_camera`` :math:`(N, 4, 4)`, float64, NaN for frames without a pose
            (see ``gt_valid``); ``None`` without ``groundtruth.txt``.
        gt_valid: :math:`(N,)` bool, which frames have a ground-truth pose; ``None`` without ground truth.
        instance_classes: ``{id: class}`` from ``masks/instances.json``, or ``None`` (no masks, or every frame
            has its own JSON instead).
        frame_instances: per frame, ``{id: (class, score)}`` from ``masks/<depth file stem>.json`` or ``None``
            where that frame has no JSON; ``None`` without ``masks/``.
        objects: ``{id: ObjectInfo}`` from ``objects/`` (empty without it).

    Raises:
        DataError: whatever part of the layout is missing or malformed, naming the file.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        depth_factor: float | None = None,
        intrinsics: str | CameraIntrinsics | torch.Tensor | np.ndarray | None = None,
        max_difference: float = 0.02,
        offset: float = 0.0,
    ) -> None:
        root = Path(root)
        if not root.exists():
            raise DataError(f"{root}: TUM sequence folder not found")
        if not root.is_dir():
            raise DataError(f"{root}: expected a TUM sequence folder (rgb.txt, depth.txt, rgb/, depth/), got a file")
        if not (math.isfinite(max_difference) and max_difference > 0):
            raise ValueError(f"max_difference: expected a positive number of seconds, got {max_difference}")
        if depth_factor is not None and not (math.isfinite(depth_factor) and depth_factor > 0):
            raise ValueError(f"depth_factor: expected a positive number, got {depth_factor}")
        self.root = root
        self.max_difference = float(max_difference)
        self.offset = float(offset)

        # rgb/depth lists and their association
        rgb_txt, depth_txt = root / "rgb.txt", root / "depth.txt"
        rgb_t, rgb_names = read_image_list(rgb_txt)
        depth_t, depth_names = read_image_list(depth_txt)
        pairs = associate(rgb_t, depth_t, max_difference, offset)
        if not pairs:
            raise DataError(
                f"{rgb_txt}, {depth_txt}: no rgb/depth pairs within max_difference={max_difference} s "
                f"(offset={offset} s): rgb.txt spans [{rgb_t.min():.6f}, {rgb_t.max():.6f}] s, "
                f"depth.txt spans [{depth_t.min():.6f}, {depth_t.max():.6f}] s"
            )
        i_rgb = np.array([p[0] for p in pairs])
        i_depth = np.array([p[1] for p in pairs])
        self.timestamps = torch.from_numpy(rgb_t[i_rgb].copy())
        self.depth_timestamps = torch.from_numpy(depth_t[i_depth].copy())
        self.rgb_paths = [root / rgb_names[i] for i in i_rgb]
        self.depth_paths = [root / depth_names[j] for j in i_depth]
        for p in self.rgb_paths:
            _is_folder(p, f"a colour image (listed in {rgb_txt})")
            if not p.is_file():
                raise DataError(f"{p}: colour image listed in {rgb_txt} not found")
        for p in self.depth_paths:
            _is_folder(p, f"a depth image (listed in {depth_txt})")
            if not p.is_file():
                raise DataError(f"{p}: depth image listed in {depth_txt} not found")

        # image sizes and formats, from every frame's headers (cheap: pixels are read with the frame)
        for k, (rgb_path, depth_path) in enumerate(zip(self.rgb_paths, self.depth_paths, strict=True)):
            rgb_mode, rgb_size = _probe(rgb_path, "colour image")
            _check_rgb_mode(rgb_path, rgb_mode)
            depth_mode, depth_size = _probe(depth_path, "depth image")
            _check_depth_mode(depth_path, depth_mode)
            self._check_same_size(rgb_path, rgb_size, depth_path, depth_size)
            if k == 0:
                self.width, self.height = depth_size
            elif depth_size != (self.width, self.height):
                raise DataError(
                    f"{depth_path}: is {depth_size[0]}x{depth_size[1]}, expected {self.width}x{self.height} "
                    f"like the first frame ({self.depth_paths[0]})"
                )

        # intrinsics and depth factor
        self.camera = self._camera(intrinsics)
        if depth_factor is not None:
            self.camera = self.camera._replace(depth_factor=float(depth_factor))
        self.depth_factor = self.camera.depth_factor
        self.K = self.camera.K

        # ground-truth camera poses
        self.gt_poses: torch.Tensor | None = None
        self.gt_valid: torch.Tensor | None = None
        gt_txt = root / "groundtruth.txt"
        if gt_txt.exists():
            gt_t, gt_T = read_tum_trajectory(gt_txt)
            idx = _nearest(self.timestamps.numpy(), gt_t, max_difference)
            poses = np.full((len(idx), 4, 4), np.nan)
            poses[idx >= 0] = gt_T[idx[idx >= 0]]
            self.gt_poses = torch.from_numpy(poses)
            self.gt_valid = torch.from_numpy(idx >= 0)

        # synthetic extension
        self.instance_classes, self.mask_paths = self._read_masks()
        self.objects = self._read_objects()

    # -- construction helpers

    @staticmethod
    def _check_same_size(rgb: Path, rgb_size: tuple[int, int], depth: Path, depth_size: tuple[int, int]) -> None:
        if rgb_size != depth_size:
            raise DataError(
                f"{rgb} is {rgb_size[0]}x{rgb_size[1]} but {depth} is {depth_size[0]}x{depth_size[1]}: "
                f"expected colour and depth of the same size"
            )

    def _camera(self, intrinsics) -> CameraIntrinsics:
        size = f"{self.width}x{self.height}"
        image = self.depth_paths[0]
        if intrinsics is not None:
            if isinstance(intrinsics, str):
                cam = tum_intrinsics(intrinsics)
                if (cam.width, cam.height) != (self.width, self.height):
                    raise DataError(
                        f"intrinsics={intrinsics!r}: the TUM presets are for 640x480 images, but {image} is "
                        f"{size}; add camera.json or pass a (3, 3) K"
                    )
                return cam
            if isinstance(intrinsics, CameraIntrinsics):
                cam = intrinsics
                if (cam.width, cam.height) != (self.width, self.height):
                    raise DataError(f"intrinsics: made for {cam.width}x{cam.height} images, but {image} is {size}")
            else:
                K = _as_float64_tensor(intrinsics, "intrinsics")
                check_shape(K, ["3", "3"], "intrinsics")
                check_intrinsics(K, "intrinsics")
                cam = CameraIntrinsics.from_K(K, self.width, self.height)
            _check_principal_point(cam, f"intrinsics (image {image})")
            return cam
        cam_json = self.root / "camera.json"
        if cam_json.exists():
            cam = read_camera_json(cam_json)
            if (cam.width, cam.height) != (self.width, self.height):
                raise DataError(f"{cam_json}: says {cam.width}x{cam.height}, but {image} is {size}")
            return cam
        name = self.root.resolve().name
        preset = infer_preset(name)
        if preset is None:
            raise DataError(
                f"{self.root}: no camera.json, and the folder name {name!r} names no TUM camera "
                f"(freiburg1/2/3 or fr1/fr2/fr3): add camera.json ({_CAMERA_FORMAT}) or pass "
                f"intrinsics='fr1'|'fr2'|'fr3'|'default' or a (3, 3) K"
            )
        cam = tum_intrinsics(preset)
        if (cam.width, cam.height) != (self.width, self.height):
            raise DataError(
                f"{self.root}: the folder name points at the {preset} preset, made for 640x480 images, but "
                f"{image} is {size}: add camera.json or pass intrinsics="
            )
        return cam

    def _read_masks(self) -> tuple[dict[int, str] | None, list[Path] | None]:
        """``masks/``: the class of each id (``instances.json``, optional when every frame has its JSON), the
        mask of each frame (checked: present, 8- or 16-bit, of the frame's size) and the per-frame JSONs
        (``self.frame_instances``)."""
        self.frame_instances: list[dict[int, tuple[str, float]] | None] | None = None
        masks_dir = self.root / "masks"
        if not masks_dir.exists():
            return None, None
        if not masks_dir.is_dir():
            raise DataError(f"{masks_dir}: expected a folder of instance masks, got a file")
        mask_paths = [masks_dir / p.name for p in self.depth_paths]
        for i, p in enumerate(mask_paths):
            _is_folder(p, f"the instance mask of frame {i} (an 8- or 16-bit PNG)")
            if not p.is_file():
                raise DataError(
                    f"{p}: instance mask of frame {i} (depth image {self.depth_paths[i]}) not found; masks/ "
                    f"must hold one instance PNG per depth image, with the same file name"
                )
            mode, size = _probe(p, "instance mask")
            _check_mask_mode(p, mode)
            if size != (self.width, self.height):
                raise DataError(
                    f"{p}: is {size[0]}x{size[1]}, expected {self.width}x{self.height} like {self.depth_paths[i]}"
                )
        frame_jsons = [p.with_suffix(".json") for p in mask_paths]
        self.frame_instances = [_read_frame_instances(j) if j.exists() else None for j in frame_jsons]
        inst_json = masks_dir / "instances.json"
        if not inst_json.exists():
            missing = [j for j, f in zip(frame_jsons, self.frame_instances, strict=True) if f is None]
            if missing:
                raise DataError(
                    f"{inst_json}: not found, and {missing[0]} (frame {frame_jsons.index(missing[0])}) neither: "
                    f"masks/ holds one 8- or 16-bit instance PNG per depth image (same file name) and "
                    f'instances.json mapping each id to its class ({{"<id>": "<class>"}}), or beside each mask '
                    f"a JSON of that frame's ids ({_FRAME_JSON_FORMAT})"
                )
            return None, mask_paths
        _is_folder(inst_json, '{"<id>": "<class>"}')
        try:
            data = json.loads(inst_json.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise DataError(f'{inst_json}: not valid JSON ({e}); expected {{"<id>": "<class>"}}') from None
        if not isinstance(data, dict):
            raise DataError(f'{inst_json}: expected a JSON object {{"<id>": "<class>"}}, got {type(data).__name__}')
        classes: dict[int, str] = {}
        for key, cls in data.items():
            classes[_instance_id(inst_json, key)] = cls
            if not isinstance(cls, str) or not cls.strip():
                raise DataError(f"{inst_json}: class of id {key} must be a non-empty string, got {cls!r}")
        return classes, mask_paths

    def _read_objects(self) -> dict[int, ObjectInfo]:
        objects_dir = self.root / "objects"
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
            meta = self._read_meta(d / "meta.json")
            if self.instance_classes is not None:
                inst_json = self.root / "masks" / "instances.json"
                if obj_id not in self.instance_classes:
                    raise DataError(f"{d}: object id {obj_id} is not listed in {inst_json}")
                if self.instance_classes[obj_id] != meta["class"]:
                    raise DataError(
                        f"{d / 'meta.json'}: class {meta['class']!r} differs from {inst_json}'s "
                        f"{self.instance_classes[obj_id]!r} for id {obj_id}"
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

    @staticmethod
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

    # -- access

    @property
    def has_masks(self) -> bool:
        """Whether the sequence has instance masks (``masks/``)."""
        return self.mask_paths is not None

    @property
    def has_gt(self) -> bool:
        """Whether the sequence has ``groundtruth.txt``."""
        return self.gt_poses is not None

    @property
    def gt_complete(self) -> bool:
        """Whether every frame has a ground-truth camera pose."""
        return self.gt_valid is not None and bool(self.gt_valid.all())

    def __len__(self) -> int:
        return len(self.rgb_paths)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def __getitem__(self, index: int) -> Frame:
        n = len(self)
        if not isinstance(index, (int, np.integer)):
            raise TypeError(f"index: expected an int, got {type(index).__name__}")
        i = int(index) + n if index < 0 else int(index)
        if not 0 <= i < n:
            raise IndexError(f"index {index} out of range for a sequence of {n} frames")
        rgb_path, depth_path = self.rgb_paths[i], self.depth_paths[i]

        with _open(rgb_path, "colour image") as im:
            _check_rgb_mode(rgb_path, im.mode)
            rgb_size = im.size
            rgb = _pixels(rgb_path, im, "colour image")[..., :3]
        with _open(depth_path, "depth image") as im:
            self._check_same_size(rgb_path, rgb_size, depth_path, im.size)
            if im.size != (self.width, self.height):
                raise DataError(
                    f"{depth_path}: is {im.size[0]}x{im.size[1]}, expected {self.width}x{self.height} "
                    f"like the first frame"
                )
            depth = torch.from_numpy(_depth_metres(depth_path, im, self.depth_factor))

        masks = classes = scores = None
        if self.mask_paths is not None:
            mask_path = self.mask_paths[i]
            with _open(mask_path, "instance mask") as im:
                _check_mask_mode(mask_path, im.mode)
                if im.size != (self.width, self.height):
                    raise DataError(
                        f"{mask_path}: is {im.size[0]}x{im.size[1]}, expected {self.width}x{self.height} "
                        f"like {depth_path}"
                    )
                m = _as_uint16(mask_path, _pixels(mask_path, im, "instance mask"), "instance mask")
            m = m.astype(np.int64)
            ids = [int(v) for v in np.unique(m) if v != 0]
            known = {k: (c, 1.0) for k, c in (self.instance_classes or {}).items()}
            listed_in = [self.root / "masks" / "instances.json"] if self.instance_classes is not None else []
            frame_json = self.frame_instances[i] if self.frame_instances is not None else None
            if frame_json is not None:
                known.update(frame_json)
                listed_in.insert(0, mask_path.with_suffix(".json"))
            unknown = [v for v in ids if v not in known]
            if unknown:
                where = " or ".join(str(p) for p in listed_in)
                raise DataError(f"{mask_path}: instance id(s) {unknown} are not listed in {where}")
            masks = torch.from_numpy(m)
            classes = {v: known[v][0] for v in ids}
            scores = {v: known[v][1] for v in ids}

        T = None
        if self.gt_valid is not None and bool(self.gt_valid[i]):
            T = self.gt_poses[i].clone()
        return Frame(
            index=i,
            timestamp=float(self.timestamps[i]),
            rgb=torch.from_numpy(np.ascontiguousarray(rgb)),
            depth=depth,
            K=self.K.clone(),
            T_world_camera=T,
            masks=masks,
            instance_classes=classes,
            instance_scores=scores,
        )

    def __repr__(self) -> str:
        gt = "none" if self.gt_valid is None else f"{int(self.gt_valid.sum())}/{len(self)}"
        return (
            f"TUMSequence({str(self.root)!r}, frames={len(self)}, size={self.width}x{self.height}, gt={gt}, "
            f"masks={self.has_masks}, objects={list(self.objects)})"
        )
