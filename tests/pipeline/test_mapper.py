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
from objmap.data.tum import read_tum_trajectory
from objmap.networks.io import default_weights
from objmap.viz.recording import rerun_available

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.skipif(
    not all(default_weights(n).is_file() for n in ("nocs", "deepsdf", "completion")),
    reason="shipped weights not present (objmap/weights/*.pt)",
)
FRAMES = 5  # as the sequence fixture of conftest.py
RERUN = rerun_available()
RERUN_CLI = Path(sys.executable).parent / "rerun"


def _cfg(root, overrides=()):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose("infer", overrides=[f"data.root={root}", "output.flush_every=2", *overrides])


@pytest.fixture(scope="module")
def mapped(sequence, tmp_path_factory):
    sys.path.insert(0, str(ROOT))
    import infer

    out = tmp_path_factory.mktemp("run")
    metrics = infer.run(_cfg(sequence, ["viz=rerun"] if RERUN else []), out)
    return out, metrics


def _rrd_rows(path: Path) -> dict[str, int]:
    """Rows per entity path of a .rrd file, read back by the rerun CLI (``rerun rrd print``)."""
    import re
    import subprocess

    verify = subprocess.run([str(RERUN_CLI), "rrd", "verify", str(path)], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr[-2000:]
    text = subprocess.run(
        [str(RERUN_CLI), "rrd", "print", str(path)], capture_output=True, text=True, check=True
    ).stdout
    rows: dict[str, int] = {}
    for n, entity in re.findall(r"with (\d+) rows .*? - (/\S+) - data columns", text):
        rows[entity] = rows.get(entity, 0) + int(n)
    return rows


@pytest.mark.skipif(not (RERUN and RERUN_CLI.is_file()), reason="rerun-sdk (the viz extra) not installed")
def test_rerun_recording_holds_frames_meshes_and_trajectories(mapped):
    out, _ = mapped
    rows = _rrd_rows(out / "map.rrd")
    for entity in (
        "/world/camera",
        "/world/camera/image",
        "/world/camera/image/rgb",
        "/world/camera/image/depth",
        "/world/camera/image/detections",
    ):
        assert rows.get(entity) == FRAMES, (entity, rows)
    assert rows.get("/world/trajectories/camera", 0) >= 1
    ids = [d.name for d in (out / "objects").iterdir()]
    for oid in ids:
        n_poses = len(read_tum_trajectory(out / "objects" / oid / "trajectory.txt")[0])
        assert rows.get(f"/world/objects/{oid}") == n_poses, (oid, rows)
        assert rows.get(f"/world/objects/{oid}/mesh", 0) >= 1, (oid, rows)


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
    # the machine and the choices made on it: autocast by capability, memory per frame
    from objmap.runtime import native_bf16

    rt = timing["runtime"]
    assert rt["f0_autocast"] == ("bf16" if native_bf16(rt["device"]) else "none")
    assert rt["cpu_capability"] and rt["threads"] >= 1
    assert len(rt["rss_mb"]) == FRAMES and rt["peak_rss_mb"] >= max(rt["rss_mb"]) * 0.99
    assert (out / "summary.png").stat().st_size > 10_000


def test_camera_is_tracked_and_chairs_are_mapped_once(mapped):
    _, metrics = mapped
    assert metrics["camera"]["ATE"] < 0.02
    # never more objects than chairs in the scene; the person is never an object
    assert metrics["n_mapped"] <= metrics["n_gt"]
    for e in metrics["objects"].values():
        assert e["duplicates"] == 0


def test_shapes_are_judged_at_the_first_and_the_last_frame(mapped):
    """``shape`` aligns the maps's mesh to the ground truth at the first common frame, ``shape_last`` at the
    last: both are the same meshes, so where the tracking is right (a few cm on a unit-diagonal chair) the two
    agree in Chamfer-L1 (their IoU, of thin partial shapes, moves by up to ~0.1 with 1-2 cm of pose), for the
    moving chair too; a mix of the two frames' poses would put the moving chair's mesh centimetres off."""
    _, metrics = mapped
    judged = [e for e in metrics["objects"].values() if e.get("mapped_id") is not None and "shape" in e]
    assert judged
    for e in judged:
        first, last = e["shape"], e["shape_last"]
        assert set(first) == set(last) == {"completed", "tsdf"}
        for name in ("completed", "tsdf"):
            assert 0.0 <= last[name]["iou"] <= 1.0
            if e["ATE"] < 0.02:  # metres; Chamfer-L1 in the unit-diagonal frame
                assert abs(last[name]["chamfer_l1"] - first[name]["chamfer_l1"]) < 0.01, (name, first, last)


def test_unknown_viz_is_named(sequence, tmp_path):
    sys.path.insert(0, str(ROOT))
    import infer

    with pytest.raises(ValueError, match="viz: expected null or 'rerun'"):
        infer.run(_cfg(sequence, ["viz=open3d"]), tmp_path)
    assert not (tmp_path / "camera.txt").exists()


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


def test_a_lost_object_is_relocalised_not_duplicated(sequence):
    """An object knocked off its pose and marked lost is found again from its detection (F_n + coarse
    estimation from the prior), keeps its id and volume, and lands back near its ground-truth pose."""
    from objmap.data.tum import TUMSequence
    from objmap.pipeline.mapper import ObjectMapper
    from objmap.pipeline.run import mapper_config
    from objmap.segmentation.gt import GTSegmenter

    mapper = ObjectMapper(mapper_config(_cfg(sequence).mapper), GTSegmenter())
    seq = TUMSequence(sequence)
    for i in range(3):
        mapper.step(seq[i])
    ids = sorted(mapper.objects)
    assert ids
    obj = max(mapper.objects.values(), key=lambda o: o.n_fused)
    good = obj.T_world_object.clone()
    n_fused = obj.n_fused
    bad = good.clone()
    bad[:3, 3] += torch.tensor([0.25, 0.0, -0.15], dtype=torch.float64)  # 29 cm off
    obj.T_world_object, obj.status = bad, "lost"
    r = mapper.step(seq[3])
    assert obj.id in r.relocalised and not r.created, r
    assert sorted(mapper.objects) == ids  # no duplicate
    assert obj.status == "relocalised" and obj.n_fused == n_fused + 1
    # back within a few cm of where tracking had it (the object is static or slow over one frame)
    assert float((obj.T_world_object[:3, 3] - good[:3, 3]).norm()) < 0.06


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
        infer.run(_cfg(sequence, ["viz=rerun"] if RERUN else []), tmp_path)
    t, T = read_tum_trajectory(tmp_path / "camera.txt")
    assert len(t) == 2 and np.isfinite(T).all() and not math.isnan(float(t[-1]))
    if RERUN and RERUN_CLI.is_file():  # the recording of the frames done is complete and readable
        assert _rrd_rows(tmp_path / "map.rrd").get("/world/camera") == 2


def test_real_tum_camera_only_at_half_resolution(shared_data, tmp_path):
    """10 real fr1/xyz frames, no detector (segmentation=none), mapped at 320x240: the camera follows the
    motion-capture ground truth (RPE is alignment-free, ATE has the first poses aligned)."""
    root = shared_data / "tum_fr1_xyz_10"
    if not root.is_dir():
        pytest.skip(f"{root} not present")
    sys.path.insert(0, str(ROOT))
    import infer

    cfg = _cfg(root, ["segmentation=none", "data.downsample=2", "output.summary=false", "output.tensorboard=false"])
    metrics = infer.run(cfg, tmp_path)
    t, T = read_tum_trajectory(tmp_path / "camera.txt")
    assert len(t) == 10 and np.isfinite(T).all()
    assert not (tmp_path / "objects").exists() or not any((tmp_path / "objects").iterdir())
    cam = metrics["camera"]
    # fr1/xyz moves ~1.5 cm a frame here; a tracker that did not move would be several cm off
    assert cam["ATE"] < 0.015 and cam["RPE_trans_rmse"] < 0.01, cam


def test_bad_downsample_is_named(sequence, tmp_path):
    sys.path.insert(0, str(ROOT))
    import infer

    with pytest.raises(ValueError, match="data.downsample: expected an integer >= 1"):
        infer.run(_cfg(sequence, ["data.downsample=0"]), tmp_path)


def test_visibility_is_the_ray_box_test(sequence):
    """Visible iff a ray of the image meets the object's canonical box: against every pixel's ray (stride 1) for
    boxes in front, behind, beside the view and across its border."""
    from types import SimpleNamespace

    from objmap.pipeline.mapper import ObjectMapper
    from objmap.pipeline.run import mapper_config
    from objmap.segmentation.none import NoSegmenter

    mapper = ObjectMapper(mapper_config(_cfg(sequence).mapper), NoSegmenter())
    dense = ObjectMapper(mapper_config(_cfg(sequence, ["mapper.visibility_stride=1"]).mapper), NoSegmenter())
    W, H = 160, 120
    K = torch.tensor([[100.0, 0, 79.5], [0, 100.0, 59.5], [0, 0, 1]], dtype=torch.float64)
    T_wc = torch.eye(4, dtype=torch.float64)
    cases = {  # centre of a chair of 1 m diagonal (box half side 0.55 m): expected visibility
        (0.0, 0.0, 3.0): True,
        (0.0, 0.0, -3.0): False,  # behind the camera
        (6.0, 0.0, 3.0): False,  # far beside the view (the view spans x in [-2.4, 2.4] at 3 m)
        (2.6, 0.0, 3.0): True,  # across the right border
        (0.0, 0.0, 0.3): True,  # the camera inside the box
    }
    for c, expected in cases.items():
        T = torch.eye(4, dtype=torch.float64)
        T[:3, 3] = torch.tensor(c, dtype=torch.float64)
        obj = SimpleNamespace(T_world_object=T, scale=1.0)
        assert dense._visible(obj, T_wc, K, H, W) == expected, c
        assert mapper._visible(obj, T_wc, K, H, W) == expected, c
