"""TSDFFusion: the differentiable path against a voxel-by-voxel bilinear reference, against the brick-culled
path, and against finite differences (``torch.autograd.gradcheck``) in the pose and the depth."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from objmap.fusion import TSDFFusion, TSDFVolume, tsdf_integrate, tsdf_integrate_dense, voxel_centers
from objmap.geometry.lie import sim3_exp

K_NP = np.array([[40.0, 0.0, 15.5], [0.0, 40.0, 11.5], [0.0, 0.0, 1.0]])
H, W = 24, 32
RADIUS = 0.3


def sphere_depth(T_w_c: np.ndarray, radius: float = RADIUS) -> np.ndarray:
    """Exact z-depth of a sphere at the world origin seen from camera-to-world ``T_w_c``; 0 where it misses."""
    v, u = np.mgrid[0:H, 0:W].astype(float)
    rays = np.stack([(u - K_NP[0, 2]) / K_NP[0, 0], (v - K_NP[1, 2]) / K_NP[1, 1], np.ones_like(u)], -1)
    d = rays @ T_w_c[:3, :3].T
    o = T_w_c[:3, 3]
    a, b, c = (d * d).sum(-1), 2 * d @ o, o @ o - radius**2
    disc = b * b - 4 * a * c
    return np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), 0.0)


def camera(eye) -> np.ndarray:
    """OpenCV camera-to-world pose at ``eye`` looking at the origin."""
    eye = np.asarray(eye, float)
    f = -eye / np.linalg.norm(eye)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = r, np.cross(f, r), f, eye
    return T


def bilinear_reference(tsdf, weight, depth, K, T, trunc, size, mask=None, max_weight=64.0):
    """Voxel by voxel, float64 on the host: bilinear depth at the projection, valid only where the four
    pixels around it are measurements (inside the image), then KinectFusion's running mean."""
    tsdf, weight = tsdf.double().clone().numpy().reshape(-1), weight.double().clone().numpy().reshape(-1)
    depth, K, T = depth.double().numpy(), K.double().numpy(), T.double().numpy()
    meas = (depth > 0) & (mask.numpy() if mask is not None else True)
    R = round(len(tsdf) ** (1 / 3))
    c = voxel_centers(R, size, torch.float64).numpy()
    s = np.cbrt(np.linalg.det(T[:3, :3]))
    Tinv = np.linalg.inv(T)
    for n, (i, j, k) in enumerate(np.ndindex(R, R, R)):
        x = Tinv[:3, :3] @ np.array([c[i], c[j], c[k]]) + Tinv[:3, 3]
        if x[2] <= 0:
            continue
        u, v = K[0, 0] * x[0] / x[2] + K[0, 2], K[1, 1] * x[1] / x[2] + K[1, 2]
        u0, v0 = int(np.floor(u)), int(np.floor(v))
        a, b = u - u0, v - v0
        taps = [(v0, u0, (1 - a) * (1 - b)), (v0, u0 + 1, a * (1 - b)), (v0 + 1, u0, (1 - a) * b),
                (v0 + 1, u0 + 1, a * b)]  # fmt: skip
        taps = [(vv, uu, wt) for vv, uu, wt in taps if wt > 0]
        if not all(0 <= vv < H and 0 <= uu < W and meas[vv, uu] for vv, uu, _ in taps):
            continue
        d = sum(wt * depth[vv, uu] for vv, uu, wt in taps)
        sdf = s * (d - x[2]) / trunc
        if sdf <= -1:
            continue
        tsdf[n] = (tsdf[n] * weight[n] + min(sdf, 1.0)) / (weight[n] + 1)
        weight[n] = min(weight[n] + 1, max_weight)
    return torch.from_numpy(tsdf.reshape(R, R, R)), torch.from_numpy(weight.reshape(R, R, R))


def frame(view: int, scale: float = 1.0, dtype=torch.float64):
    """A depth image of the sphere and the Sim(3) ``cam_to_vol`` of a volume that is the world scaled by ``scale``."""
    T_w_c = camera([(1.0, 0.3, 0.4), (-0.6, 0.9, -0.2)][view])
    cam_to_vol = np.diag([scale, scale, scale, 1.0]) @ T_w_c
    return (torch.as_tensor(sphere_depth(T_w_c), dtype=dtype), torch.as_tensor(K_NP, dtype=dtype),
            torch.as_tensor(cam_to_vol, dtype=dtype))  # fmt: skip


