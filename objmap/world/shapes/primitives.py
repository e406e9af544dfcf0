r"""Signed distance primitives for the procedural shapes, and their union.

Each primitive is a pure function on tensors (points :math:`(*, 3)` to distances :math:`(*)`, negative inside)
that is an *exact* signed distance, inside and outside, plus a small class that places it in the world
(centre, rotation, end points) and carries the id of the part it belongs to. An oriented primitive evaluates
its function on the query points rotated into its local frame, :math:`q = R^\top (p - c)`, which keeps the
distance exact because rotations preserve lengths.

A union of primitives has :math:`\mathrm{sdf}(p) = \min_k \mathrm{sdf}_k(p)`: exact outside the union, and
inside a lower bound of the depth (:math:`|\mathrm{sdf}|` is at most the distance to the surface), so it is
1-Lipschitz everywhere and can be sphere-traced.

The functions follow the exact formulas collected by I. Quilez ("distance functions", iquilezles.org); the
arc tube (a torus segment) is derived here: the nearest point of a circular arc to :math:`p` is the radial
projection of :math:`p` when its angle falls inside the arc, else the nearer end point.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np
import torch

from objmap.geometry.checks import check_shape

__all__ = [
    "rounded_box_sdf",
    "capsule_sdf",
    "round_cone_sdf",
    "capped_cylinder_sdf",
    "arc_tube_sdf",
    "rotation_x",
    "rotation_y",
    "rotation_z",
    "frame_from_axis",
    "Primitive",
    "RoundedBox",
    "Capsule",
    "RoundCone",
    "CappedCylinder",
    "ArcTube",
    "PrimitiveUnion",
]


# ---------------------------------------------------------------------------------------------------------------
# Pure functions (local frames)


def rounded_box_sdf(
    q: torch.Tensor, half: torch.Tensor, edge: float = 0.0, corner: float | None = None
) -> torch.Tensor:
    r"""Exact SDF of a box centred at the origin, axis-aligned, with rounded edges.

    Args:
        q: points :math:`(*, 3)` in the box's frame.
        half: half sizes :math:`(3,)` (the rounding stays inside them).
        edge: radius of every edge.
        corner: radius of the four edges parallel to the local y axis (the corners seen from above), at least
            ``edge``; ``corner = half_x = half_z`` makes a disc. ``None`` means ``edge``.
    """
    corner = edge if corner is None else max(corner, edge)
    a = half[0] - edge
    b = half[2] - edge
    c = corner - edge
    k_x = q[..., 0].abs() - a + c
    k_z = q[..., 2].abs() - b + c
    d2 = torch.sqrt(k_x.clamp_min(0) ** 2 + k_z.clamp_min(0) ** 2) + torch.maximum(k_x, k_z).clamp_max(0) - c
    w_y = q[..., 1].abs() - (half[1] - edge)
    out = torch.sqrt(d2.clamp_min(0) ** 2 + w_y.clamp_min(0) ** 2)
    return out + torch.maximum(d2, w_y).clamp_max(0) - edge


def capsule_sdf(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor, r: float) -> torch.Tensor:
    """Exact SDF of the segment ``a``-``b`` :math:`(3,)` thickened by radius ``r``."""
    pa, ba = p - a, b - a
    h = ((pa @ ba) / (ba @ ba).clamp_min(1e-30)).clamp(0, 1)
    return (pa - h[..., None] * ba).norm(dim=-1) - r


def round_cone_sdf(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor, ra: float, rb: float) -> torch.Tensor:
    """Exact SDF of the convex hull of the spheres ``(a, ra)`` and ``(b, rb)``; needs ``|ra - rb| < |b - a|``."""
    ba = b - a
    l2 = ba @ ba
    rr = ra - rb
    a2 = l2 - rr * rr
    il2 = 1.0 / l2
    pa = p - a
    y = pa @ ba
    z = y - l2
    x2 = ((pa * l2 - y[..., None] * ba) ** 2).sum(-1)
    y2 = y * y * l2
    z2 = z * z * l2
    k = math.copysign(1.0, rr) * rr * rr * x2
    d_b = torch.sqrt(x2 + z2) * il2 - rb
    d_a = torch.sqrt(x2 + y2) * il2 - ra
    d_side = (torch.sqrt(x2 * a2 * il2) + y * rr) * il2 - ra
    return torch.where(torch.sign(z) * a2 * z2 > k, d_b, torch.where(torch.sign(y) * a2 * y2 < k, d_a, d_side))


def capped_cylinder_sdf(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor, r: float, edge: float = 0.0) -> torch.Tensor:
    """Exact SDF of the cylinder of radius ``r`` whose axis runs from ``a`` to ``b``, rims rounded by ``edge``."""
    if edge > 0:
        u = (b - a) / (b - a).norm()
        return capped_cylinder_sdf(p, a + edge * u, b - edge * u, r - edge) - edge
    ba, pa = b - a, p - a
    baba = ba @ ba
    paba = pa @ ba
    x = (pa * baba - paba[..., None] * ba).norm(dim=-1) - r * baba
    y = (paba - baba * 0.5).abs() - baba * 0.5
    x2 = x * x
    y2 = y * y * baba
    inside = torch.maximum(x, y) < 0
    d = torch.where(inside, -torch.minimum(x2, y2), torch.where(x > 0, x2, 0.0) + torch.where(y > 0, y2, 0.0))
    return torch.sign(d) * d.abs().sqrt() / baba


def arc_tube_sdf(q: torch.Tensor, radius: float, r: float, angle0: float, angle1: float) -> torch.Tensor:
    r"""Exact SDF of a tube of radius ``r`` around a circular arc (a torus segment).

    The arc lies in the local xy-plane, centred at the origin, of radius ``radius``, from ``angle0`` to
    ``angle1`` (radians, from +x towards +y, ``angle0 < angle1 <= angle0 + 2 pi``; a span of :math:`2\pi`
    is a full torus). Its ends are round (hemispherical caps), so arcs and capsules sharing an end point and
    radius join into one smooth tube.
    """
    span = angle1 - angle0
    rho = torch.sqrt(q[..., 0] ** 2 + q[..., 1] ** 2)
    d_arc = torch.sqrt((rho - radius) ** 2 + q[..., 2] ** 2)
    if span >= 2 * math.pi - 1e-12:
        return d_arc - r
    phi = torch.atan2(q[..., 1], q[..., 0])
    rel = torch.remainder(phi - angle0, 2 * math.pi)
    e0 = q.new_tensor([radius * math.cos(angle0), radius * math.sin(angle0), 0.0])
    e1 = q.new_tensor([radius * math.cos(angle1), radius * math.sin(angle1), 0.0])
    d_end = torch.minimum((q - e0).norm(dim=-1), (q - e1).norm(dim=-1))
    return torch.where(rel <= span, d_arc, d_end) - r


# ---------------------------------------------------------------------------------------------------------------
# Rotations (numpy, used to build shapes)


def rotation_x(deg: float) -> np.ndarray:
    """Rotation by ``deg`` degrees about +x (right-handed): +y turns towards +z."""
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def rotation_y(deg: float) -> np.ndarray:
    """Rotation by ``deg`` degrees about +y (right-handed): +z turns towards +x."""
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def rotation_z(deg: float) -> np.ndarray:
    """Rotation by ``deg`` degrees about +z (right-handed): +x turns towards +y."""
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def frame_from_axis(axis: Sequence[float], column: int = 1, hint: Sequence[float] = (1.0, 0.0, 0.0)) -> np.ndarray:
    """A rotation whose column ``column`` is the unit ``axis``; the next column is ``hint`` made orthogonal."""
    u = np.asarray(axis, dtype=np.float64)
    u = u / np.linalg.norm(u)
    h = np.asarray(hint, dtype=np.float64)
    h = h - (h @ u) * u
    if np.linalg.norm(h) < 1e-8:
        h = np.array([0.0, 0.0, 1.0]) - u[2] * u
    h = h / np.linalg.norm(h)
    w = np.cross(u, h)
    cols = [None, None, None]
    cols[column], cols[(column + 1) % 3], cols[(column + 2) % 3] = u, h, w
    return np.stack(cols, axis=1)


# ---------------------------------------------------------------------------------------------------------------
# Placed primitives


def _vec(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64).reshape(3)


class Primitive(ABC):
    """A placed primitive: an exact SDF in the world frame, its support function and its part id."""

    part: int

    @abstractmethod
    def sdf(self, p: torch.Tensor) -> torch.Tensor:
        """Exact signed distance of points :math:`(*, 3)`, in the points' dtype and device."""

    @abstractmethod
    def support(self, d: np.ndarray) -> float:
        r"""Support function :math:`\max_{x \in \text{shape}} d \cdot x` for a unit direction ``d``."""

    @property
    @abstractmethod
    def anchor(self) -> np.ndarray:
        """A point inside the primitive :math:`(3,)`; its distance bounds the SDF from above."""

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact axis-aligned bounds ``(lo, hi)``, each :math:`(3,)`."""
        eye = np.eye(3)
        return (
            np.array([-self.support(-eye[i]) for i in range(3)]),
            np.array([self.support(eye[i]) for i in range(3)]),
        )


class RoundedBox(Primitive):
    """A box of half sizes ``half`` with rounded edges, centred at ``center``, local axes the columns of
    ``rotation`` (see :func:`rounded_box_sdf` for ``edge`` and ``corner``)."""

    def __init__(self, center, half, edge: float = 0.0, corner: float | None = None, rotation=None, part: int = 0):
        self.center, self.half = _vec(center), _vec(half)
        self.edge = float(min(edge, self.half.min()))
        self.corner = (
            self.edge if corner is None else float(np.clip(corner, self.edge, min(self.half[0], self.half[2])))
        )
        self.rotation = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
        self.part = part

    @property
    def anchor(self):
        return self.center

    def sdf(self, p):
        c = p.new_tensor(self.center)
        R = p.new_tensor(self.rotation)
        return rounded_box_sdf((p - c) @ R, p.new_tensor(self.half), self.edge, self.corner)

    def support(self, d):
        dl = self.rotation.T @ d
        e, c, h = self.edge, self.corner, self.half
        return float(
            self.center @ d
            + abs(dl[0]) * (h[0] - c)
            + abs(dl[2]) * (h[2] - c)
            + (c - e) * math.hypot(dl[0], dl[2])
            + abs(dl[1]) * (h[1] - e)
            + e
        )


class Capsule(Primitive):
    """The segment ``a``-``b`` thickened by ``r`` (``a == b`` gives a sphere)."""

    def __init__(self, a, b, r: float, part: int = 0):
        self.a, self.b, self.r, self.part = _vec(a), _vec(b), float(r), part

    @property
    def anchor(self):
        return self.a

    def sdf(self, p):
        return capsule_sdf(p, p.new_tensor(self.a), p.new_tensor(self.b), self.r)

    def support(self, d):
        return float(max(self.a @ d, self.b @ d) + self.r)


class RoundCone(Primitive):
    """A tapered capsule: the convex hull of the spheres ``(a, ra)`` and ``(b, rb)``."""

    def __init__(self, a, b, ra: float, rb: float, part: int = 0):
        self.a, self.b, self.ra, self.rb, self.part = _vec(a), _vec(b), float(ra), float(rb), part
        if abs(self.ra - self.rb) >= np.linalg.norm(self.b - self.a):
            raise ValueError("RoundCone: expected |ra - rb| < |b - a| (one sphere must not contain the other)")

    @property
    def anchor(self):
        return self.a

    def sdf(self, p):
        return round_cone_sdf(p, p.new_tensor(self.a), p.new_tensor(self.b), self.ra, self.rb)

    def support(self, d):
        return float(max(self.a @ d + self.ra, self.b @ d + self.rb))


class CappedCylinder(Primitive):
    """A cylinder of radius ``r`` with axis from ``a`` to ``b`` and rims rounded by ``edge``."""

    def __init__(self, a, b, r: float, edge: float = 0.0, part: int = 0):
        self.a, self.b, self.r, self.part = _vec(a), _vec(b), float(r), part
        self.edge = float(min(edge, r, 0.5 * np.linalg.norm(self.b - self.a)))

    @property
    def anchor(self):
        return 0.5 * (self.a + self.b)

    def sdf(self, p):
        return capped_cylinder_sdf(p, p.new_tensor(self.a), p.new_tensor(self.b), self.r, self.edge)

    def support(self, d):
        axis = self.b - self.a
        length = np.linalg.norm(axis)
        u = axis / length
        du = float(d @ u)
        e = self.edge
        centre = 0.5 * (self.a + self.b)
        return float(centre @ d + abs(du) * (0.5 * length - e) + math.sqrt(max(0.0, 1 - du * du)) * (self.r - e) + e)


class ArcTube(Primitive):
    """A torus segment: tube of radius ``r`` around an arc of radius ``radius`` about ``center``.

    The arc lies in the plane spanned by the first two columns ``e1, e2`` of ``rotation``; angles are measured
    from ``e1`` towards ``e2`` (radians).
    """

    def __init__(self, center, rotation, radius: float, r: float, angle0: float, angle1: float, part: int = 0):
        self.center = _vec(center)
        self.rotation = np.asarray(rotation, dtype=np.float64)
        self.radius, self.r = float(radius), float(r)
        self.angle0, self.angle1 = float(angle0), float(angle1)
        if not self.angle0 < self.angle1 <= self.angle0 + 2 * math.pi + 1e-12:
            raise ValueError("ArcTube: expected angle0 < angle1 <= angle0 + 2 pi")
        self.part = part

    @classmethod
    def in_plane(cls, center, e1, e2, radius, r, angle0, angle1, part: int = 0) -> ArcTube:
        """An arc in the plane of the orthonormal world directions ``e1``, ``e2``."""
        e1, e2 = _vec(e1), _vec(e2)
        return cls(center, np.stack([e1, e2, np.cross(e1, e2)], axis=1), radius, r, angle0, angle1, part)

    @property
    def anchor(self):
        return self.point(self.angle0)

    def point(self, angle: float) -> np.ndarray:
        """The arc's centre-line point at ``angle`` (radians), world frame."""
        R = self.rotation
        return self.center + self.radius * (math.cos(angle) * R[:, 0] + math.sin(angle) * R[:, 1])

    def sdf(self, p):
        q = (p - p.new_tensor(self.center)) @ p.new_tensor(self.rotation)
        return arc_tube_sdf(q, self.radius, self.r, self.angle0, self.angle1)

    def support(self, d):
        dl = self.rotation.T @ d
        best = max(self.point(self.angle0) @ d, self.point(self.angle1) @ d)
        if math.hypot(dl[0], dl[1]) > 1e-12:
            star = math.atan2(dl[1], dl[0])
            if (star - self.angle0) % (2 * math.pi) <= self.angle1 - self.angle0:
                best = max(best, float(self.center @ d + self.radius * math.hypot(dl[0], dl[1])))
        return float(best + self.r)


