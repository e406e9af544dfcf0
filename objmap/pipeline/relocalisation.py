r"""Step 6 of the mapper (:mod:`objmap.pipeline.mapper`): the rules that decide what a detection no object
matched may be — an object of the map seen again, or a new object.

* **Object permanence.** Objects far from the estimate are candidates only when *displaced*
  (:func:`displaced`): moved before, or their place since seen empty (:func:`seen_empty`).
* **Candidates.** :func:`relocalisation_candidates` lists the objects to fit to the detection, best first.
* **The image border.** A detection cut by it (:func:`at_border`) starts an object only once such detections
  have persisted at one place (:func:`border_persists`).

The functions are pure: :class:`~objmap.pipeline.mapper.ObjectMapper` applies them with its
:class:`~objmap.pipeline.config.MapperConfig`, its map and its renderer.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import torch

from objmap.pipeline.config import MapperConfig
from objmap.pipeline.objects import MappedObject, tentative

__all__ = ["at_border", "border_persists", "displaced", "relocalisation_candidates", "seen_empty"]


def at_border(mask: torch.Tensor, cfg: MapperConfig) -> bool:
    """Whether a detection touches the image border (within ``border_pixels``): the object is cut by it."""
    b = cfg.border_pixels
    if b <= 0:
        return False
    return bool(mask[:b].any() or mask[-b:].any() or mask[:, :b].any() or mask[:, -b:].any())


def border_persists(
    runs: list[dict], cls: str, T_wo: torch.Tensor, s: float, now: int, cfg: MapperConfig
) -> tuple[bool, list[dict]]:
    """Count an unexplained detection of ``cls`` cut by the border, estimated at ``T_wo`` (scale ``s``) in frame
    ``now``: it continues the run of the last frame's such detection of its class within ``duplicate_distance``
    scales (else a new run starts; runs not continued are dropped). Returns whether its run has reached
    ``border_start_frames`` frames (then the run ends: the object is started), and the runs still pending
    (``runs`` itself when ``border_start_frames`` is 0)."""
    n = cfg.border_start_frames
    if n <= 0:
        return False, runs
    c = T_wo[:3, 3]
    runs = [r for r in runs if r["frame"] >= now - 1]
    run = None
    for r in runs:
        near = float((r["centre"] - c).norm()) < cfg.duplicate_distance * max(s, r["scale"])
        if r["frame"] == now - 1 and r["cls"] == cls and near:
            run = r
            break
    if run is None:
        run = {"cls": cls, "count": 0}
        runs.append(run)
    run.update(count=run["count"] + 1, frame=now, centre=c.clone(), scale=s)
    if run["count"] >= n:
        runs.remove(run)
        return True, runs
    return False, runs


def displaced(o: MappedObject, cfg: MapperConfig) -> bool:
    """Whether ``o`` may no longer be where it was last tracked: it has *vanished* from there (its place
    seen empty: :func:`seen_empty`), or it is *mobile* —
    tracked more than ``duplicate_distance`` scales from where it was first seen. An object never seen to
    move that far is where it was while out of view (object permanence), even if its last frames failed
    (it typically fails while the border cuts it on the way out): no detection elsewhere takes its id.
    A lost object is not displaced by being lost: its model overlaps its own detection by only 0.1-0.3, so
    a chair standing still is lost now and then. (Counting lost, untracked, not-static or merely in-view
    objects as displaced let the 600-frame ``long`` run swap its static chairs' ids.)"""
    return o.vanished or o.travelled > cfg.duplicate_distance * o.scale


def seen_empty(rendered: torch.Tensor, dets: torch.Tensor, others: torch.Tensor, cfg: MapperConfig) -> bool:
    """Whether the place of an unmatched object is seen empty: its model, rendered there (``rendered``,
    occlusions by the other objects resolved), covers at least ``min_pixels`` pixels with depth, under
    10% of them covered by a detection of a mapped class (``dets``, their union) and under half by any
    other detection (``others``: a person or a table in front of it)."""
    n = int(rendered.sum())
    if n < cfg.min_pixels:
        return False
    return float((rendered & dets).sum()) < 0.1 * n and float((rendered & others).sum()) < 0.5 * n


def relocalisation_candidates(
    objects: Iterable[MappedObject],
    cls: str,
    T_wo: torch.Tensor,
    s: float,
    taken: set,
    cfg: MapperConfig,
    overlap: Callable[[MappedObject], float],
) -> list[MappedObject]:
    """The objects of the map that an unmatched detection may show again (:mod:`objmap.pipeline.mapper`, step
    6), best first, at most ``reloc_max_candidates``: objects of ``cls`` not ``taken`` in this frame (and with a
    mesh to render) that either lie within ``duplicate_distance`` of their own scale from the estimate ``T_wo``
    (nearest first: a detection that failed association, an object lost where it stands), or are *displaced*
    (:func:`displaced`) and no longer tentative (tracked in ``confirm_frames`` frames), their scale agrees with
    ``s`` within ``reloc_scale_ratio`` and their model placed alone at ``T_wo`` overlaps the detection by at
    least ``reloc_iou`` (``overlap(o)``, the mask IoU; by shape: objects wherever they were, e.g. carried away
    while unseen). A tentative object that vanished is not moved elsewhere by shape: it was started a frame or
    two ago, from a view that may have been wrong, and is dropped if it is not tracked (on a room with a small
    far chair, such objects were fitted onto other chairs' detections 1.4-1.8 m away)."""
    near, scored = [], []
    for o in objects:
        if o.id in taken or o.cls != cls or o.render_mesh() is None:
            continue
        dist = float((o.centre_world() - T_wo[:3, 3]).norm())
        if dist < cfg.duplicate_distance * o.scale:
            near.append((dist, o))  # (a partial view's scale is unreliable: not compared here)
            continue
        if not displaced(o, cfg):
            continue  # object permanence: it is where it was, not here
        if tentative(o, cfg):
            continue  # a tentative object is not moved across the room by shape: it is dropped if it fails
        if max(o.scale, s) / max(min(o.scale, s), 1e-9) > cfg.reloc_scale_ratio:
            continue
        iou = overlap(o)
        if iou >= cfg.reloc_iou:
            scored.append((iou, o))
    near.sort(key=lambda x: x[0])
    scored.sort(key=lambda x: -x[0])
    return ([o for _, o in near] + [o for _, o in scored])[: cfg.reloc_max_candidates]
