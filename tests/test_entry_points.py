"""Every Hydra config composes and instantiates; train.py and infer.py run end to end on tiny settings."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

ROOT = Path(__file__).resolve().parents[1]
CONF = str(ROOT / "conf")
DEMO = ROOT / "examples" / "analytic_demo"
sys.path.insert(0, str(ROOT))

import train  # noqa: E402


def compose_train(overrides):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("train", overrides=overrides)


def compose_infer(overrides):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("infer", overrides=overrides)


def compose_demo(overrides):
    with initialize_config_dir(config_dir=str(DEMO / "conf"), version_base="1.3"):
        return compose("analytic_demo", overrides=overrides)


TASKS = sorted(p.stem for p in (ROOT / "conf" / "task").glob("*.yaml"))
EXPERIMENTS = sorted(p.stem for p in (ROOT / "conf" / "experiment").glob("*.yaml"))


class TestConfigs:
    @pytest.mark.parametrize("task", TASKS)
    def test_train_task_composes_and_instantiates(self, task, tmp_path):
        cfg = compose_train([f"task={task}", f"run_dir={tmp_path}", f"task_name={task}"])
        model = instantiate(cfg.model)
        assert sum(p.numel() for p in model.parameters()) > 0
        assert instantiate(cfg.data) is not None
        assert train.build_trainer(cfg.trainer, logger=False).max_epochs == cfg.trainer.max_epochs

    @pytest.mark.parametrize("experiment", EXPERIMENTS)
    def test_experiments_compose(self, experiment, tmp_path):
        cfg = compose_train([f"experiment={experiment}", f"run_dir={tmp_path}", "task_name=x"])
        assert cfg.model is not None and cfg.data is not None

    @pytest.mark.parametrize("volume", ["tsdf64", "tsdf128"])
    def test_analytic_demo_composes(self, volume):
        cfg = compose_demo([f"volume={volume}"])
        vol = instantiate(cfg.volume)
        assert vol.resolution == int(volume[4:])
        assert instantiate(cfg.scene).sdf is not None

    def test_every_mapper_setting_is_in_infer_yaml(self):
        """Every field of the mapper's dataclasses is in conf/infer.yaml (so `key=value` overrides it on the
        command line), with the dataclass's value: infer.yaml's own values (no profile, `~profile`) and those of
        `profile=proc32` are the dataclasses' defaults; the default profile changes only what it says."""
        from dataclasses import MISSING, fields

        from objmap.pipeline.mapper import MapperConfig
        from objmap.pipeline.run import mapper_config
        from objmap.tracking.objects import ObjectEstimatorConfig

        cfg = compose_infer(["~profile"])
        for cls, node in ((MapperConfig, cfg.mapper), (ObjectEstimatorConfig, cfg.mapper.estimator)):
            missing = [f.name for f in fields(cls) if f.name not in node]
            assert not missing, f"conf/infer.yaml: {cls.__name__} settings not listed: {missing}"
        built = mapper_config(cfg.mapper)
        for f in fields(ObjectEstimatorConfig):
            if f.default is not MISSING:
                assert getattr(built.estimator, f.name) == f.default, f.name
        for f in fields(MapperConfig):
            if f.default is not MISSING:
                assert getattr(built, f.name) == f.default, f.name
        proc32 = mapper_config(compose_infer(["profile=proc32"]).mapper)
        assert proc32 == built, "profile=proc32 must be infer.yaml's own values"
        assert mapper_config(compose_infer([]).mapper).volume_resolution == 64  # the default profile, e2e64_replay
        over = compose_infer(["mapper.estimator.n_samples=8", "mapper.volume_resolution=32"])
        assert mapper_config(over.mapper).estimator.n_samples == 8

    def test_unknown_task_is_a_clear_error(self, tmp_path):
        with pytest.raises(Exception, match=r"(?s)task.*render_fit"):
            compose_train(["task=nope", f"run_dir={tmp_path}"])


