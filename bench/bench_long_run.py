"""A long run: the 600-frame ``long`` sequence mapped end to end, with its memory and its duplicates.

    python bench/bench_long_run.py [--frames 600] [--out DIR] [--threads auto]

Builds the ``long`` preset of the synthetic world once (three chairs, one moving; a person crossing again and
again; the camera panning so that the chairs leave the view and come back three times; ~11 minutes to render
on 2 cores) into ``$OBJMAP_CACHE/sequences/long_seed0``, maps it with ``python infer.py`` and reads the run's
``metrics.json`` and ``timing.json``. Prints, and writes to ``<out>/long_run.json``: the objects mapped against
the chairs in the scene, each chair's mapped id, duplicates and ATE, the camera ATE, the time per frame, and
the resident memory (RSS) per frame — at the first frame, after the warm-up (frame 100), at the end, its peak,
its maximum in each quarter of the run, and its growth over the second half of the run (MiB per 100 frames, a
least-squares slope; flat is about 0, but the RSS saw-tooths by 50-100 MiB, so the quarters' maxima are the
steadier view).
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np

from objmap.cli import ArgumentParser, run_main

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = ArgumentParser(prog=Path(__file__).name, description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=600, help="frames of the long sequence to map (<= 600)")
    ap.add_argument("--out", type=Path, default=ROOT / "outputs" / "bench" / "long_run", help="run folder")
    ap.add_argument("--threads", default="auto", help="threads of the mapping run (auto or an integer)")
    args = ap.parse_args(argv)
    if not 2 <= args.frames <= 600:
        ap.error(f"--frames: expected 2..600, got {args.frames}")
    cache = Path(os.environ.get("OBJMAP_CACHE", ROOT / ".cache" / "objmap")) / "sequences"
    cmd = [
        sys.executable, str(ROOT / "infer.py"), "data.demo.preset=long", f"data.demo.cache={cache}",
        f"data.stop={args.frames}", f"threads={args.threads}", f"hydra.run.dir={args.out}", "output.summary=false",
    ]  # fmt: skip
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if p.returncode != 0:
        tail = (p.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"infer.py failed: {tail}")
    metrics = json.loads((args.out / "metrics.json").read_text())
    timing = json.loads((args.out / "timing.json").read_text())
    rss = np.asarray(timing["runtime"]["rss_mb"], dtype=float)
    half = np.arange(len(rss) // 2, len(rss))
    slope = float(np.polyfit(half, rss[half], 1)[0]) * 100 if len(half) >= 2 else float("nan")
    chairs = {
        oid: {"mapped_id": e["mapped_id"], "duplicates": e["duplicates"], "ate_cm": 100 * e.get("ATE", float("nan"))}
        for oid, e in (metrics.get("objects") or {}).items()
    }
    totals = [f["total"] for f in timing["per_frame"]]
    result = {
        "frames": len(rss),
        "n_mapped": metrics.get("n_mapped"),
        "n_chairs": metrics.get("n_gt"),
        "chairs": chairs,
        "camera_ate_cm": 100 * metrics["camera"]["ATE"],
        "s_per_frame": statistics.mean(totals),
        "rss_mb": {
            "first": float(rss[0]),
            "frame_100": float(rss[min(100, len(rss) - 1)]),
            "last": float(rss[-1]),
            "peak": float(timing["runtime"]["peak_rss_mb"]),
            "growth_per_100_frames_second_half": slope,
            # the RSS saw-tooths by 50-100 MB as meshes and solves come and go: its maximum per quarter of the
            # run is the robust view of growth (flat: the last quarter's maximum near the second's)
            "max_per_quarter": [float(q.max()) for q in np.array_split(rss, 4)],
        },
        "runtime": {k: v for k, v in timing["runtime"].items() if k != "rss_mb"},
    }
    (args.out / "long_run.json").write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(run_main(Path(__file__).name, main))
