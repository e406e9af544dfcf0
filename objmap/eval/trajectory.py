"""Moved: the trajectory metrics are in :mod:`objmap.metrics.trajectory`; re-exported here for old imports."""

from __future__ import annotations

from objmap.metrics.trajectory import (  # re-export
    align_first,
    as_trajectory,
    ate,
    object_metrics,
    rotation_angle_deg,
    rpe,
)

__all__ = ["ate", "rpe", "object_metrics", "align_first", "rotation_angle_deg", "as_trajectory"]
