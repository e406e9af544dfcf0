r"""The ``none`` backend: no detections, so the mapper tracks the camera against the whole scene and maps no
object. For sequences without masks and without a detector (``segmentation=none``): a real TUM sequence when
torchvision is not installed, or to measure camera tracking alone.
"""

from __future__ import annotations

import torch

from objmap.data.frame import Frame
from objmap.segmentation.base import Detections, Segmenter

__all__ = ["NoSegmenter"]


class NoSegmenter(Segmenter, name="none"):
    """Returns no detection for every frame (masks :math:`(0, H, W)` on the frame's device)."""

    @property
    def classes(self) -> tuple[str, ...]:
        return ()

    def __call__(self, frame: Frame) -> Detections:
        H, W = frame.depth.shape[-2:]
        dev = frame.depth.device
        return Detections(
            torch.zeros(0, H, W, dtype=torch.bool, device=dev), [], torch.zeros(0, dtype=torch.float32, device=dev)
        )
