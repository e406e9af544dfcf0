"""Moved to :mod:`objmap.world.furniture`; re-exported for old imports."""

from objmap.world.furniture import *  # noqa: F403
from objmap.world.furniture import __all__  # noqa: F401
