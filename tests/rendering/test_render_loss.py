"""Tests for objmap.rendering.loss (rendering loss over a pixel set)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from objmap.geometry.checks import ShapeError
from objmap.rendering import RenderLoss, render_loss, render_residuals


def _data(dtype, device, shape=(3, 50)):
    rendered = torch.rand(shape, dtype=dtype, device=device) * 3 + 0.5
    measured = rendered + torch.randn(shape, dtype=dtype, device=device) * 0.1
    measured[..., ::7] = 0.0
    measured[..., 3] = float("nan")
    measured[..., 5] = float("inf")
    measured[..., 6] = -1.0
    return rendered, measured


class TestRenderResiduals:
    def test_values_and_mask(self, device, dtype, tol):
        rendered, measured = _data(dtype, device)
        r, mask = render_residuals(rendered, measured)
        expected_mask = torch.isfinite(measured) & (measured > 0)
        assert torch.equal(mask, expected_mask)
        torch.testing.assert_close(r[mask], (rendered - measured)[mask], atol=tol, rtol=0)
        assert (r[~mask] == 0).all() and torch.isfinite(r).all()

    def test_valid_mask(self, device, dtype):
        rendered, measured = _data(dtype, device)
        keep = torch.rand(rendered.shape, device=device) < 0.5
        r, mask = render_residuals(rendered, measured, keep)
        assert torch.equal(mask, keep & torch.isfinite(measured) & (measured > 0))
        assert (r[~keep] == 0).all()

    def test_gradient_no_nan(self, device, dtype):
        rendered, measured = _data(dtype, device)
        rendered.requires_grad_()
        r, mask = render_residuals(rendered, measured)
        (r**2).sum().backward()
        assert torch.isfinite(rendered.grad).all()
        assert (rendered.grad[~mask] == 0).all()
        torch.testing.assert_close(rendered.grad[mask], 2 * r[mask].detach())

    def test_under_vmap_jacrev(self, device):
        rendered, measured = _data(torch.float64, device, (20,))
        J = torch.func.vmap(torch.func.jacrev(lambda d, m: render_residuals(d[None], m[None])[0][0]))(
            rendered, measured
        )
        _, mask = render_residuals(rendered, measured)
        assert torch.equal(J, mask.to(torch.float64))


class TestRenderLoss:
    @pytest.mark.parametrize("reduction", ["mean", "sum", "none"])
    @pytest.mark.parametrize("kind, delta", [("l2", 1.0), ("l1", 1.0), ("huber", 0.05), ("huber", 0.5)])
    def test_against_torch_losses(self, reduction, kind, delta, device, dtype, tol):
        rendered, measured = _data(dtype, device)
        mask = torch.isfinite(measured) & (measured > 0)
        a, b = rendered[mask], measured[mask]
        if kind == "l2":
            ref = F.mse_loss(a, b, reduction="none")
        elif kind == "l1":
            ref = F.l1_loss(a, b, reduction="none")
        else:
            ref = F.huber_loss(a, b, reduction="none", delta=delta)
        out = render_loss(rendered, measured, reduction=reduction, kind=kind, delta=delta)
        if reduction == "none":
            assert out.shape == rendered.shape
            torch.testing.assert_close(out[mask], ref, atol=tol, rtol=0)
            assert (out[~mask] == 0).all()
        else:
            expected = ref.mean() if reduction == "mean" else ref.sum()
            torch.testing.assert_close(out, expected, atol=10 * tol, rtol=1e-5)

    def test_no_valid_pixel_gives_zero(self, device, dtype):
        rendered = torch.ones(4, dtype=dtype, device=device, requires_grad=True)
        out = render_loss(rendered, torch.zeros(4, dtype=dtype, device=device))
        assert out.item() == 0.0
        out.backward()
        assert (rendered.grad == 0).all()

    def test_module(self, device, dtype):
        rendered, measured = _data(dtype, device)
        keep = torch.rand(rendered.shape, device=device) < 0.7
        m = RenderLoss(reduction="sum", kind="huber", delta=0.1)
        torch.testing.assert_close(
            m(rendered, measured, keep), render_loss(rendered, measured, keep, "sum", "huber", 0.1)
        )

    def test_gradcheck(self, device):
        rendered, measured = _data(torch.float64, device, (2, 10))
        rendered.requires_grad_()
        assert torch.autograd.gradcheck(lambda d: render_loss(d, measured, kind="huber", delta=0.05), (rendered,))

    @pytest.mark.parametrize(
        "shapes, name",
        [
            (((3, 5), (3, 4), None), "measured_depth"),
            (((3, 5), (3, 5), (5,)), "valid_mask"),
            (((), (), None), "rendered_depth"),
        ],
    )
    def test_bad_shapes(self, shapes, name):
        r, m, v = shapes
        with pytest.raises(ShapeError, match=name):
            render_loss(torch.zeros(r), torch.zeros(m), None if v is None else torch.ones(v, dtype=torch.bool))

    def test_bad_options(self):
        x = torch.ones(3)
        with pytest.raises(ValueError, match="reduction"):
            render_loss(x, x, reduction="avg")
        with pytest.raises(ValueError, match="kind"):
            RenderLoss(kind="cauchy")
        with pytest.raises(ValueError, match="delta"):
            render_loss(x, x, kind="huber", delta=0.0)
        with pytest.raises(TypeError, match="valid_mask"):
            render_loss(x, x, valid_mask=torch.ones(3))
