"""TUM reader: real fr1/xyz, association, trajectory files, intrinsics, the synthetic layout, bad input."""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from scipy.spatial.transform import Rotation

from objmap.data import (
    TUM_PRESETS,
    CameraIntrinsics,
    DataError,
    Frame,
    TUMSequence,
    associate,
    infer_preset,
    matrix_to_quaternion,
    quaternion_to_matrix,
    read_camera_json,
    read_image_list,
    read_tum_trajectory,
    tum_intrinsics,
    write_camera_json,
    write_tum_trajectory,
)
from objmap.geometry import ShapeError

FR1 = "tum_fr1_xyz_10"


# ----------------------------------------------------------------------------------------------------------
# A synthetic sequence in the TUM layout with the masks/ and objects/ extension, built independently of the
# reader (its own file formatting, scipy for the quaternions).
# ----------------------------------------------------------------------------------------------------------

W, H, N = 40, 30, 4
CAMERA = {"width": W, "height": H, "fx": 50.5, "fy": 51.25, "cx": 19.5, "cy": 14.75, "depth_factor": 5000}
CLASSES = {1: "chair", 2: "mug"}
META = {
    1: {"class": "chair", "scale": 0.5, "source": "procedural", "seed": 7},
    2: {"class": "mug", "scale": 1.25, "source": "shapenet/1234", "seed": None},
}


def _tum_line(t: float, T: np.ndarray) -> str:
    q = Rotation.from_matrix(T[:3, :3]).as_quat()
    return " ".join(f"{v:.17g}" for v in (t, *T[:3, 3], *q))


def _random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=int(rng.integers(1 << 31))).as_matrix()
    T[:, :3, 3] = rng.normal(size=(n, 3))
    return T


