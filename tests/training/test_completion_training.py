"""Training F1 and the ConvONet-style baseline (objmap.training.completion) on a tiny completion cache."""

from __future__ import annotations

import math
from pathlib import Path

import lightning as L
import pytest
import torch

from objmap.data.frame import DataError
from objmap.data.prepare import CompletionConfig, prepare
from objmap.networks.completion import CompletionNet, ConvONet
from objmap.networks.io import load_weights
from objmap.training.completion import (
    CompletionDataModule,
    CompletionModule,
    CompletionQueries,
    ConvONetModule,
    occupancy_bce,
)

TINY = dict(
    limit=2,
    samples_per_shape=2,
    width=64,
    height=48,
    resolution=16,
    n_query=500,
    view_pool=4,
    max_views=3,
    cloud_points=256,
    mesh_voxel=1.0 / 64,
)
F1 = dict(resolution=16, channels=(8, 16), convs_per_level=1, weight_channels=(4, 8), hidden=32, patch=2)
CONET = dict(resolution=16, channels=(8, 16), convs_per_level=1, point_hidden=16, hidden=32, patch=2)


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    r = tmp_path_factory.mktemp("completion_cache")
    prepare(CompletionConfig(split="train", **TINY), r)
    prepare(CompletionConfig(split="val", **{**TINY, "limit": 1}), r)
    return r


def _dm(root, **kw) -> CompletionDataModule:
    dm = CompletionDataModule(root, n_points=256, batch_size=2, val_batch_size=2, **kw)
    dm.setup("fit")
    return dm


def _trainer(tmp_path, **kw) -> L.Trainer:
    return L.Trainer(
        accelerator="cpu",
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        default_root_dir=tmp_path,
        **kw,
    )


def test_data_module_items(root):
    dm = _dm(root)
    assert dm.n_shapes == 2 and dm.volume_size == pytest.approx(1.1)
    batch = next(iter(dm.train_dataloader()))
    assert batch["tsdf"].shape == (2, 16, 16, 16) and batch["points"].shape == (2, 256, 3)
    assert batch["cloud"].shape == (2, 256, 3) and batch["cloud_valid"].dtype == torch.bool
    val = dm.val_set[0]
    assert val["points"].shape == (500, 3) and int(val["uniform"].sum()) == 250
    # the uniform queries fill the cube, the others hug the surface: many more of those are occupied
    occ = val["occ"] > 0.5
    assert occ[~val["uniform"]].float().mean() > 2 * occ[val["uniform"]].float().mean()
    assert len(CompletionQueries(root, "val", limit=1)) == 1


def test_missing_cache_is_a_clear_error(tmp_path):
    with pytest.raises(DataError, match="objmap.data.prepare task=completion"):
        CompletionDataModule(tmp_path).setup("fit")


def test_latent_dropout_and_codes(root):
    model = CompletionModule(CompletionNet(**F1), n_shapes=2, latent_dropout=1.0, code_init_std=0.1)
    idx = torch.tensor([0, 1, 1])
    assert torch.equal(model.batch_codes(idx, train=True), torch.zeros(3, 32))
    model.hparams.latent_dropout = 0.0
    torch.testing.assert_close(model.batch_codes(idx, train=True), model.codes.weight[idx])
    assert torch.equal(model.batch_codes(idx, train=False), torch.zeros(3, 32))  # validation: z1 = 0
    with pytest.raises(ValueError, match="shape_index"):
        model.batch_codes(torch.tensor([5]), train=True)
    with pytest.raises(ValueError, match="latent_dropout"):
        CompletionModule(CompletionNet(**F1), n_shapes=2, latent_dropout=1.5)


def test_bce_is_the_paper_occupancy_loss():
    logits = torch.tensor([[2.0, -1.0, 0.5]])
    occ = torch.tensor([[1.0, 0.0, 0.0]])
    o = torch.sigmoid(logits)
    want = -(occ * o.log() + (1 - occ) * (1 - o).log()).mean()
    torch.testing.assert_close(occupancy_bce(logits, occ), want)


