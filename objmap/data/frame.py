r"""What a sequence reader hands to the mapper: a :class:`Frame` per RGB-D image, or a :class:`DataError`.

A frame is a plain typed container (pytorch3d ``RayBundle`` style): it holds tensors, it does no I/O and no
maths. Conventions are the project's: OpenCV camera (x right, y down, z forward), poses ``T_world_camera``
(camera-to-world) as :math:`(4, 4)` float64, depth in metres with 0 meaning "no measurement".
"""

from __future__ import annotations

from typing import NamedTuple

import torch

__all__ = ["DataError", "Frame"]


class DataError(ValueError):
    """A data set on disk is missing a part or holds something other than what its format says.

    The message names the file (or folder) and what was expected, e.g.
    ``depth/1305031102.1658.png: expected 16-bit depth, got 8-bit``.
    """


class Frame(NamedTuple):
    r"""One RGB-D frame of a sequence.

    Attributes:
        index: position of the frame in its sequence, ``0 <= index < len(sequence)``.
        timestamp: time of the colour image in seconds (the sequence's time base).
        rgb: colour image :math:`(H, W, 3)`, ``torch.uint8``.
        depth: depth :math:`(H, W)`, ``torch.float32``, metres along the camera z axis; 0 where the sensor
            gave no measurement.
        K: pinhole intrinsics :math:`(3, 3)`, ``torch.float64``, ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``.
        T_world_camera: ground-truth camera-to-world pose :math:`(4, 4)`, ``torch.float64``, or ``None`` where
            the sequence has no ground-truth pose for this frame.
        masks: instance image :math:`(H, W)`, ``torch.int64``, 0 for background and the object id elsewhere;
            ``None`` where the sequence has no masks.
        instance_classes: class name of each instance id visible in ``masks`` (background 0 excluded);
            ``None`` where the sequence has no masks.
        instance_scores: confidence in ``[0, 1]`` of each instance id visible in ``masks``, from a detector's
            per-frame JSON (1 for ids whose class comes from ``instances.json``); ``None`` where the sequence
            has no masks.
    """

    index: int
    timestamp: float
    rgb: torch.Tensor
    depth: torch.Tensor
    K: torch.Tensor
    T_world_camera: torch.Tensor | None = None
    masks: torch.Tensor | None = None
    instance_classes: dict[int, str] | None = None
    instance_scores: dict[int, float] | None = None

    @property
    def height(self) -> int:
        return int(self.depth.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth.shape[1])

    def to(self, device: torch.device | str) -> Frame:
        """The same frame with every tensor moved to ``device`` (dtypes kept)."""

        def move(x: torch.Tensor | None) -> torch.Tensor | None:
            return None if x is None else x.to(device)

        return self._replace(
            rgb=move(self.rgb),
            depth=move(self.depth),
            K=move(self.K),
            T_world_camera=move(self.T_world_camera),
            masks=move(self.masks),
        )

    def downsample(self, factor: int) -> Frame:
        r"""The frame at ``1 / factor`` of its size: every ``factor``-th pixel of each image, from the first.

        Every image keeps the same pixels (no averaging, so no depth mixed across an edge and no mask label
        invented), and the intrinsics follow exactly: pixel :math:`(i', j')` is the old :math:`(f i', f j')`,
        so :math:`f_x, f_y, c_x, c_y` are divided by :math:`f` (pixel centres at integer coordinates).

        Raises:
            ValueError: ``factor`` is not an integer >= 1.
        """
        if isinstance(factor, bool) or not isinstance(factor, int) or factor < 1:
            raise ValueError(f"factor: expected an integer >= 1, got {factor!r}")
        if factor == 1:
            return self
        f = factor
        K = self.K.clone()
        K[:2] = K[:2] / f

        def sub(x: torch.Tensor | None) -> torch.Tensor | None:
            return None if x is None else x[::f, ::f].contiguous()

        return self._replace(rgb=sub(self.rgb), depth=sub(self.depth), K=K, masks=sub(self.masks))
