"""Moved to :mod:`objmap.world.room`; re-exported for old imports."""

from objmap.world.room import *  # noqa: F403
from objmap.world.room import __all__  # noqa: F401
