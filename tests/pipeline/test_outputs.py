"""The run's outputs: MapWriter (round trips through the TUM reader, atomic writes, empty meshes, meta.json,
flushing on Ctrl-C), the Timer (with a fake clock), and summary.png (layout, and meshes where they should be)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image
from scipy.spatial.transform import Rotation

import objmap.pipeline.outputs as outputs
from objmap.data.tum import read_tum_trajectory
from objmap.pipeline.outputs import MapState, MapWriter, ObjectRecord, write_json_atomic
from objmap.pipeline.summary import (
    SUMMARY_SIZE,
    SummaryObject,
    render_objects,
    summary_objects,
    top_down_camera,
    write_summary_png,
)
from objmap.pipeline.timing import Timer
from objmap.world.render import default_intrinsics


def rigid(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = rng.normal(size=3)
    return T


def make_state(n_frames: int = 6) -> MapState:
    state = MapState()
    for i in range(n_frames):
        state.add_camera_pose(i, 100.0 + i / 30, rigid(i))
    chair = state.add_object(ObjectRecord(3, "chair", 0.8, status="tracked"))
    for i in (1, 2, 4):
        chair.add_pose(i, 100.0 + i / 30, rigid(100 + i))
    chair.mesh_tsdf = trimesh.creation.box(extents=(1.0, 0.5, 0.7))
    chair.mesh_completed = trimesh.creation.icosphere(subdivisions=1)
    other = state.add_object(ObjectRecord(7, "chair", 1.1, status="lost", extra={"last_iou": 0.42}))
    other.add_pose(5, 100.0 + 5 / 30, rigid(205))
    other.mesh_tsdf = trimesh.Trimesh()  # empty: nothing fused yet
    return state


def tmp_files(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if p.name.endswith(".tmp")]


class TestMapWriter:
    def test_round_trip(self, tmp_path):
        state = make_state()
        MapWriter(tmp_path).flush(state)
        t, T = read_tum_trajectory(tmp_path / "camera.txt")
        _, t_ref, T_ref = state.camera_poses()
        np.testing.assert_array_equal(t, t_ref)  # shortest round-trip repr: bit for bit
        np.testing.assert_allclose(T, T_ref, atol=1e-12)
        t, T = read_tum_trajectory(tmp_path / "objects" / "3" / "trajectory.txt")
        np.testing.assert_array_equal(t, [100.0 + i / 30 for i in (1, 2, 4)])
        np.testing.assert_allclose(T, np.stack([rigid(101), rigid(102), rigid(104)]), atol=1e-12)
        mesh = trimesh.load(tmp_path / "objects" / "3" / "mesh_tsdf.ply", process=False)
        np.testing.assert_allclose(mesh.vertices, state.objects[3].mesh_tsdf.vertices, atol=1e-6)
        np.testing.assert_array_equal(mesh.faces, state.objects[3].mesh_tsdf.faces)
        assert (tmp_path / "objects" / "3" / "mesh_completed.ply").is_file()
        assert tmp_files(tmp_path) == []

    def test_evo_reads_the_trajectories(self, tmp_path):
        file_interface = pytest.importorskip("evo.tools.file_interface")
        state = make_state()
        MapWriter(tmp_path).flush(state)
        traj = file_interface.read_tum_trajectory_file(str(tmp_path / "camera.txt"))
        np.testing.assert_allclose(traj.poses_se3, state.camera_poses()[2], atol=1e-12)

    def test_meta(self, tmp_path):
        MapWriter(tmp_path).flush(make_state())
        meta = json.loads((tmp_path / "objects" / "3" / "meta.json").read_text())
        assert meta["id"] == 3 and meta["class"] == "chair" and meta["scale"] == 0.8
        assert (meta["first_frame"], meta["last_frame"], meta["n_frames"]) == (1, 4, 3)
        assert meta["first_timestamp"] == 100.0 + 1 / 30 and meta["last_timestamp"] == 100.0 + 4 / 30
        assert meta["status"] == "tracked" and meta["trajectory"] == "trajectory.txt"
        box = trimesh.creation.box()
        assert meta["meshes"]["mesh_tsdf"] == {
            "file": "mesh_tsdf.ply",
            "vertices": len(box.vertices),
            "faces": len(box.faces),
            "written_at_frame": 4,
        }
        meta = json.loads((tmp_path / "objects" / "7" / "meta.json").read_text())
        assert meta["status"] == "lost" and meta["last_iou"] == 0.42 and meta["n_frames"] == 1

    def test_empty_and_missing_meshes_are_not_written(self, tmp_path):
        MapWriter(tmp_path).flush(make_state())
        d = tmp_path / "objects" / "7"
        assert not (d / "mesh_tsdf.ply").exists() and not (d / "mesh_completed.ply").exists()
        meta = json.loads((d / "meta.json").read_text())
        assert meta["meshes"]["mesh_tsdf"]["file"] is None and "empty" in meta["meshes"]["mesh_tsdf"]["reason"]
        assert "not available" in meta["meshes"]["mesh_completed"]["reason"]

    def test_non_finite_mesh_is_not_written(self, tmp_path):
        state = make_state()
        bad = trimesh.creation.box()
        bad.vertices[0, 0] = np.nan
        state.objects[7].mesh_completed = bad
        MapWriter(tmp_path).flush(state)
        assert not (tmp_path / "objects" / "7" / "mesh_completed.ply").exists()
        meta = json.loads((tmp_path / "objects" / "7" / "meta.json").read_text())
        assert "non-finite" in meta["meshes"]["mesh_completed"]["reason"]

    def test_a_mesh_that_became_empty_keeps_the_last_file(self, tmp_path):
        state = make_state()
        w = MapWriter(tmp_path)
        w.flush(state)
        before = (tmp_path / "objects" / "3" / "mesh_tsdf.ply").read_bytes()
        state.objects[3].mesh_tsdf = trimesh.Trimesh()
        w.flush(state)
        assert (tmp_path / "objects" / "3" / "mesh_tsdf.ply").read_bytes() == before
        info = json.loads((tmp_path / "objects" / "3" / "meta.json").read_text())["meshes"]["mesh_tsdf"]
        assert info["stale"] is True and info["file"] == "mesh_tsdf.ply" and "empty" in info["reason"]

    def test_atomic_write_failure_keeps_previous_files(self, tmp_path, monkeypatch):
        state = make_state()
        w = MapWriter(tmp_path)
        state.metrics = {"camera_ate": 0.01}
        w.flush(state)
        paths = [
            tmp_path / "objects" / "3" / "mesh_tsdf.ply",
            tmp_path / "metrics.json",
            tmp_path / "objects" / "3" / "meta.json",
        ]
        before = {p: p.read_bytes() for p in paths}

        def half_then_fail(f, data):
            f.write(data[: len(data) // 2])
            raise OSError("disk full")

        monkeypatch.setattr(outputs, "_write_all", half_then_fail)
        state.objects[3].mesh_tsdf = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
        state.metrics = {"camera_ate": 0.02}
        with pytest.raises(OSError, match="disk full"):
            w.flush(state)
        with pytest.raises(OSError, match="disk full"):
            write_json_atomic(tmp_path / "metrics.json", {"camera_ate": 0.03})
        assert {p: p.read_bytes() for p in paths} == before
        assert tmp_files(tmp_path) == []
        monkeypatch.undo()
        w.flush(state)  # and the next flush writes the new versions
        assert json.loads((tmp_path / "metrics.json").read_text()) == {"camera_ate": 0.02}
        mesh = trimesh.load(tmp_path / "objects" / "3" / "mesh_tsdf.ply", process=False)
        assert np.abs(mesh.vertices).max() == pytest.approx(1.0)

    def test_ctrl_c_leaves_the_frames_done(self, tmp_path):
        w = MapWriter(tmp_path, flush_every=5)
        state = MapState()
        obj = state.add_object(ObjectRecord(1, "chair", 1.0))
        prepared = []
        with pytest.raises(KeyboardInterrupt):
            with w.autoflush(lambda: state, prepare=lambda s: prepared.append(s.frames_done)):
                for i in range(100):
                    if i == 7:
                        raise KeyboardInterrupt
                    state.add_camera_pose(i, i / 30, rigid(i))
                    obj.add_pose(i, i / 30, rigid(50 + i))
                    obj.mesh_tsdf = trimesh.creation.box(extents=(1.0, 1.0, 0.1 + 0.1 * i))
                    w.step(state, prepare=lambda s: prepared.append(s.frames_done))
        assert prepared == [5, 7]  # the periodic flush after frame 5, the final one at the interrupt
        assert len(read_tum_trajectory(tmp_path / "camera.txt")[0]) == 7
        t, T = read_tum_trajectory(tmp_path / "objects" / "1" / "trajectory.txt")
        assert len(t) == 7 and np.allclose(T[-1], rigid(56), atol=1e-12)
        mesh = trimesh.load(tmp_path / "objects" / "1" / "mesh_tsdf.ply", process=False)
        assert np.ptp(mesh.vertices[:, 2]) == pytest.approx(0.7)  # the mesh of the last frame done
        assert json.loads((tmp_path / "objects" / "1" / "meta.json").read_text())["last_frame"] == 6

    def test_a_crash_is_flushed_and_re_raised(self, tmp_path):
        w = MapWriter(tmp_path, flush_every=100)
        state = make_state(3)
        with pytest.raises(RuntimeError, match="boom"):
            with w.autoflush(lambda: state):
                raise RuntimeError("boom")
        assert w.n_flushes == 1 and len(read_tum_trajectory(tmp_path / "camera.txt")[0]) == 3

    def test_step_flushes_every_n(self, tmp_path):
        w = MapWriter(tmp_path, flush_every=3)
        state = make_state()
        assert [w.step(state) for _ in range(7)] == [False, False, True, False, False, True, False]
        assert w.n_flushes == 2

    def test_removed_object_folder_is_removed(self, tmp_path):
        state = make_state()
        w = MapWriter(tmp_path)
        w.flush(state)
        assert (tmp_path / "objects" / "7").is_dir()
        del state.objects[7]
        w.flush(state)
        assert not (tmp_path / "objects" / "7").exists() and (tmp_path / "objects" / "3").is_dir()

    def test_metrics_and_timing(self, tmp_path):
        state = make_state()
        state.metrics = {"camera": {"ate": np.float64(0.012), "rpe": float("nan")}, "n": np.int64(3)}
        timer = Timer()
        with timer.frame(0):
            with timer("segmentation"):
                pass
        state.timing = timer
        MapWriter(tmp_path).flush(state)
        assert json.loads((tmp_path / "metrics.json").read_text()) == {"camera": {"ate": 0.012, "rpe": None}, "n": 3}
        timing = json.loads((tmp_path / "timing.json").read_text())
        assert timing["n_frames"] == 1 and "segmentation" in timing["summary"]

    def test_poses_are_checked_at_the_door(self):
        rec = ObjectRecord(1, "chair", 1.0)
        sim3 = rigid(0)
        sim3[:3, :3] *= 2.0
        with pytest.raises(ValueError, match="object 1: T_world_object: expected a rigid transform"):
            rec.add_pose(0, 0.0, sim3)
        with pytest.raises(ValueError, match="finite"):
            rec.add_pose(0, 0.0, np.full((4, 4), np.nan))
        with pytest.raises(ValueError, match=r"\(4, 4\)"):
            rec.add_pose(0, 0.0, np.eye(3))
        with pytest.raises(ValueError, match="scale"):
            ObjectRecord(1, "chair", 0.0)
        with pytest.raises(ValueError, match="id"):
            ObjectRecord(0, "chair", 1.0)
        # float32 round-off is projected back onto SO(3).
        T32 = torch.tensor(rigid(1), dtype=torch.float32)
        rec.add_pose(0, 0.0, T32)
        R = rec.trajectory[0][1][:3, :3]
        assert np.abs(R.T @ R - np.eye(3)).max() < 1e-12
        np.testing.assert_allclose(rec.trajectory[0][1], rigid(1), atol=1e-6)
        assert MapState().frames_done == 0
        with pytest.raises(ValueError, match="already in the map"):
            s = MapState()
            s.add_object(ObjectRecord(1, "chair", 1.0))
            s.add_object(ObjectRecord(1, "chair", 1.0))

    def test_pose_at(self):
        rec = ObjectRecord(1, "chair", 1.0, trajectory={2: (0.1, rigid(2)), 5: (0.2, rigid(5))})
        assert rec.pose_at(1) is None
        np.testing.assert_array_equal(rec.pose_at(4), rigid(2))
        np.testing.assert_array_equal(rec.pose_at(None), rigid(5))


class TestTimer:
    def fake_clock(self, steps):
        it = iter(np.cumsum([0.0, *steps]))
        return lambda: float(next(it))

    def test_nested_and_repeated(self):
        # Clock readings in order: frame start, seg in/out, cam in, icp in/out, cam out, obj in/out x2, frame end.
        t = Timer(clock=self.fake_clock([1, 2, 1, 1, 3, 1, 1, 4, 1, 2, 1]))
        with t.frame(0):
            with t("segmentation"):
                pass
            with t("camera_tracking"):
                with t("icp"):
                    pass
            for _ in range(2):
                with t("object_tracking"):
                    pass
        c = t.frames[0]
        assert c == {"segmentation": 2, "camera_tracking/icp": 3, "camera_tracking": 5, "object_tracking": 6}
        assert t.frame_totals[0] == 18  # the last reading minus the first: every step
        assert t.components == ["segmentation", "camera_tracking", "camera_tracking/icp", "object_tracking"]

    def test_summary(self):
        t = Timer()
        for i, (a, b) in enumerate([(0.1, 0.5), (0.3, 0.2), (0.2, 0.9)]):
            t.add("segmentation", a, frame=i)
            t.add("camera_tracking", b, frame=i)
        t.add("load_weights", 2.0)
        s = t.summary()
        assert s["segmentation"]["mean"] == pytest.approx(0.2) and s["segmentation"]["median"] == pytest.approx(0.2)
        assert s["camera_tracking"]["max"] == pytest.approx(0.9) and s["camera_tracking"]["frames"] == 3
        assert s["total"]["sum"] == pytest.approx(2.2) and s["total"]["max"] == pytest.approx(1.1)
        assert s["segmentation"]["share"] == pytest.approx(0.6 / 2.2)
        d = json.loads(t.to_json())
        assert d["n_frames"] == 3 and d["other"] == {"load_weights": 2.0}
        assert d["per_frame"][1] == {
            "index": 1,
            "total": pytest.approx(0.5),
            "components": {"segmentation": 0.3, "camera_tracking": 0.2},
        }
        table = t.table()
        assert "camera_tracking" in table and "total per frame" in table and "load_weights" in table
        row = next(line for line in table.splitlines() if line.startswith("camera_tracking"))
        assert row.split()[1:5] == ["3", "533.3", "500.0", "900.0"]

    def test_misuse(self):
        t = Timer()
        with pytest.raises(RuntimeError, match="do not nest"):
            with t.frame(0):
                with t.frame(1):
                    pass
        with pytest.raises(ValueError, match="without '/'"):
            with t("a/b"):
                pass
        with pytest.raises(ValueError, match="seconds"):
            t.add("x", math.nan)

    def test_real_clock(self):
        t = Timer()
        with t.frame(3):
            with t("work"):
                sum(range(10000))
        assert 0 < t.frames[3]["work"] <= t.frame_totals[3]


# ---------------------------------------------------------------------------------------------- summary
W, H = 160, 120


def cube_at(oid: int, x: float, z: float, size: float = 0.5, y: float = 0.0) -> SummaryObject:
    T = np.eye(4)
    T[:3, 3] = [x, y, z]
    return SummaryObject(oid, "chair", trimesh.creation.box(extents=(1.0, 1.0, 1.0)), T, size, T[None])


class TestSummary:
    def test_render_objects_footprint(self):
        # A cube of side 0.5 centred 2 m in front of the camera: its silhouette is its front face at z = 1.75.
        K = default_intrinsics(W, H)
        rgb, inst = render_objects([cube_at(4, 0.0, 2.0)], K, np.eye(4), W, H)
        f, cx, cy = K[0, 0], K[0, 2], K[1, 2]
        half = f * 0.25 / 1.75
        u, v = np.meshgrid(np.arange(W), np.arange(H))
        inside = (np.abs(u - cx) < half - 1) & (np.abs(v - cy) < half - 1)
        outside = (np.abs(u - cx) > half + 1) | (np.abs(v - cy) > half + 1)
        assert (inst[inside] == 4).all() and (rgb[inside].max(axis=1) > 0).all()
        assert (inst[outside] == 0).all() and (rgb[outside] == 0).all()

    def test_nothing_to_render(self):
        rgb, inst = render_objects(
            [SummaryObject(1, "chair", None, None, 1.0)], default_intrinsics(W, H), np.eye(4), W, H
        )
        assert rgb.shape == (H, W, 3) and not rgb.any() and not inst.any()

    def test_top_down_orientation(self):
        # First camera = the world (OpenCV: y down, z forward). A cube ahead and a cube to the right of it:
        # from above, "ahead" is up the image and "right" is right.
        cams = np.eye(4)[None]
        objs = [cube_at(1, 0.0, 3.0), cube_at(2, 1.0, 2.0)]
        K, T, right, fwd = top_down_camera(objs, cams, W, H)
        np.testing.assert_allclose(right, [1, 0, 0], atol=1e-12)
        np.testing.assert_allclose(fwd, [0, 0, 1], atol=1e-12)
        np.testing.assert_allclose(T[:3, 2], [0, 1, 0], atol=1e-12)  # looking down (world +y is down)
        _, inst = render_objects(objs, K, T, W, H)
        v1, u1 = np.nonzero(inst == 1)
        v2, u2 = np.nonzero(inst == 2)
        assert len(u1) and len(u2)
        assert v1.mean() < v2.mean() and u2.mean() > u1.mean()
        # Everything is framed: no object touches the image border.
        assert not inst[0].any() and not inst[-1].any() and not inst[:, 0].any() and not inst[:, -1].any()

    def test_png_layout(self, tmp_path):
        rng = np.random.default_rng(0)
        rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
        inst = np.zeros((H, W), np.int64)
        inst[40:80, 60:100] = 1
        cams = np.stack([rigid(0) * 0 + np.eye(4)] * 2)
        cams[1, :3, 3] = [0.1, 0.0, 0.0]
        K = default_intrinsics(W, H)
        obj = cube_at(1, 0.0, 2.0)._replace(trajectory=None)
        a = write_summary_png(tmp_path / "a.png", rgb, inst, [obj], K, np.eye(4), cams, title="frame 0")
        b = write_summary_png(tmp_path / "b.png", rgb, inst, [], K, np.eye(4), cams, title="frame 0")
        with Image.open(a) as im:
            assert im.format == "PNG" and im.size == SUMMARY_SIZE
            pa = np.asarray(im.convert("RGB"), dtype=np.int64)
        with Image.open(b) as im:
            pb = np.asarray(im.convert("RGB"), dtype=np.int64)
        diff = np.abs(pa - pb).sum(axis=2) > 0
        h, w = SUMMARY_SIZE[1] // 2, SUMMARY_SIZE[0] // 2
        # The mesh shows in the camera view (top right) and the top view (bottom left), nowhere else.
        assert diff[:h, w:].sum() > 1000 and diff[h:, :w].sum() > 1000
        assert diff[:h, :w].sum() == 0 and diff[h:, w:].sum() == 0
        # In the camera view it sits at the panel's centre, like the cube in the frame (centred, 2 m away).
        ys, xs = np.nonzero(diff[:h, w:])
        assert abs(xs.mean() - w / 2) < 0.1 * w
        assert tmp_files(tmp_path) == []

    def test_from_records_and_detections(self, tmp_path):
        from objmap.segmentation import Detections

        state = make_state()
        objs = summary_objects(state.objects, frame_index=3)
        by_id = {o.id: o for o in objs}
        assert by_id[3].mesh is state.objects[3].mesh_completed  # the completed mesh is preferred
        np.testing.assert_array_equal(by_id[3].T_world_object, rigid(102))  # last pose up to frame 3
        assert by_id[7].mesh is None and by_id[7].T_world_object is None  # empty mesh, not seen yet
        masks = torch.zeros(2, H, W, dtype=torch.bool)
        masks[0, 10:30, 10:30] = True
        masks[1, 50:90, 80:120] = True
        det = Detections(masks, ["chair", "person"], torch.tensor([0.9, 0.7]))
        cams = state.camera_poses()[2]
        p = write_summary_png(
            tmp_path / "s.png", np.zeros((H, W, 3), np.uint8), det, objs, default_intrinsics(W, H), cams[3], cams
        )
        with Image.open(p) as im:
            assert im.size == SUMMARY_SIZE
        with pytest.raises(ValueError, match=r"masks: expected masks of size \[121, 160\] like rgb, got \[120, 160\]"):
            write_summary_png(
                tmp_path / "x.png", np.zeros((H + 1, W, 3), np.uint8), det, [], default_intrinsics(W, H), cams[0], cams
            )
