r"""The ``completion`` task (training set of :math:`F_1`): partial TSDF observations fused from a few views of
each shape, with occupancy queries (see :mod:`objmap.data.prepare`).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from objmap.data.prepare.config import CompletionConfig, _fixed_views
from objmap.data.prepare.shapes import _ids, _item_seed, _shape
from objmap.data.prepare.views import _backproject, _camera_pose, _occupancy_queries, _render_object, _rng
from objmap.fusion import TSDFVolume

__all__ = ["generate_completion_shape"]


def generate_completion_shape(cfg: CompletionConfig, shape_seed: int, shape_index: int) -> dict[str, np.ndarray]:
    r"""The ``completion`` arrays of one shape (``samples_per_shape`` observations).

    Returns:
        ``tsdf`` / ``weight`` :math:`(S, R, R, R)` float16 (canonical volume, conventions of
        :mod:`objmap.fusion.tsdf`), ``n_views`` :math:`(S,)`, ``view_ids`` :math:`(S, max\_views)` (into
        the pool, -1 padded), ``cam_to_vol`` :math:`(P, 4, 4)` float64 (Sim(3) of each pool view),
        ``K``, ``scale`` (the object's metric scale), ``points`` :math:`(Q, 3)` float32 canonical query
        points, ``occ`` :math:`(Q,)` bool, ``truncation``, ``volume_size``, ``shape_seed``, ``shape_index``.
    """
    rng = _rng(cfg, _item_seed(shape_seed))
    chair = _shape(cfg, shape_seed)
    s = rng.uniform(cfg.scale_min, cfg.scale_max)
    T_wo = np.eye(4)  # the world is the canonical frame scaled by s
    P = cfg.view_pool
    az0 = rng.uniform(0, 2 * math.pi)
    depths, masks, cam_to_vol = [], [], np.zeros((P, 4, 4))
    for k in range(P):
        az = az0 + 2 * math.pi * (k + rng.uniform(-0.4, 0.4)) / P
        T_wc = _camera_pose(cfg, rng, s, az)
        res, K = _render_object(cfg, chair, T_wo, s, T_wc, rng)
        depths.append(torch.as_tensor(res.depth, dtype=torch.float32))
        masks.append(torch.as_tensor(res.instance == 1))
        A = np.diag([1 / s] * 3 + [1.0])  # canonical = world / s
        cam_to_vol[k] = A @ T_wc
    R = cfg.resolution
    trunc = cfg.truncation_voxels * cfg.volume_size / R
    fixed = _fixed_views(cfg)
    S = len(fixed) if fixed else cfg.samples_per_shape
    tsdf = np.zeros((S, R, R, R), np.float16)
    weight = np.zeros((S, R, R, R), np.float16)
    n_views = np.zeros(S, np.int64)
    view_ids = np.full((S, max(fixed) if fixed else cfg.max_views), -1, np.int64)
    C = cfg.cloud_points
    cloud = np.zeros((S, C, 3), np.float32)
    cloud_valid = np.zeros((S, C), bool)
    view_points = []
    for k in range(P):
        pts = _backproject(depths[k].numpy().astype(np.float64), K)[masks[k].numpy() & (depths[k].numpy() > 0)]
        view_points.append(pts @ cam_to_vol[k][:3, :3].T + cam_to_vol[k][:3, 3])
    for j in range(S):
        n = fixed[j] if fixed else int(rng.integers(cfg.min_views, cfg.max_views + 1))
        ids = (int(rng.integers(P)) + np.arange(n)) % P
        vol = TSDFVolume(R, cfg.volume_size, trunc)
        for k in ids:
            vol.integrate(depths[k], torch.as_tensor(K), torch.as_tensor(cam_to_vol[k]), mask=masks[k])
        tsdf[j], weight[j] = vol.tsdf.numpy(), vol.weight.numpy()
        n_views[j], view_ids[j, :n] = n, ids
        acc = np.concatenate([view_points[k] for k in ids])
        if len(acc):
            sel = rng.choice(len(acc), min(C, len(acc)), replace=False)
            cloud[j, : len(sel)], cloud_valid[j, : len(sel)] = acc[sel], True
    points, occ = _occupancy_queries(cfg, chair, rng, cfg.volume_size / 2)
    return dict(
        tsdf=tsdf,
        weight=weight,
        n_views=n_views,
        view_ids=view_ids,
        cam_to_vol=cam_to_vol,
        K=K,
        scale=np.float64(s),
        points=points,
        occ=occ,
        cloud=cloud,
        cloud_valid=cloud_valid,
        truncation=np.float64(trunc),
        volume_size=np.float64(cfg.volume_size),
        **_ids(shape_seed, shape_index),
    )
