r"""A procedural chair category: seeded, varied, with an exact SDF, a watertight mesh and part labels.

Every chair is built in metres with the floor at :math:`y = 0` and the seat centred over the origin: x
across the seat (the chair is mirror-symmetric in x), y up, and the front (the side a person sits down from)
towards +z; the back, where there is one, is at -z. It is then normalised into the **canonical frame** used by every
shape in objmap (the frame of ShapeNet-style normalised models, with the front towards +z):

- y up, front towards +z, the chair symmetric about the plane x = 0;
- the axis-aligned bounding box centred at the origin;
- the bounding box diagonal of length 1.

With :math:`c` the centre of the metric bounding box and :math:`s = 1 / \text{diagonal}`, a canonical point
is :math:`p = s (p_m - c)` and the SDF is scaled by the same factor:
:math:`\mathrm{sdf}(p) = s\,\mathrm{sdf}_m(p / s + c)`, so it stays a distance in canonical units. The floor
is the plane :math:`y = \text{lo}_y` (the bottom of the bounding box); legs, runners, casters or the base
touch it.

The SDF is a union (minimum) of the exact primitives of :mod:`objmap.world.shapes.primitives`, so it is exact
outside the chair and a lower bound of the depth inside. The mesh is marching cubes of that SDF on a grid of
spacing ``voxel`` (1/256 of the diagonal by default: 3.9 mm at unit scale, ~200 voxels along the height); each
face is labelled with the part of the primitive nearest its centroid (``face_part``, names in ``PART_NAMES``).

Families (``FAMILIES``) and the parameters drawn for each (all in :class:`ChairParams`):

- ``dining``: four legs (round, tapered, or square), splay, stretchers (none / side / H / box), a back panel
  on the seat or raised on two posts, tilt, rounded corners.
- ``stool``: no back; round or square seat, three or four splayed legs, none / ring / polygon footrest,
  seat heights from dining to bar stool.
- ``armchair``: wide, low, thick (cushion) seat, short legs, a thick tall back, arms on posts or side panels.
- ``office``: star base (four or five arms with casters) or disc base, gas-lift column, seat mechanism, a
  back panel on a spine, optional T arms.
- ``sled``: tubular frame — sled (two floor runners with bent uprights) or cantilever (runners, a front
  bend, tubes under the seat, rear bends into the back posts) — with a panel or rail back.
- ``slatback``: four legs, the rear ones continuing up as back posts, with vertical slats, spindles,
  horizontal (ladder) slats or an open frame (top rail only).

Seeds: ``make_chair(seed)`` is deterministic (the family is ``FAMILIES[seed % 6]``, the parameters come from
``numpy.random.default_rng([seed, family index])``). The splits are fixed and disjoint: ``train`` = seeds
0-999, ``val`` = 1000-1099, ``test`` = 1100-1199 (:func:`chair_split`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np
import torch
import trimesh

from objmap.geometry.checks import check_shape
from objmap.world.shapes.base import Shape, _sample_mesh, mesh_from_sdf
from objmap.world.shapes.primitives import (
    ArcTube,
    CappedCylinder,
    Capsule,
    Primitive,
    PrimitiveUnion,
    RoundCone,
    RoundedBox,
    frame_from_axis,
)

__all__ = [
    "FAMILIES",
    "PART_NAMES",
    "SPLITS",
    "ChairParams",
    "ProceduralChair",
    "chair_split",
    "sample_chair_params",
    "build_chair_primitives",
    "make_chair",
]

FAMILIES: tuple[str, ...] = ("dining", "stool", "armchair", "office", "sled", "slatback")
PART_NAMES: tuple[str, ...] = ("seat", "back", "legs", "arms", "stretchers", "base")
SEAT, BACK, LEGS, ARMS, STRETCHERS, BASE = range(6)

#: Seed ranges of the fixed splits.
SPLITS: dict[str, range] = {"train": range(0, 1000), "val": range(1000, 1100), "test": range(1100, 1200)}


def chair_split(name: str) -> list[int]:
    """The seeds of split ``name`` (``"train"``: 1,000 seeds, ``"val"``: 100, ``"test"``: 100)."""
    if name not in SPLITS:
        raise ValueError(f"chair_split: expected one of {sorted(SPLITS)}, got {name!r}")
    return list(SPLITS[name])


@dataclass(frozen=True)
class ChairParams:
    """Every parameter of one procedural chair (metres, degrees). Fields a family does not use keep defaults.

    Attributes:
        family: one of ``FAMILIES``.
        seat_width, seat_depth: seat size along x and z (for a round seat both are the diameter).
        seat_height: height of the seat's top above the floor.
        seat_thickness: seat slab thickness.
        seat_edge: rounding radius of the seat's edges.
        seat_corner: plan-view corner radius of the seat (half the width for a round seat).
        n_legs: number of legs (0 for pedestal and tube bases).
        leg_section: ``"round"`` (tapered capsule) or ``"square"`` (rounded box).
        leg_radius: leg radius (half width) at the top.
        leg_taper: bottom radius / top radius of round legs.
        leg_splay: outward tilt of the legs from vertical.
        leg_inset: distance from the seat edge to the legs.
        back_style: ``"none"``, ``"panel"``, ``"rails"``, ``"vertical_slats"``, ``"spindles"``,
            ``"horizontal_slats"`` or ``"open_frame"``.
        back_height: height of the back's top above the seat's top.
        back_tilt: backward tilt of the back from vertical.
        back_thickness: thickness of the back panel or rails.
        back_width: width of the back panel.
        back_gap: gap between the seat and the bottom of the back panel.
        back_corner: corner radius of the back panel's outline.
        n_slats: slats, spindles or rails of the back.
        slat_width: width of a vertical slat, radius of a spindle, height of a horizontal slat.
        rail_height: height of the top rail of a slat or rail back.
        arm_style: ``"none"``, ``"posts"``, ``"panel"`` or ``"T"``.
        arm_height: height of the arm rests above the seat's top.
        arm_width, arm_thickness: size of an arm rest.
        stretchers: ``"none"``, ``"side"``, ``"H"``, ``"box"``, ``"ring"`` or ``"polygon"``.
        stretcher_height, stretcher_radius: height above the floor and radius of the stretchers.
        base_style: ``"legs"``, ``"star"``, ``"disc"``, ``"sled"`` or ``"cantilever"``.
        n_base_arms: arms of a star base.
        base_radius: reach of a star base's arms / radius of a disc base.
        column_radius: radius of an office chair's column.
        caster_radius: radius of a caster.
        tube_radius, bend_radius: tube and bend radii of a tubular frame.
    """

    family: str
    seat_width: float
    seat_depth: float
    seat_height: float
    seat_thickness: float
    seat_edge: float
    seat_corner: float
    n_legs: int = 0
    leg_section: str = "round"
    leg_radius: float = 0.0
    leg_taper: float = 1.0
    leg_splay: float = 0.0
    leg_inset: float = 0.0
    back_style: str = "none"
    back_height: float = 0.0
    back_tilt: float = 0.0
    back_thickness: float = 0.0
    back_width: float = 0.0
    back_gap: float = 0.0
    back_corner: float = 0.0
    n_slats: int = 0
    slat_width: float = 0.0
    rail_height: float = 0.0
    arm_style: str = "none"
    arm_height: float = 0.0
    arm_width: float = 0.0
    arm_thickness: float = 0.0
    stretchers: str = "none"
    stretcher_height: float = 0.0
    stretcher_radius: float = 0.0
    base_style: str = "legs"
    n_base_arms: int = 0
    base_radius: float = 0.0
    column_radius: float = 0.0
    caster_radius: float = 0.0
    tube_radius: float = 0.0
    bend_radius: float = 0.0

    def replace(self, **changes) -> ChairParams:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


# ---------------------------------------------------------------------------------------------------------------
# Sampling the parameters


class _Draw:
    """Uniform draws from one generator, rounded to 4 decimals (0.1 mm) so parameters print cleanly."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng

    def u(self, lo: float, hi: float) -> float:
        return round(float(self.rng.uniform(lo, hi)), 4)

    def choice(self, options, p=None):
        return options[int(self.rng.choice(len(options), p=p))]

    def integer(self, lo: int, hi: int) -> int:
        """An integer in ``[lo, hi]``."""
        return int(self.rng.integers(lo, hi + 1))

    def coin(self, p: float) -> bool:
        return bool(self.rng.random() < p)


