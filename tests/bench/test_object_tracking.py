"""The object tracking benchmark: missing frames, the Open3D baselines' chaining against the ground truth, a tiny
run of every method, and its ATE / RPE against evo on the trajectories it writes."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from objmap.bench.object_tracking import METHODS, ground_truth, hold_last, main, score, track_open3d
from objmap.data.tum import TUMSequence, read_tum_trajectory
from objmap.geometry.lie import se3_exp
from objmap.world.sequence import tracking_preset, write_sequence

SCHEMA = {"benchmark", "quick", "command", "machine", "date", "n", "results", "paper"}
FRAMES = 8


def _traj(n, seed=0):
    rng = np.random.default_rng(seed)
    xi = torch.as_tensor(rng.normal(0, [0.3, 0.3, 0.3, 0.5, 0.5, 0.5], (n, 6)))
    return se3_exp(xi).numpy()


def test_a_lost_tracker_holds_its_last_pose_and_fails_beyond_a_tenth():
    gt = _traj(20)
    est = gt.copy()
    est[5:8] = np.nan  # 3 of 20 frames lost: held at frame 4's pose
    filled, missing = hold_last(est)
    assert missing == 3 and np.allclose(filled[5:8], gt[4])
    row = score(est, gt)
    assert row["failed"] and row["missing"] == 3 and row["ate"] > 0
    est = gt.copy()
    est[7] = np.nan  # 1 of 20: not a failure
    row = score(est, gt)
    assert not row["failed"] and row["missing"] == 1
    assert score(gt, gt)["ate"] < 1e-9 and score(gt, gt)["r_err"] < 1e-5


@pytest.fixture(scope="module")
def seq_dir(tmp_path_factory):
    """A short tracking-preset sequence (the chair moving 4 cm and 6 degrees a frame)."""
    cfg = tracking_preset()
    cfg.frames, cfg.seed = FRAMES, 3
    return write_sequence(cfg, tmp_path_factory.mktemp("otseq") / "seq")


def test_icp_follows_the_chair_and_a_reversed_chain_would_not(seq_dir):
    """Point-to-plane ICP frame to frame at gap 1 keeps the chair within a few cm (its steps are 4 cm): the
    relative motions are chained in the right order and direction (the inverse chain is off by far more)."""
    seq = TUMSequence(seq_dir)
    frames = np.arange(FRAMES)
    G, cams = ground_truth(seq, 1, frames)
    est = track_open3d("icp_point_to_plane", seq, 1, frames, cams)
    row = score(est, G)
    steps = np.linalg.norm(np.diff(G[:, :3, 3], axis=0), axis=1)
    assert row["t_err"] < 0.5 * steps.mean() and not row["failed"]
    # the same motions chained inverted (x_a = T x_b): far off the ground truth
    rel = [np.linalg.inv(est[k]) @ est[k + 1] for k in range(FRAMES - 1)]
    bad = [est[0]]
    for R in rel:
        bad.append(bad[-1] @ np.linalg.inv(R))
    assert score(np.stack(bad), G)["t_err"] > 2 * row["t_err"]


@pytest.fixture(scope="module")
def run(seq_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("otrun") / "out"
    argv = [f"sequences={seq_dir}", f"out={out}", "gaps=1,2", "threads=1"]
    assert main(argv) == 0
    return out


def test_a_tiny_run_scores_every_method_at_every_gap(run):
    doc = json.loads((run / "results.json").read_text())
    assert set(doc) == SCHEMA and doc["benchmark"] == "object_tracking" and doc["n"]["sequences"] == 1
    for g in (1, 2):
        cell = doc["results"][f"gap_{g}"]
        assert set(cell) == set(METHODS)
        for m in cell.values():
            assert set(m) == {"ate", "rpe_t", "rpe_r", "r_err", "t_err", "n_sequences", "failures"}
            assert m["n_sequences"] == 1 and m["failures"] in (0, 1)
    assert (run / "plot.png").read_bytes().startswith(b"\x89PNG")
    assert "gap_4" in doc["paper"] and doc["paper"]["gap_1"]["ours"]["ate"] == pytest.approx(0.030)


def test_ate_and_rpe_agree_with_evo_on_the_written_trajectories(run):
    """evo's APE (SE(3)-aligned) and RPE (delta 1 frame) of each written trajectory, after the paper's first-frame
    alignment into the ground truth's canonical frame, are the benchmark's ATE and RPE_t."""
    pytest.importorskip("evo")
    from evo.core import metrics
    from evo.core.trajectory import PoseTrajectory3D

    doc = json.loads((run / "results.json").read_text())
    checked = 0
    for row in doc["results"]["per_sequence"]:
        if row.get("missing") != 0:
            continue  # held poses are not in the file
        folder = run / "trajectories" / row["sequence"] / str(row["object"])
        te, E = read_tum_trajectory(folder / f"{row['method']}_gap{row['gap']}.txt")
        tg, G = read_tum_trajectory(folder / f"gt_gap{row['gap']}.txt")
        assert np.allclose(te, tg)
        est = PoseTrajectory3D(poses_se3=list(E @ (np.linalg.inv(E[0]) @ G[0])), timestamps=te)
        ref = PoseTrajectory3D(poses_se3=list(G), timestamps=tg)
        est.align(ref, correct_scale=False)
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((ref, est))
        assert ape.get_statistic(metrics.StatisticsType.rmse) == pytest.approx(row["ate"], rel=1e-6, abs=1e-9)
        est = PoseTrajectory3D(poses_se3=list(E @ (np.linalg.inv(E[0]) @ G[0])), timestamps=te)
        rpe = metrics.RPE(metrics.PoseRelation.translation_part, delta=1, delta_unit=metrics.Unit.frames)
        rpe.process_data((ref, est))
        assert rpe.get_statistic(metrics.StatisticsType.rmse) == pytest.approx(row["rpe_t"], rel=1e-6, abs=1e-9)
        checked += 1
    assert checked >= 4  # the Open3D baselines and NOCS at least


def test_resume_keeps_the_rows_done(run, seq_dir, capsys):
    rows = json.loads((run / "rows.json").read_text())
    assert main([f"sequences={seq_dir}", f"out={run}", "gaps=1,2", "resume=true", "methods=nocs"]) == 0
    assert json.loads((run / "rows.json").read_text()) == rows  # nothing re-run
    assert "nocs" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["gaps=0"], "gaps"),
        (["methods=icp"], "methods"),
        (["sequences=/nonexistent/seq"], "/nonexistent/seq"),
        (["frames=1"], "frames"),
        (["methods=ours", "mapper.motion_solve_weight=2"], "mapper.motion_solve_weight: expected a number in [0, 1]"),
        (["methods=prior", "mapper.no_such_setting=1"], "no_such_setting"),
    ],
)
def test_bad_arguments_get_one_line(argv, needle, capsys, tmp_path):
    assert main([*argv, f"out={tmp_path}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]


def test_the_targets_need_ours_best_and_under_3_cm_at_every_gap():
    from objmap.bench.object_tracking import targets

    def res(ours, icp):
        return {f"gap_{g}": {"ours": {"ate": o}, "icp": {"ate": i}} for g, o, i in zip((1, 2, 4), ours, icp)}

    assert targets(res([0.02, 0.02, 0.02], [0.03, 0.05, 0.5]), (1, 2, 4), ["ours", "icp"]) == {
        "ours_best_ate": True,
        "ours_ate_3cm": True,
    }
    t = targets(res([0.02, 0.04, 0.02], [0.01, 0.05, float("nan")]), (1, 2, 4), ["ours", "icp"])
    assert t == {"ours_best_ate": False, "ours_ate_3cm": False}  # beaten at gap 1, over 3 cm at gap 2
    assert targets(res([0.02] * 3, [0.03] * 3), (1, 2, 4), ["icp"]) == {"ours_best_ate": None, "ours_ate_3cm": None}
