"""Moved to :mod:`objmap.world.make_sequence`; re-exported for old imports (``python -m objmap.data.make_sequence``
still runs it)."""

import sys

from objmap.world.make_sequence import PROG, UsageError, main, parse_args

__all__ = ["PROG", "UsageError", "main", "parse_args"]

if __name__ == "__main__":
    from objmap.cli import run_main

    sys.exit(run_main(PROG, main))