def _legs(r: _Draw, radius=(0.014, 0.026), splay=(0.0, 8.0), inset=(0.0, 0.035)) -> dict:
    section = r.choice(("round", "square"))
    return dict(
        leg_section=section,
        leg_radius=r.u(*radius),
        leg_taper=r.u(0.55, 1.0) if section == "round" else 1.0,
        leg_splay=r.u(*splay),
        leg_inset=r.u(*inset),
    )


def _sample_dining(r: _Draw) -> dict:
    w, d, t = r.u(0.40, 0.50), r.u(0.39, 0.50), r.u(0.02, 0.05)
    edge = r.u(0.003, 0.45 * t)
    stretch = r.choice(("none", "side", "H", "box"), p=(0.4, 0.2, 0.2, 0.2))
    back_w = round(r.u(0.8, 1.0) * w, 4)
    back_h = r.u(0.28, 0.46)
    gap = 0.0 if r.coin(0.5) else r.u(0.05, 0.14)
    return dict(
        seat_width=w,
        seat_depth=d,
        seat_height=r.u(0.42, 0.48),
        seat_thickness=t,
        seat_edge=edge,
        seat_corner=r.u(edge, 0.12),
        n_legs=4,
        **_legs(r),
        back_style="panel",
        back_height=back_h,
        back_tilt=r.u(0.0, 16.0),
        back_thickness=r.u(0.018, 0.04),
        back_width=back_w,
        back_gap=gap,
        back_corner=r.u(0.005, 0.45 * min(back_w, back_h - gap)),
        stretchers=stretch,
        stretcher_height=r.u(0.10, 0.22),
        stretcher_radius=r.u(0.008, 0.013),
    )


def _sample_stool(r: _Draw) -> dict:
    height = r.u(0.45, 0.80)
    t = r.u(0.025, 0.06)
    edge = r.u(0.004, 0.45 * t)
    if r.coin(0.6):  # round seat
        w = round(2 * r.u(0.15, 0.21), 4)
        d, corner, n_legs = w, w / 2, r.choice((3, 4))
    else:
        w = r.u(0.30, 0.42)
        d, corner, n_legs = round(w * r.u(0.85, 1.0), 4), r.u(edge, 0.08), 4
    tall = (height - 0.45) / 0.35
    footrest = r.choice(("none", "ring", "polygon"), p=(0.4, 0.3, 0.3))
    return dict(
        seat_width=w,
        seat_depth=d,
        seat_height=height,
        seat_thickness=t,
        seat_edge=edge,
        seat_corner=corner,
        n_legs=n_legs,
        **_legs(r, radius=(0.014, 0.025), splay=(2.0 + 4 * tall, 6.0 + 8 * tall), inset=(0.005, 0.04)),
        stretchers=footrest,
        stretcher_height=r.u(0.25, 0.42) * height + 0.05,
        stretcher_radius=r.u(0.009, 0.015),
    )


