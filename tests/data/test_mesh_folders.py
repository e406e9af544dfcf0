"""Folders of meshes (objmap.data.mesh_folders): the front rule, loose files and ShapeNet folders, unreadable
files, real ModelNet chairs, and training / test caches built from such folders (objmap.data.prepare)."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from objmap.data.frame import DataError
from objmap.data.mesh_folders import UP_ROTATIONS, MeshFolder, canonical_rotation, front_rotation, load_model
from objmap.data.prepare import (
    CompletionConfig,
    DeepSdfConfig,
    config_hash,
    ensure_cache,
    entry_shape,
    main,
    make_config,
    prepare,
    shape_items,
    task_dir,
)
from objmap.eval.completion import evaluate_completion
from objmap.world.shapes.chairs import make_chair
from objmap.world.shapes.primitives import rotation_y

VOXEL = 1.0 / 96
SEEDS = [0, 2, 3, 4, 5]  # dining, armchair, office, sled, slatback: every family with a backrest (not stools)


@pytest.fixture(scope="module")
def meshes() -> dict[int, trimesh.Trimesh]:
    return {s: make_chair(s, voxel=VOXEL).mesh for s in SEEDS}


def _turned(mesh: trimesh.Trimesh, R: np.ndarray) -> trimesh.Trimesh:
    return trimesh.Trimesh(np.asarray(mesh.vertices) @ R.T, np.asarray(mesh.faces), process=False)


def _chamfer(a: np.ndarray, b: np.ndarray) -> float:
    return 0.5 * (cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())


def _file_rotation(angle: float, up: str) -> np.ndarray:
    """Canonical -> file: turned about y by ``angle``, then (``up="z"``) y -> z."""
    return UP_ROTATIONS[up].T @ rotation_y(angle)


class TestFrontRule:
    @pytest.mark.parametrize("up", ["y", "z"])
    @pytest.mark.parametrize("angle", [0.0, 90.0, 180.0, 270.0])
    @pytest.mark.parametrize("seed", SEEDS)
    def test_turned_chair_comes_back(self, meshes, seed, angle, up):
        R_file = _file_rotation(angle, up)
        R, _ = canonical_rotation(_turned(meshes[seed], R_file), up=up)
        np.testing.assert_allclose(R @ R_file, np.eye(3), atol=1e-9)  # every vertex back where it was

    def test_stool_is_ambiguous_or_turned_by_symmetry(self):
        # a stool has no backrest: the rule either gives up (keeps the file's orientation) or picks a side
        R, front, d = front_rotation(make_chair(1, voxel=VOXEL).mesh)
        assert front == "ambiguous" or d >= 0.01

    def test_backrest_is_behind(self, meshes):
        for mesh in meshes.values():
            _, front, d = front_rotation(mesh)
            assert front == "+z" and d > 0.01


def _write(mesh: trimesh.Trimesh, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh.export(str(path))
    return path


@pytest.fixture(scope="module")
def folder(tmp_path_factory, meshes) -> Path:
    """Three chairs as .ply (turned by 90 degrees), .obj (turned by 180) and .off (in a subfolder), one garbage
    .ply, one text file (ignored), and a ShapeNet v2 model."""
    d = tmp_path_factory.mktemp("meshes")
    _write(_turned(meshes[0], rotation_y(90.0)), d / "a_dining.ply")
    _write(_turned(meshes[2], rotation_y(180.0)), d / "b_armchair.obj")
    _write(meshes[3], d / "sub" / "c_office.off")
    (d / "broken.ply").write_bytes(b"ply\nformat nonsense\n\x00\x01garbage")
    (d / "notes.txt").write_text("not a mesh")
    # ShapeNet v2 faces -z
    _write(_turned(meshes[4], rotation_y(180.0)), d / "1234abcd" / "models" / "model_normalized.obj")
    return d


class TestMeshFolder:
    def test_reads_canonicalises_and_skips(self, folder, meshes):
        with pytest.warns(UserWarning, match="broken.ply"):
            f = MeshFolder(folder, front="auto")
        assert f.keys == ["1234abcd/models/model_normalized.obj", "a_dining.ply", "b_armchair.obj", "sub/c_office.off"]
        assert [Path(p).name for p, _ in f.skipped] == ["broken.ply"]
        assert [m.layout for m in f.models] == ["v2", "file", "file", "file"]
        assert f.up == "y"
        for model, seed in zip(f.models, [4, 0, 2, 3]):
            shape = f.load(model)
            lo, hi = shape.raw.bounds
            np.testing.assert_allclose(np.linalg.norm(hi - lo), 1.0, atol=1e-9)
            np.testing.assert_allclose(lo + hi, 0.0, atol=1e-9)
            ref = meshes[seed]
            ref_v = (ref.vertices - ref.bounds.mean(0)) / np.linalg.norm(np.ptp(ref.bounds, 0))
            assert _chamfer(np.asarray(shape.raw.vertices), ref_v) < 1e-3, model.key
            assert shape.mesh.is_watertight

    def test_load_model_matches_folder(self, folder):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            f = MeshFolder(folder)
        for key in ("a_dining.ply", "1234abcd/models/model_normalized.obj"):
            np.testing.assert_allclose(load_model(folder, key).rotation, f.load(key).rotation)

    def test_missing_and_empty_folder(self, tmp_path):
        with pytest.raises(DataError, match="not found"):
            MeshFolder(tmp_path / "nope")
        (tmp_path / "junk.obj").write_text("this is not an obj\n")
        with pytest.warns(UserWarning, match="junk.obj"), pytest.raises(DataError, match="no readable model"):
            MeshFolder(tmp_path)

    def test_up_setting(self, tmp_path, meshes):
        _write(_turned(meshes[0], UP_ROTATIONS["z"].T), tmp_path / "ModelNet10" / "chair_0001.off")
        auto = MeshFolder(tmp_path / "ModelNet10")
        assert auto.up == "z" and auto.models[0].front == "+z"
        with pytest.raises(ValueError, match="up"):
            MeshFolder(tmp_path / "ModelNet10", up="x")


def test_real_modelnet_chairs(shared_data):
    test_dir = shared_data / "chairs" / "modelnet10" / "test"
    if not test_dir.is_dir():
        pytest.skip(f"{test_dir} not found")
    f = MeshFolder(test_dir)
    assert f.up == "z" and len(f) >= 3
    for model in f.models[:3]:
        assert np.allclose(np.array(model.rotation)[1], [0.0, 0.0, 1.0])  # file z -> y (the turn keeps y)
        shape = f.load(model)
        m = shape.mesh
        assert m.is_watertight and m.volume > 0
        lo, hi = shape.raw.bounds
        np.testing.assert_allclose(np.linalg.norm(hi - lo), 1.0, atol=1e-9)
        pts, _ = trimesh.sample.sample_surface(m, 20000, seed=0)
        upper = pts[pts[:, 1] > hi[1] - 0.4 * (hi[1] - lo[1])]
        assert upper[:, 2].mean() < pts[:, 2].mean()  # the backrest behind: front +z (on the repaired mesh)
        assert model.front in ("+x", "-x", "+z", "-z")  # the rule found a front (not ambiguous)


# ------------------------------------------------------------------------------------------------ caches
@pytest.fixture(scope="module")
def two(tmp_path_factory, meshes) -> Path:
    d = tmp_path_factory.mktemp("two")
    _write(_turned(meshes[0], rotation_y(270.0)), d / "x.ply")
    _write(meshes[5], d / "y.off")
    return d


class TestPrepare:
    def test_deepsdf_cache_of_a_folder(self, two, tmp_path):
        cfg = DeepSdfConfig(n_points=500, shapes=str(two))
        m = prepare(cfg, tmp_path)
        assert [f["shape_key"] for f in m["files"]] == ["x.ply", "y.off"]
        assert [f["shape_index"] for f in m["files"]] == [0, 1]
        d = task_dir(tmp_path, "deepsdf", "train")
        with np.load(d / m["files"][0]["file"]) as z:
            assert str(z["shape_key"]) == "x.ply" and int(z["shape_seed"]) == -1
            pts, sdf = z["points"], z["sdf"]
        shape = entry_shape(m, m["files"][0])
        import torch

        ref = shape.sdf(torch.as_tensor(pts[:200], dtype=torch.float64)).numpy()
        np.testing.assert_allclose(sdf[:200], ref, atol=1e-5)
        # other folders / ratios are other caches
        assert config_hash(cfg) != config_hash(DeepSdfConfig(n_points=500, shapes=str(two), shapes_ratio=0.5))
        assert config_hash(cfg) != config_hash(DeepSdfConfig(n_points=500))
        with pytest.raises(DataError, match="shapes"):
            ensure_cache("deepsdf", tmp_path, n_points=500, shapes=str(two), shapes_ratio=0.5, progress=False)
        again = ensure_cache("deepsdf", tmp_path, n_points=500, shapes=str(two), progress=False)
        assert again["config_hash"] == m["config_hash"]

    def test_mix_ratio(self, two):
        items = shape_items(make_config("deepsdf", shapes=str(two), shapes_ratio=0.5))
        assert [isinstance(i, tuple) for i in items] == [True, False, True, False]
        assert items[1] == 0 and items[3] == 1  # the first seeds of the train split
        items = shape_items(make_config("deepsdf", shapes=f"{two},{two}", shapes_ratio=0.8, limit=3))
        assert len(items) == 3
        with pytest.raises(ValueError, match="shapes_ratio"):
            make_config("deepsdf", shapes=str(two), shapes_ratio=0.0)
        with pytest.raises(ValueError, match="shapes"):
            make_config("deepsdf", shapes=str(two / "missing"))

    def test_cli(self, two, tmp_path, capsys):
        assert main(["task=deepsdf", f"out={tmp_path}", f"shapes={two}", "n_points=200", "limit=1"]) == 0
        m = json.loads((task_dir(tmp_path, "deepsdf", "train") / "manifest.json").read_text())
        assert m["config"]["shapes"] == str(two) and len(m["files"]) == 1

    def test_completion_eval_on_a_folder(self, two, tmp_path):
        cfg = CompletionConfig(
            split="test", views="1,4", view_pool=4, max_views=4, width=64, height=48, n_query=200,
            cloud_points=32, shapes=str(two),
        )  # fmt: skip
        prepare(cfg, tmp_path)
        out = evaluate_completion(None, None, tmp_path, views=(1, 4), n_iou=5000, n_surface=2000)
        assert out["meta"]["shapes"] == 2
        assert out["views_4"]["tsdf"]["iou"] > out["views_1"]["tsdf"]["iou"] > 0.05


def test_eval_nets_bad_shapes_folder_is_one_line(tmp_path, capsys):
    from objmap.eval.nets import main as nets_main

    assert nets_main(["net=completion", f"shapes={tmp_path / 'nope'}", f"root={tmp_path}"]) == 2
    err = capsys.readouterr().err
    assert "nope" in err and len(err.strip().splitlines()) == 1
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "a.ply").write_text("garbage")
    with pytest.warns(UserWarning, match="a.ply"):
        assert nets_main(["net=completion", f"shapes={tmp_path / 'junk'}", f"root={tmp_path}"]) == 2
    assert "no readable model" in capsys.readouterr().err
