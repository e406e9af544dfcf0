"""Numpy helpers of the synthetic world's renderer (:mod:`objmap.world.render`), its lights, textures and depth
noise, and the walking person: arguments as float64 arrays (shape-checked, errors naming the argument), a
generator from a seed, and elementwise vector products that start no BLAS threads.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from objmap.geometry.camera import pixel_rays
from objmap.geometry.checks import check_intrinsics, check_shape, check_transform


def _as_matrix(x: Any, rows: int, name: str) -> np.ndarray:
    """``x`` (numpy, torch or nested lists) as a float64 numpy matrix, shape-checked with ``name``."""
    t = x.detach().cpu() if isinstance(x, torch.Tensor) else torch.as_tensor(np.asarray(x, dtype=np.float64))
    t = t.to(torch.float64)
    if rows == 3:
        check_intrinsics(t, name)
        check_shape(t, [3, 3], name)
        if not torch.allclose(t[2], torch.tensor([0.0, 0.0, 1.0], dtype=t.dtype)):
            raise ValueError(f"{name}: expected a pinhole matrix with last row [0, 0, 1], got {t[2].tolist()}")
    else:
        check_transform(t, name)
        check_shape(t, [4, 4], name)
    return t.numpy().astype(np.float64, copy=True)


def _vec3(x: Any, name: str) -> np.ndarray:
    a = np.asarray(x.detach().cpu() if isinstance(x, torch.Tensor) else x, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected 3 finite numbers, got {np.asarray(x).tolist()!r}")
    return a


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", a, b)


def _norm(a: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("...i,...i->...", a, a))


def _rotate(points: np.ndarray, M: np.ndarray) -> np.ndarray:
    """``points @ M.T`` for :math:`(..., 3)` points and a :math:`3 \\times 3` ``M``, without BLAS.

    Elementwise, so it does not start BLAS threads, which fight Embree's worker threads on a small machine
    (a 76800 x 3 product measured 40 ms that way, against 1 ms like this).
    """
    return points[..., 0, None] * M[:, 0] + points[..., 1, None] * M[:, 1] + points[..., 2, None] * M[:, 2]


def _pixel_rays(K: np.ndarray, H: int, W: int) -> np.ndarray:
    """:func:`objmap.geometry.camera.pixel_rays` in float64 numpy: :math:`(H, W, 3)`, unit camera z."""
    return pixel_rays(torch.from_numpy(K), H, W, torch.float64).numpy()


def _generator(rng: np.random.Generator | int | None) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(0 if rng is None else int(rng))
