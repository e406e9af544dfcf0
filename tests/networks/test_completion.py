"""F1 (CompletionNet), the ConvONet-style baseline and their blocks (objmap.networks.completion, unet3d)."""

from __future__ import annotations

import pytest
import torch

from objmap.fusion import TSDFVolume, tsdf_sample, voxel_centers
from objmap.geometry.checks import ShapeError
from objmap.networks.completion import (
    CompletionNet,
    ConvONet,
    sample_volume,
    scatter_mean_to_grid,
    voxel_index,
)
from objmap.networks.unet3d import UNet3D

SIZE = 1.1

SMALL_F1 = dict(resolution=16, channels=(8, 16), convs_per_level=1, weight_channels=(4, 8), hidden=16, patch=2)
SMALL_CONET = dict(resolution=16, channels=(8, 16), convs_per_level=1, point_hidden=8, hidden=16, patch=2)


def _centres(R: int, size: float) -> torch.Tensor:
    """(3, R, R, R): the coordinates of every voxel centre, tsdf[i, j, k] at (x_i, y_j, z_k)."""
    c = voxel_centers(R, size, torch.float64)
    return torch.stack(torch.meshgrid(c, c, c, indexing="ij"))


def _interior(n: int, R: int, size: float, g: torch.Generator) -> torch.Tensor:
    """Points inside the hull of the voxel centres (where trilinear interpolation needs no border rule)."""
    half = size / 2 - 0.5 * size / R
    return (torch.rand(n, 3, generator=g, dtype=torch.float64) * 2 - 1) * half * 0.999


class TestGridSampling:
    def test_linear_field_is_reproduced_at_the_query_points(self):
        # a volume holding a known linear function of the voxel centre; trilinear interpolation is exact on it
        R = 8
        g = torch.Generator().manual_seed(1)
        xyz = _centres(R, SIZE)
        a = torch.tensor([0.7, -1.3, 2.1], dtype=torch.float64)
        vol = torch.cat([xyz, (a[:, None, None, None] * xyz).sum(0, keepdim=True) + 0.25])[None]  # (1, 4, R, R, R)
        p = _interior(500, R, SIZE, g)
        out = sample_volume(vol, p[None], SIZE)[0]
        torch.testing.assert_close(out[:, :3], p, atol=1e-12, rtol=0)
        torch.testing.assert_close(out[:, 3], p @ a + 0.25, atol=1e-12, rtol=0)

    def test_a_voxel_centre_reads_that_voxel(self):
        R = 6
        vol = torch.randn(1, 2, R, R, R, dtype=torch.float64)
        c = voxel_centers(R, SIZE, torch.float64)
        for i, j, k in [(0, 0, 0), (1, 4, 2), (5, 0, 3), (2, 3, 5)]:
            p = torch.stack([c[i], c[j], c[k]])[None, None]
            torch.testing.assert_close(sample_volume(vol, p, SIZE)[0, 0], vol[0, :, i, j, k])

    def test_agrees_with_tsdf_sample_on_a_fused_volume(self):
        # the TSDF module's own sampler (Open3D layout) on a volume with structure along every axis
        R = 12
        vol = TSDFVolume(R, SIZE, 0.2)
        xyz = _centres(R, SIZE).float()
        vol.tsdf.copy_(torch.tanh(3 * xyz[0] - 2 * xyz[1] ** 2 + xyz[2]))
        vol.weight.copy_(1 + (xyz[2] > 0).float())
        p = _interior(300, R, SIZE, torch.Generator().manual_seed(2)).float()
        t, w = tsdf_sample(vol.tsdf, vol.weight, p, SIZE)
        ours = sample_volume(torch.stack([vol.tsdf, vol.weight])[None], p[None], SIZE)[0]
        torch.testing.assert_close(ours[:, 0], t, atol=1e-5, rtol=0)
        torch.testing.assert_close(ours[:, 1], w, atol=1e-5, rtol=0)

    def test_voxel_index_follows_the_tsdf_layout(self):
        R = 5
        c = voxel_centers(R, SIZE, torch.float64)
        ijk = torch.tensor([[0, 0, 0], [4, 1, 2], [2, 4, 0], [3, 3, 4]])
        p = torch.stack([c[ijk[:, 0]], c[ijk[:, 1]], c[ijk[:, 2]]], -1)
        assert voxel_index(p, R, SIZE).tolist() == ((ijk[:, 0] * R + ijk[:, 1]) * R + ijk[:, 2]).tolist()
        # outside the cube: clamped into the border voxels
        assert voxel_index(torch.tensor([[-9.0, 0.0, 9.0]]), R, SIZE).tolist() == [(0 * R + 2) * R + 4]

    def test_scatter_mean_matches_a_loop(self):
        g = torch.Generator().manual_seed(3)
        B, N, C, cells = 2, 40, 3, 7
        feats = torch.randn(B, N, C, generator=g, dtype=torch.float64)
        index = torch.randint(cells, (B, N), generator=g)
        valid = torch.rand(B, N, generator=g) > 0.3
        feats[~valid] = float("nan")  # padding may hold anything
        out = scatter_mean_to_grid(feats, index, valid, cells)
        assert out.shape == (B, C, cells)
        for b in range(B):
            for c in range(cells):
                sel = valid[b] & (index[b] == c)
                want = feats[b][sel].mean(0) if sel.any() else torch.zeros(C, dtype=torch.float64)
                torch.testing.assert_close(out[b, :, c], want)


