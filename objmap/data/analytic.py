"""Moved to :mod:`objmap.world.analytic`; re-exported for old imports."""

from objmap.world.analytic import *  # noqa: F403
from objmap.world.analytic import __all__  # noqa: F401
