"""The timing benchmark: its statistics against numpy, the results files, and a run on a tiny sequence."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from objmap.bench.results import write_results
from objmap.bench.timing import COMPONENTS, summarise

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
from test_bad_inputs import build_sequence  # noqa: E402

SCHEMA = {"benchmark", "quick", "command", "machine", "date", "n", "results", "paper"}


def _timing(rng, n=12):
    frames = []
    for i in range(n):
        comp = {"camera_tracking": float(rng.uniform(0.1, 0.3)), "coarse": float(rng.uniform(0.2, 2.0))}
        if i % 3 == 0:
            comp["meshing"] = float(rng.uniform(0.3, 0.4))
        frames.append({"index": i, "total": sum(comp.values()) + 0.01, "components": comp})
    rng.shuffle(frames)  # timing.json's order is not relied on
    return {"per_frame": frames}


def test_summary_against_numpy():
    t = _timing(np.random.default_rng(0))
    out = summarise(t)
    frames = sorted(t["per_frame"], key=lambda f: f["index"])
    for key in ("camera_tracking", "coarse", "meshing"):
        ms = [1e3 * f["components"][key] for f in frames if key in f["components"]]
        assert out[key]["median_ms"] == pytest.approx(np.median(ms))
        assert out[key]["p90_ms"] == pytest.approx(np.percentile(ms, 90))
        assert out[key]["frames"] == len(ms)
    assert out["meshing"]["frames"] == 4 and "dense" not in out  # only what ran, over the frames it ran in
    totals = [1e3 * f["total"] for f in frames[1:]]  # the first frame only starts the objects
    assert out["total"]["mean_ms"] == pytest.approx(np.mean(totals))
    assert out["total"]["p90_ms"] == pytest.approx(np.percentile(totals, 90)) and out["total"]["frames"] == 11


def test_no_frames_is_an_error():
    with pytest.raises(ValueError, match="no frames"):
        summarise({"per_frame": []})


def test_results_files_follow_the_schema(tmp_path):
    def plot(path):
        path.write_bytes(b"\x89PNG\r\n\x1a\n")

    path = write_results(tmp_path / "o", "timing", True, "cmd", {"frames": 2}, {"x": float("nan")}, {}, "| t |", plot)
    doc = json.loads(path.read_text())
    assert set(doc) == SCHEMA and doc["results"] == {"x": None}  # never a NaN in a results file
    assert (tmp_path / "o/results.md").read_text() == "| t |\n"
    assert (tmp_path / "o/plot.png").read_bytes().startswith(b"\x89PNG")
    assert not list((tmp_path / "o").glob("*.tmp*"))


def test_runs_on_a_tiny_sequence(tmp_path):
    seq = build_sequence(tmp_path / "seq", n=3)
    out = tmp_path / "bench"
    cmd = [sys.executable, "-m", "objmap.bench.timing", f"data={seq}", "frames=3", f"out={out}", "threads=1"]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads((out / "results.json").read_text())
    assert set(doc) == SCHEMA and doc["benchmark"] == "timing" and doc["n"] == {"frames": 3}
    res = doc["results"]
    assert res["total"]["frames"] == 2 and res["camera_tracking"]["frames"] == 3
    for key in COMPONENTS:
        if key in res:
            assert 0 <= res[key]["median_ms"] <= res[key]["p90_ms"]
    assert res["total"]["median_ms"] >= res["camera_tracking"]["median_ms"]
    assert "paper" in doc and doc["paper"]["total_s"] == 1.337
    assert (out / "plot.png").read_bytes().startswith(b"\x89PNG")
    assert "camera tracking" in (out / "results.md").read_text()


def test_an_unknown_profile_is_infer_pys_one_line(tmp_path):
    seq = build_sequence(tmp_path / "seq", n=2)
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "objmap.bench.timing", f"data={seq}", "frames=2", f"out={out}", "profile=nope"]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(err) == 1 and "profile/nope" in err[0] and "Traceback" not in r.stderr, r.stderr
    assert not (out / "results.json").exists()
