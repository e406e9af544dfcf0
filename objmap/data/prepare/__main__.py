"""``python -m objmap.data.prepare``: see :mod:`objmap.data.prepare.cli`."""

import sys

from objmap.cli import run_main
from objmap.data.prepare.cli import main

if __name__ == "__main__":
    sys.exit(run_main("objmap.data.prepare", main))
