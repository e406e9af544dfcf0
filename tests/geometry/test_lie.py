import math

import pytest
import torch
from scipy.spatial.transform import Rotation

from objmap.geometry import (
    ShapeError,
    invert_transform,
    se3_exp,
    se3_log,
    sim3_exp,
    sim3_log,
    skew,
    so3_exp,
    so3_log,
    transform_points,
    vee,
)


def random_omega(n, dtype, device, max_angle=math.pi - 1e-3):
    axis = torch.nn.functional.normalize(torch.randn(n, 3, dtype=dtype, device=device), dim=-1)
    angle = torch.rand(n, 1, dtype=dtype, device=device) * max_angle
    return axis * angle


class TestSO3:
    def test_exp_matches_scipy(self, device, dtype):
        omega = random_omega(20, dtype, device)
        ref = torch.as_tensor(Rotation.from_rotvec(omega.cpu().double().numpy()).as_matrix(), dtype=dtype)
        assert torch.allclose(so3_exp(omega).cpu(), ref, atol=1e-5 if dtype == torch.float32 else 1e-12)

    @pytest.mark.parametrize("max_angle", [1e-6, 1e-2, 1.0, math.pi - 1e-4])
    def test_exp_log_roundtrip(self, device, dtype, max_angle):
        omega = random_omega(50, dtype, device, max_angle)
        back = so3_log(so3_exp(omega))
        atol = 1e-4 if dtype == torch.float32 else 1e-9
        if max_angle > 3:  # near pi only the rotation is unique, compare matrices
            assert torch.allclose(so3_exp(back), so3_exp(omega), atol=atol)
        else:
            assert torch.allclose(back, omega, atol=atol)

    def test_log_of_identity_and_pi(self, device):
        eye = torch.eye(3, dtype=torch.float64, device=device)
        assert torch.equal(so3_log(eye), torch.zeros(3, dtype=torch.float64, device=device))
        R = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64, device=device))  # pi about x
        assert torch.allclose(so3_log(R).abs(), torch.tensor([math.pi, 0, 0], dtype=torch.float64, device=device))

    def test_skew_vee(self, device, dtype):
        v = torch.randn(7, 3, dtype=dtype, device=device)
        w = torch.randn(7, 3, dtype=dtype, device=device)
        assert torch.allclose(skew(v) @ w[..., None], torch.cross(v, w, dim=-1)[..., None], atol=1e-5)
        assert torch.allclose(vee(skew(v)), v)

    def test_gradients_finite_at_zero(self, device):
        zero = torch.zeros(3, dtype=torch.float64, device=device, requires_grad=True)
        J = torch.func.jacrev(so3_exp)(zero.detach())
        assert torch.isfinite(J).all()
        # d exp(w)/dw at 0 is the skew generator: dR/dw_k = [e_k]x
        gens = torch.stack([skew(e) for e in torch.eye(3, dtype=torch.float64, device=device)], -1)
        assert torch.allclose(J, gens)
        J_log = torch.func.jacrev(lambda w: so3_log(so3_exp(w)))(zero.detach())
        assert torch.allclose(J_log, torch.eye(3, dtype=torch.float64, device=device))

    def test_gradcheck(self, device):
        omega = random_omega(4, torch.float64, device, 2.5).requires_grad_()
        assert torch.autograd.gradcheck(so3_exp, (omega,))
        assert torch.autograd.gradcheck(lambda w: so3_log(so3_exp(w)), (omega,))


class TestSE3:
    def test_exp_log_roundtrip(self, device, dtype, tol):
        xi = torch.cat([torch.randn(30, 3, dtype=dtype, device=device), random_omega(30, dtype, device, 3.0)], -1)
        assert torch.allclose(se3_log(se3_exp(xi)), xi, atol=tol * 10)

    def test_exp_is_matrix_exponential(self, device):
        xi = torch.randn(10, 6, dtype=torch.float64, device=device)
        gen = torch.zeros(10, 4, 4, dtype=torch.float64, device=device)
        gen[:, :3, :3] = skew(xi[:, 3:])
        gen[:, :3, 3] = xi[:, :3]
        assert torch.allclose(se3_exp(xi), torch.linalg.matrix_exp(gen), atol=1e-12)

    @pytest.mark.parametrize("scale", [0.0, 1e-8, 1e-3])
    def test_small_angle_values_and_jacobian(self, device, scale):
        xi = torch.randn(6, dtype=torch.float64, device=device) * scale
        J = torch.func.jacrev(lambda x: se3_log(se3_exp(x)))(xi)
        assert torch.isfinite(J).all()
        assert torch.allclose(J, torch.eye(6, dtype=torch.float64, device=device), atol=1e-6)

    def test_gradcheck(self, device):
        xi = torch.randn(3, 6, dtype=torch.float64, device=device, requires_grad=True)
        assert torch.autograd.gradcheck(se3_exp, (xi,))
        assert torch.autograd.gradcheck(lambda x: se3_log(se3_exp(x)), (xi,))

    def test_shape_error(self):
        with pytest.raises(ShapeError, match="xi"):
            se3_exp(torch.zeros(5))


