"""Moved: the reconstruction metrics are in :mod:`objmap.metrics.surface`; re-exported here for old imports."""

from __future__ import annotations

from objmap.metrics.surface import chamfer_l1  # re-export

__all__ = ["chamfer_l1"]
