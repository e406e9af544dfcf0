r"""The TUM RGB-D text files: trajectories (``timestamp tx ty tz qx qy qz qw``, Hamilton quaternions in
TUM's ``(qx, qy, qz, qw)`` order) and image lists (``timestamp filename``), read and written, and the line and
JSON helpers the other readers of :mod:`objmap.data.tum` share.

Lines are split on spaces, tabs or commas (as TUM's own tools do); ``#`` comments and blank lines are skipped.
Files are written atomically (a temporary file renamed into place).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from objmap.data.frame import DataError
from objmap.geometry.checks import check_shape

__all__ = [
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "read_image_list",
    "read_tum_trajectory",
    "write_tum_trajectory",
]


_TUM_LINE = "'timestamp tx ty tz qx qy qz qw'"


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
