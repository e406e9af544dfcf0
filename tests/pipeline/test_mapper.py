"""The mapper end to end on a short synthetic sequence with the shipped networks, and its bad-input behaviour."""

from __future__ import annotations

import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from objmap.data.frame import DataError
from objmap.data.sequence import demo_preset, write_sequence
from objmap.data.tum import read_tum_trajectory
from objmap.networks.io import default_weights

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.skipif(
    not all(default_weights(n).is_file() for n in ("nocs", "deepsdf", "completion")),
    reason="shipped weights not present (objmap/weights/*.pt)",
)
FRAMES = 5


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    cfg = demo_preset()
    cfg.frames = FRAMES
    out = tmp_path_factory.mktemp("seq") / "demo5"
    write_sequence(cfg, out)
    return out


def _cfg(root, overrides=()):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose("infer", overrides=[f"data.root={root}", "output.flush_every=2", *overrides])


@pytest.fixture(scope="module")
def mapped(sequence, tmp_path_factory):
    sys.path.insert(0, str(ROOT))
    import infer

    out = tmp_path_factory.mktemp("run")
    metrics = infer.run(_cfg(sequence), out)
    return out, metrics


def test_outputs_are_written(mapped):
    out, metrics = mapped
    t, T = read_tum_trajectory(out / "camera.txt")
    assert len(t) == FRAMES and np.isfinite(T).all()
    objects = sorted((out / "objects").iterdir())
    assert objects, "no object was mapped"
    for d in objects:
        meta = json.loads((d / "meta.json").read_text())
        assert meta["class"] == "chair"
        assert (d / "trajectory.txt").is_file()
        assert (d / "mesh_completed.ply").is_file() or "reason" in json.dumps(meta)
    written = json.loads((out / "metrics.json").read_text())
    assert written["camera"]["ATE"] == pytest.approx(metrics["camera"]["ATE"])
    timing = json.loads((out / "timing.json").read_text())
    assert "camera_tracking" in json.dumps(timing)
    assert (out / "summary.png").stat().st_size > 10_000


def test_camera_is_tracked_and_chairs_are_mapped_once(mapped):
    _, metrics = mapped
    assert metrics["camera"]["ATE"] < 0.02
    # never more objects than chairs in the scene; the person is never an object
    assert metrics["n_mapped"] <= metrics["n_gt"]
    for e in metrics["objects"].values():
        assert e["duplicates"] == 0


def test_folder_without_depth_is_named(sequence, tmp_path):
    broken = tmp_path / "nodepth"
    shutil.copytree(sequence, broken)
    shutil.rmtree(broken / "depth")
    (broken / "depth.txt").unlink()
    sys.path.insert(0, str(ROOT))
    import infer

    with pytest.raises(DataError, match="depth"):
        infer.run(_cfg(broken), tmp_path / "out")


def test_nan_depth_and_empty_frames_do_not_crash(sequence):
    from objmap.data.tum import TUMSequence
    from objmap.pipeline.mapper import ObjectMapper
    from objmap.pipeline.run import mapper_config
    from objmap.segmentation.gt import GTSegmenter

    cfg = _cfg(sequence)
    mapper = ObjectMapper(mapper_config(cfg.mapper), GTSegmenter())
    seq = TUMSequence(sequence)
    f0 = seq[0]
    mapper.step(f0)
    n = len(mapper.objects)
    nan = f0._replace(index=1, timestamp=f0.timestamp + 0.03, depth=torch.full_like(f0.depth, float("nan")))
    r = mapper.step(nan)
    assert torch.isfinite(r.T_world_camera).all()
    empty = f0._replace(index=2, timestamp=f0.timestamp + 0.06, masks=torch.zeros_like(f0.masks))
    r = mapper.step(empty)
    assert r.detections == 0 and torch.isfinite(r.T_world_camera).all()
    assert len(mapper.objects) == n  # nothing new from frames without usable measurements


def test_interrupt_leaves_valid_outputs(sequence, tmp_path, monkeypatch):
    from objmap.segmentation.gt import GTSegmenter

    calls = {"n": 0}
    original = GTSegmenter.__call__

    def interrupted(self, frame):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return original(self, frame)

    monkeypatch.setattr(GTSegmenter, "__call__", interrupted)
    sys.path.insert(0, str(ROOT))
    import infer

    with pytest.raises(KeyboardInterrupt):
        infer.run(_cfg(sequence), tmp_path)
    t, T = read_tum_trajectory(tmp_path / "camera.txt")
    assert len(t) == 2 and np.isfinite(T).all() and not math.isnan(float(t[-1]))
