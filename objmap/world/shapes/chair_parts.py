r"""A procedural chair's primitives, built from its parameters: seat, legs, stretchers, back, arms and base.

:func:`build_chair_primitives` turns a :class:`~objmap.world.shapes.chair_params.ChairParams` into exact SDF
primitives (:mod:`objmap.world.shapes.primitives`) in metres, floor at :math:`y = 0`, front towards +z, each
labelled with its part (``PART_NAMES``); :class:`~objmap.world.shapes.chairs.ProceduralChair` unites and
normalises them. Nothing here draws random numbers: the parameters hold every choice.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from objmap.world.shapes.chair_params import ChairParams
from objmap.world.shapes.primitives import (
    ArcTube,
    CappedCylinder,
    Capsule,
    Primitive,
    RoundCone,
    RoundedBox,
    frame_from_axis,
)

__all__ = ["PART_NAMES", "build_chair_primitives"]

PART_NAMES: tuple[str, ...] = ("seat", "back", "legs", "arms", "stretchers", "base")
SEAT, BACK, LEGS, ARMS, STRETCHERS, BASE = range(6)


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