class TestTrainerSettings:
    """``trainer.*`` values of the wrong kind end in one line naming the setting (Lightning would raise a
    traceback, or take ``max_epochs=zero`` and fail an assertion when fitting); the values it takes pass."""

    @pytest.mark.parametrize(
        "override",
        [
            "trainer.max_epochs=zero",
            "trainer.max_epochs=1.5",
            "trainer.max_epochs=-5",
            "trainer.max_steps=x",
            "trainer.max_steps=true",
            "trainer.num_nodes=0",
            "trainer.log_every_n_steps=0",
            "trainer.check_val_every_n_epoch=0",
            "trainer.limit_train_batches=-1",
            "trainer.limit_val_batches=1.5",
            "trainer.gradient_clip_val=a",
            "trainer.max_time=40min",
            "trainer.devices=two",
            "trainer.devices=0",
        ],
    )
    def test_bad_value_names_the_setting(self, override, tmp_path):
        cfg = compose_train(["task=render_fit", f"run_dir={tmp_path}", "task_name=x", override])
        key = override.split("=")[0].split(".")[1]
        with pytest.raises(ValueError, match=rf"^trainer\.{key}: expected .*, got "):
            train.check_trainer(cfg.trainer)
        with pytest.raises(ValueError, match=rf"^trainer\.{key}: "):  # train() says it before building the data
            train.train(cfg)

    @pytest.mark.parametrize(
        "overrides",
        [
            ["trainer.max_epochs=null", "trainer.check_val_every_n_epoch=null"],
            ["trainer.max_epochs=-1", "trainer.max_steps=5"],
            ["trainer.limit_train_batches=0.5", "trainer.limit_val_batches=0", "trainer.gradient_clip_val=1"],
            ["trainer.max_time=00:00:40:00", "trainer.devices=1"],
            ["trainer.devices=auto"],
        ],
    )
    def test_values_lightning_takes_pass(self, overrides, tmp_path):
        cfg = compose_train(["task=render_fit", f"run_dir={tmp_path}", "task_name=x", *overrides])
        trainer = train.build_trainer(cfg.trainer, logger=False)
        assert (trainer.max_epochs, trainer.max_steps) == (cfg.trainer.max_epochs, cfg.trainer.max_steps)


class TestTrain:
    def test_fast_dev_run(self, tmp_path):
        cfg = compose_train(
            [
                "task=render_fit",
                f"run_dir={tmp_path}",
                "task_name=render_fit",
                "trainer.fast_dev_run=true",
                "data.rays_per_batch=64",
                "data.orbit.n_views=2",
                "model.n_samples=16",
            ]
        )
        metrics = train.train(cfg)
        assert metrics["train/loss"] > 0

    def test_render_fit_learns_and_resumes(self, tmp_path):
        """A few dozen steps through the renderer must reduce the rendering loss; a checkpoint resumes."""
        common = [
            "task=render_fit",
            "task_name=render_fit",
            "data.rays_per_batch=256",
            "data.orbit.n_views=6",
            "data.val_batches=2",
            "model.n_samples=24",
            "model.net.hidden=64",
            "model.mesh_resolution=32",
            "trainer.check_val_every_n_epoch=1",
            "trainer.enable_progress_bar=false",
        ]
        first = train.train(
            compose_train(common + [f"run_dir={tmp_path}/a", "trainer.max_epochs=1", "data.train_batches=2"])
        )
        trained = train.train(
            compose_train(common + [f"run_dir={tmp_path}/b", "trainer.max_epochs=2", "data.train_batches=30"])
        )
        assert trained["val/render"] < 0.7 * first["val/render"]
        assert trained["val/chamfer_l1"] < first["val/chamfer_l1"]
        ckpt = tmp_path / "b" / "checkpoints" / "last.ckpt"
        assert ckpt.is_file()
        resumed = train.train(
            compose_train(
                common + [f"run_dir={tmp_path}/c", "trainer.max_epochs=3", "data.train_batches=30", f"ckpt_path={ckpt}"]
            )
        )
        assert resumed["val/render"] < 1.5 * trained["val/render"]
        assert (tmp_path / "b" / "tensorboard").is_dir()


