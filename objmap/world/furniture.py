r"""Static furniture and clutter of the synthetic rooms: a table with four legs and textured boxes.

Meshes are in their own frame: y up, standing on ``y = 0`` (the floor), centred on the origin in x and z; a
table's length runs along x and its width along z. Each comes with a per-face part index (table: 0 = top,
1 = legs; a box is one part) for the renderer's part colours. These are the occluders of the ``cluttered``
sequences (:mod:`objmap.world.sequence`): they are rigid and static, classes ``"table"`` and ``"box"`` — a
mapper that maps chairs takes them as background, as it would a detector's tables.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

__all__ = ["Furniture", "make_table", "make_box"]


@dataclass
class Furniture:
    """A rigid piece of furniture: its mesh (own frame, on the floor), per-face part, class and size.

    Attributes:
        mesh: the mesh, y up, lowest point at ``y = 0``, centred in x and z.
        face_part: :math:`(F,)` part index per face.
        cls: its class name (``"table"``, ``"box"``).
        extents: ``(x, y, z)`` size of its bounding box in metres.
    """

    mesh: trimesh.Trimesh
    face_part: np.ndarray
    cls: str
    extents: tuple[float, float, float]


def _box(extents, centre) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(centre)
    return m


def make_table(
    length: float, width: float, height: float = 0.74, top: float = 0.04, leg: float = 0.05, inset: float = 0.06
) -> Furniture:
    """A rectangular table: a top of ``length x top x width`` whose upper face is at ``height``, and four
    square legs of side ``leg``, ``inset`` in from the top's corners."""
    if not (length > 2 * (inset + leg) and width > 2 * (inset + leg) and height > top > 0):
        raise ValueError(f"table {length} x {width} x {height} m: too small for its legs and top")
    parts = [_box((length, top, width), (0.0, height - top / 2, 0.0))]
    lx, lz, lh = length / 2 - inset - leg / 2, width / 2 - inset - leg / 2, height - top
    for sx in (-1, 1):
        for sz in (-1, 1):
            parts.append(_box((leg, lh, leg), (sx * lx, lh / 2, sz * lz)))
    mesh = trimesh.util.concatenate(parts)
    face_part = np.concatenate([np.full(len(p.faces), int(i > 0)) for i, p in enumerate(parts)])
    return Furniture(mesh, face_part.astype(np.int64), "table", (float(length), float(height), float(width)))


def make_box(extents) -> Furniture:
    """A box of ``(x, y, z)`` extents standing on the floor (one part, textured by the renderer)."""
    ex = tuple(float(e) for e in extents)
    if len(ex) != 3 or min(ex) <= 0:
        raise ValueError(f"box extents {extents!r}: expected three positive sizes in metres")
    mesh = _box(ex, (0.0, ex[1] / 2, 0.0))
    return Furniture(mesh, np.zeros(len(mesh.faces), np.int64), "box", ex)
