r"""The output of every benchmark: ``results.json`` (one schema), ``results.md`` and ``plot.png``.

``results.json``::

    {"benchmark": NAME, "quick": bool, "command": "...", "machine": "...", "date": "...",
     "n": {...}, "results": {...}, "paper": {...}}

``machine`` names the device, the CPU and torch's CPU capability (:func:`machine`); ``n`` counts what was
measured (frames, shapes, sequences); ``results`` is the benchmark's own (its module says how); ``paper`` the
paper's figures for the same table, labelled as the paper's. Files are written to a temporary name and renamed,
so a results file is never half-written.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["default_out", "machine", "parse_args", "parse_bool", "plot_writer", "write_results"]


def machine(device: str = "cpu") -> str:
    """``"<device>; <CPU model>; torch <version>, CPU capability <X>, native bf16 <bool>; <n> CPUs"``."""
    import torch

    from objmap.runtime import cpu_name, native_bf16

    dev = str(device)
    gpu = f"{torch.cuda.get_device_name(0)}; " if dev.startswith("cuda") and torch.cuda.is_available() else ""
    return (
        f"{gpu}{cpu_name()}; torch {torch.__version__}, CPU capability "
        f"{torch.backends.cpu.get_cpu_capability()}, native bf16 {native_bf16('cpu')}; "
        f"{len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else os.cpu_count()} CPUs"
    )


def default_out(name: str) -> Path:
    """``outputs/bench/<name>/<date>_<time>``."""
    return Path("outputs") / "bench" / name / _dt.datetime.now().strftime("%Y-%m-%d_%H-%M-%S")


def parse_args(argv: list[str], allowed: dict[str, str], usage: str) -> dict[str, str]:
    """``key=value`` arguments, checked against ``allowed`` (key -> help); raises ``ValueError`` naming a bad one."""
    args: dict[str, str] = {}
    for a in argv:
        if "=" not in a:
            raise ValueError(f"argument {a!r}: expected key=value; {usage}")
        k, v = a.split("=", 1)
        if k not in allowed:
            raise ValueError(f"unknown key {k!r}; valid keys: {', '.join(sorted(allowed))}; {usage}")
        args[k] = v
    return args


def parse_bool(text: str, key: str) -> bool:
    """``true``/``false`` (or ``1``/``0``, ``yes``/``no``); raises ``ValueError`` naming ``key`` otherwise."""
    t = text.strip().lower()
    if t not in ("true", "false", "1", "0", "yes", "no"):
        raise ValueError(f"{key}: expected true or false, got {text!r}")
    return t in ("true", "1", "yes")


def plot_writer(draw: Callable[[Any], None], figsize: tuple[float, float], ncols: int = 1) -> Callable[[Path], None]:
    """A ``plot(path)`` for :func:`write_results`: a matplotlib figure (the Agg backend) of ``ncols`` axes, drawn by
    ``draw(ax)`` (``draw(axes)`` for several), tightened and written as a PNG."""

    def write(path: Path) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, ncols, figsize=figsize)
        try:
            draw(ax)
            fig.tight_layout()
            fig.savefig(path, format="png", dpi=100)
        finally:
            plt.close(fig)

    return write


def _plain(x: Any) -> Any:
    """JSON-safe: non-finite floats become ``None`` (never a NaN in a results file)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def _replace(path: Path, write: Callable[[Path], None]) -> None:
    tmp = path.with_name(path.name + ".tmp" + path.suffix)
    write(tmp)
    os.replace(tmp, path)


def write_results(
    out: str | os.PathLike,
    benchmark: str,
    quick: bool,
    command: str,
    n: dict,
    results: dict,
    paper: dict,
    table: str,
    plot: Callable[[Path], None] | None = None,
    device: str = "cpu",
) -> Path:
    """Write ``results.json``, ``results.md`` (``table``) and, with ``plot(path)``, ``plot.png`` into ``out``.

    Returns:
        The path of ``results.json``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {
        "benchmark": benchmark,
        "quick": bool(quick),
        "command": command,
        "machine": machine(device),
        "date": _dt.datetime.now().isoformat(timespec="seconds"),
        "n": _plain(n),
        "results": _plain(results),
        "paper": _plain(paper),
    }
    _replace(out / "results.json", lambda p: p.write_text(json.dumps(doc, indent=2, allow_nan=False)))
    _replace(out / "results.md", lambda p: p.write_text(table.rstrip() + "\n"))
    if plot is not None:
        _replace(out / "plot.png", plot)
    return out / "results.json"
