"""Moved to :mod:`objmap.world.shapes.mesh_shape`; re-exported for old imports."""

from objmap.world.shapes.mesh_shape import *  # noqa: F403
from objmap.world.shapes.mesh_shape import __all__  # noqa: F401