def test_fit_validates_and_checkpoints_the_network(root, tmp_path):
    torch.manual_seed(0)
    dm = CompletionDataModule(root, n_points=256, batch_size=2, val_batch_size=2)
    model = CompletionModule(CompletionNet(**F1))  # n_shapes from the data module
    trainer = _trainer(tmp_path, max_epochs=1, limit_train_batches=2, num_sanity_val_steps=0)
    trainer.fit(model, datamodule=dm)
    m = trainer.callback_metrics
    for key in ("train/loss", "train/bce", "train/code_reg", "val/loss", "val/iou", "val/iou_uniform"):
        assert key in m and torch.isfinite(m[key])
    assert model.codes.num_embeddings == 2
    ckpt = tmp_path / "f1.ckpt"
    trainer.save_checkpoint(ckpt)
    net = load_weights(ckpt, "completion")
    batch = next(iter(dm.val_dataloader()))
    with torch.no_grad():
        torch.testing.assert_close(
            net(batch["tsdf"], batch["weight"], batch["points"]),
            model.net(batch["tsdf"], batch["weight"], batch["points"]),
        )


def test_volume_size_mismatch_is_a_clear_error(root, tmp_path):
    dm = CompletionDataModule(root, n_points=64, batch_size=2)
    model = CompletionModule(CompletionNet(**{**F1, "volume_size": 1.5}))
    with pytest.raises(ValueError, match="volume_size"):
        _trainer(tmp_path, fast_dev_run=True).fit(model, datamodule=dm)


@pytest.mark.parametrize("kind", ["completion", "conet"])
def test_overfitting_one_batch_lowers_the_loss(root, kind):
    torch.manual_seed(0)
    dm = _dm(root)
    batch = next(iter(dm.train_dataloader()))
    if kind == "completion":
        model = CompletionModule(CompletionNet(**F1), n_shapes=2, latent_dropout=0.0)
    else:
        model = ConvONetModule(ConvONet(**CONET))
    opt = torch.optim.Adam(model.parameter_groups(), lr=3e-3)
    losses = []
    for _ in range(40):
        logits, extra = model.logits(batch, train=True)
        loss = occupancy_bce(logits, batch["occ"]) + sum(extra.values())
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.6 * losses[0], losses[::8]


def test_conet_fast_dev_run(root, tmp_path):
    dm = CompletionDataModule(root, n_points=128, batch_size=2, val_batch_size=2)
    model = ConvONetModule(ConvONet(**CONET))
    trainer = _trainer(tmp_path, fast_dev_run=True)
    trainer.fit(model, datamodule=dm)
    assert torch.isfinite(trainer.callback_metrics["train/loss"])
    assert "val/iou" in trainer.callback_metrics


def test_mirrored_items_are_observations_of_the_same_chair(root):
    """The mirror augmentation against the chair's exact occupancy and the fused volume itself: the mirrored
    query points keep their labels (the chairs are symmetric in x), and the mirrored volume sampled at a
    mirrored point equals the original volume at the point."""
    from objmap.fusion.tsdf import tsdf_sample
    from objmap.training.completion import ResidentCompletionDataset, mirror_item
    from objmap.world.shapes.chairs import make_chair

    ds = ResidentCompletionDataset(root, "train", n_points=400)
    item = ds[0]
    seed = int(ds._arrays(ds.index[0][0])["shape_seed"])
    m = mirror_item(item)
    occ = make_chair(seed).occupancy(m["points"].double())
    assert torch.equal(occ.float(), item["occ"]) and torch.equal(m["occ"], item["occ"])
    size = float(ds.manifest["config"]["volume_size"])
    g = torch.Generator().manual_seed(1)
    p = (torch.rand(2000, 3, generator=g) - 0.5) * size * 0.9
    t0, w0 = tsdf_sample(item["tsdf"], item["weight"], p, size)
    t1, w1 = tsdf_sample(m["tsdf"], m["weight"], p * torch.tensor([-1.0, 1.0, 1.0]), size)
    torch.testing.assert_close(t1, t0, atol=1e-5, rtol=0)
    torch.testing.assert_close(w1, w0, atol=1e-5, rtol=0)
    assert (w0 > 0).any()
    ok = item["cloud_valid"]
    torch.testing.assert_close(m["cloud"][ok, 0], -item["cloud"][ok, 0])
    # with mirror_prob = 1 every training item is mirrored; validation items never are
    dm = CompletionDataModule(root, n_points=400, mirror_prob=1.0)
    dm.setup("fit")
    assert torch.equal(dm.train_set[0]["tsdf"], m["tsdf"])
    assert dm.val_set.mirror_prob == 0.0
    with pytest.raises(ValueError, match="mirror_prob: expected a probability"):
        CompletionDataModule(root, mirror_prob=1.5)