class TestAnalyticDemo:
    def test_demo_writes_outputs_and_measures_the_mesh(self, tmp_path):
        """``python examples/analytic_demo/run.py`` as a user runs it (its config beside it), on a coarse volume."""
        import subprocess

        args = ["volume=tsdf64", "orbit.n_views=6", f"hydra.run.dir={tmp_path}"]
        r = subprocess.run(
            [sys.executable, str(DEMO / "run.py"), *args], capture_output=True, text=True, cwd=tmp_path, timeout=300
        )
        assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]
        for name in ("mesh_tsdf.ply", "mesh_reference.ply", "metrics.json", "timing.json"):
            assert (tmp_path / name).is_file(), name
        metrics = json.loads((tmp_path / "metrics.json").read_text())
        assert metrics["n_views"] == 6
        # Known cameras and exact depth: the fused mesh is within about a voxel of the exact surface.
        assert metrics["chamfer_l1"] < metrics["voxel_size"]

    def test_a_bad_setting_is_one_line(self, tmp_path):
        import subprocess

        r = subprocess.run(
            [sys.executable, str(DEMO / "run.py"), "volume=tsdf32", f"hydra.run.dir={tmp_path}"],
            capture_output=True,
            text=True,
            cwd=tmp_path,
        )
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert r.stderr.startswith("examples/analytic_demo/run.py: error:") and "tsdf64" in r.stderr, r.stderr


class TestCommandLine:
    def test_unknown_task_lists_the_tasks(self):
        import subprocess

        r = subprocess.run(
            [sys.executable, str(ROOT / "train.py"), "task=nope"], capture_output=True, text=True, cwd=ROOT
        )
        assert r.returncode != 0
        assert "unknown task 'nope'" in r.stderr and "render_fit" in r.stderr

    def test_missing_checkpoint_is_named(self, tmp_path):
        cfg = compose_train(
            ["task=render_fit", f"run_dir={tmp_path}", "task_name=render_fit", f"ckpt_path={tmp_path}/none.ckpt"]
        )
        with pytest.raises(FileNotFoundError, match="ckpt_path: no checkpoint at .*none.ckpt"):
            train.train(cfg)

    def test_ddp_on_cpu_with_two_processes(self, tmp_path):
        """``trainer.strategy=ddp trainer.devices=2`` on CPU: two ranks, the batches split between them."""
        import subprocess

        args = [
            "task=render_fit",
            "trainer.strategy=ddp",
            "trainer.devices=2",
            "trainer.accelerator=cpu",
            "trainer.max_epochs=1",
            "data.train_batches=4",
            "data.val_batches=1",
            "data.rays_per_batch=64",
            "data.orbit.n_views=2",
            "model.n_samples=16",
            "model.mesh_resolution=16",
            "trainer.check_val_every_n_epoch=1",
            "trainer.enable_progress_bar=false",
            f"run_dir={tmp_path}",
            f"hydra.run.dir={tmp_path}",
        ]
        env = {**__import__("os").environ, "OMP_NUM_THREADS": "1"}
        r = subprocess.run(
            [sys.executable, str(ROOT / "train.py"), *args],
            capture_output=True,
            text=True,
            cwd=ROOT,
            env=env,
            timeout=600,
        )
        out = r.stdout + r.stderr
        assert r.returncode == 0, out[-3000:]
        assert "GLOBAL_RANK: 0, MEMBER: 1/2" in out and "GLOBAL_RANK: 1, MEMBER: 2/2" in out
        # 4 batches shared by 2 ranks: each rank takes 2 optimiser steps (one process alone would take 4).
        assert (tmp_path / "checkpoints" / "epoch=0-step=2.ckpt").is_file()


def test_an_experiment_wins_over_train_yaml():
    """An experiment's top-level settings override train.yaml's defaults (``experiment`` comes after
    ``_self_``): the real-chair fine-tunes start from the shipped weights; the command line wins over both."""
    assert compose_train(["task=render_fit"]).init_weights is None
    assert compose_train(["experiment=completion_real"]).init_weights == "shipped"
    assert compose_train(["experiment=conet_real"]).init_weights == "shipped"
    assert compose_train(["experiment=completion_real", "init_weights=null"]).init_weights is None
