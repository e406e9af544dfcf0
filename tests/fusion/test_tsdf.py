"""TSDF fusion: against an analytic sphere, a naive reference, Open3D, and on bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from scipy.ndimage import map_coordinates
from scipy.spatial import cKDTree

from objmap.fusion import TSDFVolume, tsdf_extract_mesh, tsdf_integrate, tsdf_sample, voxel_centers
from objmap.geometry.checks import ShapeError

H, W = 120, 160
K_NP = np.array([[131.25, 0.0, 79.5], [0.0, 131.25, 59.5], [0.0, 0.0, 1.0]])
RADIUS = 0.3


# ------------------------------------------------------------------------------------------------------
# Scene helpers: exact depth of a sphere by ray-sphere intersection, cameras looking at the origin
# ------------------------------------------------------------------------------------------------------


def look_at(eye, target=(0.0, 0.0, 0.0)) -> np.ndarray:
    """OpenCV camera-to-world pose at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, float)
    f = np.asarray(target, float) - eye
    f /= np.linalg.norm(f)
    up = np.array([0.0, 0.0, 1.0]) if abs(f[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = r, np.cross(f, r), f, eye
    return T


def sphere_depth(T_w_c: np.ndarray, radius: float = RADIUS, K: np.ndarray = K_NP, hw=(H, W)) -> np.ndarray:
    """Exact z-depth of a sphere centred on the world origin; 0 where the ray misses."""
    v, u = np.mgrid[0 : hw[0], 0 : hw[1]].astype(float)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)  # z = 1
    d = rays @ T_w_c[:3, :3].T
    o = T_w_c[:3, 3]
    a, b, c = (d * d).sum(-1), 2 * d @ o, o @ o - radius**2
    disc = b * b - 4 * a * c
    t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    return np.where(disc > 0, t, 0.0)


def fibonacci_dirs(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = math.pi * (1 + 5**0.5) * i
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)


VIEWS = [look_at(1.1 * e) for e in fibonacci_dirs(10)]


def as_t(x, dtype=torch.float32, device="cpu") -> torch.Tensor:
    return torch.as_tensor(np.asarray(x), dtype=dtype, device=device)


def fuse_sphere(R=64, size=1.0, dtype=torch.float32, device="cpu", scale=1.0, along_ray=False, color=False):
    """Fuse the 10 views of a sphere of radius ``scale * RADIUS`` through poses scaled by ``1 / scale``."""
    vol = TSDFVolume(R, size, 3 * size / R, color=color, dtype=dtype, device=device)
    S = np.diag([1 / scale] * 3 + [1.0])
    for T in VIEWS:
        Tw = T.copy()
        Tw[:3, 3] *= scale
        rgb = torch.full((H, W, 3), 0.25, dtype=dtype, device=device) if color else None
        vol.integrate(
            as_t(sphere_depth(Tw, RADIUS * scale), dtype, device),
            as_t(K_NP, dtype, device),
            as_t(S @ Tw, dtype, device),
            color=rgb,
            along_ray=along_ray,
        )
    return vol


def sphere_points(n: int) -> np.ndarray:
    return RADIUS * fibonacci_dirs(n)


def chamfer(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Mean nearest-neighbour distances a -> b and b -> a."""
    return float(cKDTree(b).query(a)[0].mean()), float(cKDTree(a).query(b)[0].mean())


def naive_integrate(tsdf, weight, depth, K, T_vol_cam, trunc, size, mask=None, along_ray=False, max_weight=64.0):
    """Voxel-by-voxel KinectFusion written out plainly, float64 on the host: the reference."""
    tsdf, weight = tsdf.double().clone().numpy(), weight.double().clone().numpy()
    depth = depth.double().numpy()
    K, T = K.double().numpy(), T_vol_cam.double().numpy()
    R = tsdf.shape[0]
    c = voxel_centers(R, size, torch.float64).numpy()
    X, Y, Z = np.meshgrid(c, c, c, indexing="ij")
    pv = np.stack([X, Y, Z, np.ones_like(X)], -1).reshape(-1, 4)
    s = np.cbrt(np.linalg.det(T[:3, :3]))
    pc = pv @ np.linalg.inv(T).T
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.floor(pc[:, 0] / z * K[0, 0] + K[0, 2] + 0.5)
        v = np.floor(pc[:, 1] / z * K[1, 1] + K[1, 2] + 0.5)
    ok = (z > 0) & (u >= 0) & (u < depth.shape[1]) & (v >= 0) & (v < depth.shape[0])
    ui, vi = u[ok].astype(int), v[ok].astype(int)
    d = np.zeros_like(z)
    d[ok] = depth[vi, ui]
    good = np.isfinite(d) & (d > 0)
    if mask is not None:
        m = np.zeros_like(ok)
        m[ok] = mask.numpy()[vi, ui]
        good &= m
    sdf = (np.where(good, d, 0) - z) * s
    if along_ray:
        ray = np.ones_like(z)
        ray[ok] = np.sqrt(1 + ((ui - K[0, 2]) / K[0, 0]) ** 2 + ((vi - K[1, 2]) / K[1, 1]) ** 2)
        sdf *= ray
    upd = ok & good & (sdf > -trunc)
    t, w = tsdf.reshape(-1), weight.reshape(-1)
    obs = np.minimum(sdf[upd] / trunc, 1.0)
    t[upd] = (t[upd] * w[upd] + obs) / (w[upd] + 1)
    w[upd] = np.minimum(w[upd] + 1, max_weight)
    return torch.from_numpy(t.reshape(R, R, R)), torch.from_numpy(w.reshape(R, R, R))


@pytest.fixture(scope="module")
def fused_sphere() -> TSDFVolume:
    return fuse_sphere()


# ------------------------------------------------------------------------------------------------------
# Integration
# ------------------------------------------------------------------------------------------------------


class TestIntegrate:
    def test_init(self, device, dtype):
        vol = TSDFVolume(8, 2.0, 0.5, color=True, dtype=dtype, device=device)
        assert vol.tsdf.shape == (8, 8, 8) and vol.weight.shape == (8, 8, 8) and vol.color.shape == (8, 8, 8, 3)
        assert vol.tsdf.dtype == dtype and vol.tsdf.device.type == device.type
        assert bool((vol.tsdf == 1).all()) and bool((vol.weight == 0).all())
        assert vol.voxel_size == 0.25
        assert set(vol.state_dict()) == {"tsdf", "weight", "color"}
        torch.testing.assert_close(voxel_centers(8, 2.0), torch.linspace(-0.875, 0.875, 8))

    @pytest.mark.parametrize("along_ray", [False, True], ids=["z", "ray"])
    @pytest.mark.parametrize("scale", [1.0, 0.7], ids=["rigid", "sim3"])
    @pytest.mark.parametrize("view", [0, 7])
    def test_matches_naive_reference(self, device, dtype, view, scale, along_ray):
        R, size, trunc = 24, 1.0, 0.1
        T = np.diag([scale, scale, scale, 1.0]) @ VIEWS[view]  # volume = world scaled by `scale`
        depth = as_t(sphere_depth(VIEWS[view]), dtype)
        mask = torch.rand(H, W) > 0.2
        tsdf = torch.rand(R, R, R, dtype=dtype) * 2 - 1
        weight = torch.randint(0, 3, (R, R, R)).to(dtype)
        out = tsdf_integrate(
            tsdf.to(device),
            weight.to(device),
            depth.to(device),
            as_t(K_NP, dtype, device),
            as_t(T, dtype, device),
            trunc,
            size,
            mask=mask.to(device),
            along_ray=along_ray,
            max_weight=2.5,
        )
        ref_t, ref_w = naive_integrate(
            tsdf, weight, depth, as_t(K_NP, dtype), as_t(T, dtype), trunc, size, mask, along_ray, max_weight=2.5
        )
        assert out.color is None and out.tsdf.device.type == device.type
        out_t, out_w = out.tsdf.cpu().double(), out.weight.cpu().double()
        assert (out_w != ref_w).float().mean() < 1e-3  # nearest-pixel ties may differ
        same = out_w == ref_w
        torch.testing.assert_close(out_t[same], ref_t[same], atol=1e-4, rtol=0)
        assert (out_w != weight.double()).sum() > 100

    @pytest.mark.parametrize(
        "eye",
        [(1.1, 0.2, 0.3), (0.35, 0.0, 0.1), (0.0, 0.0, 0.45), (2.5, -1.0, 0.5)],
        ids=["outside", "inside_volume", "near_sphere", "far"],
    )
    def test_pruned_equals_dense(self, eye):
        T = look_at(eye)
        R = 32
        args = (as_t(sphere_depth(T)), as_t(K_NP), as_t(T), 3 / R, 1.0)
        init = (torch.ones(R, R, R), torch.zeros(R, R, R))
        pruned = tsdf_integrate(*init, *args, prune=True)
        dense = tsdf_integrate(*init, *args, prune=False)
        assert bool((pruned.weight > 0).any())
        torch.testing.assert_close(pruned.weight, dense.weight, atol=0, rtol=0)  # no voxel skipped
        torch.testing.assert_close(pruned.tsdf, dense.tsdf, atol=1e-5, rtol=0)  # summation order differs

    def test_module_matches_function_and_function_is_pure(self, dtype):
        R = 16
        vol = TSDFVolume(R, 1.0, 0.2, dtype=dtype)
        tsdf, weight = vol.tsdf.clone(), vol.weight.clone()
        for T in VIEWS[:3]:
            args = (as_t(sphere_depth(T), dtype), as_t(K_NP, dtype), as_t(T, dtype))
            before = tsdf.clone()
            tsdf, weight, _ = tsdf_integrate(tsdf, weight, *args, truncation=0.2, size=1.0, max_weight=8.0)
            assert not torch.equal(before, tsdf)
            vol.integrate(*args, max_weight=8.0)
        torch.testing.assert_close(vol.tsdf, tsdf, atol=0, rtol=0)
        torch.testing.assert_close(vol.weight, weight, atol=0, rtol=0)

    @pytest.mark.parametrize("num_threads", [None, 1, 2])
    def test_num_threads(self, num_threads):
        """Same result whatever the thread count, and torch's setting is restored."""
        before = torch.get_num_threads()
        args = (as_t(sphere_depth(VIEWS[2])), as_t(K_NP), as_t(VIEWS[2]))
        vol, ref = TSDFVolume(32, 1.0, 0.1, num_threads=num_threads), TSDFVolume(32, 1.0, 0.1)
        vol.integrate(*args)
        ref.integrate(*args)
        assert torch.get_num_threads() == before
        torch.testing.assert_close(vol.tsdf, ref.tsdf, atol=1e-6, rtol=0)
        torch.testing.assert_close(vol.weight, ref.weight, atol=0, rtol=0)

    def test_running_average_and_max_weight(self):
        """A fronto-parallel wall at 1.0 m then 1.1 m: the tsdf is the mean; the weight stops at the cap."""
        R, size, trunc = 16, 1.0, 0.25
        T = np.eye(4)
        T[2, 3] = -1.2  # camera 1.2 m behind the volume centre, looking along +z
        K, Tt = as_t(K_NP), as_t(T)
        vol = TSDFVolume(R, size, trunc)
        vol.integrate(torch.full((H, W), 1.2 + 0.0), K, Tt, max_weight=3)
        vol.integrate(torch.full((H, W), 1.2 + 0.1), K, Tt, max_weight=3)
        z = voxel_centers(R, size)
        i, j = R // 2, R // 2  # column on the optical axis
        expect = (torch.clamp((0.0 - z) / trunc, max=1) + torch.clamp((0.1 - z) / trunc, max=1)) / 2
        both = z < 0.0 + trunc
        torch.testing.assert_close(vol.tsdf[i, j][both], expect[both], atol=1e-5, rtol=0)
        assert bool((vol.weight[i, j][both] == 2).all())
        for _ in range(3):
            vol.integrate(torch.full((H, W), 1.2), K, Tt, max_weight=3)
        assert float(vol.weight.max()) == 3

    def test_sphere_mesh(self, fused_sphere):
        vs = fused_sphere.voxel_size
        mesh = fused_sphere.extract_mesh()
        assert isinstance(mesh, trimesh.Trimesh) and len(mesh.faces) > 1000
        r = np.linalg.norm(mesh.vertices, axis=1)
        assert np.abs(r - RADIUS).max() < vs
        samples = trimesh.sample.sample_surface(mesh, 20000, seed=0)[0]
        a_to_b, b_to_a = chamfer(samples, sphere_points(20000))
        assert a_to_b < 0.4 * vs and b_to_a < 0.4 * vs, (a_to_b / vs, b_to_a / vs)

    def test_sim3_pose(self, dtype, fused_sphere):
        """The sphere at twice the size, fused through poses with scale 0.5, is the unit sphere."""
        vol = fuse_sphere(scale=2.0, dtype=dtype)
        seen = (vol.weight > 0) & (fused_sphere.weight > 0)
        assert bool(torch.equal(vol.weight > 0, fused_sphere.weight > 0))
        torch.testing.assert_close(vol.tsdf[seen].float(), fused_sphere.tsdf[seen], atol=1e-4, rtol=0)
        r = np.linalg.norm(vol.extract_mesh().vertices, axis=1)
        assert np.abs(r - RADIUS).max() < vol.voxel_size

    def test_transform(self, fused_sphere):
        """``transform_`` by a similarity :math:`p' = s R p + t`: the resampled volume holds the analytic
        sphere moved there (radius ``s * RADIUS`` about ``t``), observed where its pre-image was; a colour
        volume is refused."""
        from objmap.geometry.lie import so3_exp

        vol = TSDFVolume(fused_sphere.resolution, fused_sphere.size, fused_sphere.truncation)
        vol.tsdf.copy_(fused_sphere.tsdf)
        vol.weight.copy_(fused_sphere.weight)
        R, t, s = so3_exp(torch.tensor([0.2, -0.3, 0.1])), torch.tensor([0.04, -0.03, 0.02]), 0.8
        vol.transform_(R, t, s)
        v = vol.extract_mesh().vertices
        assert len(v) > 500
        r = np.linalg.norm(v - t.numpy(), axis=1)
        assert np.abs(r - s * RADIUS).max() < vol.voxel_size
        # a voxel's weight is the old weight at its pre-image, or 0 (the edges of the observed band, where
        # under half of the pre-image's stencil was observed)
        c = voxel_centers(vol.resolution, vol.size, torch.float64)
        centres = torch.stack(torch.meshgrid(c, c, c, indexing="ij"), -1).reshape(-1, 3)
        _, w_back = fused_sphere.sample((((centres - t.double()) @ R.double()) / s).float())
        w = vol.weight.reshape(-1)
        torch.testing.assert_close(w[w > 0], w_back[w > 0], atol=1e-4, rtol=0)
        assert not bool(w[w_back == 0].any()) and float((w > 0).sum()) > 0.7 * float((w_back > 0).sum())
        with pytest.raises(ValueError, match="colour"):
            TSDFVolume(8, 1.0, 0.1, color=True).transform_(R, t, s)

    def test_color(self):
        vol = fuse_sphere(R=32, color=True)
        seen = vol.weight > 0
        torch.testing.assert_close(vol.color[seen], torch.full_like(vol.color[seen], 0.25))
        assert bool((vol.color[~seen] == 0).all())
        mesh = vol.extract_mesh()
        np.testing.assert_array_equal(mesh.visual.vertex_colors[:, :3], 64)

    def test_gradient_wrt_depth(self):
        R = 16
        depth = as_t(sphere_depth(VIEWS[0])).requires_grad_(True)
        out = tsdf_integrate(torch.ones(R, R, R), torch.zeros(R, R, R), depth, as_t(K_NP), as_t(VIEWS[0]), 0.2, 1.0)
        out.tsdf.sum().backward()
        assert torch.isfinite(depth.grad).all() and depth.grad.abs().sum() > 0


# ------------------------------------------------------------------------------------------------------
# Bad input
# ------------------------------------------------------------------------------------------------------


class TestBadInput:
    @pytest.fixture
    def frame(self):
        return as_t(sphere_depth(VIEWS[0])), as_t(K_NP), as_t(VIEWS[0])

    @pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf"), 0.0])
    def test_invalid_pixels_are_no_measurement(self, frame, bad):
        depth, K, T = frame
        hit = depth > 0
        holes = hit & (torch.rand(H, W) < 0.3)
        vol, ref = TSDFVolume(32, 1.0, 0.1), TSDFVolume(32, 1.0, 0.1)
        vol.integrate(torch.where(holes, bad, depth), K, T)
        ref.integrate(depth, K, T, mask=~holes)
        assert bool(torch.isfinite(vol.tsdf).all()) and bool(torch.isfinite(vol.weight).all())
        assert torch.equal(vol.tsdf, ref.tsdf) and torch.equal(vol.weight, ref.weight)

    def test_negative_depth(self, frame):
        depth, K, T = frame
        depth[3, 4] = -0.5
        with pytest.raises(ValueError, match="depth"):
            TSDFVolume(8, 1.0, 0.1).integrate(depth, K, T)

    @pytest.mark.parametrize("dtype", [torch.uint8, torch.int16, torch.int32])
    def test_integer_depth(self, frame, dtype):
        depth, K, T = frame
        with pytest.raises(TypeError, match="depth"):
            TSDFVolume(8, 1.0, 0.1).integrate((depth * 100).to(dtype), K, T)

    @pytest.mark.parametrize("shape", [(3, 4), (2, 3, 3), (9,)])
    def test_bad_K(self, frame, shape):
        depth, _, T = frame
        with pytest.raises(ShapeError, match="K"):
            TSDFVolume(8, 1.0, 0.1).integrate(depth, torch.ones(shape), T)

    @pytest.mark.parametrize("shape", [(3, 4), (4, 4, 1), (16,)])
    def test_bad_pose(self, frame, shape):
        depth, K, _ = frame
        with pytest.raises(ShapeError, match="cam_to_vol"):
            TSDFVolume(8, 1.0, 0.1).integrate(depth, K, torch.zeros(shape))

    @pytest.mark.parametrize(
        "name, edit",
        [
            ("K", lambda K, T: K.index_put_((torch.tensor(0), torch.tensor(2)), torch.tensor(float("nan")))),
            ("K", lambda K, T: K.mul_(-1)),
            ("cam_to_vol", lambda K, T: T.index_put_((torch.tensor(3), torch.tensor(0)), torch.tensor(0.5))),
            ("cam_to_vol", lambda K, T: T.index_put_((torch.tensor(1), torch.tensor(3)), torch.tensor(float("inf")))),
            ("cam_to_vol", lambda K, T: T[:3, :3].mul_(0)),
        ],
        ids=["K_nan", "K_negative_focal", "pose_last_row", "pose_inf", "pose_zero_scale"],
    )
    def test_bad_values(self, frame, name, edit):
        depth, K, T = frame
        K, T = K.clone(), T.clone()
        edit(K, T)
        vol = TSDFVolume(8, 1.0, 0.1)
        with pytest.raises(ValueError, match=name):
            vol.integrate(depth, K, T)
        with pytest.raises(ValueError, match=name):
            tsdf_integrate(vol.tsdf, vol.weight, depth, K, T, 0.1, 1.0)
        assert bool((vol.weight == 0).all())

    def test_bad_depth_shape_and_mask(self, frame):
        depth, K, T = frame
        vol = TSDFVolume(8, 1.0, 0.1)
        with pytest.raises(ShapeError, match="depth"):
            vol.integrate(depth[None], K, T)
        with pytest.raises(ShapeError, match="mask"):
            vol.integrate(depth, K, T, mask=torch.ones(H, W + 1, dtype=torch.bool))
        with pytest.raises(TypeError, match="mask"):
            vol.integrate(depth, K, T, mask=torch.ones(H, W))
        with pytest.raises(ValueError, match="color"):
            vol.integrate(depth, K, T, color=torch.zeros(H, W, 3))
        with pytest.raises(ValueError, match="cam_to_vol"):
            vol.integrate(depth, K, torch.diag(torch.tensor([1.0, 1.0, -1.0, 1.0])))

    @pytest.mark.parametrize("case", ["empty_mask", "no_depth", "behind_camera"])
    def test_nothing_to_integrate(self, frame, case):
        depth, K, T = frame
        mask = None
        if case == "empty_mask":
            mask = torch.zeros(H, W, dtype=torch.bool)
        elif case == "no_depth":
            depth = torch.zeros(H, W)
        else:
            T = T.clone()
            T[:3, 2] *= -1  # look away from the volume
            T[:3, 0] *= -1
        vol = TSDFVolume(16, 1.0, 0.1)
        vol.integrate(depth, K, T, mask=mask)
        assert bool((vol.tsdf == 1).all()) and bool((vol.weight == 0).all())
        out = tsdf_integrate(vol.tsdf, vol.weight, depth, K, T, 0.1, 1.0, mask=mask)
        assert torch.equal(out.tsdf, vol.tsdf) and torch.equal(out.weight, vol.weight)


# ------------------------------------------------------------------------------------------------------
# Sampling
# ------------------------------------------------------------------------------------------------------


class TestSample:
    def test_voxel_centres(self, device, dtype):
        R, size = 6, 1.5
        tsdf = torch.rand(R, R, R, dtype=dtype, device=device) * 2 - 1
        weight = torch.rand(R, R, R, dtype=dtype, device=device)
        c = voxel_centers(R, size, dtype, device)
        pts = torch.stack(torch.meshgrid(c, c, c, indexing="ij"), -1).reshape(-1, 3)
        t, w = tsdf_sample(tsdf, weight, pts, size)
        torch.testing.assert_close(t, tsdf.reshape(-1))
        torch.testing.assert_close(w, weight.reshape(-1))

    def test_against_scipy_and_outside(self, dtype):
        R, size = 7, 2.0
        vol = TSDFVolume(R, size, 0.3, dtype=dtype)
        vol.tsdf.uniform_(-1, 1)
        vol.weight.uniform_(0, 5)
        pts = (torch.rand(2, 500, 3, dtype=dtype) * 2 - 1) * 1.3  # (*, N, 3), some outside the cube
        t, w = vol(pts)
        assert t.shape == (2, 500) and w.shape == (2, 500)
        idx = (pts.reshape(-1, 3) / vol.voxel_size + (R / 2 - 0.5)).T.numpy()
        ref_t = map_coordinates(vol.tsdf.numpy(), idx, order=1, mode="grid-constant", cval=1.0)
        ref_w = map_coordinates(vol.weight.numpy(), idx, order=1, mode="grid-constant", cval=0.0)
        np.testing.assert_allclose(t.reshape(-1).numpy(), ref_t, atol=1e-5)
        np.testing.assert_allclose(w.reshape(-1).numpy(), ref_w, atol=1e-5)
        far = pts.abs().amax(-1) > size / 2 + vol.voxel_size / 2
        assert bool((t[far] == 1).all()) and bool((w[far] == 0).all())

    def test_gradcheck(self):
        R, size = 4, 1.0
        tsdf = torch.rand(R, R, R, dtype=torch.float64) * 2 - 1
        weight = torch.rand(R, R, R, dtype=torch.float64)
        pts = (torch.rand(10, 3, dtype=torch.float64) - 0.5) * 0.6
        pts.requires_grad_(True)
        assert torch.autograd.gradcheck(lambda p: tsdf_sample(tsdf, weight, p, size), (pts,))

    def test_fused_sphere(self, fused_sphere):
        """Across the sphere's surface the sampled tsdf rises monotonically through zero at the surface."""
        dirs = torch.as_tensor(fibonacci_dirs(200), dtype=torch.float32)
        offsets = torch.linspace(-0.02, 0.02, 5)
        pts = (dirs[:, None, :] * (RADIUS + offsets[:, None])).reshape(-1, 3)
        t, w = fused_sphere.sample(pts)
        assert bool((w > 0).all())
        sdf = (t * fused_sphere.truncation).reshape(200, 5)
        assert bool((sdf.diff(dim=1) > 0).all())
        assert float(sdf[:, 2].abs().max()) < fused_sphere.voxel_size
        assert float(sdf[:, 2].abs().mean()) < fused_sphere.voxel_size / 4

    def test_fused_logits_keep_the_fused_surface_where_seen(self, fused_sphere):
        """A completion that calls everything empty (logit -5), with the fused sphere kept: inside the sphere
        within half the truncation of its surface is occupied, deeper inside and in front of it is not (the
        completion's); where the weight is under ``full``, or nothing was seen, the completion's logits are
        kept; a completion that calls everything inside loses nothing."""
        from objmap.fusion import fused_logits

        v = fused_sphere
        dirs = torch.as_tensor(fibonacci_dirs(200), dtype=torch.float32)
        # (the projective TSDF reads deeper than the euclidean distance: the kept shell is thinner than depth)
        offsets = torch.tensor([-0.9, -0.12, -0.08, 0.15, 0.5]) * v.truncation
        pts = (dirs[:, None, :] * (RADIUS + offsets[:, None])).reshape(-1, 3)
        _, w = v.sample(pts)
        full = 1.5
        assert bool((w.reshape(200, 5)[:, 1:4] >= full).all())  # the shell and the front seen enough
        empty, inside = torch.full((len(pts),), -5.0), torch.full((len(pts),), 5.0)
        occ = (fused_logits(empty, v.tsdf, v.weight, pts, v.size, full) > 0).reshape(200, 5)
        assert bool(occ[:, 1:3].all()) and not bool(occ[:, [0, 3, 4]].any())
        thin = (fused_logits(empty, v.tsdf, v.weight, pts, v.size, full, depth=0.05) > 0).reshape(200, 5)
        assert not bool(thin[:, 1].any())  # a thinner shell: the same points deeper than it
        assert bool((fused_logits(inside, v.tsdf, v.weight, pts, v.size, full) > 0).all())
        torch.testing.assert_close(fused_logits(empty, v.tsdf, v.weight, pts, v.size, float(w.max()) + 1), empty)
        far = torch.tensor([[0.0, 0.0, 0.0], [v.size, 0.0, 0.0]])  # never fused (deep inside), outside the cube
        torch.testing.assert_close(fused_logits(empty[:2], v.tsdf, v.weight, far, v.size, full), empty[:2])
        with pytest.raises(ValueError, match="full: expected a weight > 0"):
            fused_logits(empty, v.tsdf, v.weight, pts, v.size, 0.0)


# ------------------------------------------------------------------------------------------------------
# Meshing
# ------------------------------------------------------------------------------------------------------


class TestExtractMesh:
    def test_empty(self):
        mesh = TSDFVolume(16, 1.0, 0.1).extract_mesh()
        assert isinstance(mesh, trimesh.Trimesh) and len(mesh.vertices) == 0 and len(mesh.faces) == 0

    def test_no_skirts(self):
        """A plane z = 0 observed only for x < 0: no faces leave the plane along the border of observation."""
        R, size = 16, 1.0
        c = voxel_centers(R, size)
        tsdf = (c[None, None, :] / 0.2).clamp(-1, 1).expand(R, R, R).clone()
        weight = (c[:, None, None] < 0).float().expand(R, R, R).clone()
        tsdf[weight == 0] = 1.0
        mesh = tsdf_extract_mesh(tsdf, weight, size)
        assert len(mesh.faces) > 0
        np.testing.assert_allclose(mesh.vertices[:, 2], 0.0, atol=1e-6)
        assert mesh.vertices[:, 0].max() <= float(c[R // 2 - 1]) + 1e-6
        assert mesh.vertices[:, 0].min() >= float(c[0]) - 1e-6

    def test_outward_normals(self, fused_sphere):
        mesh = fused_sphere.extract_mesh()
        assert ((mesh.face_normals * mesh.triangles_center).sum(1) > 0).mean() > 0.999


# ------------------------------------------------------------------------------------------------------
# Against Open3D's UniformTSDFVolume
# ------------------------------------------------------------------------------------------------------


def _o3d_volume(o3d, R, size, trunc, centre=(0.0, 0.0, 0.0), color=False):
    ct = o3d.pipelines.integration.TSDFVolumeColorType
    return o3d.pipelines.integration.UniformTSDFVolume(
        size, R, trunc, ct.RGB8 if color else ct.NoColor, np.asarray(centre, float) - size / 2
    )


def _o3d_rgbd(o3d, depth_m: np.ndarray, rgb: np.ndarray | None = None):
    rgb = np.zeros(depth_m.shape + (3,), np.uint8) if rgb is None else rgb
    return o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(np.ascontiguousarray(rgb)),
        o3d.geometry.Image(depth_m.astype(np.float32)),
        depth_scale=1.0,
        depth_trunc=1e3,
        convert_rgb_to_intensity=False,
    )


def _compare_with_open3d(vol: TSDFVolume, o3d_vol, R: int, centre=(0.0, 0.0, 0.0)):
    tw = np.asarray(o3d_vol.extract_volume_tsdf()).reshape(R, R, R, 2)  # flat index x * R * R + y * R + z
    ours_w = vol.weight.numpy()
    both = (tw[..., 1] > 0) & (ours_w > 0)
    assert both.sum() > 1000
    assert ((tw[..., 1] > 0) != (ours_w > 0)).mean() < 1e-3
    assert (tw[..., 1] == ours_w).mean() > 0.999
    diff = np.abs(tw[..., 0] - vol.tsdf.numpy())[both]
    assert np.percentile(diff, 99.5) < 1e-3 and diff.mean() < 1e-3, (np.percentile(diff, 99.5), diff.mean())
    ours = vol.extract_mesh()
    theirs = o3d_vol.extract_triangle_mesh()
    ref = np.asarray(theirs.vertices) - np.asarray(centre)  # Open3D meshes in its world frame
    assert abs(len(ours.vertices) - len(ref)) <= 0.01 * len(ref)
    a_to_b, b_to_a = chamfer(np.asarray(ours.vertices), ref)
    assert a_to_b < 0.1 * vol.voxel_size and b_to_a < 0.1 * vol.voxel_size


class TestAgainstOpen3D:
    def test_sphere(self, fused_sphere):
        o3d = pytest.importorskip("open3d")
        R, size = 64, 1.0
        vol = fuse_sphere(R, size, along_ray=True)
        ref = _o3d_volume(o3d, R, size, vol.truncation)
        intr = o3d.camera.PinholeCameraIntrinsic(W, H, K_NP[0, 0], K_NP[1, 1], K_NP[0, 2], K_NP[1, 2])
        for T in VIEWS:
            ref.integrate(_o3d_rgbd(o3d, sphere_depth(T)), intr, np.linalg.inv(T))
        # integrate with max_weight=64 (default) is the plain mean here: 10 views
        _compare_with_open3d(vol, ref, R)

    def test_redwood(self, shared_data: Path):
        o3d = pytest.importorskip("open3d")
        from PIL import Image

        root = shared_data / "redwood_livingroom_5"
        cam = json.loads((root / "camera_primesense.json").read_text())
        w, h = cam["width"], cam["height"]
        K = np.asarray(cam["intrinsic_matrix"], float).reshape(3, 3).T  # Open3D stores it column-major
        lines = [ln.split() for ln in (root / "trajectory.log").read_text().splitlines() if ln.strip()]
        poses = [np.array(lines[i + 1 : i + 5], float) for i in range(0, len(lines), 5)]  # camera-to-world
        assert len(poses) == 5
        R, size, trunc = 64, 2.0, 0.1
        centre = np.array([-2.0, 0.8, 2.7])  # a sub-cube around the chair, world frame
        T_vol_world = np.eye(4)
        T_vol_world[:3, 3] = -centre
        vol = TSDFVolume(R, size, trunc, color=True)
        ref = _o3d_volume(o3d, R, size, trunc, centre, color=True)
        intr = o3d.camera.PinholeCameraIntrinsic(w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        for i, T_w_c in enumerate(poses):
            depth = np.asarray(Image.open(root / "depth" / f"{i:05d}.png"))
            rgb = np.array(Image.open(root / "color" / f"{i:05d}.jpg"))
            assert depth.dtype == np.uint16 and depth.shape == (h, w)
            depth_m = depth.astype(np.float32) / 1000.0
            vol.integrate(
                torch.from_numpy(depth_m),
                as_t(K),
                as_t(T_vol_world @ T_w_c),
                color=torch.from_numpy(rgb),
                along_ray=True,
                max_weight=float("inf"),
            )
            ref.integrate(_o3d_rgbd(o3d, depth_m, rgb), intr, np.linalg.inv(T_w_c))
        _compare_with_open3d(vol, ref, R, centre)
        col = np.asarray(ref.extract_volume_color()).reshape(R, R, R, 3)  # Open3D keeps 0..255
        seen = (vol.weight > 0).numpy()
        err = np.abs(col[seen] / 255.0 - vol.color.numpy()[seen])
        assert np.percentile(err, 99) < 1e-3


@pytest.mark.parametrize("quarter_turns", [1, 2, 3, 4, -1])
def test_turn_about_y_moves_values_by_the_rotation(quarter_turns):
    """A turned volume read at :math:`p` equals the original read at :math:`R_y^{-1} p` (trilinear reads at
    random points, colour too), with :math:`R_y` the closed-form rotation; and a quarter turn takes +z to +x."""
    g = torch.Generator().manual_seed(quarter_turns % 7)
    vol = TSDFVolume(8, 1.1, 0.2, color=True, dtype=torch.float64)
    vol.tsdf.copy_(torch.rand(8, 8, 8, generator=g, dtype=torch.float64) * 2 - 1)
    vol.weight.copy_(torch.rand(8, 8, 8, generator=g, dtype=torch.float64))
    vol.color.copy_(torch.rand(8, 8, 8, 3, generator=g, dtype=torch.float64))
    before = (vol.tsdf.clone(), vol.weight.clone(), vol.color.clone())
    a = math.pi / 2 * quarter_turns
    R = torch.tensor([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]], dtype=torch.float64)
    p = (torch.rand(200, 3, generator=g, dtype=torch.float64) - 0.5) * 1.2
    assert vol.turn_about_y_(quarter_turns) is vol
    t1, w1 = tsdf_sample(vol.tsdf, vol.weight, p, 1.1)
    t0, w0 = tsdf_sample(before[0], before[1], p @ R, 1.1)  # R^-1 p = (p^T R)^T
    torch.testing.assert_close(t1, t0, atol=1e-12, rtol=0)
    torch.testing.assert_close(w1, w0, atol=1e-12, rtol=0)
    c1 = tsdf_sample(vol.color[..., 0], vol.weight, p, 1.1)[0]
    c0 = tsdf_sample(before[2][..., 0], before[1], p @ R, 1.1)[0]
    torch.testing.assert_close(c1, c0, atol=1e-12, rtol=0)
    if quarter_turns % 4 == 1:  # the voxels at +z (k = 7) are now at +x (i = 7): (i, j, k) -> (k, j, R-1-i)
        assert torch.equal(vol.tsdf[7, :, 4], before[0][3, :, 7])


def test_observed_only_sampling_keeps_thin_observed_parts():
    """``tsdf_sample(observed_only=True)``: a one-voxel observed slab (tsdf -0.5) beside unobserved space
    (tsdf 1, weight 0) reads -0.5 halfway to the unobserved voxel (plain trilinear: the mean, 0.25); where
    most of the stencil is unobserved, and everywhere in a fully observed volume, it is the plain lookup."""
    R, size = 8, 1.0
    tsdf, weight = torch.ones(R, R, R), torch.zeros(R, R, R)
    tsdf[3], weight[3] = -0.5, 2.0
    c = voxel_centers(R, size)
    h = size / R
    y = torch.full((3,), float(c[4]))
    p = torch.stack([torch.tensor([c[3], c[3] + h / 2, c[3] + 0.75 * h]), y, y], -1)
    plain, w_plain = tsdf_sample(tsdf, weight, p, size)
    kept, w_kept = tsdf_sample(tsdf, weight, p, size, observed_only=True)
    torch.testing.assert_close(plain, torch.tensor([-0.5, 0.25, 0.625]))
    torch.testing.assert_close(kept, torch.tensor([-0.5, -0.5, 0.625]))  # 1/4 observed at 0.75: plain
    torch.testing.assert_close(w_kept, w_plain)
    g = torch.Generator().manual_seed(0)
    full_t, full_w = torch.rand(R, R, R, generator=g) * 2 - 1, torch.rand(R, R, R, generator=g) + 0.1
    q = (torch.rand(500, 3, generator=g) - 0.5) * (size - h)  # inside the outermost centres
    torch.testing.assert_close(
        tsdf_sample(full_t, full_w, q, size, observed_only=True)[0], tsdf_sample(full_t, full_w, q, size)[0]
    )