def _sphere_item(res: int, size: float, centre: torch.Tensor, radius: float, truncation: float, n: int = 3000):
    """A completion item of an analytic sphere: normalised TSDF ``(|p - c| - r) / truncation`` (unclipped
    within the cube), weight ``1 + p_x`` (linear: trilinear look-ups are exact), uniform query points with
    their occupancy and a surface cloud."""
    from objmap.fusion.tsdf import voxel_centers

    g = torch.Generator().manual_seed(3)
    axis = voxel_centers(res, size)
    c = torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), -1)
    points = (torch.rand(n, 3, generator=g) - 0.5) * size
    d = torch.nn.functional.normalize(torch.randn(500, 3, generator=g), dim=1)
    return {
        "tsdf": ((c - centre).norm(dim=-1) - radius) / truncation,
        "weight": 1.0 + c[..., 0],
        "points": points,
        "occ": ((points - centre).norm(dim=-1) < radius).float(),
        "cloud": centre + radius * d,
        "cloud_valid": torch.ones(500, dtype=torch.bool),
        "shape_index": torch.tensor(0),
    }


def test_pose_jitter_moves_volume_points_and_cloud_alike():
    """The jittered item against the analytic sphere moved by the same similarity: the resampled TSDF is the
    moved sphere's (distances scale with s, the same truncation), the weight is the linear weight at the
    pre-image, the labels of the moved points are the moved sphere's occupancy, the cloud lies on it; the
    identity leaves the volume as it is."""
    from objmap.fusion.tsdf import voxel_centers
    from objmap.geometry.lie import so3_exp
    from objmap.training.completion import PoseJitter, jitter_item

    res, size, r, trunc = 32, 1.1, 0.3, 0.5
    c0 = torch.tensor([0.05, -0.02, 0.03])
    item = _sphere_item(res, size, c0, r, trunc)
    same = jitter_item(item, torch.eye(3), torch.zeros(3), 1.0, size)
    torch.testing.assert_close(same["tsdf"], item["tsdf"].clamp(-1, 1), atol=1e-5, rtol=0)
    torch.testing.assert_close(same["weight"], item["weight"], atol=1e-5, rtol=0)

    R = so3_exp(torch.tensor([0.1, -0.15, 0.05]))  # 10.7 degrees
    t, s = torch.tensor([0.03, -0.02, 0.01]), 1.05
    j = jitter_item(item, R, t, s, size)
    c1 = s * R @ c0 + t
    torch.testing.assert_close(j["occ"], ((j["points"] - c1).norm(dim=-1) < s * r).float())
    torch.testing.assert_close((j["cloud"] - c1).norm(dim=-1), torch.full((500,), s * r), atol=1e-5, rtol=0)
    axis = voxel_centers(res, size)
    c = torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), -1)
    back = ((c - t) @ R) / s
    inner = (back.abs() < size / 2 - size / res).all(-1)  # pre-images inside the outermost voxel centres
    assert inner.float().mean() > 0.7
    expected = ((c - c1).norm(dim=-1) - s * r) / trunc
    band = inner & (expected.abs() < 0.2)  # near the surface: away from the centre (a cone) and the clipping
    assert (j["tsdf"] - expected)[band].abs().max() < 0.006  # trilinear error of |p - c| there: < 0.0045
    torch.testing.assert_close(j["weight"][inner], 1.0 + back[..., 0][inner], atol=1e-5, rtol=0)
    # beyond the cube the volume is unobserved
    outer = (back.abs() > size / 2 + size / res).any(-1)
    assert outer.any() and (j["weight"][outer] == 0).all() and (j["tsdf"][outer] == 1).all()

    # the draws have the configured spread
    g = torch.Generator().manual_seed(0)
    cfg = PoseJitter(prob=1.0, rotation_deg=4.0, translation=0.02, scale=0.05)
    draws = [cfg.draw(g) for _ in range(2000)]
    angles = torch.stack([torch.arccos(((torch.trace(d[0]) - 1) / 2).clamp(-1, 1)) for d in draws])
    assert abs(angles.square().mean().sqrt().rad2deg().item() - 4.0) < 0.3
    assert abs(torch.stack([d[1] for d in draws]).std().item() - 0.02) < 0.002
    assert abs(torch.tensor([math.log(d[2]) for d in draws]).std().item() - 0.05) < 0.005