def _write_png(path: Path, array: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(array).save(path)


def build_sequence(root: Path, seed: int = 0) -> dict:
    """Write a synthetic sequence into ``root`` and return what it holds."""
    rng = np.random.default_rng(seed)
    root.mkdir(parents=True, exist_ok=True)
    rgb_t = 1000.0 + np.arange(N) / 30.0
    depth_t = rgb_t + 0.004
    gt_t = rgb_t - 0.001
    rgb = rng.integers(0, 256, size=(N, H, W, 3), dtype=np.uint8)
    raw = rng.integers(1500, 30000, size=(N, H, W)).astype(np.uint16)
    raw[:, :3, :5] = 0  # holes
    masks = np.zeros((N, H, W), dtype=np.uint16)
    masks[:, 5:15, 5:20] = 1
    masks[:3, 18:25, 22:35] = 2  # object 2 leaves the view in the last frame
    rgb_names = [f"rgb/{t:.6f}.png" for t in rgb_t]
    depth_names = [f"depth/{t:.6f}.png" for t in depth_t]
    for k in range(N):
        _write_png(root / rgb_names[k], rgb[k])
        _write_png(root / depth_names[k], raw[k])
        _write_png(root / "masks" / Path(depth_names[k]).name, masks[k])
    header = "# color images\n# timestamp filename\n\n"
    (root / "rgb.txt").write_text(header + "".join(f"{t:.6f} {n}\n" for t, n in zip(rgb_t, rgb_names, strict=True)))
    (root / "depth.txt").write_text(
        header + "".join(f"{t:.6f} {n}\n" for t, n in zip(depth_t, depth_names, strict=True))
    )
    gt = _random_poses(rng, N)
    (root / "groundtruth.txt").write_text(
        "# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n"
        + "".join(_tum_line(t, T) + "\n" for t, T in zip(gt_t, gt, strict=True))
    )
    (root / "camera.json").write_text(json.dumps(CAMERA))
    (root / "masks" / "instances.json").write_text(json.dumps({str(k): v for k, v in CLASSES.items()}))
    objects = {}
    for obj_id, meta in META.items():
        d = root / "objects" / str(obj_id)
        d.mkdir(parents=True)
        obj_t = rgb_t[::obj_id]
        T_wo = _random_poses(rng, len(obj_t))
        (d / "groundtruth.txt").write_text("".join(_tum_line(t, T) + "\n" for t, T in zip(obj_t, T_wo, strict=True)))
        (d / "meta.json").write_text(json.dumps(meta))
        (d / "mesh.ply").write_text("ply\nformat ascii 1.0\nend_header\n")
        objects[obj_id] = {"timestamps": obj_t, "T_world_object": T_wo}
    return dict(
        rgb_t=rgb_t,
        depth_t=depth_t,
        rgb=rgb,
        raw=raw,
        masks=masks,
        gt=gt,
        objects=objects,
        rgb_names=rgb_names,
        depth_names=depth_names,
    )


@pytest.fixture
def synthetic(tmp_path: Path) -> tuple[Path, dict]:
    root = tmp_path / "synthetic_seq"
    return root, build_sequence(root)


# ----------------------------------------------------------------------------------------------------------
# Real data
# ----------------------------------------------------------------------------------------------------------


class TestRealFr1:
    @pytest.fixture
    def seq(self, shared_data: Path) -> TUMSequence:
        return TUMSequence(shared_data / FR1)

    def test_size_and_count(self, seq):
        assert len(seq) == 10
        assert (seq.width, seq.height) == (640, 480)
        frame = seq[0]
        assert isinstance(frame, Frame)
        assert frame.rgb.shape == (480, 640, 3) and frame.rgb.dtype == torch.uint8
        assert frame.depth.shape == (480, 640) and frame.depth.dtype == torch.float32

    def test_depth_in_metres_with_holes(self, seq):
        depth = seq[3].depth
        valid = depth[depth > 0]
        assert 0.05 < (depth == 0).float().mean() < 0.6
        assert 0.3 < float(valid.min()) and float(valid.max()) < 6.0
        assert 0.5 < float(valid.median()) < 3.0

    def test_intrinsics_are_the_fr1_preset(self, seq):
        fx, fy, cx, cy = TUM_PRESETS["fr1"]
        K = torch.tensor([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=torch.float64)
        assert seq.K.dtype == torch.float64 and torch.equal(seq.K, K)
        assert torch.equal(seq[0].K, K)
        assert seq.depth_factor == 5000.0

    def test_ground_truth_complete(self, seq):
        assert seq.gt_complete and seq.gt_poses.shape == (10, 4, 4) and seq.gt_poses.dtype == torch.float64
        for frame in seq:
            assert frame.T_world_camera is not None
            assert torch.equal(frame.T_world_camera, seq.gt_poses[frame.index])
        R = seq.gt_poses[:, :3, :3]
        assert torch.allclose(R.transpose(1, 2) @ R, torch.eye(3, dtype=torch.float64).expand(10, 3, 3), atol=1e-12)

    def test_no_synthetic_extension(self, seq):
        assert not seq.has_masks and seq.objects == {}
        assert seq[0].masks is None and seq[0].instance_classes is None

    def test_poses_agree_with_evo(self, seq, shared_data):
        file_interface = pytest.importorskip("evo.tools.file_interface")
        traj = file_interface.read_tum_trajectory_file(str(shared_data / FR1 / "groundtruth.txt"))
        np.testing.assert_allclose(np.stack(traj.poses_se3), seq.gt_poses.numpy(), atol=1e-12)
        np.testing.assert_array_equal(traj.timestamps, seq.timestamps.numpy())


# ----------------------------------------------------------------------------------------------------------
# Association
# ----------------------------------------------------------------------------------------------------------


def associate_reference(first: list[float], second: list[float], offset: float, max_difference: float):
    """TUM's associate.py, verbatim in substance: on stamp values, quadratic."""
    first_keys, second_keys = list(first), list(second)
    potential = [
        (abs(a - (b + offset)), a, b) for a in first_keys for b in second_keys if abs(a - (b + offset)) < max_difference
    ]
    potential.sort()
    matches = []
    for _, a, b in potential:
        if a in first_keys and b in second_keys:
            first_keys.remove(a)
            second_keys.remove(b)
            matches.append((a, b))
    matches.sort()
    return matches


class TestAssociate:
    @pytest.mark.parametrize("seed", range(6))
    @pytest.mark.parametrize("offset, max_difference", [(0.0, 0.02), (0.0, 0.005), (0.013, 0.02), (-0.5, 0.03)])
    def test_against_reference(self, seed, offset, max_difference):
        rng = np.random.default_rng(seed)
        a = np.sort(1305031102.0 + rng.uniform(0, 3, size=90))
        b = np.sort(1305031102.0 - offset + rng.uniform(0, 3, size=70))
        pairs = associate(a, b, max_difference, offset)
        assert [(a[i], b[j]) for i, j in pairs] == associate_reference(list(a), list(b), offset, max_difference)

    def test_unsorted_input_gives_indices_in_input_order(self):
        a, b = [3.0, 1.0, 2.0], [2.001, 0.999, 3.002]
        assert associate(a, b) == [(1, 1), (2, 0), (0, 2)]

    def test_greedy_takes_the_closest_and_uses_each_stamp_once(self):
        # b=1.0 is within reach of both a's; the closer one (1.004) takes it, 0.99 finds nothing else.
        assert associate([0.99, 1.004], [1.0]) == [(1, 0)]
        # one a, two b's: the closer b wins
        assert associate([1.0], [0.985, 1.01]) == [(0, 1)]

    def test_greedy_is_global_not_per_row(self):
        # a0 would pick b0 (0.006) if scanned first, but a1-b0 (0.001) is the smallest: a0 then gets b1.
        assert associate([1.000, 1.007], [1.006, 0.985]) == [(0, 1), (1, 0)]

    @pytest.mark.parametrize(
        "a, b, max_difference, offset, expected",
        [
            ([1.0], [1.01], 0.02, 0.0, [(0, 0)]),
            ([1.0], [1.03], 0.02, 0.0, []),
            ([1.0], [2.0], 0.02, -1.0, [(0, 0)]),  # offset is added to b
            ([1.0], [0.0], 0.02, -1.0, []),
            ([1.0], [1.25], 0.25, 0.0, []),  # the bound is exclusive (0.25 is exact in binary)
            ([1.0], [1.25], 0.2500001, 0.0, [(0, 0)]),
            ([], [1.0], 0.02, 0.0, []),
        ],
    )
    def test_hand_cases(self, a, b, max_difference, offset, expected):
        assert associate(a, b, max_difference, offset) == expected

    def test_accepts_tensors(self):
        assert associate(torch.tensor([1.0, 2.0], dtype=torch.float64), np.array([2.0, 1.0])) == [
            (0, 1),
            (1, 0),
        ]

    @pytest.mark.parametrize("bad", [[[1.0, 2.0]], [float("nan")]])
    def test_rejects_bad_stamps(self, bad):
        with pytest.raises(ValueError, match="stamps_a"):
            associate(bad, [1.0])


# ----------------------------------------------------------------------------------------------------------
# Rotations and trajectory files
# ----------------------------------------------------------------------------------------------------------


class TestQuaternion:
    @pytest.mark.parametrize(
        "q, R",
        [
            ([0, 0, 0, 1], np.eye(3)),
            ([1, 0, 0, 0], np.diag([1.0, -1, -1])),
            ([0, 0, math.sqrt(0.5), math.sqrt(0.5)], np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])),
        ],
    )
    def test_hand_cases_in_xyzw_order(self, q, R):
        np.testing.assert_allclose(quaternion_to_matrix(np.array(q, dtype=float)), R, atol=1e-15)
        np.testing.assert_allclose(matrix_to_quaternion(R), q, atol=1e-15)

    def test_round_trip_and_canonical_sign(self):
        R = Rotation.random(200, random_state=1).as_matrix()
        q = matrix_to_quaternion(R)
        assert q.shape == (200, 4) and np.all(q[:, 3] >= 0)
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
        np.testing.assert_allclose(quaternion_to_matrix(q), R, atol=1e-14)
        np.testing.assert_allclose(quaternion_to_matrix(-q), R, atol=1e-14)

    def test_normalises(self):
        np.testing.assert_allclose(quaternion_to_matrix(np.array([0, 0, 0, 3.0])), np.eye(3))