class PrimitiveUnion:
    """The union of placed primitives: ``sdf = min_k sdf_k`` and, per point, the part of the nearest one.

    Args:
        primitives: the primitives, each with a ``part`` id.
    """

    def __init__(self, primitives: Sequence[Primitive]):
        if len(primitives) == 0:
            raise ValueError("PrimitiveUnion: expected at least one primitive")
        self.primitives = list(primitives)
        self.parts = np.array([p.part for p in self.primitives], dtype=np.int64)
        b = [p.bounds() for p in self.primitives]
        self._lo, self._hi = np.stack([x[0] for x in b]), np.stack([x[1] for x in b])
        self._anchors = np.stack([p.anchor for p in self.primitives])

    def sdf_and_part(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        r"""SDF :math:`(N,)` and part id :math:`(N,)` (``int64``) of the primitive with the smallest SDF.

        Exact, but each primitive is evaluated only at the points where it can be the minimum: inside its
        bounding box, or where the distance to that box (a lower bound of its SDF outside the box) is at most
        both the smallest SDF found so far and the distance to the nearest primitive's anchor point (an upper
        bound of the union's SDF).
        """
        check_shape(points, ["N", "3"], "points")
        lo = points.new_tensor(self._lo)
        hi = points.new_tensor(self._hi)
        bound = torch.cdist(points, points.new_tensor(self._anchors)).min(dim=-1).values
        best = torch.full_like(bound, float("inf"))
        part = torch.zeros(len(points), dtype=torch.int64, device=points.device)
        for k, prim in enumerate(self.primitives):
            box = torch.maximum(lo[k] - points, points - hi[k]).clamp_min(0).norm(dim=-1)
            idx = torch.nonzero(box <= torch.minimum(bound, best).clamp_min(0)).squeeze(-1)
            if len(idx) == 0:
                continue
            d = prim.sdf(points[idx])
            better = d < best[idx]
            idx, d = idx[better], d[better]
            best = best.index_put((idx,), d)
            part[idx] = prim.part
        return best, part

    def sdf(self, points: torch.Tensor) -> torch.Tensor:
        """SDF :math:`(N,)` of the union (see :meth:`sdf_and_part`)."""
        return self.sdf_and_part(points)[0]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact axis-aligned bounds ``(lo, hi)`` of the union."""
        return self._lo.min(0), self._hi.max(0)
