"""The trajectory's refinement at the end of a sequence (:func:`objmap.pipeline.objects.refine_trajectory`)
against known poses: an exact, asymmetric box chair seen in each frame from its true pose, its recorded
poses off by known rigid errors; aligned to its surface, each recovers the true pose. Frames held at one pose
stay at one pose, and a view with no point near the surface changes nothing."""

from __future__ import annotations

import math

import numpy as np
import torch
import trimesh

from objmap.geometry.lie import se3_exp
from objmap.pipeline.objects import REFINE_RUN_POINTS, refine_trajectory

REACH = 0.03


def _chair() -> trimesh.Trimesh:
    """A seat, a backrest and one front leg: no symmetry a rigid alignment could slide along."""
    parts = [
        trimesh.creation.box((0.45, 0.05, 0.45), trimesh.transformations.translation_matrix((0, 0.45, 0))),
        trimesh.creation.box((0.45, 0.5, 0.05), trimesh.transformations.translation_matrix((0, 0.72, -0.2))),
        trimesh.creation.box((0.05, 0.45, 0.05), trimesh.transformations.translation_matrix((0.2, 0.22, 0.2))),
    ]
    return trimesh.util.concatenate(parts)


def _pose(t, yaw_deg) -> torch.Tensor:
    a = math.radians(yaw_deg)
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = torch.tensor([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    T[:3, 3] = torch.tensor(t, dtype=torch.float64)
    return T


def _view(mesh, T_true, seed) -> torch.Tensor:
    """500 points of the chair's surface at its true world pose (a frame's object points)."""
    p = torch.from_numpy(trimesh.sample.sample_surface(mesh, 500, seed=seed)[0])
    return p @ T_true[:3, :3].T + T_true[:3, 3]


def _error(k) -> torch.Tensor:
    """A known rigid error of 1-1.7 cm and 1-2 degrees, different in every frame."""
    g = torch.Generator().manual_seed(100 + k)
    xi = torch.cat([0.01 * (1 + 0.7 * torch.rand(3, generator=g)) * torch.sign(torch.randn(3, generator=g)),
                    math.radians(1.5) * torch.randn(3, generator=g).clamp(-1.3, 1.3)]).double()  # fmt: skip
    return se3_exp(xi)


def _gap(A: torch.Tensor, B: torch.Tensor) -> tuple[float, float]:
    """Translation (m) and rotation (degrees) between two poses."""
    d = torch.linalg.inv(A) @ B
    angle = math.degrees(math.acos(max(-1.0, min(1.0, (float(torch.trace(d[:3, :3])) - 1) / 2))))
    return float((A[:3, 3] - B[:3, 3]).norm()), angle


def test_each_pose_aligned_to_the_surface_recovers_the_true_pose():
    mesh = _chair()
    surface = torch.from_numpy(trimesh.sample.sample_surface(mesh, 20000, seed=0)[0])
    truth = {k: _pose((0.3 + 0.04 * k, 0.0, 1.5 - 0.02 * k), 10.0 * k) for k in range(6)}
    recorded = {k: (k / 30.0, truth[k] @ _error(k)) for k in truth}
    views = {k: _view(mesh, truth[k], seed=k + 1) for k in truth}
    before = [_gap(truth[k], recorded[k][1]) for k in truth]
    assert min(t for t, _ in before) > 0.01  # the errors are real
    refined = refine_trajectory(recorded, views, surface, REACH)
    assert sorted(refined) == sorted(truth)
    for k in truth:
        t, r = _gap(truth[k], refined[k])
        assert t < 0.003 and r < 0.5, (k, t, r, before[k])
        R = refined[k][:3, :3]
        assert torch.allclose(R.T @ R, torch.eye(3, dtype=torch.float64), atol=1e-9)


def test_frames_held_at_one_pose_keep_one_pose():
    """Frames 2-4 held at one (wrong) pose while the chair stood still: one correction for the three, to the
    truth; the frames around them are corrected on their own."""
    mesh = _chair()
    surface = torch.from_numpy(trimesh.sample.sample_surface(mesh, 20000, seed=0)[0])
    truth = {k: _pose((0.3 + 0.04 * min(max(k, 2), 4 if k <= 4 else k), 0.0, 1.5), 5.0 * k) for k in range(7)}
    for k in (3, 4):
        truth[k] = truth[2]
    recorded = {k: (k / 30.0, truth[k] @ _error(k)) for k in truth}
    for k in (3, 4):
        recorded[k] = (k / 30.0, recorded[2][1].clone())
    views = {k: _view(mesh, truth[k], seed=k + 1) for k in truth}
    refined = refine_trajectory(recorded, views, surface, REACH)
    assert torch.equal(refined[2], refined[3]) and torch.equal(refined[3], refined[4])
    for k in truth:
        t, r = _gap(truth[k], refined[k])
        assert t < 0.003 and r < 0.5, (k, t, r)


def test_a_long_held_run_is_aligned_on_a_subset_of_its_points():
    """Twelve frames held at one wrong pose (6000 points, more than a run is aligned on): one correction for
    all, to the truth, from the subset of their points."""
    mesh = _chair()
    surface = torch.from_numpy(trimesh.sample.sample_surface(mesh, 20000, seed=0)[0])
    T_true = _pose((0.3, 0.0, 1.5), 25.0)
    wrong = T_true @ _error(0)
    recorded = {k: (k / 30.0, wrong.clone()) for k in range(12)}
    views = {k: _view(mesh, T_true, seed=k + 1) for k in recorded}
    assert sum(len(v) for v in views.values()) > REFINE_RUN_POINTS
    refined = refine_trajectory(recorded, views, surface, REACH)
    assert sorted(refined) == list(range(12))
    assert all(torch.equal(refined[0], refined[k]) for k in refined)
    t, r = _gap(T_true, refined[0])
    assert t < 0.003 and r < 0.5, (t, r, _gap(T_true, wrong))


def test_a_view_far_from_the_surface_changes_nothing():
    """A frame whose points lie beyond the reach of the surface (a pose 1 m off) keeps its pose; a frame
    without points is aligned with nothing and keeps its pose too."""
    mesh = _chair()
    surface = torch.from_numpy(trimesh.sample.sample_surface(mesh, 20000, seed=0)[0])
    T = _pose((0.3, 0.0, 1.5), 0.0)
    off = T.clone()
    off[:3, 3] += torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    recorded = {0: (0.0, off), 1: (1 / 30.0, _pose((0.5, 0.0, 1.5), 30.0))}
    refined = refine_trajectory(recorded, {0: _view(mesh, T, seed=1)}, surface, REACH)
    assert refined == {}
    assert np.isfinite(surface.numpy()).all()
