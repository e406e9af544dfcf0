"""The completion evaluation (objmap.eval.completion): metric oracles and the TSDF baseline on real fusions."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial import cKDTree

from objmap.data.prepare import CompletionConfig, prepare
from objmap.eval.completion import evaluate_completion
from objmap.fusion import TSDFVolume
from objmap.geometry.meshing import occupancy_mesh
from objmap.metrics.surface import chamfer_l1, chamfer_to_reference, occupancy_iou, tsdf_occupancy
from objmap.world.shapes.chairs import chair_split, make_chair

SEED = chair_split("test")[0]
SIZE = 1.1


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    r = tmp_path_factory.mktemp("completion_test_cache")
    cfg = CompletionConfig(
        split="test",
        limit=1,
        views="1,8",
        view_pool=8,
        max_views=8,
        width=96,
        height=72,
        resolution=32,
        n_query=200,
        cloud_points=64,
        mesh_voxel=1.0 / 96,
    )
    prepare(cfg, r)
    return r


class _Oracle(torch.nn.Module):
    """A stand-in for F1 whose logits come from the chair's exact SDF (or are all negative: an empty shape)."""

    def __init__(self, seed: int, empty: bool = False):
        super().__init__()
        self.chair, self.empty = make_chair(seed), empty
        self.volume_size = SIZE
        self.dummy = torch.nn.Parameter(torch.zeros(()))

    def encode(self, tsdf, weight):
        return None

    def decode(self, feats, points, z1=None):
        if self.empty:
            return -torch.ones(points.shape[:-1])
        sdf = self.chair.sdf(points.reshape(-1, 3).double()).float()
        return (-50.0 * sdf).reshape(points.shape[:-1])  # smooth: marching cubes interpolates it


def test_iou_of_labellings():
    gt = torch.tensor([True, True, False, False, True])
    assert float(occupancy_iou(gt, gt)) == 1.0
    assert float(occupancy_iou(torch.zeros(5, dtype=torch.bool), gt)) == 0.0
    pred = torch.tensor([True, False, True, False, True])
    assert float(occupancy_iou(pred, gt)) == pytest.approx(2 / 4)
    assert float(occupancy_iou(torch.zeros(3, dtype=torch.bool), torch.zeros(3, dtype=torch.bool))) == 1.0
    with pytest.raises(TypeError, match="bool"):
        occupancy_iou(pred.float(), gt.float())


def test_chamfer_to_reference_matches_chamfer_l1():
    a, b = trimesh.creation.box((0.4, 0.3, 0.2)), trimesh.creation.icosphere(3, 0.25)
    ref, _ = trimesh.sample.sample_surface(b, 10000, seed=8)
    ours = chamfer_to_reference(a, ref, cKDTree(ref), n=10000, seed=3)
    theirs = chamfer_l1(a, b, n=10000)
    for k in ("accuracy", "completeness", "chamfer_l1"):
        assert ours[k] == pytest.approx(theirs[k], rel=0.03)


def test_occupancy_mesh_of_a_sphere():
    r = 0.3
    mesh = occupancy_mesh(lambda p: (r - p.norm(dim=-1)) * 10, SIZE, resolution=40)
    radii = np.linalg.norm(mesh.vertices, axis=1)
    assert abs(radii.mean() - r) < 0.005 and radii.std() < 0.005
    assert mesh.is_watertight and mesh.volume > 0  # outward normals
    assert len(occupancy_mesh(lambda p: -torch.ones(len(p)), SIZE, resolution=8).faces) == 0


def test_coarse_to_fine_mesh_equals_the_dense_one():
    chair = make_chair(SEED)
    calls = []

    def field(p):
        calls.append(len(p))
        return -50.0 * chair.sdf(p.double()).float()

    dense = occupancy_mesh(field, SIZE, resolution=48, coarse_to_fine=False)
    n_dense = sum(calls)
    calls.clear()
    fast = occupancy_mesh(field, SIZE, resolution=48)
    assert sum(calls) < 0.6 * n_dense  # the point of it
    assert len(fast.faces) == len(dense.faces) > 1000
    np.testing.assert_allclose(np.asarray(fast.vertices), np.asarray(dense.vertices), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(fast.faces), np.asarray(dense.faces))


def test_tsdf_occupancy_of_a_box_seen_from_one_side():
    vol = TSDFVolume(16, SIZE, 0.1)
    c = (torch.arange(16) + 0.5) * SIZE / 16 - SIZE / 2
    x = c[:, None, None].expand(16, 16, 16)
    vol.tsdf.copy_((x / 0.1).clamp(-1, 1))  # a surface at x = 0, solid towards -x
    vol.weight.copy_((x > -0.2).float())  # observed only down to 0.2 behind it
    pts = torch.tensor([[0.1, 0.0, 0.0], [-0.05, 0.1, 0.0], [-0.4, 0.0, 0.0]])
    assert tsdf_occupancy(vol.tsdf, vol.weight, pts, SIZE).tolist() == [False, True, False]


