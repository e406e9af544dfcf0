"""The synthetic sequence writer: its ground truth checked against the images it wrote.

Small sequences (a few frames, 160x120, coarse chair meshes) keep this fast; noise is off wherever geometry is
compared to 1 mm.
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh

from objmap.data.tum import TUMSequence
from objmap.world.make_sequence import UsageError, parse_args
from objmap.world.sequence import (
    PRESETS,
    chair_trajectories,
    cluttered_preset,
    default_chair_models,
    demo_preset,
    long_preset,
    reconstruction_preset,
    simulate,
    tracking_preset,
    write_sequence,
)

VOXEL = 1.0 / 64  # coarse chair meshes: the checks compare against the same mesh, so its detail is irrelevant


def _small(cfg, **kw):
    base = dict(frames=5, width=160, height=120, noise=False, chair_voxel=VOXEL)
    base.update(kw)
    return replace(cfg, **base)


@pytest.fixture(scope="module")
def single(tmp_path_factory) -> Path:
    """One moving chair (no person), a hand-held camera: every chair pixel is unoccluded."""
    cfg = _small(tracking_preset(), seed=3, frames=6, camera_motion="handheld", jitter_m=0.03, jitter_deg=2.0)
    return write_sequence(cfg, tmp_path_factory.mktemp("seq") / "single")


@pytest.fixture(scope="module")
def multi(tmp_path_factory) -> Path:
    """The demo: three chairs, one moving in front of the others, a person, an orbiting camera."""
    cfg = _small(demo_preset(), seed=5, frames=5, orbit_deg_per_frame=3.0)
    return write_sequence(cfg, tmp_path_factory.mktemp("seq") / "multi")


def _read_png(path: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        return np.array(im)


def _rays(seq: TUMSequence) -> np.ndarray:
    """Camera-frame rays with unit z per pixel :math:`(H, W, 3)`."""
    u, v = np.meshgrid(np.arange(seq.width, dtype=np.float64), np.arange(seq.height, dtype=np.float64))
    K = seq.K.numpy()
    return np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)


def _sim3(obj, i: int) -> np.ndarray:
    return obj.T_world_canonical[i].numpy()


class TestLayout:
    @pytest.mark.parametrize("which", ["single", "multi"])
    def test_reads_back(self, which, request):
        root = request.getfixturevalue(which)
        seq = TUMSequence(root)
        n = json.loads((root / "sequence.json").read_text())["frames"]
        assert len(seq) == n and seq.gt_complete and seq.has_masks
        cam = json.loads((root / "camera.json").read_text())
        assert set(cam) == {"width", "height", "fx", "fy", "cx", "cy", "depth_factor"}
        assert (cam["width"], cam["height"], cam["depth_factor"]) == (160, 120, 5000)
        K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]])
        np.testing.assert_array_equal(seq.K.numpy(), K)
        np.testing.assert_allclose(seq.gt_poses[0].numpy(), np.eye(4), atol=1e-12)  # world = first camera
        for i in range(len(seq)):
            f = seq[i]
            assert f.rgb.shape == (120, 160, 3) and f.depth.shape == (120, 160) and f.masks.shape == (120, 160)
            assert (root / "masks" / seq.depth_paths[i].name).is_file()
        assert seq.rgb_paths[0].stem == seq.depth_paths[0].stem  # rgb and depth share a stamp
        for obj in seq.objects.values():
            assert obj.cls == "chair" and obj.source == "procedural_chair" and obj.seed in range(1100, 1200)
            assert len(obj.timestamps) == n and 0.9 <= obj.scale <= 1.3
        assert not (root.parent / (root.name + ".tmp")).exists()

    def test_classes(self, multi):
        seq = TUMSequence(multi)
        assert seq.instance_classes == {1: "chair", 2: "chair", 3: "chair", 4: "human"}
        assert sorted(seq.objects) == [1, 2, 3]  # the articulated person has masks only
        seen = set().union(*(set(np.unique(seq[i].masks.numpy()).tolist()) for i in range(len(seq))))
        assert seen == {0, 1, 2, 3, 4}

    def test_chairs_rest_on_the_floor(self, multi):
        """Every chair's lowest vertex, along its up axis (the room's, as the demo has no tilt), is on one
        common plane, the floor, in every frame."""
        seq = TUMSequence(multi)
        lows = []
        for obj in seq.objects.values():
            mesh = trimesh.load(obj.mesh_path, process=False)
            for i in range(len(seq)):
                S = _sim3(obj, i)
                up = S[:3, 1] / obj.scale
                lows.append(((mesh.vertices @ S[:3, :3].T + S[:3, 3]) @ up).min())
        assert np.ptp(lows) < 1e-6


class TestGeometry:
    @pytest.mark.parametrize("which", ["single", "multi"])
    def test_background_aligns_across_frames(self, which, request):
        """Background depth of frame 0, moved by the ground-truth camera poses, matches frame k's depth."""
        seq = TUMSequence(request.getfixturevalue(which))
        K, rays = seq.K.numpy(), _rays(seq)
        f0 = seq[0]
        d0, m0 = f0.depth.numpy().astype(np.float64), f0.masks.numpy()
        sel = (m0 == 0) & (d0 > 0)
        p_world = (rays[sel] * d0[sel][:, None]) @ seq.gt_poses[0].numpy()[:3, :3].T + seq.gt_poses[0].numpy()[:3, 3]
        errors = []
        for k in range(1, len(seq)):
            fk = seq[k]
            dk, mk = fk.depth.numpy().astype(np.float64), fk.masks.numpy()
            T = np.linalg.inv(seq.gt_poses[k].numpy())
            pc = p_world @ T[:3, :3].T + T[:3, 3]
            z = pc[:, 2]
            u, v = K[0, 0] * pc[:, 0] / z + K[0, 2], K[1, 1] * pc[:, 1] / z + K[1, 2]
            u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
            ok = (z > 0.1) & (u0 >= 0) & (v0 >= 0) & (u0 < seq.width - 1) & (v0 < seq.height - 1)
            u, v, u0, v0, z = u[ok], v[ok], u0[ok], v0[ok], z[ok]
            nb_d = np.stack([dk[v0, u0], dk[v0, u0 + 1], dk[v0 + 1, u0], dk[v0 + 1, u0 + 1]])
            nb_m = np.stack([mk[v0, u0], mk[v0, u0 + 1], mk[v0 + 1, u0], mk[v0 + 1, u0 + 1]])
            good = (nb_m == 0).all(0) & (nb_d > 0).all(0) & (nb_d.max(0) - nb_d.min(0) < 0.03)
            # 1/z is affine in (u, v) on a plane, so bilinear interpolation of inverse depth is exact there
            a, b = u - u0, v - v0
            w = np.stack([(1 - a) * (1 - b), a * (1 - b), (1 - a) * b, a * b])
            z_k = 1.0 / (w / np.where(nb_d > 0, nb_d, 1.0)).sum(0)
            errors.append(np.abs(z_k - z)[good])
            assert good.sum() > 0.2 * sel.sum(), k  # frame k sees much of frame 0's background
        e = np.concatenate(errors)
        assert np.median(e) < 1e-3 and np.percentile(e, 95) < 1e-3, (np.median(e), np.percentile(e, 95))

    def test_masks_are_mesh_reprojections(self, single):
        """The instance mask equals a ray cast of objects/<id>/mesh.ply under its pose (trimesh, independent)."""
        seq = TUMSequence(single)
        (obj,) = seq.objects.values()
        mesh = trimesh.load(obj.mesh_path, process=False)
        rays = _rays(seq).reshape(-1, 3)
        for i in range(len(seq)):
            T_cam = seq.gt_poses[i].numpy()
            placed = mesh.copy()
            placed.apply_transform(np.linalg.inv(T_cam) @ _sim3(obj, i))  # into the camera frame
            dirs = rays / np.linalg.norm(rays, axis=1, keepdims=True)
            hit = placed.ray.intersects_any(np.zeros_like(dirs), dirs).reshape(seq.height, seq.width)
            mask = seq[i].masks.numpy() == obj.id
            iou = (hit & mask).sum() / (hit | mask).sum()
            assert mask.sum() > 200 and iou >= 0.99, (i, iou)

    @pytest.mark.parametrize("which", ["single", "multi"])
    def test_object_depth_lies_on_canonical_mesh(self, which, request):
        seq = TUMSequence(request.getfixturevalue(which))
        rays = _rays(seq)
        for obj in seq.objects.values():
            mesh = trimesh.load(obj.mesh_path, process=False)
            query = trimesh.proximity.ProximityQuery(mesh)
            for i in (0, len(seq) - 1):
                f = seq[i]
                d, m = f.depth.numpy().astype(np.float64), f.masks.numpy()
                sel = (m == obj.id) & (d > 0)
                if sel.sum() < 20:
                    continue
                p_cam = rays[sel] * d[sel][:, None]
                T = seq.gt_poses[i].numpy()
                p_world = p_cam @ T[:3, :3].T + T[:3, 3]
                S_inv = np.linalg.inv(_sim3(obj, i))
                p_can = p_world @ S_inv[:3, :3].T + S_inv[:3, 3]
                idx = np.random.default_rng(0).choice(len(p_can), min(300, len(p_can)), replace=False)
                _, dist, _ = query.on_surface(p_can[idx])
                assert np.max(dist * obj.scale) < 1e-3, (obj.id, i, np.max(dist * obj.scale))

    def test_noise_changes_only_depth(self, tmp_path):
        cfg = _small(tracking_preset(), seed=2, frames=2, width=80, height=60)
        clean = write_sequence(cfg, tmp_path / "clean")
        noisy = write_sequence(replace(cfg, noise=True), tmp_path / "noisy")
        a, b = TUMSequence(clean)[1], TUMSequence(noisy)[1]
        assert (a.rgb == b.rgb).all() and (a.masks == b.masks).all()
        both = (a.depth > 0) & (b.depth > 0)
        diff = (a.depth - b.depth).abs()[both]
        assert 1e-4 < float(diff.median()) < 0.05 and (b.depth == 0).sum() > (a.depth == 0).sum()