def _sample_armchair(r: _Draw) -> dict:
    w, d, t = r.u(0.48, 0.60), r.u(0.45, 0.56), r.u(0.05, 0.12)
    edge = r.u(0.005, 0.4 * t)
    back_h = r.u(0.35, 0.50)
    return dict(
        seat_width=w,
        seat_depth=d,
        seat_height=r.u(0.38, 0.46),
        seat_thickness=t,
        seat_edge=edge,
        seat_corner=r.u(edge, 0.1),
        n_legs=4,
        **_legs(r, radius=(0.018, 0.03), splay=(0.0, 5.0), inset=(0.0, 0.03)),
        back_style="panel",
        back_height=back_h,
        back_tilt=r.u(5.0, 18.0),
        back_thickness=r.u(0.05, 0.12),
        back_width=w,
        back_gap=0.0,
        back_corner=r.u(0.01, 0.12),
        arm_style=r.choice(("posts", "panel")),
        arm_height=r.u(0.16, 0.26),
        arm_width=r.u(0.05, 0.10),
        arm_thickness=r.u(0.03, 0.06),
    )


def _sample_office(r: _Draw) -> dict:
    w, d, t = r.u(0.44, 0.54), r.u(0.42, 0.52), r.u(0.05, 0.10)
    edge = r.u(0.01, 0.45 * t)
    back_w = round(r.u(0.75, 1.0) * w, 4)
    back_h = r.u(0.40, 0.65)
    gap = r.u(0.04, 0.14)
    star = r.coin(0.7)
    return dict(
        seat_width=w,
        seat_depth=d,
        seat_height=r.u(0.42, 0.52),
        seat_thickness=t,
        seat_edge=edge,
        seat_corner=r.u(edge, 0.12),
        back_style="panel",
        back_height=back_h,
        back_tilt=r.u(5.0, 20.0),
        back_thickness=r.u(0.03, 0.07),
        back_width=back_w,
        back_gap=gap,
        back_corner=r.u(0.02, 0.45 * min(back_w, back_h - gap)),
        arm_style="T" if r.coin(0.5) else "none",
        arm_height=r.u(0.18, 0.26),
        arm_width=r.u(0.05, 0.08),
        arm_thickness=r.u(0.025, 0.04),
        base_style="star" if star else "disc",
        n_base_arms=r.choice((4, 5), p=(0.2, 0.8)) if star else 0,
        base_radius=r.u(0.26, 0.34) if star else r.u(0.22, 0.30),
        column_radius=r.u(0.02, 0.035),
        caster_radius=r.u(0.022, 0.032) if star else 0.0,
    )


def _sample_sled(r: _Draw) -> dict:
    w, d, t = r.u(0.42, 0.50), r.u(0.40, 0.50), r.u(0.018, 0.05)
    edge = r.u(0.004, 0.45 * t)
    tube = r.u(0.010, 0.016)
    style = r.choice(("panel", "rails"))
    back_h = r.u(0.32, 0.48)
    gap = r.u(0.06, 0.18)
    return dict(
        seat_width=w,
        seat_depth=d,
        seat_height=r.u(0.43, 0.48),
        seat_thickness=t,
        seat_edge=edge,
        seat_corner=r.u(edge, 0.1),
        leg_inset=r.u(0.0, 0.04),
        back_style=style,
        back_height=back_h,
        back_tilt=r.u(2.0, 15.0),
        back_thickness=r.u(0.018, 0.035),
        back_gap=gap if style == "panel" else 0.0,
        back_corner=r.u(0.005, 0.06),
        n_slats=r.integer(1, 2) if style == "rails" else 0,
        rail_height=r.u(0.04, 0.10),
        base_style=r.choice(("sled", "cantilever")),
        tube_radius=tube,
        bend_radius=r.u(2.5 * tube, 0.07),
    )


def _sample_slatback(r: _Draw) -> dict:
    w, d, t = r.u(0.40, 0.48), r.u(0.40, 0.48), r.u(0.02, 0.045)
    edge = r.u(0.003, 0.45 * t)
    style = r.choice(("vertical_slats", "spindles", "horizontal_slats", "open_frame"))
    n, width = {
        "vertical_slats": (r.integer(2, 5), r.u(0.02, 0.06)),
        "spindles": (r.integer(3, 7), r.u(0.0075, 0.012)),
        "horizontal_slats": (r.integer(1, 3), r.u(0.03, 0.06)),
        "open_frame": (r.integer(0, 1), r.u(0.03, 0.05)),
    }[style]
    return dict(
        seat_width=w,
        seat_depth=d,
        seat_height=r.u(0.43, 0.48),
        seat_thickness=t,
        seat_edge=edge,
        seat_corner=r.u(edge, 0.06),
        n_legs=4,
        **_legs(r, radius=(0.015, 0.025), splay=(0.0, 6.0), inset=(0.0, 0.02)),
        back_style=style,
        back_height=r.u(0.35, 0.55),
        back_tilt=r.u(4.0, 16.0),
        back_thickness=r.u(0.018, 0.03),
        rail_height=r.u(0.04, 0.10),
        n_slats=n,
        slat_width=width,
        stretchers=r.choice(("none", "side", "H", "box"), p=(0.3, 0.2, 0.25, 0.25)),
        stretcher_height=r.u(0.10, 0.22),
        stretcher_radius=r.u(0.008, 0.013),
    )


