"""Training F_n through Umeyama on a tiny cache: augmentation keeps the pose relation, a Lightning step runs,
the loss falls when overfitting one batch, train.py task=nocs runs, and evaluate_nocs measures a known
transform (an oracle net) as exact."""

from __future__ import annotations

import sys
from pathlib import Path

import lightning as L
import pytest
import torch
from torch import nn

from objmap.data.frame import DataError
from objmap.data.prepare import NocsConfig, prepare
from objmap.data.training_sets import NocsDataset
from objmap.eval.nocs import auroc, drop_outliers, evaluate_nocs
from objmap.networks.nocs import NocsNet
from objmap.training.nocs import InMemoryNocs, NocsDataModule, NocsModule, augment_batch

ROOT = Path(__file__).resolve().parents[2]

SMALL = dict(local_widths=(32, 32), global_widths=(32, 64), n_centres=32, radii=(0.3, 0.6), n_neighbours=(8, 16),
             sa_widths=(32, 32), head_widths=(64, 32))


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("nocs_cache")
    cfg = NocsConfig(limit=2, samples_per_shape=2, width=64, height=48, n_points=256, min_points=32, mesh_voxel=1 / 64)
    prepare(cfg, root)
    return root


def full_batch(root: Path) -> dict[str, torch.Tensor]:
    return InMemoryNocs(NocsDataset(root, "train")).data


def relation_residual(b: dict[str, torch.Tensor]) -> torch.Tensor:
    """max over valid points of |x_cam - (s R x_can + t)|."""
    pred = b["s"][:, None, None] * b["canonical"] @ b["R"].transpose(1, 2) + b["t"][:, None]
    return ((pred - b["points"]).norm(dim=-1) * b["valid"]).max()


def make_module(**kw) -> NocsModule:
    torch.manual_seed(0)
    opt = lambda params: torch.optim.Adam(params, lr=3e-3)  # noqa: E731
    return NocsModule(NocsNet(**SMALL), opt, min_points=64, max_points=256, **kw)


class TestAugmentation:
    def test_keeps_the_pose_relation(self, cache):
        b = full_batch(cache)
        assert relation_residual(b) < 1e-4  # the cache's own relation (float32 storage)
        g = torch.Generator().manual_seed(0)
        a = augment_batch(b, roll_deg=90.0, n_points=100, generator=g)
        assert a["points"].shape == (len(b["points"]), 100, 3)
        assert relation_residual(a) < 1e-4
        # the roll is about the optical axis: depth (z) is unchanged, the points moved
        assert torch.allclose(a["R"][:, 2], b["R"][:, 2], atol=1e-6) and torch.allclose(a["t"][:, 2], b["t"][:, 2])
        # real points come first: every cloud keeps min(100, its count) real points
        assert torch.equal(a["valid"].sum(1), b["valid"].sum(1).clamp(max=100))
        assert torch.equal(a["is_outlier"] & ~a["valid"], torch.zeros_like(a["valid"]))


