"""A Kinect-v1-like depth sensor model (:class:`DepthNoise`): axial noise of Nguyen et al. (2012), disparity
quantisation, dropouts at grazing angles and at depth edges, random holes and a working range, applied to the
exact depth of :func:`objmap.world.render.render`."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from objmap.geometry.camera import pixel_grid
from objmap.world.arrays import _as_matrix, _dot, _generator, _norm, _pixel_rays

__all__ = ["DepthNoise"]

_NO_RETURN = 0.0


@dataclass
class DepthNoise:
    r"""A Kinect-v1-like depth sensor model, applied to an exact depth map.

    In order (every random draw from the generator passed to :meth:`apply`):

    1. **Grazing dropout**: with :math:`\theta` the angle between the viewing ray and the surface normal, a
       pixel is dropped with probability rising linearly from 0 at ``grazing_start_deg`` to 1 at
       ``grazing_end_deg``.
    2. **Edge dropout**: a pixel next to a depth jump larger than ``edge_jump`` metres (or next to a pixel
       without return) in its 4-neighbourhood is dropped with probability ``edge_dropout``.
    3. **Axial noise** (Nguyen, Izadi and Lovell, 3DIMPVT 2012):
       :math:`\sigma_z(z, \theta) = a + b\,(z - z_0)^2 + \frac{c}{\sqrt{z}}\frac{\theta^2}{(\pi/2 - \theta)^2}`
       with :math:`a = 0.0012`, :math:`b = 0.0019`, :math:`z_0 = 0.4` m, :math:`c = 0.0001`
       (the last term only with ``angle_term``); :math:`z \leftarrow z + \sigma_z \epsilon`,
       :math:`\epsilon \sim N(0, 1)`.
    4. **Disparity quantisation**: :math:`z \leftarrow bf / (\mathrm{round}(bf / (z q)) q)` with baseline
       :math:`b`, the sensor's focal length :math:`f` in pixels (580 for the Kinect's IR camera, independent
       of the render's ``K``) and sub-pixel step :math:`q = 1/8`: steps of :math:`z^2 q / (bf)`, 2.9 mm at 1 m.
    5. **Holes**: a Poisson number (mean ``holes_per_frame``) of discs with radii uniform in
       ``hole_radius_px`` at uniform random centres become 0.
    6. **Range**: a measurement outside ``[min_depth, max_depth]`` (after noise) becomes 0, as does one
       that the noise pushed to or below zero.

    Lateral noise is not modelled. The result is float32, never negative nor NaN (0 = no return). Set a
    component's parameter to its neutral value to switch it off (``grazing_start_deg >= 90``,
    ``edge_dropout = 0``, ``axial = False``, ``quantize = False``, ``holes_per_frame = 0``).
    """

    axial: bool = True
    sigma_a: float = 0.0012
    sigma_b: float = 0.0019
    sigma_z0: float = 0.4
    angle_term: bool = True
    sigma_c: float = 0.0001
    quantize: bool = True
    baseline: float = 0.075
    focal_px: float = 580.0
    subpixel: float = 1.0 / 8.0
    min_depth: float = 0.3
    max_depth: float = 8.0
    grazing_start_deg: float = 75.0
    grazing_end_deg: float = 88.0
    edge_jump: float = 0.05
    edge_dropout: float = 0.5
    holes_per_frame: float = 2.0
    hole_radius_px: tuple[float, float] = (2.0, 8.0)

    def sigma(self, z: np.ndarray, theta: np.ndarray | float = 0.0) -> np.ndarray:
        """Axial standard deviation :math:`\\sigma_z(z, \\theta)` in metres (``theta`` in radians)."""
        z = np.asarray(z, dtype=np.float64)
        s = self.sigma_a + self.sigma_b * (z - self.sigma_z0) ** 2
        if self.angle_term:
            th = np.clip(np.asarray(theta, dtype=np.float64), 0.0, math.pi / 2 - 1e-3)
            s = s + self.sigma_c / np.sqrt(np.maximum(z, 1e-6)) * th**2 / (math.pi / 2 - th) ** 2
        return s

    def apply(
        self,
        depth: np.ndarray,
        normals_cam: np.ndarray | None,
        rng: np.random.Generator | int | None,
        K: np.ndarray | None = None,
    ) -> np.ndarray:
        """Noisy copy of an exact depth map.

        Args:
            depth: :math:`(H, W)` exact depth in metres, 0 = no return.
            normals_cam: :math:`(H, W, 3)` unit camera-frame normals (zero where no return), or ``None``
                (then the incidence angle is taken as 0: no grazing dropout, no angle term).
            rng: a generator or an integer seed (``None`` = seed 0); same seed, same noise.
            K: :math:`(3, 3)` intrinsics, for the exact viewing ray per pixel; ``None`` approximates every
                viewing ray by the optical axis.

        Returns:
            :math:`(H, W)` float32 depth, 0 where dropped.
        """
        g = _generator(rng)
        z = np.asarray(depth, dtype=np.float64).copy()
        if z.ndim != 2:
            raise ValueError(f"depth: expected shape [H, W], got {list(z.shape)}")
        H, W = z.shape
        valid = np.isfinite(z) & (z > 0)
        z[~valid] = 0.0

        theta = np.zeros_like(z)
        if normals_cam is not None:
            n = np.asarray(normals_cam, dtype=np.float64)
            if n.shape != (H, W, 3):
                raise ValueError(f"normals_cam: expected shape [{H}, {W}, 3], got {list(n.shape)}")
            if K is None:
                ray = np.broadcast_to(np.array([0.0, 0.0, 1.0]), (H, W, 3))
            else:
                ray = _pixel_rays(_as_matrix(K, 3, "K"), H, W)
                ray /= _norm(ray)[..., None]
            cos = np.abs(_dot(n, ray)) / np.maximum(_norm(n), 1e-12)
            theta = np.arccos(np.clip(cos, 0.0, 1.0))
            lo, hi = math.radians(self.grazing_start_deg), math.radians(self.grazing_end_deg)
            if lo < math.pi / 2:
                p_drop = np.clip((theta - lo) / max(hi - lo, 1e-9), 0.0, 1.0)
                valid &= ~(g.random((H, W)) < p_drop)

        if self.edge_dropout > 0:
            zp = np.pad(np.where(np.isfinite(depth) & (np.asarray(depth) > 0), depth, 0.0), 1, mode="edge")
            edge = np.zeros((H, W), dtype=bool)
            centre = zp[1:-1, 1:-1]
            for nb in (zp[:-2, 1:-1], zp[2:, 1:-1], zp[1:-1, :-2], zp[1:-1, 2:]):
                edge |= (np.abs(nb - centre) > self.edge_jump) | (nb <= 0)
            valid &= ~(edge & (g.random((H, W)) < self.edge_dropout))

        if self.axial:
            z = z + self.sigma(z, theta) * g.standard_normal((H, W))

        valid &= z > 0
        if self.quantize:
            bf = self.baseline * self.focal_px
            disp = np.round(bf / (np.where(valid, z, 1.0) * self.subpixel)) * self.subpixel
            z = np.where(valid & (disp > 0), bf / np.maximum(disp, 1e-12), 0.0)

        if self.holes_per_frame > 0:
            n_holes = g.poisson(self.holes_per_frame)
            if n_holes:
                cu, cv = g.uniform(0, W, n_holes), g.uniform(0, H, n_holes)
                r = g.uniform(*self.hole_radius_px, n_holes)
                uv = pixel_grid(H, W, dtype=torch.float64).numpy()
                for k in range(n_holes):
                    d2 = (uv[..., 0] - cu[k]) ** 2 + (uv[..., 1] - cv[k]) ** 2
                    valid &= d2 > r[k] ** 2

        valid &= np.isfinite(z) & (z >= self.min_depth) & (z <= self.max_depth)
        out = np.where(valid, z, _NO_RETURN)
        return out.astype(np.float32)
