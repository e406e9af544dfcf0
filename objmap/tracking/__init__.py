"""Tracking: the camera against the static background (frame-to-model ICP + photometric on a raycast TSDF),
and the objects (see the submodules)."""

from objmap.tracking.camera import CameraTracker, CameraTrackerConfig, TrackingInfo
from objmap.tracking.raycast import RaycastResult, raycast_rays, raycast_tsdf

__all__ = [
    "CameraTracker",
    "CameraTrackerConfig",
    "TrackingInfo",
    "RaycastResult",
    "raycast_rays",
    "raycast_tsdf",
]
