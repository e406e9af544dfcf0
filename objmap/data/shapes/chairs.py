"""Moved to :mod:`objmap.world.shapes.chairs`; re-exported for old imports."""

from objmap.world.shapes.chairs import *  # noqa: F403
from objmap.world.shapes.chairs import __all__  # noqa: F401
