"""The motion evidence test (:func:`objmap.pipeline.objects.no_motion_evidence`) on an analytic sphere, and
its rigid alignment (:func:`objmap.pipeline.objects.align_to_reference`) against known motions.

Depth images of a sphere are ray-cast exactly; the reference view is one of them. A solve that wandered off a
sphere that stayed is not evidence of motion; a sphere that moved is — whether the solve followed it or lagged
behind, also seen from another camera pose — and views that do not overlap decide nothing.
"""

from __future__ import annotations

import math

import pytest
import torch
from scipy.spatial import cKDTree

from objmap.pipeline.objects import (
    ReferenceView,
    align_to_reference,
    blend_poses,
    frame_motion,
    motion_evidence,
    motion_evidence_test,
    no_motion_evidence,
    reference_view,
)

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
    """The sphere moved by 1.5-4 cm and the solve followed it: evidence of motion, seen from another pose too
    (the motion along the surface of a sphere is ambiguous in size, so no minimum motion here)."""
    ref = _reference()
    for off in ((0.04, 0, 0), (0, -0.03, 0), (0.015, 0.0, 0.0), (0.02, 0.0, 0.02)):
        c = CENTRE + torch.tensor(off, dtype=torch.float64)
        for cam in (CAM0, CAM1):
            z, m = _depth(cam, c)
            x = _world_points(cam, z, m)
            assert no_motion_evidence(ref, _object_pose(c), x, tol=0.1, reach=0.03) is False


def test_a_solve_that_lags_a_moving_object_does_not_hide_its_motion():
    """The sphere moved 3 cm towards the camera and the solve stayed where it was: the alignment of the raw
    points finds the motion (3 cm, within 2 mm), so the object is not held."""
    ref = _reference()
    c = CENTRE + torch.tensor([0.0, 0.0, -0.03], dtype=torch.float64)
    for cam in (CAM0, CAM1):
        z, m = _depth(cam, c)
        x = _world_points(cam, z, m)
        ev = motion_evidence(ref, _object_pose(CENTRE), x, reach=0.03)
        assert abs(ev.motion - 0.03) < 0.002
        assert no_motion_evidence(ref, _object_pose(CENTRE), x, tol=0.2, reach=0.03, min_motion=0.015) is False


def test_views_that_do_not_overlap_decide_nothing():
    """A frame whose points lie farther than ``reach`` from the reference under both hypotheses: no verdict."""
    ref = _reference()
    c = CENTRE + torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    z, m = _depth(CAM0, c)
    x = _world_points(CAM0, z, m)
    assert no_motion_evidence(ref, _object_pose(CENTRE + torch.tensor([0.01, 0, 0])), x, tol=0.1, reach=0.03) is None


def test_the_thresholds_are_where_the_verdict_flips():
    """The verdict flips where the fit ratio crosses ``1 + tol`` and where the motion crosses ``min_motion``."""
    ref = _reference()
    c = CENTRE + torch.tensor([0.0, 0.0, 0.01], dtype=torch.float64)
    z, m = _depth(CAM0, c)
    x = _world_points(CAM0, z, m)
    T_moved = _object_pose(c)
    ev = motion_evidence(ref, T_moved, x, reach=0.03)
    assert ev.ratio > 1.2 and abs(ev.motion - 0.01) < 0.002
    assert no_motion_evidence(ref, T_moved, x, tol=ev.ratio * 1.01 - 1, reach=0.03) is True
    assert no_motion_evidence(ref, T_moved, x, tol=ev.ratio * 0.99 - 1, reach=0.03) is False
    assert no_motion_evidence(ref, T_moved, x, tol=0.1, reach=0.03, min_motion=ev.motion * 1.01) is True
    assert no_motion_evidence(ref, T_moved, x, tol=0.1, reach=0.03, min_motion=ev.motion * 0.99) is False


