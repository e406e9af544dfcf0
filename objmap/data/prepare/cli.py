r"""The command line of the caches: ``python -m objmap.data.prepare task=... out=DIR [key=value ...]``."""

from __future__ import annotations

import dataclasses
import sys
import time
from typing import Any

from objmap.data.prepare.cache import prepare
from objmap.data.prepare.config import TASKS, _check_task, make_config, task_dir

__all__ = ["parse_args", "main"]


_USAGE = (
    "usage: python -m objmap.data.prepare task=nocs|deepsdf|completion|pipeline out=DIR [key=value ...]\n"
    "  keys per task: see objmap.data.prepare.NocsConfig / DeepSdfConfig / CompletionConfig / PipelineConfig"
)


def parse_args(argv: list[str]) -> tuple[Any, str]:
    """``(config, out)`` from ``key=value`` arguments; ``ValueError`` with a clear message on a bad one."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    task = out = None
    rest = []
    for a in argv:
        if "=" not in a:
            raise ValueError(f"argument {a!r}: expected key=value")
        k, v = a.split("=", 1)
        if k == "task":
            task = v
        elif k == "out":
            out = v
        else:
            rest.append(a)
    if task is None or out is None:
        raise ValueError("task= and out= are required")
    _check_task(task)
    valid_keys = [f.name for f in dataclasses.fields(TASKS[task])]
    for a in rest:
        if a.split("=", 1)[0] not in valid_keys:
            raise ValueError(f"unknown key {a.split('=', 1)[0]!r} for task {task}; valid keys: {', '.join(valid_keys)}")
    try:
        settings = OmegaConf.to_container(OmegaConf.from_dotlist(rest))
    except OmegaConfBaseException as e:
        raise ValueError(f"bad arguments for task {task}: {str(e).splitlines()[0]}") from None
    return make_config(task, **settings), out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print(_USAGE)
        return 0 if argv else 2
    try:
        cfg, out = parse_args(argv)
    except ValueError as e:
        from objmap.cli import fail, one_line

        return fail("objmap.data.prepare", f"{e}; {one_line(_USAGE)}")
    t0 = time.perf_counter()
    m = prepare(cfg, out, progress=True)
    print(
        f"{m['task']}/{m['split']}: {m['counts']['shapes']} shapes, {m['counts']['samples']} samples "
        f"({m['generated']} generated, {m['skipped']} cached) in {time.perf_counter() - t0:.1f} s -> "
        f"{task_dir(out, m['task'], m['split'])}"
    )
    return 0
