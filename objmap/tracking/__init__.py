"""Tracking: the camera against the static background (frame-to-model ICP + photometric on a raycast TSDF),
and the objects (see the submodules)."""

from objmap.fusion.raycast import RaycastResult, raycast_rays, raycast_tsdf  # moved to fusion; kept for old imports
from objmap.tracking.camera import CameraTracker, CameraTrackerConfig, TrackingInfo

__all__ = [
    "CameraTracker",
    "CameraTrackerConfig",
    "TrackingInfo",
    "RaycastResult",
    "raycast_rays",
    "raycast_tsdf",
]
