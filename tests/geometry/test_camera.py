import math

import kornia
import pytest
import torch
import torch.nn.functional as F

from objmap.geometry import (
    BackProject,
    DepthToNormals,
    ShapeError,
    backproject_depth,
    backproject_pixels,
    dx_project_points,
    normals_from_depth,
    pixel_directions,
    pixel_grid,
    pixel_rays,
    project_points,
)


def intrinsics(dtype, device, fx=300.0, fy=310.0, cx=159.5, cy=119.5):
    return torch.tensor([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=dtype, device=device)


class TestPixelGrid:
    @pytest.mark.parametrize("grid_dtype", [torch.float32, torch.float64, torch.long])
    def test_matches_meshgrid(self, device, grid_dtype):
        v, u = torch.meshgrid(torch.arange(5, device=device), torch.arange(7, device=device), indexing="ij")
        grid = pixel_grid(5, 7, device, grid_dtype)
        assert grid.shape == (5, 7, 2) and grid.dtype == grid_dtype and grid.device.type == device.type
        assert torch.equal(grid, torch.stack([u, v], -1).to(grid_dtype))  # grid[v, u] = (u, v): pixel centres

    @pytest.mark.parametrize("skew", [0.0, 2.5])
    def test_rays_are_inverse_intrinsics(self, device, dtype, tol, skew):
        K = intrinsics(dtype, device)
        K[0, 1] = skew
        rays = pixel_rays(K, 24, 32, dtype)
        uv1 = torch.cat([pixel_grid(24, 32, device, dtype), torch.ones(24, 32, 1, dtype=dtype, device=device)], -1)
        ref = uv1 @ torch.linalg.inv(K).T
        assert rays.shape == (24, 32, 3) and torch.allclose(rays, ref, atol=tol)
        assert torch.equal(rays[..., 2], torch.ones_like(rays[..., 2]))
        # projecting the ray of a pixel (no skew) gives the pixel back
        if skew == 0:
            uv = project_points(rays.reshape(-1, 3), K)
            assert torch.allclose(uv, uv1[..., :2].reshape(-1, 2), atol=tol * 100)

    def test_batched_intrinsics(self, device):
        K = torch.stack([intrinsics(torch.float64, device), intrinsics(torch.float64, device, fx=150.0, cx=10.0)])
        rays = pixel_rays(K, 4, 6, torch.float64)
        assert rays.shape == (2, 4, 6, 3)
        for b in range(2):
            assert torch.equal(rays[b], pixel_rays(K[b], 4, 6, torch.float64))

    def test_directions_gradcheck(self, device):
        uv = (torch.rand(5, 2, dtype=torch.float64, device=device) * 30).requires_grad_()
        K = intrinsics(torch.float64, device)
        K[0, 1] = 1.5
        assert torch.autograd.gradcheck(pixel_directions, (uv, K.requires_grad_()))


class TestBackProject:
    def test_matches_pinhole_formula(self, device, dtype, tol):
        K = intrinsics(dtype, device)
        depth = 0.5 + torch.rand(240, 320, dtype=dtype, device=device)
        pts, valid = BackProject()(depth, K)
        assert pts.shape == (240, 320, 3) and valid.all()
        v, u = 17, 200
        z = depth[v, u]
        ref = torch.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z])
        assert torch.allclose(pts[v, u], ref, atol=tol * 10)

    def test_roundtrip_with_projection(self, device, dtype, tol):
        K = intrinsics(dtype, device)
        depth = 0.5 + torch.rand(2, 24, 32, dtype=dtype, device=device)
        pts, _ = backproject_depth(depth, K)
        uv = project_points(pts.reshape(2, -1, 3), K)
        vv, uu = torch.meshgrid(torch.arange(24, dtype=dtype), torch.arange(32, dtype=dtype), indexing="ij")
        ref = torch.stack([uu, vv], -1).reshape(1, -1, 2).to(device)
        assert torch.allclose(uv, ref.expand_as(uv), atol=1e-3 if dtype == torch.float32 else 1e-9)
        # and back-projecting pixels with their depth gives the same points
        again = backproject_pixels(uv, depth.reshape(2, -1), K)
        assert torch.allclose(again, pts.reshape(2, -1, 3), atol=tol * 10)

    def test_batched_intrinsics(self, device, dtype):
        K = torch.stack([intrinsics(dtype, device), intrinsics(dtype, device, fx=100.0)])
        depth = torch.ones(2, 4, 5, dtype=dtype, device=device)
        pts, _ = backproject_depth(depth, K)
        assert pts.shape == (2, 4, 5, 3)
        assert not torch.allclose(pts[0], pts[1])

    def test_invalid_depth_is_masked(self, device, dtype):
        K = intrinsics(dtype, device)
        depth = torch.ones(4, 5, dtype=dtype, device=device)
        depth[0, 0], depth[1, 1], depth[2, 2] = 0.0, float("nan"), float("inf")
        pts, valid = backproject_depth(depth, K)
        assert torch.isfinite(pts).all()
        assert valid.sum() == 17 and not valid[0, 0] and not valid[1, 1] and not valid[2, 2]

    @pytest.mark.parametrize(
        "depth, K, err, match",
        [
            (torch.ones(5), torch.eye(3), ShapeError, "depth"),
            (torch.ones(4, 5), torch.eye(4), ShapeError, "K"),
            (torch.ones(4, 5, dtype=torch.int32), torch.eye(3), TypeError, "depth"),
            (-torch.ones(4, 5), torch.eye(3), ValueError, "depth"),
        ],
    )
    def test_bad_input(self, depth, K, err, match):
        with pytest.raises(err, match=match):
            backproject_depth(depth, K)


