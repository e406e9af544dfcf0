"""Camera tracking against the static background: a rendered room with a known camera path and a moving box."""

from __future__ import annotations

import math

import kornia
import numpy as np
import pytest
import torch
import torch.nn.functional as F
import trimesh

from objmap.fusion.raycast import raycast_tsdf
from objmap.geometry.lie import se3_exp, so3_log
from objmap.metrics.trajectory import ate
from objmap.tracking.camera import (
    CameraTracker,
    CameraTrackerConfig,
    depth_pyramid,
    scale_intrinsics,
)
from objmap.world.render import PointLight, SceneObject, default_intrinsics, render
from objmap.world.room import Room

W, H = 160, 120
N_FRAMES = 7


def _look_at(eye, target) -> np.ndarray:
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


@pytest.fixture(scope="module")
def scene():
    """Frames of a textured room from a camera moving 2.5 cm and ~0.7 degrees per frame, with a box that jumps
    15 cm per frame (its pixels are the ``exclude`` mask). Poses are relative to the first camera."""
    room = Room()
    K = default_intrinsics(W, H)
    lights = [
        PointLight(np.array([1.0, 2.5, 1.0]), np.full(3, 3.0)),
        PointLight(np.array([-1.5, 2.5, -1.0]), np.full(3, 2.0)),
    ]
    box = trimesh.creation.box((0.5, 0.7, 0.5))
    frames = []
    T0 = None
    for i in range(N_FRAMES):
        a = math.radians(35.0 + 0.7 * i)
        eye = np.array([2.4 * math.sin(a), 1.4 + 0.01 * i, 2.4 * math.cos(a)])
        T_room_cam = _look_at(eye, [0.0, 0.6, 0.0])
        T_room_box = np.eye(4)
        T_room_box[:3, 3] = [-0.3 + 0.15 * i, 0.35, 0.2]
        out = render(room, [SceneObject(box, T_room_box, 1.0, 1, "box")], lights, K, T_room_cam, W, H)
        T0 = T_room_cam if T0 is None else T0
        frames.append(
            dict(
                depth=torch.from_numpy(out.depth.copy()),
                rgb=torch.from_numpy(out.rgb.copy()),
                exclude=torch.from_numpy(out.instance > 0),
                T=np.linalg.inv(T0) @ T_room_cam,
            )
        )
    return dict(K=torch.from_numpy(K), frames=frames)


def _config(**kw) -> CameraTrackerConfig:
    base = dict(volume_resolution=96, volume_size=7.6, raycast_scale=1.0)
    base.update(kw)
    return CameraTrackerConfig(**base)


def _track(scene, config: CameraTrackerConfig, exclude: bool = True, rgb: bool = True):
    tracker = CameraTracker(config)
    est, infos = [], []
    for f in scene["frames"]:
        T = tracker.track(f["depth"], scene["K"], f["rgb"] if rgb else None, f["exclude"] if exclude else None)
        est.append(T.numpy())
        infos.append(tracker.last_info)
    return tracker, np.stack(est), infos


