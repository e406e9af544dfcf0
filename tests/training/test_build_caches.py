"""The data modules build their missing caches in ``prepare_data`` (objmap.training.caches, with
objmap.data.prepare.ensure_cache, the CLI's code): a missing cache is built and then read, ``build_missing=false``
names the prepare command instead, a partial cache is completed (its shapes kept), a cache of other settings is
refused naming the setting (regenerated only with ``overwrite_cache``), extra caches are built with their own
settings, every cache the shipped configs name is covered, and ``train.py task=deepsdf`` builds and trains."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from objmap.data.frame import DataError
from objmap.data.prepare import config_hash, make_config, prepare, task_dir
from objmap.training.deepsdf import DeepSDFDataModule
from objmap.training.nocs import NocsDataModule

ROOT = Path(__file__).resolve().parents[2]
SDF_TINY = dict(n_points=2000, mesh_voxel=1 / 64)  # as the deepsdf training tests' cache
NOCS_TINY = dict(samples_per_shape=2, width=64, height=48, n_points=256, min_points=32, mesh_voxel=1 / 64)


def sdf_module(root: Path, **kw) -> DeepSDFDataModule:
    args = dict(val_split=None, n_points_per_item=256, shapes_per_batch=2, cache_shapes=2, cache_settings=SDF_TINY)
    return DeepSDFDataModule(root, **{**args, **kw})


def manifest(root: Path, task: str, split: str) -> dict:
    return json.loads((task_dir(root, task, split) / "manifest.json").read_text())


def stamp(path: Path) -> tuple[int, bytes]:
    return path.stat().st_mtime_ns, path.read_bytes()


def test_missing_cache_is_built_then_read(tmp_path, caplog):
    dm = sdf_module(tmp_path, val_split="val", val_cache_shapes=1, n_val_shapes=1, val_points=512)
    with caplog.at_level(logging.INFO, logger="objmap.data.prepare"):
        dm.prepare_data()
    assert "deepsdf/train cache" in caplog.text and "generating 2 of 2 shapes" in caplog.text
    assert "generating 1 of 1 shapes" in caplog.text and "s a shape (for the default settings" in caplog.text
    train, val = manifest(tmp_path, "deepsdf", "train"), manifest(tmp_path, "deepsdf", "val")
    assert train["counts"]["shapes"] == 2 and val["counts"]["shapes"] == 1
    assert train["config_hash"] == config_hash(make_config("deepsdf", **SDF_TINY))
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    assert batch["points"].shape == (2, 256, 3) and dm.n_shapes == 2 and len(dm.val_set) == 1
    # a cache with more shapes than asked: left alone, its first shapes read
    first = task_dir(tmp_path, "deepsdf", "train") / "shape_00000.npz"
    before = stamp(first)
    one = sdf_module(tmp_path, cache_shapes=1)
    one.prepare_data()
    one.setup("fit")
    assert len(one.train_set) == 1 and one.n_shapes == 1 and stamp(first) == before
    assert manifest(tmp_path, "deepsdf", "train")["counts"]["shapes"] == 2


def test_build_missing_false_names_the_prepare_command(tmp_path):
    dm = sdf_module(tmp_path, build_missing=False)
    with pytest.raises(
        DataError, match=r"no cache .*build_missing=false.*prepare task=deepsdf .*limit=2 .*n_points=2000"
    ):
        dm.prepare_data()
    assert not (tmp_path / "deepsdf").exists()
    with pytest.raises(DataError, match="prepare task=deepsdf"):
        dm.setup("fit")
    # a short cache is refused the same way, untouched
    prepare(make_config("deepsdf", limit=1, **SDF_TINY), tmp_path)
    with pytest.raises(DataError, match=r"1 of the 2 shapes asked for are missing.*build_missing=false.*limit=2"):
        dm.prepare_data()
    assert manifest(tmp_path, "deepsdf", "train")["counts"]["shapes"] == 1
    with pytest.raises(DataError, match=r"1 shapes, 2 asked for; extend the cache with `.*limit=2"):
        dm.setup("fit")


def test_val_root_builds_and_reads_validation_from_another_root(tmp_path):
    # validation shapes from a second root with their own settings (the procedural chairs beside a cache of
    # real models): built there, read from there; training reads its own root
    train_root, val_root = tmp_path / "mix", tmp_path / "procedural"
    dm = sdf_module(
        train_root,
        val_split="val",
        val_cache_shapes=1,
        n_val_shapes=1,
        val_points=512,
        val_root=val_root,
        val_cache_settings={**SDF_TINY, "seed": 5},
    )
    dm.prepare_data()
    assert not (train_root / "deepsdf" / "val").exists()
    val = manifest(val_root, "deepsdf", "val")
    assert val["config_hash"] == config_hash(make_config("deepsdf", **SDF_TINY, seed=5))
    assert manifest(train_root, "deepsdf", "train")["counts"]["shapes"] == 2
    dm.setup("fit")
    assert len(dm.val_set) == 1 and dm.n_shapes == 2


@pytest.mark.parametrize("state", ["complete", "interrupted"])
def test_partial_cache_is_completed_not_rebuilt(tmp_path, state):
    prepare(make_config("deepsdf", limit=1, **SDF_TINY), tmp_path)
    directory = task_dir(tmp_path, "deepsdf", "train")
    if state == "interrupted":  # a build stopped after its first shape: no manifest yet
        (directory / "manifest.json").unlink()
    before = stamp(directory / "shape_00000.npz")
    dm = sdf_module(tmp_path)
    dm.prepare_data()
    assert stamp(directory / "shape_00000.npz") == before
    m = manifest(tmp_path, "deepsdf", "train")
    assert [f["file"] for f in m["files"]] == ["shape_00000.npz", "shape_00001.npz"]
    dm.setup("fit")
    assert len(dm.train_set) == 2


def test_other_settings_are_refused_naming_the_setting(tmp_path):
    prepare(make_config("deepsdf", limit=2, **SDF_TINY), tmp_path)
    directory = task_dir(tmp_path, "deepsdf", "train")
    before = stamp(directory / "shape_00000.npz")
    dm = sdf_module(tmp_path, cache_settings={**SDF_TINY, "n_points": 3000})
    with pytest.raises(DataError, match=r"other settings \(n_points: cache 2000 vs asked 3000\).*overwrite_cache=true"):
        dm.prepare_data()
    with pytest.raises(DataError, match=r"stale cache.*n_points: cache 2000 vs asked 3000"):
        dm.setup("fit")
    assert stamp(directory / "shape_00000.npz") == before
    # without a manifest the shape files still tell: refused, not regenerated
    (directory / "manifest.json").rename(directory / "manifest.json.bak")
    with pytest.raises(DataError, match=r"2 shape files made with other settings.*overwrite_cache=true"):
        dm.prepare_data()
    assert stamp(directory / "shape_00000.npz") == before
    # asked for explicitly: regenerated with the new settings
    sdf_module(tmp_path, cache_settings={**SDF_TINY, "n_points": 3000}, overwrite_cache=True).prepare_data()
    assert manifest(tmp_path, "deepsdf", "train")["config"]["n_points"] == 3000
    dm.setup("fit")
    assert len(dm.train_set) == 2


def test_extra_caches_are_built_with_their_settings(tmp_path):
    clean = {"root": str(tmp_path / "clean"), "cache_shapes": 1, "cache_settings": {"outlier_fraction": 0.0, "seed": 1}}
    dm = NocsDataModule(
        tmp_path,
        "train",
        "train",
        batch_size=2,
        cache_shapes=1,
        val_cache_shapes=1,
        cache_settings=NOCS_TINY,
        extra_train_roots=[clean],
    )
    dm.prepare_data()
    cfg = manifest(tmp_path / "clean", "nocs", "train")["config"]
    assert cfg["outlier_fraction"] == 0.0 and cfg["seed"] == 1 and cfg["n_points"] == 256  # the main settings too
    dm.setup("fit")
    assert len(dm.train_set) == 2 + 2 and len(dm.val_set) == 2
    assert not any(bool(dm.train_set[i]["is_outlier"].any()) for i in (2, 3))
    # the model card of an export lists both caches (extra_train_roots given as a mapping)
    from objmap.training.export import _caches

    run_cfg = {
        "data": {"root": str(tmp_path), "train_split": "train", "val_split": "train", "extra_train_roots": [clean]}
    }
    assert sorted(c["root"] for c in _caches(run_cfg, "nocs")) == sorted([str(tmp_path), clean["root"]])
    # a val_root that is the root itself (experiment=completion_clean64) lists its cache once
    run_cfg["data"]["val_root"] = str(tmp_path)
    assert sorted(c["root"] for c in _caches(run_cfg, "nocs")) == sorted([str(tmp_path), clean["root"]])
    # a bare path is a cache used as it is: when missing, refused with the command and how to have it built
    bare = NocsDataModule(
        tmp_path,
        "train",
        "train",
        cache_shapes=1,
        cache_settings=NOCS_TINY,
        extra_train_roots=[str(tmp_path / "missing")],
    )
    with pytest.raises(
        DataError, match=r"prepare task=nocs .*extra_train_roots\[0\]: a cache used as it is, never built"
    ):
        bare.prepare_data()


def _compose(overrides: list[str]):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose("train", overrides=[*overrides, "run_dir=/tmp/unused", "task_name=x"])


SHIPPED = {
    "task=deepsdf": "deepsdf",
    "task=nocs": "nocs",
    "task=completion": "completion",
    "task=conet": "completion",
    "experiment=deepsdf_ship": "deepsdf",
    "experiment=nocs_ship": "nocs",
    "experiment=completion_ship": "completion",
    "experiment=conet_ship": "completion",
}


@pytest.mark.parametrize("override", sorted(SHIPPED))
def test_every_cache_of_the_shipped_configs_is_built(override):
    """Every cache a task or ship experiment reads has a number of shapes (so prepare_data builds it), with the
    README's limits and settings; and build_missing=false reaches the data module."""
    cfg = _compose([override, "cache_root=/tmp/objmap_cache_root"])
    dm = instantiate(cfg.data)
    specs = {(Path(s.root).name, s.split): s for s in dm.cache_specs()}
    task = SHIPPED[override]
    main = 400 if task == "completion" else 300
    assert specs[("objmap_cache_root", "train")].shapes == main and specs[("objmap_cache_root", "val")].shapes == 20
    assert all(s.shapes is not None and s.task == task for s in specs.values())
    if override == "experiment=nocs_ship":
        assert specs[("nocs_clean", "train")].shapes == 150
        assert specs[("nocs_clean", "train")].settings == {"outlier_fraction": 0.0, "seed": 1}
    if override in ("experiment=completion_ship", "experiment=conet_ship"):
        assert specs[("few_views", "train")].shapes == 400
        assert specs[("few_views", "train")].config().views == "1,1,2,3"
    assert len(specs) == (3 if override.startswith("experiment=") and task != "deepsdf" else 2)
    off = instantiate(_compose([override, "data.build_missing=false"]).data)
    assert off.build_missing is False and dm.build_missing is True


