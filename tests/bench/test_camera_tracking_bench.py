"""The camera tracking benchmark: both methods follow a known camera motion, a tiny run writes the schema, bad
arguments get one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from objmap.bench.camera_tracking import main, track_objmap, track_rgbd_odometry
from objmap.data.tum import TUMSequence
from objmap.metrics.trajectory import ate
from objmap.world.sequence import demo_preset, write_sequence

SCHEMA = {"benchmark", "quick", "command", "machine", "date", "n", "results", "paper"}


@pytest.fixture(scope="module")
def seq_dir(tmp_path_factory):
    cfg = demo_preset()
    cfg.frames, cfg.seed, cfg.human = 5, 4, False
    return write_sequence(cfg, tmp_path_factory.mktemp("ctseq") / "seq")


def test_both_methods_follow_the_orbiting_camera(seq_dir):
    """Against the ground truth (the camera orbits 0.5 degrees a frame, about 2 cm at 2.6 m): objmap within a
    few millimetres, the odometry within a centimetre; a sign error in the odometry's chaining would double
    its error with every frame."""
    seq = TUMSequence(seq_dir)
    frames = [seq[i] for i in range(len(seq))]
    gt = seq.gt_poses.numpy().astype(np.float64)
    gt = np.linalg.inv(gt[0]) @ gt
    steps = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1).mean()
    assert steps > 0.005
    assert ate(track_objmap(frames), gt, align="first")["rmse"] < 0.3 * steps
    est = track_rgbd_odometry(frames)
    assert ate(est, gt, align="first")["rmse"] < 0.5 * steps
    inverted = np.stack([est[0]] + [np.linalg.inv(est[k]) for k in range(1, len(est))])
    assert ate(inverted, gt, align="first")["rmse"] > steps


def test_a_tiny_run_writes_the_schema(seq_dir, tmp_path):
    out = tmp_path / "out"
    assert main(["seeds=none", f"sequences={seq_dir}", "real=none", f"out={out}"]) == 0
    doc = json.loads((out / "results.json").read_text())
    assert set(doc) == SCHEMA and doc["benchmark"] == "camera_tracking"
    row = doc["results"]["seq"]
    assert set(row) == {"objmap", "rgbd_odometry"}
    for m in row.values():
        assert set(m) == {"ate", "rpe_t", "rpe_r", "frames"} and m["frames"] == 5 and m["ate"] >= 0
    assert doc["results"]["ratio"]["seq"] == pytest.approx(row["rgbd_odometry"]["ate"] / row["objmap"]["ate"])
    assert (out / "plot.png").read_bytes().startswith(b"\x89PNG")


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["seeds=a"], "seeds"),
        (["real=/nonexistent/tum"], "/nonexistent/tum"),
        (["sequences=/nonexistent/seq", "real=none"], "/nonexistent/seq"),
        (["frames=1"], "frames"),
        (["seeds=none", "real=none"], "no sequence"),
    ],
)
def test_bad_arguments_get_one_line(argv, needle, capsys, tmp_path):
    assert main([*argv, f"out={tmp_path}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]
