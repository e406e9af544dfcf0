"""``python -m objmap.eval.mapper``: the per-chair targets, the command line, and a run end to end."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from objmap.eval.mapper import chair_rows, main, parse_seeds, sequence_targets
from objmap.networks.io import default_weights


def test_parse_seeds():
    assert parse_seeds("0-9") == list(range(10))
    assert parse_seeds("0,3,5") == [0, 3, 5]
    assert parse_seeds("0-2,7") == [0, 1, 2, 7]
    for bad in ("", "a", "1-b", ","):
        with pytest.raises(ValueError, match="seeds="):
            parse_seeds(bad)


def _chair(moving, ate, jitter, comp=0.02, tsdf=0.03, mapped=True, dup=0):
    return {"moving": moving, "mapped": mapped, "duplicates": dup, "ATE_cm": ate, "jitter_cm": jitter,
            "completeness_completed": comp, "completeness_tsdf": tsdf}  # fmt: skip


def test_targets():
    chairs = {"1": _chair(True, 2.9, 3.0), "2": _chair(False, 2.0, 1.0), "3": _chair(False, 1.0, 0.2)}
    assert all(sequence_targets(chairs, 3).values())  # the bounds are inclusive
    assert not sequence_targets(chairs, 4)["mapped_once"]  # an extra object: a duplicate somewhere
    worse = dict(chairs, **{"2": _chair(False, 2.01, 1.0)})
    t = sequence_targets(worse, 3)
    assert not t["static_ate"] and t["static_jitter"] and t["moving_ate"]
    nan = dict(chairs, **{"3": _chair(False, math.nan, math.nan)})  # never tracked: meets nothing
    t = sequence_targets(nan, 3)
    assert not t["static_ate"] and not t["static_jitter"]
    lost = dict(chairs, **{"1": _chair(True, math.nan, math.nan, comp=math.nan, tsdf=math.nan, mapped=False)})
    t = sequence_targets(lost, 2)
    assert not t["mapped_once"] and not t["moving_ate"] and not t["completion_beats_tsdf"]
    dup = dict(chairs, **{"3": _chair(False, 1.0, 0.2, dup=1)})
    assert not sequence_targets(dup, 3)["mapped_once"]
    tie = dict(chairs, **{"2": _chair(False, 1.0, 0.2, comp=0.03, tsdf=0.03)})
    assert not sequence_targets(tie, 3)["completion_beats_tsdf"]
    static_only = {"2": _chair(False, 1.0, 0.5)}
    assert sequence_targets(static_only, 1)["moving_ate"]  # no moving chair: nothing fails it
    unknown = dict(chairs, **{"1": _chair(None, math.nan, math.nan, mapped=False)})  # motion unknown, unmapped
    t = sequence_targets(unknown, 2)
    assert not t["static_ate"] and not t["static_jitter"] and not t["moving_ate"]


def test_chair_rows_read_a_metrics_file():
    metrics = {"objects": {"4": {"mapped_id": 2, "duplicates": 1, "moving": False, "ATE": 0.0123, "RPE_t": 0.004,
                                 "n": 17, "shape": {"completed": {"completeness": 0.02, "iou": 0.3},
                                                    "tsdf": {"completeness": 0.05, "iou": 0.2}}},
                           "5": {"mapped_id": None, "duplicates": 0, "moving": True},
                           "6": {"mapped_id": 3, "duplicates": 0, "moving": False, "ATE": 0.0, "RPE_t": None, "n": 1,
                                 "shape": {"completed": {"completeness": 0.08, "iou": 0.04},
                                           "tsdf": {"completeness": None, "iou": 0.0, "empty": True}}}}}  # fmt: skip
    rows = chair_rows(metrics)
    # an empty TSDF mesh (completeness null) and a chair tracked in one frame (no jitter): NaN, not an error
    assert math.isnan(rows["6"]["completeness_tsdf"]) and math.isnan(rows["6"]["jitter_cm"])
    assert rows["6"]["completeness_completed"] == 0.08 and rows["6"]["iou_tsdf"] == 0.0
    assert rows["4"]["ATE_cm"] == pytest.approx(1.23) and rows["4"]["jitter_cm"] == pytest.approx(0.4)
    assert rows["4"]["mapped"] and rows["4"]["duplicates"] == 1 and rows["4"]["completeness_tsdf"] == 0.05
    assert not rows["5"]["mapped"] and math.isnan(rows["5"]["ATE_cm"]) and math.isnan(rows["5"]["iou_completed"])


@pytest.mark.parametrize(
    "arg, message",
    [("seeds=x", "seeds="), ("roots=/nowhere/at/all", "not a folder"), ("preset=nope", "unknown preset"),
     ("speed=2", "unknown key"), ("stop=1", "stop="),
     ("mapper.motion_solve_weight_rotation=-1", "mapper.motion_solve_weight_rotation: expected a number in [0, 1]"),
     ("mapper.no_such_setting=1", "no_such_setting"), ("profile=nope", "profile/nope")],
)  # fmt: skip
def test_bad_arguments_are_one_line(tmp_path, arg, message):
    r = subprocess.run(
        [sys.executable, "-m", "objmap.eval.mapper", arg, f"out={tmp_path / 'o'}"], capture_output=True, text=True
    )
    assert r.returncode == 2 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "o" / "results.json").exists()


def test_a_failed_sequence_is_listed_and_the_exit_status_says_so(tmp_path):
    """A folder that is not a sequence: infer.py fails on it; its row names the error, both tables are still
    written, and the command exits non-zero (a script does not take a partial evaluation for a whole one)."""
    (tmp_path / "notaseq").mkdir()
    r = subprocess.run(
        [sys.executable, "-m", "objmap.eval.mapper", f"roots={tmp_path / 'notaseq'}", f"out={tmp_path / 'o'}"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("objmap.eval.mapper: error: 1 of 1 sequences failed")
    (row,) = json.loads((tmp_path / "o" / "results.json").read_text())["sequences"]
    assert "notaseq/rgb.txt: not found" in row["error"] and not any(row["targets"].values())
    assert "failed" in (tmp_path / "o" / "results.md").read_text()
    assert "Traceback" not in r.stderr


@pytest.mark.skipif(
    not all(default_weights(n).is_file() for n in ("nocs", "deepsdf", "completion")), reason="shipped weights"
)
def test_end_to_end_on_a_short_sequence(sequence, tmp_path):
    """Maps the 5-frame demo with infer.py; the rows are the run's metrics.json, the targets follow from them,
    and a second call with ``resume=true`` maps nothing again and gives the same result."""
    out = tmp_path / "eval"
    assert main([f"roots={sequence}", f"out={out}", "threads=1", "stop=3"]) == 0
    result = json.loads((out / "results.json").read_text())
    (row,) = result["sequences"]
    metrics = json.loads((out / sequence.name / "metrics.json").read_text())
    assert row["n_gt"] == metrics["n_gt"] == 3 and row["n_mapped"] == metrics["n_mapped"]
    for oid, e in metrics["objects"].items():
        c = row["chairs"][oid]
        assert c["mapped"] == (e["mapped_id"] is not None)
        if c["mapped"]:
            assert c["ATE_cm"] == pytest.approx(100 * e["ATE"]) and c["jitter_cm"] == pytest.approx(100 * e["RPE_t"])
    assert row["targets"] == sequence_targets(row["chairs"], row["n_mapped"])
    assert result["targets_met"] == {k: int(v) for k, v in row["targets"].items()}
    assert "| target |" in (out / "results.md").read_text()
    stamp = (out / sequence.name / "metrics.json").stat().st_mtime_ns
    assert main([f"roots={sequence}", f"out={out}", "resume=true"]) == 0
    assert (out / sequence.name / "metrics.json").stat().st_mtime_ns == stamp
    assert json.loads((out / "results.json").read_text())["sequences"][0]["chairs"] == row["chairs"]  # NaN: null