class TestTracking:
    def test_known_path_is_recovered(self, scene):
        tracker, est, infos = _track(scene, _config())
        gt = np.stack([f["T"] for f in scene["frames"]])
        np.testing.assert_allclose(est[0], np.eye(4))
        assert infos[0].status == "first_frame" and not infos[0].lost
        assert all(i.status == "ok" and not i.lost for i in infos[1:]), [i.status for i in infos]
        assert ate(est, gt)["max"] < 0.01  # the camera moves 15 cm in total
        rot_err = [
            math.degrees(float(so3_log(torch.from_numpy(e[:3, :3].T @ g[:3, :3])).norm())) for e, g in zip(est, gt)
        ]
        assert max(rot_err) < 0.3
        assert all(0.5 < i.inlier_fraction <= 1.0 for i in infos[1:])
        assert all(np.isfinite(i.residual_rms) and i.residual_rms < 0.02 for i in infos[1:])
        assert len(tracker.poses) == N_FRAMES

    def test_depth_only(self, scene):
        _, est, infos = _track(scene, _config(photometric_weight=0.0), rgb=False)
        gt = np.stack([f["T"] for f in scene["frames"]])
        assert not any(i.lost for i in infos)
        assert ate(est, gt)["max"] < 0.02

    def test_excluded_pixels_are_not_fused(self, scene):
        """The box is never fused: the background model seen from the first camera has no surface on it."""
        tracker = CameraTracker(_config())
        f = scene["frames"][0]
        tracker.track(f["depth"], scene["K"], f["rgb"], f["exclude"])

        view = raycast_tsdf(tracker.volume, scene["K"], tracker.T_volume_world, H, W)
        box = f["exclude"]
        on_box = view.valid & box
        # where the model is seen through the box's silhouette it lies behind the box (the room), not on it
        assert bool((view.depth[on_box] > f["depth"][on_box] + 0.1).all())
        not_box = view.valid & ~box & (f["depth"] > 0)
        assert float((view.depth[not_box] - f["depth"][not_box]).abs().median()) < 0.01

        # fusing without the mask puts the box into the model
        tracker2 = CameraTracker(_config())
        tracker2.track(f["depth"], scene["K"], f["rgb"], None)
        view2 = raycast_tsdf(tracker2.volume, scene["K"], tracker2.T_volume_world, H, W)
        both = view2.valid & box
        assert float((view2.depth[both] - f["depth"][both]).abs().median()) < 0.02

    def test_nan_and_zero_depth_are_ignored(self, scene):
        g = torch.Generator().manual_seed(0)
        noisy = dict(scene)
        noisy["frames"] = []
        for f in scene["frames"]:
            d = f["depth"].clone()
            holes = torch.rand(d.shape, generator=g)
            d[holes < 0.1] = float("nan")
            d[(holes >= 0.1) & (holes < 0.2)] = 0.0
            noisy["frames"].append({**f, "depth": d})
        _, est, infos = _track(noisy, _config())
        gt = np.stack([f["T"] for f in scene["frames"]])
        assert np.isfinite(est).all() and not any(i.lost for i in infos)
        assert ate(est, gt)["max"] < 0.015


def test_static_camera_does_not_drift():
    """A static camera over noisy depth: the keyframe's photometric term holds the pose (no creeping along the
    model's own bias, which depth-only frame-to-model ICP follows by ~1 mm per frame)."""
    from objmap.world.render import DepthNoise

    room = Room()
    K = default_intrinsics(W, H)
    lights = [PointLight(np.array([1.0, 2.5, 1.0]), np.full(3, 3.0))]
    T = _look_at([1.5, 1.3, 1.8], [0.0, 0.5, 0.0])
    tracker = CameraTracker(_config())
    est = []
    for i in range(10):
        out = render(room, [], lights, K, T, W, H, noise=DepthNoise(), rng=i)
        est.append(tracker.track(torch.from_numpy(out.depth), torch.from_numpy(K), torch.from_numpy(out.rgb)).numpy())
        assert not tracker.last_info.lost
    assert ate(np.stack(est), np.tile(np.eye(4), (10, 1, 1)))["max"] < 0.001  # depth only: 17 mm


