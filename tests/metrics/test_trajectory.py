"""Trajectory metrics: known perturbations give known errors; agreement with evo where it is installed."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from objmap.metrics.trajectory import align_first, ate, object_metrics, rotation_angle_deg, rpe


def _random_trajectory(n: int = 40, seed: int = 0) -> np.ndarray:
    """A smooth random trajectory (positions on a wiggly curve, rotations drifting)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, n)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, 3] = np.stack([np.sin(3 * t + rng.uniform()), np.cos(2 * t), t**2 + 0.3 * np.sin(5 * t)], -1)
    rv = np.cumsum(rng.normal(scale=0.05, size=(n, 3)), 0)
    T[:, :3, :3] = Rotation.from_rotvec(rv).as_matrix()
    return T


def _rigid(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


class TestATE:
    def test_identical_is_zero(self):
        gt = _random_trajectory()
        for align in ("none", "first", "se3", "sim3"):
            assert ate(gt, gt, align=align)["rmse"] == pytest.approx(0.0, abs=1e-12)

    def test_constant_offset(self):
        gt = _random_trajectory()
        est = gt.copy()
        est[:, :3, 3] += np.array([0.006, 0.0, 0.008])  # |offset| = 1 cm
        r = ate(est, gt, align="none")
        assert r["rmse"] == pytest.approx(0.01, abs=1e-12)
        assert r["max"] == pytest.approx(0.01, abs=1e-12) and r["min"] == pytest.approx(0.01, abs=1e-12)
        assert ate(est, gt, align="se3")["rmse"] == pytest.approx(0.0, abs=1e-9)
        assert ate(est, gt, align="first")["rmse"] == pytest.approx(0.0, abs=1e-12)

    def test_rigid_world_change_removed_by_se3_not_by_none(self):
        gt = _random_trajectory()
        S = _rigid([0.3, -0.2, 0.5], [1.0, 2.0, -0.5])
        est = S @ gt
        assert ate(est, gt, align="none")["rmse"] > 0.5
        assert ate(est, gt, align="se3")["rmse"] == pytest.approx(0.0, abs=1e-9)
        assert ate(est, gt, align="first")["rmse"] == pytest.approx(0.0, abs=1e-9)

    def test_scale_removed_by_sim3_only(self):
        gt = _random_trajectory()
        est = gt.copy()
        est[:, :3, 3] *= 2.0
        assert ate(est, gt, align="se3")["rmse"] > 0.05
        r = ate(est, gt, align="sim3")
        assert r["rmse"] == pytest.approx(0.0, abs=1e-9)
        assert r["scale"] == pytest.approx(0.5, rel=1e-9)

    def test_one_bad_frame(self):
        gt = _random_trajectory(n=10)
        est = gt.copy()
        est[3, :3, 3] += np.array([0.0, 0.1, 0.0])
        r = ate(est, gt)
        assert r["max"] == pytest.approx(0.1)
        assert r["rmse"] == pytest.approx(np.sqrt(0.01 / 10))
        assert r["mean"] == pytest.approx(0.01)

    def test_missing_frames_skipped_and_counted(self):
        gt = _random_trajectory(n=12)
        est = list(gt.copy())
        est[2] = None
        est[5] = np.full((4, 4), np.nan)
        arr = np.stack([np.full((4, 4), np.nan) if e is None else e for e in est])
        arr[0, :3, 3] += np.array([0.03, 0.0, 0.04])  # 5 cm on frame 0
        for e in (arr, [None if np.isnan(a).any() else a for a in arr]):
            r = ate(e, gt)
            assert r["n_missing"] == 2 and r["n"] == 10 and r["n_frames"] == 12
            assert r["max"] == pytest.approx(0.05)
            assert r["rmse"] == pytest.approx(np.sqrt(0.05**2 / 10))

    def test_bad_input(self):
        gt = _random_trajectory(n=5)
        with pytest.raises(ValueError, match="same length"):
            ate(gt[:4], gt)
        with pytest.raises(ValueError, match="align"):
            ate(gt, gt, align="horn")
        with pytest.raises(ValueError, match=r"\(N, 4, 4\)"):
            ate(gt[:, :3], gt)
        bad = gt.copy()
        bad[1, 0, 3] = np.inf
        with pytest.raises(ValueError, match="infinity"):
            ate(bad, gt)

    def test_nothing_comparable_gives_nan_not_crash(self):
        gt = _random_trajectory(n=4)
        r = ate([None] * 4, gt)
        assert r["n"] == 0 and np.isnan(r["rmse"]) and r["n_missing"] == 4


class TestRPE:
    def test_constant_offset_has_no_relative_error(self):
        gt = _random_trajectory()
        est = _rigid([0.1, 0.2, 0.3], [0.5, 0.0, 0.1]) @ gt
        r = rpe(est, gt)
        assert r["trans_rmse"] == pytest.approx(0.0, abs=1e-9)
        assert r["rot_rmse_deg"] == pytest.approx(0.0, abs=1e-6)
        assert r["n_pairs"] == len(gt) - 1

    def test_known_step_error(self):
        # straight line along x, 1 cm per frame; the estimate moves 1.2 cm per frame -> 2 mm per pair
        n = 20
        gt = np.tile(np.eye(4), (n, 1, 1))
        gt[:, 0, 3] = 0.01 * np.arange(n)
        est = gt.copy()
        est[:, 0, 3] = 0.012 * np.arange(n)
        r = rpe(est, gt, delta=1)
        assert r["trans_rmse"] == pytest.approx(0.002, abs=1e-12)
        assert rpe(est, gt, delta=5)["trans_rmse"] == pytest.approx(0.01, abs=1e-12)

    def test_known_rotation_error(self):
        n = 10
        gt = np.tile(np.eye(4), (n, 1, 1))
        est = np.stack([_rigid([0, 0, np.radians(2.0) * i], [0, 0, 0]) for i in range(n)])
        r = rpe(est, gt)
        assert r["rot_rmse_deg"] == pytest.approx(2.0, abs=1e-9)
        assert r["rot_max_deg"] == pytest.approx(2.0, abs=1e-9)

    def test_missing_frames_drop_their_pairs(self):
        gt = _random_trajectory(n=10)
        est = gt.copy()
        est[4] = np.nan
        r = rpe(est, gt, delta=1)
        assert r["n_pairs"] == 7 and r["n_missing"] == 1

    def test_bad_delta(self):
        gt = _random_trajectory(n=5)
        with pytest.raises(ValueError, match="delta"):
            rpe(gt, gt, delta=0)


class TestObjectMetrics:
    def test_canonical_offset_is_removed(self):
        """An estimate in another canonical frame (P_i = Q_i C^-1) tracks perfectly: every metric is 0."""
        gt = _random_trajectory()
        C = _rigid([0.4, 0.1, -0.7], [0.1, -0.2, 0.05])
        est = gt @ np.linalg.inv(C)
        m = object_metrics(est, gt)
        for k in ("ATE", "RPE_t", "RPE_R", "R_err", "t_err"):
            assert m[k] == pytest.approx(0.0, abs=1e-6), k
        # ... whereas a world-frame alignment of the first pose does not remove a canonical-frame change
        assert object_metrics(est, gt, first_align="world")["t_err"] > 1e-3

    def test_known_errors(self):
        n = 11
        gt = np.stack([_rigid([0, 0, 0.05 * i], [0.02 * i, 0, 1.0]) for i in range(n)])
        est = gt.copy()
        # frames 1.. are rotated by 3 degrees about their own z and shifted by 2 cm along world y
        for i in range(1, n):
            est[i] = gt[i] @ _rigid([0, 0, np.radians(3.0)], [0, 0, 0])
            est[i, 1, 3] += 0.02
        m = object_metrics(est, gt, ate_align="none")
        assert m["R_err"] == pytest.approx(3.0 * (n - 1) / n, abs=1e-9)
        assert m["t_err"] == pytest.approx(0.02 * (n - 1) / n, abs=1e-12)
        assert m["ATE"] == pytest.approx(np.sqrt(0.02**2 * (n - 1) / n), abs=1e-12)
        # only the pair (0, 1) has a relative error: 3 degrees and 2 cm
        assert m["RPE_R"] == pytest.approx(np.sqrt(9.0 / (n - 1)), abs=1e-6)
        assert m["n"] == n and m["n_pairs"] == n - 1

    def test_first_align_uses_first_present_frame(self):
        gt = _random_trajectory(n=8)
        C = _rigid([0.0, 0.3, 0.0], [0.0, 0.1, 0.0])
        est = list(gt @ C)
        est[0] = None
        aligned = align_first(est, gt)
        assert np.isnan(aligned[0]).all()
        np.testing.assert_allclose(aligned[1:], gt[1:], atol=1e-12)
        m = object_metrics(est, gt)
        assert m["n_missing"] == 1 and m["t_err"] == pytest.approx(0.0, abs=1e-9)


def test_rotation_angle_small_and_large():
    for deg in (1e-6, 0.01, 45.0, 179.9):
        R = Rotation.from_rotvec(np.radians(deg) * np.array([0.6, 0.0, 0.8])).as_matrix()
        assert rotation_angle_deg(R) == pytest.approx(deg, rel=1e-7)


class TestAgainstEvo:
    @pytest.fixture
    def evo(self):
        return pytest.importorskip("evo")

    def _evo_traj(self, T):
        from evo.core.trajectory import PoseTrajectory3D

        return PoseTrajectory3D(poses_se3=list(T), timestamps=np.arange(len(T), dtype=np.float64))

    def _noisy(self, seed=1):
        gt = _random_trajectory(n=50, seed=seed)
        rng = np.random.default_rng(seed)
        est = np.stack([_rigid(rng.normal(scale=0.02, size=3), rng.normal(scale=0.01, size=3)) for _ in gt]) @ gt
        est = _rigid([0.2, -0.1, 0.3], [0.4, 0.1, -0.2]) @ est
        est[:, :3, 3] *= 1.3  # a scale error, for sim3
        return est, gt

    @pytest.mark.parametrize("align", ["none", "first", "se3", "sim3"])
    def test_ape(self, evo, align):
        from evo.core import metrics

        est, gt = self._noisy()
        ref_t, est_t = self._evo_traj(gt), self._evo_traj(est)
        est_t = copy.deepcopy(est_t)
        if align == "first":
            est_t.align_origin(ref_t)
        elif align in ("se3", "sim3"):
            est_t.align(ref_t, correct_scale=align == "sim3")
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((ref_t, est_t))
        want = ape.get_all_statistics()
        got = ate(est, gt, align=align)
        for k in ("rmse", "mean", "median", "std", "max", "min"):
            assert got[k] == pytest.approx(want[k], abs=1e-6), k

    @pytest.mark.parametrize("delta", [1, 3])
    def test_rpe(self, evo, delta):
        from evo.core import metrics

        est, gt = self._noisy(seed=2)
        ref_t, est_t = self._evo_traj(gt), self._evo_traj(est)
        got = rpe(est, gt, delta=delta)
        for relation, prefix, suffix in (
            (metrics.PoseRelation.translation_part, "trans_", ""),
            (metrics.PoseRelation.rotation_angle_deg, "rot_", "_deg"),
        ):
            m = metrics.RPE(relation, delta=delta, delta_unit=metrics.Unit.frames, all_pairs=True)
            m.process_data((ref_t, est_t))
            want = m.get_all_statistics()
            for k in ("rmse", "mean", "median", "max"):
                assert got[f"{prefix}{k}{suffix}"] == pytest.approx(want[k], abs=1e-6), (relation, k)
