r"""One interface for instance segmentation: a :class:`Segmenter` turns a :class:`~objmap.data.frame.Frame` into
:class:`Detections` (instance masks, class names, scores).

Adding a backend is one class and one config file::

    class MySegmenter(Segmenter, name="mine"):      # registers itself under "mine"
        def __init__(self, threshold: float = 0.5): ...
        @property
        def classes(self): return ("chair", "person")
        def __call__(self, frame): return Detections(masks, classes, scores)

    # conf/segmentation/mine.yaml
    _target_: objmap.segmentation.mine.MySegmenter
    threshold: 0.5

The mapper receives the built object (Hydra ``instantiate``), never a backend name; the registry
(:data:`SEGMENTERS`, :func:`make_segmenter`) is for code and tests that want to list or build backends by name.

**Class vocabulary.** Every backend reports class names in one vocabulary, COCO's (lower case, e.g.
``"chair"``, ``"person"``, ``"dining table"``). Names from other sources are mapped with
:data:`CLASS_ALIASES` by :func:`canonical_class`: the synthetic world of this project labels its walking
person ``"human"``, which becomes ``"person"``. Class filters given to a backend (``classes=["chair",
"human"]``) are normalised the same way, so either spelling selects the same detections.
"""

from __future__ import annotations

import abc
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import torch

from objmap.data.frame import Frame

__all__ = [
    "CLASS_ALIASES",
    "PERSON",
    "SEGMENTERS",
    "Detections",
    "Segmenter",
    "available_segmenters",
    "canonical_class",
    "make_exclusive",
    "make_segmenter",
]

PERSON = "person"
"""The canonical name of people (COCO's); the mapper excludes this class from tracking and fusion."""

CLASS_ALIASES: dict[str, str] = {
    "human": PERSON,
    "people": PERSON,
    "pedestrian": PERSON,
    "sofa": "couch",
    "diningtable": "dining table",
    "tvmonitor": "tv",
}
"""Other spellings -> the COCO name (lower-cased keys). ``"human"`` is what the synthetic sequences write."""


def canonical_class(name: str, aliases: Mapping[str, str] | None = None) -> str:
    """The COCO-vocabulary name of a class: stripped, lower-cased, then mapped by ``aliases`` (checked first)
    and :data:`CLASS_ALIASES`.

    Example:
        >>> canonical_class("Human")
        'person'
    """
    if not isinstance(name, str):
        raise TypeError(f"class name: expected a string, got {type(name).__name__} {name!r}")
    key = " ".join(name.strip().lower().split())
    if aliases:
        extra = {" ".join(str(k).strip().lower().split()): str(v) for k, v in aliases.items()}
        if key in extra:
            return canonical_class(extra[key])
    return CLASS_ALIASES.get(key, key)


def _canonical_set(classes: Iterable[str] | None, name: str, aliases: Mapping[str, str] | None = None):
    if classes is None:
        return None
    if isinstance(classes, str):
        raise TypeError(f"{name}: expected a list of class names, got the string {classes!r} (write [{classes!r}])")
    out = tuple(dict.fromkeys(canonical_class(c, aliases) for c in classes))
    if not out:
        raise ValueError(f"{name}: expected at least one class name (or null for every class)")
    return out


@dataclass(frozen=True)
class Detections:
    r"""Instance detections of one frame.

    Attributes:
        masks: :math:`(K, H, W)` ``torch.bool``, one binary mask per detection.
        classes: ``K`` class names in the COCO vocabulary (see :func:`canonical_class`).
        scores: :math:`(K,)` float32 confidences in ``[0, 1]`` (1 for ground-truth masks).
        ids: :math:`(K,)` int64 instance id in the source where known (the ground-truth id for ``gt``), else
            ``None``. For debugging and evaluation only: the mapper must not use it for data association.
    """

    masks: torch.Tensor
    classes: list[str]
    scores: torch.Tensor
    ids: torch.Tensor | None = None

    def __post_init__(self):
        m = self.masks
        if not isinstance(m, torch.Tensor) or m.dim() != 3 or m.dtype != torch.bool:
            got = f"{m.dtype} of shape {list(m.shape)}" if isinstance(m, torch.Tensor) else type(m).__name__
            raise ValueError(f"masks: expected a (K, H, W) torch.bool tensor, got {got}")
        k = m.shape[0]
        if not isinstance(self.classes, list) or len(self.classes) != k:
            raise ValueError(f"classes: expected a list of {k} class names (one per mask), got {self.classes!r}")
        if not all(isinstance(c, str) for c in self.classes):
            raise ValueError(f"classes: expected strings, got {self.classes!r}")
        s = self.scores
        if not isinstance(s, torch.Tensor) or tuple(s.shape) != (k,) or not torch.is_floating_point(s):
            got = f"{s.dtype} of shape {list(s.shape)}" if isinstance(s, torch.Tensor) else type(s).__name__
            raise ValueError(f"scores: expected a ({k},) floating-point tensor, got {got}")
        if k and not bool(torch.isfinite(s).all()):
            raise ValueError("scores: expected finite values")
        if self.ids is not None:
            i = self.ids
            if not isinstance(i, torch.Tensor) or tuple(i.shape) != (k,) or i.dtype != torch.int64:
                got = f"{i.dtype} of shape {list(i.shape)}" if isinstance(i, torch.Tensor) else type(i).__name__
                raise ValueError(f"ids: expected a ({k},) torch.int64 tensor or None, got {got}")

    @classmethod
    def empty(cls, height: int, width: int, device: torch.device | str = "cpu") -> Detections:
        """No detection, for an image of ``height x width``."""
        return cls(
            masks=torch.zeros(0, int(height), int(width), dtype=torch.bool, device=device),
            classes=[],
            scores=torch.zeros(0, dtype=torch.float32, device=device),
            ids=None,
        )

    def __len__(self) -> int:
        return int(self.masks.shape[0])

    @property
    def image_size(self) -> tuple[int, int]:
        """``(H, W)``."""
        return int(self.masks.shape[1]), int(self.masks.shape[2])

    @property
    def areas(self) -> torch.Tensor:
        """:math:`(K,)` int64 pixel count of each mask."""
        return self.masks.flatten(1).sum(1)

    def select(self, keep: torch.Tensor | Sequence[int] | Sequence[bool]) -> Detections:
        """The detections picked by ``keep``: a :math:`(K,)` bool mask or a list/tensor of indices (in order)."""
        keep_t = torch.as_tensor(keep, device=self.masks.device)
        if keep_t.dtype == torch.bool:
            if tuple(keep_t.shape) != (len(self),):
                raise ValueError(f"keep: expected a ({len(self)},) bool mask, got shape {list(keep_t.shape)}")
            idx = torch.nonzero(keep_t).flatten()
        else:
            idx = keep_t.long().flatten()
            if idx.numel() and (int(idx.min()) < 0 or int(idx.max()) >= len(self)):
                raise IndexError(f"keep: indices must be in [0, {len(self)}), got {idx.tolist()}")
        il = idx.tolist()
        return Detections(
            masks=self.masks[idx],
            classes=[self.classes[i] for i in il],
            scores=self.scores[idx.to(self.scores.device)],
            ids=None if self.ids is None else self.ids[idx.to(self.ids.device)],
        )

    def to(self, device: torch.device | str) -> Detections:
        """The same detections with every tensor on ``device``."""
        return Detections(
            self.masks.to(device),
            list(self.classes),
            self.scores.to(device),
            None if self.ids is None else self.ids.to(device),
        )

    def instance_image(self) -> torch.Tensor:
        r""":math:`(H, W)` int64 image, 0 for background and ``k + 1`` where detection ``k`` covers the pixel (the
        last detection wins where masks overlap)."""
        K, H, W = self.masks.shape
        out = torch.zeros(H, W, dtype=torch.int64, device=self.masks.device)
        for k in range(K):
            out[self.masks[k]] = k + 1
        return out


