"""Side by side on the machine at hand: the demo's time per frame under each F0 precision and thread count.

    python bench/bench_precision.py [--frames 8] [--reps 1] [--settings auto,none,bf16] [--threads auto,1]

Runs ``python infer.py`` on the first ``--frames`` frames of the demo sequence once per (autocast, threads)
setting, the settings interleaved round-robin ``--reps`` times so that a change of machine load hits all of
them, and reads each run's ``timing.json``: mean seconds per frame over the frames after the first (the first
frame only starts the objects), and the coarse estimation's share. Prints the machine (CPU model, torch's CPU
capability, whether bf16 is native), a markdown table, which setting ``auto`` chose and the default's time
relative to the best setting's. Run it alone on the machine: other jobs on the same cores distort the
comparison. ``--settings bf16`` on a CPU without native bf16 is slow (about 25x the coarse time of float32 on a
2-core AVX2 EPYC): keep ``--frames`` small there.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from objmap.cli import ArgumentParser, run_main

ROOT = Path(__file__).resolve().parents[1]


def _per_frame(timing: dict) -> tuple[float, float]:
    """Mean seconds per frame (frames after the first) and the coarse share, from a ``timing.json``."""
    frames = sorted(timing["per_frame"], key=lambda f: f["index"])
    frames = frames[1:] or frames
    totals = [f["total"] for f in frames]
    coarse = [f["components"].get("coarse", 0.0) for f in frames]
    return statistics.mean(totals), sum(coarse) / max(sum(totals), 1e-9)


def main(argv: list[str] | None = None) -> int:
    ap = ArgumentParser(prog=Path(__file__).name, description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=8, help="demo frames per run (>= 2)")
    ap.add_argument("--reps", type=int, default=1, help="rounds over the settings")
    ap.add_argument("--settings", default="auto,none,bf16", help="f0_autocast values, comma-separated")
    ap.add_argument("--threads", default="auto,1", help="thread settings (auto or integers), comma-separated")
    args = ap.parse_args(argv)
    if args.frames < 2 or args.reps < 1:
        ap.error("--frames must be >= 2 and --reps >= 1")
    autocasts = [s.strip() for s in args.settings.split(",") if s.strip()]
    threads = [t.strip() for t in args.threads.split(",") if t.strip()]
    for a in autocasts:
        if a not in ("auto", "none", "bf16"):
            ap.error(f"--settings: expected auto, none or bf16, got {a!r}")
    for t in threads:
        if t != "auto" and not (t.isdigit() and int(t) >= 1):
            ap.error(f"--threads: expected auto or an integer >= 1, got {t!r}")

    import torch

    from objmap.runtime import cpu_name, native_bf16, resolve_autocast, resolve_threads

    runs: dict[tuple[str, str], list[tuple[float, float]]] = {(a, t): [] for a in autocasts for t in threads}
    env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.reps):
            for a, t in runs:
                out = Path(tmp) / f"{a}_{t}_{rep}"
                cmd = [
                    sys.executable, str(ROOT / "infer.py"), f"data.stop={args.frames}",
                    f"mapper.estimator.f0_autocast={a}", f"threads={t}", f"hydra.run.dir={out}",
                    "output.summary=false", "output.tensorboard=false",
                ]  # fmt: skip
                p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
                if p.returncode != 0:
                    tail = (p.stderr.strip().splitlines() or ["(no output)"])[-1]
                    raise RuntimeError(f"infer.py with f0_autocast={a} threads={t} failed: {tail}")
                runs[(a, t)].append(_per_frame(json.loads((out / "timing.json").read_text())))
                print(f"  {a:>4} threads={t}: {runs[(a, t)][-1][0]:.2f} s/frame", file=sys.stderr)

    print(
        f"{cpu_name()}; torch {torch.__version__}, CPU capability {torch.backends.cpu.get_cpu_capability()}, "
        f"native bf16: {native_bf16('cpu')}; auto chose f0_autocast={resolve_autocast('auto', 'cpu')}, "
        f"threads={resolve_threads('auto')}; load average now {', '.join(f'{x:.1f}' for x in os.getloadavg())}"
    )
    print(f"demo, {args.frames} frames, mean s/frame over frames 1..{args.frames - 1}, median of {args.reps} run(s)\n")
    print("| f0_autocast | threads | s / frame | coarse share |")
    print("|---|---|---:|---:|")
    med = {k: (statistics.median(x[0] for x in v), statistics.median(x[1] for x in v)) for k, v in runs.items()}
    for (a, t), (s, share) in med.items():
        print(f"| {a} | {t} | {s:.2f} | {100 * share:.0f}% |")
    best = min(med, key=lambda k: med[k][0])
    default = ("auto", "auto")
    if default in med:
        ratio = med[default][0] / med[best][0]
        print(f"\ndefault (auto, auto): {med[default][0]:.2f} s/frame, {ratio:.2f}x the best ({best[0]}, {best[1]})")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(Path(__file__).name, main))