class TestUNet3D:
    @pytest.mark.parametrize(
        "kwargs, size",
        [
            (dict(channels=(4,), convs_per_level=1), 5),
            (dict(channels=(4, 8, 16), convs_per_level=(1, 2, 2)), 8),
            (dict(channels=(4, 8), decoder_convs_per_level=0), 6),
            (dict(channels=(4, 8, 16), patch=2, up_mode="trilinear"), 16),
            (dict(channels=(4, 8), patch=2, norm="batch"), 12),
        ],
    )
    def test_output_shape(self, kwargs, size):
        net = UNet3D(2, 3, **kwargs)
        x = torch.randn(2, 2, size, size, 2 * size)
        assert net(x).shape == (2, 3, size, size, 2 * size)

    def test_rejects_sizes_the_levels_cannot_halve(self):
        net = UNet3D(1, 1, channels=(4, 8, 16), patch=2)
        assert net.divisor == 8
        with pytest.raises(ValueError, match="multiples of 8"):
            net(torch.zeros(1, 1, 12, 16, 16))
        with pytest.raises(ShapeError, match="x"):
            net(torch.zeros(1, 16, 16, 16))

    @pytest.mark.parametrize("bad", [dict(channels=()), dict(norm="layer"), dict(convs_per_level=0), dict(patch=0)])
    def test_bad_settings_are_clear_errors(self, bad):
        with pytest.raises(ValueError):
            UNet3D(1, 1, **bad)

    def test_space_to_depth_keeps_voxels_in_place(self):
        # without normalisation the receptive field is local: an output voxel depends only on the input
        # voxels of the coarse cells around its own (one 3x3x3 conv at the coarse level: cells c-1..c+1)
        torch.manual_seed(0)
        net = UNet3D(1, 1, channels=(4,), convs_per_level=1, norm="none", patch=2).double()
        x = torch.randn(1, 1, 16, 16, 16, dtype=torch.float64, requires_grad=True)
        out = net(x)
        for i, j, k in [(0, 5, 14), (9, 2, 7), (15, 15, 0)]:
            (g,) = torch.autograd.grad(out[0, 0, i, j, k], x, retain_graph=True)
            support = g[0, 0].abs() > 0
            ii, jj, kk = torch.nonzero(support, as_tuple=True)
            for axis, v in zip((ii, jj, kk), (i, j, k)):
                c = v // 2
                assert axis.min() >= 2 * max(c - 1, 0) and axis.max() <= 2 * min(c + 1, 7) + 1
            assert support[i, j, k]

    def test_context_levels_start_as_the_net_without_them_and_then_see_the_whole_volume(self):
        # norm="none": an output voxel depends only on the inputs inside its receptive field, which the context
        # level (pooled to 2^3 cells of an 8^3 grid behind the stem, 3x3x3 kernels) widens to the whole volume
        torch.manual_seed(0)
        kw = dict(channels=(4, 8), convs_per_level=1, norm="none", patch=2)
        plain = UNet3D(1, 1, **kw).double()
        grown = UNet3D(1, 1, **kw, context_channels=(8,)).double()
        missing, unexpected = grown.load_state_dict(plain.state_dict(), strict=False)
        assert not unexpected and missing and all(k.startswith("context_") for k in missing)
        assert grown.divisor == 8 and plain.divisor == 4
        x = torch.randn(1, 1, 16, 16, 16, dtype=torch.float64, requires_grad=True)
        torch.testing.assert_close(grown(x), plain(x), rtol=0, atol=0)

        def far_gradient(net):
            (g,) = torch.autograd.grad(net(x)[0, 0, 0, 0, 0], x)
            return g[0, 0, 8:, 8:, 8:].abs().sum()  # the far octant of the cube from voxel (0, 0, 0)

        assert far_gradient(plain) == 0
        with torch.no_grad():
            grown.context_out.weight.normal_()
        assert far_gradient(grown) > 0
        assert not torch.allclose(grown(x), plain(x))

    @pytest.mark.parametrize("bad", [dict(context_channels=(0,)), dict(context_channels=(-4, 8))])
    def test_bad_context_channels_are_clear_errors(self, bad):
        with pytest.raises(ValueError, match="context_channels"):
            UNet3D(1, 1, channels=(4, 8), **bad)