def make_exclusive(det: Detections, min_pixels: int = 0) -> Detections:
    """Resolve overlaps between masks: each pixel goes to the covering detection of highest score (the
    earlier one on ties); detections left with fewer than ``min_pixels`` pixels (or none) are dropped.

    Detector masks (Mask R-CNN) overlap; fusing one pixel into two objects would corrupt both.
    """
    if len(det) == 0:
        return det
    order = torch.argsort(det.scores.detach().cpu(), descending=True, stable=True).to(det.masks.device)
    masks = det.masks[order].clone()
    taken = torch.zeros_like(masks[0])
    for k in range(masks.shape[0]):
        masks[k] &= ~taken
        taken |= masks[k]
    # Back to the original order.
    inv = torch.empty_like(order)
    inv[order] = torch.arange(len(order), device=order.device)
    masks = masks[inv]
    out = Detections(masks, list(det.classes), det.scores, det.ids)
    keep = out.areas >= max(int(min_pixels), 1)
    return out.select(keep.cpu())


SEGMENTERS: dict[str, type[Segmenter]] = {}
"""Every backend class by its registered name (filled by subclassing :class:`Segmenter` with ``name=``)."""


class Segmenter(abc.ABC):
    """An instance segmentation backend: ``segmenter(frame) -> Detections``.

    Subclass with a registry name, ``class GTSegmenter(Segmenter, name="gt")``; the name must match the config
    file ``conf/segmentation/<name>.yaml``.
    """

    name: ClassVar[str] = ""

    def __init_subclass__(cls, name: str | None = None, **kwargs: Any):
        super().__init_subclass__(**kwargs)
        if name is None:
            return
        if not isinstance(name, str) or not name.isidentifier():
            raise ValueError(f"Segmenter name: expected an identifier like 'gt', got {name!r}")
        if name in SEGMENTERS and SEGMENTERS[name].__qualname__ != cls.__qualname__:
            raise ValueError(f"Segmenter name {name!r} is already taken by {SEGMENTERS[name].__qualname__}")
        cls.name = name
        SEGMENTERS[name] = cls

    @property
    @abc.abstractmethod
    def classes(self) -> tuple[str, ...] | None:
        """The class names (COCO vocabulary) this backend can output, or ``None`` where any class its source
        labels can come out (the ``gt`` backend without a class filter)."""

    @abc.abstractmethod
    def __call__(self, frame: Frame) -> Detections:
        """Detections of ``frame``, masks of the frame's size, on the frame's device."""

    def check_sequence(self, sequence: Any) -> None:
        """Refuse, at the door, a sequence this backend cannot segment (raise ``DataError`` naming it).

        Called once by the mapper before the first frame; the default accepts every sequence.
        """
        return None

    def __repr__(self) -> str:
        return f"{type(self).__name__}(classes={self.classes})"


def available_segmenters() -> list[str]:
    """Registered backend names (importing the backends that ship with objmap first)."""
    import objmap.segmentation  # noqa: F401  (registers gt and maskrcnn)

    return sorted(SEGMENTERS)


def make_segmenter(name: str, **options: Any) -> Segmenter:
    """Build the backend registered as ``name`` with ``options`` (its constructor's keyword arguments)."""
    names = available_segmenters()
    if name not in SEGMENTERS:
        raise ValueError(f"segmentation: unknown backend {name!r}; expected one of {names}")
    return SEGMENTERS[name](**options)
