"""Write a synthetic RGB-D sequence folder (TUM layout + masks/ + objects/): the command line.

Usage::

    python -m objmap.world.make_sequence out=DIR preset=tracking|reconstruction|demo|long|cluttered [seed=S]
        [key=value ...]

Every field of :class:`objmap.world.sequence_config.SequenceConfig` can be set as ``key=value`` (OmegaConf dotlist
syntax: ``frames=8``, ``noise=false``, ``scale_range=[1.0,1.2]``, ``azimuth_deg=null``); the values are
merged onto the preset's dataclass, so a misspelt key or a value of the wrong type is refused with the list
of valid keys, before anything is written. ``overwrite=true`` replaces an existing ``out``.
"""

from __future__ import annotations

import sys
import time
from dataclasses import fields

from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from objmap.cli import fail, run_main
from objmap.world.presets import PRESETS
from objmap.world.sequence import write_sequence
from objmap.world.sequence_config import SequenceConfig

PROG = "objmap.world.make_sequence"

_USAGE = (
    "usage: python -m objmap.world.make_sequence out=DIR preset={" + "|".join(PRESETS) + "} [seed=S] [key=value ...]"
)


class UsageError(ValueError):
    """A bad command line (the message says what and lists the valid choices)."""


def parse_args(argv: list[str]) -> tuple[SequenceConfig, str, bool]:
    """``(config, out, overwrite)`` from ``key=value`` arguments.

    Raises:
        UsageError: a missing ``out``, an unknown preset or key, a malformed argument or a bad value.
    """
    for a in argv:
        if "=" not in a:
            raise UsageError(f"argument {a!r}: expected key=value; {_USAGE}")
    try:
        dot = OmegaConf.from_dotlist(list(argv))
    except OmegaConfBaseException as e:
        raise UsageError(f"cannot parse the arguments: {e}; {_USAGE}") from None
    out = dot.pop("out", None)
    preset = dot.pop("preset", "demo")
    overwrite = bool(dot.pop("overwrite", False))
    if out is None or str(out) == "":
        raise UsageError(f"out=DIR is required; {_USAGE}")
    if preset not in PRESETS:
        raise UsageError(f"preset={preset!r}: unknown preset; expected one of {sorted(PRESETS)}")
    valid = [f.name for f in fields(SequenceConfig) if f.name != "preset"]
    unknown = [k for k in dot.keys() if k not in valid]
    if unknown:
        raise UsageError(
            f"unknown key(s) {', '.join(map(str, unknown))}; valid keys: out, preset, overwrite, {', '.join(valid)}"
        )
    try:
        merged = OmegaConf.merge(OmegaConf.structured(PRESETS[preset]()), dot)
        cfg = OmegaConf.to_object(merged)
    except OmegaConfBaseException as e:
        raise UsageError(f"bad value: {e}".strip()) from None
    cfg.preset = str(preset)
    try:
        cfg.validate()
    except ValueError as e:
        raise UsageError(str(e)) from None
    return cfg, str(out), overwrite


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if any(a in ("-h", "--help", "help") for a in argv):
        print(_USAGE)
        print(__doc__)
        return 0
    try:
        cfg, out, overwrite = parse_args(argv)
        start = time.perf_counter()
        path = write_sequence(cfg, out, overwrite=overwrite, log=lambda s: print(s, file=sys.stderr))
    except ValueError as e:  # UsageError, an invalid knob, or out already exists
        return fail(PROG, e)
    elapsed = time.perf_counter() - start
    print(f"wrote {path} ({cfg.frames} frames, preset {cfg.preset}, seed {cfg.seed}) in {elapsed:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(PROG, main))
