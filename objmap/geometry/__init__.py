"""Geometry: checks, Lie groups, the pinhole camera, weighted Umeyama, ray-AABB. Imports nothing else of objmap.

:mod:`objmap.geometry.meshing` (marching cubes to a ``trimesh.Trimesh``) is imported on its own: it needs trimesh.
"""

from objmap.geometry.aabb import RayAABB, ray_aabb
from objmap.geometry.camera import (
    BackProject,
    DepthToNormals,
    Project,
    backproject_depth,
    backproject_pixels,
    dx_project_points,
    look_at,
    normals_from_depth,
    project_points,
    valid_depth_mask,
)
from objmap.geometry.checks import (
    ShapeError,
    check_finite,
    check_floating,
    check_intrinsics,
    check_shape,
    check_transform,
)
from objmap.geometry.lie import (
    compose,
    invert_transform,
    make_transform,
    se3_exp,
    se3_log,
    sim3_exp,
    sim3_log,
    skew,
    so3_exp,
    so3_log,
    split_transform,
    transform_points,
    vee,
)
from objmap.geometry.umeyama import DegenerateInputError, Umeyama, umeyama

__all__ = [
    "BackProject",
    "RayAABB",
    "DegenerateInputError",
    "DepthToNormals",
    "Project",
    "ShapeError",
    "Umeyama",
    "backproject_depth",
    "backproject_pixels",
    "check_finite",
    "check_floating",
    "check_intrinsics",
    "check_shape",
    "check_transform",
    "compose",
    "dx_project_points",
    "invert_transform",
    "look_at",
    "make_transform",
    "normals_from_depth",
    "project_points",
    "ray_aabb",
    "se3_exp",
    "se3_log",
    "sim3_exp",
    "sim3_log",
    "skew",
    "so3_exp",
    "so3_log",
    "split_transform",
    "transform_points",
    "umeyama",
    "valid_depth_mask",
    "vee",
]
