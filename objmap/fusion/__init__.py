"""TSDF volumes: integrate depth (rigid or Sim(3) poses, differentiably), sample trilinearly, ray cast, extract
meshes."""

from objmap.fusion.integration import TSDFFusion, tsdf_integrate_dense
from objmap.fusion.meshing import tsdf_extract_mesh
from objmap.fusion.raycast import RaycastResult, raycast_rays, raycast_tsdf
from objmap.fusion.sampling import fused_logits, tsdf_sample
from objmap.fusion.tsdf import TSDFState, tsdf_integrate, voxel_centers
from objmap.fusion.volume import TSDFVolume

__all__ = [
    "RaycastResult",
    "TSDFFusion",
    "TSDFState",
    "TSDFVolume",
    "fused_logits",
    "raycast_rays",
    "raycast_tsdf",
    "tsdf_extract_mesh",
    "tsdf_integrate",
    "tsdf_integrate_dense",
    "tsdf_sample",
    "voxel_centers",
]
