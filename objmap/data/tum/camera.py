r"""The camera of a TUM sequence: :class:`CameraIntrinsics`, the fr1/fr2/fr3 presets, ``camera.json``.

Intrinsics of a sequence come from, in this order: the reader's ``intrinsics=`` argument, ``camera.json``, or
the preset named by the folder (``freiburg1``..``freiburg3`` or ``fr1``..``fr3`` in its name).
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from objmap.data.frame import DataError
from objmap.data.tum.textfiles import _is_folder, _read_json_object, _write_atomic
from objmap.geometry.checks import check_shape

__all__ = [
    "DEFAULT_DEPTH_FACTOR",
    "TUM_PRESETS",
    "CameraIntrinsics",
    "infer_preset",
    "read_camera_json",
    "tum_intrinsics",
    "write_camera_json",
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
