"""Raycasting a TSDF volume: analytic planes and spheres fused from known cameras, Open3D's mesh raycaster."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from objmap.fusion import TSDFVolume
from objmap.fusion.raycast import raycast_rays, raycast_tsdf
from objmap.geometry.camera import look_at, pixel_rays
from objmap.geometry.checks import ShapeError

W, H = 96, 72
K = torch.tensor([[90.0, 0.0, (W - 1) / 2], [0.0, 90.0, (H - 1) / 2], [0.0, 0.0, 1.0]], dtype=torch.float64)
UP = torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64)


def _pose(eye, target) -> torch.Tensor:
    return look_at(torch.tensor(eye, dtype=torch.float64), torch.tensor(target, dtype=torch.float64), UP)


def _plane_depth(T_w_c: torch.Tensor, z0: float) -> torch.Tensor:
    """Depth of the world plane z = z0 (normal -z, facing cameras at z < z0) seen from T_w_c."""
    d = pixel_rays(K, H, W, torch.float64).reshape(-1, 3) @ T_w_c[:3, :3].T
    t = (z0 - T_w_c[2, 3]) / d[:, 2]
    return torch.where(t > 0, t, torch.zeros_like(t)).view(H, W)


def _sphere_depth(T_w_c: torch.Tensor, c: torch.Tensor, r: float) -> torch.Tensor:
    d = pixel_rays(K, H, W, torch.float64).reshape(-1, 3) @ T_w_c[:3, :3].T
    oc = T_w_c[:3, 3] - c
    a, b, cc = (d * d).sum(-1), 2 * (d * oc).sum(-1), (oc * oc).sum() - r * r
    disc = b * b - 4 * a * cc
    t = (-b - disc.clamp_min(0).sqrt()) / (2 * a)
    return torch.where(disc > 0, t, torch.zeros_like(t)).view(H, W)


def _vol_pose(centre) -> torch.Tensor:
    """T_vol_world of a volume centred on ``centre`` (world axes)."""
    T = torch.eye(4, dtype=torch.float64)
    T[:3, 3] = -torch.tensor(centre, dtype=torch.float64)
    return T


@pytest.fixture(scope="module")
def plane():
    """A wall at z = 1.5 m fused from three cameras near the origin; 64^3 voxels over 2 m."""
    vol = TSDFVolume(64, 2.0, 4 * 2.0 / 64)
    T_vw = _vol_pose([0.0, 0.0, 1.2])
    for eye in ([0.0, 0.0, 0.0], [0.3, 0.1, 0.1], [-0.3, -0.1, 0.2]):
        T = _pose(eye, [eye[0], eye[1], 1.5])
        vol.integrate(_plane_depth(T, 1.5).float(), K.float(), (T_vw @ T).float())
    return vol, T_vw


@pytest.fixture(scope="module")
def sphere():
    """A sphere of radius 0.3 m fused from 12 cameras around it; 64^3 voxels over 1 m."""
    c = torch.zeros(3, dtype=torch.float64)
    vol = TSDFVolume(64, 1.0, 4 / 64)
    for az in range(0, 360, 30):
        a = math.radians(az)
        T = _pose([1.2 * math.sin(a), -0.25, 1.2 * math.cos(a)], [0.0, 0.0, 0.0])
        vol.integrate(_sphere_depth(T, c, 0.3).float(), K.float(), T.float())
    return vol, c


class TestPlane:
    def test_depth_and_normals(self, plane):
        vol, T_vw = plane
        T = _pose([0.1, -0.05, 0.2], [0.3, 0.1, 1.5])  # tilted, inside the fused region
        res = raycast_tsdf(vol, K, T_vw @ T, H, W)
        gt = _plane_depth(T, 1.5)
        assert res.depth.shape == (H, W) and res.normals.shape == (H, W, 3) and res.valid.dtype == torch.bool
        assert float(res.valid.float().mean()) > 0.9
        err = (res.depth.double() - gt)[res.valid].abs()
        assert float(err.max()) < 0.15 * vol.voxel_size
        n_gt = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64) @ T[:3, :3]  # world normal into the camera
        ang = torch.rad2deg(torch.acos((res.normals.double()[res.valid] * n_gt).sum(-1).clamp(-1, 1)))
        # exact but at the border of the fused region, where the TSDF's stencils mix in unseen voxels
        assert float(ang.median()) < 0.2 and float(torch.quantile(ang, 0.95)) < 1.0
        assert torch.isfinite(res.depth).all() and torch.isfinite(res.normals).all()
        assert bool((res.depth[~res.valid] == 0).all()) and bool((res.normals[~res.valid] == 0).all())

    def test_hint_gives_the_same_surface(self, plane):
        vol, T_vw = plane
        T = _pose([0.1, -0.05, 0.2], [0.3, 0.1, 1.5])
        full = raycast_tsdf(vol, K, T_vw @ T, H, W)
        gt = _plane_depth(T, 1.5)
        hinted = raycast_tsdf(vol, K, T_vw @ T, H, W, hint_depth=(gt + 0.05).float(), fallback=False)
        both = full.valid & hinted.valid
        assert float(both.sum()) > 0.99 * float(full.valid.sum())
        torch.testing.assert_close(hinted.depth[both], full.depth[both], atol=1e-4, rtol=0)

    def test_hint_far_behind_the_surface(self, plane):
        """A ray whose hinted range starts behind the surface finds nothing there; the fallback finds it."""
        vol, T_vw = plane
        T = _pose([0.0, 0.0, 0.0], [0.0, 0.0, 1.5])
        hint = torch.full((H, W), 1.9)  # 40 cm behind the wall, margin 2 truncations = 25 cm
        miss = raycast_tsdf(vol, K, T_vw @ T, H, W, hint_depth=hint, fallback=False)
        assert not bool(miss.valid.any())
        hit = raycast_tsdf(vol, K, T_vw @ T, H, W, hint_depth=hint, fallback=True)
        assert float(hit.valid.float().mean()) > 0.9
        hint[:, : W // 2] = 1.5  # a good hint on the left, none on the right
        hint[:, W // 2 :] = 0.0
        half = raycast_tsdf(vol, K, T_vw @ T, H, W, hint_depth=hint, fallback=False)
        assert float(half.valid[:, : W // 2].float().mean()) > 0.9 and not bool(half.valid[:, W // 2 :].any())
        half = raycast_tsdf(vol, K, T_vw @ T, H, W, hint_depth=hint, fallback=True)
        assert float(half.valid[:, W // 2 :].float().mean()) > 0.9

    def test_near_far(self, plane):
        vol, T_vw = plane
        T = _pose([0.0, 0.0, 0.0], [0.0, 0.0, 1.5])
        assert not bool(raycast_tsdf(vol, K, T_vw @ T, H, W, far=1.2).valid.any())
        assert not bool(raycast_tsdf(vol, K, T_vw @ T, H, W, near=1.8).valid.any())


class TestSphere:
    def _check(self, depth, valid, T, vol, c):
        gt = _sphere_depth(T, c, 0.3)
        rays = pixel_rays(K, H, W, torch.float64)
        pts = rays * gt[..., None]
        n_world = ((pts @ T[:3, :3].T + T[:3, 3]) - c) / 0.3
        incidence = -(rays / rays.norm(dim=-1, keepdim=True) * (n_world @ T[:3, :3])).sum(-1)
        frontal = (gt > 0) & (incidence > 0.3)
        both = valid & frontal
        assert float(both.sum()) > 0.9 * float(frontal.sum())
        err = (depth.double() - gt)[both].abs() / vol.voxel_size
        assert float(err.median()) < 0.2 and float(torch.quantile(err, 0.9)) < 0.5
        return both, n_world @ T[:3, :3]

    def test_depth_and_normals(self, sphere):
        vol, c = sphere
        T = _pose([0.4, -0.6, 0.9], [0.0, 0.0, 0.0])  # from above, between the fused views
        res = raycast_tsdf(vol, K, T, H, W)
        both, n_cam = self._check(res.depth, res.valid, T, vol, c)
        # A projective TSDF fused from several views is not a true distance field: its gradient tilts by a few
        # degrees where the set of views that saw a voxel changes, so the analytic normal is a loose bound ...
        ang = torch.rad2deg(torch.acos((res.normals.double()[both] * n_cam[both]).sum(-1).clamp(-1, 1)))
        assert float(ang.median()) < 6.0
        # ... and the exact check is against an independent trilinear interpolation of the same grid (scipy):
        # the TSDF vanishes at the hits and the normals are its normalised central-difference gradient
        from scipy.ndimage import map_coordinates

        grid = vol.tsdf.double().numpy()
        pts = (pixel_rays(K, H, W, torch.float64) * res.depth.double()[..., None])[res.valid]
        pts = pts @ T[:3, :3].T + T[:3, 3]

        def f(p):
            idx = (p / vol.voxel_size + (vol.resolution / 2 - 0.5)).numpy().T
            return torch.from_numpy(map_coordinates(grid, idx, order=1, mode="nearest"))

        seen = (vol.weight > 0).double().numpy()

        def observed(p):  # all voxels of the trilinear stencil observed
            idx = (p / vol.voxel_size + (vol.resolution / 2 - 0.5)).numpy().T
            return torch.from_numpy(map_coordinates(seen, idx, order=1, mode="nearest") > 1 - 1e-9)

        e = torch.eye(3, dtype=torch.float64) * vol.voxel_size
        full = observed(pts)
        for k in range(3):
            full &= observed(pts + e[k]) & observed(pts - e[k])
        assert float(full.float().mean()) > 0.8
        assert float(f(pts[full]).abs().max()) < 1e-2  # 0.6 mm after two regula-falsi steps
        g = torch.stack([f(pts[full] + e[k]) - f(pts[full] - e[k]) for k in range(3)], -1)
        n_ref = (g / g.norm(dim=-1, keepdim=True)) @ T[:3, :3]
        torch.testing.assert_close(res.normals.double()[res.valid][full], n_ref, atol=1e-4, rtol=0)

    def test_sim3_pose(self, sphere):
        """A volume in half-scale units (an object frame): the depth comes back in camera metres."""
        _, c = sphere
        vol = TSDFVolume(64, 0.5, 2 / 64)
        S = torch.eye(4, dtype=torch.float64)
        S[:3, :3] *= 0.5  # T_vol_world = 0.5 * identity
        for az in range(0, 360, 30):
            a = math.radians(az)
            T = _pose([1.2 * math.sin(a), -0.25, 1.2 * math.cos(a)], [0.0, 0.0, 0.0])
            vol.integrate(_sphere_depth(T, c, 0.3).float(), K.float(), (S @ T).float())
        T = _pose([0.4, -0.6, 0.9], [0.0, 0.0, 0.0])
        res = raycast_tsdf(vol, K, S @ T, H, W)
        ref = TSDFVolume(64, 1.0, 4 / 64)  # the same sizes in metres, for the tolerance
        self._check(res.depth, res.valid, T, ref, c)

    def test_against_open3d_mesh_raycasting(self, sphere):
        o3d = pytest.importorskip("open3d")
        import trimesh

        vol, c = sphere
        mesh = trimesh.creation.icosphere(subdivisions=5, radius=0.3)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)), o3d.core.Tensor(np.asarray(mesh.faces, np.uint32))
        )
        T = _pose([-0.5, 0.5, 0.8], [0.0, 0.0, 0.0])
        d_cam = pixel_rays(K, H, W, torch.float64).reshape(-1, 3)
        d_w = d_cam @ T[:3, :3].T
        rays = torch.cat([T[:3, 3].expand_as(d_w), d_w], -1).float().numpy()
        t_hit = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()  # in units of the (unit-z) direction
        o3d_depth = torch.from_numpy(np.where(np.isfinite(t_hit), t_hit, 0.0)).view(H, W).double()
        res = raycast_tsdf(vol, K, T, H, W)
        both = res.valid & (o3d_depth > 0) & (_sphere_depth(T, c, 0.3) > 0)
        err = (res.depth.double() - o3d_depth)[both].abs() / vol.voxel_size
        assert float(both.float().sum()) > 100
        assert float(err.median()) < 0.25


class TestObservedVoxels:
    def _half_space(self, observed_front: bool) -> TSDFVolume:
        """tsdf = (x_0 - x) / trunc along the x axis (surface at x = 0.1), observed only on one side."""
        vol = TSDFVolume(32, 1.0, 0.1)
        x = (torch.arange(32) + 0.5) / 32 - 0.5
        f = ((0.1 - x) / 0.1).clamp(-1, 1)
        vol.tsdf.copy_(f[:, None, None].expand(32, 32, 32))
        seen = (x < 0.1) if observed_front else (x > 0.1)
        vol.weight.copy_(seen.float()[:, None, None].expand(32, 32, 32))
        if not observed_front:
            vol.tsdf[~seen] = 1.0  # unobserved voxels read 1
        return vol

    def _ray(self):
        o = torch.tensor([[-0.45, 0.0, 0.0]])
        d = torch.tensor([[1.0, 0.0, 0.0]])
        return o, d, torch.zeros(1), torch.full((1,), 10.0)

    def test_observed_surface_is_found(self):
        vol = self._half_space(observed_front=True)
        vol.weight.fill_(1.0)
        t, n, hit = raycast_rays(vol.tsdf, vol.weight, vol.size, vol.truncation, *self._ray())
        assert bool(hit[0]) and float(t[0]) == pytest.approx(0.55, abs=1e-4)
        torch.testing.assert_close(n[0], torch.tensor([-1.0, 0.0, 0.0]), atol=1e-4, rtol=0)

    def test_unobserved_to_negative_is_no_surface(self):
        vol = self._half_space(observed_front=False)  # only the part behind the surface was seen
        _, _, hit = raycast_rays(vol.tsdf, vol.weight, vol.size, vol.truncation, *self._ray())
        assert not bool(hit[0])

    def test_scattered_unobserved_voxels(self):
        """10 % of the voxels unobserved at random (reading tsdf 1): the surface is still found, from the observed
        voxels of each stencil, to a fraction of a voxel (dropping a corner re-weights the trilinear stencil);
        demanding all 8 voxels loses a third of the rays."""
        vol = self._half_space(observed_front=True)
        g = torch.Generator().manual_seed(0)
        vol.weight.copy_((torch.rand(32, 32, 32, generator=g) > 0.1).float())
        vol.tsdf[vol.weight == 0] = 1.0
        yz = (torch.rand(200, 2, generator=g) - 0.5) * 0.8
        o = torch.cat([torch.full((200, 1), -0.45), yz], -1)
        d = torch.tensor([[1.0, 0.0, 0.0]]).expand(200, 3)
        near, far = torch.zeros(200), torch.full((200,), 10.0)
        args = (vol.tsdf, vol.weight, vol.size, vol.truncation, o, d, near, far)
        t, n, hit = raycast_rays(*args, min_observed=0.5)
        assert float(hit.float().mean()) > 0.9
        err = (t[hit] - 0.55).abs() / vol.voxel_size
        assert float(err.max()) < 0.3 and float(err.median()) < 0.05
        ang = torch.rad2deg(torch.acos((n[hit] * torch.tensor([-1.0, 0.0, 0.0])).sum(-1).clamp(-1, 1)))
        assert float(ang.max()) < 90.0 and float(ang.median()) < 8.0 and float(torch.quantile(ang, 0.9)) < 25.0
        _, _, strict = raycast_rays(*args, min_observed=1.0)
        assert float(strict.float().mean()) < 0.7


def test_empty_volume_is_all_invalid():
    vol = TSDFVolume(16, 1.0, 0.2)
    res = raycast_tsdf(vol, K, torch.eye(4, dtype=torch.float64), H, W)
    assert not bool(res.valid.any()) and float(res.depth.abs().sum()) == 0 and torch.isfinite(res.normals).all()


def test_camera_outside_looking_away():
    vol = TSDFVolume(16, 1.0, 0.2)
    vol.weight.fill_(1.0)
    vol.tsdf.fill_(-1.0)
    T = _pose([0.0, 0.0, -3.0], [0.0, 0.0, -6.0])
    assert not bool(raycast_tsdf(vol, K, T, H, W).valid.any())


class TestBadInput:
    def test_errors(self, plane):
        vol, T_vw = plane
        with pytest.raises(TypeError, match="volume"):
            raycast_tsdf(vol.tsdf, K, T_vw, H, W)
        with pytest.raises(ShapeError, match="K"):
            raycast_tsdf(vol, K[:2], T_vw, H, W)
        with pytest.raises(ValueError, match="T_vol_cam"):
            raycast_tsdf(vol, K, T_vw[:3], H, W)
        with pytest.raises(ShapeError, match="hint_depth"):
            raycast_tsdf(vol, K, T_vw, H, W, hint_depth=torch.ones(H + 1, W))
        with pytest.raises(ValueError, match="height"):
            raycast_tsdf(vol, K, T_vw, 0, W)
        with pytest.raises(ValueError, match="step"):
            raycast_tsdf(vol, K, T_vw, H, W, step=0.0)
