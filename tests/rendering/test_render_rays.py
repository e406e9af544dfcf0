"""Tests for objmap.rendering.rays: pixel rays, frame changes and depth sampling."""

from __future__ import annotations

import math

import pytest
import torch

from objmap.geometry.checks import ShapeError
from objmap.rendering import RayBundle, rays_from_pixels, sample_along_rays, transform_rays


def _K(dtype, device, skew=0.0):
    return torch.tensor([[525.0, skew, 319.5], [0.0, 520.0, 239.5], [0.0, 0.0, 1.0]], dtype=dtype, device=device)


def _pose(dtype, device, scale=1.0, angle=0.7):
    c, s = math.cos(angle), math.sin(angle)
    R = torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=dtype)
    R = R @ torch.tensor([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]], dtype=dtype)
    T = torch.eye(4, dtype=dtype)
    T[:3, :3] = scale * R
    T[:3, 3] = torch.tensor([0.3, -1.2, 2.0], dtype=dtype)
    return T.to(device)


def _project(K, p_cam):
    uvw = p_cam @ K.transpose(-1, -2)
    return uvw[..., :2] / uvw[..., 2:3]


class TestRaysFromPixels:
    def test_principal_point_looks_down_z(self, device, dtype, tol):
        K = _K(dtype, device)
        rays = rays_from_pixels(torch.tensor([[319.5, 239.5]], dtype=dtype, device=device), K)
        assert isinstance(rays, RayBundle)
        torch.testing.assert_close(rays.directions, torch.tensor([[0.0, 0.0, 1.0]], dtype=dtype, device=device))
        torch.testing.assert_close(rays.origins, torch.zeros(1, 3, dtype=dtype, device=device))

    @pytest.mark.parametrize("scale", [1.0, 2.5])
    @pytest.mark.parametrize("skew", [0.0, 3.0])
    def test_t_is_camera_z_depth_and_reprojects(self, scale, skew, device, dtype):
        K = _K(dtype, device, skew)
        T_wc = _pose(dtype, device, scale)
        uv = torch.rand(50, 2, dtype=dtype, device=device) * torch.tensor([640.0, 480.0], dtype=dtype, device=device)
        rays = rays_from_pixels(uv, K, T_wc, near=0.5, far=4.0)
        t = torch.rand(50, dtype=dtype, device=device) * 5 + 0.1
        p_world = rays.origins + t[:, None] * rays.directions
        T_cw = torch.linalg.inv(T_wc)
        p_cam = p_world @ T_cw[:3, :3].T + T_cw[:3, 3]
        rtol = 1e-4 if dtype == torch.float32 else 1e-10
        torch.testing.assert_close(p_cam[:, 2], t, rtol=rtol, atol=rtol)
        torch.testing.assert_close(_project(K, p_cam), uv, rtol=rtol, atol=rtol * 640)
        assert rays.near.shape == rays.far.shape == (50,)
        assert (rays.near == 0.5).all() and (rays.far == 4.0).all()

    def test_broadcast_batch(self, device, dtype):
        B, N = 3, 8
        uv = torch.rand(B, N, 2, dtype=dtype, device=device) * 400
        K = _K(dtype, device).expand(B, 3, 3).clone()
        K[1, 0, 0] = 300.0
        T = torch.stack([_pose(dtype, device, angle=a) for a in (0.1, 0.2, 0.3)])
        rays = rays_from_pixels(uv, K, T)
        assert rays.origins.shape == rays.directions.shape == (B, N, 3)
        assert rays.near.shape == rays.far.shape == (B, N)
        for b in range(B):
            rb = rays_from_pixels(uv[b], K[b], T[b])
            torch.testing.assert_close(rays.directions[b], rb.directions)
            torch.testing.assert_close(rays.origins[b], rb.origins)
        # one K, one pose for a batch of pixel sets
        rays1 = rays_from_pixels(uv, K[0], T[0])
        torch.testing.assert_close(rays1.directions[2], rays_from_pixels(uv[2], K[0], T[0]).directions)

    def test_tensor_bounds(self, device, dtype):
        uv = torch.rand(6, 2, dtype=dtype, device=device)
        near = torch.linspace(0.1, 0.6, 6, dtype=dtype, device=device)
        rays = rays_from_pixels(uv, _K(dtype, device), near=near, far=near + 1)
        torch.testing.assert_close(rays.far - rays.near, torch.ones(6, dtype=dtype, device=device))

    def test_differentiable_wrt_pose_under_jacrev(self, device):
        K = _K(torch.float64, device)
        uv = torch.rand(4, 2, dtype=torch.float64, device=device) * 400
        T = _pose(torch.float64, device)
        J = torch.func.jacrev(lambda T_: rays_from_pixels(uv, K, T_).directions)(T)
        assert J.shape == (4, 3, 4, 4) and torch.isfinite(J).all()

    @pytest.mark.parametrize(
        "pixels, K, T, name",
        [
            ((5, 3), (3, 3), None, "pixels"),
            ((5, 2), (3, 4), None, "K"),
            ((5, 2), (3, 3), (3, 4), "T_world_cam"),
        ],
    )
    def test_bad_shapes(self, pixels, K, T, name):
        K_ = torch.eye(3) if K == (3, 3) else torch.zeros(K)
        T_ = None if T is None else torch.zeros(T)
        with pytest.raises(ShapeError, match=name):
            rays_from_pixels(torch.zeros(pixels), K_, T_)

    def test_bad_values(self):
        K = torch.eye(3)
        K[0, 0] = -1.0
        with pytest.raises(ValueError, match="K"):
            rays_from_pixels(torch.zeros(2, 2), K)
        T = torch.eye(4)
        T[3, 0] = 1.0
        with pytest.raises(ValueError, match="T_world_cam"):
            rays_from_pixels(torch.zeros(2, 2), torch.eye(3), T)