class TestTrajectoryFile:
    @pytest.fixture
    def trajectory(self):
        rng = np.random.default_rng(3)
        t = 1305031102.1658 + np.cumsum(rng.uniform(0.01, 0.05, size=50))
        return t, _random_poses(rng, 50)

    def test_round_trip(self, tmp_path, trajectory):
        t, T = trajectory
        path = tmp_path / "traj.txt"
        write_tum_trajectory(path, t, T)
        t2, T2 = read_tum_trajectory(path)
        assert t2.dtype == np.float64 and T2.dtype == np.float64 and T2.shape == (50, 4, 4)
        np.testing.assert_array_equal(t2, t)  # shortest round-trip repr: exact
        np.testing.assert_array_equal(T2[:, :3, 3], T[:, :3, 3])
        np.testing.assert_allclose(T2, T, atol=1e-9, rtol=0)

    def test_round_trip_from_torch(self, tmp_path, trajectory):
        t, T = trajectory
        path = tmp_path / "traj.txt"
        write_tum_trajectory(path, torch.from_numpy(t), torch.from_numpy(T))
        np.testing.assert_allclose(read_tum_trajectory(path)[1], T, atol=1e-9, rtol=0)

    def test_written_quaternions_are_unit_with_nonnegative_w(self, tmp_path, trajectory):
        t, T = trajectory
        write_tum_trajectory(tmp_path / "traj.txt", t, T)
        q = np.loadtxt(tmp_path / "traj.txt")[:, 4:]
        assert np.all(q[:, 3] >= 0)
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)

    def test_evo_reads_our_file_identically(self, tmp_path, trajectory):
        file_interface = pytest.importorskip("evo.tools.file_interface")
        t, T = trajectory
        path = tmp_path / "traj.txt"
        write_tum_trajectory(path, t, T)
        traj = file_interface.read_tum_trajectory_file(str(path))
        np.testing.assert_array_equal(traj.timestamps, t)
        np.testing.assert_allclose(np.stack(traj.poses_se3), read_tum_trajectory(path)[1], atol=1e-12, rtol=0)
        np.testing.assert_allclose(np.stack(traj.poses_se3), T, atol=1e-9, rtol=0)

    def test_atomic_overwrite_leaves_no_temporary(self, tmp_path, trajectory):
        t, T = trajectory
        path = tmp_path / "traj.txt"
        path.write_text("old content\n")
        write_tum_trajectory(path, t[:3], T[:3])
        assert [p.name for p in tmp_path.iterdir()] == ["traj.txt"]
        assert len(read_tum_trajectory(path)[0]) == 3

    def test_failed_write_keeps_the_old_file(self, tmp_path, trajectory):
        t, T = trajectory
        path = tmp_path / "traj.txt"
        write_tum_trajectory(path, t, T)
        before = path.read_text()
        bad = T.copy()
        bad[5, :3, :3] *= 2.0
        with pytest.raises(ValueError, match=r"poses\[5\]: expected a rigid transform"):
            write_tum_trajectory(path, t, bad)
        assert path.read_text() == before and [p.name for p in tmp_path.iterdir()] == ["traj.txt"]

    def test_shapes_checked(self, tmp_path, trajectory):
        t, T = trajectory
        with pytest.raises(ShapeError, match="poses"):
            write_tum_trajectory(tmp_path / "x.txt", t, T[:-1])

    def test_skips_comments_blank_lines_and_accepts_commas(self, tmp_path):
        path = tmp_path / "gt.txt"
        path.write_text("# header\n\n1.5 1 2 3 0 0 0 1\n   \n# mid comment\n2.5,4,5,6,0,0,0,2\n")
        t, T = read_tum_trajectory(path)
        np.testing.assert_array_equal(t, [1.5, 2.5])
        np.testing.assert_array_equal(T[1, :3, 3], [4, 5, 6])
        np.testing.assert_allclose(T[1, :3, :3], np.eye(3))

    @pytest.mark.parametrize(
        "bad_line, what",
        [
            ("2.0 1 2 3 0 0 1", "expected 8 numbers"),
            ("2.0 1 2 3 0 0 0 1 9", "expected 8 numbers"),
            ("2.0 1 2 x 0 0 0 1", "expected 8 numbers"),
            ("2.0 1 2 nan 0 0 0 1", "expected finite numbers"),
            ("2.0 1 2 3 0 0 0 0", r"the quaternion \(qx qy qz qw\) is zero"),
        ],
    )
    def test_malformed_line_names_file_and_line(self, tmp_path, bad_line, what):
        path = tmp_path / "gt.txt"
        path.write_text(f"# header\n1.0 1 2 3 0 0 0 1\n\n{bad_line}\n")
        with pytest.raises(DataError, match=re.escape(f"{path}:4: ") + what):
            read_tum_trajectory(path)

    @pytest.mark.parametrize("content", ["", "# only a comment\n\n"])
    def test_empty_file_is_an_error(self, tmp_path, content):
        path = tmp_path / "gt.txt"
        path.write_text(content)
        with pytest.raises(DataError, match=re.escape(f"{path}: no poses")):
            read_tum_trajectory(path)

    def test_missing_file(self, tmp_path):
        with pytest.raises(DataError, match="nothere.txt: trajectory file not found"):
            read_tum_trajectory(tmp_path / "nothere.txt")


class TestImageList:
    def test_reads_in_file_order(self, tmp_path):
        path = tmp_path / "rgb.txt"
        path.write_text("# color images\n# timestamp filename\n2.5 rgb/b.png\n\n1.25\trgb/a.png\n")
        t, names = read_image_list(path)
        np.testing.assert_array_equal(t, [2.5, 1.25])
        assert names == ["rgb/b.png", "rgb/a.png"]

    @pytest.mark.parametrize("line", ["rgb/a.png", "x rgb/a.png", "1.0"])
    def test_malformed_line(self, tmp_path, line):
        path = tmp_path / "rgb.txt"
        path.write_text(f"# c\n1.0 rgb/a.png\n{line}\n")
        with pytest.raises(DataError, match=re.escape(f"{path}:3: expected 'timestamp filename'")):
            read_image_list(path)


# ----------------------------------------------------------------------------------------------------------
# Intrinsics
# ----------------------------------------------------------------------------------------------------------