_SAMPLERS = {
    "dining": _sample_dining,
    "stool": _sample_stool,
    "armchair": _sample_armchair,
    "office": _sample_office,
    "sled": _sample_sled,
    "slatback": _sample_slatback,
}


def sample_chair_params(seed: int, family: str | None = None) -> ChairParams:
    """The parameters of chair ``seed`` (family ``FAMILIES[seed % 6]`` unless ``family`` is given)."""
    if family is None:
        family = FAMILIES[int(seed) % len(FAMILIES)]
    if family not in _SAMPLERS:
        raise ValueError(f"sample_chair_params: expected a family in {FAMILIES}, got {family!r}")
    rng = np.random.default_rng([int(seed), FAMILIES.index(family)])
    return ChairParams(family=family, **_SAMPLERS[family](_Draw(rng)))


# ---------------------------------------------------------------------------------------------------------------
# Building the primitives (metres, floor at y = 0, front +z)

_EX, _EY, _EZ = np.eye(3)


def _tilt_axis(deg: float) -> np.ndarray:
    """Unit direction up and backwards (towards -z) at ``deg`` from vertical."""
    a = math.radians(deg)
    return np.array([0.0, math.cos(a), -math.sin(a)])


def _seat(p: ChairParams) -> RoundedBox:
    h, t = p.seat_height, p.seat_thickness
    return RoundedBox(
        (0, h - t / 2, 0), (p.seat_width / 2, t / 2, p.seat_depth / 2), p.seat_edge, p.seat_corner, part=SEAT
    )


@dataclass
class _Leg:
    """A straight leg: its axis from ``foot`` (axis point at the bottom) to ``top``, direction ``u``."""

    foot: np.ndarray
    top: np.ndarray
    u: np.ndarray
    prim: Primitive

    def at_height(self, y: float) -> np.ndarray:
        """The point of the leg's axis at height ``y``."""
        return self.foot + self.u * (y - self.foot[1]) / self.u[1]


def _leg(top: np.ndarray, outward: np.ndarray, p: ChairParams, part: int = LEGS) -> _Leg:
    """A leg whose top axis point is ``top``, splayed by ``p.leg_splay`` towards the horizontal ``outward``,
    whose lowest point touches the floor."""
    out = np.asarray(outward, dtype=np.float64)
    out = out / max(np.linalg.norm(out), 1e-12)
    u = np.array([0.0, 1.0, 0.0]) - math.tan(math.radians(p.leg_splay)) * out
    u = u / np.linalg.norm(u)
    r = p.leg_radius
    if p.leg_section == "round":
        rb = r * p.leg_taper
        foot = top - u * (top[1] - rb) / u[1]
        return _Leg(foot, top, u, RoundCone(foot, top, rb, r, part=part))
    edge = min(0.3 * r, 0.006)
    R = frame_from_axis(u, column=1)
    lateral = abs(R[1, 0]) * (r - edge) + abs(R[1, 2]) * (r - edge)
    foot_y = lateral + edge * (1 - u[1])
    foot = top - u * (top[1] - foot_y) / u[1]
    length = np.linalg.norm(top - foot)
    return _Leg(foot, top, u, RoundedBox((foot + top) / 2, (r, length / 2, r), edge, rotation=R, part=part))


def _post(a: np.ndarray, b: np.ndarray, radius: float, section: str, part: int, extend: float = 0.0) -> Primitive:
    """A straight bar from ``a`` to ``b`` (round: capsule; square: rounded box), extended by ``extend`` at ``a``."""
    u = (b - a) / np.linalg.norm(b - a)
    a = a - extend * u
    if section == "round":
        return Capsule(a, b, radius, part=part)
    length = np.linalg.norm(b - a)
    edge = min(0.3 * radius, 0.006)
    return RoundedBox((a + b) / 2, (radius, length / 2, radius), edge, rotation=frame_from_axis(u, 1), part=part)


def _four_legs(p: ChairParams, y_top: float | None = None) -> list[_Leg]:
    """Four legs under the seat corners, in the order (-x, +z), (+x, +z), (-x, -z), (+x, -z)."""
    r = p.leg_radius
    x = p.seat_width / 2 - p.leg_inset - r
    z = p.seat_depth / 2 - p.leg_inset - r
    if y_top is None:  # the top end stays inside the seat slab
        y_top = p.seat_height - p.seat_thickness / 2 if p.leg_section == "square" else p.seat_height - 0.003 - r
    legs = []
    for sz in (1, -1):
        for sx in (-1, 1):
            legs.append(_leg(np.array([sx * x, y_top, sz * z]), np.array([sx, 0.0, sz]), p))
    return legs


