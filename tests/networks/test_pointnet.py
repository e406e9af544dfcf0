"""PointNet / PointNet++ ops against naive references: FPS, ball query, interpolation, masked pooling."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from objmap.geometry.checks import ShapeError
from objmap.networks.pointnet import (
    PointNetEncoder,
    SetAbstraction,
    ball_query,
    farthest_point_sample,
    gather_points,
    interpolate_features,
    masked_max,
    masked_mean,
)


def naive_fps(points: np.ndarray, m: int, valid: np.ndarray) -> list[int]:
    """One cloud, plain loops: start at the valid point farthest from the valid centroid."""
    ids = [i for i in range(len(points)) if valid[i]]
    c = points[ids].mean(0)
    first = max(ids, key=lambda i: (np.sum((points[i] - c) ** 2), -i))
    chosen = [first]
    while len(chosen) < m:
        best, best_d = None, -1.0
        for i in ids:
            d = min(np.sum((points[i] - points[j]) ** 2) for j in chosen)
            if d > best_d:
                best, best_d = i, d
        chosen.append(best)
    return chosen


class TestFarthestPointSample:
    def test_cube_corners_first(self):
        corners = torch.tensor(list(itertools.product([0.0, 1.0], repeat=3)))
        g = torch.linspace(0.2, 0.8, 4)
        interior = torch.stack(torch.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
        pts = torch.cat([interior[:30], corners[[5, 2]], interior[30:], corners[[0, 1, 3, 4, 6, 7]]])
        corner_ids = {30, 31} | set(range(len(pts) - 6, len(pts)))
        idx = farthest_point_sample(pts[None], 8)[0]
        assert set(idx.tolist()) == corner_ids
        # the second pick is the corner opposite the first
        a, b = pts[idx[0]], pts[idx[1]]
        assert torch.allclose(a + b, torch.ones(3))

    @pytest.mark.parametrize("seed", [0, 1, 2])
    def test_matches_naive_reference_with_mask(self, seed):
        g = torch.Generator().manual_seed(seed)
        pts = torch.rand(3, 60, 3, generator=g, dtype=torch.float64)
        valid = torch.rand(3, 60, generator=g) > 0.3
        idx = farthest_point_sample(pts, 12, valid)
        for b in range(3):
            assert idx[b].tolist() == naive_fps(pts[b].numpy(), 12, valid[b].numpy())

    def test_never_picks_padding_and_repeats_only_after_all_points(self):
        pts = torch.randn(2, 20, 3)
        valid = torch.zeros(2, 20, dtype=torch.bool)
        valid[0, [3, 7, 11]] = True
        valid[1, :10] = True
        idx = farthest_point_sample(pts, 8, valid)
        assert set(idx[0, :3].tolist()) == {3, 7, 11}
        assert set(idx[0].tolist()) <= {3, 7, 11}
        assert len(set(idx[1].tolist())) == 8 and max(idx[1].tolist()) < 10

    def test_bad_input(self):
        with pytest.raises(ShapeError, match="points"):
            farthest_point_sample(torch.zeros(4, 3), 2)
        with pytest.raises(ValueError, match="n_samples"):
            farthest_point_sample(torch.zeros(1, 4, 3), 0)
        with pytest.raises(ValueError, match="real point"):
            farthest_point_sample(torch.zeros(2, 4, 3), 2, torch.tensor([[True] * 4, [False] * 4]))
        with pytest.raises(TypeError, match="valid"):
            farthest_point_sample(torch.zeros(1, 4, 3), 2, torch.ones(1, 4))


class TestBallQuery:
    @pytest.mark.parametrize("k", [4, 16])
    def test_matches_brute_force(self, k):
        g = torch.Generator().manual_seed(k)
        pts = torch.rand(2, 80, 3, generator=g, dtype=torch.float64)
        valid = torch.rand(2, 80, generator=g) > 0.25
        centres = torch.rand(2, 10, 3, generator=g, dtype=torch.float64)
        radius = 0.3
        idx, found = ball_query(pts, centres, radius, k, valid)
        assert idx.shape == found.shape == (2, 10, k)
        for b in range(2):
            for m in range(10):
                d = (pts[b] - centres[b, m]).norm(dim=-1)
                inside = [i for i in range(80) if valid[b, i] and d[i] <= radius]
                inside.sort(key=lambda i: d[i].item())
                got = idx[b, m][found[b, m]].tolist()
                assert got == inside[:k]
                # entries not found repeat the first (nearest) entry
                assert (idx[b, m][~found[b, m]] == idx[b, m, 0]).all()
                assert all(d[i] <= radius for i in got)
                assert all(valid[b, i] for i in idx[b, m].tolist()) or not valid[b].any()

    def test_bad_input(self):
        p = torch.zeros(1, 5, 3)
        with pytest.raises(ValueError, match="radius"):
            ball_query(p, p, 0.0, 2)
        with pytest.raises(ValueError, match="k"):
            ball_query(p, p, 1.0, 6)
        with pytest.raises(ShapeError, match="centres"):
            ball_query(p, torch.zeros(2, 5, 3), 1.0, 2)


class TestInterpolateAndPool:
    def test_interpolation_matches_brute_force(self):
        g = torch.Generator().manual_seed(0)
        pts = torch.rand(2, 30, 3, generator=g, dtype=torch.float64)
        centres = torch.rand(2, 7, 3, generator=g, dtype=torch.float64)
        feats = torch.randn(2, 7, 5, generator=g, dtype=torch.float64)
        out = interpolate_features(pts, centres, feats, k=3)
        for b in range(2):
            for n in range(30):
                d2 = ((centres[b] - pts[b, n]) ** 2).sum(-1)
                nn3 = d2.argsort()[:3]
                wts = 1 / (d2[nn3] + 1e-8)
                ref = (feats[b, nn3] * (wts / wts.sum())[:, None]).sum(0)
                assert torch.allclose(out[b, n], ref, atol=1e-10)
        # at a centre the interpolant is (almost) that centre's feature
        at = interpolate_features(centres, centres, feats, k=3)
        assert torch.allclose(at, feats, atol=1e-5)

    def test_masked_reductions(self):
        x = torch.randn(3, 6, 4)
        mask = torch.tensor([[1, 0, 1, 0, 0, 1], [0] * 6, [1] * 6]).bool()
        mx, mn = masked_max(x, mask, 1), masked_mean(x, mask, 1)
        assert torch.allclose(mx[0], x[0, [0, 2, 5]].amax(0)) and torch.allclose(mn[0], x[0, [0, 2, 5]].mean(0))
        assert (mx[1] == 0).all() and (mn[1] == 0).all()
        assert torch.allclose(mx[2], x[2].amax(0)) and torch.allclose(mn[2], x[2].mean(0))

    def test_gather(self):
        x = torch.arange(2 * 5 * 2, dtype=torch.float32).reshape(2, 5, 2)
        idx = torch.tensor([[[4, 0]], [[1, 1]]])
        out = gather_points(x, idx)
        assert out.shape == (2, 1, 2, 2)
        assert torch.equal(out[0, 0, 0], x[0, 4]) and torch.equal(out[1, 0, 1], x[1, 1])


class TestPaddingIsInert:
    """Whatever the padded points hold, and wherever they sit, the real points' outputs do not change."""

    def test_encoder_and_set_abstraction(self):
        torch.manual_seed(0)
        enc = PointNetEncoder(3, (16, 16), (16, 32)).double()
        sa = SetAbstraction(16, n_centres=8, radii=(0.3, 0.6), n_neighbours=(4, 8), widths=(16, 16)).double()
        real = torch.rand(1, 40, 3, dtype=torch.float64)

        def run(n_pad, seed):
            g = torch.Generator().manual_seed(seed)
            n = 40 + n_pad
            slots = torch.randperm(n, generator=g)[:40].sort().values  # real points, in order, among the padding
            pts = torch.randn(1, n, 3, generator=g, dtype=torch.float64) * 5  # padding: garbage
            valid = torch.zeros(1, n, dtype=torch.bool)
            pts[:, slots], valid[:, slots] = real, True
            local, glob = enc(pts, valid)
            centres, cf = sa(pts, local, valid)
            return local[valid], glob, centres, cf

        a, b = run(10, 1), run(25, 2)
        for x, y in zip(a, b):
            assert torch.allclose(x, y, atol=1e-12)
