r"""What the tasks share: each shape's generator, random poses, rendered views of one object, back-projection and
occupancy queries.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from objmap.data.prepare.config import _TASK_IDS, _Camera, _task_of
from objmap.geometry.camera import backproject_depth, look_at
from objmap.geometry.lie import so3_exp
from objmap.world.depth_noise import DepthNoise
from objmap.world.render import SceneObject, default_intrinsics, render
from objmap.world.shapes.chairs import ProceduralChair


def _rng(cfg: Any, shape_seed: int) -> np.random.Generator:
    return np.random.default_rng([int(cfg.seed), _TASK_IDS[_task_of(cfg)], int(shape_seed)])


def _rot(axis_angle: np.ndarray) -> np.ndarray:
    return so3_exp(torch.as_tensor(axis_angle, dtype=torch.float64)).numpy()


def _camera_pose(cfg: _Camera, rng: np.random.Generator, s: float, azimuth: float) -> np.ndarray:
    """Camera-to-world :math:`(4, 4)` looking at the object (at the world origin, y up) from ``azimuth``."""
    el = math.radians(rng.uniform(cfg.elevation_min_deg, cfg.elevation_max_deg))
    dist = rng.uniform(cfg.distance_min, cfg.distance_max) * s
    eye = dist * np.array([math.cos(el) * math.sin(azimuth), math.sin(el), math.cos(el) * math.cos(azimuth)])
    target = rng.uniform(-1, 1, 3) * cfg.target_jitter * s
    T = look_at(torch.as_tensor(eye), torch.as_tensor(target), torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))
    return T.numpy()


def _render_object(cfg: _Camera, chair: ProceduralChair, T_wo: np.ndarray, s: float, T_wc: np.ndarray, rng):
    K = default_intrinsics(cfg.width, cfg.height, cfg.fov_x_deg)
    obj = SceneObject(chair.mesh, T_wo, scale=s, instance_id=1, cls="chair")
    noise = DepthNoise() if cfg.depth_noise else None
    out = render(None, [obj], [], K, T_wc, cfg.width, cfg.height, noise=noise, rng=rng)
    return out, K


def _backproject(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera points :math:`(H, W, 3)` float64 of a depth map."""
    pts, _ = backproject_depth(torch.as_tensor(depth, dtype=torch.float64), torch.as_tensor(K))
    return pts.numpy()


def _occupancy_queries(cfg, chair, rng, half: float) -> tuple[np.ndarray, np.ndarray]:
    """``n_query`` canonical query points (``query_uniform_fraction`` uniform in the cube of half side ``half``,
    the rest surface samples perturbed by ``query_sigma``) and their ground-truth occupancy."""
    n_uni = int(round(cfg.query_uniform_fraction * cfg.n_query))
    surf, _ = chair.sample_surface(cfg.n_query - n_uni, seed=int(rng.integers(2**31)), dtype=torch.float64)
    near = surf.numpy() + rng.normal(size=surf.shape) * cfg.query_sigma
    points = np.concatenate([rng.uniform(-half, half, (n_uni, 3)), near]).astype(np.float32)
    return points, chair.occupancy(torch.as_tensor(points, dtype=torch.float64)).numpy()
