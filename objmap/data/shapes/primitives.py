"""Moved to :mod:`objmap.world.shapes.primitives`; re-exported for old imports."""

from objmap.world.shapes.primitives import *  # noqa: F403
from objmap.world.shapes.primitives import __all__  # noqa: F401
