"""Moved to objmap.fusion.raycast; re-exported for old imports."""

from objmap.fusion.raycast import RaycastResult, raycast_rays, raycast_tsdf

__all__ = ["RaycastResult", "raycast_rays", "raycast_tsdf"]
