"""DeepSDF decoder F0 and its test-time tools: architecture, broadcasting, torch.func Jacobians, latent fit,
meshing."""

from __future__ import annotations

import math

import pytest
import torch
import trimesh
from torch import nn
from torch.func import jacrev, vmap

from objmap.eval.deepsdf import partial_view_samples
from objmap.geometry.checks import ShapeError
from objmap.metrics.surface import chamfer_l1
from objmap.networks.deepsdf import DeepSDF
from objmap.networks.io import NETS, build_net
from objmap.networks.latent import fit_latent, fit_latent_partial, sdf_grid, sdf_mesh


class TestDeepSDFArchitecture:
    def test_layers_and_skip_widths(self):
        net = DeepSDF(latent_dim=64, hidden=32, n_layers=8, skip_at=4)
        widths = [layer.in_features for layer in net.layers]
        # eight hidden layers and the output layer; the skip re-concatenates [z, x] (64 + 3) at layer 4
        assert widths == [67, 32, 32, 32, 32 + 67, 32, 32, 32, 32]
        assert [layer.out_features for layer in net.layers] == [32] * 8 + [1]

    def test_skip_really_feeds_the_input(self):
        """Zero every path from the first layer: the output still depends on x through the skip at layer 4."""
        torch.manual_seed(0)
        net = DeepSDF(hidden=16, tanh=False)
        with torch.no_grad():
            net.layers[0].weight.zero_()
            net.layers[0].bias.zero_()
        x = torch.rand(10, 3) - 0.5
        z = torch.randn(64)
        g = torch.autograd.functional.jacobian(lambda p: net(p, z).sum(), x)
        assert g.abs().sum() > 0
        # and without the skip layer's input columns for [z, x] the output is constant
        with torch.no_grad():
            net.layers[4].weight[:, 16:] = 0
        g = torch.autograd.functional.jacobian(lambda p: net(p, z).sum(), x)
        assert g.abs().sum() == 0

    def test_config_rebuilds_the_net(self):
        net = DeepSDF(hidden=24, n_layers=6, skip_at=3, activation="softplus", weight_norm=True, tanh=False)
        other = build_net(NETS["deepsdf"], net.config)
        other.load_state_dict(net.state_dict())
        x, z = torch.rand(3, 5, 3), torch.randn(3, 64)
        assert torch.equal(net(x, z), other(x, z))

    def test_tanh_bounds_output(self):
        net = DeepSDF(hidden=16)
        with torch.no_grad():
            net.layers[-1].bias.fill_(50.0)
        out = net(torch.rand(4, 3), torch.zeros(64))
        assert bool((out <= 1).all()) and bool((out > 0.99).all())

    @pytest.mark.parametrize(
        "kwargs, match",
        [({"latent_dim": 0}, "latent_dim"), ({"n_layers": 1}, "n_layers"), ({"skip_at": 8}, "skip_at"),
         ({"activation": "gelu"}, "activation")],
    )
    def test_bad_config(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            DeepSDF(**kwargs)


class TestDeepSDFForward:
    def test_one_code_broadcasts_over_points(self):
        torch.manual_seed(0)
        net = DeepSDF(hidden=32).double()
        pts = torch.rand(4, 50, 3, dtype=torch.float64) - 0.5
        z = torch.randn(4, 64, dtype=torch.float64)
        out = net(pts, z)
        assert out.shape == (4, 50)
        ref = torch.stack([net(pts[b, i : i + 1], z[b])[0] for b in range(4) for i in range(50)]).reshape(4, 50)
        torch.testing.assert_close(out, ref)

    def test_shared_code_broadcasts_over_batch(self):
        net = DeepSDF(hidden=16)
        pts, z = torch.rand(3, 7, 3), torch.randn(64)
        torch.testing.assert_close(net(pts, z), net(pts, z.expand(3, 64)))
        # one point set under several codes
        out = net(pts[0], torch.randn(5, 64))
        assert out.shape == (5, 7)

    def test_bad_shapes(self):
        net = DeepSDF(hidden=16)
        with pytest.raises(ShapeError, match="points"):
            net(torch.rand(10, 2), torch.zeros(64))
        with pytest.raises(ShapeError, match="z"):
            net(torch.rand(10, 3), torch.zeros(32))

    @pytest.mark.parametrize("weight_norm", [False, True])
    def test_vmap_jacrev_matches_autograd(self, weight_norm):
        """Per-residual Jacobians (the mapper's Gauss-Newton) w.r.t. point and code equal autograd's."""
        torch.manual_seed(0)
        net = DeepSDF(hidden=32, weight_norm=weight_norm).double()
        pts = torch.rand(20, 3, dtype=torch.float64) - 0.5
        z = 0.1 * torch.randn(64, dtype=torch.float64)

        def one(p, zz):
            return net(p[None], zz)[0]

        jp, jz = vmap(jacrev(one, argnums=(0, 1)), in_dims=(0, None))(pts, z)
        ref_z = torch.autograd.functional.jacobian(lambda zz: net(pts, zz), z)  # (20, 64)
        ref_p = torch.autograd.functional.jacobian(lambda p: net(p, z), pts)  # (20, 20, 3), block diagonal
        torch.testing.assert_close(jz, ref_z)
        torch.testing.assert_close(jp, torch.einsum("iij->ij", ref_p))

    def test_jacobian_against_finite_differences(self):
        torch.manual_seed(1)
        net = DeepSDF(hidden=32, activation="softplus").double()
        pts = torch.rand(6, 3, dtype=torch.float64) - 0.5
        z = (0.1 * torch.randn(64, dtype=torch.float64)).requires_grad_(True)
        assert torch.autograd.gradcheck(lambda zz: net(pts, zz), (z,))


class TestFitLatent:
    def _net(self):
        torch.manual_seed(0)
        return DeepSDF(hidden=32, tanh=False)

    def test_recovers_a_known_code(self):
        """Samples generated by net(., z*) fit back to a code whose SDF matches net(., z*)."""
        net = self._net()
        g = torch.Generator().manual_seed(1)
        z_true = 0.5 * torch.randn(3, 64, generator=g)
        pts = 0.5 * (torch.rand(3, 600, 3, generator=g) * 2 - 1)
        with torch.no_grad():
            sdf = net(pts, z_true)
            pts_test = 0.5 * (torch.rand(3, 500, 3, generator=g) * 2 - 1)
            ref = net(pts_test, z_true)
        scale = float(ref.abs().mean())
        z = fit_latent(net, pts, sdf, n_iters=200, lr=2e-2, code_reg=0.0, delta=10.0, points_per_iter=None)
        assert z.shape == (3, 64)
        with torch.no_grad():
            err = (net(pts_test, z) - ref).abs().mean()
            err0 = (net(pts_test, torch.zeros(3, 64)) - ref).abs().mean()
        assert err < 0.05 * scale
        assert err < 0.1 * err0
        # the network was not changed and still has its gradients switched on
        assert all(p.requires_grad for p in net.parameters())

    def test_unbatched_and_reg(self):
        net = self._net()
        pts = torch.rand(200, 3) - 0.5
        with torch.no_grad():
            sdf = net(pts, torch.ones(64))
        z_free = fit_latent(net, pts, sdf, n_iters=50, code_reg=0.0, points_per_iter=None)
        z_reg = fit_latent(net, pts, sdf, n_iters=50, code_reg=10.0, points_per_iter=None)
        assert z_free.shape == (64,)
        assert z_reg.norm() < z_free.norm()

    def test_bad_shapes(self):
        net = self._net()
        with pytest.raises(ShapeError, match="sdf"):
            fit_latent(net, torch.rand(2, 10, 3), torch.rand(2, 9))


class _Sphere(nn.Module):
    """Analytic DeepSDF-like net: the SDF of a sphere whose radius is ``r0 + z[0]``."""

    latent_dim = 4

    def __init__(self, r0: float = 0.3):
        super().__init__()
        self.r0 = nn.Parameter(torch.tensor(r0))

    def forward(self, points, z):
        return points.norm(dim=-1) - (self.r0 + z[..., :1])


class TestPartialFit:
    def test_partial_view_recovers_sphere_radius(self):
        """Free space in front of a sphere seen from one side plus its visible surface pin the radius down."""
        from objmap.geometry.camera import look_at
        from objmap.world.render import default_intrinsics

        r = 0.35
        eye = torch.tensor([0.0, 0.3, 1.5], dtype=torch.float64)
        T = look_at(eye, torch.zeros(3, dtype=torch.float64), torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))
        K = torch.as_tensor(default_intrinsics(80, 60, 60.0))
        v, u = torch.meshgrid(torch.arange(60.0, dtype=torch.float64), torch.arange(80.0, dtype=torch.float64),
                              indexing="ij")
        d = torch.stack([u, v, torch.ones_like(u)], -1) @ torch.linalg.inv(K).T @ T[:3, :3].T  # world, z-normalised
        o = T[:3, 3]
        a, b, c = (d * d).sum(-1), 2 * d @ o, o @ o - r * r
        disc = b * b - 4 * a * c
        depth = torch.where(disc > 0, (-b - disc.clamp(min=0).sqrt()) / (2 * a), torch.zeros_like(a))
        mask = depth > 0
        surf, free, fmax = partial_view_samples(depth, mask, K, T, 500, 800,
                                                generator=torch.Generator().manual_seed(0))
        torch.testing.assert_close(surf.norm(dim=-1), torch.full((500,), r), atol=1e-4, rtol=0)
        true = free.norm(dim=-1) - r
        assert bool((true >= -1e-4).all())  # every free point is outside the sphere
        bounded = torch.isfinite(fmax)
        assert bool((true[bounded] <= fmax[bounded] + 1e-4).all())  # and no farther than its bound
        net = _Sphere(0.2)
        z = fit_latent_partial(net, surf, free, fmax, n_iters=200, lr=1e-2, code_reg=0.0, delta=0.1)
        assert abs(0.2 + float(z[0]) - r) < 5e-3


