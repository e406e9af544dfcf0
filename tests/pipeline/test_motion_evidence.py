"""The motion evidence test (:func:`objmap.pipeline.objects.no_motion_evidence`) on an analytic sphere.

Depth images of a sphere are ray-cast exactly; the reference view is one of them. A solve that wandered off a
sphere that stayed is not evidence of motion, a solve that follows a sphere that moved is — also seen from
another camera pose — and views that do not overlap decide nothing.
"""

from __future__ import annotations

import math

import torch

from objmap.pipeline.objects import no_motion_evidence, reference_view

H, W = 120, 160
K = torch.tensor([[140.0, 0, 80], [0, 140.0, 60], [0, 0, 1]], dtype=torch.float64)
RADIUS = 0.3


def _pose(t=(0.0, 0.0, 0.0), yaw_deg=0.0) -> torch.Tensor:
    a = math.radians(yaw_deg)
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = torch.tensor([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    T[:3, 3] = torch.tensor(t, dtype=torch.float64)
    return T


def _depth(T_wc: torch.Tensor, centre_w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact z-depth of the sphere (world centre ``centre_w``) seen by a camera at ``T_wc``, and its mask."""
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    d = torch.stack([u, v, torch.ones_like(u)], -1) @ torch.linalg.inv(K).T  # unit-z rays
    c = torch.linalg.inv(T_wc)[:3, :3] @ centre_w + torch.linalg.inv(T_wc)[:3, 3]
    a, b = (d * d).sum(-1), (d * c).sum(-1)
    disc = b * b - a * ((c * c).sum() - RADIUS**2)
    hit = disc > 0
    z = torch.where(hit, (b - disc.clamp_min(0).sqrt()) / a, torch.zeros_like(a))
    return z, hit


def _object_pose(centre) -> torch.Tensor:
    return _pose(tuple(centre.tolist()))


def _world_points(T_wc, depth, mask, n=300, seed=1):
    from objmap.geometry.camera import backproject_depth

    pts, valid = backproject_depth(depth, K)
    pts = pts[mask & valid]
    pts = pts[torch.randperm(len(pts), generator=torch.Generator().manual_seed(seed))[:n]]
    return pts @ T_wc[:3, :3].T + T_wc[:3, 3]


CENTRE = torch.tensor([0.1, 0.0, 1.5], dtype=torch.float64)
CAM0 = _pose()
CAM1 = _pose((0.15, 0.0, 0.05), yaw_deg=6.0)  # the camera moved between the reference and the frame


def _reference():
    z, m = _depth(CAM0, CENTRE)
    return reference_view(z, K, m, CAM0, _object_pose(CENTRE), 4000, seed=0)


def test_a_wandering_solve_is_not_evidence_of_motion():
    """The sphere stayed; the frame's solve put it 2 cm off (in x, y or z): it stays where it was."""
    ref = _reference()
    z, m = _depth(CAM1, CENTRE)
    x = _world_points(CAM1, z, m)
    for off in ((0.02, 0, 0), (0, 0.02, 0), (0, 0, -0.02)):
        moved = _object_pose(CENTRE + torch.tensor(off, dtype=torch.float64))
        assert no_motion_evidence(ref, moved, x, tol=0.1, reach=0.03) is True
    assert no_motion_evidence(ref, _object_pose(CENTRE), x, tol=0.1, reach=0.03) is True  # the solve stayed


def test_a_solve_that_follows_the_object_is_evidence():
    """The sphere moved by 1.5-4 cm and the solve followed it: evidence of motion, seen from another pose too."""
    ref = _reference()
    for off in ((0.04, 0, 0), (0, -0.03, 0), (0.015, 0.0, 0.0), (0.02, 0.0, 0.02)):
        c = CENTRE + torch.tensor(off, dtype=torch.float64)
        for cam in (CAM0, CAM1):
            z, m = _depth(cam, c)
            x = _world_points(cam, z, m)
            assert no_motion_evidence(ref, _object_pose(c), x, tol=0.1, reach=0.03) is False


def test_views_that_do_not_overlap_decide_nothing():
    """A frame whose points lie farther than ``reach`` from the reference under both hypotheses: no verdict."""
    ref = _reference()
    c = CENTRE + torch.tensor([0.5, 0.0, 0.0], dtype=torch.float64)
    z, m = _depth(CAM0, c)
    x = _world_points(CAM0, z, m)
    assert no_motion_evidence(ref, _object_pose(CENTRE + torch.tensor([0.01, 0, 0])), x, tol=0.1, reach=0.03) is None


def test_the_tolerance_is_relative():
    """The verdict flips where the ratio of the mean capped distances (still over moved) crosses ``1 + tol``."""
    ref = _reference()
    c = CENTRE + torch.tensor([0.01, 0.0, 0.0], dtype=torch.float64)
    z, m = _depth(CAM0, c)
    x = _world_points(CAM0, z, m)
    T_ref, T_moved = _object_pose(CENTRE), _object_pose(c)
    back = x @ (T_ref @ torch.linalg.inv(T_moved))[:3, :3].T + (T_ref @ torch.linalg.inv(T_moved))[:3, 3]
    d_still = torch.from_numpy(ref.tree.query(x.numpy())[0]).clamp_max(0.03)
    d_moved = torch.from_numpy(ref.tree.query(back.numpy())[0]).clamp_max(0.03)
    near = (d_still < 0.03) | (d_moved < 0.03)
    ratio = float(d_still[near].mean() / d_moved[near].mean())
    assert ratio > 1.2
    assert no_motion_evidence(ref, T_moved, x, tol=ratio * 1.01 - 1, reach=0.03) is True
    assert no_motion_evidence(ref, T_moved, x, tol=ratio * 0.99 - 1, reach=0.03) is False


def test_the_reference_view_is_the_frame_in_the_world():
    """The reference's points are the mask's depths taken to the world: on the sphere, within a micrometre."""
    z, m = _depth(CAM1, CENTRE)
    ref = reference_view(z, K, m, CAM1, _object_pose(CENTRE), 500, seed=0)
    pts = torch.from_numpy(ref.tree.data)
    assert len(pts) == 500
    assert float(((pts - CENTRE).norm(dim=-1) - RADIUS).abs().max()) < 1e-6
    assert reference_view(z, K, torch.zeros_like(m), CAM1, _object_pose(CENTRE), 500, seed=0) is None