class TestPaths:
    @pytest.mark.parametrize("scale", [1.0, 0.7], ids=["rigid", "sim3"])
    def test_dense_bilinear_matches_reference(self, scale):
        R, size, trunc = 12, 1.0, 0.15
        depth, K, T = frame(0, scale)
        mask = torch.rand(H, W, generator=torch.Generator().manual_seed(0)) > 0.1
        tsdf = torch.rand(R, R, R, dtype=torch.float64) * 2 - 1
        weight = torch.randint(0, 3, (R, R, R)).double()
        out = tsdf_integrate_dense(tsdf, weight, depth, K, T, trunc, size, mask, max_weight=2.5)
        ref_t, ref_w = bilinear_reference(tsdf, weight, depth, K, T, trunc, size, mask, max_weight=2.5)
        assert int((ref_w != weight).sum()) > 20  # the frame updates voxels
        torch.testing.assert_close(out.weight, ref_w, atol=0, rtol=0)
        torch.testing.assert_close(out.tsdf, ref_t, atol=1e-9, rtol=0)

    @pytest.mark.parametrize("interpolation", ["nearest", "bilinear", "edge_aware"])
    @pytest.mark.parametrize("along_ray", [False, True], ids=["z", "ray"])
    def test_dense_equals_bricks(self, interpolation, along_ray):
        """The differentiable path and the brick-culled one compute the same volume, frame after frame."""
        R, size, trunc = 16, 1.0, 0.12
        fusion = TSDFFusion(trunc, size, max_weight=3.0, interpolation=interpolation, along_ray=along_ray)
        a = b = (torch.ones(R, R, R, dtype=torch.float64), torch.zeros(R, R, R, dtype=torch.float64))
        for view in (0, 1, 0):
            depth, K, T = frame(view, 0.8)
            a = tsdf_integrate_dense(*a[:2], depth, K, T, trunc, size, None, 3.0, along_ray, interpolation)
            b = tsdf_integrate(*b[:2], depth, K, T, trunc, size, max_weight=3.0, along_ray=along_ray,
                               interpolation=interpolation)  # fmt: skip
            c = fusion(*a[:2], depth.requires_grad_(), K, T)  # a grad input: the dense path
            assert c.tsdf.requires_grad
        assert int((a.weight > 0).sum()) > 100
        torch.testing.assert_close(a.weight, b.weight, atol=0, rtol=0)
        torch.testing.assert_close(a.tsdf, b.tsdf, atol=1e-9, rtol=0)

    def test_module_paths_and_volume(self):
        """Under no_grad the module takes the brick path; TSDFVolume integrates through its module."""
        R, size, trunc = 16, 1.0, 0.12
        depth, K, T = frame(0, 0.9, torch.float32)
        fusion = TSDFFusion(trunc, size, interpolation="bilinear")
        init = (torch.ones(R, R, R), torch.zeros(R, R, R))
        with torch.no_grad():
            fast = fusion(*init, depth.clone().requires_grad_(), K, T)
        assert not fast.tsdf.requires_grad
        slow = fusion(*init, depth.clone().requires_grad_(), K, T)
        assert slow.tsdf.requires_grad
        vol = TSDFVolume(R, size, trunc, interpolation="bilinear")
        vol.integrate(depth, K, T)
        torch.testing.assert_close(vol.weight, fast.weight, atol=0, rtol=0)
        torch.testing.assert_close(vol.tsdf, fast.tsdf, atol=1e-6, rtol=0)
        torch.testing.assert_close(slow.tsdf.detach(), fast.tsdf, atol=1e-5, rtol=0)

    def test_bad_settings(self):
        with pytest.raises(ValueError, match="interpolation"):
            TSDFFusion(0.1, 1.0, interpolation="cubic")
        with pytest.raises(ValueError, match="truncation"):
            TSDFFusion(0.0, 1.0)
        with pytest.raises(ValueError, match="interpolation"):
            tsdf_integrate(torch.ones(4, 4, 4), torch.zeros(4, 4, 4), torch.ones(H, W), torch.as_tensor(K_NP).float(),
                           torch.eye(4), 0.1, 1.0, interpolation="area")  # fmt: skip


def step_depth(near: float = 0.8, far: float = 1.4, cut: int = 13) -> torch.Tensor:
    """A fronto-parallel plane at ``near`` left of column ``cut`` and one at ``far`` from it: a depth edge."""
    d = torch.full((H, W), far, dtype=torch.float64)
    d[:, :cut] = near
    return d