def _stretchers(p: ChairParams, legs: list[_Leg]) -> list[Primitive]:
    """Bars between the legs' axes: ``side`` (front-back pairs), ``H`` (side + a cross bar), ``box`` (all four
    sides), ``polygon`` (adjacent legs of a stool) or ``ring`` (a torus through the legs of a stool)."""
    kind, y, rs = p.stretchers, p.stretcher_height, p.stretcher_radius
    if kind == "none":
        return []
    pts = [leg.at_height(y) for leg in legs]
    out: list[Primitive] = []
    if kind in ("side", "H", "box") and len(legs) == 4:
        fl, fr, bl, br = pts
        out += [Capsule(fl, bl, rs, STRETCHERS), Capsule(fr, br, rs, STRETCHERS)]
        if kind == "H":
            out.append(Capsule((fl + bl) / 2, (fr + br) / 2, rs, STRETCHERS))
        if kind == "box":
            y2 = y + 2.5 * rs
            out += [
                Capsule(legs[0].at_height(y2), legs[1].at_height(y2), rs, STRETCHERS),
                Capsule(legs[2].at_height(y2), legs[3].at_height(y2), rs, STRETCHERS),
            ]
    elif kind == "polygon":
        out += [Capsule(pts[i], pts[(i + 1) % len(pts)], rs, STRETCHERS) for i in range(len(pts))]
    elif kind == "ring":
        radius = float(np.mean([math.hypot(q[0], q[2]) for q in pts]))
        out.append(ArcTube.in_plane((0, y, 0), _EX, _EZ, radius, rs, 0.0, 2 * math.pi, STRETCHERS))
    return out


def _panel(
    pivot: np.ndarray,
    u: np.ndarray,
    s0: float,
    s1: float,
    width: float,
    thickness: float,
    corner: float,
    part: int = BACK,
) -> RoundedBox:
    """A flat panel in the plane through ``pivot`` spanned by x and the unit ``u``, from ``s0`` to ``s1`` along
    ``u``, its outline's corners rounded by ``corner``."""
    n = np.cross(u, _EX)
    R = np.stack([_EX, n, u], axis=1)
    edge = min(0.4 * thickness, 0.01)
    corner = min(corner, width / 2, (s1 - s0) / 2)
    return RoundedBox(pivot + u * (s0 + s1) / 2, (width / 2, thickness / 2, (s1 - s0) / 2), edge, corner, R, part)


def _build_dining(p: ChairParams) -> list[Primitive]:
    prims: list[Primitive] = [_seat(p)]
    legs = _four_legs(p)
    prims += [leg.prim for leg in legs] + _stretchers(p, legs)
    h, t, tb = p.seat_height, p.seat_thickness, p.back_thickness
    u = _tilt_axis(p.back_tilt)
    pivot = np.array([0.0, h - t / 2, -p.seat_depth / 2 + tb / 2 + 0.005])
    s1 = (p.back_height + t / 2) / u[1]
    s0 = (p.back_gap + t / 2) / u[1] if p.back_gap > 0 else 0.0  # the gap is above the seat's top
    prims.append(_panel(pivot, u, s0, s1, p.back_width, tb, p.back_corner))
    if p.back_gap > 0:  # two posts carry the raised panel
        pw = 0.03
        x = p.back_width / 2 - pw / 2 - 0.01
        for sx in (-1, 1):
            prims.append(_panel(pivot + sx * x * _EX, u, 0.0, s0 + 0.06, pw, min(tb, 0.03), 0.0))
    return prims


def _build_stool(p: ChairParams) -> list[Primitive]:
    prims: list[Primitive] = [_seat(p)]
    r = p.leg_radius
    y_top = p.seat_height - p.seat_thickness / 2 if p.leg_section == "square" else p.seat_height - 0.003 - r
    legs = []
    if p.n_legs == 3:
        for k in range(3):
            phi = math.radians(90 + 120 * k)  # one leg at the front, two at the back
            rho = p.seat_width / 2 - p.leg_inset - r
            out = np.array([math.cos(phi), 0.0, math.sin(phi)])
            legs.append(_leg(np.array([0.0, y_top, 0.0]) + rho * out, out, p))
    else:
        round_seat = p.seat_corner >= p.seat_width / 2 - 1e-9
        for sx, sz in ((-1, 1), (1, 1), (1, -1), (-1, -1)):  # cyclic order, for the polygon footrest
            if round_seat:
                rho = p.seat_width / 2 - p.leg_inset - r
                top = np.array([sx * rho / math.sqrt(2), y_top, sz * rho / math.sqrt(2)])
            else:
                top = np.array(
                    [sx * (p.seat_width / 2 - p.leg_inset - r), y_top, sz * (p.seat_depth / 2 - p.leg_inset - r)]
                )
            legs.append(_leg(top, np.array([sx, 0.0, sz]), p))
    prims += [leg.prim for leg in legs] + _stretchers(p, legs)
    return prims


