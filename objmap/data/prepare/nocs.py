r"""The ``nocs`` task (training set of :math:`F_n`): partial point clouds of posed chairs with their canonical
coordinates and outliers (see :mod:`objmap.data.prepare`).
"""

from __future__ import annotations

import math

import numpy as np

from objmap.data.prepare.config import NocsConfig
from objmap.data.prepare.shapes import _ids, _item_seed, _shape
from objmap.data.prepare.views import _backproject, _camera_pose, _render_object, _rng, _rot
from objmap.world.render import default_intrinsics

__all__ = ["generate_nocs_shape"]


def generate_nocs_shape(cfg: NocsConfig, shape_seed: int, shape_index: int) -> dict[str, np.ndarray]:
    """The ``nocs`` arrays of one shape (``samples_per_shape`` samples); see the module docstring.

    Returns:
        ``points`` :math:`(S, N, 3)` float32 camera frame, ``canonical`` :math:`(S, N, 3)` float32,
        ``valid`` / ``is_outlier`` :math:`(S, N)` bool, ``R`` :math:`(S, 3, 3)`, ``t`` :math:`(S, 3)`,
        ``s`` :math:`(S,)` float64 (the object pose in the camera: :math:`x_{cam} = s R x_{can} + t`), ``K``
        :math:`(3, 3)`, ``shape_seed``, ``shape_index``.
    """
    rng = _rng(cfg, _item_seed(shape_seed))
    chair = _shape(cfg, shape_seed)
    lo, hi = chair.bounds
    pad = cfg.outlier_bbox_pad * (hi - lo)
    S, N = cfg.samples_per_shape, cfg.n_points
    out = dict(
        points=np.zeros((S, N, 3), np.float32),
        canonical=np.zeros((S, N, 3), np.float32),
        valid=np.zeros((S, N), bool),
        is_outlier=np.zeros((S, N), bool),
        R=np.zeros((S, 3, 3)),
        t=np.zeros((S, 3)),
        s=np.zeros(S),
    )
    K = default_intrinsics(cfg.width, cfg.height, cfg.fov_x_deg)
    for i in range(S):
        for _ in range(cfg.max_tries):
            s = rng.uniform(cfg.scale_min, cfg.scale_max)
            yaw = rng.uniform(0, 2 * math.pi)
            phi = rng.uniform(0, 2 * math.pi)
            tilt = math.radians(rng.uniform(-cfg.tilt_deg, cfg.tilt_deg))
            R_wo = _rot(tilt * np.array([math.cos(phi), 0.0, math.sin(phi)])) @ _rot(np.array([0.0, yaw, 0.0]))
            T_wo = np.eye(4)
            T_wo[:3, :3] = R_wo
            T_wc = _camera_pose(cfg, rng, s, rng.uniform(0, 2 * math.pi))
            res, _ = _render_object(cfg, chair, T_wo, s, T_wc, rng)
            mask = (res.instance == 1) & (res.depth > 0) & (res.depth_exact > 0)
            if mask.sum() >= cfg.min_points:
                break
        else:
            raise RuntimeError(f"nocs: shape {shape_seed}: fewer than {cfg.min_points} points in {cfg.max_tries} views")
        T_co = np.linalg.inv(T_wc) @ T_wo
        R, t = T_co[:3, :3], T_co[:3, 3]
        x_cam = _backproject(res.depth, K)[mask]
        x_exact = _backproject(res.depth_exact, K)[mask]
        n_valid = min(N, len(x_cam))
        sel = rng.choice(len(x_cam), n_valid, replace=False)
        pts, exact = x_cam[sel], x_exact[sel]
        can = (exact - t) @ R / s
        # outliers
        n_out = int(round(cfg.outlier_fraction * n_valid))
        out_idx = rng.choice(n_valid, n_out, replace=False)
        spike = rng.random(n_out) < cfg.outlier_spike_prob
        for j, is_spike in zip(out_idx, spike):
            if is_spike:
                z = pts[j, 2]
                dz = rng.uniform(cfg.spike_min, cfg.spike_max) * s * rng.choice([-1.0, 1.0])
                z_new = max(z + dz, 0.5 * z)
                pts[j] = pts[j] * (z_new / z)
            else:
                p = rng.uniform(lo - pad, hi + pad)
                pts[j] = s * (R @ p) + t
            can[j] = (pts[j] - t) @ R / s
        out["points"][i, :n_valid] = pts
        out["canonical"][i, :n_valid] = can
        out["valid"][i, :n_valid] = True
        out["is_outlier"][i, out_idx] = True
        out["R"][i], out["t"][i], out["s"][i] = R, t, s
    out.update(K=K, **_ids(shape_seed, shape_index))
    return out
