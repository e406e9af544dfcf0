"""Ray sampling, SDF -> occupancy, ray-marched expected depth and the rendering loss (paper Sec. III-D).

Depth convention: ray directions have unit camera z, so every depth here (samples, rendered expected depth) is
a camera z-depth and compares directly with a depth map (see :mod:`objmap.rendering.rays`).
"""

from objmap.rendering.loss import RenderLoss, render_loss, render_residuals
from objmap.rendering.occupancy import SdfToOccupancy, sdf_to_occupancy
from objmap.rendering.raymarch import RayMarcher, RenderOutput, render_depth, termination_weights
from objmap.rendering.rays import RayBundle, rays_from_pixels, sample_along_rays, transform_rays

__all__ = [
    "RayBundle",
    "rays_from_pixels",
    "transform_rays",
    "sample_along_rays",
    "sdf_to_occupancy",
    "SdfToOccupancy",
    "termination_weights",
    "render_depth",
    "RenderOutput",
    "RayMarcher",
    "render_residuals",
    "render_loss",
    "RenderLoss",
]
