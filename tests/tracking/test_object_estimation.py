"""Coarse estimation and dense refinement recover a known object pose with analytic stand-ins for F0 and F1."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from objmap.geometry.lie import se3_exp
from objmap.tracking.objects import ObjectEstimator, ObjectEstimatorConfig, observe, pose_to_sim3, sim3_to_pose
from objmap.world.analytic import render_sdf_depth

HALF = torch.tensor([0.30, 0.20, 0.12], dtype=torch.float64)  # an asymmetric box: its pose is unique up to flips


def box_sdf(v: torch.Tensor) -> torch.Tensor:
    q = v.abs() - HALF.to(v.dtype)
    return q.clamp_min(0).norm(dim=-1) + q.max(-1).values.clamp_max(0)


class BoxSDF(nn.Module):
    """F0 stand-in: the exact SDF of the box (the code has no effect)."""

    config = {"latent_dim": 4}

    def forward(self, points, z):
        return box_sdf(points) + 0.0 * z.sum(-1, keepdim=True)


class BoxOccupancy(nn.Module):
    """F1 stand-in: occupancy logits of the box, sharp enough to place its surface."""

    config = {"latent_dim": 3}

    def decode(self, features, points, z1=None):
        return -40.0 * box_sdf(points) + 0.0 * (z1.sum(-1, keepdim=True) if z1 is not None else 0.0)


def _scene(seed=0):
    """A camera looking at the box (scale 1.5) from 1.2 m; returns depth, K, mask and the true P."""
    K = torch.tensor([[200.0, 0, 79.5], [0, 200.0, 59.5], [0, 0, 1]], dtype=torch.float64)
    R = se3_exp(torch.tensor([0, 0, 0, 0.3, -0.6, 0.2], dtype=torch.float64))[:3, :3]
    T_co = torch.eye(4, dtype=torch.float64)
    T_co[:3, :3], T_co[:3, 3] = R, torch.tensor([0.05, -0.02, 1.2], dtype=torch.float64)
    s = 1.5
    P = pose_to_sim3(T_co, s)

    def sdf_cam(x):  # metric SDF in the camera frame
        return s * box_sdf((x @ P[:3, :3].T + P[:3, 3]))

    depth = render_sdf_depth(sdf_cam, K, torch.eye(4, dtype=torch.float64), 120, 160)
    mask = depth > 0
    return depth, K, mask, P, s


@pytest.fixture(scope="module")
def scene():
    return _scene()


def _rot_err_deg(P, Q):
    Ta, _ = sim3_to_pose(P)
    Tb, _ = sim3_to_pose(Q)
    c = ((Ta[:3, :3].T @ Tb[:3, :3]).diagonal().sum() - 1) / 2
    return math.degrees(math.acos(max(-1.0, min(1.0, float(c)))))


def test_coarse_recovers_a_perturbed_pose(scene):
    depth, K, mask, P_true, s = scene
    assert mask.sum() > 500
    est = ObjectEstimator(None, BoxSDF(), BoxOccupancy(), ObjectEstimatorConfig(coarse_iters=15))
    delta = torch.tensor([0.03, -0.02, 0.02, 0.05, -0.04, 0.06], dtype=torch.float64)
    P0 = se3_exp(delta) @ P_true
    obs = observe(depth, K, mask, est.cfg, P0)
    P, z0, info = est.coarse(P0, torch.zeros(4, dtype=torch.float64), obs, pose_dof=6)
    assert torch.isfinite(P).all()
    assert _rot_err_deg(P, P_true) < 0.5 < _rot_err_deg(P0, P_true)
    t_err = (sim3_to_pose(P)[0][:3, 3] - sim3_to_pose(P_true)[0][:3, 3]).norm()
    assert t_err < 0.005
    assert float(info.cost[..., -1] if info.cost.dim() else info.cost) < float(info.cost_history[0])


@pytest.mark.parametrize("lambda_r0, tol", [(0.0, 0.01), (2.5, 0.05)])
def test_coarse_with_free_scale_recovers_the_scale(scene, lambda_r0, tol):
    """The SDF term alone pins the scale to 1%; the sparse rendering term (16 samples a ray, a sharp occupancy
    ramp) leaves a few percent (measured 3.1%)."""
    depth, K, mask, P_true, s = scene
    est = ObjectEstimator(None, BoxSDF(), BoxOccupancy(), ObjectEstimatorConfig(coarse_iters=20, lambda_r0=lambda_r0))
    A = torch.eye(4, dtype=torch.float64)
    A[:3, :3] *= 1.1  # 10% too small an object
    P0 = A @ P_true
    obs = observe(depth, K, mask, est.cfg, P0)
    P, _, _ = est.coarse(P0, torch.zeros(4, dtype=torch.float64), obs, pose_dof=7)
    _, s_est = sim3_to_pose(P)
    assert abs(float(s_est) / s - 1) < tol


def test_dense_refinement_recovers_a_perturbed_pose(scene):
    depth, K, mask, P_true, s = scene
    est = ObjectEstimator(None, BoxSDF(), BoxOccupancy(), ObjectEstimatorConfig(dense_iters=15))
    P0 = se3_exp(torch.tensor([0.02, 0.01, -0.02, -0.04, 0.03, 0.03], dtype=torch.float64)) @ P_true
    obs = observe(depth, K, mask, est.cfg, P0)
    P, z1, _ = est.refine(P0, torch.zeros(3, dtype=torch.float64), None, obs)
    assert _rot_err_deg(P, P_true) < 1.0 < _rot_err_deg(P0, P_true)
    assert (sim3_to_pose(P)[0][:3, 3] - sim3_to_pose(P_true)[0][:3, 3]).norm() < 0.01


def test_local_step_bounds_against_known_transforms(scene):
    """local_step measures the object's turn and shift between two Sim(3)s: a known turn about a random axis
    and a known shift (in units of the object's size) either side of the bounds."""
    _, _, _, P_true, s = scene
    est = ObjectEstimator(None, BoxSDF(), BoxOccupancy(), ObjectEstimatorConfig())
    axis = torch.tensor([0.3, -0.8, 0.5], dtype=torch.float64)
    axis = axis / axis.norm()
    T, _ = sim3_to_pose(P_true)

    def moved(angle_deg=0.0, shift=0.0):
        M = se3_exp(torch.cat([torch.zeros(3, dtype=torch.float64), axis * math.radians(angle_deg)]))
        T2 = T.clone()
        T2[:3, :3] = T[:3, :3] @ M[:3, :3]
        T2[:3, 3] = T[:3, 3] + shift * s * axis
        return pose_to_sim3(T2, s)

    assert est.local_step(P_true, moved(19.0)) and not est.local_step(P_true, moved(21.0))
    assert est.local_step(P_true, moved(shift=0.09)) and not est.local_step(P_true, moved(shift=0.11))
    assert not est.local_step(P_true, torch.full((4, 4), float("nan"), dtype=torch.float64))
    free = ObjectEstimator(None, BoxSDF(), BoxOccupancy(), ObjectEstimatorConfig(dense_max_rotation_deg=None))
    assert free.local_step(P_true, moved(90.0)) and not free.local_step(P_true, moved(shift=0.2))


def test_dense_refinement_beyond_the_bound_returns_its_start(scene):
    """From 30 degrees off, the unbounded refinement turns the box back by more than 20 degrees; with the
    default bound (20 degrees) that step counts as a divergence and the start pose and code stand."""
    depth, K, mask, P_true, s = scene
    P0 = se3_exp(torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, math.radians(30.0)], dtype=torch.float64)) @ P_true
    z = torch.full((3,), 0.25, dtype=torch.float64)
    free = ObjectEstimator(
        None, BoxSDF(), BoxOccupancy(), ObjectEstimatorConfig(dense_iters=30, dense_max_rotation_deg=None)
    )
    obs = observe(depth, K, mask, free.cfg, P0)
    P_free, _, _ = free.refine(P0, z, None, obs)
    assert _rot_err_deg(P_free, P0) > 20.0 and _rot_err_deg(P_free, P_true) < 10.0
    bounded = ObjectEstimator(None, BoxSDF(), BoxOccupancy(), ObjectEstimatorConfig(dense_iters=30))
    P_b, z_b, info = bounded.refine(P0, z, None, obs)
    assert torch.equal(P_b, P0) and torch.equal(z_b, z) and not bool(info.failed)


