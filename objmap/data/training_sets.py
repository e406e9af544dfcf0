r"""Torch ``Dataset`` s over the training-set caches written by :mod:`objmap.data.prepare`.

Each dataset reads ``root/<task>/<split>/manifest.json`` first and raises :class:`~objmap.data.frame.DataError`
naming the command to run (``python -m objmap.data.prepare task=... out=...``) when the cache is missing,
incomplete (no manifest), of another ``FORMAT_VERSION``, or built with other settings than the ``config``
passed (when one is passed). ``shapes=N`` takes the first ``N`` shapes of the cache (a ``DataError`` naming the
command that extends it when it has fewer). Shape files are opened lazily, a few kept open per worker.

- :class:`NocsDataset`: one item per rendered sample: ``points`` :math:`(N, 3)` camera frame, ``canonical``
  :math:`(N, 3)`, ``valid`` :math:`(N,)`, ``is_outlier`` :math:`(N,)` (evaluation only: not an input),
  ``R`` :math:`(3, 3)`, ``t`` :math:`(3,)`, ``s`` :math:`()` with :math:`x_{cam} = s R x_{can} + t`,
  ``shape_index``, ``shape_seed``.
- :class:`SdfSamplesDataset`: one item per shape: ``n_points_per_item`` random SDF samples (half with
  ``sdf >= 0``, half with ``sdf < 0`` where the shape has enough of each, as DeepSDF), ``points``
  :math:`(n, 3)`, ``sdf`` :math:`(n,)` raw, ``shape_index``.
- :class:`CompletionDataset`: one item per observation: ``tsdf`` / ``weight`` :math:`(R, R, R)` float32,
  ``points`` :math:`(n, 3)` random query points of the shape with ``occ`` :math:`(n,)` float32,
  ``shape_index`` (shared by every observation of a shape), ``n_views``, and the partial point cloud of the
  same views ``cloud`` :math:`(C, 3)` canonical with ``cloud_valid`` :math:`(C,)` (the baseline's input).
- :class:`PipelineDataset`: one item per snippet: ``depth`` :math:`(T, H, W)` float32 metres, ``mask``
  :math:`(T, H, W)` bool, ``cam_to_vol`` :math:`(T, 4, 4)` float64 (the true camera-to-canonical Sim(3) per
  frame), ``n_frames`` (the frames to use, the first), ``K`` :math:`(3, 3)` float64, ``points`` :math:`(n, 3)`
  random canonical query points with ``occ`` :math:`(n,)` float32, ``shape_index``, ``shape_seed``.

Items are dicts of tensors; random subsets use torch's global generator (seeded per DataLoader worker).
"""

from __future__ import annotations

import os
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from objmap.data.frame import DataError
from objmap.data.prepare import prepare_command, read_manifest

__all__ = ["NocsDataset", "SdfSamplesDataset", "CompletionDataset", "PipelineDataset"]

_OPEN_FILES = 8


class _CacheDataset(Dataset):
    task = ""

    def __init__(self, root: str | os.PathLike, split: str, config: Any = None, shapes: int | None = None):
        self.root, self.split = Path(root), split
        self.directory, self.manifest = read_manifest(root, self.task, split, config)
        self.files = self.manifest["files"]
        if shapes is not None:
            if len(self.files) < shapes:
                fix = prepare_command(self.task, root, split, config)
                if config is None or config.limit != shapes:
                    fix += f" limit={shapes}"
                raise DataError(
                    f"{self.directory}: {len(self.files)} shapes, {shapes} asked for; extend the cache with `{fix}`"
                )
            self.files = self.files[:shapes]
        self._open: OrderedDict[str, dict] = OrderedDict()

    def _arrays(self, name: str) -> dict:
        if name in self._open:
            self._open.move_to_end(name)
            return self._open[name]
        with np.load(self.directory / name) as z:
            arrays = {k: z[k] for k in z.files}
        self._open[name] = arrays
        if len(self._open) > _OPEN_FILES:
            self._open.popitem(last=False)
        return arrays


class NocsDataset(_CacheDataset):
    """Partial point clouds with canonical coordinates and poses (``nocs`` cache); see the module docstring.

    Args:
        root: the cache root (the ``out=`` of ``python -m objmap.data.prepare task=nocs``).
        split: ``train``, ``val`` or ``test``.
        config: the :class:`~objmap.data.prepare.NocsConfig` the caller expects (``None``: any).
        shapes: use the first ``shapes`` shapes of the cache (``None``: all).
    """

    task = "nocs"

    def __init__(self, root: str | os.PathLike, split: str, config: Any = None, shapes: int | None = None):
        super().__init__(root, split, config, shapes)
        self.index = [(f["file"], i) for f in self.files for i in range(f["n_samples"])]

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        name, j = self.index[i]
        a = self._arrays(name)
        return {
            "points": torch.from_numpy(a["points"][j]),
            "canonical": torch.from_numpy(a["canonical"][j]),
            "valid": torch.from_numpy(a["valid"][j]),
            "is_outlier": torch.from_numpy(a["is_outlier"][j]),
            "R": torch.from_numpy(a["R"][j].astype(np.float32)),
            "t": torch.from_numpy(a["t"][j].astype(np.float32)),
            "s": torch.tensor(float(a["s"][j]), dtype=torch.float32),
            "shape_index": torch.tensor(int(a["shape_index"])),
            "shape_seed": torch.tensor(int(a["shape_seed"])),
        }


