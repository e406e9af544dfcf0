"""Frame.downsample: the same pixels at 1/f of the size, with intrinsics that back-project them to the same
3D points as the full-size frame."""

from __future__ import annotations

import pytest
import torch

from objmap.data.frame import Frame
from objmap.geometry.camera import backproject_depth


def _frame(H=48, W=64) -> Frame:
    g = torch.Generator().manual_seed(0)
    depth = 0.5 + 2.5 * torch.rand(H, W, generator=g)
    depth[5, 7] = 0.0  # a hole
    K = torch.tensor([[58.3, 0.0, 31.7], [0.0, 57.9, 24.2], [0.0, 0.0, 1.0]], dtype=torch.float64)
    rgb = torch.randint(0, 256, (H, W, 3), dtype=torch.uint8, generator=g)
    masks = torch.randint(0, 3, (H, W), generator=g)
    return Frame(3, 0.1, rgb, depth, K, torch.eye(4, dtype=torch.float64), masks, {1: "chair", 2: "person"})


@pytest.mark.parametrize("f", [2, 3])
def test_downsampled_pixels_back_project_to_the_same_points(f):
    fr = _frame()
    small = fr.downsample(f)
    H, W = fr.depth.shape
    assert small.depth.shape == ((H + f - 1) // f, (W + f - 1) // f) == small.rgb.shape[:2] == small.masks.shape
    full_pts, full_ok = backproject_depth(fr.depth.double(), fr.K)
    pts, ok = backproject_depth(small.depth.double(), small.K)
    torch.testing.assert_close(pts, full_pts[::f, ::f], rtol=0, atol=1e-12)
    assert torch.equal(ok, full_ok[::f, ::f])
    assert torch.equal(small.masks, fr.masks[::f, ::f]) and torch.equal(small.rgb, fr.rgb[::f, ::f])
    assert small.index == fr.index and small.instance_classes == fr.instance_classes
    assert torch.equal(small.T_world_camera, fr.T_world_camera)
    # a point projects to the downsampled pixel grid at 1/f of its full-size pixel coordinates
    X = torch.tensor([0.3, -0.2, 1.7], dtype=torch.float64)
    uv_full = (fr.K @ X)[:2] / X[2]
    uv_small = (small.K @ X)[:2] / X[2]
    torch.testing.assert_close(uv_small, uv_full / f)


def test_factor_one_is_the_frame_and_bad_factors_are_named():
    fr = _frame()
    assert fr.downsample(1) is fr
    for bad in (0, -2, 1.5, True):
        with pytest.raises(ValueError, match="factor: expected an integer >= 1"):
            fr.downsample(bad)
