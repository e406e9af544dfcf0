"""F_n (NocsNet): invariances by design, inert padding, w = 0 at padding, gradients through Umeyama,
the pose convention, the geodesic rotation error."""

from __future__ import annotations

import math

import pytest
import torch

from objmap.geometry.checks import ShapeError
from objmap.geometry.lie import so3_exp
from objmap.networks.io import load_weights, save_weights
from objmap.networks.nocs import NocsNet, normalise_cloud, pose_errors, pose_from_correspondences, rotation_angle

SMALL = dict(local_widths=(16, 16), global_widths=(16, 32), n_centres=16, radii=(0.3, 0.6), n_neighbours=(4, 8),
             sa_widths=(16, 16), head_widths=(32, 16))


def small_net(dtype=torch.float64) -> NocsNet:
    torch.manual_seed(0)
    return NocsNet(**SMALL).to(dtype)


def cloud(B=2, N=64, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    pts = torch.rand(B, N, 3, generator=g, dtype=dtype) * torch.tensor([0.4, 0.8, 0.3], dtype=dtype)
    return pts + torch.tensor([0.1, -0.2, 2.0], dtype=dtype)


class TestNocsNet:
    def test_shapes_and_config(self):
        net = small_net(torch.float32)
        v, w = net(cloud(dtype=torch.float32))
        assert v.shape == (2, 64, 3) and w.shape == (2, 64)
        assert ((w > 0) & (w < 1)).all()
        assert net.config["radii"] == [0.3, 0.6] and isinstance(net.config["n_neighbours"], list)
        assert NocsNet(**net.config).config == net.config

    def test_invariant_to_translation_and_scale(self):
        net = small_net()
        pts = cloud()
        v, w = net(pts)
        v2, w2 = net(pts * 3.7 + torch.tensor([-1.0, 0.5, 4.0], dtype=pts.dtype))
        assert torch.allclose(v, v2, atol=1e-9) and torch.allclose(w, w2, atol=1e-9)

    def test_not_invariant_to_rotation(self):
        """The canonical frame is what the net must find: rotating the input changes v (a sanity check that the
        invariance above is not that of a constant output)."""
        net = small_net()
        pts = cloud()
        R = so3_exp(torch.tensor([0.0, 0.0, 1.0], dtype=pts.dtype))
        v, _ = net(pts)
        v2, _ = net(pts @ R.T)
        assert (v - v2).abs().max() > 1e-4

    def test_padding_is_inert_and_gets_zero(self):
        net = small_net()
        real = cloud(B=1, N=50)
        outs = []
        for n_pad, seed in ((7, 1), (30, 2)):
            g = torch.Generator().manual_seed(seed)
            n = 50 + n_pad
            slots = torch.randperm(n, generator=g)[:50].sort().values
            pts = torch.randn(1, n, 3, generator=g, dtype=torch.float64) * 10
            valid = torch.zeros(1, n, dtype=torch.bool)
            pts[:, slots], valid[:, slots] = real, True
            pts[0, ~valid[0]] = float("nan") if seed == 2 else pts[0, ~valid[0]]
            v, w = net(pts, valid)
            assert (w[~valid] == 0).all() and (v[~valid] == 0).all()
            assert torch.isfinite(v).all() and torch.isfinite(w).all()
            outs.append((v[valid], w[valid]))
        assert torch.allclose(outs[0][0], outs[1][0], atol=1e-12)
        assert torch.allclose(outs[0][1], outs[1][1], atol=1e-12)

    def test_gradient_flows_through_umeyama(self):
        """A pose-only loss (no correspondence term) reaches every parameter of the net, and is finite."""
        net = small_net(torch.float32)
        pts = cloud(dtype=torch.float32)
        s, R, t, v, w = net.estimate_pose(pts)
        R_gt = so3_exp(torch.tensor([[0.3, -0.2, 0.1], [0.0, 1.0, 0.5]]))
        loss = rotation_angle(R, R_gt).mean() + (t - pts.mean(1)).norm(dim=-1).mean() + s.log().abs().mean()
        assert torch.isfinite(loss)
        loss.backward()
        grads = {n: p.grad for n, p in net.named_parameters()}
        assert all(g is not None and torch.isfinite(g).all() for g in grads.values())
        assert all(g.abs().sum() > 0 for g in grads.values()), [n for n, g in grads.items() if g.abs().sum() == 0]

    def test_weights_round_trip(self, tmp_path):
        net = small_net(torch.float32)
        path = save_weights(tmp_path / "nocs.pt", net, "nocs")
        loaded = load_weights(path, "nocs")
        pts = cloud(dtype=torch.float32)
        assert torch.equal(loaded(pts)[0], net(pts)[0])

    def test_bad_input(self):
        net = small_net(torch.float32)
        with pytest.raises(ShapeError, match="points"):
            net(torch.zeros(5, 3))
        with pytest.raises(ShapeError, match="valid"):
            net(torch.zeros(1, 5, 3), torch.ones(1, 4, dtype=torch.bool))
        with pytest.raises(TypeError, match="valid"):
            net(torch.zeros(1, 5, 3), torch.ones(1, 5))
        with pytest.raises(ValueError, match="real point"):
            net(torch.zeros(1, 5, 3), torch.zeros(1, 5, dtype=torch.bool))


class TestNormalise:
    def test_median_radius(self):
        pts = torch.zeros(1, 6, 3, dtype=torch.float64)
        pts[0, :5, 0] = torch.tensor([-2.0, -1.0, 0.0, 1.0, 2.0])
        pts[0, 5] = 1e6  # padding
        valid = torch.tensor([[True] * 5 + [False]])
        x, c, r = normalise_cloud(pts, valid)
        assert torch.allclose(c, torch.zeros(1, 3, dtype=torch.float64))
        assert r.item() == pytest.approx(1.0)  # distances 2, 1, 0, 1, 2 -> median 1
        assert (x[0, 5] == 0).all() and x[0, 0, 0] == -2.0


class TestPose:
    def test_convention_x_cam_is_sRv_plus_t(self):
        g = torch.Generator().manual_seed(3)
        v = torch.rand(2, 40, 3, generator=g, dtype=torch.float64) - 0.5
        R = so3_exp(torch.tensor([[0.2, 1.0, -0.4], [2.5, 0.1, 0.3]], dtype=torch.float64))
        s = torch.tensor([0.9, 1.3], dtype=torch.float64)
        t = torch.tensor([[0.1, 0.0, 2.0], [-0.3, 0.2, 3.0]], dtype=torch.float64)
        pts = s[:, None, None] * v @ R.transpose(1, 2) + t[:, None]
        w = torch.ones(2, 40, dtype=torch.float64)
        w[:, :5] = 0  # zero weight: these points may be anything
        pts[:, :5] += 5.0
        s2, R2, t2, ok = pose_from_correspondences(v, pts, w)
        assert ok.all()
        e = pose_errors(s2, R2, t2, s, R, t)
        assert e["rot_deg"].max() < 1e-4 and e["trans"].max() < 1e-9 and e["scale_rel"].max() < 1e-9

    def test_degenerate_is_flagged_not_raised(self):
        v = torch.zeros(1, 10, 3)
        s, R, t, ok = pose_from_correspondences(v, torch.rand(1, 10, 3), torch.ones(1, 10))
        assert not ok.any() and torch.equal(R[0], torch.eye(3)) and s.item() == 1.0


class TestRotationAngle:
    def test_matches_arccos(self):
        g = torch.Generator().manual_seed(0)
        a = so3_exp(torch.randn(20, 3, generator=g, dtype=torch.float64))
        b = so3_exp(torch.randn(20, 3, generator=g, dtype=torch.float64))
        ref = torch.arccos((((a.transpose(1, 2) @ b).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1))
        assert torch.allclose(rotation_angle(a, b), ref, atol=1e-6)

    @pytest.mark.parametrize("angle", [0.0, 1.0, math.pi])
    def test_finite_gradient(self, angle):
        omega = torch.tensor([0.0, 0.0, angle], dtype=torch.float64, requires_grad=True)
        R = so3_exp(omega)
        theta = rotation_angle(R, torch.eye(3, dtype=torch.float64))
        assert theta.item() == pytest.approx(angle, abs=1e-5)
        (g,) = torch.autograd.grad(theta, omega)
        assert torch.isfinite(g).all()
        if 0 < angle < 3:
            assert g[2].item() == pytest.approx(1.0, abs=1e-6)  # d theta / d angle about the same axis