class SdfSamplesDataset(_CacheDataset):
    """DeepSDF samples per shape (``deepsdf`` cache); see the module docstring.

    Args:
        root: the cache root.
        split: ``train``, ``val`` or ``test``.
        n_points_per_item: SDF samples drawn per item.
        balanced: half the samples with ``sdf >= 0``, half with ``sdf < 0`` (DeepSDF's recipe).
        config: the :class:`~objmap.data.prepare.DeepSdfConfig` the caller expects (``None``: any).
        shapes: use the first ``shapes`` shapes of the cache (``None``: all).
    """

    task = "deepsdf"

    def __init__(
        self,
        root: str | os.PathLike,
        split: str,
        n_points_per_item: int,
        balanced: bool = True,
        config: Any = None,
        shapes: int | None = None,
    ):
        super().__init__(root, split, config, shapes)
        if n_points_per_item < 1:
            raise ValueError(f"n_points_per_item: expected >= 1, got {n_points_per_item}")
        self.n_points, self.balanced = int(n_points_per_item), balanced

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        a = self._arrays(self.files[i]["file"])
        sdf = torch.from_numpy(a["sdf"])
        n = self.n_points
        if self.balanced:
            pos, neg = torch.nonzero(sdf >= 0)[:, 0], torch.nonzero(sdf < 0)[:, 0]
            n_neg = min(n // 2, len(neg)) if len(pos) else n
            parts = [neg[torch.randint(len(neg), (n_neg,))]] if n_neg else []
            if n - n_neg:
                parts.append(pos[torch.randint(len(pos), (n - n_neg,))])
            idx = torch.cat(parts)
        else:
            idx = torch.randint(len(sdf), (n,))
        return {
            "points": torch.from_numpy(a["points"])[idx],
            "sdf": sdf[idx],
            "shape_index": torch.tensor(int(a["shape_index"])),
        }


class CompletionDataset(_CacheDataset):
    """Fused partial TSDF volumes with occupancy queries (``completion`` cache); see the module docstring.

    Args:
        root: the cache root.
        split: ``train``, ``val`` or ``test``.
        n_points: query points drawn per item (with replacement where the shape has fewer).
        config: the :class:`~objmap.data.prepare.CompletionConfig` the caller expects (``None``: any).
        shapes: use the first ``shapes`` shapes of the cache (``None``: all).
    """

    task = "completion"

    def __init__(
        self, root: str | os.PathLike, split: str, n_points: int, config: Any = None, shapes: int | None = None
    ):
        super().__init__(root, split, config, shapes)
        if n_points < 1:
            raise ValueError(f"n_points: expected >= 1, got {n_points}")
        self.n_points = int(n_points)
        self.index = [(f["file"], i) for f in self.files for i in range(f["n_samples"])]

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        name, j = self.index[i]
        a = self._arrays(name)
        q = len(a["points"])
        idx = torch.randperm(q)[: self.n_points] if q >= self.n_points else torch.randint(q, (self.n_points,))
        return {
            "tsdf": torch.from_numpy(a["tsdf"][j].astype(np.float32)),
            "weight": torch.from_numpy(a["weight"][j].astype(np.float32)),
            "points": torch.from_numpy(a["points"])[idx],
            "occ": torch.from_numpy(a["occ"])[idx].float(),
            "shape_index": torch.tensor(int(a["shape_index"])),
            "n_views": torch.tensor(int(a["n_views"][j])),
            "cloud": torch.from_numpy(a["cloud"][j]),
            "cloud_valid": torch.from_numpy(a["cloud_valid"][j]),
        }


class PipelineDataset(_CacheDataset):
    """Snippets of a moving chair seen by a moving camera (``pipeline`` cache); see the module docstring.

    Args:
        root: the cache root.
        split: ``train``, ``val`` or ``test``.
        n_points: query points drawn per item (with replacement where the shape has fewer); ``None``: all, in
            order (validation).
        config: the :class:`~objmap.data.prepare.PipelineConfig` the caller expects (``None``: any).
        shapes: use the first ``shapes`` shapes of the cache (``None``: all).
    """

    task = "pipeline"

    def __init__(
        self, root: str | os.PathLike, split: str, n_points: int | None, config: Any = None, shapes: int | None = None
    ):
        super().__init__(root, split, config, shapes)
        if n_points is not None and n_points < 1:
            raise ValueError(f"n_points: expected >= 1 or null, got {n_points}")
        self.n_points = n_points
        self.index = [(f["file"], i) for f in self.files for i in range(f["n_samples"])]

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        name, j = self.index[i]
        a = self._arrays(name)
        q, n = len(a["points"]), self.n_points
        idx = torch.arange(q) if n is None else torch.randperm(q)[:n] if q >= n else torch.randint(q, (n,))
        return {
            "depth": torch.from_numpy(a["depth"][j].astype(np.float32)),
            "mask": torch.from_numpy(a["mask"][j]),
            "cam_to_vol": torch.from_numpy(a["cam_to_vol"][j]),
            "n_frames": torch.tensor(int(a["n_frames"][j])),
            "K": torch.from_numpy(a["K"]),
            "points": torch.from_numpy(a["points"])[idx],
            "occ": torch.from_numpy(a["occ"])[idx].float(),
            "shape_index": torch.tensor(int(a["shape_index"])),
            "shape_seed": torch.tensor(int(a["shape_seed"])),
        }