class TestMotion:
    def test_mean_steps_match_the_knobs(self):
        offsets, yaw = chair_trajectories(np.random.default_rng(0), 200, 0.02, 3.0, 0.45)
        assert np.linalg.norm(np.diff(offsets, axis=0), axis=1).mean() == pytest.approx(0.02)
        assert np.degrees(np.abs(np.diff(yaw))).mean() == pytest.approx(3.0)
        assert np.abs(offsets).max() < 1.5  # the chair stays near its lane

    def test_tracking_preset_motion(self):
        sim = simulate(replace(tracking_preset(), chair_voxel=VOXEL))
        T = sim.chairs[0].T_room_object
        assert len(T) == 200 and np.allclose(sim.T_room_camera, sim.T_room_camera[0])  # static camera
        step = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
        assert step.mean() == pytest.approx(tracking_preset().trans_per_frame, rel=1e-6)
        # rotation about the vertical only
        np.testing.assert_allclose(T[:, :3, 1], np.tile([0.0, 1.0, 0.0], (200, 1)), atol=1e-12)

    def test_pan_takes_the_chairs_out_of_the_view_and_back(self):
        """The long preset's camera stays where it stands and turns: every chair is in view at frame 0, all are
        out of view at the swing's extremes, and each comes back (chair centres projected with the intrinsics)."""
        sim = simulate(replace(long_preset(), chair_voxel=VOXEL))
        eye = sim.T_room_camera[:, :3, 3]
        np.testing.assert_allclose(eye - eye[0], 0.0, atol=0.05)  # only the hand-held jitter
        W, H = sim.config.width, sim.config.height
        seen = np.zeros((len(sim.chairs), len(eye)), bool)
        for k, c in enumerate(sim.chairs):
            centre = c.T_room_object[:, :3, 3]
            p = np.einsum("nji,nj->ni", sim.T_room_camera[:, :3, :3], centre - eye)  # camera frame
            uv = p[:, :2] / p[:, 2:3] * sim.K[[0, 1], [0, 1]] + sim.K[:2, 2]
            seen[k] = (p[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        assert seen[:, 0].all()
        period = int(sim.config.pan_period)
        for extreme in (period // 4, 3 * period // 4):  # sin = +1 and -1
            assert not seen[:, extreme].any(), extreme
        for k in range(len(sim.chairs)):  # each chair leaves and re-enters at least twice
            assert int((np.diff(seen[k].astype(int)) == 1).sum()) >= 2

    def test_tilted_chairs_stay_on_the_floor(self):
        sim = simulate(replace(tracking_preset(), frames=40, tilt_deg=6.0, chair_voxel=VOXEL))
        c = sim.chairs[0]
        world = np.einsum("nij,vj->nvi", c.T_room_object[:, :3, :3], c.scale * c.mesh.vertices)
        lowest = (world[..., 1] + c.T_room_object[:, None, 1, 3]).min(axis=1)
        np.testing.assert_allclose(lowest, 0.0, atol=1e-12)
        tilt = np.degrees(np.arccos(np.clip(c.T_room_object[:, 1, 1], -1, 1)))
        assert 1.0 < tilt.max() < 10.0

    def test_reconstruction_views(self):
        sim = simulate(replace(reconstruction_preset(), chair_voxel=VOXEL))
        c = sim.chairs[0]
        assert not c.moving and len(sim.T_room_camera) == 50
        target = c.T_room_object[0, :3, 3] + c.T_room_object[0, :3, :3] @ (c.scale * c.mesh.bounds.mean(0))
        eye = sim.T_room_camera[:, :3, 3]
        np.testing.assert_allclose(np.linalg.norm(eye - target, axis=1), 1.6, atol=1e-9)
        z = sim.T_room_camera[:, :3, 2]  # optical axes through the chair's centre
        np.testing.assert_allclose(np.einsum("ni,ni->n", z, (target - eye) / 1.6), 1.0, atol=1e-9)
        az = np.arctan2(eye[:, 0] - target[0], eye[:, 2] - target[2])
        assert np.ptp(np.cos(az)) > 1.9 and np.ptp(np.sin(az)) > 1.9  # all around the chair


class TestDeterminism:
    @staticmethod
    def _files(root: Path) -> dict[str, bytes]:
        return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}

    def test_same_seed_same_bytes(self, tmp_path):
        cfg = _small(tracking_preset(), seed=7, frames=2, width=80, height=60, noise=True, human=True)
        cfg = replace(cfg, camera_motion="handheld")
        a = self._files(write_sequence(cfg, tmp_path / "a"))
        b = self._files(write_sequence(cfg, tmp_path / "b"))
        c = self._files(write_sequence(replace(cfg, seed=8), tmp_path / "c"))
        assert a.keys() == b.keys() and all(a[k] == b[k] for k in a)
        assert a.keys() == c.keys()
        for k in ("groundtruth.txt", "objects/1/groundtruth.txt", "rgb.txt"):
            assert (a[k] != c[k]) == (k != "rgb.txt"), k
        assert any(a[k] != c[k] for k in a if k.startswith("rgb/"))


class TestCLI:
    def test_writes_a_complete_folder(self, tmp_path):
        out = tmp_path / "demo"
        args = [f"out={out}", "preset=demo", "seed=1", "frames=3", "width=80", "height=60", f"chair_voxel={VOXEL}"]
        r = subprocess.run([sys.executable, "-m", "objmap.world.make_sequence", *args], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        seq = TUMSequence(out)
        assert len(seq) == 3 and sorted(seq.objects) == [1, 2, 3] and seq.instance_classes[4] == "human"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]

    @pytest.mark.parametrize(
        "arg, message",
        [("framez=3", "unknown key(s) framez; valid keys:"), ("preset=tracker", "unknown preset"),
         ("frames=abc", "frames"), ("camera_motion=fly", "camera_motion"), ("n_moving=5", "n_moving"),
         ("seed", "key=value")],
    )  # fmt: skip
    def test_bad_arguments(self, tmp_path, arg, message):
        argv = [f"out={tmp_path / 'x'}", arg] + ([] if arg.startswith("preset") else ["preset=demo"])
        with pytest.raises(UsageError, match=message.replace("(", r"\(").replace(")", r"\)")):
            parse_args(argv)

    @pytest.mark.parametrize("arg", ["framez=3", "preset=tracker"])
    def test_bad_arguments_exit_nonzero_and_write_nothing(self, tmp_path, arg):
        argv = [f"out={tmp_path / 'x'}", arg]
        r = subprocess.run([sys.executable, "-m", "objmap.world.make_sequence", *argv], capture_output=True, text=True)
        assert r.returncode != 0 and ("framez" in r.stderr if "framez" in arg else "tracker" in r.stderr)
        assert "valid keys: out, preset" in r.stderr or "expected one of ['cluttered'" in r.stderr
        assert list(tmp_path.iterdir()) == []

    def test_every_preset_parses(self):
        for name in PRESETS:
            # the cluttered preset's real chairs are in the shared data; without it, procedural ones only
            real = [] if name != "cluttered" or Path(default_chair_models()).is_dir() else ["real_ratio=0"]
            cfg, out, overwrite = parse_args(["out=/nonexistent/x", f"preset={name}", "seed=4", *real])
            assert cfg.preset == name and cfg.seed == 4 and out == "/nonexistent/x" and not overwrite

    def test_existing_folder_is_kept(self, tmp_path):
        out = tmp_path / "exists"
        out.mkdir()
        (out / "keep").write_text("x")
        with pytest.raises(ValueError, match="already exists"):
            write_sequence(_small(tracking_preset(), frames=1), out)
        assert (out / "keep").read_text() == "x"


# ------------------------------------------------------------------------------------------ table layout
def _footprint(vertices: np.ndarray) -> np.ndarray:
    """The convex hull of a point set's floor projection (room frame: x, z), counter-clockwise."""
    from scipy.spatial import ConvexHull

    xz = vertices[:, [0, 2]]
    return xz[ConvexHull(xz).vertices]


def _convex_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two convex polygons overlap (separating axis theorem: no edge normal separates them)."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        for n in np.stack([-edges[:, 1], edges[:, 0]], -1):
            pa, pb = a @ n, b @ n
            if pa.max() <= pb.min() or pb.max() <= pa.min():
                return False
    return True


def _placed(mesh: trimesh.Trimesh, T: np.ndarray, s: float) -> np.ndarray:
    return (s * np.asarray(mesh.vertices)) @ T[:3, :3].T + T[:3, 3]


class TestTableLayout:
    def test_separating_axis_reference(self):
        square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
        assert _convex_overlap(square, square + 0.5) and not _convex_overlap(square, square + [1.01, 0])
        diamond = np.array([[1, 0], [2, 1], [1, 2], [0, 1]], float) + [1.3, -0.5]
        assert not _convex_overlap(square, diamond)  # their boxes overlap, the shapes do not

    @pytest.mark.parametrize("seed", range(6))
    def test_nothing_interpenetrates(self, seed):
        """Chairs, the table and the floor boxes have disjoint floor footprints in every frame (the moving
        chair too); the boxes on the table lie on its top, within it, disjoint from each other; every chair
        stands on the floor; the person's path is clear of everything on the floor."""
        sim = simulate(replace(cluttered_preset(), seed=seed, real_ratio=0.0, chair_voxel=VOXEL))
        table, *boxes = sim.furniture
        L, H, W = table.item.extents
        on_floor = [_footprint(_placed(table.item.mesh, table.T_room_object, 1.0))]
        on_top = []
        for b in boxes:
            v = _placed(b.item.mesh, b.T_room_object, 1.0)
            (on_top if v[:, 1].min() > 0.5 else on_floor).append(_footprint(v))
            if v[:, 1].min() > 0.5:
                assert abs(v[:, 1].min() - H) < 1e-9
                local = (v - table.T_room_object[:3, 3]) @ table.T_room_object[:3, :3]  # table frame
                assert np.abs(local[:, 0]).max() <= L / 2 + 1e-9 and np.abs(local[:, 2]).max() <= W / 2 + 1e-9
        assert len(on_top) == 4 and len(on_floor) >= 2
        for i in range(len(on_top)):
            for j in range(i):
                assert not _convex_overlap(on_top[i], on_top[j])
        for f in range(0, sim.config.frames, 3):
            prints = list(on_floor)
            for c in sim.chairs:
                v = _placed(c.mesh, c.T_room_object[f], c.scale)
                assert abs(v[:, 1].min()) < 1e-9
                prints.append(_footprint(v))
            for i in range(len(prints)):
                for j in range(i):
                    assert not _convex_overlap(prints[i], prints[j]), (seed, f, i, j)
            person = sim.human.scene_object(float(sim.timestamps[f]), sim.human_id)
            body = _footprint(_placed(person.mesh, np.asarray(person.T_world_object), 1.0))
            assert not any(_convex_overlap(body, p) for p in prints), (seed, f)

    def test_chairs_face_the_table_and_one_is_pulled_out(self):
        sim = simulate(replace(cluttered_preset(), seed=1, real_ratio=0.0, chair_voxel=VOXEL))
        table = sim.furniture[0]
        R_t, L, W = table.T_room_object[:3, :3], table.item.extents[0], table.item.extents[2]
        for c in sim.chairs:
            T = c.T_room_object
            local = R_t.T @ (T[0, :3, 3] - table.T_room_object[:3, 3])  # in the table's frame: x along it
            axis = 0 if abs(local[0]) / L > abs(local[2]) / W else 2
            toward = -np.sign(local[axis]) * R_t[:, axis]  # the normal of the table edge it sits at, inwards
            front = T[0, :3, 2]  # canonical +z, the chair's front
            if c.moving:
                assert np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1).mean() == pytest.approx(0.012)
                assert axis == 2 and local[2] < 0  # at the near side, toward the camera
            else:
                assert front @ toward > np.cos(np.radians(10.5)) and np.ptp(T[:, :3, 3], axis=0).max() == 0.0
        assert sum(c.moving for c in sim.chairs) == 1

    def test_row_layout_is_unchanged_by_the_new_knobs(self):
        """The table layout draws from its own generator: the row presets' chairs are where they were."""
        a = simulate(_small(demo_preset(), seed=5))
        b = simulate(_small(demo_preset(), seed=5, n_clutter=0, real_ratio=0.0, chair_models="/nowhere"))
        for ca, cb in zip(a.chairs, b.chairs):
            np.testing.assert_array_equal(ca.T_room_object, cb.T_room_object)
        assert a.furniture == [] and [c.source for c in a.chairs] == ["procedural_chair"] * 3

    def test_written_classes_and_furniture_ground_truth(self, cluttered):
        seq = TUMSequence(cluttered)
        classes = seq.instance_classes
        assert [classes[i] for i in range(1, 7)] == ["chair"] * 5 + ["human"]
        assert classes[7] == "table" and {classes[i] for i in range(8, max(classes) + 1)} == {"box"}
        assert sorted(seq.objects) == [i for i in classes if classes[i] != "human"]
        assert seq.objects[7].cls == "table" and seq.objects[7].source == "furniture"

    def test_furniture_depth_lies_on_its_mesh(self, cluttered):
        """The table's and the boxes' pixels (and the chairs', whatever hides them) lie on their meshes."""
        seq = TUMSequence(cluttered)
        rays = _rays(seq)
        seen = 0
        for obj in seq.objects.values():
            mesh = trimesh.load(obj.mesh_path, process=False)
            f = seq[0]
            d, m = f.depth.numpy().astype(np.float64), f.masks.numpy()
            sel = (m == obj.id) & (d > 0)
            if sel.sum() < 20:
                continue
            seen += 1
            T = seq.gt_poses[0].numpy()
            p_world = (rays[sel] * d[sel][:, None]) @ T[:3, :3].T + T[:3, 3]
            S_inv = np.linalg.inv(_sim3(obj, 0))
            p_can = p_world @ S_inv[:3, :3].T + S_inv[:3, 3]
            _, dist, _ = trimesh.proximity.ProximityQuery(mesh).on_surface(p_can[:300])
            assert np.max(dist * obj.scale) < 1e-3, (obj.id, obj.cls)
        assert seen >= 5

    def test_real_chairs(self, tmp_path, shared_data):
        """Real models in the scene: their meshes are the folder's models, canonical (unit diagonal, centred,
        closed), their extents those of the source file turned z-up to y-up (up to a quarter turn about y)."""
        folder = shared_data / "chairs" / "modelnet10" / "test"
        if not folder.is_dir():
            pytest.skip(f"{folder}: not here (real chair models)")
        cfg = _small(cluttered_preset(), seed=2, frames=2, chair_models=str(folder), real_ratio=1.0, n_chairs=2)
        seq = TUMSequence(write_sequence(cfg, tmp_path / "real"))
        for obj in seq.objects.values():
            if obj.cls != "chair":
                continue
            assert obj.source.startswith(str(folder)) and obj.seed is None
            mesh = trimesh.load(obj.mesh_path, process=False)
            lo, hi = mesh.bounds
            # a repaired (closed) model is the iso-surface of its distance field: within a voxel of the raw one
            assert np.linalg.norm(hi - lo) == pytest.approx(1.0, abs=0.02) and np.abs(lo + hi).max() < 0.02
            assert mesh.is_watertight
            raw = trimesh.load(obj.source, force="mesh")
            e = raw.extents / np.linalg.norm(raw.extents)  # z up in the file
            got = hi - lo
            assert got[1] == pytest.approx(e[2], abs=0.02)
            assert sorted([got[0], got[2]]) == pytest.approx(sorted([e[0], e[1]]), abs=0.02)

    @pytest.mark.parametrize(
        "kw, message",
        [(dict(n_moving=2), "n_moving"), (dict(n_chairs=6), "n_chairs"), (dict(layout="ring"), "layout"),
         (dict(real_ratio=0.5, chair_models="/nowhere"), "chair_models"), (dict(real_ratio=1.5), "real_ratio"),
         (dict(layout="row", n_clutter=3), "n_clutter")],
    )  # fmt: skip
    def test_bad_knobs(self, kw, message):
        cfg = replace(cluttered_preset(), real_ratio=0.0)
        with pytest.raises(ValueError, match=message):
            replace(cfg, **kw).validate()


@pytest.fixture(scope="module")
def cluttered(tmp_path_factory) -> Path:
    """The cluttered preset with procedural chairs only (the real models are tested where the data is)."""
    cfg = _small(cluttered_preset(), seed=4, frames=2, real_ratio=0.0)
    return write_sequence(cfg, tmp_path_factory.mktemp("seq") / "cluttered")