class TestLost:
    def test_empty_frame_returns_prediction_and_recovers(self, scene):
        tracker = CameraTracker(_config())
        fr, K = scene["frames"], scene["K"]
        poses = [tracker.track(fr[i]["depth"], K, fr[i]["rgb"], fr[i]["exclude"]) for i in range(3)]
        pred = poses[2] @ torch.linalg.inv(poses[1]) @ poses[2]
        T = tracker.track(torch.zeros(H, W), K, fr[3]["rgb"], fr[3]["exclude"])
        info = tracker.last_info
        assert info.lost and info.status == "few_valid_pixels" and info.fallback == "constant_velocity"
        assert not info.integrated
        assert torch.isfinite(T).all()
        torch.testing.assert_close(T, pred)
        # everything excluded: the same
        T = tracker.track(fr[4]["depth"], K, fr[4]["rgb"], torch.ones(H, W, dtype=torch.bool))
        assert tracker.last_info.lost and torch.isfinite(T).all()
        # a good frame again: tracked, close to the truth
        T = tracker.track(fr[5]["depth"], K, fr[5]["rgb"], fr[5]["exclude"])
        assert not tracker.last_info.lost
        assert float(torch.linalg.norm(T[:3, 3] - torch.from_numpy(fr[5]["T"][:3, 3]))) < 0.02

    def test_unrelated_frame_is_lost(self, scene):
        """A frame of a different place (a flat wall 1 m away) cannot be aligned: lost, prediction kept."""
        tracker = CameraTracker(_config(motion_model="static"))
        fr, K = scene["frames"], scene["K"]
        T0 = tracker.track(fr[0]["depth"], K, fr[0]["rgb"], fr[0]["exclude"])
        T = tracker.track(torch.full((H, W), 0.5), K, None, None)
        info = tracker.last_info
        assert info.lost and info.status in ("low_inliers", "large_motion", "no_model")
        assert info.fallback == "previous_pose"
        torch.testing.assert_close(T, T0)

    def test_reset(self, scene):
        tracker = CameraTracker(_config())
        fr, K = scene["frames"], scene["K"]
        tracker.track(fr[0]["depth"], K)
        tracker.track(fr[3]["depth"], K)
        tracker.reset()
        assert float(tracker.volume.weight.sum()) == 0 and tracker.poses == []
        T = tracker.track(fr[3]["depth"], K)
        torch.testing.assert_close(T, torch.eye(4, dtype=torch.float64))
        assert tracker.last_info.frame == 0


class TestManualIntegration:
    def test_integrate_with_known_poses_then_track(self, scene):
        """``auto_integrate=False``: the caller fuses; tracking a frame against a model built from exact poses."""
        tracker = CameraTracker(_config(auto_integrate=False))
        fr, K = scene["frames"], scene["K"]
        tracker.track(fr[0]["depth"], K, fr[0]["rgb"], fr[0]["exclude"])
        assert not tracker.last_info.integrated and float(tracker.volume.weight.sum()) == 0
        for i in range(3):
            tracker.integrate(fr[i]["depth"], K, torch.from_numpy(fr[i]["T"]), fr[i]["exclude"], fr[i]["rgb"])
        tracker.poses = [torch.from_numpy(fr[i]["T"]) for i in range(3)]
        T = tracker.track(fr[3]["depth"], K, fr[3]["rgb"], fr[3]["exclude"])
        assert not tracker.last_info.lost
        dT = np.linalg.inv(fr[3]["T"]) @ T.numpy()
        assert np.linalg.norm(dT[:3, 3]) < 0.01  # 8 cm voxels


class TestBadInput:
    def test_errors_name_the_argument(self, scene):
        tracker = CameraTracker(_config())
        f, K = scene["frames"][0], scene["K"]
        with pytest.raises(TypeError, match="exclude"):
            tracker.track(f["depth"], K, exclude=f["exclude"].int())
        with pytest.raises(ValueError, match="exclude"):
            tracker.track(f["depth"], K, exclude=torch.zeros(H + 1, W, dtype=torch.bool))
        with pytest.raises(TypeError, match="depth"):
            tracker.track((f["depth"] * 1000).int(), K)
        with pytest.raises(ValueError, match="depth"):
            tracker.track(-f["depth"], K)
        with pytest.raises(ValueError, match="K"):
            tracker.track(f["depth"], torch.zeros(3, 3, dtype=torch.float64))
        with pytest.raises(ValueError, match="rgb"):
            tracker.track(f["depth"], K, rgb=f["rgb"][:10])
        assert tracker.poses == []  # nothing happened

    @pytest.mark.parametrize(
        "kw, name",
        [
            (dict(iterations=[1, 2]), "iterations"),
            (dict(max_distance=[0.1, 0.1, -1.0]), "max_distance"),
            (dict(robust="tukey"), "robust"),
            (dict(raycast_scale=1.5), "raycast_scale"),
            (dict(min_depth=5.0, max_depth=1.0), "min_depth"),
            (dict(motion_model="imu"), "motion_model"),
            (dict(volume_center=[0.0, 1.0]), "volume_center"),
        ],
    )
    def test_config_errors(self, kw, name):
        with pytest.raises(ValueError, match=name):
            CameraTrackerConfig(**kw)


