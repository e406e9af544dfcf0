r"""The ``maskrcnn`` backend: torchvision's Mask R-CNN (COCO), as the paper segments every frame (Sec. III).

torchvision is an optional extra (``pip install objmap[maskrcnn]``): it is imported only when a model is
built, and a clear error says how to install it where it is missing. The model's raw output is turned into
:class:`~objmap.segmentation.base.Detections` by :func:`detections_from_torchvision`, a pure function that is
tested without torchvision by injecting a fake model (any callable with torchvision's inference signature:
``model([image (3, H, W) float in [0, 1]]) -> [{"boxes", "labels", "scores", "masks"}]``).

Post-processing, in order: keep the labels whose COCO name (``label_names[label]``) is in ``classes``
(``chair`` is label 62 and ``person`` label 1 of torchvision's 91-entry COCO list :data:`COCO_CATEGORIES`);
keep scores ``>= score_threshold``; binarise the soft masks at ``mask_threshold``; with ``exclusive``, give
each pixel to the highest-scoring mask covering it; drop masks under ``min_pixels``; sort by decreasing score.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

import torch

from objmap.data.frame import Frame
from objmap.segmentation.base import Detections, Segmenter, _canonical_set, canonical_class, make_exclusive

__all__ = ["COCO_CATEGORIES", "MaskRCNNSegmenter", "detections_from_torchvision", "load_torchvision_maskrcnn"]

# fmt: off
COCO_CATEGORIES: tuple[str, ...] = (
    "__background__", "person", "bicycle", "car", "motorcycle", "airplane", "bus", "train", "truck", "boat",
    "traffic light", "fire hydrant", "N/A", "stop sign", "parking meter", "bench", "bird", "cat", "dog", "horse",
    "sheep", "cow", "elephant", "bear", "zebra", "giraffe", "N/A", "backpack", "umbrella", "N/A", "N/A",
    "handbag", "tie", "suitcase", "frisbee", "skis", "snowboard", "sports ball", "kite", "baseball bat",
    "baseball glove", "skateboard", "surfboard", "tennis racket", "bottle", "N/A", "wine glass", "cup", "fork",
    "knife", "spoon", "bowl", "banana", "apple", "sandwich", "orange", "broccoli", "carrot", "hot dog", "pizza",
    "donut", "cake", "chair", "couch", "potted plant", "bed", "N/A", "dining table", "N/A", "N/A", "toilet",
    "N/A", "tv", "laptop", "mouse", "remote", "keyboard", "cell phone", "microwave", "oven", "toaster", "sink",
    "refrigerator", "N/A", "book", "clock", "vase", "scissors", "teddy bear", "hair drier", "toothbrush",
)
# fmt: on
"""torchvision's COCO label names by label index (``torchvision.models._meta._COCO_CATEGORIES``): 91 entries,
0 the background, ``"N/A"`` the ids COCO left unused; ``person`` = 1, ``chair`` = 62."""

_ARCHITECTURES = ("maskrcnn_resnet50_fpn", "maskrcnn_resnet50_fpn_v2")
_INSTALL = (
    "the 'maskrcnn' segmentation backend needs torchvision, which is not installed: install torchvision "
    "(pip install objmap[maskrcnn], or pip install torchvision matching your torch version), or use "
    "segmentation=gt on sequences with masks/"
)


def _import_torchvision():
    try:
        import torchvision  # noqa: F401
        import torchvision.models.detection as detection
    except ImportError as e:  # ModuleNotFoundError, or a torchvision built for another torch
        raise ImportError(f"{_INSTALL} ({e})") from e
    return detection


def load_torchvision_maskrcnn(
    weights: str | os.PathLike = "DEFAULT",
    architecture: str = "maskrcnn_resnet50_fpn",
    num_classes: int = len(COCO_CATEGORIES),
) -> tuple[torch.nn.Module, tuple[str, ...]]:
    """Build a torchvision Mask R-CNN in eval mode and the label names its weights use.

    Args:
        weights: ``"DEFAULT"`` or ``"COCO_V1"`` (torchvision's COCO weights, downloaded once into the torch hub
            cache), or the path of a ``.pth`` state dict for ``architecture`` (a plain state dict, or a dict
            with the state dict under ``"model"`` as torchvision's training references save it).
        architecture: ``maskrcnn_resnet50_fpn`` or ``maskrcnn_resnet50_fpn_v2``.
        num_classes: output classes of a state-dict checkpoint (91 for COCO, background included).

    Raises:
        ImportError: torchvision is missing (the message says how to install it).
        FileNotFoundError: ``weights`` is neither a torchvision weights name nor an existing file.
    """
    if architecture not in _ARCHITECTURES:
        raise ValueError(f"architecture: expected one of {list(_ARCHITECTURES)}, got {architecture!r}")
    detection = _import_torchvision()
    builder = getattr(detection, architecture)
    name = str(weights)
    if name.upper() in ("DEFAULT", "COCO_V1"):
        v2 = architecture.endswith("v2")
        enum = detection.MaskRCNN_ResNet50_FPN_V2_Weights if v2 else detection.MaskRCNN_ResNet50_FPN_Weights
        w = enum[name.upper()]
        model = builder(weights=w)
        labels = tuple(w.meta.get("categories", COCO_CATEGORIES))
    else:
        path = Path(name).expanduser()
        if not path.is_file():
            raise FileNotFoundError(
                f"weights: {path} not found; expected 'DEFAULT' (torchvision's COCO weights) or the path of a "
                f"{architecture} state dict (.pth)"
            )
        model = builder(weights=None, weights_backbone=None, num_classes=int(num_classes))
        state = torch.load(path, map_location="cpu", weights_only=True)
        if isinstance(state, dict) and "model" in state and isinstance(state["model"], dict):
            state = state["model"]
        try:
            model.load_state_dict(state)
        except RuntimeError as e:
            raise ValueError(
                f"weights: {path} is not a {architecture} state dict with {num_classes} classes: {e}"
            ) from None
        labels = COCO_CATEGORIES
    return model.eval(), labels


def detections_from_torchvision(
    output: dict[str, torch.Tensor],
    image_size: tuple[int, int],
    label_names: Sequence[str] = COCO_CATEGORIES,
    classes: Sequence[str] | None = ("chair", "person"),
    score_threshold: float = 0.5,
    mask_threshold: float = 0.5,
    min_pixels: int = 50,
    exclusive: bool = True,
) -> Detections:
    r"""Turn one image's torchvision Mask R-CNN output into :class:`Detections` (see the module docstring).

    Args:
        output: ``{"labels": (N,) int64, "scores": (N,) float, "masks": (N, 1, H, W) float in [0, 1]}``
            (``"boxes"`` is ignored; ``masks`` may also be ``(N, H, W)``).
        image_size: ``(H, W)`` of the input image.
        label_names: class name of each label index (COCO's by default).
        classes: keep only these classes (normalised, see :func:`canonical_class`); ``None`` keeps all.
        score_threshold, mask_threshold: in ``[0, 1]``.
        min_pixels: drop masks with fewer pixels (after ``exclusive``).
        exclusive: resolve overlaps, each pixel to the highest-scoring mask.
    """
    H, W = int(image_size[0]), int(image_size[1])
    if not isinstance(output, dict) or not {"labels", "scores", "masks"} <= set(output):
        keys = sorted(output) if isinstance(output, dict) else type(output).__name__
        raise ValueError(f"model output: expected a dict with 'labels', 'scores' and 'masks', got {keys}")
    labels = torch.as_tensor(output["labels"]).flatten().long().cpu()
    scores = torch.as_tensor(output["scores"]).flatten().float()
    masks = torch.as_tensor(output["masks"])
    n = labels.numel()
    if masks.dim() == 4 and masks.shape[1] == 1:
        masks = masks[:, 0]
    if tuple(masks.shape) != (n, H, W) or scores.numel() != n:
        raise ValueError(
            f"model output: expected {n} scores and masks of shape ({n}, 1, {H}, {W}) for {n} labels on a "
            f"{W}x{H} image, got scores {list(scores.shape)} and masks {list(output['masks'].shape)}"
        )
    if n and (int(labels.min()) < 0 or int(labels.max()) >= len(label_names)):
        raise ValueError(f"model output: labels {labels.tolist()} out of range for {len(label_names)} label names")
    wanted = _canonical_set(classes, "classes")
    names = [canonical_class(label_names[i]) for i in labels.tolist()]
    keep = [
        k
        for k in range(n)
        if (wanted is None or names[k] in wanted) and float(scores[k]) >= score_threshold and names[k] != "n/a"
    ]
    keep.sort(key=lambda k: -float(scores[k]))
    if not masks.is_floating_point():
        masks = masks.float() / (255.0 if n and float(masks.max()) > 1 else 1.0)
    idx = torch.tensor(keep, dtype=torch.long, device=masks.device)
    det = Detections(
        masks=masks[idx] >= mask_threshold,
        classes=[names[k] for k in keep],
        scores=scores[idx.to(scores.device)].to(torch.float32),
        ids=None,
    )
    if exclusive:
        return make_exclusive(det, min_pixels)
    return det.select(det.areas.cpu() >= max(int(min_pixels), 1))


class MaskRCNNSegmenter(Segmenter, name="maskrcnn"):
    """torchvision Mask R-CNN instance segmentation.

    Args:
        weights: ``"DEFAULT"`` (torchvision's COCO weights; needs a download the first time) or a path to a
            state dict; see :func:`load_torchvision_maskrcnn`.
        classes: classes to keep (COCO names; ``"human"`` is accepted for ``"person"``).
        score_threshold: minimum detection score.
        mask_threshold: threshold on the soft mask probabilities.
        min_pixels: drop masks with fewer pixels.
        exclusive: give each pixel to the highest-scoring mask (overlapping masks would fuse one pixel twice).
        architecture: ``maskrcnn_resnet50_fpn`` (the paper's Mask R-CNN) or ``maskrcnn_resnet50_fpn_v2``.
        device: where the network runs (``"cpu"``, ``"cuda"``); masks come back on the frame's device.
        model: a ready model instead of building one (anything with torchvision's inference signature); then
            ``weights`` and ``architecture`` are ignored and ``label_names`` names its labels.
        label_names: label index -> name for ``model`` (COCO's by default).
    """

    def __init__(
        self,
        weights: str | os.PathLike = "DEFAULT",
        classes: Sequence[str] | None = ("chair", "person"),
        score_threshold: float = 0.5,
        mask_threshold: float = 0.5,
        min_pixels: int = 50,
        exclusive: bool = True,
        architecture: str = "maskrcnn_resnet50_fpn",
        device: str = "cpu",
        model: Callable[[list[torch.Tensor]], list[dict[str, torch.Tensor]]] | None = None,
        label_names: Sequence[str] | None = None,
    ):
        for name, v in (("score_threshold", score_threshold), ("mask_threshold", mask_threshold)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= float(v) <= 1.0:
                raise ValueError(f"{name}: expected a number in [0, 1], got {v!r}")
        if isinstance(min_pixels, bool) or not isinstance(min_pixels, int) or min_pixels < 1:
            raise ValueError(f"min_pixels: expected an integer >= 1, got {min_pixels!r}")
        self._classes = _canonical_set(classes, "classes")
        self.score_threshold = float(score_threshold)
        self.mask_threshold = float(mask_threshold)
        self.min_pixels = int(min_pixels)
        self.exclusive = bool(exclusive)
        self.device = torch.device(device)
        if model is None:
            model, labels = load_torchvision_maskrcnn(weights, architecture)
            model = model.to(self.device)
        else:
            if not callable(model):
                raise TypeError(f"model: expected a callable (a torchvision Mask R-CNN), got {type(model).__name__}")
            labels = COCO_CATEGORIES
        self.model = model
        self.label_names = tuple(label_names) if label_names is not None else tuple(labels)
        if self._classes is not None:
            known = {canonical_class(n) for n in self.label_names}
            missing = [c for c in self._classes if c not in known]
            if missing:
                raise ValueError(f"classes: {missing} are not among the model's labels (e.g. {self.label_names[1:6]})")

    @property
    def classes(self) -> tuple[str, ...] | None:
        return self._classes

    def __call__(self, frame: Frame) -> Detections:
        rgb = frame.rgb
        if rgb.dim() != 3 or rgb.shape[-1] != 3 or rgb.dtype != torch.uint8:
            raise ValueError(
                f"frame {frame.index}: rgb: expected an (H, W, 3) uint8 image, got {rgb.dtype} {list(rgb.shape)}"
            )
        H, W = int(rgb.shape[0]), int(rgb.shape[1])
        image = rgb.to(self.device).permute(2, 0, 1).float().div_(255.0)
        with torch.inference_mode():
            outputs = self.model([image])
        if not isinstance(outputs, (list, tuple)) or len(outputs) != 1:
            raise ValueError(f"model: expected a list with one output dict per image, got {type(outputs).__name__}")
        det = detections_from_torchvision(
            outputs[0],
            (H, W),
            self.label_names,
            self._classes,
            self.score_threshold,
            self.mask_threshold,
            self.min_pixels,
            self.exclusive,
        )
        return det.to(rgb.device)

    def __repr__(self) -> str:
        return (
            f"MaskRCNNSegmenter(classes={self.classes}, score_threshold={self.score_threshold}, "
            f"mask_threshold={self.mask_threshold}, min_pixels={self.min_pixels}, exclusive={self.exclusive})"
        )
