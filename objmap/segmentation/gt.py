r"""The ``gt`` backend: the sequence's own instance masks (``masks/`` of the TUM layout) as detections.

Each instance id present in the frame's instance image (8- or 16-bit PNG, 0 = background) becomes one detection,
in increasing id order; its class and score come from the frame's own JSON when a detector wrote one
(``masks/<depth file stem>.json``, ``{"<id>": {"class": "chair", "score": 0.93}}``), else from
``masks/instances.json`` with score 1 (``frame.instance_classes`` / ``frame.instance_scores``, see
:mod:`objmap.data.tum`); classes are normalised to the COCO vocabulary (``"human"`` -> ``"person"``, see
:mod:`objmap.segmentation.base`). Fragments smaller than ``min_pixels`` are dropped (an object peeking in at
the image border, or seen through a gap), so are detections scored below ``min_score``, and ``classes`` keeps
only the listed classes. The source id is kept in :attr:`Detections.ids` for debugging and evaluation; the
mapper does not associate by it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch

from objmap.data.frame import DataError, Frame
from objmap.segmentation.base import Detections, Segmenter, _canonical_set, canonical_class

__all__ = ["GTSegmenter"]


class GTSegmenter(Segmenter, name="gt"):
    """Ground-truth instance masks from the sequence.

    Args:
        classes: keep only these classes (either vocabulary: ``["chair", "human"]`` keeps chairs and people);
            ``None`` keeps every class.
        min_pixels: drop instances covering fewer pixels than this (``>= 1``).
        min_score: drop instances whose score (per-frame JSON; 1 without one) is below this, in ``[0, 1]``.
        class_map: extra name mappings applied before :data:`~objmap.segmentation.base.CLASS_ALIASES`,
            e.g. ``{"armchair": "chair"}`` for a data set with its own names.
    """

    def __init__(
        self,
        classes: Sequence[str] | None = None,
        min_pixels: int = 50,
        class_map: Mapping[str, str] | None = None,
        min_score: float = 0.0,
    ):
        if isinstance(min_pixels, bool) or not isinstance(min_pixels, int) or min_pixels < 1:
            raise ValueError(f"min_pixels: expected an integer >= 1, got {min_pixels!r}")
        if isinstance(min_score, bool) or not isinstance(min_score, (int, float)) or not 0.0 <= min_score <= 1.0:
            raise ValueError(f"min_score: expected a number in [0, 1], got {min_score!r}")
        self.min_score = float(min_score)
        self.class_map = {str(k): str(v) for k, v in (class_map or {}).items()}
        self._classes = _canonical_set(classes, "classes", self.class_map)
        self.min_pixels = int(min_pixels)

    @property
    def classes(self) -> tuple[str, ...] | None:
        return self._classes

    def check_sequence(self, sequence: Any) -> None:
        """Refuse a sequence without ``masks/`` (``sequence.has_masks`` false), naming its folder."""
        if getattr(sequence, "has_masks", True) is False:
            root = getattr(sequence, "root", sequence)
            raise DataError(
                f"{root}: no masks/ folder, which the 'gt' segmentation backend reads (one 8- or 16-bit instance "
                f"PNG per depth image plus masks/instances.json or a JSON per frame); use a detector instead, e.g. "
                f"segmentation=maskrcnn, or segmentation=none to track the camera alone"
            )

    def __call__(self, frame: Frame) -> Detections:
        if frame.masks is None or frame.instance_classes is None:
            raise DataError(
                f"frame {frame.index} (t={frame.timestamp:.6f}): no instance masks; the 'gt' segmentation "
                f"backend reads the sequence's masks/ folder, which this sequence lacks: use a detector "
                f"instead, e.g. segmentation=maskrcnn"
            )
        inst = frame.masks
        if inst.dim() != 2 or inst.shape != frame.depth.shape:
            raise DataError(
                f"frame {frame.index}: instance image has shape {list(inst.shape)}, expected {list(frame.depth.shape)} "
                f"like the depth image"
            )
        H, W = inst.shape
        ids, counts = torch.unique(inst, return_counts=True)
        frame_scores = frame.instance_scores or {}
        keep_ids, classes, scores = [], [], []
        for v, n in zip(ids.tolist(), counts.tolist()):
            if v == 0 or n < self.min_pixels:
                continue
            if v not in frame.instance_classes:
                raise DataError(
                    f"frame {frame.index}: instance id {v} appears in the mask but has no class in "
                    f"instance_classes (masks/instances.json)"
                )
            cls = canonical_class(frame.instance_classes[v], self.class_map)
            if self._classes is not None and cls not in self._classes:
                continue
            score = float(frame_scores.get(v, 1.0))
            if score < self.min_score:
                continue
            keep_ids.append(v)
            classes.append(cls)
            scores.append(score)
        if not keep_ids:
            return Detections.empty(H, W, device=inst.device)
        id_t = torch.tensor(keep_ids, dtype=inst.dtype, device=inst.device)
        masks = inst[None] == id_t[:, None, None]
        return Detections(
            masks=masks,
            classes=classes,
            scores=torch.tensor(scores, dtype=torch.float32, device=inst.device),
            ids=id_t.to(torch.int64),
        )

    def __repr__(self) -> str:
        return f"GTSegmenter(classes={self.classes}, min_pixels={self.min_pixels}, min_score={self.min_score})"
