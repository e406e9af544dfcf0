"""Training F0 (DeepSDF auto-decoder) on a tiny cache: the loss equals a hand computation, the parameter groups
and the code regulariser's ramp are as configured, a Lightning run logs losses, validation metrics and
pictures and writes a checkpoint the weights loader reads, overfitting one shape drives the loss down,
train.py task=deepsdf runs, and a missing cache is a clear error."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import lightning as L
import pytest
import torch

from objmap.data.frame import DataError
from objmap.data.prepare import DeepSdfConfig, prepare
from objmap.networks.deepsdf import DeepSDF
from objmap.networks.io import load_weights
from objmap.training.deepsdf import DeepSDFDataModule, DeepSDFModule, deepsdf_loss

ROOT = Path(__file__).resolve().parents[2]
FAST_VAL = dict(val_fit_iters=10, val_fit_points=256, val_mesh_resolution=17, val_chamfer_points=2000)


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("deepsdf_cache")
    prepare(DeepSdfConfig(limit=2, n_points=2000, mesh_voxel=1 / 64), root)
    return root


def make_module(n_shapes: int | None = 2, **kw) -> DeepSDFModule:
    torch.manual_seed(0)
    return DeepSDFModule(DeepSDF(hidden=64), lambda groups: torch.optim.Adam(groups), n_shapes=n_shapes, **kw)


class TestLoss:
    def test_matches_hand_computation(self):
        pred = torch.tensor([[0.05, -0.3, 0.2], [0.0, 0.01, -0.02]])
        sdf = torch.tensor([[0.02, -0.05, 0.5], [0.15, 0.0, -0.2]])
        codes = torch.tensor([[1.0, 2.0], [0.0, 3.0]])
        out = deepsdf_loss(pred, sdf, codes, delta=0.1, code_reg=0.01)
        # clamp both to +-0.1: |0.05-0.02|, |-0.1+0.05|, |0.1-0.1|, |0-0.1|, |0.01-0|, |-0.02+0.1|
        l1 = (0.03 + 0.05 + 0.0 + 0.1 + 0.01 + 0.08) / 6
        reg = 0.01 * (5.0 + 9.0) / 2
        torch.testing.assert_close(out["sdf_l1"], torch.tensor(l1))
        torch.testing.assert_close(out["code_reg"], torch.tensor(reg))
        torch.testing.assert_close(out["loss"], torch.tensor(l1 + reg))

    def test_module_loss_uses_the_batch_codes(self):
        module = make_module(code_reg=1e-2)
        batch = {"points": torch.rand(2, 50, 3) - 0.5, "sdf": torch.randn(2, 50) * 0.1,
                 "shape_index": torch.tensor([1, 0])}
        out = module.losses(batch)
        z = module.codes.weight[[1, 0]]
        pred = module.net(batch["points"], z)
        l1 = (pred.clamp(-0.1, 0.1) - batch["sdf"].clamp(-0.1, 0.1)).abs().mean()
        torch.testing.assert_close(out["loss"], l1 + 1e-2 * z.pow(2).sum(-1).mean())

    def test_code_reg_ramp(self):
        module = make_module(code_reg=1e-4, code_reg_ramp_steps=100)
        assert module.code_reg_weight(0) == 0.0
        assert module.code_reg_weight(50) == pytest.approx(5e-5)
        assert module.code_reg_weight(1000) == pytest.approx(1e-4)
        assert make_module(code_reg=1e-4).code_reg_weight(0) == pytest.approx(1e-4)

    def test_parameter_groups_and_code_init(self):
        torch.manual_seed(0)
        module = DeepSDFModule(DeepSDF(hidden=16), n_shapes=500, lr_net=1e-4, lr_codes=3e-3)
        opt = module.configure_optimizers()
        lrs = {g["name"]: g["lr"] for g in opt.param_groups}
        assert lrs == {"net": 1e-4, "codes": 3e-3}
        assert opt.param_groups[1]["params"][0] is module.codes.weight
        std = float(module.codes.weight.detach().std())
        assert 0.009 < std < 0.011


class TestTraining:
    def test_overfits_one_shape(self, cache):
        dm = DeepSDFDataModule(cache, val_split=None, n_points_per_item=512, shapes_per_batch=1)
        dm.setup("fit")
        module = make_module(n_shapes=dm.n_shapes, lr_net=3e-3, lr_codes=3e-3)
        opt = torch.optim.Adam(module.parameter_groups())
        torch.manual_seed(0)
        batch = next(iter(dm.train_dataloader()))
        first = float(module.losses(batch)["sdf_l1"].detach())
        for _ in range(300):
            opt.zero_grad()
            module.losses(batch)["loss"].backward()
            opt.step()
        last = float(module.losses(batch)["sdf_l1"].detach())
        assert last < 0.5 * first

    def test_lightning_run_logs_and_checkpoints(self, cache, tmp_path):
        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

        dm = DeepSDFDataModule(cache, val_split="train", n_points_per_item=256, shapes_per_batch=2, n_val_shapes=1,
                               val_points=512)
        module = make_module(n_shapes=None, **FAST_VAL)
        logger = L.pytorch.loggers.TensorBoardLogger(tmp_path, name="tb", version="")
        trainer = L.Trainer(max_epochs=1, logger=logger, default_root_dir=tmp_path, num_sanity_val_steps=0,
                            enable_progress_bar=False, enable_model_summary=False, precision="bf16-mixed")
        trainer.fit(module, datamodule=dm)
        assert module.codes.num_embeddings == 2  # built from the data module
        m = trainer.callback_metrics
        assert float(m["train/loss"]) > 0 and "val/chamfer_l1" in m and "val/sdf_l1" in m
        acc = EventAccumulator(str(tmp_path / "tb"), size_guidance={"images": 0, "tensors": 0}).Reload()
        assert "val/sdf_slice_fit_vs_true" in acc.Tags()["images"]
        ckpt = next((tmp_path / "tb" / "checkpoints").glob("*.ckpt"))
        net = load_weights(ckpt, "deepsdf")
        x, z = torch.rand(3, 5, 3), torch.randn(3, 64)
        torch.testing.assert_close(net(x, z), module.net(x, z))
        # resume: the latent table is rebuilt at setup and restored from the checkpoint
        saved = torch.load(ckpt, weights_only=True)["state_dict"]["codes.weight"]
        resumed = make_module(n_shapes=None, **FAST_VAL)
        seen = {}

        class Peek(L.Callback):
            def on_train_start(self, trainer, pl_module):
                seen["codes"] = pl_module.codes.weight.detach().clone()
                seen["step"] = trainer.global_step

        trainer = L.Trainer(max_epochs=2, logger=False, default_root_dir=tmp_path, num_sanity_val_steps=0,
                            enable_progress_bar=False, enable_model_summary=False, callbacks=[Peek()])
        trainer.fit(resumed, datamodule=dm, ckpt_path=ckpt)
        torch.testing.assert_close(seen["codes"], saved)
        assert seen["step"] == 1 and trainer.global_step == 2

    def test_latent_table_smaller_than_cache_is_an_error(self, cache):
        dm = DeepSDFDataModule(cache, val_split=None)
        module = make_module(n_shapes=1)
        trainer = L.Trainer(fast_dev_run=True, logger=False, enable_progress_bar=False, enable_model_summary=False)
        with pytest.raises(ValueError, match="n_shapes"):
            trainer.fit(module, datamodule=dm)

    def test_missing_cache_is_a_clear_error(self, tmp_path):
        dm = DeepSDFDataModule(tmp_path, "train", "val")
        with pytest.raises(DataError, match="prepare task=deepsdf"):
            dm.setup("fit")

    def test_train_py_fast_dev_run(self, cache, tmp_path):
        from hydra import compose, initialize_config_dir

        sys.path.insert(0, str(ROOT))
        import train

        with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
            cfg = compose("train", overrides=[
                "task=deepsdf", f"cache_root={cache}", "data.val_split=train", "data.shapes_per_batch=2",
                "data.cache_shapes=null", "data.val_cache_shapes=null",  # the tiny cache as it is
                "data.n_points_per_item=256", "data.n_val_shapes=1", f"run_dir={tmp_path}", "task_name=deepsdf",
                "trainer.fast_dev_run=true", "model.net.hidden=32",
                *[f"model.{k}={v}" for k, v in FAST_VAL.items()],
            ])
        metrics = train.train(cfg)
        assert metrics["train/loss"] > 0 and "val/chamfer_l1" in metrics

    def test_ship_experiment_composes(self):
        from hydra import compose, initialize_config_dir
        from hydra.utils import instantiate

        with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
            cfg = compose("train", overrides=["experiment=deepsdf_ship", "run_dir=/tmp/unused", "task_name=deepsdf"])
        assert cfg.model._target_ == "objmap.training.deepsdf.DeepSDFModule"
        module = instantiate(cfg.model)
        assert module.net.config["latent_dim"] == 64 and module.net.config["n_layers"] == 8


class _OracleChairs(torch.nn.Module):
    """Returns the exact SDF of one chair whatever the code (a perfect prior): evaluation must then report a
    Chamfer-L1 at the marching-cubes floor."""

    latent_dim = 64

    def __init__(self, seed: int):
        super().__init__()
        from objmap.world.shapes.chairs import make_chair

        self.chair = make_chair(seed)
        self.dummy = torch.nn.Parameter(torch.zeros(()))

    def forward(self, points, z):
        sdf = self.chair.sdf(points.reshape(-1, 3).double()).float().reshape(points.shape[:-1])
        return sdf + 0.0 * z.sum(-1, keepdim=True) + 0.0 * self.dummy


class TestEvaluate:
    def test_oracle_prior_is_at_the_meshing_floor(self, cache):
        from objmap.data.training_sets import SdfSamplesDataset
        from objmap.eval.deepsdf import evaluate_deepsdf

        seed = int(SdfSamplesDataset(cache, "train", 10).files[0]["shape_seed"])
        res = evaluate_deepsdf(_OracleChairs(seed), cache, split="train", limit=1, n_iters=2, samples_per_shape=256,
                               points_per_iter=64, partial_points_per_iter=64, resolution=49,
                               chamfer_points=20_000, bf16=False, per_shape=True)
        json.dumps(res)  # plain floats
        voxel = 1.1 / 48
        assert res["n_shapes"] == 1 and res["per_shape"][0]["shape_seed"] == seed
        assert res["full"]["chamfer_l1"]["mean"] < 0.3 * voxel
        assert res["partial"]["chamfer_l1"]["mean"] < 0.3 * voxel