def _box_points(n=3000, seed=0) -> torch.Tensor:
    """Points on three faces of a 40 x 25 x 15 cm box (no symmetry that a rigid motion could slide along)."""
    g = torch.Generator().manual_seed(seed)
    u = torch.rand(n, 2, generator=g, dtype=torch.float64)
    size = torch.tensor([0.40, 0.25, 0.15], dtype=torch.float64)
    face = torch.arange(n) % 3
    p = torch.zeros(n, 3, dtype=torch.float64)
    for k in range(3):
        sel = face == k
        axes = [a for a in range(3) if a != k]
        p[sel, axes[0]] = u[sel, 0] * size[axes[0]]
        p[sel, axes[1]] = u[sel, 1] * size[axes[1]]
    return p + torch.tensor([0.0, 0.0, 1.5], dtype=torch.float64)


def test_the_alignment_recovers_a_known_motion():
    """A known rigid motion (2 cm, 6 degrees) of an asymmetric point set: the alignment from the identity
    recovers its inverse: within a millimetre at every point, half a millimetre on average (point-to-point
    between two samplings of the surface)."""
    pts = _box_points()
    ref = ReferenceView(torch.eye(4, dtype=torch.float64), cKDTree(pts.numpy()))
    c = pts.mean(0)
    M = _pose((0.015, -0.01, 0.008), yaw_deg=6.0)  # turned about the points' centre, then moved
    M[:3, 3] = M[:3, 3] + c - M[:3, :3] @ c
    moved = _box_points(2000, seed=1) @ M[:3, :3].T + M[:3, 3]  # other samples of the moved surface
    A = align_to_reference(ref, moved, torch.eye(4, dtype=torch.float64), reach=0.05)
    err = (moved @ A[:3, :3].T + A[:3, 3]) - (moved - M[:3, 3]) @ M[:3, :3]  # A vs M^-1 at the points
    assert float(err.norm(dim=-1).max()) < 1e-3
    assert float(err.norm(dim=-1).mean()) < 5e-4


def _moved_box(t, yaw_deg: float) -> tuple[torch.Tensor, float]:
    """Other samples of the box moved by ``t`` and turned by ``yaw_deg`` about its centre (world), and the mean
    distance that motion moves them (the truth the evidence's ``motion`` measures)."""
    c = _box_points().mean(0)
    M = _pose(t, yaw_deg=yaw_deg)
    M[:3, 3] = M[:3, 3] + c - M[:3, :3] @ c
    x = _box_points(1500, seed=1) @ M[:3, :3].T + M[:3, 3]
    return x, float((x - (x - M[:3, 3]) @ M[:3, :3]).norm(dim=-1).mean())


def test_a_motion_beyond_the_reach_is_found_coarse_to_fine():
    """The box slid 7 cm (more than twice the 3 cm reach), also turned by 20 degrees, while the solve stayed
    where it was: within the reach alone the alignment stays near the identity and the points, fitting
    neither hypothesis, read as no evidence of motion (the object held, wrongly); coarse to fine from a 9 cm
    reach the alignment finds the motion, within 2 mm of the true mean displacement of the points."""
    ref = ReferenceView(torch.eye(4, dtype=torch.float64), cKDTree(_box_points().numpy()))
    still = torch.eye(4, dtype=torch.float64)  # the lagging solve: where the reference saw it
    for t, yaw in (((0.07, 0.0, 0.0), 0.0), ((0.07, 0.0, 0.0), 20.0)):
        x, true = _moved_box(t, yaw)
        if yaw == 0.0:
            assert no_motion_evidence(ref, still, x, tol=0.3, reach=0.03, min_motion=0.015) is True
        assert no_motion_evidence(ref, still, x, tol=0.3, reach=0.03, min_motion=0.015, wide_reach=0.09) is False
        ev = motion_evidence(ref, still, x, reach=0.03, wide_reach=0.09)
        assert abs(ev.motion - true) < 0.002, (t, yaw, ev.motion, true)


def test_the_wide_search_leaves_a_still_object_held():
    """The box stayed (other samples of its surface) and the solve put it 2 cm off: coarse to fine from a 9 cm
    reach the alignment still finds no motion (under a millimetre), and the object is held."""
    ref = ReferenceView(torch.eye(4, dtype=torch.float64), cKDTree(_box_points().numpy()))
    x, _ = _moved_box((0.0, 0.0, 0.0), 0.0)
    for off in ((0.02, 0.0, 0.0), (0.0, 0.0, -0.02)):
        wandered = _pose(off)
        assert no_motion_evidence(ref, wandered, x, tol=0.3, reach=0.03, min_motion=0.015, wide_reach=0.09) is True
        assert motion_evidence(ref, wandered, x, reach=0.03, wide_reach=0.09).motion < 1e-3