def _train_py(tmp_path: Path, *extra: str) -> str:
    """Run ``train.py task=deepsdf`` on a fresh cache root with tiny settings; returns its output."""
    args = [
        "task=deepsdf",
        f"data.root={tmp_path / 'cache'}",
        "+data.cache_settings.n_points=2000",
        "+data.cache_settings.mesh_voxel=0.015625",
        "data.val_cache_shapes=1",
        "data.n_points_per_item=256",
        "data.n_val_shapes=1",
        "data.val_points=512",
        "model.net.hidden=32",
        "model.val_fit_iters=10",
        "model.val_fit_points=256",
        "model.val_mesh_resolution=17",
        "model.val_chamfer_points=2000",
        f"hydra.run.dir={tmp_path / 'run'}",
        *extra,
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    r = subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *args],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        timeout=300,
    )
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-3000:]
    return out


def test_train_py_builds_the_cache_and_trains(tmp_path):
    out = _train_py(tmp_path, "trainer.fast_dev_run=true", "data.cache_shapes=2", "data.shapes_per_batch=2")
    assert "generating 2 of 2 shapes" in out and "deepsdf/train" in out  # the log line and the bar
    assert manifest(tmp_path / "cache", "deepsdf", "train")["counts"]["shapes"] == 2
    assert manifest(tmp_path / "cache", "deepsdf", "val")["counts"]["shapes"] == 1
    assert "final metrics" in out and "train/loss" in out


def test_ddp_rank_zero_builds_and_every_rank_reads(tmp_path):
    """Under DDP (two CPU processes) the cache is built once, by rank 0 in prepare_data, and rank 1's setup reads
    it after the barrier: 4 shapes shared by 2 ranks at one shape a batch make 2 steps a rank."""
    out = _train_py(
        tmp_path,
        "trainer.strategy=ddp",
        "trainer.devices=2",
        "trainer.accelerator=cpu",
        "trainer.precision=32",
        "trainer.max_epochs=1",
        "trainer.enable_progress_bar=false",
        "data.cache_shapes=4",
        "data.shapes_per_batch=1",
        f"run_dir={tmp_path / 'run'}",
    )
    assert "GLOBAL_RANK: 1, MEMBER: 2/2" in out
    assert out.count("generating 4 of 4 shapes") == 1 and out.count("final metrics") == 2
    ckpt = torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=True)
    assert ckpt["global_step"] == 2 and ckpt["state_dict"]["codes.weight"].shape[0] == 4