class TestCompletionNet:
    def _inputs(self, B=2, R=16, N=50, seed=0):
        g = torch.Generator().manual_seed(seed)
        tsdf = torch.rand(B, R, R, R, generator=g) * 2 - 1
        weight = (torch.rand(B, R, R, R, generator=g) * 4).floor()
        tsdf[weight == 0] = 1.0  # unobserved voxels, as the TSDF stores them
        points = (torch.rand(B, N, 3, generator=g) - 0.5) * SIZE
        return tsdf, weight, points

    def test_observed_channel_tells_unobserved_from_free_space_in_theta_t(self):
        # observed free space and unobserved space both hold tsdf = 1; only the weight tells them apart
        torch.manual_seed(0)
        tsdf, weight, _ = self._inputs(B=1)
        weight_more = weight.clone()
        weight_more[(weight == 0)] = 3.0  # the same TSDF, every voxel now observed (free where it held 1)
        for observed in (False, True):
            net = CompletionNet(**SMALL_F1, observed_channel=observed).eval()
            a, b = net.encode(tsdf, weight).theta_t, net.encode(tsdf, weight_more).theta_t
            if observed:
                assert (a - b).abs().max() > 1e-3  # the TSDF encoder sees which voxels were observed
            else:
                torch.testing.assert_close(a, b)  # the paper's split: only theta_c sees the weights

    def test_mirror_input_lets_a_voxel_see_its_mirror_image_in_x(self):
        # norm="none", two levels behind the stem: an output voxel's receptive field is a few voxels wide, so a
        # point near x = -size/2 cannot depend on the input near x = +size/2 unless the mirrored channel carries
        # it there; y and z are not mirrored
        torch.manual_seed(0)
        kw = dict(SMALL_F1, norm="none")
        tsdf, weight, _ = self._inputs(B=1)
        R = tsdf.shape[-1]
        p = torch.tensor([[-0.45, -0.45, 0.05]]) * SIZE

        def gradient(net):
            t = tsdf.clone().double().requires_grad_(True)
            (g,) = torch.autograd.grad(net.double()(t, weight.double(), p.double()).sum(), t)
            return g[0]

        plain, mirrored = CompletionNet(**kw).eval(), CompletionNet(**kw, mirror_input=True).eval()
        assert mirrored.config["mirror_input"] and "mirror_input" not in plain.config
        g_plain, g_mirror = gradient(plain), gradient(mirrored)
        i = int((p[0, 0] / SIZE + 0.5) * R)  # the query's voxel along x and its mirror image R - 1 - i
        assert g_plain[i].abs().sum() > 0 and g_plain[R - 1 - i].abs().sum() == 0
        assert g_mirror[R - 1 - i].abs().sum() > 0
        assert g_mirror[R - 1 - i, R - 1 - i].abs().sum() == 0  # y is not mirrored: the far end in y stays unseen

    def test_config_rebuilds_the_same_network(self):
        net = CompletionNet(**SMALL_F1)
        other = CompletionNet(**net.config)
        other.load_state_dict(net.state_dict())
        tsdf, weight, points = self._inputs()
        torch.testing.assert_close(net(tsdf, weight, points), other(tsdf, weight, points))

    def test_z1_none_equals_zeros(self):
        net = CompletionNet(**SMALL_F1)
        tsdf, weight, points = self._inputs()
        torch.testing.assert_close(net(tsdf, weight, points), net(tsdf, weight, points, torch.zeros(2, 32)))
        # and the code matters
        assert not torch.allclose(net(tsdf, weight, points), net(tsdf, weight, points, torch.ones(2, 32)))

    def test_encode_decode_equals_forward_and_unbatched_equals_batched(self):
        net = CompletionNet(**SMALL_F1, observed_channel=True, n_frequencies=2)
        tsdf, weight, points = self._inputs()
        z = torch.randn(2, 32)
        full = net(tsdf, weight, points, z)
        assert full.shape == (2, 50)
        feats = net.encode(tsdf, weight)
        assert feats.theta_t.shape == (2, 32, 16, 16, 16) and feats.theta_c.shape == (2, 1, 16, 16, 16)
        torch.testing.assert_close(net.decode(feats, points, z), full)
        one = net(tsdf[1], weight[1], points[1], z[1])
        assert one.shape == (50,)
        torch.testing.assert_close(one, full[1], atol=1e-5, rtol=1e-5)

    def test_decoder_is_differentiable_in_points_and_code(self):
        net = CompletionNet(**SMALL_F1)
        tsdf, weight, points = self._inputs(B=1)
        feats = net.encode(tsdf, weight)
        p = points.clone().requires_grad_(True)
        z = torch.zeros(1, 32, requires_grad=True)
        net.decode(feats, p, z).sum().backward()
        assert p.grad.abs().sum() > 0 and z.grad.abs().sum() > 0

    def test_weights_are_saturated_at_weight_max(self):
        net = CompletionNet(**SMALL_F1, weight_max=4.0)
        tsdf, weight, points = self._inputs()
        a = net(tsdf, weight.clamp(max=4), points)
        b = net(tsdf, torch.where(weight >= 4, weight * 10, weight), points)
        torch.testing.assert_close(a, b)

    def test_bad_inputs_name_the_argument(self):
        net = CompletionNet(**SMALL_F1)
        tsdf, weight, points = self._inputs()
        with pytest.raises(ShapeError, match="tsdf"):
            net(tsdf[:, :8], weight, points)
        with pytest.raises(ShapeError, match="points"):
            net(tsdf, weight, points[..., :2])
        with pytest.raises(ShapeError, match="z1"):
            net(tsdf, weight, points, torch.zeros(2, 16))
        with pytest.raises(ValueError, match="batch size"):
            net.encode(tsdf, weight[:1])
        with pytest.raises(ValueError, match="resolution"):
            CompletionNet(**{**SMALL_F1, "resolution": 14})
        with pytest.raises(ValueError, match="mirror_input: expected true or false, got 'yes'"):
            CompletionNet(**SMALL_F1, mirror_input="yes")