def test_the_second_look_leaves_a_motion_the_first_found():
    """Where the alignment within the reach finds the motion (the sphere moved 3 cm, the solve stayed), the
    test's evidence is that alignment's, exactly as without the second look; where it finds none (the box slid
    7 cm), the evidence is the coarse-to-fine alignment's."""
    ref = _reference()
    c = CENTRE + torch.tensor([0.0, 0.0, -0.03], dtype=torch.float64)
    z, m = _depth(CAM1, c)
    x = _world_points(CAM1, z, m)
    verdict, ev = motion_evidence_test(ref, _object_pose(CENTRE), x, 0.2, 0.03, 0.015, wide_reach=0.09)
    first = motion_evidence(ref, _object_pose(CENTRE), x, reach=0.03)
    assert verdict is False and torch.equal(ev.A, first.A) and ev.ratio == first.ratio
    box = ReferenceView(torch.eye(4, dtype=torch.float64), cKDTree(_box_points().numpy()))
    still = torch.eye(4, dtype=torch.float64)
    x, true = _moved_box((0.07, 0.0, 0.0), 0.0)
    verdict, ev = motion_evidence_test(box, still, x, 0.3, 0.03, 0.015, wide_reach=0.09)
    assert verdict is False and torch.equal(ev.A, motion_evidence(box, still, x, 0.03, wide_reach=0.09).A)
    assert motion_evidence_test(box, still, x, 0.3, 0.03, 0.015)[0] is True  # without it: held


def test_a_small_motion_the_first_look_measured_is_not_looked_at_again():
    """The sphere moved 1 cm: the first look fits it better moved (ratio above ``1 + tol``) by a motion under
    ``min_motion``, so it is held: a motion measured, not missed; the second look is not taken (the evidence is
    the first look's, exactly)."""
    ref = _reference()
    c = CENTRE + torch.tensor([0.0, 0.0, 0.01], dtype=torch.float64)
    z, m = _depth(CAM0, c)
    x = _world_points(CAM0, z, m)
    first = motion_evidence(ref, _object_pose(c), x, reach=0.03)
    assert first.ratio > 1.1
    verdict, ev = motion_evidence_test(ref, _object_pose(c), x, 0.1, 0.03, first.motion * 1.01, wide_reach=0.09)
    assert verdict is True and torch.equal(ev.A, first.A)


def test_padded_point_sets_align_as_each_alone():
    """Point sets of different sizes aligned at once (padded, with a mask) give each set's own alignment: two
    known motions of the box, 2000 and 1200 points; the padding, far from the surface, is ignored."""
    pts = _box_points()
    ref = ReferenceView(torch.eye(4, dtype=torch.float64), cKDTree(pts.numpy()))
    eye = torch.eye(4, dtype=torch.float64)
    sets = []
    for n, seed, (t, yaw) in ((2000, 1, ((0.015, -0.01, 0.008), 6.0)), (1200, 2, ((-0.01, 0.005, 0.012), -4.0))):
        M = _pose(t, yaw_deg=yaw)
        sets.append(_box_points(n, seed=seed) @ M[:3, :3].T + M[:3, 3])
    points = torch.full((2, 2000, 3), 5.0, dtype=torch.float64)  # padding 5 m away: no correspondence
    mask = torch.zeros(2, 2000, dtype=torch.bool)
    for i, x in enumerate(sets):
        points[i, : len(x)], mask[i, : len(x)] = x, True
    both = align_to_reference(ref, points, eye.repeat(2, 1, 1), reach=0.05, mask=mask)
    for i, x in enumerate(sets):
        alone = align_to_reference(ref, x, eye, reach=0.05)
        assert torch.allclose(both[i], alone, atol=1e-12)
        assert not torch.allclose(alone, eye, atol=1e-3)  # each moved


