"""Tests of the Gauss–Newton / LM solver, its Jacobians, robust losses and failure reporting."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn
from torch.func import jacrev, vmap

from objmap.geometry.checks import ShapeError
from objmap.geometry.lie import invert_transform, se3_exp, se3_log, sim3_exp, sim3_log, transform_points
from objmap.optim import (
    L2,
    Cauchy,
    Huber,
    ResidualBlock,
    SolverParams,
    dx_point_to_plane,
    huber_weight,
    linearize,
    point_to_plane,
    retract,
    solve,
)

# ------------------------------------------------------------------------------------------------------------
# Problem builders


def _pose_tol(dtype: torch.dtype) -> float:
    return 1e-6 if dtype == torch.float64 else 1e-4


def _random_se3(dtype, device, angle_deg=20.0, trans=0.2) -> torch.Tensor:
    axis = nn.functional.normalize(torch.randn(3, dtype=dtype, device=device), dim=0)
    t = nn.functional.normalize(torch.randn(3, dtype=dtype, device=device), dim=0) * trans
    return se3_exp(torch.cat([t, axis * math.radians(angle_deg)]))


def _box_surface(n, dtype, device, ext=(0.4, 0.3, 0.2)):
    """Points on the six faces of a box with their outward normals, both (n, 3)."""
    ext = torch.tensor(ext, dtype=dtype, device=device)
    face = torch.arange(n, device=device) % 6
    axis, sign = face % 3, (1.0 - 2.0 * (face >= 3).to(dtype))
    p = (torch.rand(n, 3, dtype=dtype, device=device) * 2 - 1) * ext
    rows = torch.arange(n, device=device)
    p[rows, axis] = sign * ext[axis]
    normal = torch.zeros(n, 3, dtype=dtype, device=device)
    normal[rows, axis] = sign
    return p, normal


def _plane_problem(T_gt, n=240):
    """Exact point-to-plane correspondences: src in the object frame, (dst, normal) = T_gt (src, n_obj)."""
    dtype, device = T_gt.dtype, T_gt.device
    dst, normal = _box_surface(n, dtype, device)
    src = transform_points(invert_transform(T_gt), dst[None])[0]
    return src, dst, normal


def _pose_error(T, T_gt) -> float:
    return float(se3_log(T @ invert_transform(T_gt)).norm())


def _point_to_point(pose, latent, datum):
    src, dst = datum
    return pose[:3, :3] @ src + pose[:3, 3] - dst


_AXES = (0.4, 0.25, 0.15)


def _ellipsoid(pose, latent, p):
    """Algebraic distance to an ellipsoid with semi-axes a * exp(latent), posed by ``pose`` (object->world)"""
    a = torch.tensor(_AXES, dtype=p.dtype, device=p.device) * torch.exp(latent)
    q = invert_transform(pose)
    v = q[:3, :3] @ p + q[:3, 3]
    return (torch.linalg.vector_norm(v / a) - 1).reshape(1)


def _ellipsoid_points(T_gt, z_gt, n=200):
    u = nn.functional.normalize(torch.randn(n, 3, dtype=T_gt.dtype, device=T_gt.device), dim=-1)
    v = u * torch.tensor(_AXES, dtype=T_gt.dtype, device=T_gt.device) * torch.exp(z_gt)
    return transform_points(T_gt, v[None])[0]


# ------------------------------------------------------------------------------------------------------------


class TestGaussNewtonSE3:
    @pytest.mark.parametrize("method", ["gn", "lm"])
    def test_recovers_pose(self, device, dtype, method):
        T_gt = _random_se3(dtype, device, angle_deg=20.0, trans=0.2)
        data = _plane_problem(T_gt)
        T0 = torch.eye(4, dtype=dtype, device=device)
        T, z, info = solve([ResidualBlock(point_to_plane, data)], T0, params=SolverParams(method=method))
        assert z is None
        assert T.shape == (4, 4) and T.dtype == dtype
        assert _pose_error(T, T_gt) < _pose_tol(dtype)
        assert bool(info.converged) and info.status_names == "CONVERGED"
        assert int(info.iterations) <= 10
        hist = info.cost_history
        assert hist.shape == (int(info.iterations) + 1,)
        assert bool((hist[1:] <= hist[:-1] * (1 + 1e-6)).all()), hist
        assert float(hist[-1]) < 1e-6 * float(hist[0])

    def test_analytic_jacobian_same_solution(self, device, dtype):
        T_gt = _random_se3(dtype, device)
        data = _plane_problem(T_gt)
        T0 = torch.eye(4, dtype=dtype, device=device)
        prm = SolverParams(method="gn")
        T_ad, _, i_ad = solve([ResidualBlock(point_to_plane, data)], T0, params=prm)
        T_an, _, i_an = solve([ResidualBlock(point_to_plane, data, jacobian_fn=dx_point_to_plane)], T0, params=prm)
        assert _pose_error(T_an, T_gt) < _pose_tol(dtype)
        assert torch.allclose(T_ad, T_an, atol=10 * _pose_tol(dtype))
        assert int(i_ad.iterations) == int(i_an.iterations)

    def test_marquardt_scaling(self, device, dtype):
        T_gt = _random_se3(dtype, device)
        data = _plane_problem(T_gt)
        prm = SolverParams(method="lm", marquardt=True, damping=1e-2)
        T, _, info = solve([ResidualBlock(point_to_plane, data)], torch.eye(4, dtype=dtype, device=device), params=prm)
        assert _pose_error(T, T_gt) < _pose_tol(dtype) and bool(info.converged)

    def test_weights_and_max_iters(self, device, dtype):
        T_gt = _random_se3(dtype, device)
        src, dst, normal = _plane_problem(T_gt)
        w = torch.rand(src.shape[0], dtype=dtype, device=device) + 0.5
        T0 = torch.eye(4, dtype=dtype, device=device)
        _, _, info = solve(
            [ResidualBlock(point_to_plane, (src, dst, normal), weight=w)],
            T0,
            params=SolverParams(max_iters=1),
        )
        assert info.status_names == "MAX_ITERS" and int(info.iterations) == 1
        r = point_to_plane(T0, None, (src, dst, normal))[:, 0]
        assert torch.allclose(info.cost_history[0], (w * r * r).sum())


def _tiny_mlp(dtype, device, n_latent=4):
    torch.manual_seed(1)
    return nn.Sequential(nn.Linear(3 + n_latent, 16), nn.Tanh(), nn.Linear(16, 16), nn.Tanh(), nn.Linear(16, 1)).to(
        dtype=dtype, device=device
    )


class TestJacobians:
    """Solver Jacobians (torch.func, w.r.t. the left increment) vs central finite differences, float64."""

    @pytest.mark.parametrize("mode", ["ambient", "tangent"])
    @pytest.mark.parametrize(
        "pose_dof, with_latent", [(6, False), (7, False), (6, True), (7, True), (0, True)], ids=str
    )
    def test_matches_finite_differences(self, device, pose_dof, with_latent, mode):
        dtype = torch.float64
        net = _tiny_mlp(dtype, device)

        def sdf(pose, latent, p):  # DeepSDF-like f(T^-1 p, z)
            q = invert_transform(pose)
            return net(torch.cat([q[:3, :3] @ p + q[:3, 3], latent]))

        xi = torch.randn(7, dtype=dtype, device=device) * 0.3
        T = sim3_exp(xi) if pose_dof == 7 else se3_exp(xi[:6])  # pose_dof 0: a fixed pose
        z = torch.randn(4, dtype=dtype, device=device) * 0.5
        pts = torch.randn(7, 3, dtype=dtype, device=device) * 0.5
        if with_latent:
            fn, latent = sdf, z
        else:  # latent held fixed (closed over), pose only

            def fn(pose, latent, p):
                return sdf(pose, z, p)

            latent = None
        lin = linearize([ResidualBlock(fn, pts)], T, latent, pose_dof=pose_dof, params=SolverParams(jacobian=mode))
        J = lin.jacobians[0]
        P = pose_dof + (4 if with_latent else 0)
        assert J.shape == (7, 1, P)

        def res(T_, z_):
            return vmap(fn, in_dims=(None, None, 0))(T_, z_, pts)

        h = 1e-6
        J_fd = torch.zeros_like(J)
        for j in range(P):
            e = torch.zeros(P, dtype=dtype, device=device)
            e[j] = h
            Tp, Tm = retract(T, e[:pose_dof], pose_dof), retract(T, -e[:pose_dof], pose_dof)
            zp = None if latent is None else z + e[pose_dof:]
            zm = None if latent is None else z - e[pose_dof:]
            J_fd[..., j] = (res(Tp, zp) - res(Tm, zm)) / (2 * h)
        assert torch.allclose(J, J_fd, atol=1e-7, rtol=1e-6), (J - J_fd).abs().max()
        assert torch.allclose(lin.residuals[0], res(T, latent))

    def test_dx_point_to_plane_matches_torch_func(self, device, dtype, tol):
        T = _random_se3(dtype, device, angle_deg=40.0, trans=0.5)
        src, dst, normal = _plane_problem(_random_se3(dtype, device), n=12)

        def r_of_delta(delta, datum):
            return point_to_plane(se3_exp(delta) @ T, None, datum)

        delta0 = torch.zeros(6, dtype=dtype, device=device)
        J_ad = vmap(jacrev(r_of_delta), in_dims=(None, 0))(delta0, (src, dst, normal))
        J_an = dx_point_to_plane(T, None, (src, dst, normal))
        assert J_an.shape == (12, 1, 6)
        assert torch.allclose(J_an, J_ad, atol=10 * tol)

    def test_linearize_with_analytic_jacobian(self, device, dtype, tol):
        data = _plane_problem(_random_se3(dtype, device), n=30)
        T = _random_se3(dtype, device)
        a = linearize([ResidualBlock(point_to_plane, data)], T)
        b = linearize([ResidualBlock(point_to_plane, data, jacobian_fn=dx_point_to_plane)], T)
        assert torch.allclose(a.jacobians[0], b.jacobians[0], atol=10 * tol)
        assert torch.allclose(a.hessian, b.hessian, atol=100 * tol)
        # with a latent, a pose-only jacobian_fn gets zero latent columns
        z = torch.zeros(3, dtype=dtype, device=device)
        c = linearize([ResidualBlock(point_to_plane, data, jacobian_fn=dx_point_to_plane)], T, z)
        assert c.jacobians[0].shape == (30, 1, 9) and bool((c.jacobians[0][..., 6:] == 0).all())

    def test_jacobian_fn_wrong_width_raises(self, device, dtype):
        data = _plane_problem(_random_se3(dtype, device), n=5)
        T = torch.eye(4, dtype=dtype, device=device)
        with pytest.raises(ShapeError, match="jacobian_fn"):
            linearize([ResidualBlock(point_to_plane, data, jacobian_fn=dx_point_to_plane)], T, pose_dof=7)


class TestSim3:
    def test_recovers_scale_from_point_to_point(self, device, dtype):
        xi = torch.tensor([0.1, -0.2, 0.15, 0.2, -0.1, 0.25, math.log(1.6)], dtype=dtype, device=device)
        S_gt = sim3_exp(xi)
        src = torch.randn(100, 3, dtype=dtype, device=device) * 0.3
        dst = transform_points(S_gt, src[None])[0]
        S0 = torch.eye(4, dtype=dtype, device=device)
        S, _, info = solve(
            [ResidualBlock(_point_to_point, (src, dst))], S0, pose_dof=7, params=SolverParams(method="gn")
        )
        assert bool(info.converged) and int(info.iterations) <= 10
        err = sim3_log(S @ invert_transform(S_gt)).norm()
        assert float(err) < _pose_tol(dtype)
        scale = torch.linalg.det(S[:3, :3]) ** (1 / 3)
        assert abs(float(scale) - 1.6) < _pose_tol(dtype)

    def test_se3_cannot_fit_scale(self, device, dtype):
        S_gt = sim3_exp(torch.tensor([0, 0, 0, 0, 0, 0, math.log(1.6)], dtype=dtype, device=device))
        src = torch.randn(50, 3, dtype=dtype, device=device) * 0.3
        dst = transform_points(S_gt, src[None])[0]
        T, _, info = solve([ResidualBlock(_point_to_point, (src, dst))], torch.eye(4, dtype=dtype, device=device))
        assert torch.allclose(T[:3, :3] @ T[:3, :3].T, torch.eye(3, dtype=dtype, device=device), atol=1e-4)
        assert float(info.cost) > 1e-3  # the residual scale error stays


class TestJointPoseLatent:
    def test_ellipsoid_pose_and_shape(self, device, dtype):
        T_gt = _random_se3(dtype, device, angle_deg=30.0, trans=0.2)
        z_gt = torch.tensor([0.1, -0.1, 0.15], dtype=dtype, device=device)
        pts = _ellipsoid_points(T_gt, z_gt)
        T0 = se3_exp(torch.randn(6, dtype=dtype, device=device) * 0.05) @ T_gt  # e.g. from Umeyama
        z0 = torch.zeros(3, dtype=dtype, device=device)
        T, z, info = solve([ResidualBlock(_ellipsoid, pts)], T0, z0, params=SolverParams(method="gn"))
        assert bool(info.converged), info.status_names
        assert _pose_error(T, T_gt) < _pose_tol(dtype)
        assert torch.allclose(z, z_gt, atol=_pose_tol(dtype))

    def test_sphere_radius_with_lm_reports_rank_deficiency(self, device, dtype):
        """|R^T (p - t) - c| - z: rotation about the centre is unobservable; LM fits what is observable."""
        c = torch.tensor([0.2, 0.0, 0.0], dtype=dtype, device=device)

        def sphere(pose, latent, p):
            q = invert_transform(pose)
            return (torch.linalg.vector_norm(q[:3, :3] @ p + q[:3, 3] - c) - latent[0]).reshape(1)

        T_gt = _random_se3(dtype, device, angle_deg=15.0, trans=0.1)
        centre = T_gt[:3, :3] @ c + T_gt[:3, 3]
        pts = centre + 0.3 * nn.functional.normalize(torch.randn(150, 3, dtype=dtype, device=device), dim=-1)
        z0 = torch.tensor([0.25], dtype=dtype, device=device)
        T, z, info = solve([ResidualBlock(sphere, pts)], torch.eye(4, dtype=dtype, device=device), z0)
        assert bool(info.rank_deficient)
        assert abs(float(z[0]) - 0.3) < _pose_tol(dtype)
        assert torch.allclose(T[:3, :3] @ c + T[:3, 3], centre, atol=_pose_tol(dtype))
        # Gauss-Newton refuses the singular system instead of stepping along the null space
        _, _, info_gn = solve(
            [ResidualBlock(sphere, pts)],
            torch.eye(4, dtype=dtype, device=device),
            z0,
            params=SolverParams(method="gn"),
        )
        assert info_gn.status_names == "SINGULAR" and not bool(info_gn.converged)

    def test_latent_only_with_prior_is_ridge_regression(self, device, dtype):
        n, M, lam = 5, 40, 0.3
        A = torch.randn(M, n, dtype=dtype, device=device)
        b = torch.randn(M, dtype=dtype, device=device)

        def linear(pose, latent, datum):
            a, bi = datum
            return (a @ latent - bi).reshape(1)

        def prior(pose, latent, datum):
            return latent

        blocks = [ResidualBlock(linear, (A, b)), ResidualBlock(prior, None, weight=lam)]
        z0 = torch.zeros(n, dtype=dtype, device=device)
        pose, z, info = solve(blocks, None, z0, pose_dof=0, params=SolverParams(method="gn"))
        assert pose is None
        z_ref = torch.linalg.solve(A.T @ A + lam * torch.eye(n, dtype=dtype, device=device), A.T @ b)
        assert torch.allclose(z, z_ref, atol=_pose_tol(dtype))
        assert int(info.iterations) <= 2 and bool(info.converged)


class TestRobust:
    def test_huber_weight_formula(self, device, dtype):
        r = torch.tensor([0.0, 0.5, -1.0, 2.0, -4.0], dtype=dtype, device=device)
        expected = torch.clamp(1.0 / r.abs(), max=1.0)
        assert torch.equal(huber_weight(r, 1.0), expected)

    @pytest.mark.parametrize("loss", [L2(), Huber(0.7), Cauchy(0.7)], ids=["l2", "huber", "cauchy"])
    def test_weight_is_derivative_over_2s(self, device, dtype, loss):
        s = torch.linspace(0.01, 3.0, 50, dtype=dtype, device=device).requires_grad_(True)
        (drho,) = torch.autograd.grad(loss.cost(s).sum(), s)
        assert torch.allclose(loss.weight(s), drho / (2 * s), atol=1e-5)
        zero = torch.zeros(1, dtype=dtype, device=device)
        assert torch.isfinite(loss.weight(zero)).all() and float(loss.cost(zero)) == 0.0

    def test_bad_threshold_raises(self):
        with pytest.raises(ValueError, match="Huber"):
            Huber(-1.0)

    def test_huber_resists_outliers(self, device, dtype):
        T_gt = _random_se3(dtype, device, angle_deg=15.0, trans=0.1)
        src, dst, normal = _plane_problem(T_gt, n=300)
        out = torch.rand(src.shape[0], device=device) < 0.2
        shift = (0.2 + 0.3 * torch.rand(src.shape[0], 1, dtype=dtype, device=device)) * normal
        dst = torch.where(out[:, None], dst + shift, dst)
        T0 = torch.eye(4, dtype=dtype, device=device)
        block = ResidualBlock(point_to_plane, (src, dst, normal))
        T_l2, _, _ = solve([block], T0, params=SolverParams(max_iters=30))
        T_hub, _, info = solve([block], T0, params=SolverParams(max_iters=30, huber_k=0.01))
        T_blk, _, _ = solve([block._replace(robust=Huber(0.01))], T0, params=SolverParams(max_iters=30))
        T_cau, _, _ = solve([block._replace(robust=Cauchy(0.01))], T0, params=SolverParams(max_iters=30))
        e_l2, e_hub, e_cau = (_pose_error(T_, T_gt) for T_ in (T_l2, T_hub, T_cau))
        assert e_l2 > 0.03  # the outliers do pull the plain least-squares fit
        assert e_hub < 0.01 and e_hub < 0.25 * e_l2, (e_hub, e_l2)
        assert e_cau < 1e-3  # redescending: the outliers' pull all but vanishes
        assert torch.allclose(T_blk, T_hub)
        assert not bool(info.failed)


class TestBatched:
    def test_batched_equals_one_by_one(self, device, dtype):
        B = 3
        T_gt = torch.stack([_random_se3(dtype, device, angle_deg=5.0 + 7 * b, trans=0.1 + 0.05 * b) for b in range(B)])
        datas = [_plane_problem(T_gt[b]) for b in range(B)]
        batch = tuple(torch.stack([d[i] for d in datas]) for i in range(3))
        T0 = torch.eye(4, dtype=dtype, device=device).expand(B, 4, 4)
        prm = SolverParams(method="lm")
        T, _, info = solve([ResidualBlock(point_to_plane, batch)], T0, params=prm)
        assert T.shape == (B, 4, 4) and info.cost_history.shape[1] == B and info.status.shape == (B,)
        for b in range(B):
            Tb, _, ib = solve([ResidualBlock(point_to_plane, datas[b])], T0[b], params=prm)
            assert torch.allclose(T[b], Tb, atol=_pose_tol(dtype))
            assert _pose_error(T[b], T_gt[b]) < _pose_tol(dtype)
            assert int(info.status[b]) == int(ib.status)
            if dtype == torch.float64:
                assert int(info.iterations[b]) == int(ib.iterations)
                k = int(ib.iterations) + 1
                assert torch.allclose(info.cost_history[:k, b], ib.cost_history, rtol=1e-6, atol=1e-14)

    def test_batched_joint_latent(self, device, dtype):
        B = 2
        T_gt = torch.stack([_random_se3(dtype, device, angle_deg=10.0 * (b + 1)) for b in range(B)])
        z_gt = torch.tensor([[0.1, -0.1, 0.15], [-0.05, 0.2, 0.0]], dtype=dtype, device=device)
        pts = torch.stack([_ellipsoid_points(T_gt[b], z_gt[b]) for b in range(B)])
        T0 = se3_exp(torch.randn(B, 6, dtype=dtype, device=device) * 0.05) @ T_gt
        z0 = torch.zeros(B, 3, dtype=dtype, device=device)
        prm = SolverParams(method="gn")
        T, z, info = solve([ResidualBlock(_ellipsoid, pts)], T0, z0, params=prm)
        assert z.shape == (B, 3) and bool(info.converged.all())
        for b in range(B):
            Tb, zb, _ = solve([ResidualBlock(_ellipsoid, pts[b])], T0[b], z0[b], params=prm)
            assert torch.allclose(T[b], Tb, atol=_pose_tol(dtype)) and torch.allclose(z[b], zb, atol=_pose_tol(dtype))
            assert torch.allclose(z[b], z_gt[b], atol=_pose_tol(dtype))

    def test_failure_of_one_problem_leaves_others(self, device, dtype):
        T_gt = torch.stack([_random_se3(dtype, device), _random_se3(dtype, device)])
        datas = [_plane_problem(T_gt[b]) for b in range(2)]
        batch = [torch.stack([d[i] for d in datas]) for i in range(3)]
        batch[0][1, 3] = float("nan")  # one bad point in problem 1
        T0 = torch.eye(4, dtype=dtype, device=device).expand(2, 4, 4)
        T, _, info = solve([ResidualBlock(point_to_plane, tuple(batch))], T0)
        assert info.status_names == ["CONVERGED", "NON_FINITE"]
        assert _pose_error(T[0], T_gt[0]) < _pose_tol(dtype)
        assert torch.equal(T[1], T0[1]) and bool(info.failed[1])


class TestFailures:
    def test_degenerate_points_gn_singular(self, device, dtype):
        p = torch.tensor([[0.1, 0.2, 0.3]], dtype=dtype, device=device).expand(50, 3)
        n = torch.tensor([[0.0, 0.0, 1.0]], dtype=dtype, device=device).expand(50, 3)
        T0 = torch.eye(4, dtype=dtype, device=device)
        block = ResidualBlock(point_to_plane, (p, p + 0.05 * n, n))
        T, _, info = solve([block], T0, params=SolverParams(method="gn"))
        assert info.status_names == "SINGULAR" and bool(info.rank_deficient) and not bool(info.converged)
        assert torch.equal(T, T0)
        # LM damps the null space: finite parameters, cost down, and the rank deficiency is reported
        T_lm, _, info_lm = solve([block], T0, params=SolverParams(method="lm"))
        assert torch.isfinite(T_lm).all() and bool(info_lm.rank_deficient)
        assert float(info_lm.cost) < float(info_lm.cost_history[0])

    def test_nan_residual_at_start(self, device, dtype):
        data = _plane_problem(_random_se3(dtype, device))

        def bad(pose, latent, datum):
            return point_to_plane(pose, latent, datum) * float("nan")

        T0 = torch.eye(4, dtype=dtype, device=device)
        T, _, info = solve([ResidualBlock(bad, data)], T0)
        assert info.status_names == "NON_FINITE" and int(info.iterations) == 0
        assert torch.equal(T, T0)

    @pytest.mark.parametrize("method", ["gn", "lm"])
    def test_nan_after_a_step_keeps_last_good(self, device, dtype, method):
        T_gt = _random_se3(dtype, device, angle_deg=5.0, trans=0.0)
        T_gt[0, 3] = 0.2
        data = _plane_problem(T_gt)

        def nan_far(pose, latent, datum):  # undefined beyond x = 0.1, which the first step crosses
            r = point_to_plane(pose, latent, datum)
            return torch.where(pose[0, 3] > 0.1, torch.full_like(r, float("nan")), r)

        T0 = torch.eye(4, dtype=dtype, device=device)
        T, _, info = solve([ResidualBlock(nan_far, data)], T0, params=SolverParams(method=method))
        assert info.status_names == "NON_FINITE"
        assert torch.isfinite(T).all() and float(T[0, 3]) <= 0.1
        assert torch.isfinite(info.cost_history).all() and torch.isfinite(info.cost)

    def test_bad_inputs_fail_at_the_door(self, device, dtype):
        data = _plane_problem(_random_se3(dtype, device), n=10)
        T0 = torch.eye(4, dtype=dtype, device=device)
        block = ResidualBlock(point_to_plane, data)
        with pytest.raises(ShapeError, match="pose"):
            solve([block], T0[:3])
        with pytest.raises(ValueError, match="pose_dof"):
            solve([block], T0, pose_dof=5)
        with pytest.raises(ShapeError, match="leading dims"):
            solve([ResidualBlock(point_to_plane, (data[0], data[1][:5], data[2]))], T0)
        with pytest.raises(ValueError, match="weight"):
            solve([block._replace(weight=-1.0)], T0)
        with pytest.raises(ShapeError, match="weight"):
            solve([block._replace(weight=torch.ones(3, dtype=dtype, device=device))], T0)
        with pytest.raises(ShapeError, match="batch size"):
            solve([block], T0.expand(2, 4, 4))
        with pytest.raises(ValueError, match="nothing to estimate"):
            solve([block], T0, pose_dof=0)
        with pytest.raises(ValueError, match="method"):
            SolverParams(method="newton")
