"""Tests for objmap.rendering.occupancy (SDF -> occupancy)."""

from __future__ import annotations

import pytest
import torch

from objmap.rendering import SdfToOccupancy, sdf_to_occupancy


class TestSdfToOccupancy:
    @pytest.mark.parametrize(
        "sdf, sigma, expected",
        [
            (0.0, 0.1, 0.5),
            (-0.1, 0.1, 1.0),
            (0.1, 0.1, 0.0),
            (0.05, 0.1, 0.25),
            (-0.02, 0.1, 0.6),
            (-5.0, 0.01, 1.0),
            (5.0, 0.01, 0.0),
        ],
    )
    def test_values(self, sdf, sigma, expected, device, dtype, tol):
        out = sdf_to_occupancy(torch.tensor([sdf], dtype=dtype, device=device), sigma)
        torch.testing.assert_close(out, torch.tensor([expected], dtype=dtype, device=device), atol=tol, rtol=0)

    def test_range_shape_and_monotone(self, device, dtype):
        sdf = torch.linspace(-1, 1, 201, dtype=dtype, device=device).reshape(3, 67)
        occ = sdf_to_occupancy(sdf, 0.2)
        assert occ.shape == sdf.shape and occ.dtype == dtype
        assert ((occ >= 0) & (occ <= 1)).all()
        assert (occ.flatten().diff() <= 0).all()

    def test_gradient(self, device, dtype, tol):
        sigma = 0.1
        sdf = torch.tensor([-0.5, -0.05, 0.0, 0.07, 0.5], dtype=dtype, device=device, requires_grad=True)
        sdf_to_occupancy(sdf, sigma).sum().backward()
        expected = torch.tensor([0.0, -5.0, -5.0, -5.0, 0.0], dtype=dtype, device=device)
        torch.testing.assert_close(sdf.grad, expected, atol=tol, rtol=0)

    def test_gradcheck(self, device):
        sdf = (torch.rand(20, dtype=torch.float64, device=device) - 0.5) * 0.18  # inside the linear band
        sigma = torch.tensor(0.1, dtype=torch.float64, device=device)
        assert torch.autograd.gradcheck(sdf_to_occupancy, (sdf.requires_grad_(), sigma.requires_grad_()))

    def test_module(self, device, dtype):
        sdf = torch.randn(4, 5, dtype=dtype, device=device)
        m = SdfToOccupancy(0.3)
        assert torch.equal(m(sdf), sdf_to_occupancy(sdf, 0.3))
        assert list(m.parameters()) == [] and list(m.buffers()) == []

    def test_under_vmap_jacrev(self, device):
        sdf = torch.tensor([-0.02, 0.0, 0.03], dtype=torch.float64, device=device)
        J = torch.func.vmap(torch.func.jacrev(lambda s: SdfToOccupancy(0.1)(s)))(sdf)
        torch.testing.assert_close(J, torch.full((3,), -5.0, dtype=torch.float64, device=device))

    @pytest.mark.parametrize("sigma", [0.0, -0.1, float("nan"), torch.tensor(0.0), torch.tensor([0.1, -0.1])])
    def test_bad_sigma(self, sigma):
        with pytest.raises(ValueError, match="sigma"):
            sdf_to_occupancy(torch.zeros(2), sigma)
        if not isinstance(sigma, torch.Tensor):
            with pytest.raises(ValueError, match="sigma"):
                SdfToOccupancy(sigma)

    def test_bad_types(self):
        with pytest.raises(TypeError, match="sdf"):
            sdf_to_occupancy(torch.zeros(2, dtype=torch.int32), 0.1)
        with pytest.raises(TypeError, match="sigma"):
            sdf_to_occupancy(torch.zeros(2), "0.1")
