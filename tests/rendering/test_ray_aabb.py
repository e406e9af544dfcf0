"""Tests for objmap.geometry.aabb (ray / AABB slab test)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from objmap.geometry.aabb import RayAABB, ray_aabb
from objmap.geometry.checks import ShapeError


def _dense_reference(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray, t_max: float, n: int):
    """Brute force: sample t densely on [0, t_max], keep the samples inside the closed box."""
    t = np.linspace(0.0, t_max, n)
    p = o[:, None, :] + t[None, :, None] * d[:, None, :]  # (R, n, 3)
    inside = np.all((p >= lo) & (p <= hi), axis=-1)  # (R, n)
    hit = inside.any(axis=1)
    near = np.where(hit, np.where(inside, t, np.inf).min(axis=1), 0.0)
    far = np.where(hit, np.where(inside, t, -np.inf).max(axis=1), 0.0)
    return near, far, hit


def _random_rays(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    o = rng.uniform(-3.0, 3.0, size=(n, 3))
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    # a third of the rays parallel to one pair of faces, a sixth parallel to two
    d[: n // 3, 0] = 0.0
    d[: n // 6, 1] = 0.0
    # a quarter of the origins inside the box
    o[-n // 4 :] = rng.uniform(-0.9, 0.9, size=(n // 4, 3)) * np.array([1.0, 0.5, 1.5])
    return o, d


class TestRayAABB:
    lo = np.array([-1.0, -0.5, -1.5])
    hi = np.array([1.0, 0.5, 1.5])

    @pytest.mark.parametrize("seed", [0, 1])
    def test_against_dense_sampling(self, seed, device, dtype):
        o, d = _random_rays(96, seed)
        t_max, n = 12.0, 24001
        spacing = t_max / (n - 1)
        near_ref, far_ref, hit_ref = _dense_reference(o, d, self.lo, self.hi, t_max, n)
        to = lambda x: torch.as_tensor(x, dtype=dtype, device=device)  # noqa: E731
        near, far, hit = ray_aabb(to(o), to(d), to(self.lo), to(self.hi))
        near, far, hit = near.cpu().double().numpy(), far.cpu().double().numpy(), hit.cpu().numpy()
        # a ray whose chord is shorter than the sample spacing can escape the brute force: skip those
        clear = ~hit | ((far - near) > 2 * spacing)
        assert clear.sum() > 80
        np.testing.assert_array_equal(hit[clear], hit_ref[clear])
        both = clear & hit
        assert both.sum() > 20 and (~hit).sum() > 10
        np.testing.assert_allclose(near[both], near_ref[both], atol=2 * spacing)
        np.testing.assert_allclose(far[both], far_ref[both], atol=2 * spacing)

    @pytest.mark.parametrize(
        "origin, direction, expected",
        [
            ((0.0, 0.0, -5.0), (0.0, 0.0, 1.0), (3.5, 6.5, True)),  # straight through, parallel to 4 faces
            ((0.0, 0.0, -5.0), (0.0, 0.0, -1.0), (0.0, 0.0, False)),  # box behind the origin
            ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, True)),  # origin inside: near clamped to 0
            ((0.0, 2.0, -5.0), (0.0, 0.0, 1.0), (0.0, 0.0, False)),  # parallel, outside the y slab
            ((0.0, 0.5, -5.0), (0.0, 0.0, 1.0), (3.5, 6.5, True)),  # parallel, on the face plane (closed box)
            ((-2.0, 0.0, 0.0), (1.0, 1.0, 0.0), (0.0, 0.0, False)),  # diagonal miss
            ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, False)),  # degenerate zero direction
            ((-2.0, 0.0, 0.0), (2.0, 0.0, 0.0), (0.5, 1.5, True)),  # t in units of |d|
        ],
    )
    def test_known_cases(self, origin, direction, expected, device, dtype, tol):
        o = torch.tensor([origin], dtype=dtype, device=device)
        d = torch.tensor([direction], dtype=dtype, device=device)
        lo = torch.tensor(self.lo, dtype=dtype, device=device)
        hi = torch.tensor(self.hi, dtype=dtype, device=device)
        near, far, hit = ray_aabb(o, d, lo, hi)
        assert bool(hit[0]) == expected[2]
        torch.testing.assert_close(near[0].item(), expected[0], atol=tol, rtol=0)
        torch.testing.assert_close(far[0].item(), expected[1], atol=tol, rtol=0)

    def test_shapes_and_broadcast(self, device, dtype):
        B, N = 4, 7
        o = torch.randn(B, N, 3, dtype=dtype, device=device) * 3
        d = torch.randn(B, N, 3, dtype=dtype, device=device)
        lo = -torch.rand(B, 3, dtype=dtype, device=device) - 0.1
        hi = torch.rand(B, 3, dtype=dtype, device=device) + 0.1
        near, far, hit = ray_aabb(o, d, lo, hi)
        assert near.shape == far.shape == hit.shape == (B, N)
        assert hit.dtype == torch.bool
        for b in range(B):
            nb, fb, hb = ray_aabb(o[b], d[b], lo[b], hi[b])
            torch.testing.assert_close(near[b], nb)
            torch.testing.assert_close(far[b], fb)
            assert torch.equal(hit[b], hb)
        # one box (3,) for all batches
        near1, _, _ = ray_aabb(o, d, lo[0], hi[0])
        assert near1.shape == (B, N)
        torch.testing.assert_close(near1[0], near[0])

    def test_misses_are_zero_and_everything_finite(self, device, dtype):
        o, d = _random_rays(64, 3)
        o_t = torch.as_tensor(o, dtype=dtype, device=device)
        d_t = torch.as_tensor(d, dtype=dtype, device=device)
        lo = torch.as_tensor(self.lo, dtype=dtype, device=device)
        hi = torch.as_tensor(self.hi, dtype=dtype, device=device)
        near, far, hit = ray_aabb(o_t, d_t, lo, hi)
        assert torch.isfinite(near).all() and torch.isfinite(far).all()
        assert (near[~hit] == 0).all() and (far[~hit] == 0).all()
        assert (near[hit] >= 0).all() and (far[hit] > near[hit]).all()

    def test_gradients_finite_with_parallel_rays(self, device):
        o, d = _random_rays(64, 4)
        o_t = torch.as_tensor(o, device=device).requires_grad_()
        d_t = torch.as_tensor(d, device=device).requires_grad_()
        lo = torch.as_tensor(self.lo, device=device).requires_grad_()
        hi = torch.as_tensor(self.hi, device=device).requires_grad_()
        near, far, _ = ray_aabb(o_t, d_t, lo, hi)
        (near.sum() + far.sum()).backward()
        for x in (o_t, d_t, lo, hi):
            assert torch.isfinite(x.grad).all()

    def test_gradcheck(self, device):
        # rays from outside, hitting the box, origins chosen away from ties and from the near = 0 clamp
        gen = torch.Generator().manual_seed(0)
        target = (torch.rand(12, 3, generator=gen, dtype=torch.float64) - 0.5) * 1.2
        o = torch.randn(12, 3, generator=gen, dtype=torch.float64) * 0.3 + torch.tensor(
            [0.2, -0.1, -4.0], dtype=torch.float64
        )
        d = target - o
        o, d = o.to(device).requires_grad_(), d.to(device).requires_grad_()
        lo = torch.tensor(self.lo, dtype=torch.float64, device=device)
        hi = torch.tensor(self.hi, dtype=torch.float64, device=device)
        assert ray_aabb(o, d, lo, hi)[2].all()
        assert torch.autograd.gradcheck(lambda o_: ray_aabb(o_, d, lo, hi)[:2], (o,))
        assert torch.autograd.gradcheck(lambda d_: ray_aabb(o, d_, lo, hi)[:2], (d,))

    def test_module_matches_function(self, device, dtype):
        o = torch.randn(5, 3, dtype=dtype, device=device)
        d = torch.randn(5, 3, dtype=dtype, device=device)
        lo, hi = -torch.ones(3, dtype=dtype, device=device), torch.ones(3, dtype=dtype, device=device)
        for a, b in zip(RayAABB()(o, d, lo, hi), ray_aabb(o, d, lo, hi), strict=True):
            assert torch.equal(a, b)

    def test_vmap_jacrev(self, device):
        o = torch.tensor([[0.1, 0.2, -4.0], [0.3, -0.2, -3.0]], dtype=torch.float64, device=device)
        d = torch.tensor([[0.0, 0.0, 1.0], [0.05, 0.02, 1.0]], dtype=torch.float64, device=device)
        lo = torch.tensor(self.lo, dtype=torch.float64, device=device)
        hi = torch.tensor(self.hi, dtype=torch.float64, device=device)

        def per_ray(o1, d1):
            near, far, _ = ray_aabb(o1[None], d1[None], lo, hi)
            return torch.stack([near[0], far[0]])

        J = torch.func.vmap(torch.func.jacrev(per_ray))(o, d)  # (R, 2, 3)
        o_ = o.clone().requires_grad_()
        near, far, _ = ray_aabb(o_, d, lo, hi)
        g_near = torch.autograd.grad(near.sum(), o_, retain_graph=True)[0]
        g_far = torch.autograd.grad(far.sum(), o_)[0]
        torch.testing.assert_close(J[:, 0], g_near)
        torch.testing.assert_close(J[:, 1], g_far)

    @pytest.mark.parametrize(
        "shapes, name",
        [
            (((5, 2), (5, 3), (3,), (3,)), "origins"),
            (((5, 3), (4, 3), (3,), (3,)), "directions"),
            (((5, 3), (5, 3, 1), (3,), (3,)), "directions"),
            (((5, 3), (5, 3), (2,), (3,)), "box_min"),
            (((5, 3), (5, 3), (3,), (4,)), "box_max"),
        ],
    )
    def test_bad_shapes(self, shapes, name):
        args = [torch.zeros(s) for s in shapes]
        with pytest.raises(ShapeError, match=name):
            ray_aabb(*args)

    def test_integer_input_rejected(self):
        with pytest.raises(TypeError, match="origins"):
            ray_aabb(torch.zeros(2, 3, dtype=torch.int64), torch.ones(2, 3), -torch.ones(3), torch.ones(3))
