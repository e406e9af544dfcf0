import math

import pytest
import torch

from objmap.geometry import DegenerateInputError, ShapeError, Umeyama, so3_exp, umeyama


def random_sim3(dtype, device, batch=(), scale_range=(0.1, 10.0)):
    omega = torch.randn(batch + (3,), dtype=dtype, device=device)
    omega = omega / omega.norm(dim=-1, keepdim=True) * torch.rand(batch + (1,), dtype=dtype, device=device) * 3.0
    lo, hi = math.log(scale_range[0]), math.log(scale_range[1])
    s = torch.exp(lo + (hi - lo) * torch.rand(batch, dtype=dtype, device=device))
    return s, so3_exp(omega), torch.randn(batch + (3,), dtype=dtype, device=device) * 2


def apply(s, R, t, p):
    return s[..., None, None] * p @ R.transpose(-1, -2) + t[..., None, :]


class TestUmeyama:
    @pytest.mark.parametrize("trial", range(5))
    def test_recovers_sim3_clean(self, device, trial):
        dtype = torch.float64
        s, R, t = random_sim3(dtype, device)
        src = torch.randn(200, 3, dtype=dtype, device=device)
        s_e, R_e, t_e = umeyama(src, apply(s, R, t, src))
        assert abs(s_e / s - 1) < 1e-5
        assert torch.allclose(R_e, R, atol=1e-5) and torch.allclose(t_e, t, atol=1e-5 * s.item() + 1e-5)

    def test_float32_batched(self, device):
        s, R, t = random_sim3(torch.float32, device, batch=(8,))
        src = torch.randn(8, 300, 3, device=device)
        s_e, R_e, t_e = Umeyama()(src, apply(s, R, t, src))
        assert s_e.shape == (8,) and R_e.shape == (8, 3, 3) and t_e.shape == (8, 3)
        assert torch.allclose(s_e / s, torch.ones_like(s), atol=1e-4)
        assert torch.allclose(R_e, R, atol=1e-4)

    def test_noise(self, device):
        dtype = torch.float64
        s, R, t = random_sim3(dtype, device, scale_range=(1.0, 1.0))
        src = torch.randn(2000, 3, dtype=dtype, device=device)
        dst = apply(s, R, t, src) + 0.01 * torch.randn(2000, 3, dtype=dtype, device=device)
        s_e, R_e, t_e = umeyama(src, dst)
        angle = torch.arccos(((R_e.T @ R).trace() - 1).clamp(-2, 2) / 2)
        assert abs(s_e - 1) < 0.01 and angle < math.radians(0.5) and (t_e - t).norm() < 0.01

    def test_rigid_solve_matches_scipy_kabsch(self, device):
        """``with_scale=False`` on noisy rigid data: unit scale, and the rotation and translation of SciPy's
        Kabsch solve (``Rotation.align_vectors`` on the centred points)."""
        from scipy.spatial.transform import Rotation

        dtype = torch.float64
        _, R, t = random_sim3(dtype, device)
        src = torch.randn(500, 3, dtype=dtype, device=device)
        dst = apply(torch.ones((), dtype=dtype, device=device), R, t, src)
        dst = dst + 0.02 * torch.randn(500, 3, dtype=dtype, device=device)
        s_e, R_e, t_e = umeyama(src, dst, with_scale=False)
        a, b = src.cpu().numpy(), dst.cpu().numpy()
        R_ref = Rotation.align_vectors(b - b.mean(0), a - a.mean(0))[0].as_matrix()
        t_ref = b.mean(0) - R_ref @ a.mean(0)
        assert float(s_e) == 1.0
        assert torch.allclose(R_e.cpu(), torch.from_numpy(R_ref), atol=1e-9)
        assert torch.allclose(t_e.cpu(), torch.from_numpy(t_ref), atol=1e-9)

    def test_weights_remove_outliers(self, device):
        dtype = torch.float64
        s, R, t = random_sim3(dtype, device)
        src = torch.randn(500, 3, dtype=dtype, device=device)
        dst = apply(s, R, t, src)
        out = torch.rand(500, device=device) < 0.3
        dst[out] = torch.randn(int(out.sum()), 3, dtype=dtype, device=device) * 10
        w = (~out).to(dtype)
        s_e, R_e, t_e = umeyama(src, dst, w)
        assert abs(s_e / s - 1) < 1e-6 and torch.allclose(R_e, R, atol=1e-6)
        s_u, R_u, _ = umeyama(src, dst)  # unweighted is pulled off by the outliers
        assert (R_u - R).abs().max() > 1e-2 or abs(s_u / s - 1) > 1e-2

    def test_weighted_matches_repeated_points(self, device):
        # Integer weights are the same as repeating points.
        dtype = torch.float64
        src = torch.randn(30, 3, dtype=dtype, device=device)
        dst = torch.randn(30, 3, dtype=dtype, device=device)
        w = torch.randint(1, 4, (30,), device=device)
        a = umeyama(src, dst, w.to(dtype))
        b = umeyama(src.repeat_interleave(w, 0), dst.repeat_interleave(w, 0))
        for x, y in zip(a, b):
            assert torch.allclose(x, y, atol=1e-10)

    def test_mirror_gives_proper_rotation(self, device):
        src = torch.randn(100, 3, dtype=torch.float64, device=device)
        dst = src * torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64, device=device)
        _, R, _ = umeyama(src, dst)
        assert torch.allclose(torch.det(R), torch.tensor(1.0, dtype=torch.float64, device=device))
        assert torch.allclose(R @ R.T, torch.eye(3, dtype=torch.float64, device=device), atol=1e-10)

    def test_gradients_finite_and_match_fd(self, device):
        dtype = torch.float64
        s, R, t = random_sim3(dtype, device, scale_range=(0.5, 2.0))
        src = torch.randn(20, 3, dtype=dtype, device=device)
        dst = (apply(s, R, t, src) + 0.05 * torch.randn(20, 3, dtype=dtype, device=device)).requires_grad_()
        w = torch.rand(20, dtype=dtype, device=device).requires_grad_()
        assert torch.autograd.gradcheck(lambda d, ww: umeyama(src, d, ww), (dst, w))

    @pytest.mark.parametrize("case", ["two_points", "zero_weights", "collinear", "coincident"])
    def test_degenerate_raises_or_flags(self, device, case):
        dtype = torch.float64
        src = torch.randn(10, 3, dtype=dtype, device=device)
        w = torch.ones(10, dtype=dtype, device=device)
        if case == "two_points":
            w[2:] = 0
        elif case == "zero_weights":
            w[:] = 0
        elif case == "collinear":
            src = torch.linspace(0, 1, 10, dtype=dtype, device=device)[:, None] * torch.tensor(
                [1.0, 2.0, 3.0], dtype=dtype, device=device
            )
        else:
            src = torch.ones(10, 3, dtype=dtype, device=device)
        dst = src + 1.0
        with pytest.raises(DegenerateInputError, match="non-collinear"):
            umeyama(src, dst, w)
        src = src.clone().requires_grad_()
        s, R, t, valid = umeyama(src, dst, w, allow_degenerate=True, return_valid=True)
        assert not valid and s == 1 and torch.equal(R, torch.eye(3, dtype=dtype, device=device))
        (s + R.sum() + t.sum()).backward()
        assert torch.isfinite(src.grad).all()

    def test_batch_flags_only_degenerate_elements(self, device):
        src = torch.randn(3, 10, 3, dtype=torch.float64, device=device)
        w = torch.ones(3, 10, dtype=torch.float64, device=device)
        w[1] = 0
        with pytest.raises(DegenerateInputError, match=r"batch elements \[1\]"):
            umeyama(src, src, w)
        s, R, t, valid = umeyama(src, src * 2, w, allow_degenerate=True, return_valid=True)
        assert valid.tolist() == [True, False, True]
        assert torch.allclose(s[[0, 2]], torch.full((2,), 2.0, dtype=torch.float64, device=device))

    @pytest.mark.parametrize(
        "src, dst, w, err, match",
        [
            (torch.zeros(10, 2), torch.zeros(10, 2), None, ShapeError, "src"),
            (torch.zeros(10, 3), torch.zeros(9, 3), None, ShapeError, "dst"),
            (torch.randn(10, 3), torch.randn(10, 3), torch.ones(9), ValueError, "weights"),
            (torch.randn(10, 3), torch.randn(10, 3), -torch.ones(10), ValueError, "weights"),
            (torch.full((10, 3), float("nan")), torch.randn(10, 3), None, ValueError, "src"),
        ],
    )
    def test_bad_input(self, src, dst, w, err, match):
        with pytest.raises(err, match=match):
            umeyama(src, dst, w)
