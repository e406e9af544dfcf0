r"""The ``deepsdf`` task (training set of :math:`F_0`): SDF samples of each shape in the DeepSDF recipe (see
:mod:`objmap.data.prepare`).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from objmap.data.prepare.config import DeepSdfConfig
from objmap.data.prepare.shapes import _ids, _item_seed, _shape
from objmap.data.prepare.views import _rng

__all__ = ["generate_deepsdf_shape"]


def generate_deepsdf_shape(cfg: DeepSdfConfig, shape_seed: int, shape_index: int) -> dict[str, np.ndarray]:
    """The ``deepsdf`` arrays of one shape.

    Returns:
        ``points`` :math:`(P, 3)` float32 canonical, ``sdf`` :math:`(P,)` float32 (raw, the exact SDF at the
        stored float32 points), ``kind`` :math:`(P,)` uint8 (0: coarse near-surface, 1: fine near-surface,
        2: uniform), ``shape_seed``, ``shape_index``.
    """
    rng = _rng(cfg, _item_seed(shape_seed))
    chair = _shape(cfg, shape_seed)
    n_uni = int(round(cfg.uniform_fraction * cfg.n_points))
    n_near = cfg.n_points - n_uni
    n_coarse = n_near // 2
    n_fine = n_near - n_coarse
    surf, _ = chair.sample_surface(n_near, seed=int(rng.integers(2**31)), dtype=torch.float64)
    surf = surf.numpy()
    sig = np.concatenate([np.full(n_coarse, math.sqrt(cfg.sigma2_coarse)), np.full(n_fine, math.sqrt(cfg.sigma2_fine))])
    near = surf + rng.normal(size=surf.shape) * sig[:, None]
    lo, hi = chair.bounds
    uni = rng.uniform(lo - cfg.uniform_pad, hi + cfg.uniform_pad, (n_uni, 3))
    points = np.concatenate([near, uni]).astype(np.float32)
    kind = np.concatenate([np.zeros(n_coarse), np.ones(n_fine), np.full(n_uni, 2)]).astype(np.uint8)
    sdf = chair.sdf(torch.as_tensor(points, dtype=torch.float64)).numpy().astype(np.float32)
    return dict(points=points, sdf=sdf, kind=kind, **_ids(shape_seed, shape_index))