def _build_armchair(p: ChairParams) -> list[Primitive]:
    prims: list[Primitive] = [_seat(p)]
    legs = _four_legs(p)
    prims += [leg.prim for leg in legs]
    h, t, tb, d, w = p.seat_height, p.seat_thickness, p.back_thickness, p.seat_depth, p.seat_width
    u = _tilt_axis(p.back_tilt)
    pivot = np.array([0.0, h - t / 2, -d / 2 + tb / 2])
    prims.append(_panel(pivot, u, 0.0, (p.back_height + t / 2) / u[1], p.back_width, tb, p.back_corner))
    aw, at, ha = p.arm_width, p.arm_thickness, p.arm_height
    x = w / 2 - aw / 2 + 0.3 * aw
    z0, z1 = -d / 2, d / 2 + 0.02
    y_rest = h + ha - at / 2
    for sx in (-1, 1):
        prims.append(
            RoundedBox(
                (sx * x, y_rest, (z0 + z1) / 2), (aw / 2, at / 2, (z1 - z0) / 2), 0.4 * at / 2 + 0.004, part=ARMS
            )
        )
        if p.arm_style == "panel":
            y0 = h - t
            prims.append(
                RoundedBox(
                    (sx * x, (y0 + y_rest) / 2, (z0 + z1 - 0.03) / 2),
                    (aw / 2 - 0.005, (y_rest - y0) / 2, (z1 - z0 - 0.03) / 2),
                    0.01,
                    part=ARMS,
                )
            )
        else:
            pr = min(0.35 * aw, 0.025)
            px = min(x, w / 2 - 0.5 * pr)
            for z in (d / 2 - pr - 0.01, -d / 2 + pr + 0.02):
                prims.append(Capsule((sx * px, h - t / 2, z), (sx * px, y_rest, z), pr, ARMS))
    return prims


def _build_office(p: ChairParams) -> list[Primitive]:
    h, t, d, w = p.seat_height, p.seat_thickness, p.seat_depth, p.seat_width
    prims: list[Primitive] = [_seat(p)]
    mech_h = 0.04
    y_mech = h - t - mech_h / 2 + 0.005
    prims.append(RoundedBox((0, y_mech, 0), (0.2 * w, mech_h / 2, 0.2 * d), 0.008, part=BASE))
    rc = p.caster_radius
    if p.base_style == "star":
        y_tip = 2 * rc + 0.012
        y_hub = y_tip + 0.035
        prims.append(CappedCylinder((0, y_hub - 0.03, 0), (0, y_hub + 0.03, 0), 0.05, 0.01, part=BASE))
        for k in range(p.n_base_arms):
            phi = math.radians(90 + 360 * k / p.n_base_arms)
            out = np.array([math.cos(phi), 0.0, math.sin(phi)])
            tip = out * p.base_radius + np.array([0, y_tip, 0])
            prims.append(RoundCone((0, y_hub, 0), tip, 0.026, 0.016, part=BASE))
            wheel = out * p.base_radius + np.array([0, rc, 0])
            side = np.cross(out, _EY) * 0.012
            prims.append(Capsule(wheel - side, wheel + side, rc, BASE))
            prims.append(Capsule(wheel, tip, 0.008, BASE))
        y_column0 = y_hub
    else:
        th = 0.03
        prims.append(CappedCylinder((0, 0, 0), (0, th, 0), p.base_radius, 0.01, part=BASE))
        flare = 0.045  # a trumpet from the disc to the column, its lower sphere resting on the floor
        prims.append(RoundCone((0, flare, 0), (0, th + 0.1, 0), flare, p.column_radius, part=BASE))
        y_column0 = th
    prims.append(CappedCylinder((0, y_column0, 0), (0, y_mech, 0), p.column_radius, 0.003, part=BASE))
    # Back panel on a spine from under the seat.
    u = _tilt_axis(p.back_tilt)
    tb = p.back_thickness
    rsp = 0.016
    z_spine = -d / 2 - 0.03 - rsp
    pivot = np.array([0.0, y_mech, z_spine])
    s0 = (h - y_mech + p.back_gap) / u[1]
    s1 = s0 + (p.back_height - p.back_gap) / u[1]
    prims.append(_panel(pivot, u, s0, s1, p.back_width, tb, p.back_corner))
    prims.append(Capsule((0, y_mech, -0.15 * d), pivot, rsp, BACK))
    prims.append(Capsule(pivot, pivot + u * (s0 + 0.4 * (s1 - s0)), rsp, BACK))
    if p.arm_style == "T":
        ra = 0.014
        za = -0.04
        xo = w / 2 + 0.03
        for sx in (-1, 1):
            a = np.array([sx * (w / 2 - 0.06), h - t / 2, za])
            b = np.array([sx * xo, h - t / 2, za])
            c = np.array([sx * xo, h + p.arm_height, za])
            prims += [Capsule(a, b, ra, ARMS), Capsule(b, c, ra, ARMS)]
            at = p.arm_thickness
            prims.append(
                RoundedBox(
                    c + np.array([0, at / 2 - 0.004, 0]),
                    (p.arm_width / 2, at / 2, 0.13),
                    0.4 * at / 2,
                    0.025,
                    part=ARMS,
                )
            )
    return prims


