"""Moved to :mod:`objmap.world.render`; re-exported for old imports."""

from objmap.world.render import *  # noqa: F403
from objmap.world.render import __all__  # noqa: F401
