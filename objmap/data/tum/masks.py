r"""The instance masks of a TUM sequence (``masks/``, this project's synthetic extension and a detector's output).

Layout::

    masks/<depth file name>       instance image per frame, 8-bit (PIL mode L, or P: the palette index is the
                                  id) or 16-bit, 0 = background, else the object id
    masks/<depth file stem>.json  optional, per frame: {"<id>": {"class": "chair", "score": 0.93}, ...} (score
                                  in [0, 1], default 1); gives that frame's classes and scores and takes
                                  precedence over instances.json
    masks/instances.json          {"<id>": "<class>"} (score 1); optional when every frame has its JSON

:func:`read_mask_folder` checks the folder when a sequence is opened, :func:`read_instance_mask` reads one
frame's mask with its classes and scores.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from objmap.data.frame import DataError
from objmap.data.tum.images import _as_uint16, _check_mask_mode, _open, _pixels, _probe
from objmap.data.tum.textfiles import _is_folder, _read_json_object

__all__ = ["read_instance_mask", "read_mask_folder"]

FrameInstances = dict[int, tuple[str, float]]
"""``{id: (class, score)}`` of one frame."""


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


def read_mask_folder(
    root: Path, depth_paths: list[Path], width: int, height: int
) -> tuple[dict[int, str] | None, list[Path] | None, list[FrameInstances | None] | None]:
    """``root/masks/``: the class of each id (``instances.json``, optional when every frame has its JSON), the
    mask of each frame (checked: present, 8- or 16-bit, of the frame's size) and the per-frame JSONs.

    Args:
        root: the sequence folder.
        depth_paths: the depth image of each frame (a frame's mask has its file name).
        width, height: the frames' image size.

    Returns:
        ``(instance_classes, mask_paths, frame_instances)``: ``{id: class}`` from ``instances.json`` or
        ``None``; the mask of each frame; per frame its JSON's ``{id: (class, score)}`` or ``None``. All three
        ``None`` without ``masks/``.

    Raises:
        DataError: naming the file that is missing or malformed.
    """
    masks_dir = root / "masks"
    if not masks_dir.exists():
        return None, None, None
    if not masks_dir.is_dir():
        raise DataError(f"{masks_dir}: expected a folder of instance masks, got a file")
    mask_paths = [masks_dir / p.name for p in depth_paths]
    for i, p in enumerate(mask_paths):
        _is_folder(p, f"the instance mask of frame {i} (an 8- or 16-bit PNG)")
        if not p.is_file():
            raise DataError(
                f"{p}: instance mask of frame {i} (depth image {depth_paths[i]}) not found; masks/ "
                f"must hold one instance PNG per depth image, with the same file name"
            )
        mode, size = _probe(p, "instance mask")
        _check_mask_mode(p, mode)
        if size != (width, height):
            raise DataError(f"{p}: is {size[0]}x{size[1]}, expected {width}x{height} like {depth_paths[i]}")
    frame_jsons = [p.with_suffix(".json") for p in mask_paths]
    frame_instances = [_read_frame_instances(j) if j.exists() else None for j in frame_jsons]
    inst_json = masks_dir / "instances.json"
    if not inst_json.exists():
        missing = [j for j, f in zip(frame_jsons, frame_instances, strict=True) if f is None]
        if missing:
            raise DataError(
                f"{inst_json}: not found, and {missing[0]} (frame {frame_jsons.index(missing[0])}) neither: "
                f"masks/ holds one 8- or 16-bit instance PNG per depth image (same file name) and "
                f'instances.json mapping each id to its class ({{"<id>": "<class>"}}), or beside each mask '
                f"a JSON of that frame's ids ({_FRAME_JSON_FORMAT})"
            )
        return None, mask_paths, frame_instances
    _is_folder(inst_json, '{"<id>": "<class>"}')
    data = _read_json_object(inst_json, (), '{"<id>": "<class>"}')
    classes: dict[int, str] = {}
    for key, cls in data.items():
        classes[_instance_id(inst_json, key)] = cls
        if not isinstance(cls, str) or not cls.strip():
            raise DataError(f"{inst_json}: class of id {key} must be a non-empty string, got {cls!r}")
    return classes, mask_paths, frame_instances


def read_instance_mask(
    mask_path: Path,
    width: int,
    height: int,
    depth_path: Path,
    instance_classes: dict[int, str] | None,
    frame_instances: FrameInstances | None,
) -> tuple[torch.Tensor, dict[int, str], dict[int, float]]:
    """One frame's instance mask, with the class and score of each id it holds.

    Args:
        mask_path: ``masks/<depth file name>``.
        width, height: the frame's image size.
        depth_path: the frame's depth image (named in errors).
        instance_classes: ``{id: class}`` of ``masks/instances.json``, or ``None``.
        frame_instances: the frame's JSON ``{id: (class, score)}``, or ``None``; takes precedence.

    Returns:
        ``(masks, classes, scores)``: the ids :math:`(H, W)` int64 (0 = background), ``{id: class}`` and
        ``{id: score}`` of the ids present.

    Raises:
        DataError: a mask of the wrong mode or size, or an id listed nowhere.
    """
    with _open(mask_path, "instance mask") as im:
        _check_mask_mode(mask_path, im.mode)
        if im.size != (width, height):
            raise DataError(f"{mask_path}: is {im.size[0]}x{im.size[1]}, expected {width}x{height} like {depth_path}")
        m = _as_uint16(mask_path, _pixels(mask_path, im, "instance mask"), "instance mask")
    m = m.astype(np.int64)
    ids = [int(v) for v in np.unique(m) if v != 0]
    known = {k: (c, 1.0) for k, c in (instance_classes or {}).items()}
    listed_in = [mask_path.parent / "instances.json"] if instance_classes is not None else []
    if frame_instances is not None:
        known.update(frame_instances)
        listed_in.insert(0, mask_path.with_suffix(".json"))
    unknown = [v for v in ids if v not in known]
    if unknown:
        where = " or ".join(str(p) for p in listed_in)
        raise DataError(f"{mask_path}: instance id(s) {unknown} are not listed in {where}")
    return torch.from_numpy(m), {v: known[v][0] for v in ids}, {v: known[v][1] for v in ids}