def _sled_side(p: ChairParams, x: float) -> tuple[list[Primitive], np.ndarray]:
    """One side of a tubular frame in the plane at ``x``; returns the primitives and the back post's start."""
    rt, rb = p.tube_radius, p.bend_radius
    h, t, d = p.seat_height, p.seat_thickness, p.seat_depth
    prims: list[Primitive] = []

    def pt(z, y):
        return np.array([x, y, z])

    def bend(zc, yc, radius, a0, a1):
        return ArcTube.in_plane(pt(zc, yc), _EZ, _EY, radius, rt, math.radians(a0), math.radians(a1), BASE)

    if p.base_style == "sled":
        zf, zr = d / 2 - 0.03, -d / 2 + rt + 0.005
        prims.append(Capsule(pt(zr + rb, rt), pt(zf - rb, rt), rt, BASE))
        prims.append(bend(zf - rb, rt + rb, rb, -90, 0))
        prims.append(bend(zr + rb, rt + rb, rb, 180, 270))
        y_seat = h - t / 2
        prims.append(Capsule(pt(zf, rt + rb), pt(zf, y_seat), rt, BASE))
        prims.append(Capsule(pt(zr, rt + rb), pt(zr, y_seat), rt, BASE))
        return prims, pt(zr, y_seat)
    # cantilever
    zf = d / 2 + 0.03
    zr = -d / 2 - 0.03
    y_h = h - t - 0.3 * rt  # tube under the seat, biting into it
    rb2 = min(rb, 0.45 * (y_h - rt - rb))
    prims.append(Capsule(pt(zr, rt), pt(zf - rb, rt), rt, BASE))
    prims.append(bend(zf - rb, rt + rb, rb, -90, 0))
    prims.append(Capsule(pt(zf, rt + rb), pt(zf, y_h - rb2), rt, BASE))
    prims.append(bend(zf - rb2, y_h - rb2, rb2, 0, 90))
    tilt = math.radians(p.back_tilt)
    z_end = -d / 2 - 0.5 * rt
    zc = z_end + rb2 * math.cos(tilt)
    prims.append(Capsule(pt(zf - rb2, y_h), pt(zc, y_h), rt, BASE))
    arc = bend(zc, y_h + rb2, rb2, -180 + p.back_tilt, -90)
    prims.append(arc)
    return prims, arc.point(math.radians(-180 + p.back_tilt))


def _build_sled(p: ChairParams) -> list[Primitive]:
    prims: list[Primitive] = [_seat(p)]
    rt = p.tube_radius
    x = p.seat_width / 2 - rt - p.leg_inset
    u = _tilt_axis(p.back_tilt)
    h = p.seat_height
    starts = []
    for sx in (-1, 1):
        side, start = _sled_side(p, sx * x)
        prims += side
        starts.append(start)
    if p.base_style == "cantilever":
        zr = -p.seat_depth / 2 - 0.03
        prims.append(Capsule((-x, rt, zr), (x, rt, zr), rt, BASE))
    # Back posts along u from each start, up to the back's top.
    s_top = (h + p.back_height - starts[0][1]) / u[1]
    for start in starts:
        prims.append(Capsule(start, start + u * (s_top - 0.02), rt, BACK))
    pivot = np.array([0.0, starts[0][1], starts[0][2]])
    width = 2 * x + 2 * rt + 0.02
    s_seat = (h - starts[0][1]) / u[1]
    if p.back_style == "panel":
        prims.append(_panel(pivot, u, s_seat + p.back_gap, s_top, width, p.back_thickness, p.back_corner))
    else:
        rail = p.rail_height
        prims.append(_panel(pivot, u, s_top - rail, s_top, width, p.back_thickness, 0.02))
        if p.n_slats > 1:
            s_mid = s_top - rail - 0.6 * (s_top - s_seat - rail)
            prims.append(_panel(pivot, u, s_mid, s_mid + 0.6 * rail, width, p.back_thickness, 0.01))
    return prims


def _build_slatback(p: ChairParams) -> list[Primitive]:
    prims: list[Primitive] = [_seat(p)]
    h, t, r = p.seat_height, p.seat_thickness, p.leg_radius
    legs = _four_legs(p)
    back_legs = []
    x = p.seat_width / 2 - p.leg_inset - r
    z = p.seat_depth / 2 - p.leg_inset - r
    y_joint = h - t / 2
    for sx in (-1, 1):
        back_legs.append(_leg(np.array([sx * x, y_joint, -z]), np.array([sx, 0.0, -1.0]), p))
    legs = legs[:2] + back_legs
    prims += [leg.prim for leg in legs] + _stretchers(p, legs)
    u = _tilt_axis(p.back_tilt)
    s_top = (p.back_height + t / 2) / u[1]
    for leg in back_legs:
        prims.append(
            _post(leg.top, leg.top + u * s_top, r, p.leg_section, BACK, extend=r if p.leg_section == "square" else 0.0)
        )
    pivot = np.array([0.0, y_joint, -z])
    tb = p.back_thickness
    rail_h = p.rail_height
    s_rail = s_top - rail_h / 2 - 0.01
    rail_w = 2 * x
    prims.append(_panel(pivot, u, s_rail - rail_h / 2, s_rail + rail_h / 2, rail_w, tb, 0.006))
    s_seat = (t / 2 + 0.002) / u[1]
    n = p.n_slats
    if p.back_style in ("vertical_slats", "spindles"):
        s_bottom = s_seat
        if p.back_style == "vertical_slats":
            s_bottom = s_seat + 0.09
            prims.append(_panel(pivot, u, s_bottom - 0.02, s_bottom + 0.02, rail_w, tb, 0.006))
        xs = np.linspace(-x, x, n + 2)[1:-1]
        for xi in xs:
            base = pivot + xi * _EX
            if p.back_style == "vertical_slats":
                sw = min(p.slat_width, 0.7 * 2 * x / (n + 1))
                prims.append(_panel(base, u, s_bottom, s_rail, sw, min(tb, 0.02), 0.004))
            else:
                prims.append(Capsule(base + u * (s_seat - 0.01), base + u * s_rail, p.slat_width, BACK))
    elif p.back_style in ("horizontal_slats", "open_frame"):
        ss = np.linspace(s_seat + 0.06, s_rail - rail_h / 2, n + 1, endpoint=False)[1:] if n > 0 else []
        if p.back_style == "open_frame" and n > 0:
            ss = [0.5 * (s_seat + s_rail)]
        for si in ss:
            prims.append(_panel(pivot, u, si - p.slat_width / 2, si + p.slat_width / 2, rail_w, tb, 0.005))
    return prims


