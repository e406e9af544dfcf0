"""Moved to :mod:`objmap.world.shapes.base`; re-exported for old imports."""

from objmap.world.shapes.base import *  # noqa: F403
from objmap.world.shapes.base import __all__  # noqa: F401