class TestSim3:
    def test_exp_log_roundtrip(self, device, dtype, tol):
        xi = torch.cat(
            [
                torch.randn(20, 3, dtype=dtype, device=device),
                random_omega(20, dtype, device, 3.0),
                torch.randn(20, 1, dtype=dtype, device=device),
            ],
            -1,
        )
        assert torch.allclose(sim3_log(sim3_exp(xi)), xi, atol=tol * 100)

    def test_exp_structure(self, device):
        xi = torch.randn(5, 7, dtype=torch.float64, device=device)
        T = sim3_exp(xi)
        s = torch.exp(xi[:, 6])
        R = T[:, :3, :3] / s[:, None, None]
        assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3, dtype=torch.float64, device=device).expand(5, 3, 3))
        assert torch.allclose(R, so3_exp(xi[:, 3:6]))
        # With zero log-scale the Sim(3) exponential is the SE(3) one.
        xi[:, 6] = 0
        assert torch.allclose(sim3_exp(xi), se3_exp(xi[:, :6]), atol=1e-12)

    def test_jacobian_at_zero(self, device):
        J = torch.func.jacrev(lambda x: sim3_log(sim3_exp(x)))(torch.zeros(7, dtype=torch.float64, device=device))
        assert torch.allclose(J, torch.eye(7, dtype=torch.float64, device=device), atol=1e-10)

    def test_gradcheck(self, device):
        xi = (0.5 * torch.randn(2, 7, dtype=torch.float64, device=device)).requires_grad_()
        assert torch.autograd.gradcheck(sim3_exp, (xi,))


class TestTransforms:
    def test_invert_sim3(self, device, dtype, tol):
        T = sim3_exp(torch.randn(8, 7, dtype=dtype, device=device) * 0.7)
        eye = torch.eye(4, dtype=dtype, device=device).expand(8, 4, 4)
        assert torch.allclose(invert_transform(T) @ T, eye, atol=tol * 100)
        assert torch.allclose(invert_transform(T), torch.linalg.inv(T), atol=tol * 100)

    def test_transform_points_broadcast(self, device, dtype, tol):
        T = se3_exp(torch.randn(4, 6, dtype=dtype, device=device))
        p = torch.randn(4, 100, 3, dtype=dtype, device=device)
        ph = torch.cat([p, torch.ones_like(p[..., :1])], -1)
        ref = (T[:, None] @ ph[..., None])[..., :3, 0]
        assert torch.allclose(transform_points(T, p), ref, atol=tol * 10)
        # one transform, many point sets
        out = transform_points(T[0], p)
        assert out.shape == p.shape


def test_orthonormalise_takes_a_drifted_rotation_to_the_nearest_one():
    """A rotation perturbed off SO(3) (as chained float32 poses drift) comes back rigid, next to where it was;
    an exact rotation is unchanged; the translation is kept."""
    from objmap.geometry.lie import orthonormalise

    g = torch.Generator().manual_seed(0)
    T = se3_exp(torch.randn(6, generator=g, dtype=torch.float64))
    drifted = T.clone()
    drifted[:3, :3] += 1e-3 * torch.randn(3, 3, generator=g, dtype=torch.float64)
    out = orthonormalise(drifted)
    R = out[:3, :3]
    assert torch.allclose(R.T @ R, torch.eye(3, dtype=torch.float64), atol=1e-12) and float(torch.det(R)) > 0
    assert (R - T[:3, :3]).abs().max() < 3e-3 and torch.equal(out[:3, 3], T[:3, 3])
    assert torch.allclose(orthonormalise(T), T, atol=1e-12)
