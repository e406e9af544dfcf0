"""Moved to :mod:`objmap.world.shapes`; re-exported for old imports."""

from objmap.world.shapes import *  # noqa: F403
from objmap.world.shapes import __all__  # noqa: F401