class TestCameraJson:
    def test_round_trip(self, tmp_path):
        cam = CameraIntrinsics(320, 240, 260.123456789012, 261.5, 159.25, 119.75, 1000.0)
        write_camera_json(tmp_path / "camera.json", cam)
        assert read_camera_json(tmp_path / "camera.json") == cam
        assert list(json.loads((tmp_path / "camera.json").read_text())) == [
            "width", "height", "fx", "fy", "cx", "cy", "depth_factor",
        ]  # fmt: skip

    def test_K(self):
        cam = CameraIntrinsics(320, 240, 260.0, 261.0, 159.0, 119.0)
        K = cam.K
        assert K.dtype == torch.float64 and K.shape == (3, 3)
        assert CameraIntrinsics.from_K(K, 320, 240) == cam

    @pytest.mark.parametrize("key", ["width", "height", "fx", "fy", "cx", "cy", "depth_factor"])
    def test_missing_key(self, tmp_path, key):
        data = dict(CAMERA)
        del data[key]
        (tmp_path / "camera.json").write_text(json.dumps(data))
        with pytest.raises(DataError, match=re.escape(f"camera.json: missing key(s) '{key}'")):
            read_camera_json(tmp_path / "camera.json")

    @pytest.mark.parametrize("key, value", [("cx", W + 1.0), ("cx", -2.0), ("cy", float(H))])
    def test_principal_point_outside_image(self, tmp_path, key, value):
        (tmp_path / "camera.json").write_text(json.dumps({**CAMERA, key: value}))
        with pytest.raises(DataError, match=r"camera\.json: principal point .* outside the 40x30 image"):
            read_camera_json(tmp_path / "camera.json")

    @pytest.mark.parametrize(
        "key, value, what",
        [
            ("fx", -1.0, "must be positive"),
            ("fy", "500", "must be a finite number"),
            ("width", 3.5, "must be a positive integer"),
        ],
    )
    def test_bad_values(self, tmp_path, key, value, what):
        (tmp_path / "camera.json").write_text(json.dumps({**CAMERA, key: value}))
        with pytest.raises(DataError, match=rf"camera\.json: '{key}' {what}"):
            read_camera_json(tmp_path / "camera.json")

    def test_not_json(self, tmp_path):
        (tmp_path / "camera.json").write_text("fx = 500")
        with pytest.raises(DataError, match=r"camera\.json: not valid JSON"):
            read_camera_json(tmp_path / "camera.json")


class TestPresets:
    @pytest.mark.parametrize(
        "name, values",
        [
            ("fr1", (517.3, 516.5, 318.6, 239.5)),
            ("freiburg2", (520.9, 521.0, 325.1, 249.7)),
            ("FR3", (535.4, 539.2, 320.1, 247.6)),
            ("default", (525.0, 525.0, 319.5, 239.5)),
        ],
    )
    def test_values(self, name, values):
        cam = tum_intrinsics(name)
        assert (cam.width, cam.height, cam.depth_factor) == (640, 480, 5000.0)
        assert (cam.fx, cam.fy, cam.cx, cam.cy) == values

    def test_unknown(self):
        with pytest.raises(ValueError, match="unknown TUM preset 'fr4'"):
            tum_intrinsics("fr4")

    @pytest.mark.parametrize(
        "name, preset",
        [
            ("rgbd_dataset_freiburg1_xyz", "fr1"),
            ("rgbd_dataset_freiburg3_long_office_household", "fr3"),
            ("tum_fr1_xyz_10", "fr1"),
            ("FR2-desk", "fr2"),
            ("fr2", "fr2"),
            ("my_sequence", None),
            ("frame_fr12", None),
            ("safr1", None),
            ("fr1_vs_fr2", None),  # ambiguous
        ],
    )
    def test_infer_from_folder_name(self, name, preset):
        assert infer_preset(name) == preset


# ----------------------------------------------------------------------------------------------------------
# The synthetic sequence: every field round-trips
# ----------------------------------------------------------------------------------------------------------


