"""Instance segmentation behind one interface: ``Segmenter(frame) -> Detections``; backends ``gt``, ``maskrcnn``,
``none``.

Importing this package registers the shipped backends; ``maskrcnn`` imports torchvision only when it builds
its model.
"""

from objmap.segmentation.base import (
    CLASS_ALIASES,
    PERSON,
    SEGMENTERS,
    Detections,
    Segmenter,
    available_segmenters,
    canonical_class,
    make_exclusive,
    make_segmenter,
)
from objmap.segmentation.gt import GTSegmenter
from objmap.segmentation.maskrcnn import COCO_CATEGORIES, MaskRCNNSegmenter, detections_from_torchvision
from objmap.segmentation.none import NoSegmenter

__all__ = [
    "CLASS_ALIASES",
    "COCO_CATEGORIES",
    "PERSON",
    "SEGMENTERS",
    "Detections",
    "GTSegmenter",
    "MaskRCNNSegmenter",
    "NoSegmenter",
    "Segmenter",
    "available_segmenters",
    "canonical_class",
    "detections_from_torchvision",
    "make_exclusive",
    "make_segmenter",
]