class TestTraining:
    def test_lightning_step_and_validation_metrics(self, cache):
        dm = NocsDataModule(cache, "train", "train", batch_size=2)
        module = make_module(pose_warmup_start=0, pose_warmup_steps=1)
        trainer = L.Trainer(max_steps=2, limit_val_batches=2, logger=False, enable_checkpointing=False,
                            enable_progress_bar=False, enable_model_summary=False, gradient_clip_val=1.0)
        trainer.fit(module, datamodule=dm)
        m = trainer.callback_metrics
        for key in ("train/loss", "val/loss", "val/rot_median_deg", "val/trans_median", "val/scale_median",
                    "val/success_10deg_5cm", "val/w_inlier", "val/w_outlier"):
            assert key in m and torch.isfinite(m[key]), key
        assert m["train/pose_weight"] == pytest.approx(1.0)

    def test_correspondence_loss_can_leave_outliers_out(self, cache):
        """corr_outliers=False: the correspondence loss does not see the outliers' predictions at all (any v
        there gives the same loss), and equals the mean over the object's points; with True it does."""
        from objmap.training.nocs import nocs_losses

        b = full_batch(cache)
        assert (b["is_outlier"] & b["valid"]).any()
        v = b["canonical"].clone() + 0.01
        w = torch.ones(b["valid"].shape)
        junk = v.clone()
        junk[b["is_outlier"]] += 5.0
        base = nocs_losses(v, w, b, corr_outliers=False)["corr"]
        assert nocs_losses(junk, w, b, corr_outliers=False)["corr"] == pytest.approx(float(base))
        assert nocs_losses(junk, w, b, corr_outliers=True)["corr"] > 10 * base
        m = (b["valid"] & ~b["is_outlier"]).float()
        per = torch.nn.functional.smooth_l1_loss(v, b["canonical"], beta=0.02, reduction="none").sum(-1)
        assert float(base) == pytest.approx(float(((per * m).sum(1) / m.sum(1)).mean()), rel=1e-5)

    def test_pose_weight_warmup(self):
        module = make_module(pose_warmup_start=10, pose_warmup_steps=4, lambda_pose=2.0)
        assert [module.pose_weight(s) for s in (0, 9, 10, 11, 13, 100)] == [0.0, 0.0, 0.5, 1.0, 2.0, 2.0]

    def test_overfits_one_batch(self, cache):
        """Correspondence and pose losses both fall over a few dozen steps on one batch."""
        b = full_batch(cache)
        module = make_module(pose_warmup_start=0, pose_warmup_steps=0)
        opt = torch.optim.Adam(module.parameters(), lr=3e-3)
        first = last = None
        for _ in range(40):
            out = module._step(b, 1.0)
            opt.zero_grad()
            out["loss"].backward()
            torch.nn.utils.clip_grad_norm_(module.parameters(), 1.0)
            opt.step()
            first = first or {k: float(out[k].detach()) for k in ("loss", "corr", "pose")}
            last = {k: float(out[k].detach()) for k in ("loss", "corr", "pose")}
        assert last["loss"] < 0.5 * first["loss"], (first, last)
        assert last["corr"] < first["corr"] and last["pose"] < first["pose"], (first, last)

    def test_extra_train_roots_are_concatenated(self, cache, tmp_path):
        clean = NocsConfig(limit=1, samples_per_shape=3, width=64, height=48, n_points=256, min_points=32,
                           mesh_voxel=1 / 64, outlier_fraction=0.0, seed=1)
        prepare(clean, tmp_path)
        dm = NocsDataModule(cache, "train", "train", batch_size=2, extra_train_roots=[tmp_path])
        dm.setup("fit")
        assert len(dm.train_set) == 4 + 3 and len(dm.val_set) == 4
        outliers = torch.stack([dm.train_set[i]["is_outlier"].any() for i in range(7)])
        assert outliers[:4].all() and not outliers[4:].any()

    def test_missing_cache_is_a_clear_error(self, tmp_path):
        dm = NocsDataModule(tmp_path, "train", "val")
        with pytest.raises(DataError, match="prepare task=nocs"):
            dm.setup("fit")

    def test_train_py_fast_dev_run(self, cache, tmp_path):
        from hydra import compose, initialize_config_dir

        sys.path.insert(0, str(ROOT))
        import train

        with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
            cfg = compose("train", overrides=[
                "task=nocs", f"cache_root={cache}", "data.val_split=train", "data.batch_size=2",
                "data.cache_shapes=null", "data.val_cache_shapes=null",  # the tiny cache as it is
                f"run_dir={tmp_path}", "task_name=nocs", "trainer.fast_dev_run=true",
                "model.net.n_centres=32", "model.min_points=64",
            ])
        metrics = train.train(cfg)
        assert metrics["train/loss"] > 0 and "val/rot_median_deg" in metrics