def test_the_reference_view_is_the_frame_in_the_world():
    """The reference's points are the mask's depths taken to the world: on the sphere, within a micrometre."""
    z, m = _depth(CAM1, CENTRE)
    ref = reference_view(z, K, m, CAM1, _object_pose(CENTRE), 500, seed=0)
    pts = torch.from_numpy(ref.tree.data)
    assert len(pts) == 500
    assert float(((pts - CENTRE).norm(dim=-1) - RADIUS).abs().max()) < 1e-6
    assert reference_view(z, K, torch.zeros_like(m), CAM1, _object_pose(CENTRE), 500, seed=0) is None


def test_blend_poses_follows_the_geodesic():
    """The blended pose is ``T_a`` at 0 and ``T_b`` at 1; in between its translation is on the segment and its
    rotation on the geodesic: about the same axis as the relative rotation (here y), by that fraction of its
    angle (against the closed form of a rotation about y)."""
    Ta = _pose((0.1, 0.0, 1.0), yaw_deg=10.0)
    Tb = _pose((0.3, 0.2, 1.4), yaw_deg=50.0)
    assert torch.allclose(blend_poses(Ta, Tb, 0.0), Ta, atol=1e-12)
    assert torch.allclose(blend_poses(Ta, Tb, 1.0), Tb, atol=1e-12)
    for w in (0.25, 0.3, 0.5):
        T = blend_poses(Ta, Tb, w)
        ref = _pose(tuple(((1 - w) * Ta[:3, 3] + w * Tb[:3, 3]).tolist()), yaw_deg=10.0 + w * 40.0)
        assert torch.allclose(T, ref, atol=1e-12), w
    # a rotation fraction of its own: the translation as before, the yaw by that fraction
    for w, w_r in ((0.1, 0.3), (0.5, 0.0), (0.0, 1.0)):
        T = blend_poses(Ta, Tb, w, w_rotation=w_r)
        ref = _pose(tuple(((1 - w) * Ta[:3, 3] + w * Tb[:3, 3]).tolist()), yaw_deg=10.0 + w_r * 40.0)
        assert torch.allclose(T, ref, atol=1e-12), (w, w_r)


def test_frame_motion_is_the_root_of_a_step_of_several_frames():
    """A motion that spans n frames (an object held for n - 1) gives back the one-frame motion whose n-fold
    composition it is: a screw (turn about y while translating, the chair on the floor) and a general one."""
    from scipy.spatial.transform import Rotation

    M1 = _pose((0.012, 0.0, -0.008), yaw_deg=2.5)
    M2 = torch.eye(4, dtype=torch.float64)
    M2[:3, :3] = torch.from_numpy(Rotation.from_rotvec([0.03, -0.05, 0.02]).as_matrix())
    M2[:3, 3] = torch.tensor([0.004, -0.02, 0.011], dtype=torch.float64)
    for M in (M1, M2):
        for n in (1, 2, 3, 5):
            step = torch.linalg.matrix_power(M, n)
            assert torch.allclose(frame_motion(step, n), M, atol=1e-10), n
        # the naive reading of a two-frame step as one frame's motion doubles the speed
        assert not torch.allclose(M @ M, M, atol=1e-3)
    with pytest.raises(ValueError, match="frames"):
        frame_motion(M1, 0)


def test_blend_poses_matches_scipy_slerp():
    """Any two rotations: the blend's rotation is SciPy's spherical linear interpolation (``Slerp``)."""
    from scipy.spatial.transform import Rotation, Slerp

    rots = Rotation.from_rotvec([[0.3, -1.1, 0.4], [-0.8, 0.2, 1.5]])
    Ta, Tb = torch.eye(4, dtype=torch.float64), torch.eye(4, dtype=torch.float64)
    Ta[:3, :3], Tb[:3, :3] = (torch.from_numpy(m) for m in rots.as_matrix())
    slerp = Slerp([0.0, 1.0], rots)
    for w in (0.1, 0.3, 0.7):
        R = blend_poses(Ta, Tb, w)[:3, :3].numpy()
        assert abs(R - slerp([w]).as_matrix()[0]).max() < 1e-10, w
