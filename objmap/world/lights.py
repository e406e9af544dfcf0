"""Point lights of the synthetic world's renderer (:func:`objmap.world.render.render`): :class:`PointLight`,
and :func:`random_lights` as the paper's synthetic sequences randomise them."""

from __future__ import annotations

import numbers
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from objmap.world.arrays import _generator, _vec3

__all__ = ["PointLight", "random_lights"]


@dataclass
class PointLight:
    """An isotropic point light.

    Attributes:
        position: :math:`(3,)` world position in metres.
        intensity: :math:`(3,)` RGB intensity; a surface facing the light at distance :math:`d` receives
            ``intensity / d**2`` (so ``intensity = 4`` lights a white wall 2 m away to full white).
    """

    position: np.ndarray
    intensity: np.ndarray = field(default_factory=lambda: np.ones(3))

    def __post_init__(self):
        self.position = _vec3(self.position, "position")
        self.intensity = _vec3(self.intensity, "intensity")
        if np.any(self.intensity < 0):
            raise ValueError(f"intensity: expected non-negative RGB values, got {self.intensity.tolist()}")


def random_lights(
    rng: np.random.Generator | int | None,
    n: int = 4,
    bounds: Any = None,
    intensity_range: tuple[float, float] = (1.0, 3.0),
    margin: float = 0.3,
) -> list[PointLight]:
    """``n`` point lights at random, as the paper's synthetic sequences randomise four point lights.

    Positions are uniform in ``bounds`` shrunk by ``margin``, in its upper half (lights hang above the
    objects); intensities are ``U(intensity_range)`` times a random warm-to-cool tint (each channel in
    ``[0.8, 1]``).

    Args:
        rng: a ``numpy.random.Generator`` or an integer seed (``None`` = seed 0): the same seed, the same lights.
        n: number of lights, ``>= 1``.
        bounds: a :class:`~objmap.world.room.Room` (anything with ``.bounds``) or ``(lo (3,), hi (3,))``;
            ``None`` means the default room, ``x, z in [-3, 3]``, ``y in [0, 3]``.
        intensity_range: range of the scalar intensity of each light.
        margin: distance kept from the walls, floor and ceiling, metres.
    """
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 1:
        raise ValueError(f"n: expected a positive number of lights, got {n!r}")
    g = _generator(rng)
    if bounds is None:
        lo, hi = np.array([-3.0, 0.0, -3.0]), np.array([3.0, 3.0, 3.0])
    else:
        lo, hi = bounds.bounds if hasattr(bounds, "bounds") else bounds
        lo, hi = _vec3(lo, "bounds[0]"), _vec3(hi, "bounds[1]")
    lo, hi = lo + margin, hi - margin
    if np.any(hi <= lo):
        raise ValueError("bounds: the box is smaller than twice the margin")
    lo = lo.copy()
    lo[1] = 0.5 * (lo[1] + hi[1])
    lights = []
    for _ in range(int(n)):
        pos = lo + g.random(3) * (hi - lo)
        tint = g.uniform(0.8, 1.0, 3)
        lights.append(PointLight(pos, g.uniform(*intensity_range) * tint / tint.max()))
    return lights