def test_estimator_bounds_must_be_positive():
    with pytest.raises(ValueError, match="dense_max_rotation_deg: expected a number > 0 or null"):
        ObjectEstimatorConfig(dense_max_rotation_deg=0)
    with pytest.raises(ValueError, match="dense_max_translation"):
        ObjectEstimatorConfig(dense_max_translation="far")


def test_observe_needs_enough_pixels(scene):
    depth, K, mask, _, _ = scene
    tiny = torch.zeros_like(mask)
    tiny[60, 80] = True
    assert observe(depth, K, tiny, ObjectEstimatorConfig()) is None
    nan_depth = torch.full_like(depth, float("nan"))
    assert observe(nan_depth, K, mask, ObjectEstimatorConfig()) is None


def test_sim3_round_trip():
    T = se3_exp(torch.tensor([0.1, 0.2, 0.3, 0.4, -0.2, 0.1], dtype=torch.float64))
    T2, s = sim3_to_pose(pose_to_sim3(T, 0.7))
    assert torch.allclose(T2, T, atol=1e-12) and abs(float(s) - 0.7) < 1e-12


def _residuals(block, P, z):
    """A block's residuals at ``(P, z)``, evaluated as the solver does (vmap over its data)."""
    return torch.func.vmap(lambda d: block.fn(P, z, d))(block.data)