class TestConvONet:
    def test_ignores_invalid_points_and_their_order(self):
        torch.manual_seed(0)
        net = ConvONet(**SMALL_CONET).double()
        g = torch.Generator().manual_seed(4)
        M, K = 64, 40
        cloud = (torch.rand(1, M, 3, generator=g, dtype=torch.float64) - 0.5) * 0.9
        valid = torch.zeros(1, M, dtype=torch.bool)
        valid[:, :K] = True
        points = (torch.rand(1, 30, 3, generator=g, dtype=torch.float64) - 0.5) * SIZE
        ref = net(cloud, valid, points)
        # other padding values (NaN included) and a permutation that interleaves padding and points
        junk = cloud.clone()
        junk[:, K:] = torch.randn(1, M - K, 3, generator=g, dtype=torch.float64) * 5
        junk[:, K] = float("nan")
        perm = torch.randperm(M, generator=g)
        out = net(junk[:, perm], valid[:, perm], points)
        torch.testing.assert_close(out, ref)
        # fewer padding points: same result again
        torch.testing.assert_close(net(cloud[:, : K + 3], valid[:, : K + 3], points), ref)
        # a valid point does matter
        moved = cloud.clone()
        moved[:, 0] += 0.2
        assert not torch.allclose(net(moved, valid, points), ref)

    def test_shapes_config_and_errors(self):
        net = ConvONet(**SMALL_CONET)
        cloud = torch.rand(2, 32, 3) - 0.5
        valid = torch.ones(2, 32, dtype=torch.bool)
        points = torch.rand(2, 10, 3) - 0.5
        out = net(cloud, valid, points)
        assert out.shape == (2, 10)
        other = ConvONet(**net.config)
        other.load_state_dict(net.state_dict())
        torch.testing.assert_close(other(cloud, valid, points), out)
        torch.testing.assert_close(net.decode(net.encode(cloud, valid), points), out)
        with pytest.raises(TypeError, match="cloud_valid"):
            net(cloud, valid.float(), points)
        with pytest.raises(ShapeError, match="cloud_valid"):
            net(cloud, valid[:, :5], points)


@pytest.mark.parametrize("kind", ["completion", "conet"])
def test_bf16_autocast_training_precision_stays_close_to_float32(kind):
    # the shipped nets train under bf16-mixed autocast and are evaluated in float32
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(5)
    points = (torch.rand(2, 40, 3, generator=g) - 0.5) * SIZE
    if kind == "completion":
        net = CompletionNet(**SMALL_F1)
        tsdf = torch.rand(2, 16, 16, 16, generator=g) * 2 - 1
        args = (tsdf, torch.ones(2, 16, 16, 16), points)
    else:
        net = ConvONet(**SMALL_CONET)
        args = ((torch.rand(2, 64, 3, generator=g) - 0.5) * 0.9, torch.ones(2, 64, dtype=torch.bool), points)
    ref = net(*args)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        low = net(*args)
    assert torch.isfinite(low).all()
    assert (low.float() - ref).abs().max() < 0.05 * ref.abs().max() + 0.02