class TestSyntheticSequence:
    def test_lists_and_association(self, synthetic):
        root, truth = synthetic
        seq = TUMSequence(root)
        assert len(seq) == N and (seq.width, seq.height) == (W, H)
        assert seq.timestamps.dtype == torch.float64
        np.testing.assert_array_equal(seq.timestamps.numpy(), np.round(truth["rgb_t"], 6))
        np.testing.assert_array_equal(seq.depth_timestamps.numpy(), np.round(truth["depth_t"], 6))
        assert [p.relative_to(root).as_posix() for p in seq.depth_paths] == truth["depth_names"]

    @pytest.mark.parametrize("k", range(N))
    def test_frame_round_trip(self, synthetic, k):
        root, truth = synthetic
        seq = TUMSequence(root)
        f = seq[k]
        assert f.index == k and f.timestamp == float(np.round(truth["rgb_t"][k], 6))
        assert f.rgb.dtype == torch.uint8 and torch.equal(f.rgb, torch.from_numpy(truth["rgb"][k]))
        assert f.depth.dtype == torch.float32 and f.depth.shape == (H, W)
        raw = torch.from_numpy(truth["raw"][k].astype(np.int64))
        assert torch.equal((f.depth.double() * 5000).round().long(), raw)
        assert float((f.depth.double() - raw / 5000.0).abs().max()) < 1e-6
        assert bool((f.depth[:3, :5] == 0).all())
        K = torch.tensor([[50.5, 0, 19.5], [0, 51.25, 14.75], [0, 0, 1]], dtype=torch.float64)
        assert torch.equal(f.K, K)
        assert f.T_world_camera.dtype == torch.float64
        torch.testing.assert_close(f.T_world_camera, torch.from_numpy(truth["gt"][k]), atol=1e-12, rtol=0)
        assert f.masks.dtype == torch.int64
        assert torch.equal(f.masks, torch.from_numpy(truth["masks"][k].astype(np.int64)))
        assert f.instance_classes == ({1: "chair", 2: "mug"} if k < 3 else {1: "chair"})

    def test_sequence_level_fields(self, synthetic):
        root, truth = synthetic
        seq = TUMSequence(root)
        assert seq.has_masks and seq.instance_classes == CLASSES
        assert seq.gt_complete and seq.gt_poses.shape == (N, 4, 4)
        torch.testing.assert_close(seq.gt_poses, torch.from_numpy(truth["gt"]), atol=1e-12, rtol=0)
        assert seq.depth_factor == 5000.0

    @pytest.mark.parametrize("obj_id", [1, 2])
    def test_objects(self, synthetic, obj_id):
        root, truth = synthetic
        obj = TUMSequence(root).objects[obj_id]
        meta = META[obj_id]
        assert (obj.id, obj.cls, obj.scale, obj.source, obj.seed) == (
            obj_id, meta["class"], meta["scale"], meta["source"], meta["seed"],
        )  # fmt: skip
        assert obj.mesh_path == root / "objects" / str(obj_id) / "mesh.ply"
        ref = truth["objects"][obj_id]
        np.testing.assert_array_equal(obj.timestamps.numpy(), ref["timestamps"])
        assert obj.T_world_object.dtype == torch.float64
        torch.testing.assert_close(obj.T_world_object, torch.from_numpy(ref["T_world_object"]), atol=1e-12, rtol=0)
        torch.testing.assert_close(obj.pose_at(float(ref["timestamps"][1]) + 0.005), obj.T_world_object[1])
        assert obj.pose_at(0.0) is None

    def test_canonical_point_lands_at_T_times_s_p(self, synthetic):
        root, truth = synthetic
        obj = TUMSequence(root).objects[1]
        p = torch.tensor([0.3, -0.2, 0.7], dtype=torch.float64)
        T = torch.from_numpy(truth["objects"][1]["T_world_object"][0])
        expected = T[:3, :3] @ (0.5 * p) + T[:3, 3]
        torch.testing.assert_close((obj.T_world_canonical[0] @ torch.cat([p, p.new_ones(1)]))[:3], expected)

    def test_iteration_and_indexing(self, synthetic):
        root, _ = synthetic
        seq = TUMSequence(root)
        frames = list(seq)
        assert [f.index for f in frames] == list(range(N))
        assert seq[-1].index == N - 1
        with pytest.raises(IndexError, match="out of range"):
            seq[N]

    def test_frame_to_device(self, synthetic):
        f = TUMSequence(synthetic[0])[0].to("cpu")
        assert f.rgb.device.type == "cpu" and f.instance_classes is not None

    def test_depth_factor_argument_overrides(self, synthetic):
        root, truth = synthetic
        f = TUMSequence(root, depth_factor=1000.0)[0]
        torch.testing.assert_close(f.depth, torch.from_numpy(truth["raw"][0] / 1000.0).float())

    def test_depth_factor_from_camera_json(self, synthetic):
        root, truth = synthetic
        (root / "camera.json").write_text(json.dumps({**CAMERA, "depth_factor": 1000}))
        seq = TUMSequence(root)
        assert seq.depth_factor == 1000.0
        torch.testing.assert_close(seq[0].depth, torch.from_numpy(truth["raw"][0] / 1000.0).float())

    def test_missing_ground_truth_pose_gives_none(self, synthetic):
        root, _ = synthetic
        lines = (root / "groundtruth.txt").read_text().splitlines()
        (root / "groundtruth.txt").write_text("\n".join(lines[:3] + lines[4:]) + "\n")  # drops frame 1's pose
        seq = TUMSequence(root)
        assert not seq.gt_complete
        assert seq.gt_valid.tolist() == [True, False, True, True]
        assert seq[1].T_world_camera is None and seq[0].T_world_camera is not None
        assert bool(torch.isnan(seq.gt_poses[1]).all())

    def test_without_ground_truth(self, synthetic):
        root, _ = synthetic
        (root / "groundtruth.txt").unlink()
        seq = TUMSequence(root)
        assert seq.gt_poses is None and not seq.gt_complete and seq[0].T_world_camera is None

    def test_offset(self, synthetic):
        root, truth = synthetic
        depth_txt = root / "depth.txt"
        lines = [f"{t + 1.0:.6f} {n}" for t, n in zip(truth["depth_t"], truth["depth_names"], strict=True)]
        depth_txt.write_text("\n".join(lines) + "\n")
        with pytest.raises(DataError, match="no rgb/depth pairs"):
            TUMSequence(root)
        seq = TUMSequence(root, offset=-1.0)
        assert len(seq) == N and torch.equal(seq[2].rgb, torch.from_numpy(truth["rgb"][2]))

    def test_max_difference(self, synthetic):
        root, _ = synthetic  # depth is 4 ms after rgb
        with pytest.raises(DataError, match="no rgb/depth pairs within max_difference=0.003"):
            TUMSequence(root, max_difference=0.003)

    def test_unpaired_images_are_dropped(self, synthetic):
        root, truth = synthetic
        (root / "depth.txt").write_text(
            "".join(f"{t:.6f} {n}\n" for t, n in list(zip(truth["depth_t"], truth["depth_names"], strict=True))[1:])
        )
        seq = TUMSequence(root)
        assert len(seq) == N - 1 and seq[0].timestamp == float(np.round(truth["rgb_t"][1], 6))

    @pytest.mark.parametrize("intrinsics", ["default", "fr2"])
    def test_explicit_preset_needs_640x480(self, synthetic, intrinsics):
        match = rf"intrinsics='{intrinsics}': the TUM presets are for 640x480.*40x30"
        with pytest.raises(DataError, match=match):
            TUMSequence(synthetic[0], intrinsics=intrinsics)

    def test_explicit_K_overrides_camera_json(self, synthetic):
        K = torch.tensor([[40.0, 0, 20.0], [0, 41.0, 15.0], [0, 0, 1]], dtype=torch.float64)
        seq = TUMSequence(synthetic[0], intrinsics=K.numpy())
        assert torch.equal(seq.K, K) and torch.equal(seq[0].K, K)

    def test_explicit_K_outside_image(self, synthetic):
        K = np.array([[40.0, 0, 60.0], [0, 41.0, 15.0], [0, 0, 1]])
        with pytest.raises(DataError, match=r"intrinsics .*: principal point .* outside the 40x30 image"):
            TUMSequence(synthetic[0], intrinsics=K)

    def test_masks_and_objects_are_optional(self, synthetic):
        root, _ = synthetic
        for p in sorted((root / "masks").iterdir()):
            p.unlink()
        (root / "masks").rmdir()
        shutil.rmtree(root / "objects")
        seq = TUMSequence(root)
        assert not seq.has_masks and seq.instance_classes is None and seq.objects == {}
        assert seq[0].masks is None


