r"""The mapper's time per component and per frame at 320x240, beside the paper's run-time table (Sec. IV-D).

::

    python -m objmap.bench.timing [quick=true] [out=DIR] [frames=N] [threads=auto|N] [device=cpu|cuda]
                                  [data=demo|DIR] [profile=NAME]

Runs ``python infer.py`` (one process, as a user runs it; output summary and TensorBoard off) on the demo sequence
of the synthetic world (``data=demo``: 60 frames at 320x240, three chairs, a person) or on a folder in the TUM
layout (``data=DIR``, ground-truth masks), the first ``frames`` frames (all; ``quick=true``: 20), and reads its
``timing.json``; ``profile=NAME`` maps with ``infer.py``'s profile (``conf/profile/``: ``e2e64_replay``, the
default; ``clean64``; ``e2e64``; ``proc32``; ``real64``). Per component — segmentation, camera tracking,
association, initialisation, coarse estimation, completion (F1's encoding of the volume), dense refinement,
integration (TSDF fusion), verification, meshing — the median and the 90th percentile over the frames the component
ran in, and how many; per frame the total
(mean, median, p90), over the frames after the first (the first only starts the objects). ``results.json``
(:mod:`objmap.bench.results`): ``results[component] = {"median_ms", "p90_ms", "frames"}`` and ``results["total"] =
{"mean_ms", "median_ms", "p90_ms", "frames"}``, plus ``results["runtime"]``: the device, CPU, threads and precision
the run chose (``timing.json``'s ``runtime``).

``paper``: the paper's table (an RTX 3090, 320x240): 1.337 s a frame; tracking 1.284 s, integration 0.003 s,
completion (visualisation) 0.474 s; initialisation 0.643, coarse estimation 0.150, dense refinement 1.129 (the
paper prints "ms" in that row under a caption in seconds; 0.643 + 0.150 + 1.129 exceeds the tracking total
either way). The paper's figures are for a GPU and its own implementation; they are printed beside ours, never
in place of them.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from objmap.bench.results import default_out, parse_args, parse_bool, plot_writer, write_results
from objmap.cli import USER_ERROR_EXIT, fail, run_main

__all__ = ["COMPONENTS", "PAPER", "summarise", "main"]

PROG = "objmap.bench.timing"
_USAGE = (
    "usage: python -m objmap.bench.timing [quick=true] [out=DIR] [frames=N] [threads=auto|N] [device=cpu|cuda] "
    "[data=demo|DIR] [profile=NAME]"
)
_ROOT = Path(__file__).resolve().parents[2]

#: ``timing.json`` component -> the name in the table, in the order of a frame.
COMPONENTS: dict[str, str] = {
    "segmentation": "segmentation",
    "camera_tracking": "camera tracking",
    "association": "association",
    "init": "initialisation",
    "coarse": "coarse estimation",
    "completion": "completion (F1 encoding)",
    "dense": "dense refinement",
    "fusion": "integration",
    "verify": "verification",
    "meshing": "meshing",
}

#: The paper's run-time table (seconds; RTX 3090, 320x240).
PAPER = {
    "device": "RTX 3090 (the paper's)",
    "resolution": "320x240",
    "total_s": 1.337,
    "tracking_s": 1.284,
    "integration_s": 0.003,
    "completion_visualisation_s": 0.474,
    "object_tracking": {"initialisation": 0.643, "coarse": 0.150, "dense_refinement": 1.129},
    "note": "the object-tracking row is printed in ms under a caption in s; it exceeds the tracking total",
}


def _quantile(values: list[float], q: float) -> float:
    """numpy's default (linear) quantile of a non-empty list, as a float."""
    return float(np.quantile(values, q))


def summarise(timing: dict) -> dict:
    """The benchmark's ``results`` from a ``timing.json`` (:class:`objmap.pipeline.timing.Timer`'s dict).

    Components: every frame the component ran in (milliseconds); the total: the frames after the first.

    Raises:
        ValueError: a timing without frames.
    """
    frames = sorted(timing.get("per_frame", []), key=lambda f: f["index"])
    if not frames:
        raise ValueError("timing.json: no frames were timed")
    out: dict = {}
    for key in COMPONENTS:
        vals = [1e3 * f["components"][key] for f in frames if key in f.get("components", {})]
        if vals:
            out[key] = {"median_ms": _quantile(vals, 0.5), "p90_ms": _quantile(vals, 0.9), "frames": len(vals)}
    later = frames[1:] or frames
    totals = [1e3 * f["total"] for f in later if f.get("total") is not None]
    if not totals:
        raise ValueError("timing.json: no frame has a total")
    out["total"] = {
        "mean_ms": sum(totals) / len(totals),
        "median_ms": _quantile(totals, 0.5),
        "p90_ms": _quantile(totals, 0.9),
        "frames": len(totals),
    }
    return out