class TestEdgeAware:
    """``edge_aware``: bilinear within a surface, the nearest pixel across a depth edge or the measurements'
    border, against the analytic SDF of two planes and against the plain look-ups."""

    R, size, trunc = 32, 1.2, 0.2

    def fuse(self, depth, interpolation, mask=None):
        K = torch.as_tensor(K_NP)
        T = torch.eye(4, dtype=torch.float64)
        T[2, 3] = -1.1  # the volume's centre 1.1 m in front of the camera, the two planes inside it
        init = (torch.ones((self.R,) * 3, dtype=torch.float64), torch.zeros((self.R,) * 3, dtype=torch.float64))
        return tsdf_integrate(*init, depth, K, T, self.trunc, self.size, mask=mask, interpolation=interpolation)

    def test_no_surface_between_the_planes(self):
        """Across the edge bilinear interpolates a depth that is on neither plane (a false surface joining
        them); edge_aware reads each voxel's depth from one of the planes, so every updated voxel's value is
        the exact projective SDF to the near or to the far plane."""
        depth = step_depth()
        c = voxel_centers(self.R, self.size, torch.float64)
        z = (c + 1.1)[None, None, :].expand(self.R, self.R, self.R)  # camera z of the voxels (volume = camera)

        def off_planes(out):
            upd = out.weight > 0
            e = torch.stack([((d - z) / self.trunc).clamp(max=1.0) - out.tsdf for d in (0.8, 1.4)]).abs().amin(0)
            return e[upd], int(upd.sum())

        e_bil, n_bil = off_planes(self.fuse(depth, "bilinear"))
        e_edge, n_edge = off_planes(self.fuse(depth, "edge_aware"))
        assert n_edge >= n_bil > 100
        assert float(e_bil.max()) > 0.5  # the interpolated depths along the edge
        assert float(e_edge.max()) < 1e-9

    def test_equals_bilinear_within_a_surface(self):
        """On the sphere, away from its silhouette, the two agree; at the silhouette edge_aware reads the
        nearest pixel where bilinear has no measurement, so it updates at least the same voxels."""
        depth, K, T = frame(0, 1.0)
        init = (torch.ones(16, 16, 16, dtype=torch.float64), torch.zeros(16, 16, 16, dtype=torch.float64))
        bil = tsdf_integrate(*init, depth, K, T, 0.12, 1.0, interpolation="bilinear")
        edge = tsdf_integrate(*init, depth, K, T, 0.12, 1.0, interpolation="edge_aware")
        near = tsdf_integrate(*init, depth, K, T, 0.12, 1.0, interpolation="nearest")
        both = (bil.weight > 0) & (edge.weight > 0)
        assert bool(((bil.weight > 0) <= (edge.weight > 0)).all())
        assert int(((edge.weight > 0) & ~(bil.weight > 0)).sum()) > 0
        same = (edge.tsdf - bil.tsdf).abs() < 1e-12
        assert float(same[both].double().mean()) > 0.8  # most of the surface reads bilinearly
        only = (edge.weight > 0) & ~(bil.weight > 0)  # where bilinear has no measurement: the nearest pixel's
        torch.testing.assert_close(edge.tsdf[only], near.tsdf[only], atol=1e-12, rtol=0)

    def test_gradcheck_within_a_surface(self):
        """Differentiable in the pose where it reads bilinearly (the sphere's inside)."""
        depth, K, T0 = frame(0, 0.8)
        fusion = TSDFFusion(0.2, 0.9, max_weight=10.0, interpolation="edge_aware")
        g = torch.Generator().manual_seed(1)
        tsdf = torch.rand(8, 8, 8, dtype=torch.float64, generator=g) * 2 - 1
        weight = torch.randint(0, 3, (8,) * 3, generator=g).double()
        xi = torch.tensor([0.01, -0.02, 0.015, 0.02, -0.01, 0.03, 0.05], dtype=torch.float64, requires_grad=True)
        out = fusion(tsdf, weight, depth, K, sim3_exp(xi) @ T0)
        upd = out.weight != weight
        (gr,) = torch.autograd.grad(out.tsdf[upd].sum(), xi)
        assert int(upd.sum()) > 20 and bool((gr.abs() > 1e-6).all())
        check = dict(eps=1e-6, atol=1e-5, fast_mode=True)
        def fused(a):
            return fusion(tsdf, weight, depth, K, sim3_exp(a) @ T0).tsdf[upd]

        assert torch.autograd.gradcheck(fused, (xi,), **check)


class TestGradients:
    def setup_method(self):
        self.R, self.size, self.trunc = 8, 0.9, 0.2
        depth, K, T0 = frame(0, 0.8)
        self.depth, self.K, self.T0 = depth, K, T0
        g = torch.Generator().manual_seed(1)
        self.tsdf = torch.rand(self.R, self.R, self.R, dtype=torch.float64, generator=g) * 2 - 1
        self.weight = torch.randint(0, 3, (self.R,) * 3, generator=g).double()
        self.fusion = TSDFFusion(self.trunc, self.size, max_weight=10.0, interpolation="bilinear")

    def fuse(self, xi, depth):
        return self.fusion(self.tsdf, self.weight, depth, self.K, sim3_exp(xi) @ self.T0)

    def test_gradcheck_pose_and_depth(self):
        xi = torch.tensor([0.01, -0.02, 0.015, 0.02, -0.01, 0.03, 0.05], dtype=torch.float64, requires_grad=True)
        hit = self.depth > 0  # the measured pixels: their depths are the inputs (no pixel crosses to "none")
        measured = self.depth[hit].clone().requires_grad_()

        def fused(a, m):
            return self.fuse(a, torch.zeros_like(self.depth).masked_scatter(hit, m))

        out = fused(xi, measured)
        upd = out.weight != self.weight
        assert int(upd.sum()) > 20, "the frame must update voxels for the check to mean something"
        (g,) = torch.autograd.grad(out.tsdf[upd].sum(), xi)
        assert bool((g.abs() > 1e-6).all()), "every pose coordinate moves the fused surface"
        # which voxels update is a discrete choice (no gradient); the check runs on those of the evaluation point
        check = dict(eps=1e-6, atol=1e-5, fast_mode=True)
        assert torch.autograd.gradcheck(lambda a, m: fused(a, m).tsdf[upd], (xi, measured), **check)