def test_residuals_are_those_of_the_stage_modules(scene):
    """The solver's rendering residuals come from the estimator's stage modules: changing a setting of one
    (SdfToOccupancy's sigma, RayMarcher's samples, RenderLoss's kind) changes them; at the true pose, a
    ray through the box renders its analytic depth."""
    depth, K, mask, P_true, s = scene
    est = ObjectEstimator(None, BoxSDF(), BoxOccupancy(), ObjectEstimatorConfig(n_samples=64))
    obs = observe(depth, K, mask, est.cfg, P_true)
    z0 = torch.zeros(4, dtype=torch.float64)

    def render(blocks):
        (blk,) = [b for b in blocks if b.name == "render"]
        return _residuals(blk, P_true, z0).flatten(), blk

    base, blk = render(est.coarse_blocks(P_true, obs))
    hits = torch.isfinite(obs.ray_depth)
    wr = (est.cfg.lambda_r0 / len(blk.data)) ** 0.5
    # measured rays: the rendered depth of the box matches the analytic depth to about the ramp's width
    measured = ~torch.isinf(blk.data[:, 5]) & (blk.data[:, 5] < blk.data[:, 4] - 1e-6)
    assert int(hits.sum()) > 10 and int(measured.sum()) > 10
    assert float((base[measured] / wr).abs().median()) < 0.01
    est.to_occupancy.sigma = 0.05
    wider, _ = render(est.coarse_blocks(P_true, obs))
    assert float((wider - base).abs().max()) > 1e-3
    est.to_occupancy.sigma = est.cfg.sigma
    est.marcher.n_samples = 4
    coarse_samples, _ = render(est.coarse_blocks(P_true, obs))
    assert float((coarse_samples - base).abs().max()) > 1e-3
    est.marcher.n_samples = 64
    torch.testing.assert_close(render(est.coarse_blocks(P_true, obs))[0], base)  # restored: the same again
    est.render_loss.kind = "huber"
    est.render_loss.delta = 0.001
    huber, _ = render(est.coarse_blocks(P_true, obs))
    big = (base / wr).abs() > 0.002
    assert bool(big.any())
    assert bool((huber[big].abs() < base[big].abs()).all())  # the robust form damps the large residuals
    # the dense refinement renders through the same marcher
    features = None
    (dense,) = [b for b in est.refine_blocks(P_true, features, obs) if b.name == "render"]
    before = _residuals(dense, P_true, torch.zeros(3, dtype=torch.float64))
    est.marcher.n_samples = 4
    (dense,) = [b for b in est.refine_blocks(P_true, features, obs) if b.name == "render"]
    after = _residuals(dense, P_true, torch.zeros(3, dtype=torch.float64))
    assert float((after - before).abs().max()) > 1e-3
