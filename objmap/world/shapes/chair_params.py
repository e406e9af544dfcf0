r"""The parameters of a procedural chair and how they are drawn from its seed.

:func:`sample_chair_params` draws a :class:`ChairParams` for one of the ``FAMILIES`` from
``numpy.random.default_rng([seed, family index])``; the families and what is drawn for each are described in
:mod:`objmap.world.shapes.chairs`. Every draw of a family happens here, in a fixed order: the chairs (and the
training caches keyed by them) depend on it, so reordering draws changes every chair.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

__all__ = ["FAMILIES", "ChairParams", "sample_chair_params"]

FAMILIES: tuple[str, ...] = ("dining", "stool", "armchair", "office", "sled", "slatback")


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
