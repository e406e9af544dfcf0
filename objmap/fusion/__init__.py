"""TSDF volumes: integrate depth (rigid or Sim(3) poses), sample trilinearly, extract meshes."""

from objmap.fusion.tsdf import (
    TSDFState,
    TSDFVolume,
    tsdf_extract_mesh,
    tsdf_integrate,
    tsdf_sample,
    voxel_centers,
)

__all__ = [
    "TSDFState",
    "TSDFVolume",
    "tsdf_extract_mesh",
    "tsdf_integrate",
    "tsdf_sample",
    "voxel_centers",
]
