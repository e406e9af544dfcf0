r"""Wall-clock timing of the mapper, per frame and per component, for ``timing.json`` and the printed breakdown.

::

    timer = Timer()
    for frame in sequence:
        with timer.frame(frame.index):
            with timer("segmentation"):
                ...
            with timer("camera_tracking"):
                with timer("icp"):             # nested: recorded as "camera_tracking/icp"
                    ...
            for obj in objects:
                with timer("object_tracking"):  # entered several times in a frame: the times add up
                    ...
    print(timer.table())
    json.dump(timer.to_dict(), f)              # or timer.to_json()

A component's time in a frame is the sum of all its intervals in that frame; a nested component's name is its
parents' names joined by ``/`` and its time is also inside its parent's. A frame's total is the wall time of
its ``timer.frame(...)`` block (``None`` for frames that were only timed by components). Time spent outside any
frame (loading weights, the final mesh extraction) is kept per component under ``"other"``.

With ``sync`` (e.g. ``torch.cuda.synchronize``), the clock is read after calling it, so asynchronous GPU work
is charged to the component that launched it.
"""

from __future__ import annotations

import contextlib
import json
import math
import statistics
import time
from collections.abc import Callable, Iterator
from typing import Any

__all__ = ["Timer"]


class Timer:
    """Per-frame, per-component wall times (``time.perf_counter``).

    Args:
        sync: called before every clock reading (``torch.cuda.synchronize`` on a GPU), or ``None``.
        clock: the clock, seconds (tests inject a fake one).
    """

    def __init__(self, sync: Callable[[], Any] | None = None, clock: Callable[[], float] = time.perf_counter):
        self._sync = sync
        self._clock = clock
        self._stack: list[str] = []
        self._frame: int | None = None
        self._frame_start = 0.0
        self.frames: dict[int, dict[str, float]] = {}
        """frame index -> {component: seconds}, in the order frames were first timed."""
        self.frame_totals: dict[int, float] = {}
        """frame index -> wall seconds of its ``frame()`` block."""
        self.other: dict[str, float] = {}
        """component -> seconds spent outside any frame."""

    def _now(self) -> float:
        if self._sync is not None:
            self._sync()
        return self._clock()

    @contextlib.contextmanager
    def frame(self, index: int) -> Iterator[None]:
        """Time a frame: components entered inside are charged to frame ``index``. Frames do not nest."""
        if self._frame is not None:
            raise RuntimeError(f"Timer.frame({index}): frame {self._frame} is still open (frames do not nest)")
        if self._stack:
            raise RuntimeError(f"Timer.frame({index}): component {self._stack[-1]!r} is open; open the frame first")
        self._frame = int(index)
        self.frames.setdefault(self._frame, {})
        self._frame_start = self._now()
        try:
            yield
        finally:
            elapsed = self._now() - self._frame_start
            self.frame_totals[self._frame] = self.frame_totals.get(self._frame, 0.0) + elapsed
            self._frame = None

    @contextlib.contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        """Time the block as component ``name`` (nested under any open component)."""
        if not isinstance(name, str) or not name or "/" in name:
            raise ValueError(f"Timer component name: expected a non-empty string without '/', got {name!r}")
        self._stack.append(name)
        key = "/".join(self._stack)
        start = self._now()
        try:
            yield
        finally:
            elapsed = self._now() - start
            self._stack.pop()
            bucket = self.other if self._frame is None else self.frames[self._frame]
            bucket[key] = bucket.get(key, 0.0) + elapsed

    def add(self, name: str, seconds: float, frame: int | None = None) -> None:
        """Record ``seconds`` measured elsewhere for component ``name`` (a ``/``-joined path is allowed)."""
        if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds >= 0):
            raise ValueError(f"seconds: expected a finite number >= 0, got {seconds!r}")
        bucket = self.other if frame is None else self.frames.setdefault(int(frame), {})
        bucket[name] = bucket.get(name, 0.0) + float(seconds)

    # ------------------------------------------------------------------------------------------ reading
    @property
    def components(self) -> list[str]:
        """Every component timed in some frame, as a tree in first-seen order: each parent directly followed by
        its children (a child's interval ends first, so plain first-seen order would list it before its parent)."""
        seen: dict[str, int] = {}
        for comps in self.frames.values():
            for k in comps:
                seen.setdefault(k, len(seen))
        first: dict[str, int] = {}
        for k, i in seen.items():
            parts = k.split("/")
            for depth in range(1, len(parts) + 1):
                p = "/".join(parts[:depth])
                first[p] = min(first.get(p, i), i)

        def order(k: str) -> tuple[int, ...]:
            parts = k.split("/")
            return tuple(first["/".join(parts[:d])] for d in range(1, len(parts) + 1))

        return sorted(seen, key=order)

    def frame_total(self, index: int) -> float:
        """Seconds of frame ``index``: its ``frame()`` wall time, else the sum of its top-level components."""
        if index in self.frame_totals:
            return self.frame_totals[index]
        return sum(v for k, v in self.frames.get(index, {}).items() if "/" not in k)

    def summary(self) -> dict[str, dict[str, float]]:
        """Per component (and ``"total"`` for whole frames): ``mean``, ``median``, ``max``, ``sum`` seconds over
        the frames where it ran, ``frames`` (how many), and ``share`` (its sum over the frames' total)."""
        out: dict[str, dict[str, float]] = {}
        totals = [self.frame_total(i) for i in self.frames]
        grand = sum(totals)
        for name in self.components:
            vals = [c[name] for c in self.frames.values() if name in c]
            out[name] = _stats(vals, grand)
        out["total"] = _stats(totals, grand)
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``{"unit": "s", "n_frames", "summary", "per_frame": [{"index", "total", "components"}],
        "other"}``."""
        return {
            "unit": "s",
            "n_frames": len(self.frames),
            "summary": self.summary(),
            "per_frame": [
                {"index": i, "total": self.frame_total(i), "components": dict(c)} for i, c in self.frames.items()
            ],
            "other": dict(self.other),
        }

    def to_json(self, indent: int | None = 2) -> str:
        """:meth:`to_dict` as a JSON string."""
        return json.dumps(self.to_dict(), indent=indent)

    def table(self) -> str:
        """A printable breakdown: one row per component (nested ones indented), times in milliseconds."""
        s = self.summary()
        rows = [("component", "frames", "mean ms", "median ms", "max ms", "share")]
        for name in [*self.components, "total"]:
            st = s[name]
            depth = name.count("/")
            label = ("  " * depth + name.rsplit("/", 1)[-1]) if name != "total" else "total per frame"
            rows.append(
                (
                    label,
                    str(int(st["frames"])),
                    f"{1e3 * st['mean']:.1f}",
                    f"{1e3 * st['median']:.1f}",
                    f"{1e3 * st['max']:.1f}",
                    f"{100 * st['share']:.1f}%",
                )
            )
        for name, sec in self.other.items():
            rows.append((f"(outside frames) {name}", "-", f"{1e3 * sec:.1f}", "-", "-", "-"))
        widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
        lines = []
        for j, r in enumerate(rows):
            cells = [r[0].ljust(widths[0])] + [c.rjust(w) for c, w in zip(r[1:], widths[1:])]
            lines.append("  ".join(cells))
            if j == 0:
                lines.append("-" * len(lines[0]))
        return "\n".join(lines)

    def __repr__(self) -> str:
        return f"Timer(frames={len(self.frames)}, components={self.components})"


def _stats(vals: list[float], grand: float) -> dict[str, float]:
    if not vals:
        return {"mean": 0.0, "median": 0.0, "max": 0.0, "sum": 0.0, "frames": 0, "share": 0.0}
    total = float(sum(vals))
    return {
        "mean": total / len(vals),
        "median": float(statistics.median(vals)),
        "max": float(max(vals)),
        "sum": total,
        "frames": len(vals),
        "share": total / grand if grand > 0 else 0.0,
    }
