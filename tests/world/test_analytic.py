import math

import pytest
import torch

from objmap.geometry import backproject_depth, transform_points
from objmap.world.analytic import BoxUnion, box_sdf, orbit_poses, render_sdf_depth, sphere_sdf, toy_chair


def intrinsics(dtype=torch.float64):
    return torch.tensor([[120.0, 0, 39.5], [0, 120.0, 29.5], [0, 0, 1]], dtype=dtype)


class TestPrimitives:
    def test_box_sdf_against_brute_force(self):
        # Distance to the box surface by dense sampling of its faces.
        c, h = torch.tensor([0.1, -0.2, 0.3]), torch.tensor([0.3, 0.2, 0.1])
        g = torch.linspace(-1, 1, 81)
        faces = []
        for axis in range(3):
            for sign in (-1, 1):
                u, v = torch.meshgrid(g, g, indexing="ij")
                p = torch.zeros(u.numel(), 3)
                others = [a for a in range(3) if a != axis]
                p[:, axis] = sign
                p[:, others[0]], p[:, others[1]] = u.flatten(), v.flatten()
                faces.append(c + p * h)
        surface = torch.cat(faces)
        q = torch.randn(200, 3) * 0.5
        ref = torch.cdist(q, surface).min(1).values
        inside = ((q - c).abs() < h).all(-1)
        ref = torch.where(inside, -ref, ref)
        assert torch.allclose(box_sdf(q, c, h), ref, atol=0.01)

    def test_union_is_min(self):
        u = BoxUnion(torch.tensor([[0.0, 0, 0], [1.0, 0, 0]]), torch.full((2, 3), 0.2))
        q = torch.randn(50, 3)
        ref = torch.minimum(box_sdf(q, u.centers[0], u.half_extents[0]), box_sdf(q, u.centers[1], u.half_extents[1]))
        assert torch.equal(u.sdf(q), ref)

    def test_toy_chair_frame(self):
        lo, hi = toy_chair().bounds()
        assert hi[1] - lo[1] > 0.7  # y is up, the chair is about 0.8 m tall
        assert toy_chair().sdf(torch.zeros(1, 3)) < 0  # the seat contains the origin


class TestSphereTrace:
    def test_depth_of_sphere_matches_ray_intersection(self):
        K = intrinsics()
        center, r = torch.tensor([0.05, -0.02, 0.0], dtype=torch.float64), 0.3
        T = orbit_poses(1, 1.5, 20.0, dtype=torch.float64)[0]
        depth = render_sdf_depth(lambda p: sphere_sdf(p, center, r), K, T, 60, 80)
        # Analytic: rays o + t d with unit-z camera directions; smallest root of |o + t d - c| = r.
        v, u = torch.meshgrid(torch.arange(60.0), torch.arange(80.0), indexing="ij")
        d_cam = torch.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], torch.ones_like(u)], -1).double()
        d = d_cam.reshape(-1, 3) @ T[:3, :3].T
        oc = T[:3, 3] - center
        a, b, c = (d * d).sum(-1), 2 * (d @ oc), oc @ oc - r * r
        disc = b * b - 4 * a * c
        t = torch.where(disc > 0, (-b - disc.clamp_min(0).sqrt()) / (2 * a), torch.zeros_like(a)).reshape(60, 80)
        hit = disc.reshape(60, 80) > 1e-3  # away from grazing rays
        assert ((depth > 0) == (disc.reshape(60, 80) > 0))[hit | (disc.reshape(60, 80) < -1e-3)].all()
        err = (depth[hit] - t[hit]).abs()
        assert err.max() < 3e-4 and err.mean() < 2e-5  # sub-millimetre; the worst are near-grazing rays

    @pytest.mark.parametrize("view", range(3))
    def test_backprojected_depth_lies_on_surface(self, view):
        chair = toy_chair(torch.float64)
        T = orbit_poses(3, 1.6, 35.0, dtype=torch.float64)[view]
        depth = render_sdf_depth(chair.sdf, intrinsics(), T, 60, 80)
        pts, valid = backproject_depth(depth, intrinsics())
        assert valid.sum() > 200
        assert chair.sdf(transform_points(T, pts[valid])).abs().max() < 1e-4


class TestOrbit:
    def test_cameras_look_at_target(self):
        poses = orbit_poses(8, 2.0, 30.0, target=(0.1, 0.2, 0.3), dtype=torch.float64)
        target = torch.tensor([0.1, 0.2, 0.3], dtype=torch.float64)
        for T in poses:
            to_target = torch.nn.functional.normalize(target - T[:3, 3], dim=0)
            assert torch.allclose(T[:3, 2], to_target)  # z forward
            assert T[1, 1] < 0  # camera y (down) points against world y (up)
            assert torch.allclose(torch.det(T[:3, :3]), torch.tensor(1.0, dtype=torch.float64))
            assert math.isclose(float((T[:3, 3] - target).norm()), 2.0, rel_tol=1e-9)
