"""task=pipeline: its snippets against the analytic chair, gradients through the stages, train.py (one process and
two DDP ranks on CPU), export of both trained networks."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from objmap.data.prepare import make_config, prepare
from objmap.data.training_sets import PipelineDataset
from objmap.geometry.camera import backproject_depth
from objmap.networks.io import load_weights
from objmap.world.shapes.chairs import make_chair

ROOT = Path(__file__).resolve().parents[2]
TINY = {"width": 80, "height": 60, "frames": 2, "samples_per_shape": 1, "n_query": 512}


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("pipeline")
    prepare(make_config("pipeline", split="train", limit=2, **TINY), root)
    prepare(make_config("pipeline", split="val", limit=1, **TINY), root)
    return root


def overrides(cache: Path, run_dir: Path) -> list[str]:
    tiny = [f"+data.cache_settings.{k}={v}" for k, v in TINY.items()]
    return [
        "task=pipeline", f"cache_root={cache}", f"run_dir={run_dir}", "task_name=pipeline", "data.cache_shapes=2",
        "data.val_cache_shapes=1", "data.batch_size=1", "data.n_points=256", "model.render_rays=16",
        "model.estimator.coarse_iters=1", "trainer.enable_progress_bar=false", *tiny,
    ]  # fmt: skip


def test_snippet_poses_put_the_mask_on_the_chair(cache):
    """The cached camera-to-canonical Sim(3) of every frame maps the chair's back-projected pixels onto the
    analytic chair's surface (its SDF), and the query labels are the chair's occupancy."""
    ds = PipelineDataset(cache, "train", None)
    item = ds[0]
    chair = make_chair(int(item["shape_seed"]))
    for k in range(int(item["n_frames"])):
        pts, valid = backproject_depth(item["depth"][k].double(), item["K"])
        x = pts[item["mask"][k] & valid]
        assert len(x) > 50
        P = item["cam_to_vol"][k]
        v = x @ P[:3, :3].T + P[:3, 3]
        assert float(chair.sdf(v).abs().median()) < 0.01  # depth noise only (canonical units)
    occ = chair.occupancy(item["points"].double()).float()
    assert torch.equal(occ, item["occ"]) and 0.05 < float(occ.mean()) < 0.6


def test_gradients_reach_fn_through_fusion_and_umeyama(cache, tmp_path):
    """With only the occupancy loss (no F_n loss, no rendering), F_n still gets a gradient: through the fused
    volume and the estimated canonical frame; F0 gets none."""
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=overrides(cache, tmp_path) + ["model.lambda_nocs=0", "model.lambda_render=0"])
    model = instantiate(cfg.model)
    model.train()
    item = PipelineDataset(cache, "train", 256)[0]
    out = model.snippet(item)
    assert out is not None and out["frames"] == int(item["n_frames"])
    model._total(out).backward()
    g_nocs = sum(float(p.grad.abs().sum()) for p in model.nocs.parameters() if p.grad is not None)
    g_net = sum(float(p.grad.abs().sum()) for p in model.net.parameters() if p.grad is not None)
    assert g_nocs > 0 and g_net > 0
    assert all(p.grad is None for p in model.deepsdf.parameters())
    # the estimated pose is the coarse solve's: its rotation error is that of the solver, not of F_n alone
    assert np.isfinite(out["rot_coarse_deg"]) and out["rot_coarse_deg"] < 45


def test_train_py_fast_dev_run_checkpoints_and_exports_both_networks(cache, tmp_path):
    sys.path.insert(0, str(ROOT))
    import train
    from objmap.training.export import export_checkpoint

    run = tmp_path / "run"
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        extra = ["trainer.limit_train_batches=1", "trainer.max_epochs=1", "init_weights=shipped"]
        cfg = compose("train", overrides=overrides(cache, run) + extra)
    metrics = train.train(cfg)
    assert np.isfinite(metrics["train/loss"]) and 0 <= metrics["val/iou"] <= 1
    ckpt = run / "checkpoints" / "last.ckpt"
    f1 = load_weights(ckpt, "completion")
    fn = load_weights(ckpt, "nocs")
    shipped = load_weights(None, "nocs")
    moved = sum(float((a - b).abs().sum()) for a, b in zip(fn.state_dict().values(), shipped.state_dict().values()))
    assert moved > 0  # one step trained F_n
    # the checkpoint carries its run config: a copy out of the run folder exports with the same card
    copy = tmp_path / "copied" / "ckpts" / "last.ckpt"
    copy.parent.mkdir(parents=True)
    shutil.copy(ckpt, copy)
    out = export_checkpoint(copy, "nocs", tmp_path / "nocs.pt", command="python train.py task=pipeline")
    card = out.with_suffix(".md").read_text()
    assert "NocsNet" in card and "pipeline" in card and f"run_dir: {run}" in card
    assert sum(p.numel() for p in f1.parameters()) > 0


def test_ddp_on_cpu_with_two_processes(cache, tmp_path):
    """Two DDP ranks on CPU share the two training snippets: one optimiser step each."""
    args = overrides(cache, tmp_path) + [
        "trainer.strategy=ddp", "trainer.devices=2", "trainer.accelerator=cpu", "trainer.max_epochs=1",
        "trainer.check_val_every_n_epoch=1", f"hydra.run.dir={tmp_path}",
    ]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    r = subprocess.run([sys.executable, str(ROOT / "train.py"), *args], capture_output=True, text=True, cwd=ROOT,
                       env=env, timeout=900)  # fmt: skip
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-3000:]
    assert "GLOBAL_RANK: 1, MEMBER: 2/2" in out
    assert (tmp_path / "checkpoints" / "epoch=0-step=1.ckpt").is_file()


REPLAY_TINY = {"width": 64, "height": 48, "samples_per_shape": 1, "n_query": 500, "view_pool": 4, "max_views": 2,
               "cloud_points": 256}  # fmt: skip


@pytest.fixture(scope="module")
def replay_cache(tmp_path_factory) -> Path:
    """A tiny offline completion cache at F1's resolution (32^3), the replay items."""
    root = tmp_path_factory.mktemp("replay")
    prepare(make_config("completion", split="train", limit=2, **REPLAY_TINY), root)
    return root