class TestSdfMesh:
    @pytest.mark.parametrize("refine", [1, 4])
    def test_sphere_chamfer_below_a_voxel(self, refine):
        net = _Sphere(0.3)
        res = 65
        mesh = sdf_mesh(net, torch.zeros(4), resolution=res, bound=0.55, refine=refine)
        voxel = 1.1 / (res - 1)
        ref = trimesh.creation.icosphere(subdivisions=5, radius=0.3)
        cd = chamfer_l1(mesh, ref, n=20_000)["chamfer_l1"]
        assert cd < 0.5 * voxel  # (mostly the sampling of the metric itself; the volume below is tighter)
        assert mesh.volume > 0  # outward-facing triangles
        assert abs(mesh.volume - 4 / 3 * math.pi * 0.3**3) < 0.02 * mesh.volume

    def test_coarse_to_fine_equals_dense_near_surface(self):
        net = _Sphere(0.3)
        z = torch.zeros(4)
        dense = sdf_grid(net, z, 49, refine=1)
        fine = sdf_grid(net, z, 49, refine=4)
        band = dense.abs() < 2 * 1.1 / 48
        torch.testing.assert_close(fine[band], dense[band])
        assert torch.equal(fine.sign(), dense.sign())

    def test_no_surface_gives_empty_mesh(self):
        mesh = sdf_mesh(_Sphere(-0.1), torch.zeros(4), resolution=17)
        assert len(mesh.faces) == 0
