r"""The reader of TUM RGB-D sequences: :class:`TUMSequence` (layout in :mod:`objmap.data.tum`).

Lists, calibration, ground truth and object metadata are read and checked when the sequence is built, images
when a frame is indexed. Everything that does not fit the layout raises :class:`DataError` naming the file and
what was expected.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch

from objmap.data.frame import DataError, Frame
from objmap.data.tum.association import _nearest, associate
from objmap.data.tum.camera import (
    _CAMERA_FORMAT,
    CameraIntrinsics,
    _check_principal_point,
    infer_preset,
    read_camera_json,
    tum_intrinsics,
)
from objmap.data.tum.images import _check_depth_mode, _check_rgb_mode, _depth_metres, _open, _pixels, _probe
from objmap.data.tum.masks import read_instance_mask, read_mask_folder
from objmap.data.tum.objects import read_objects
from objmap.data.tum.textfiles import _as_float64_tensor, _is_folder, read_image_list, read_tum_trajectory
from objmap.geometry.checks import check_intrinsics, check_shape

__all__ = ["TUMSequence"]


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
        self.instance_classes, self.mask_paths, self.frame_instances = read_mask_folder(
            root, self.depth_paths, self.width, self.height
        )
        self.objects = read_objects(root, self.instance_classes)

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
            frame_json = self.frame_instances[i] if self.frame_instances is not None else None
            masks, classes, scores = read_instance_mask(
                self.mask_paths[i], self.width, self.height, depth_path, self.instance_classes, frame_json
            )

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