class TestMaskFormats:
    """8-bit instance masks (L, P) and a detector's per-frame JSON of classes and scores."""

    @pytest.mark.parametrize("mode", ["L", "P"])
    def test_8_bit_masks_give_the_same_ids(self, synthetic, mode):
        root, truth = synthetic
        for k in range(N):
            im = Image.fromarray(truth["masks"][k].astype(np.uint8), mode="L")
            if mode == "P":
                im = im.convert("P")  # a palette image: the palette index is the id
                assert im.mode == "P"
            im.save(root / _mask(k))
        seq = TUMSequence(root)
        for k in range(N):
            assert torch.equal(seq[k].masks, torch.from_numpy(truth["masks"][k].astype(np.int64)))
        assert seq[0].instance_classes == CLASSES and seq[0].instance_scores == {1: 1.0, 2: 1.0}

    def test_frame_json_gives_classes_and_scores_over_instances_json(self, synthetic):
        root, _ = synthetic
        (root / _frame_json(1)).write_text(json.dumps({"1": {"class": "armchair", "score": 0.25}}))
        seq = TUMSequence(root)
        f0, f1 = seq[0], seq[1]
        assert f0.instance_classes == CLASSES and f0.instance_scores == {1: 1.0, 2: 1.0}
        # id 1 from the frame's JSON, id 2 (not in it) from instances.json
        assert f1.instance_classes == {1: "armchair", 2: "mug"} and f1.instance_scores == {1: 0.25, 2: 1.0}

    def test_instances_json_optional_with_a_json_per_frame(self, synthetic):
        root, truth = synthetic
        (root / "masks/instances.json").unlink()
        for k in range(N):
            ids = sorted(int(v) for v in np.unique(truth["masks"][k]) if v)
            entry = {str(i): {"class": CLASSES[i], "score": 0.5 + 0.1 * i} for i in ids}
            (root / _frame_json(k)).write_text(json.dumps(entry))
        seq = TUMSequence(root)
        assert seq.has_masks and seq.instance_classes is None
        assert seq[3].instance_classes == {1: "chair"} and seq[3].instance_scores == pytest.approx({1: 0.6})
        assert seq[0].instance_scores == pytest.approx({1: 0.6, 2: 0.7})


class TestFloatDepthAndOrder:
    def test_float_depth_in_metres_with_nan_and_inf_as_no_measurement(self, synthetic):
        root, _ = synthetic
        metres = np.full((H, W), 1.25, np.float32)
        metres[0, 0], metres[1, 1], metres[2, 2] = np.nan, np.inf, -np.inf
        _save_float_depth(root, 2, metres)
        seq = TUMSequence(root)
        d = seq[2].depth
        assert d.dtype == torch.float32 and bool(torch.isfinite(d).all())
        assert float(d[0, 0]) == float(d[1, 1]) == float(d[2, 2]) == 0.0
        assert float(d[5, 5]) == 1.25  # metres as stored: the depth factor does not apply

    def test_lists_out_of_order_are_sorted_by_time(self, synthetic):
        root, truth = synthetic
        for name in ("rgb.txt", "depth.txt"):
            lines = (root / name).read_text().splitlines()
            (root / name).write_text("\n".join(lines[:3] + lines[3:][::-1]) + "\n")
        seq = TUMSequence(root)
        np.testing.assert_array_equal(seq.timestamps.numpy(), np.round(truth["rgb_t"], 6))
        assert torch.equal(seq[0].rgb, torch.from_numpy(truth["rgb"][0]))


# ----------------------------------------------------------------------------------------------------------
# Bad input: each raises DataError naming the file
# ----------------------------------------------------------------------------------------------------------


def _save(path: Path, array: np.ndarray) -> None:
    Image.fromarray(array).save(path)


def _drop_key(path: Path, key: str) -> None:
    data = json.loads(path.read_text())
    del data[key]
    path.write_text(json.dumps(data))


def _set_key(path: Path, key: str, value) -> None:
    path.write_text(json.dumps({**json.loads(path.read_text()), key: value}))


def _replace_line(path: Path, lineno: int, text: str) -> None:
    lines = path.read_text().splitlines()
    lines[lineno - 1] = text
    path.write_text("\n".join(lines) + "\n")


def _depth(k: int) -> str:
    return f"depth/{1000.0 + k / 30.0 + 0.004:.6f}.png"


def _rgb(k: int) -> str:
    return f"rgb/{1000.0 + k / 30.0:.6f}.png"


def _mask(k: int) -> str:
    return "masks/" + Path(_depth(k)).name


def _frame_json(k: int) -> str:
    return str(Path(_mask(k)).with_suffix(".json"))


def _depth_tiff(k: int) -> str:
    return str(Path(_depth(k)).with_suffix(".tiff"))


def _save_float_depth(root: Path, k: int, metres: np.ndarray) -> None:
    """Frame ``k``'s depth as a 32-bit float TIFF in metres, listed in depth.txt in place of its PNG."""
    Image.fromarray(metres.astype(np.float32), mode="F").save(root / _depth_tiff(k))
    (root / "depth.txt").write_text((root / "depth.txt").read_text().replace(_depth(k), _depth_tiff(k)))
    (root / _mask(k)).rename(root / "masks" / Path(_depth_tiff(k)).name)


def _corrupt_idat(path: Path) -> None:
    """Scramble the compressed pixels of a PNG, keeping its header and its end chunk."""
    data = bytearray(path.read_bytes())
    i = data.index(b"IDAT") + 8
    data[i : i + 64] = bytes(64)
    path.write_bytes(bytes(data))