class OracleNet(nn.Module):
    """Returns the cache's ground-truth canonical points (found by matching the input cloud) with w = valid;
    with ``down_weight_outliers`` it also gives outliers w = 0.01 and corrupts their v."""

    def __init__(self, data: dict[str, torch.Tensor], down_weight_outliers: bool = False):
        super().__init__()
        self.data, self.down = data, down_weight_outliers

    def forward(self, points, valid):
        d = (points[:, None] - self.data["points"][None]).abs().sum((-1, -2))  # (B, S)
        j = d.argmin(1)
        assert torch.all(d.min(1).values == 0)
        v = self.data["canonical"][j].clone()
        w = valid.float()
        if self.down:
            out = self.data["is_outlier"][j] & valid
            v[out] += 0.3
            w = torch.where(out, torch.full_like(w, 0.01), w)
        return v * valid[..., None], w * valid


class TestEvaluate:
    def test_oracle_is_exact(self, cache):
        data = full_batch(cache)
        r = evaluate_nocs(OracleNet(data), cache, split="train", outliers=(0.0, 0.1), batch_size=3)
        assert r["n_samples"] == 4 and r["cache_outlier_fraction"] == pytest.approx(0.1)
        for key in ("outliers_0pct", "outliers_10pct"):
            m = r[key]
            assert m["rot_median_deg"] < 0.05 and m["rot_mean_deg"] < 0.05
            assert m["trans_median"] < 1e-4 and m["trans_mean_m"] < 1e-4
            assert m["scale_median"] < 1e-4 and m["scale_mean"] < 1e-4
            assert m["success_10deg_5cm"] == 1.0 and m["degenerate"] == 0.0
            assert all(isinstance(x, float) or x is None for x in m.values())
        assert r["outliers_0pct"]["outlier_fraction"] == 0.0 and r["outliers_0pct"]["w_auroc"] is None
        assert r["outliers_10pct"]["outlier_fraction"] == pytest.approx(0.1, abs=0.01)
        assert r["outliers_10pct"]["w_auroc"] == pytest.approx(0.5)  # w = 1 everywhere separates nothing

    def test_corrupted_outliers_with_low_weight(self, cache):
        data = full_batch(cache)
        r = evaluate_nocs(OracleNet(data, down_weight_outliers=True), cache, split="train", batch_size=4)
        m = r["outliers_10pct"]
        assert m["w_auroc"] == pytest.approx(1.0) and m["w_outlier_mean"] == pytest.approx(0.01)
        assert m["w_inlier_mean"] == pytest.approx(1.0)
        # the corrupted outliers pull the pose a little (weight 0.01 each); without them it is exact
        assert 0 < m["trans_median"] < 0.01
        assert r["outliers_0pct"]["trans_median"] < 1e-4

    def test_fraction_above_the_cache_is_an_error(self, cache):
        with pytest.raises(ValueError, match="outlier_fraction"):
            evaluate_nocs(OracleNet(full_batch(cache)), cache, split="train", outliers=(0.2,))

    def test_drop_outliers(self):
        valid = torch.ones(1, 20, dtype=torch.bool)
        is_out = torch.zeros(1, 20, dtype=torch.bool)
        is_out[0, [1, 4, 9, 15]] = True  # 4 outliers, 16 inliers
        assert drop_outliers(valid, is_out, 0.0).sum() == 16
        kept = drop_outliers(valid, is_out, 0.059)  # 0.059 * 16 / 0.941 = 1.0 -> one outlier kept, the first
        assert kept.sum() == 17 and kept[0, 1] and not kept[0, 4]
        assert drop_outliers(valid, is_out, 0.5).sum() == 20

    def test_auroc(self):
        s = torch.tensor([0.1, 0.4, 0.35, 0.8])
        y = torch.tensor([0, 0, 1, 1]).bool()
        assert auroc(s, y) == pytest.approx(0.75)  # sklearn's roc_auc_score for this example
        assert auroc(torch.ones(4), y) == pytest.approx(0.5)