def _table(results: dict, n_frames: int, runtime: dict) -> str:
    rows = [
        f"Time per component ({n_frames} frames at 320x240; {runtime.get('device', '?')}, "
        f"{runtime.get('cpu', '?')}, {runtime.get('threads', '?')} threads, F0 autocast "
        f"{runtime.get('f0_autocast', '?')}):",
        "",
        "| component | median ms | p90 ms | frames |",
        "|---|---:|---:|---:|",
    ]
    for key, name in COMPONENTS.items():
        if key in results:
            r = results[key]
            rows.append(f"| {name} | {r['median_ms']:.1f} | {r['p90_ms']:.1f} | {r['frames']} |")
    t = results["total"]
    rows.append(f"| **total a frame** (mean {t['mean_ms']:.0f}) | {t['median_ms']:.0f} | {t['p90_ms']:.0f} | "
                f"{t['frames']} |")  # fmt: skip
    p = PAPER
    rows += [
        "",
        f"The paper's table ({p['device']}, {p['resolution']}): {p['total_s']} s a frame; tracking "
        f"{p['tracking_s']} s, integration {p['integration_s']} s, completion (visualisation) "
        f"{p['completion_visualisation_s']} s; object tracking: initialisation "
        f"{p['object_tracking']['initialisation']}, coarse {p['object_tracking']['coarse']}, dense refinement "
        f"{p['object_tracking']['dense_refinement']} ({p['note']}).",
    ]
    return "\n".join(rows)


def _plot(results: dict):
    def draw(ax) -> None:
        keys = [k for k in COMPONENTS if k in results]
        x = range(len(keys))
        ax.bar([i - 0.2 for i in x], [results[k]["median_ms"] for k in keys], 0.4, label="median")
        ax.bar([i + 0.2 for i in x], [results[k]["p90_ms"] for k in keys], 0.4, label="p90")
        ax.set_xticks(list(x), [COMPONENTS[k] for k in keys], rotation=30, ha="right", fontsize=8)
        ax.set_ylabel("ms (frames it ran in)")
        ax.set_title(f"objmap per component; total a frame median {results['total']['median_ms']:.0f} ms")
        ax.legend()

    return plot_writer(draw, (8, 3.5))


def main(argv: list[str] | None = None) -> int:
    """The command line (module docstring); 2 with one line on stderr for a bad argument or a failed run."""
    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__)
        return 0
    allowed = {"quick": "", "out": "", "frames": "", "threads": "", "device": "", "data": "", "profile": ""}
    try:
        args = parse_args(argv, allowed, _USAGE)
    except ValueError as e:
        return fail(PROG, str(e))
    try:
        quick = parse_bool(args.get("quick", "false"), "quick")
    except ValueError as e:
        return fail(PROG, str(e))
    frames = args.get("frames", "20" if quick else "all")
    if frames != "all" and not (frames.isdigit() and int(frames) >= 2):
        return fail(PROG, f"frames: expected an integer >= 2 or all, got {frames!r}")
    threads = args.get("threads", "auto")
    if threads != "auto" and not (threads.isdigit() and int(threads) >= 1):
        return fail(PROG, f"threads: expected auto or an integer >= 1, got {threads!r}")
    data = args.get("data", "demo")
    if data != "demo" and not Path(data).is_dir():
        return fail(PROG, f"data: expected demo or a folder in the TUM layout, got {data!r} (no such folder)")
    out = Path(args.get("out") or default_out("timing"))
    infer = _ROOT / "infer.py"
    if not infer.is_file():
        return fail(PROG, f"{infer}: not found; run the benchmark from a checkout of objmap (pip install -e .)")
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        cmd = [
            sys.executable, str(infer), f"hydra.run.dir={run_dir}", f"threads={threads}",
            "output.summary=false", "output.tensorboard=false",
        ]  # fmt: skip
        if frames != "all":
            cmd.append(f"data.stop={frames}")
        if data != "demo":
            cmd += [f"data.root={Path(data).resolve()}", "segmentation=gt"]
        if "device" in args:
            cmd.append(f"mapper.device={args['device']}")
        if "profile" in args:
            cmd.append(f"profile={args['profile']}")
        p = subprocess.run(cmd, cwd=_ROOT, capture_output=True, text=True, env=dict(os.environ))
        if p.returncode == USER_ERROR_EXIT:  # infer.py's own one line: a bad input
            tail = (p.stderr.strip().splitlines() or ["(no output)"])[-1]
            return fail(PROG, f"infer.py {' '.join(cmd[2:])}: {tail}")
        if p.returncode != 0:  # a bug: its traceback as it came
            print(p.stderr, file=sys.stderr, end="")
            return p.returncode
        timing = json.loads((run_dir / "timing.json").read_text())
    try:
        results = summarise(timing)
    except ValueError as e:
        return fail(PROG, str(e))
    runtime = timing.get("runtime", {})
    results["runtime"] = runtime
    n_frames = len(timing.get("per_frame", []))
    table = _table(results, n_frames, runtime)
    command = " ".join(["python -m", PROG, *argv])
    path = write_results(
        out, "timing", quick, command, {"frames": n_frames}, results, PAPER, table, _plot(results),
        device=runtime.get("device", "cpu"),
    )  # fmt: skip
    print(table)
    print(f"\n{PROG}: {n_frames} frames -> {path.parent}")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(PROG, main))