def test_oracles_of_the_metric_code(root):
    # the marching cubes of the exact field at 48^3 and 20k surface samples leave ~0.003 of Chamfer-L1
    exact = evaluate_completion(_Oracle(SEED), None, root, views=(1,), n_iou=20000, n_surface=20000, mesh_resolution=48)
    empty = evaluate_completion(
        _Oracle(SEED, empty=True), None, root, views=(1,), n_iou=5000, n_surface=5000, mesh_resolution=16
    )
    json.dumps(exact)  # plain floats
    m = exact["views_1"]["completion"]
    assert m["iou"] == 1.0
    assert m["chamfer_l1"] < 0.005 and m["completeness"] < 0.005 and m["n_empty"] == 0
    e = empty["views_1"]["completion"]
    assert e["iou"] == 0.0 and e["n_empty"] == 1 and np.isnan(e["chamfer_l1"])
    assert set(exact["views_1"]) == {"completion", "tsdf"}
    # the paired difference of one shape: F1's IoU (1) minus the TSDF's, F1 better, no standard error
    tsdf_iou = exact["views_1"]["tsdf"]["iou"]
    assert exact["paired"]["views_1"]["completion_minus_tsdf"] == pytest.approx(
        {"iou_mean": 1.0 - tsdf_iou, "iou_se": None, "wins": 1, "n": 1}
    )
    assert empty["paired"]["views_1"]["completion_minus_tsdf"]["wins"] == 0
    # per shape: the same values as the means of one shape, the shape named by its seed
    (row,) = exact["per_shape"]
    assert row["shape"] == SEED and row["views_1"]["completion"]["iou"] == 1.0
    assert row["views_1"]["tsdf"]["iou"] == tsdf_iou
    assert row["views_1"]["completion"]["chamfer_l1"] == m["chamfer_l1"]
    assert set(empty["per_shape"][0]["views_1"]["completion"]) == {"iou"}  # an empty mesh has no distances


def test_tsdf_baseline_improves_with_views(root):
    out = evaluate_completion(None, None, root, views=(1, 8), n_iou=20000, n_surface=20000)
    one, many = out["views_1"]["tsdf"], out["views_8"]["tsdf"]
    assert 0 < one["iou"] < many["iou"] < 1
    assert many["completeness"] < one["completeness"]
    assert out["meta"]["shapes"] == 1


def test_missing_view_count_is_a_clear_error(root):
    with pytest.raises(ValueError, match="views"):
        evaluate_completion(None, None, root, views=(1, 5), n_iou=100, n_surface=100)


def test_paired_difference_against_a_hand_computed_one():
    from objmap.eval.completion import _paired

    rows = {"completion": {"iou": [0.5, 0.7, 0.9]}, "conet": {"iou": [0.4, 0.8, 0.6]}, "tsdf": {"iou": [0.1] * 3}}
    out = _paired(rows, ["completion", "conet", "tsdf"])
    d = out["completion_minus_conet"]  # differences 0.1, -0.1, 0.3: mean 0.1, sample std 0.2
    assert d["iou_mean"] == pytest.approx(0.1) and d["iou_se"] == pytest.approx(0.2 / 3**0.5)
    assert d["wins"] == 2 and d["n"] == 3
    assert out["completion_minus_tsdf"]["iou_mean"] == pytest.approx(0.6) and out["completion_minus_tsdf"]["wins"] == 3


class _VolumeOracle(torch.nn.Module):
    """A stand-in for F1 that completes nothing: its logit is minus the volume's own TSDF (trilinear)."""

    def __init__(self):
        super().__init__()
        self.volume_size = SIZE
        self.dummy = torch.nn.Parameter(torch.zeros(()))

    def encode(self, tsdf, weight):
        return tsdf[0], weight[0]

    def decode(self, feats, points, z1=None):
        from objmap.fusion.sampling import tsdf_sample

        t, _ = tsdf_sample(*feats, points.reshape(-1, 3), SIZE)
        return -t.reshape(points.shape[:-1])


def test_jittered_completion_is_read_back_where_the_truth_is(root):
    """``pose_jitter``: a net that follows its volume scores the same on the moved volume read back at J p
    (exactly for the identity, up to the resampling otherwise), a net that ignores the volume (the exact
    chair) loses what the frame moved; the draws are the same on a second run."""
    kw = dict(views=(1,), n_iou=20000, n_surface=5000, mesh_resolution=32)
    ident = evaluate_completion(_VolumeOracle(), None, root, pose_jitter=(0.0, 0.0, 0.0), **kw)["views_1"]
    assert ident["completion_jittered"]["iou"] == pytest.approx(ident["completion"]["iou"], abs=1e-9)
    moved = evaluate_completion(_VolumeOracle(), None, root, pose_jitter=(4.0, 0.015, 0.03), **kw)
    m = moved["views_1"]
    # up to the resampling: it makes a voxel whose stencil is under half observed unobserved (the back edge of
    # the band behind the surface, which this net reads as inside), 0.031 of IoU on this chair
    assert 0.2 < m["completion"]["iou"] and abs(m["completion_jittered"]["iou"] - m["completion"]["iou"]) < 0.04
    assert "completion_minus_completion_jittered" in moved["paired"]["views_1"]
    exact = evaluate_completion(_Oracle(SEED), None, root, pose_jitter=(4.0, 0.015, 0.03), **kw)["views_1"]
    assert exact["completion"]["iou"] == 1.0 and exact["completion_jittered"]["iou"] < 0.95
    again = evaluate_completion(_Oracle(SEED), None, root, pose_jitter=(4.0, 0.015, 0.03), **kw)["views_1"]
    assert again["completion_jittered"]["iou"] == exact["completion_jittered"]["iou"]
    with pytest.raises(ValueError, match="pose_jitter: needs the completion network"):
        evaluate_completion(None, None, root, pose_jitter=(4.0, 0.015, 0.03), **kw)
