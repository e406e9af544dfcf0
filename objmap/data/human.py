"""Moved to :mod:`objmap.world.human`; re-exported for old imports."""

from objmap.world.human import *  # noqa: F403
from objmap.world.human import __all__  # noqa: F401