def replay_overrides(replay_cache: Path, batch: int = 2) -> list[str]:
    settings = ",".join(f"{k}:{v}" for k, v in REPLAY_TINY.items())
    return [
        f"+data.replay={{root:'{replay_cache}',cache_shapes:2,cache_settings:{{{settings}}},n_points:128,"
        f"batch_size:{batch}}}"
    ]


def test_replay_items_come_beside_every_batch_of_snippets(cache, replay_cache, tmp_path):
    """With data.replay every training batch holds the snippets and a batch of offline items of the completion
    cache, as many batches as the snippets alone would give."""
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=overrides(cache, tmp_path) + replay_overrides(replay_cache, 3))
    dm = instantiate(cfg.data)
    dm.setup("fit")
    batches = [b for b, _, _ in dm.train_dataloader()]  # a CombinedLoader yields (batch, index, loader index)
    assert len(batches) == 2  # two snippets, batch 1
    for b in batches:
        assert set(b) == {"snippets", "replay"}
        assert len(b["snippets"]["n_frames"]) == 1
        assert b["replay"]["tsdf"].shape == (3, 32, 32, 32) and b["replay"]["points"].shape == (3, 128, 3)
    plain = instantiate(cfg.data, replay=None)
    plain.setup("fit")
    assert "n_frames" in next(iter(plain.train_dataloader()))


def test_replay_alone_trains_f1_and_is_logged(cache, replay_cache, tmp_path):
    """With every snippet loss weighted 0 and F_n frozen, the replay loss alone moves F1; its value is logged."""
    sys.path.insert(0, str(ROOT))
    import train

    run = tmp_path / "run"
    extra = ["trainer.limit_train_batches=1", "trainer.max_epochs=1", "init_weights=shipped", "model.lambda_occ=0",
             "model.lambda_render=0", "model.lambda_nocs=0", "model.train_nocs=false"]  # fmt: skip
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=overrides(cache, run) + replay_overrides(replay_cache) + extra)
    metrics = train.train(cfg)
    assert np.isfinite(metrics["train/replay"]) and metrics["train/replay"] > 0
    assert np.isclose(metrics["train/loss"], metrics["train/replay"], rtol=1e-5)
    f1 = load_weights(run / "checkpoints" / "last.ckpt", "completion")
    shipped = load_weights(None, "completion")
    moved = sum(float((a - b).abs().sum()) for a, b in zip(f1.state_dict().values(), shipped.state_dict().values()))
    assert moved > 0
    # the model card names the data the weights saw: the snippets and the replayed offline cache
    from objmap.training.export import export_checkpoint

    card = export_checkpoint(run / "checkpoints" / "last.ckpt", "completion", tmp_path / "f1.pt")
    text = card.with_suffix(".md").read_text()
    assert "`pipeline/train` cache" in text and "`completion/train` cache (replay" in text


def test_replay_of_another_resolution_is_refused(cache, replay_cache, tmp_path):
    """A replay cache whose volumes F1 cannot read (16^3 against 32^3) is one error naming data.replay."""
    sys.path.insert(0, str(ROOT))
    import train

    root16 = tmp_path / "replay16"
    prepare(make_config("completion", split="train", limit=1, **{**REPLAY_TINY, "resolution": 16}), root16)
    settings = ",".join(f"{k}:{v}" for k, v in {**REPLAY_TINY, "resolution": 16}.items())
    bad = [f"+data.replay={{root:'{root16}',cache_shapes:1,cache_settings:{{{settings}}},n_points:64,batch_size:1}}"]
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=overrides(cache, tmp_path / "run") + bad + ["trainer.max_epochs=1"])
    with pytest.raises(ValueError, match=r"data.replay: its volumes are 16\^3"):
        train.train(cfg)