class TestHelpers:
    def test_scale_intrinsics_keeps_pixel_centres(self):
        K = torch.tensor([[100.0, 0.0, 79.5], [0.0, 100.0, 59.5], [0.0, 0.0, 1.0]], dtype=torch.float64)
        K2 = scale_intrinsics(K, 0.5)
        # the centre of the image stays the centre: (160 - 1) / 2 -> (80 - 1) / 2
        assert float(K2[0, 2]) == pytest.approx(39.5) and float(K2[1, 2]) == pytest.approx(29.5)
        assert float(K2[0, 0]) == pytest.approx(50.0)

    def test_depth_pyramid(self):
        d = torch.tensor([[1.0, 1.0, 2.0, 2.0], [1.0, 1.02, 2.0, 4.0]])
        m = torch.ones_like(d, dtype=torch.bool)
        m[0, 0] = True
        (d0, m0), (d1, m1) = depth_pyramid(d, m, 2)
        assert d1.shape == (1, 2)
        assert bool(m1[0, 0]) and float(d1[0, 0]) == pytest.approx(1.005)
        assert not bool(m1[0, 1]) and float(d1[0, 1]) == 0.0  # a depth edge inside the block
        m[1, 1] = False  # an invalid pixel: the mean of the three others
        (_, _), (d1, m1) = depth_pyramid(d, m, 2)
        assert bool(m1[0, 0]) and float(d1[0, 0]) == pytest.approx(1.0)
        m[0, 1] = m[1, 0] = False  # one valid pixel left: not enough
        (_, _), (d1, m1) = depth_pyramid(d, m, 2)
        assert not bool(m1[0, 0]) and float(d1[0, 0]) == 0.0


