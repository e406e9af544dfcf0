"""Tests for objmap.rendering.raymarch: termination weights and ray-marched expected depth."""

from __future__ import annotations

import math

import pytest
import torch

from objmap.geometry.aabb import ray_aabb
from objmap.geometry.checks import ShapeError
from objmap.rendering import (
    RayBundle,
    RayMarcher,
    rays_from_pixels,
    render_depth,
    sdf_to_occupancy,
    termination_weights,
    transform_rays,
)

# ----------------------------------------------------------------------------------------------- helpers


def _naive_weights(occ: torch.Tensor) -> torch.Tensor:
    out = []
    for i in range(occ.shape[-1]):
        w = occ[..., i]
        for j in range(i):
            w = w * (1 - occ[..., j])
        out.append(w)
    return torch.stack(out, dim=-1)


def _K(dtype, device, f=200.0):
    return torch.tensor([[f, 0.0, 32.0], [0.0, f, 24.0], [0.0, 0.0, 1.0]], dtype=dtype, device=device)


def _pixel_grid(n, dtype, device, lo=(4.0, 2.0), hi=(60.0, 46.0)):
    u = torch.linspace(lo[0], hi[0], n, dtype=dtype, device=device)
    v = torch.linspace(lo[1], hi[1], n, dtype=dtype, device=device)
    return torch.stack(torch.meshgrid(u, v, indexing="xy"), dim=-1).reshape(-1, 2)


def _sphere_sdf(c, r):
    return lambda x: (x - c).norm(dim=-1) - r


def _box_sdf(T_box_cam, h):
    R, t = T_box_cam[:3, :3], T_box_cam[:3, 3]

    def sdf(x):
        q = (x @ R.T + t).abs() - h
        return q.clamp(min=0).norm(dim=-1) + q.amax(dim=-1).clamp(max=0)

    return sdf


def _clip_to_box(rays: RayBundle, lo, hi) -> RayBundle:
    near, far, _ = ray_aabb(rays.origins, rays.directions, lo, hi)
    return RayBundle(rays.origins, rays.directions, near, far)


def _sphere_hit(o, d, c, r):
    """Analytic ray-sphere entry and exit parameters (t = z-depth for z-normalised d), hit mask."""
    oc = o - c
    a = (d * d).sum(-1)
    b = 2 * (d * oc).sum(-1)
    cc = (oc * oc).sum(-1) - r * r
    disc = b * b - 4 * a * cc
    sq = disc.clamp(min=0).sqrt()
    return (-b - sq) / (2 * a), (-b + sq) / (2 * a), disc > 0


def _incidence_cos(sdf, points, d):
    """|cos| of the angle between the ray and the surface normal (SDF gradient) at ``points``."""
    p = points.detach().clone().requires_grad_()
    (n,) = torch.autograd.grad(sdf(p).sum(), p)
    return (n * d).sum(-1).abs() / (n.norm(dim=-1) * d.norm(dim=-1))


# ----------------------------------------------------------------------------------------------- weights


class TestTerminationWeights:
    @pytest.mark.parametrize("shape", [(1,), (16,), (4, 16), (2, 3, 33)])
    def test_matches_naive_loop(self, shape, device, dtype, tol):
        occ = torch.rand(shape, dtype=dtype, device=device)
        occ = torch.where(torch.rand(shape, device=device) < 0.1, torch.ones_like(occ), occ)  # exact ones
        occ = torch.where(torch.rand(shape, device=device) < 0.1, torch.zeros_like(occ), occ)  # exact zeros
        occ_a, occ_b = occ.clone().requires_grad_(), occ.clone().requires_grad_()
        w, w_ref = termination_weights(occ_a), _naive_weights(occ_b)
        torch.testing.assert_close(w, w_ref, atol=tol, rtol=0)
        g = torch.randn_like(w)
        (w * g).sum().backward()
        (w_ref * g).sum().backward()
        torch.testing.assert_close(occ_a.grad, occ_b.grad, atol=10 * tol, rtol=0)

    @pytest.mark.parametrize("S", [1, 8, 128])
    def test_sum_is_one_minus_transmittance(self, S, device, dtype, tol):
        occ = torch.rand(10, S, dtype=dtype, device=device) * 0.2
        w = termination_weights(occ)
        assert (w >= 0).all()
        s = w.sum(-1)
        assert (s <= 1 + tol).all()
        torch.testing.assert_close(s, 1 - (1 - occ).prod(-1), atol=10 * tol, rtol=0)

    def test_first_full_occupancy_stops_the_ray(self, device, dtype):
        occ = torch.tensor([0.0, 0.0, 1.0, 0.7, 1.0], dtype=dtype, device=device)
        w = termination_weights(occ)
        assert torch.equal(w, torch.tensor([0.0, 0.0, 1.0, 0.0, 0.0], dtype=dtype, device=device))

    def test_gradcheck(self, device):
        occ = torch.rand(3, 12, dtype=torch.float64, device=device) * 0.9 + 0.05
        assert torch.autograd.gradcheck(termination_weights, (occ.requires_grad_(),))

    def test_under_vmap_jacrev(self, device):
        occ = torch.rand(5, 9, dtype=torch.float64, device=device)
        occ[:, 4] = 1.0
        J = torch.func.vmap(torch.func.jacrev(termination_weights))(occ)
        J_ref = torch.stack([torch.autograd.functional.jacobian(_naive_weights, o) for o in occ])
        torch.testing.assert_close(J, J_ref)

    def test_bad_input(self):
        with pytest.raises(ShapeError, match="occ"):
            termination_weights(torch.tensor(0.5))
        with pytest.raises(TypeError, match="occ"):
            termination_weights(torch.ones(3, dtype=torch.int64))


