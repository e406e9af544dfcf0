"""The ShapeNet folder reader: v1/v2 layouts, .lst and DeepSDF JSON splits, the per-layout rotation, bad folders."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from objmap.data.frame import DataError
from objmap.data.shapenet import (
    SHAPENET_V1_TO_CANONICAL,
    SHAPENET_V2_TO_CANONICAL,
    ShapeNetReader,
    read_split_file,
)
from objmap.world.shapes import MeshShape


def marked_box() -> trimesh.Trimesh:
    """A closed box with a separate small block beside its +x face, to see where a rotation sends the file's +x."""
    body = trimesh.creation.box(extents=(0.4, 0.5, 0.4))
    block = trimesh.creation.box(
        extents=(0.2, 0.1, 0.1), transform=trimesh.transformations.translation_matrix([0.31, 0, 0])
    )
    return trimesh.util.concatenate([body, block])


def block_direction(shape: MeshShape) -> np.ndarray:
    """Where the file's +x went in the canonical frame: the block pulls the bounding-box centre towards it."""
    return np.round(shape.center / np.linalg.norm(shape.center))


@pytest.fixture
def shapenet_root(tmp_path):
    """A synset folder with two v1 models, one v2 model, .lst splits and a DeepSDF JSON."""
    syn = tmp_path / "03001627"
    for mid in ("a1", "b2"):
        (syn / mid).mkdir(parents=True)
        marked_box().export(syn / mid / "model.obj")
    (syn / "c3" / "models").mkdir(parents=True)
    marked_box().export(syn / "c3" / "models" / "model_normalized.obj")
    (syn / "train.lst").write_text("a1\nc3\n")
    (syn / "val.lst").write_text("b2\n")
    (syn / "test.lst").write_text("\n")
    (tmp_path / "sv2_chairs_test.json").write_text(json.dumps({"ShapeNetV2": {"03001627": ["c3", "a1"]}}))
    return tmp_path


class TestShapeNetReader:
    def test_layouts_and_lst_splits(self, shapenet_root):
        train = ShapeNetReader(shapenet_root, split="train", repair_resolution=32)
        assert train.ids == ["a1", "c3"] and [m.layout for m in train.models] == ["v1", "v2"]
        assert ShapeNetReader(shapenet_root, split="val").ids == ["b2"]
        assert ShapeNetReader(shapenet_root).ids == ["a1", "b2", "c3"]  # no split: every model

    def test_deepsdf_json_split(self, shapenet_root):
        reader = ShapeNetReader(shapenet_root, split_file=shapenet_root / "sv2_chairs_test.json")
        assert reader.ids == ["c3", "a1"]
        assert read_split_file(shapenet_root / "sv2_chairs_test.json", "03001627") == ["c3", "a1"]

    def test_auto_rotation_per_layout(self, shapenet_root):
        reader = ShapeNetReader(shapenet_root, split="train", repair_resolution=32)
        assert reader.rotation_for(reader.models[0]) is SHAPENET_V1_TO_CANONICAL
        assert reader.rotation_for(reader.models[1]) is SHAPENET_V2_TO_CANONICAL
        v1, v2 = reader[0], reader[1]
        assert not v1.repaired
        np.testing.assert_allclose(block_direction(v1), [0, 0, 1])  # v1: front +x -> +z
        np.testing.assert_allclose(block_direction(v2), [-1, 0, 0])  # v2: 180 degrees about y (front -z -> +z)
        raw = ShapeNetReader(shapenet_root, split="train", rotation=None)[0]
        np.testing.assert_allclose(block_direction(raw), [1, 0, 0])

    def test_missing_synset(self, shapenet_root):
        with pytest.raises(DataError, match="04379243.*synset folder not found"):
            ShapeNetReader(shapenet_root, synset="04379243")

    def test_empty_split(self, shapenet_root):
        with pytest.raises(DataError, match="test.lst.*empty"):
            ShapeNetReader(shapenet_root, split="test")

    def test_missing_split_file(self, shapenet_root):
        with pytest.raises(DataError, match="extra.lst.*not found"):
            ShapeNetReader(shapenet_root, split="extra")

    def test_listed_id_without_model(self, shapenet_root):
        (shapenet_root / "03001627" / "val.lst").write_text("b2\nzz9\n")
        with pytest.raises(DataError, match=r"zz9/model\.obj.*zz9.*val\.lst.*model_normalized\.obj"):
            ShapeNetReader(shapenet_root, split="val")

    def test_json_without_the_synset(self, shapenet_root):
        path = shapenet_root / "tables.json"
        path.write_text(json.dumps({"ShapeNetV2": {"04379243": ["t1"]}}))
        with pytest.raises(DataError, match="tables.json.*03001627"):
            ShapeNetReader(shapenet_root, split_file=path)

    def test_malformed_json(self, shapenet_root):
        path = shapenet_root / "bad.json"
        path.write_text("{not json")
        with pytest.raises(DataError, match="bad.json"):
            read_split_file(path, "03001627")