# (id, mutation of the folder, regex the message must match, raised on open or on reading frame 2)
BAD_INPUTS = [
    ("no-rgb.txt", lambda r: (r / "rgb.txt").unlink(), r"rgb\.txt: not found", "open"),
    ("no-depth.txt", lambda r: (r / "depth.txt").unlink(), r"depth\.txt: not found", "open"),
    ("empty-rgb.txt", lambda r: (r / "rgb.txt").write_text("# x\n"), r"rgb\.txt: lists no images", "open"),
    (
        "malformed-rgb.txt",
        lambda r: _replace_line(r / "rgb.txt", 5, "1000.066667"),
        r"rgb\.txt:5: expected 'timestamp filename'",
        "open",
    ),
    (
        "listed-image-missing",
        lambda r: (r / _rgb(2)).unlink(),
        re.escape(_rgb(2)) + r": colour image listed in .*rgb\.txt not found",
        "open",
    ),
    (
        "listed-depth-missing",
        lambda r: (r / _depth(1)).unlink(),
        re.escape(_depth(1)) + r": depth image listed in .*depth\.txt not found",
        "open",
    ),
    (
        "unreadable-first-depth",
        lambda r: (r / _depth(0)).write_bytes(b"not a png"),
        re.escape(_depth(0)) + r": cannot read the depth image",
        "open",
    ),
    (
        "unreadable-rgb",
        lambda r: (r / _rgb(2)).write_bytes(b"\x89PNG garbage"),
        re.escape(_rgb(2)) + r": cannot read the colour image",
        "open",
    ),
    (
        "truncated-depth",
        lambda r: (r / _depth(2)).write_bytes((r / _depth(2)).read_bytes()[:200]),
        re.escape(_depth(2)) + r": truncated depth image \(200 bytes, no PNG end chunk\)",
        "open",
    ),
    (
        "corrupt-depth-pixels",
        lambda r: _corrupt_idat(r / _depth(2)),
        re.escape(_depth(2)) + r": cannot read the depth image",
        "frame",
    ),
    (
        "8-bit-depth-first",
        lambda r: _save(r / _depth(0), np.zeros((H, W), np.uint8)),
        re.escape(_depth(0) + ": expected 16-bit depth, got 8-bit"),
        "open",
    ),
    (
        "8-bit-depth",
        lambda r: _save(r / _depth(2), np.zeros((H, W), np.uint8)),
        re.escape(_depth(2) + ": expected 16-bit depth, got 8-bit"),
        "open",
    ),
    (
        "colour-depth",
        lambda r: _save(r / _depth(2), np.zeros((H, W, 3), np.uint8)),
        re.escape(_depth(2) + ": expected 16-bit depth, got mode RGB"),
        "open",
    ),
    (
        "negative-float-depth",
        lambda r: _save_float_depth(r, 2, np.full((H, W), -1.0, np.float32)),
        re.escape(_depth_tiff(2)) + r": expected depth >= 0 in metres",
        "frame",
    ),
    (
        "sizes-differ-first",
        lambda r: _save(r / _rgb(0), np.zeros((H, W + 2, 3), np.uint8)),
        re.escape(_rgb(0)) + r" is 42x30 but .*" + re.escape(_depth(0)) + " is 40x30",
        "open",
    ),
    (
        "sizes-differ",
        lambda r: _save(r / _depth(2), np.zeros((H - 1, W), np.uint16)),
        re.escape(_rgb(2)) + r" is 40x30 but .*" + re.escape(_depth(2)) + " is 40x29",
        "open",
    ),
    (
        "size-changes",
        lambda r: (
            _save(r / _depth(2), np.zeros((H - 1, W), np.uint16)),
            _save(r / _rgb(2), np.zeros((H - 1, W, 3), np.uint8)),
        ),
        re.escape(_depth(2)) + r": is 40x29, expected 40x30 like the first frame",
        "open",
    ),
    (
        "repeated-timestamp",
        lambda r: _replace_line(r / "rgb.txt", 5, f"1000.000000 {_rgb(1)}"),
        r"rgb\.txt:5: timestamp 1000\.000000 repeats line 4",
        "open",
    ),
    (
        "binary-depth.txt",
        lambda r: (r / "depth.txt").write_bytes(b"\xff\xfe\x00garbage\x80\x81\n"),
        r"depth\.txt:1: not a text file",
        "open",
    ),
    (
        "depth.txt-folder",
        lambda r: ((r / "depth.txt").unlink(), (r / "depth.txt").mkdir()),
        r"depth\.txt: is a folder, expected a text file",
        "open",
    ),
    (
        "depth-png-folder",
        lambda r: ((r / _depth(1)).unlink(), (r / _depth(1)).mkdir()),
        re.escape(_depth(1)) + r": is a folder, expected a depth image",
        "open",
    ),
    (
        "no-association",
        lambda r: (r / "depth.txt").write_text(f"2000.0 {_depth(0)}\n2001.0 {_depth(1)}\n"),
        r"rgb\.txt, .*depth\.txt: no rgb/depth pairs within max_difference=0\.02 s .*"
        r"rgb\.txt spans \[1000\.000000, 1000\.100000\] s, depth\.txt spans \[2000\.000000, 2001\.000000\] s",
        "open",
    ),
    (
        "malformed-groundtruth",
        lambda r: _replace_line(r / "groundtruth.txt", 4, "1000.0323 1 2 3 0 0 1"),
        r"groundtruth\.txt:4: expected 8 numbers",
        "open",
    ),
    (
        "malformed-object-groundtruth",
        lambda r: _replace_line(r / "objects/2/groundtruth.txt", 2, "1000.0656 1 2 3 a b c d"),
        r"objects/2/groundtruth\.txt:2: expected 8 numbers",
        "open",
    ),
    (
        "cx-outside",
        lambda r: _set_key(r / "camera.json", "cx", 45.0),
        r"camera\.json: principal point \(cx=45\.0, cy=14\.75\) lies outside the 40x30 image",
        "open",
    ),
    (
        "camera.json-size",
        lambda r: (_set_key(r / "camera.json", "width", 80), _set_key(r / "camera.json", "height", 60)),
        r"camera\.json: says 80x60, but .*" + re.escape(_depth(0)) + " is 40x30",
        "open",
    ),
    (
        "camera.json-missing-fy",
        lambda r: _drop_key(r / "camera.json", "fy"),
        r"camera\.json: missing key\(s\) 'fy'",
        "open",
    ),
    (
        "no-intrinsics",
        lambda r: (r / "camera.json").unlink(),
        r"synthetic_seq: no camera\.json, and the folder name 'synthetic_seq' names no TUM camera .*"
        r"add camera\.json .* or pass intrinsics=",
        "open",
    ),
    (
        "no-instances.json",
        lambda r: (r / "masks/instances.json").unlink(),
        r"masks/instances\.json: not found",
        "open",
    ),
    (
        "instances.json-bad-key",
        lambda r: (r / "masks/instances.json").write_text('{"chair": 1}'),
        r"masks/instances\.json: key 'chair' is not an instance id",
        "open",
    ),
    (
        "mask-missing",
        lambda r: (r / _mask(2)).unlink(),
        re.escape(_mask(2)) + r": instance mask of frame 2 .* not found",
        "open",
    ),
    (
        "mask-colour",
        lambda r: _save(r / _mask(2), np.zeros((H, W, 3), np.uint8)),
        re.escape(_mask(2) + ": expected an 8- or 16-bit instance mask") + r".*got mode RGB",
        "open",
    ),
    (
        "mask-size",
        lambda r: _save(r / _mask(2), np.zeros((H, W - 1), np.uint16)),
        re.escape(_mask(2)) + r": is 39x30, expected 40x30",
        "open",
    ),
    (
        "frame-json-garbage",
        lambda r: (r / _frame_json(1)).write_text("{not json"),
        re.escape(_frame_json(1)) + r": not valid JSON",
        "open",
    ),
    (
        "frame-json-score",
        lambda r: (r / _frame_json(1)).write_text('{"1": {"class": "chair", "score": 1.5}}'),
        re.escape(_frame_json(1)) + r": id 1: 'score' must be a number in \[0, 1\], got 1\.5",
        "open",
    ),
    (
        "frame-json-no-class",
        lambda r: (r / _frame_json(1)).write_text('{"1": {"score": 0.5}}'),
        re.escape(_frame_json(1)) + r": id 1: expected \{\"class\"",
        "open",
    ),
    (
        "frame-json-bad-id",
        lambda r: (r / _frame_json(1)).write_text('{"0": {"class": "chair"}}'),
        re.escape(_frame_json(1)) + r": key '0' is not an instance id",
        "open",
    ),
    (
        "frame-json-missing-id",
        lambda r: (
            (r / "masks/instances.json").unlink(),
            [(r / _frame_json(k)).write_text('{"1": {"class": "chair"}, "2": {"class": "chair"}}') for k in range(N)],
            _save(r / _mask(2), np.full((H, W), 9, np.uint16)),
        ),
        re.escape(_mask(2)) + r": instance id\(s\) \[9\] are not listed in .*" + re.escape(_frame_json(2)) + "$",
        "frame",
    ),
    (
        "no-instances.json-nor-frame-json",
        lambda r: ((r / "masks/instances.json").unlink(), (r / _frame_json(0)).write_text('{"1": {"class": "c"}}')),
        r"masks/instances\.json: not found, and .*" + re.escape(_frame_json(1)) + r" \(frame 1\) neither",
        "open",
    ),
    (
        "mask-unknown-id",
        lambda r: _save(r / _mask(2), np.full((H, W), 9, np.uint16)),
        re.escape(_mask(2)) + r": instance id\(s\) \[9\] are not listed in .*instances\.json",
        "frame",
    ),
    (
        "object-meta-missing",
        lambda r: (r / "objects/1/meta.json").unlink(),
        r"objects/1/meta\.json: not found",
        "open",
    ),
    (
        "object-mesh-missing",
        lambda r: (r / "objects/2/mesh.ply").unlink(),
        r"objects/2/mesh\.ply: not found",
        "open",
    ),
    (
        "object-groundtruth-missing",
        lambda r: (r / "objects/2/groundtruth.txt").unlink(),
        r"objects/2/groundtruth\.txt: not found",
        "open",
    ),
    (
        "object-meta-key",
        lambda r: _drop_key(r / "objects/1/meta.json", "scale"),
        r"objects/1/meta\.json: missing key\(s\) 'scale'",
        "open",
    ),
    (
        "object-meta-scale",
        lambda r: _set_key(r / "objects/1/meta.json", "scale", -1),
        r"objects/1/meta\.json: 'scale' must be a positive number",
        "open",
    ),
    (
        "object-class-mismatch",
        lambda r: _set_key(r / "objects/1/meta.json", "class", "table"),
        r"objects/1/meta\.json: class 'table' differs from .*instances\.json's 'chair' for id 1",
        "open",
    ),
    (
        "object-not-in-instances",
        lambda r: (r / "objects/2").rename(r / "objects/5"),
        r"objects/5: object id 5 is not listed in .*instances\.json",
        "open",
    ),
    (
        "object-folder-name",
        lambda r: (r / "objects/2").rename(r / "objects/mug"),
        r"objects/mug: expected object folders named by their instance id",
        "open",
    ),
]