# ----------------------------------------------------------------------------------------------- depth


class TestRenderDepth:
    sigma = 0.005
    n_samples = 400

    def test_sphere_analytic_depth(self, device, dtype):
        c = torch.tensor([0.1, -0.05, 2.0], dtype=dtype, device=device)
        r = 0.4
        rays = rays_from_pixels(_pixel_grid(40, dtype, device), _K(dtype, device, f=60.0))
        margin = 0.05
        rays = _clip_to_box(rays, c - r - margin, c + r + margin)
        sdf = _sphere_sdf(c, r)
        depth, weights, acc = render_depth(lambda x: sdf_to_occupancy(sdf(x), self.sigma), rays, self.n_samples)
        assert depth.shape == acc.shape == (1600,) and weights.shape == (1600, self.n_samples)
        assert torch.isfinite(depth).all() and torch.isfinite(weights).all()

        t_in, t_out, hit = _sphere_hit(rays.origins, rays.directions, c, r)
        cos = _incidence_cos(sdf, rays.origins + t_in[:, None] * rays.directions, rays.directions)
        dnorm = rays.directions.norm(dim=-1)
        chord = (t_out - t_in) * dnorm
        good = hit & (cos > 0.3) & (chord > 6 * self.sigma)
        spacing = (rays.far - rays.near) / self.n_samples
        tol = spacing + self.sigma / (cos * dnorm) + 1e-4
        assert good.sum() > 150
        err = (depth - t_in).abs()
        assert (err[good] <= tol[good]).all(), f"max error {err[good].max():.4g}"
        assert (acc[good] > 0.999).all()
        # rays that hit the box but pass farther than sigma from the sphere: all mass at the far bound
        box_hit = rays.far > rays.near
        dist = torch.linalg.cross(c - rays.origins, rays.directions, dim=-1).norm(dim=-1) / dnorm
        clear = box_hit & (dist > r + self.sigma)
        assert clear.sum() > 10
        torch.testing.assert_close(depth[clear], rays.far[clear])
        assert (acc[clear] == 0).all()
        # rays that miss the box: the documented value, 0 with the default background
        assert (~box_hit).sum() > 10
        assert (depth[~box_hit] == 0).all() and (acc[~box_hit] == 0).all() and (weights[~box_hit] == 0).all()

    def test_box_analytic_depth(self, device, dtype):
        h = torch.tensor([0.3, 0.2, 0.25], dtype=dtype, device=device)
        a, b = math.radians(30.0), math.radians(20.0)
        Ry = torch.tensor([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]], dtype=dtype)
        Rx = torch.tensor([[1, 0, 0], [0, math.cos(b), -math.sin(b)], [0, math.sin(b), math.cos(b)]], dtype=dtype)
        T_cam_box = torch.eye(4, dtype=dtype)
        T_cam_box[:3, :3] = Ry @ Rx
        T_cam_box[:3, 3] = torch.tensor([-0.1, 0.05, 2.2], dtype=dtype)
        T_cam_box = T_cam_box.to(device)
        T_box_cam = torch.linalg.inv(T_cam_box)
        sdf = _box_sdf(T_box_cam, h)

        cam = rays_from_pixels(_pixel_grid(40, dtype, device), _K(dtype, device, f=60.0))
        centre = T_cam_box[:3, 3]
        rays = _clip_to_box(cam, centre - 0.6, centre + 0.6)  # a loose world-aligned box around it
        depth, _, acc = render_depth(lambda x: sdf_to_occupancy(sdf(x), self.sigma), rays, self.n_samples)
        assert torch.isfinite(depth).all()

        box_rays = transform_rays(cam, T_box_cam)  # same t = camera z-depth in the box frame
        t_in, t_out, hit = ray_aabb(box_rays.origins, box_rays.directions, -h, h)
        cos = _incidence_cos(sdf, cam.origins + t_in[:, None] * cam.directions, cam.directions)
        dnorm = cam.directions.norm(dim=-1)
        good = hit & (cos > 0.3) & ((t_out - t_in) * dnorm > 6 * self.sigma)
        spacing = (rays.far - rays.near) / self.n_samples
        tol = spacing + self.sigma / (cos * dnorm) + 1e-4
        assert good.sum() > 100
        err = (depth - t_in).abs()
        assert (err[good] <= tol[good]).all(), f"max error {err[good].max():.4g}"
        assert (acc[good] > 0.999).all()
        clear = (rays.far > rays.near) & ~hit
        assert clear.sum() > 10

    @pytest.mark.parametrize("background", [5.0, "tensor"])
    def test_background_depth(self, background, device, dtype):
        N = 6
        rays = RayBundle(
            torch.zeros(N, 3, dtype=dtype, device=device),
            torch.tensor([[0.0, 0.0, 1.0]], dtype=dtype, device=device).expand(N, 3),
            torch.tensor([1.0, 1.0, 1.0, 0.0, 0.0, 2.0], dtype=dtype, device=device),
            torch.tensor([3.0, 3.0, 3.0, 0.0, 0.0, 2.0], dtype=dtype, device=device),  # last three: empty
        )
        bg = 5.0 if background == 5.0 else torch.arange(N, dtype=dtype, device=device) + 10
        bg_t = torch.as_tensor(bg, dtype=dtype, device=device).expand(N)
        empty = lambda x: torch.zeros(x.shape[:-1], dtype=dtype, device=device)  # noqa: E731
        depth, weights, acc = render_depth(empty, rays, 16, background_depth=bg)
        torch.testing.assert_close(depth, bg_t)
        assert (acc == 0).all() and (weights == 0).all()
        # occupancy 1 everywhere: hits terminate at the first sample, misses still get the background
        full = lambda x: torch.ones(x.shape[:-1], dtype=dtype, device=device)  # noqa: E731
        depth, _, acc = render_depth(full, rays, 16, background_depth=bg)
        first = 1.0 + 2.0 / 32
        torch.testing.assert_close(depth[:3], torch.full((3,), first, dtype=dtype, device=device))
        torch.testing.assert_close(depth[3:], bg_t[3:])
        assert torch.equal(acc, torch.tensor([1.0, 1, 1, 0, 0, 0], dtype=dtype, device=device))

    def test_batched_leading_dims(self, device, dtype):
        B, N = 2, 10
        o = torch.zeros(B, N, 3, dtype=dtype, device=device)
        d = torch.randn(B, N, 3, dtype=dtype, device=device) * 0.1 + torch.tensor(
            [0, 0, 1.0], dtype=dtype, device=device
        )
        near, far = (
            torch.full((B, N), 1.0, dtype=dtype, device=device),
            torch.full((B, N), 3.0, dtype=dtype, device=device),
        )
        c = torch.tensor([0.0, 0.0, 2.0], dtype=dtype, device=device)
        occ_fn = lambda x: sdf_to_occupancy(_sphere_sdf(c, 0.3)(x), 0.05)  # noqa: E731
        out = render_depth(occ_fn, RayBundle(o, d, near, far), 32)
        assert out.depth.shape == (B, N) and out.weights.shape == (B, N, 32)
        single = render_depth(occ_fn, RayBundle(o[1], d[1], near[1], far[1]), 32)
        torch.testing.assert_close(out.depth[1], single.depth)

    def test_stratified(self, device, dtype):
        c = torch.tensor([0.0, 0.0, 2.0], dtype=dtype, device=device)
        rays = rays_from_pixels(_pixel_grid(6, dtype, device, (28, 20), (36, 28)), _K(dtype, device), near=1.0, far=3.0)
        occ_fn = lambda x: sdf_to_occupancy(_sphere_sdf(c, 0.5)(x), 0.01)  # noqa: E731
        g1 = torch.Generator(device=device).manual_seed(1)
        g2 = torch.Generator(device=device).manual_seed(1)
        d1 = render_depth(occ_fn, rays, 256, stratified=True, generator=g1).depth
        d2 = render_depth(occ_fn, rays, 256, stratified=True, generator=g2).depth
        d0 = render_depth(occ_fn, rays, 256).depth
        assert torch.equal(d1, d2)
        assert not torch.equal(d1, d0)
        torch.testing.assert_close(d1, d0, atol=3 * 2.0 / 256, rtol=0)

    def test_low_precision_field_composites_in_ray_dtype(self, device, dtype):
        rays = rays_from_pixels(_pixel_grid(4, dtype, device), _K(dtype, device), near=1.0, far=3.0)
        c = torch.tensor([0.0, 0.0, 2.0], dtype=dtype, device=device)
        occ = lambda x: sdf_to_occupancy(_sphere_sdf(c, 0.5)(x), 0.05)  # noqa: E731
        ref = render_depth(occ, rays, 64)
        low = render_depth(lambda x: occ(x).to(torch.bfloat16), rays, 64)
        assert low.depth.dtype == low.weights.dtype == dtype
        torch.testing.assert_close(low.depth, ref.depth, atol=0.02, rtol=0)

    def test_module_matches_function(self, device, dtype):
        rays = rays_from_pixels(_pixel_grid(4, dtype, device), _K(dtype, device), near=1.0, far=3.0)
        c = torch.tensor([0.0, 0.0, 2.0], dtype=dtype, device=device)
        occ_fn = lambda x: sdf_to_occupancy(_sphere_sdf(c, 0.5)(x), 0.01)  # noqa: E731
        marcher = RayMarcher(32, background_depth=7.0)
        for a, b in zip(marcher(occ_fn, rays), render_depth(occ_fn, rays, 32, background_depth=7.0), strict=True):
            assert torch.equal(a, b)
        assert list(marcher.parameters()) == []

    def test_bad_input(self):
        good = RayBundle(torch.zeros(4, 3), torch.ones(4, 3), torch.zeros(4), torch.ones(4))
        occ = lambda x: torch.zeros(x.shape[:-1])  # noqa: E731
        with pytest.raises(ShapeError, match="rays.near"):
            render_depth(occ, good._replace(near=torch.zeros(5)), 8)
        with pytest.raises(ShapeError, match="rays.directions"):
            render_depth(occ, good._replace(directions=torch.ones(4, 2)), 8)
        with pytest.raises(ShapeError, match="rays.origins"):
            render_depth(occ, good._replace(origins=torch.ones(4)), 8)
        with pytest.raises(ShapeError, match="occupancy_fn"):
            render_depth(lambda x: torch.zeros(x.shape), good, 8)
        with pytest.raises(ValueError, match="n_samples"):
            render_depth(occ, good, 0)
        with pytest.raises(ValueError, match="n_samples"):
            RayMarcher(0)


