"""Shapes in the canonical frame: procedural chairs and meshes read from files.

The canonical frame (shared by every shape in objmap): y up, the front (the side a person sits down from)
towards +z, the axis-aligned bounding box centred at the origin with diagonal 1. See
:mod:`objmap.world.shapes.chairs` for the procedural category and :mod:`objmap.world.shapes.mesh_shape` for
meshes from files.
"""

from objmap.world.shapes.base import Shape, mesh_from_sdf
from objmap.world.shapes.chair_params import FAMILIES, ChairParams, sample_chair_params
from objmap.world.shapes.chair_parts import PART_NAMES, build_chair_primitives
from objmap.world.shapes.chairs import SPLITS, ProceduralChair, chair_split, make_chair
from objmap.world.shapes.mesh_shape import (
    Z_UP_FRONT_MINUS_Y,
    MeshShape,
    SurfaceDistance,
    load_mesh,
    load_mesh_shape,
    normalize_mesh,
    repair_mesh,
)

__all__ = [
    "FAMILIES",
    "MeshShape",
    "PART_NAMES",
    "SPLITS",
    "ChairParams",
    "ProceduralChair",
    "Shape",
    "SurfaceDistance",
    "Z_UP_FRONT_MINUS_Y",
    "build_chair_primitives",
    "chair_split",
    "load_mesh",
    "load_mesh_shape",
    "make_chair",
    "mesh_from_sdf",
    "normalize_mesh",
    "repair_mesh",
    "sample_chair_params",
]