class TestTransformRays:
    @pytest.mark.parametrize("scale", [1.0, 0.4])
    def test_preserves_depth(self, scale, device, dtype):
        K = _K(dtype, device)
        uv = torch.rand(20, 2, dtype=dtype, device=device) * 400
        cam = rays_from_pixels(uv, K, near=1.0, far=3.0)
        T_obj_cam = _pose(dtype, device, scale)
        obj = transform_rays(cam, T_obj_cam)
        t = torch.rand(20, 1, dtype=dtype, device=device) * 3
        p_cam = cam.origins + t * cam.directions
        p_obj = obj.origins + t * obj.directions
        expected = p_cam @ T_obj_cam[:3, :3].T + T_obj_cam[:3, 3]
        atol = 1e-5 if dtype == torch.float32 else 1e-12
        torch.testing.assert_close(p_obj, expected, atol=atol, rtol=atol)
        assert torch.equal(obj.near, cam.near) and torch.equal(obj.far, cam.far)


class TestSampleAlongRays:
    def test_bin_centres(self, device, dtype, tol):
        near = torch.tensor([1.0, 2.0], dtype=dtype, device=device)
        far = torch.tensor([2.0, 6.0], dtype=dtype, device=device)
        t = sample_along_rays(near, far, 4, stratified=False)
        expected = torch.tensor([[1.125, 1.375, 1.625, 1.875], [2.5, 3.5, 4.5, 5.5]], dtype=dtype, device=device)
        torch.testing.assert_close(t, expected, atol=tol, rtol=0)

    @pytest.mark.parametrize("n_samples", [1, 7, 64])
    def test_stratified_in_bins(self, n_samples, device, dtype):
        near = torch.rand(3, 10, dtype=dtype, device=device)
        far = near + torch.rand(3, 10, dtype=dtype, device=device) + 0.5
        gen = torch.Generator(device=device).manual_seed(3)
        t = sample_along_rays(near, far, n_samples, stratified=True, generator=gen)
        assert t.shape == (3, 10, n_samples)
        width = ((far - near) / n_samples).unsqueeze(-1)
        bin_lo = near.unsqueeze(-1) + torch.arange(n_samples, dtype=dtype, device=device) * width
        eps = 1e-6 if dtype == torch.float32 else 1e-12
        assert ((t >= bin_lo - eps) & (t <= bin_lo + width + eps)).all()
        if n_samples > 1:
            assert (t.diff(dim=-1) >= -eps).all()
        gen2 = torch.Generator(device=device).manual_seed(3)
        assert torch.equal(t, sample_along_rays(near, far, n_samples, stratified=True, generator=gen2))
        # jitter really moves the samples off the centres
        assert not torch.allclose(t, sample_along_rays(near, far, n_samples, stratified=False))

    def test_gradient_wrt_bounds(self, device):
        near = torch.rand(5, dtype=torch.float64, device=device).requires_grad_()
        far = (near.detach() + 1).requires_grad_()
        assert torch.autograd.gradcheck(lambda a, b: sample_along_rays(a, b, 8), (near, far))

    def test_bad_input(self):
        with pytest.raises(ShapeError, match="far"):
            sample_along_rays(torch.zeros(4), torch.ones(5), 8)
        with pytest.raises(ValueError, match="n_samples"):
            sample_along_rays(torch.zeros(4), torch.ones(4), 0)
