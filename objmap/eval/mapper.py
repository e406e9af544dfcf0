r"""The mapper on whole sequences, judged chair by chair: ``python -m objmap.eval.mapper``.

Usage::

    python -m objmap.eval.mapper [preset=cluttered] [seeds=0-9] [roots=DIR[,DIR...]] [out=DIR] [threads=1]
                                 [stop=N] [resume=true] [profile=NAME] [mapper.KEY=VALUE ...]

Maps each sequence with ``python infer.py`` (one process per sequence, so one failure loses only its own row):
the synthetic ``preset`` for every seed of ``seeds`` (``0-9``, ``0,3,5``; built once into
``$OBJMAP_CACHE/sequences/<preset>_seed<k>`` by ``infer.py``), or the TUM-layout folders of ``roots`` (with
``objects/`` ground truth). ``resume=true`` keeps the runs already finished in ``out`` (their ``metrics.json``) and
maps only the others, so an interrupted evaluation goes on where it stopped. ``stop=N`` maps the first N frames;
``mapper.KEY=VALUE``, ``profile=NAME`` (``conf/profile/``: ``e2e64_replay``, the default; ``clean64``; ``e2e64``;
``proc32``; ``real64``) and ``segmentation=...`` are passed to ``infer.py``. Reads each run's ``metrics.json`` and
``timing.json`` and reports, per sequence and per ground-truth chair:

- ``mapped`` (a map object follows it) and ``duplicates`` (other map objects following it);
- ``ATE_cm`` (the paper's object ATE, first-frame aligned, :func:`~objmap.metrics.trajectory.object_metrics`) and
  ``jitter_cm``, the frame-to-frame error: RPE_t at a gap of one frame (for a static chair, how far its
  estimated pose moves from one frame to the next);
- the completed mesh's and the TSDF mesh's ``completeness`` (ground truth to reconstruction, the mean distance
  of 100k ground-truth surface samples to the mesh, in the ground truth's canonical frame: unit diagonal) and
  IoU.

and the targets of issue 12 per sequence: ``mapped_once`` (every chair mapped, no duplicates, no more map
objects than chairs), ``static_ate`` (every static chair's ATE <= 2 cm), ``static_jitter`` (their jitter <= 1
cm), ``moving_ate`` (every moving chair's ATE <= 3 cm), ``completion_beats_tsdf`` (every mapped chair's
completed mesh more complete than its TSDF mesh). Writes ``<out>/results.json`` (everything) and
``<out>/results.md`` (the table), and prints the table. A sequence whose run failed is listed with its error and
fails every target, and the command then exits non-zero (after writing both); a bad ``mapper.*`` setting is
named before any sequence is mapped.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Any

from objmap.cli import fail, run_main

PROG = "objmap.eval.mapper"
ROOT = Path(__file__).resolve().parents[2]
_USAGE = (
    "usage: python -m objmap.eval.mapper [preset=cluttered] [seeds=0-9] [roots=DIR[,DIR...]] [out=DIR] "
    "[threads=1] [stop=N] [resume=true] [profile=NAME] [mapper.KEY=VALUE ...] [segmentation=...]"
)
TARGETS = {
    "mapped_once": "every chair mapped once (no duplicates, no extra objects)",
    "static_ate": "static chairs' ATE <= 2 cm",
    "static_jitter": "static chairs' frame-to-frame jitter (RPE_t, gap 1) <= 1 cm",
    "moving_ate": "moving chairs' ATE <= 3 cm",
    "completion_beats_tsdf": "completed mesh more complete than the TSDF mesh, every chair",
}
STATIC_ATE_CM, STATIC_JITTER_CM, MOVING_ATE_CM = 2.0, 1.0, 3.0


def parse_seeds(text: str) -> list[int]:
    """``"0-9"`` -> 0..9, ``"0,3,5"`` -> [0, 3, 5] (ranges and lists may mix: ``"0-2,7"``)."""
    seeds: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        try:
            if "-" in part[1:]:
                lo, hi = part.split("-", 1) if not part.startswith("-") else (part, part)
                seeds.extend(range(int(lo), int(hi) + 1))
            elif part:
                seeds.append(int(part))
        except ValueError:
            raise ValueError(f"seeds={text!r}: expected integers and ranges, e.g. 0-9 or 0,3,5") from None
    if not seeds:
        raise ValueError(f"seeds={text!r}: expected at least one seed, e.g. 0-9")
    return seeds


def _num(x: Any) -> float:
    """A metric as a float; missing (``None``: JSON's null, e.g. the completeness of an empty mesh) is NaN."""
    return float(x) if x is not None else float("nan")


def _cm(x: Any) -> float:
    return 100.0 * _num(x) if math.isfinite(_num(x)) else float("nan")


def chair_rows(metrics: dict) -> dict[str, dict]:
    """Per ground-truth chair of a run's ``metrics.json``: mapped, duplicates, moving, ATE and jitter (cm),
    the completed and TSDF meshes' completeness (canonical units) and IoU."""
    rows = {}
    for oid, e in (metrics.get("objects") or {}).items():
        shape = e.get("shape") or {}
        comp, tsdf = shape.get("completed") or {}, shape.get("tsdf") or {}
        rows[oid] = {
            "mapped": e.get("mapped_id") is not None,
            "mapped_id": e.get("mapped_id"),
            "duplicates": int(e.get("duplicates", 0)),
            "moving": e.get("moving"),
            "ATE_cm": _cm(e.get("ATE")),
            "jitter_cm": _cm(e.get("RPE_t")),
            "frames_tracked": e.get("n"),
            "completeness_completed": _num(comp.get("completeness")),
            "completeness_tsdf": _num(tsdf.get("completeness")),
            "iou_completed": _num(comp.get("iou")),
            "iou_tsdf": _num(tsdf.get("iou")),
        }
    return rows


def sequence_targets(chairs: dict[str, dict], n_mapped: int | None) -> dict[str, bool]:
    """The issue's targets for one sequence from its :func:`chair_rows` (a NaN never meets a target; a chair
    whose motion is unknown — ``moving`` null — counts as static and as moving, so it fails both when unmapped)."""
    static = [c for c in chairs.values() if c["moving"] is not True]
    moving = [c for c in chairs.values() if c["moving"] is not False]
    le = lambda x, bound: math.isfinite(x) and x <= bound  # noqa: E731
    return {
        "mapped_once": bool(chairs)
        and all(c["mapped"] and c["duplicates"] == 0 for c in chairs.values())
        and n_mapped == len(chairs),
        "static_ate": all(le(c["ATE_cm"], STATIC_ATE_CM) for c in static),
        "static_jitter": all(le(c["jitter_cm"], STATIC_JITTER_CM) for c in static),
        "moving_ate": all(le(c["ATE_cm"], MOVING_ATE_CM) for c in moving),
        "completion_beats_tsdf": bool(chairs)
        and all(
            c["mapped"]
            and c["completeness_completed"] < c["completeness_tsdf"]
            or (math.isfinite(c["completeness_completed"]) and not math.isfinite(c["completeness_tsdf"]))
            for c in chairs.values()
        ),
    }


def evaluate_run(run_dir: Path) -> dict:
    """The row of one finished ``infer.py`` run folder (its ``metrics.json`` and ``timing.json``)."""
    metrics = json.loads((run_dir / "metrics.json").read_text())
    if "objects" not in metrics:
        raise ValueError(f"{run_dir / 'metrics.json'}: no object ground truth (expected a sequence with objects/)")
    timing_path = run_dir / "timing.json"
    s_per_frame = float("nan")
    if timing_path.is_file():
        frames = json.loads(timing_path.read_text()).get("per_frame") or []
        if frames:
            s_per_frame = sum(f["total"] for f in frames) / len(frames)
    chairs = chair_rows(metrics)
    return {
        "camera_ate_cm": _cm((metrics.get("camera") or {}).get("ATE")),
        "n_gt": metrics.get("n_gt"),
        "n_mapped": metrics.get("n_mapped"),
        "s_per_frame": s_per_frame,
        "chairs": chairs,
        "targets": sequence_targets(chairs, metrics.get("n_mapped")),
    }


def _infer(run_dir: Path, source: list[str], threads: str, passthrough: list[str]) -> None:
    infer = ROOT / "infer.py"
    if not infer.is_file():
        raise FileNotFoundError(f"{infer}: not found (objmap.eval.mapper runs the repository's infer.py)")
    cmd = [sys.executable, str(infer), *source, f"threads={threads}", f"hydra.run.dir={run_dir}",
           "output.summary=false", *passthrough]  # fmt: skip
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if p.returncode != 0:
        tail = (p.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"infer.py failed: {tail}")


def _null_nan(x: Any) -> Any:
    """The result with every NaN as ``None`` (``null``: strict JSON has no NaN)."""
    if isinstance(x, dict):
        return {k: _null_nan(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_null_nan(v) for v in x]
    return None if isinstance(x, float) and math.isnan(x) else x


def markdown(rows: list[dict]) -> str:
    """The per-chair table of every sequence, then the targets met."""
    head = (
        "| sequence | chair | moving | mapped | dup. | ATE cm | jitter cm | compl. completed | compl. TSDF "
        "| IoU completed | IoU TSDF |\n|---|---:|:---:|:---:|---:|---:|---:|---:|---:|---:|---:|\n"
    )
    lines = []
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['sequence']} | failed: {r['error']} |||||||||\n")
            continue
        for oid, c in r["chairs"].items():
            lines.append(
                f"| {r['sequence']} | {oid} | {'yes' if c['moving'] else 'no'} | {'yes' if c['mapped'] else 'NO'} "
                f"| {c['duplicates']} | {c['ATE_cm']:.2f} | {c['jitter_cm']:.2f} | {c['completeness_completed']:.4f} "
                f"| {c['completeness_tsdf']:.4f} | {c['iou_completed']:.3f} | {c['iou_tsdf']:.3f} |\n"
            )
    met = "\n| target | sequences meeting it |\n|---|---:|\n"
    for key, text in TARGETS.items():
        n = sum(bool(r.get("targets", {}).get(key)) for r in rows)
        met += f"| {text} | {n} / {len(rows)} |\n"
    return head + "".join(lines) + met


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if any(a in ("-h", "--help", "help") for a in argv):
        print(_USAGE)
        print(__doc__)
        return 0
    args: dict[str, str] = {}
    passthrough: list[str] = []
    for a in argv:
        if "=" not in a:
            return fail(PROG, f"argument {a!r}: expected key=value; {_USAGE}")
        k, v = a.split("=", 1)
        if k.startswith(("mapper.", "segmentation")) or k == "profile":
            passthrough.append(a)
        else:
            args[k] = v
    allowed = {"preset", "seeds", "roots", "out", "threads", "stop", "resume"}
    bad = sorted(set(args) - allowed)
    if bad:
        return fail(
            PROG,
            f"unknown key(s) {', '.join(bad)}; valid keys: {', '.join(sorted(allowed))}, profile, mapper.*; {_USAGE}",
        )
    from objmap.world.presets import PRESETS

    preset = args.get("preset", "cluttered")
    if preset not in PRESETS:
        return fail(PROG, f"preset={preset!r}: unknown preset; expected one of {sorted(PRESETS)}")
    try:
        seeds = parse_seeds(args.get("seeds", "0-9"))
    except ValueError as e:
        return fail(PROG, e)
    if "stop" in args:
        if not args["stop"].isdigit() or int(args["stop"]) < 2:
            return fail(PROG, f"stop={args['stop']!r}: expected an integer >= 2 (frames to map)")
        passthrough.append(f"data.stop={int(args['stop'])}")
    jobs: list[tuple[str, list[str]]] = []
    if "roots" in args:
        for r in [r for r in args["roots"].split(",") if r]:
            if not Path(r).is_dir():
                return fail(PROG, f"roots: {r} is not a folder (expected a TUM-layout sequence with objects/)")
            jobs.append((Path(r).name, [f"data.root={os.path.abspath(r)}"]))
    else:
        cache = Path(os.environ.get("OBJMAP_CACHE", ROOT / ".cache" / "objmap")) / "sequences"
        jobs = [
            (f"{preset}_seed{s}", [f"data.demo.preset={preset}", f"data.demo.seed={s}", f"data.demo.cache={cache}"])
            for s in seeds
        ]
    if passthrough:  # a bad setting is named once, before any sequence is mapped
        from objmap.pipeline.run import mapper_settings_error

        if (err := mapper_settings_error(passthrough)) is not None:
            return fail(PROG, err)
    resume = args.get("resume", "false").lower() in ("true", "1", "yes")
    stamp = datetime.now().strftime("%Y-%m-%d_%H-%M-%S")
    out = Path(args.get("out", ROOT / "outputs" / "eval" / f"mapper_{stamp}")).resolve()
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    t0 = time.perf_counter()
    for name, source in jobs:
        run_dir = out / name
        row: dict[str, Any] = {"sequence": name}
        try:
            if not (resume and (run_dir / "metrics.json").is_file()):
                _infer(run_dir, source, args.get("threads", "auto"), passthrough)
            row.update(evaluate_run(run_dir))
        except (RuntimeError, ValueError, OSError) as e:
            row.update({"error": str(e), "targets": dict.fromkeys(TARGETS, False)})
        rows.append(row)
        said = ", ".join(f"{k} {'yes' if v else 'no'}" for k, v in (row.get("targets") or {}).items())
        print(f"{name}: " + ("failed: " + row["error"] if "error" in row else said), file=sys.stderr)
    met = {k: sum(bool(r["targets"][k]) for r in rows) for k in TARGETS}
    result = {
        "preset": None if "roots" in args else preset,
        "sequences": rows,
        "targets_met": met,
        "n_sequences": len(rows),
        "seconds": time.perf_counter() - t0,
        "passthrough": passthrough,
    }
    (out / "results.json").write_text(json.dumps(_null_nan(result), indent=1, allow_nan=False) + "\n")
    table = markdown(rows)
    (out / "results.md").write_text(table)
    print(table)
    print(f"wrote {out / 'results.json'}")
    failed = [r["sequence"] for r in rows if "error" in r]
    if failed:  # the table is written, but a script must not take a partial evaluation for a complete one
        said = f"{len(failed)} of {len(rows)} sequences failed ({', '.join(failed)}); see {out / 'results.md'}"
        return fail(PROG, said)
    return 0


if __name__ == "__main__":
    sys.exit(run_main(PROG, main))