def test_pose_jitter_in_the_data_module(root):
    """With prob 1 every training item is jittered (its volume differs from the cache's, its labels are the
    chair's exact occupancy at the moved-back points); validation items never are; bad settings are one
    clear error each."""
    from objmap.training.completion import PoseJitter
    from objmap.world.shapes.chairs import make_chair

    plain = _dm(root)
    dm = _dm(root, pose_jitter={"prob": 1.0, "rotation_deg": 5.0, "translation": 0.03, "scale": 0.05})
    assert dm.pose_jitter == PoseJitter(1.0, 5.0, 0.03, 0.05)
    a, b = plain.train_set[0], dm.train_set[0]
    assert not torch.allclose(a["tsdf"], b["tsdf"])
    assert torch.equal(dm.val_set[0]["tsdf"], plain.val_set[0]["tsdf"])
    # a jittered item's points are moved chair points: the chair's occupancy fits better unmoved than moved
    part = dm.train_parts[0]
    seed = int(part._arrays(part.index[0][0])["shape_seed"])
    occ_here = make_chair(seed).occupancy(b["points"].double()).float()
    assert (occ_here != b["occ"]).any()
    for bad, match in [
        ({"prob": 2.0}, "pose_jitter.prob"),
        ({"translation": -1}, "pose_jitter.translation"),
        ({"rotaton_deg": 3}, "unknown keys"),
        ({"scale": "big"}, "pose_jitter.scale"),
        (3, "expected a mapping"),
    ]:
        with pytest.raises(ValueError, match=match):
            CompletionDataModule(root, pose_jitter=bad)


def test_extra_train_roots_join_the_training_set(root, tmp_path):
    # a second cache of the same shapes with other observations (other seed, one- and two-view ones only)
    few = tmp_path / "few"
    prepare(CompletionConfig(split="train", **{**TINY, "seed": 1, "views": "1,1,2"}), few)
    dm = _dm(root, extra_train_roots=[few])
    main = _dm(root).train_set
    assert len(dm.train_set) == len(main) + 2 * 3  # 2 shapes x 2 observations, then 2 shapes x 3
    assert dm.n_shapes == 2  # the same shapes: the same codes
    extra = [dm.train_set[i] for i in range(len(main), len(dm.train_set))]
    assert sorted(int(x["n_views"]) for x in extra) == [1, 1, 1, 1, 2, 2]
    # an observation of the extra cache carries its shape's index (seed -> index as in the main cache)
    seeds = {int(f["shape_index"]): int(f["shape_seed"]) for f in main.files}
    assert {int(f["shape_index"]): int(f["shape_seed"]) for f in dm.train_parts[1].files} == seeds
    assert not torch.equal(extra[0]["tsdf"], main[0]["tsdf"])  # other observations, not a copy
    batch = next(iter(dm.train_dataloader()))
    assert batch["tsdf"].shape == (2, 16, 16, 16)
    # a cache of other volumes cannot be mixed in: the error names the cache and the setting
    other = tmp_path / "other"
    prepare(CompletionConfig(split="train", **{**TINY, "resolution": 8}), other)
    with pytest.raises(ValueError, match=r"extra_train_roots: the cache .*other.* has resolution=8 .* resolution=16"):
        _dm(root, extra_train_roots=[other])
    with pytest.raises(DataError, match="objmap.data.prepare task=completion"):
        _dm(root, extra_train_roots=[tmp_path / "missing"])


def test_val_root_reads_validation_from_another_cache(root, tmp_path):
    # validation from a second root (e.g. the procedural chairs beside a cache of real models)
    other = tmp_path / "val_elsewhere"
    prepare(CompletionConfig(split="val", **{**TINY, "limit": 1, "seed": 3}), other)
    dm = _dm(root, val_root=other)
    assert Path(dm.val_set.directory).parent.parent == other
    here = _dm(root)
    assert not torch.equal(dm.val_set[0]["tsdf"], here.val_set[0]["tsdf"])  # other observations
    assert len(dm.train_set) == len(here.train_set)  # training unchanged