class TestProject:
    def test_analytic_jacobian_matches_autograd(self, device, dtype):
        K = intrinsics(torch.float64, device)
        pts = torch.randn(50, 3, dtype=torch.float64, device=device) + torch.tensor([0, 0, 3.0], device=device)
        J = dx_project_points(pts, K)
        J_ref = torch.func.vmap(torch.func.jacrev(lambda p: project_points(p[None], K)[0]))(pts)
        assert torch.allclose(J, J_ref, atol=1e-10)

    def test_gradcheck(self, device):
        K = intrinsics(torch.float64, device)
        pts = torch.randn(5, 3, dtype=torch.float64, device=device) + torch.tensor([0, 0, 3.0], device=device)
        assert torch.autograd.gradcheck(lambda p: project_points(p, K), (pts.requires_grad_(),))


class TestNormals:
    def test_plane_normal(self, device, dtype):
        # Plane z = 2 + 0.5 x seen by the camera: normal ~ (0.5, 0, -1)/|.|, facing the camera.
        K = intrinsics(dtype, device, fx=100.0, fy=100.0, cx=16.0, cy=12.0)
        v, u = torch.meshgrid(torch.arange(24, dtype=dtype), torch.arange(32, dtype=dtype), indexing="ij")
        a = (u.to(device) - K[0, 2]) / K[0, 0]
        depth = 2.0 / (1 - 0.5 * a)  # z = 2 + 0.5 x with x = a z
        n, valid = DepthToNormals()(depth, K)
        ref = torch.nn.functional.normalize(torch.tensor([0.5, 0.0, -1.0], dtype=dtype, device=device), dim=0)
        assert valid[1:-1, 1:-1].all() and not valid[0].any() and not valid[:, -1].any()
        assert torch.allclose(n[valid], ref.expand_as(n[valid]), atol=1e-4)

    def test_holes_invalidate_neighbours(self, device):
        K = intrinsics(torch.float64, device)
        depth = torch.ones(10, 10, dtype=torch.float64, device=device)
        depth[5, 5] = 0
        n, valid = normals_from_depth(depth, K)
        assert not valid[5, 5] and not valid[4, 5] and not valid[5, 6] and valid[3, 3]
        assert torch.isfinite(n).all()

    def test_matches_hand_written_differences(self, device, dtype):
        """The kornia differences give the normals of the hand-written replicate-padded central differences."""
        K = intrinsics(dtype, device, fx=100.0, fy=100.0, cx=16.0, cy=12.0)
        depth = 2.0 + 0.3 * torch.rand(24, 32, dtype=dtype, device=device)
        depth[5, 7] = depth[0, 3] = 0
        n, valid = normals_from_depth(depth, K)
        p = F.pad(backproject_depth(depth, K)[0].permute(2, 0, 1)[None], (1, 1, 1, 1), mode="replicate")
        du = p[..., 1:-1, 2:] - p[..., 1:-1, :-2]
        dv = p[..., 2:, 1:-1] - p[..., :-2, 1:-1]
        ref = F.normalize(torch.cross(du, dv, dim=1), dim=1)[0].permute(1, 2, 0)
        ref = torch.where((ref * p[0, :, 1:-1, 1:-1].permute(1, 2, 0)).sum(-1, keepdim=True) > 0, -ref, ref)
        torch.testing.assert_close(n[valid], ref[valid])

    def test_kornia_depth_to_normals(self, device):
        """Why normals_from_depth is not kornia's depth_to_normals: equal on a hole-free plane, wrong beside holes."""
        dtype = torch.float64
        K = intrinsics(dtype, device, fx=100.0, fy=100.0, cx=16.0, cy=12.0)
        a = (pixel_grid(24, 32, device, dtype)[..., 0] - K[0, 2]) / K[0, 0]
        depth = 2.0 / (1 - 0.5 * a)  # the plane z = 2 + 0.5 x
        ref = F.normalize(torch.tensor([0.5, 0.0, -1.0], dtype=dtype, device=device), dim=0)

        def max_angle_deg(n, valid):
            return math.degrees(float(torch.acos((n[valid] * ref).sum(-1).clamp(-1, 1)).max()))

        def kornia_normals(d):  # kornia's point away from the camera
            return -kornia.geometry.depth.depth_to_normals(d[None, None], K[None])[0].permute(1, 2, 0)

        n, valid = normals_from_depth(depth, K)
        assert max_angle_deg(n, valid) < 1e-4 and max_angle_deg(kornia_normals(depth), valid) < 1e-4
        holes = depth.clone()
        holes[torch.rand(holes.shape, generator=torch.Generator().manual_seed(0)).to(device) < 0.02] = 0
        n, valid = normals_from_depth(holes, K)
        assert max_angle_deg(n, valid) < 1e-4
        assert max_angle_deg(kornia_normals(holes), valid) > 90  # 114 degrees, quoted in the docstring