# ----------------------------------------------------------------------------------------------- gradients


def _render_sphere(theta, uv, K, n_samples=64, sigma=0.05):
    """Depth of a sphere (centre theta[:3], radius theta[3]) with bounds from its moving bounding box."""
    c, r = theta[:3], theta[3]
    rays = rays_from_pixels(uv, K)
    rays = _clip_to_box(rays, c - r - 0.1, c + r + 0.1)
    occ_fn = lambda x: sdf_to_occupancy((x - c).norm(dim=-1) - r, sigma)  # noqa: E731
    return render_depth(occ_fn, rays, n_samples).depth


class TestRenderDepthGradients:
    def _setup(self, device):
        K = _K(torch.float64, device)
        uv = _pixel_grid(3, torch.float64, device, (26, 18), (38, 30))  # 9 rays, all on the sphere
        theta = torch.tensor([0.05, -0.02, 2.0, 0.4], dtype=torch.float64, device=device)
        return K, uv, theta

    def test_gradient_matches_finite_differences(self, device):
        K, uv, theta = self._setup(device)
        depth = _render_sphere(theta, uv, K)
        assert torch.isfinite(depth).all() and (depth > 1.4).all() and (depth < 1.75).all()
        assert torch.autograd.gradcheck(lambda th: _render_sphere(th, uv, K), (theta.requires_grad_(),))

    def test_translation_gradient_points_along_the_ray(self, device):
        # pushing the sphere away along z pushes every rendered depth away by about the same amount
        K, uv, theta = self._setup(device)
        J = torch.autograd.functional.jacobian(lambda th: _render_sphere(th, uv, K, 256, 0.01), theta)
        assert (J[:, 2] > 0.8).all() and (J[:, 2] < 1.2).all()
        assert (J[:, 3] < 0).all()  # a larger sphere is closer

    def test_vmap_jacrev_matches_autograd(self, device):
        K, uv, theta = self._setup(device)
        uv = torch.cat([uv, torch.tensor([[-60.0, -60.0]], dtype=torch.float64, device=device)])  # + a box miss

        def per_ray(th, uv1):
            return _render_sphere(th, uv1[None], K)[0]

        J = torch.func.vmap(torch.func.jacrev(per_ray), in_dims=(None, 0))(theta, uv)
        J_ref = torch.autograd.functional.jacobian(lambda th: _render_sphere(th, uv, K), theta)
        assert J.shape == (10, 4)
        torch.testing.assert_close(J, J_ref)
        assert (J[-1] == 0).all()  # the miss carries no gradient