def test_init_weights_starts_the_network_from_a_file(tmp_path):
    import sys

    from objmap.networks.io import WeightsError, save_weights

    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    import train

    torch.manual_seed(0)
    src = CompletionNet(**F1)
    path = save_weights(tmp_path / "f1.pt", src, "completion")
    model = CompletionModule(CompletionNet(**F1), n_shapes=2)
    assert not all(torch.equal(a, b) for a, b in zip(model.net.state_dict().values(), src.state_dict().values()))
    train.init_net(model, str(path))
    assert all(torch.equal(a, b) for a, b in zip(model.net.state_dict().values(), src.state_dict().values()))
    other = CompletionModule(CompletionNet(**{**F1, "hidden": 16}), n_shapes=2)
    with pytest.raises(WeightsError, match=r"init_weights=.*differs from model.net in hidden \(32 vs 16\)"):
        train.init_net(other, str(path))
    with pytest.raises(WeightsError, match="holds the 'completion' network, expected 'conet'"):
        train.init_net(ConvONetModule(ConvONet(**CONET)), str(path))
    # the volume resolution is free (no tensor depends on it): the same weights start a network of twice the
    # resolution, which then reads volumes of that size only
    finer = CompletionModule(CompletionNet(**{**F1, "resolution": 2 * F1["resolution"]}), n_shapes=2)
    train.init_net(finer, str(path))
    assert all(torch.equal(a, b) for a, b in zip(finer.net.state_dict().values(), src.state_dict().values()))
    r, p = F1["resolution"], torch.rand(1, 50, 3) - 0.5
    with torch.no_grad():
        assert finer.net(torch.zeros(1, 2 * r, 2 * r, 2 * r), torch.ones(1, 2 * r, 2 * r, 2 * r), p).isfinite().all()
        with pytest.raises(ValueError, match="tsdf"):
            finer.net(torch.zeros(1, r, r, r), torch.ones(1, r, r, r), p)


def test_init_weights_grows_a_network_by_context_levels(tmp_path):
    import sys

    from objmap.networks.io import WeightsError, save_weights

    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    import train

    torch.manual_seed(0)
    src = CompletionNet(**F1)
    path = save_weights(tmp_path / "f1.pt", src, "completion")
    grown = CompletionModule(CompletionNet(**F1, context_channels=(16,)), n_shapes=2)
    train.init_net(grown, str(path))
    theirs = src.state_dict()
    new = [k for k in grown.net.state_dict() if k not in theirs]
    assert new and all(".context_" in k for k in new)
    assert all(torch.equal(v, theirs[k]) for k, v in grown.net.state_dict().items() if k in theirs)
    g = torch.Generator().manual_seed(1)
    r = F1["resolution"]
    tsdf, weight = torch.rand(2, r, r, r, generator=g) * 2 - 1, torch.rand(2, r, r, r, generator=g) * 5
    p = torch.rand(2, 40, 3, generator=g) - 0.5
    with torch.no_grad():  # the added level starts as the identity: the same occupancy as the file's network
        torch.testing.assert_close(grown.net(tsdf, weight, p), src(tsdf, weight, p), rtol=0, atol=0)
    # the other way round (a file with context levels, a network without) is a difference, not a growth
    path2 = save_weights(tmp_path / "f1_ctx.pt", grown.net, "completion")
    with pytest.raises(WeightsError, match=r"differs from model.net in context_channels \(\[16\] vs None\)"):
        train.init_net(CompletionModule(CompletionNet(**F1), n_shapes=2), str(path2))


def test_init_weights_grows_a_network_by_mirrored_inputs(tmp_path):
    # mirror_input widens the first convolution of both UNets; the mirrored channels' kernels start at zero, so
    # the grown network computes what the file's did, and then sees the mirror image once they are trained
    import sys

    from objmap.networks.io import save_weights

    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    import train

    torch.manual_seed(0)
    src = CompletionNet(**F1, context_channels=(16,))
    path = save_weights(tmp_path / "f1.pt", src, "completion")
    grown = CompletionModule(CompletionNet(**F1, context_channels=(16,), mirror_input=True), n_shapes=2)
    train.init_net(grown, str(path))
    theirs, ours = src.state_dict(), grown.net.state_dict()
    assert set(ours) == set(theirs)
    widened = sorted(k for k in ours if ours[k].shape != theirs[k].shape)
    assert widened == ["tsdf_unet.down.0.0.weight", "weight_unet.down.0.0.weight"]
    for k in widened:  # the old inputs' kernels first, then zeros for the mirrored ones
        c = theirs[k].shape[1]
        assert ours[k].shape[1] == 2 * c
        assert torch.equal(ours[k][:, :c], theirs[k]) and not ours[k][:, c:].any()
    g = torch.Generator().manual_seed(1)
    r = F1["resolution"]
    tsdf, weight = torch.rand(2, r, r, r, generator=g) * 2 - 1, torch.rand(2, r, r, r, generator=g) * 5
    p = torch.rand(2, 40, 3, generator=g) - 0.5
    with torch.no_grad():
        torch.testing.assert_close(grown.net(tsdf, weight, p), src(tsdf, weight, p), rtol=0, atol=0)
        grown.net.tsdf_unet.down[0][0].weight[:, 8:].normal_()
        assert not torch.allclose(grown.net(tsdf, weight, p), src(tsdf, weight, p))
