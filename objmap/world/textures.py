"""Procedural textures of the synthetic world: 3D value noise (:func:`value_noise`, also the room's,
:mod:`objmap.world.room`) and an object's albedo (:func:`object_albedo`: part colours times noise and stripes in
its canonical frame, so the texture moves with the object), as :func:`objmap.world.render.render` shades them."""

from __future__ import annotations

import functools
import math

import numpy as np

from objmap.world.arrays import _dot

__all__ = ["value_noise", "default_part_colors", "object_albedo"]

_LATTICE = 64  # the noise lattice is periodic with this many cells per axis


@functools.lru_cache(maxsize=16)
def _noise_lattice(seed: int) -> np.ndarray:
    """Random values on a periodic :math:`64^3` lattice (float32, 1 MB), flattened x-major."""
    return np.random.default_rng([int(seed), 31337]).random(_LATTICE**3, dtype=np.float32)


def value_noise(points: np.ndarray, seed: int = 0, frequency: float = 1.0, octaves: int = 3) -> np.ndarray:
    """Smooth 3D value noise in ``[0, 1]`` (trilinear lattice noise with smoothstep, summed over octaves).

    The lattice holds seeded random values and repeats every 64 cells (every ``64 / frequency`` units for
    the first octave), far beyond a room or an object at the frequencies used here.

    Args:
        points: :math:`(N, 3)` coordinates; the lattice spacing of the first octave is ``1 / frequency``.
        seed: selects the random lattice; the same seed gives the same field.
        frequency: lattice cells per unit of ``points`` in the first octave (each octave doubles it).
        octaves: number of octaves, amplitudes halving.

    Returns:
        :math:`(N,)` float64 in ``[0, 1]``.
    """
    table = _noise_lattice(int(seed))
    m, sy, sx = _LATTICE - 1, _LATTICE, _LATTICE * _LATTICE
    p = np.asarray(points, dtype=np.float64)
    total = np.zeros(len(p), np.float32)
    amp_sum = 0.0
    for o in range(octaves):
        q = p * (frequency * 2.0**o) + 17.3 * o  # offset so octaves do not share lattice points
        i = np.floor(q)
        f = (q - i).astype(np.float32)
        i = i.astype(np.int64)
        w = f * f * (3.0 - 2.0 * f)
        wx, wy, wz = w[:, 0], w[:, 1], w[:, 2]
        x0, x1 = (i[:, 0] & m) * sx, ((i[:, 0] + 1) & m) * sx
        y0, y1 = (i[:, 1] & m) * sy, ((i[:, 1] + 1) & m) * sy
        z0, z1 = i[:, 2] & m, (i[:, 2] + 1) & m
        corners = []
        for xy in (x0 + y0, x0 + y1, x1 + y0, x1 + y1):
            c = table[xy + z0]
            corners.append(c + (table[xy + z1] - c) * wz)
        c0 = corners[0] + (corners[1] - corners[0]) * wy
        c1 = corners[2] + (corners[3] - corners[2]) * wy
        amp = 0.5**o
        total += np.float32(amp) * (c0 + (c1 - c0) * wx)
        amp_sum += amp
    return (total / amp_sum).astype(np.float64)


def default_part_colors(n_parts: int, seed: int) -> np.ndarray:
    """``n_parts`` random base colours :math:`(P, 3)` in ``[0.15, 0.9]``, a function of ``seed``."""
    return np.random.default_rng([int(seed), 7919]).uniform(0.15, 0.9, (n_parts, 3))


def object_albedo(
    points_canonical: np.ndarray, part: np.ndarray, part_colors: np.ndarray, seed: int, frequency: float
) -> np.ndarray:
    """Albedo :math:`(N, 3)` of an object at canonical points: part colour times a noise-and-stripe pattern.

    The pattern is ``0.6 * value_noise + 0.4 * stripes`` (stripes along a seed-chosen direction), and the
    albedo is ``part_color * (0.45 + 0.55 * pattern)``, so the texture has contrast at every scale the
    photometric baselines look at while each part keeps its colour.
    """
    g = np.random.default_rng([int(seed), 104729])
    a = g.normal(size=3)
    a /= np.linalg.norm(a)
    phase = g.uniform(0, 2 * math.pi)
    stripes = 0.5 + 0.5 * np.sin(2 * math.pi * 1.5 * frequency * _dot(points_canonical, a) + phase)
    pattern = 0.6 * value_noise(points_canonical, seed, frequency, octaves=3) + 0.4 * stripes
    return part_colors[part] * (0.45 + 0.55 * pattern)[:, None]
