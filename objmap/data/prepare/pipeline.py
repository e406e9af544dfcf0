r"""The ``pipeline`` task (end-to-end training of the object branch): snippets of a chair moving on the floor
while the camera orbits it, with depth noise (see :mod:`objmap.data.prepare`).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from objmap.data.prepare.config import PipelineConfig
from objmap.data.prepare.shapes import _ids, _item_seed, _shape
from objmap.data.prepare.views import _occupancy_queries, _render_object, _rng, _rot
from objmap.geometry.camera import look_at

__all__ = ["generate_pipeline_shape"]


def generate_pipeline_shape(cfg: PipelineConfig, shape_seed: int, shape_index: int) -> dict[str, np.ndarray]:
    r"""The ``pipeline`` arrays of one shape (``samples_per_shape`` snippets of a moving chair and camera).

    Returns:
        ``depth`` :math:`(S, T, H, W)` float16 metres (noisy; 0 = none), ``mask`` :math:`(S, T, H, W)` bool
        (the chair's pixels), ``cam_to_vol`` :math:`(S, T, 4, 4)` float64 (the true camera-to-canonical Sim(3)
        of each frame), ``n_frames`` :math:`(S,)`, ``K``, ``scale``, ``points`` :math:`(Q, 3)` float32
        canonical query points with ``occ`` :math:`(Q,)` bool, ``volume_size``, ``shape_seed``, ``shape_index``.
    """
    rng = _rng(cfg, _item_seed(shape_seed))
    chair = _shape(cfg, shape_seed)
    S, T = cfg.samples_per_shape, cfg.frames
    depth = np.zeros((S, T, cfg.height, cfg.width), np.float16)
    mask = np.zeros((S, T, cfg.height, cfg.width), bool)
    cam_to_vol = np.zeros((S, T, 4, 4))
    n_frames = rng.integers(cfg.min_frames, T + 1, S)
    s = rng.uniform(cfg.scale_min, cfg.scale_max)
    up = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    K = None
    for j in range(S):
        el = math.radians(rng.uniform(cfg.elevation_min_deg, cfg.elevation_max_deg))
        dist = rng.uniform(cfg.distance_min, cfg.distance_max) * s
        az0, yaw0 = rng.uniform(0, 2 * math.pi, 2)
        orbit, spin = np.radians(rng.uniform(-1, 1, 2) * [cfg.orbit_deg_per_frame, cfg.rot_per_frame_deg])
        heading = rng.uniform(0, 2 * math.pi)
        step = cfg.trans_per_frame * s * np.array([math.cos(heading), 0.0, math.sin(heading)])
        target = rng.uniform(-1, 1, 3) * cfg.target_jitter * s
        for k in range(T):
            T_wo = np.eye(4)
            T_wo[:3, :3] = _rot(np.array([0.0, yaw0 + k * spin, 0.0]))
            T_wo[:3, 3] = (k - (T - 1) / 2) * step
            az = az0 + k * orbit
            eye = dist * np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
            T_wc = look_at(torch.as_tensor(eye), torch.as_tensor(target), up).numpy()
            res, K = _render_object(cfg, chair, T_wo, s, T_wc, rng)
            depth[j, k], mask[j, k] = res.depth, res.instance == 1
            T_ow = np.linalg.inv(T_wo)
            cam_to_vol[j, k] = np.diag([1 / s] * 3 + [1.0]) @ T_ow @ T_wc  # canonical = T_wo^-1 world / s
    points, occ = _occupancy_queries(cfg, chair, rng, cfg.volume_size / 2)
    return dict(
        depth=depth, mask=mask, cam_to_vol=cam_to_vol, n_frames=n_frames, K=K, scale=np.float64(s),
        points=points, occ=occ, volume_size=np.float64(cfg.volume_size), **_ids(shape_seed, shape_index),
    )  # fmt: skip
