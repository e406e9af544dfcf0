"""Moved to :mod:`objmap.world.sequence`; re-exported for old imports."""

from objmap.world.sequence import *  # noqa: F403
from objmap.world.sequence import (
    CAMERA_MOTIONS,
    DEPTH_FACTOR,
    LAYOUTS,
    WORLDS,
    FurnitureSpec,
    chair_trajectories,
    default_chair_models,
    long_preset,
    mesh_centre,
)
from objmap.world.sequence import __all__ as _all

# its __all__ and its other public names
__all__ = [
    *_all,
    "CAMERA_MOTIONS",
    "DEPTH_FACTOR",
    "LAYOUTS",
    "WORLDS",
    "FurnitureSpec",
    "chair_trajectories",
    "default_chair_models",
    "long_preset",
    "mesh_centre",
]