class TestImageOps:
    """The tracker's image operations (kornia calls) against the hand-written versions they replaced."""

    @pytest.mark.parametrize("kind", ["uint8", "float32", "float64"])
    def test_gray_is_bt601_luma(self, kind):
        from objmap.tracking.image_pyramid import to_gray

        rgb = torch.randint(0, 256, (13, 17, 3), dtype=torch.uint8) if kind == "uint8" else torch.rand(13, 17, 3)
        rgb = rgb.to(getattr(torch, kind))
        x = rgb.float() / 255 if kind == "uint8" else rgb.float()
        ref = x[..., 0] * 0.299 + x[..., 1] * 0.587 + x[..., 2] * 0.114
        torch.testing.assert_close(to_gray(rgb), ref, rtol=0, atol=1e-6)

    @pytest.mark.parametrize("sigma", [0.4, 1.0, 1.7, 3.0])
    def test_gaussian_blur_matches_separable_replicate(self, sigma, dtype):
        from objmap.tracking.image_pyramid import gaussian_blur

        img = torch.rand(23, 31, dtype=dtype)
        r = max(1, math.ceil(2 * sigma))
        x = torch.arange(-r, r + 1, dtype=dtype)
        k = torch.exp(-0.5 * (x / sigma) ** 2)
        k = k / k.sum()
        p = F.pad(img[None, None], (r, r, r, r), mode="replicate")
        ref = F.conv2d(F.conv2d(p, k.view(1, 1, 1, -1)), k.view(1, 1, -1, 1))[0, 0]
        torch.testing.assert_close(gaussian_blur(img, sigma), ref)
        assert gaussian_blur(img, 0.0) is img

    def test_gradients_are_central_differences(self, dtype):
        from objmap.tracking.image_pyramid import with_gradients

        img = torch.rand(23, 31, dtype=dtype)
        p = F.pad(img[None, None], (1, 1, 1, 1), mode="replicate")[0, 0]
        ref = torch.stack([img, 0.5 * (p[1:-1, 2:] - p[1:-1, :-2]), 0.5 * (p[2:, 1:-1] - p[:-2, 1:-1])])
        torch.testing.assert_close(with_gradients(img), ref, rtol=0, atol=0)

    def test_image_pyramid_is_block_means_not_kornia(self):
        """Level l is the 2^l x 2^l block mean of the blurred image; kornia's build_pyramid blurs each level
        again (5 x 5 binomial), hence kept (its effect on the demo is in the docstring)."""
        from objmap.tracking.image_pyramid import gaussian_blur, image_pyramid

        img = torch.rand(24, 36, dtype=torch.float64)
        pyr = image_pyramid(img, 3, 1.0)
        base = gaussian_blur(img, 1.0)
        assert torch.equal(pyr[0], base)
        for level in (1, 2):
            s = 2**level
            ref = base.reshape(24 // s, s, 36 // s, s).mean((1, 3))
            torch.testing.assert_close(pyr[level], ref)
        ko = kornia.geometry.transform.build_pyramid(base[None, None], 3, border_type="replicate")
        assert float((ko[1][0, 0] - pyr[1]).abs().max()) > 0.01


class TestJacobians:
    def test_photometric_jacobian_matches_autograd(self, scene):
        """The analytic photometric Jacobian J = [-b, b x m] against autograd on the same residual.

        On an image linear in (u, v) the central-difference gradients are the exact derivatives of its
        bilinear interpolation, so the two must agree to round-off (this checks the chain rule of
        projection and pose)."""
        from objmap.tracking.image_pyramid import sample_bilinear, with_gradients

        K = scene["K"]
        v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
        cur = with_gradients(0.3 + 0.002 * u - 0.003 * v)
        d = torch.full((H, W), 3.0, dtype=torch.float64)
        m = (
            torch.stack(
                [
                    (torch.arange(40, 120, 8, dtype=torch.float64) - K[0, 2]) / K[0, 0],
                    (torch.arange(30, 90, 6, dtype=torch.float64) - K[1, 2]) / K[1, 1],
                    torch.ones(10, dtype=torch.float64),
                ],
                -1,
            )
            * 3.0
        )
        T = se3_exp(torch.tensor([0.01, -0.02, 0.015, 0.01, 0.02, -0.01], dtype=torch.float64))
        tracker = CameraTracker(_config(dtype="float64", photometric_weight=1.0, photometric_sigma=1.0, robust_k=1e6))
        i_ref = torch.zeros(10, dtype=torch.float64)
        ph = (m, i_ref, cur, K, d, torch.ones_like(d, dtype=torch.bool), 1e9)
        M = tracker._photo_system(T, ph)

        def residual(delta):
            Tn = se3_exp(delta) @ T
            p = (m - Tn[:3, 3]) @ Tn[:3, :3]
            u = p[:, 0] / p[:, 2] * K[0, 0] + K[0, 2]
            v = p[:, 1] / p[:, 2] * K[1, 1] + K[1, 2]
            return sample_bilinear(cur[:1], u, v)[:, 0] - i_ref

        J = torch.autograd.functional.jacobian(residual, torch.zeros(6, dtype=torch.float64))
        r = residual(torch.zeros(6, dtype=torch.float64))
        torch.testing.assert_close(M[:6, :6], J.T @ J, rtol=1e-5, atol=1e-8)
        torch.testing.assert_close(M[:6, 6], J.T @ r, rtol=1e-5, atol=1e-8)