class TestBadInput:
    @pytest.mark.parametrize("mutate, match, when", [b[1:] for b in BAD_INPUTS], ids=[b[0] for b in BAD_INPUTS])
    def test_names_the_file(self, synthetic, mutate, match, when):
        root, _ = synthetic
        mutate(root)
        if when == "open":
            with pytest.raises(DataError, match=match):
                TUMSequence(root)
        else:
            seq = TUMSequence(root)
            seq[1]  # the other frames still read
            with pytest.raises(DataError, match=match):
                seq[2]

    def test_missing_folder(self, tmp_path):
        with pytest.raises(DataError, match=re.escape(f"{tmp_path / 'nope'}: TUM sequence folder not found")):
            TUMSequence(tmp_path / "nope")

    def test_file_instead_of_folder(self, tmp_path):
        (tmp_path / "seq.txt").write_text("")
        with pytest.raises(DataError, match=r"seq\.txt: expected a TUM sequence folder"):
            TUMSequence(tmp_path / "seq.txt")

    def test_data_error_is_a_value_error(self):
        assert issubclass(DataError, ValueError)

    @pytest.mark.parametrize(
        "kwargs, match",
        [({"max_difference": 0.0}, "max_difference"), ({"depth_factor": -1.0}, "depth_factor")],
    )
    def test_bad_arguments(self, synthetic, kwargs, match):
        with pytest.raises(ValueError, match=match):
            TUMSequence(synthetic[0], **kwargs)