_BUILDERS = {
    "dining": _build_dining,
    "stool": _build_stool,
    "armchair": _build_armchair,
    "office": _build_office,
    "sled": _build_sled,
    "slatback": _build_slatback,
}


def build_chair_primitives(params: ChairParams) -> list[Primitive]:
    """The primitives of a chair in metres (floor at y = 0, front towards +z), each with its part id."""
    return _BUILDERS[params.family](params)


# ---------------------------------------------------------------------------------------------------------------
# The shape


class ProceduralChair(Shape):
    """A procedural chair in the canonical frame (see the module docstring).

    Args:
        params: its parameters.
        voxel: marching-cubes grid spacing of :attr:`mesh`, canonical units.

    Attributes:
        params: the parameters.
        union: the primitives, in metres.
        center: :math:`(3,)` centre of the metric bounding box.
        scale: canonical units per metre (1 / the metric bounding-box diagonal).
    """

    part_names = PART_NAMES

    def __init__(self, params: ChairParams, voxel: float = 1.0 / 256):
        self.params = params
        self.voxel = float(voxel)
        self.union = PrimitiveUnion(build_chair_primitives(params))
        lo, hi = self.union.bounds()
        self.center = 0.5 * (lo + hi)
        self.scale = 1.0 / float(np.linalg.norm(hi - lo))
        self._lo, self._hi = (lo - self.center) * self.scale, (hi - self.center) * self.scale

    @property
    def family(self) -> str:
        return self.params.family

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact canonical bounds ``(lo, hi)`` (from the primitives' support functions)."""
        return self._lo.copy(), self._hi.copy()

    def to_metric(self, points: torch.Tensor) -> torch.Tensor:
        """Canonical points :math:`(N, 3)` to the metric frame the primitives are built in."""
        return points / self.scale + points.new_tensor(self.center)

    def sdf_and_part(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        r"""SDF :math:`(N,)` (canonical units) and part index :math:`(N,)` of the nearest primitive."""
        check_shape(points, ["N", "3"], "points")
        d, part = self.union.sdf_and_part(self.to_metric(points))
        return d * self.scale, part

    def sdf(self, points: torch.Tensor) -> torch.Tensor:
        check_shape(points, ["N", "3"], "points")
        return self.union.sdf(self.to_metric(points)) * self.scale

    @functools.cached_property
    def _mesh_and_parts(self) -> tuple[trimesh.Trimesh, np.ndarray]:
        mesh = mesh_from_sdf(lambda q: self.sdf(q), self._lo, self._hi, self.voxel)
        centroids = torch.as_tensor(np.array(mesh.triangles_center))
        _, part = self.sdf_and_part(centroids)
        face_part = part.numpy().astype(np.int64)
        mesh.metadata["face_part"] = face_part
        mesh.metadata["part_names"] = PART_NAMES
        return mesh, face_part

    @property
    def mesh(self) -> trimesh.Trimesh:
        return self._mesh_and_parts[0]

    @property
    def face_part(self) -> np.ndarray:
        return self._mesh_and_parts[1]

    def sample_surface(
        self, n: int, seed: int = 0, dtype: torch.dtype = torch.float32
    ) -> tuple[torch.Tensor, torch.Tensor]:
        r"""``n`` surface points and outward normals :math:`(n, 3)`: mesh samples moved onto the exact zero
        level set by two Newton steps :math:`p \leftarrow p - \mathrm{sdf}(p) \nabla \mathrm{sdf}(p)`, normals
        the SDF gradient (the mesh's face normal where the gradient is undefined)."""
        points, normals, _ = _sample_mesh(self.mesh, n, seed)
        p = torch.as_tensor(points, dtype=torch.float64)
        for _ in range(2):
            p = p.detach().requires_grad_(True)
            d = self.sdf(p)
            (g,) = torch.autograd.grad(d.sum(), p)
            p = p - d[:, None] * g
        p = p.detach().requires_grad_(True)
        (g,) = torch.autograd.grad(self.sdf(p).sum(), p)
        g_norm = g.norm(dim=-1, keepdim=True)
        fallback = torch.as_tensor(normals, dtype=torch.float64)
        good = torch.isfinite(g).all(-1, keepdim=True) & (g_norm > 0.5)
        nrm = torch.where(good, g / g_norm.clamp_min(1e-12), fallback)
        p = torch.where(torch.isfinite(p), p.detach(), torch.as_tensor(points))
        return p.to(dtype), nrm.to(dtype)

    def __repr__(self) -> str:
        return f"ProceduralChair(family={self.family!r}, primitives={len(self.union.primitives)})"


def make_chair(seed: int, family: str | None = None, voxel: float = 1.0 / 256) -> ProceduralChair:
    """Chair ``seed`` (deterministic: the same seed gives the same parameters and mesh).

    Args:
        seed: any integer; :func:`chair_split` gives the seeds of the fixed splits.
        family: force a family (default ``FAMILIES[seed % 6]``).
        voxel: marching-cubes spacing of the mesh, canonical units.
    """
    return ProceduralChair(sample_chair_params(seed, family), voxel=voxel)
