"""Segmentation backends: the Detections container, the gt backend against the instance image it reads, the
maskrcnn post-processing with an injected fake model (no torchvision needed), the registry and the configs."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from hydra.utils import instantiate
from omegaconf import OmegaConf

from objmap.data.frame import DataError, Frame
from objmap.segmentation import (
    COCO_CATEGORIES,
    SEGMENTERS,
    Detections,
    GTSegmenter,
    MaskRCNNSegmenter,
    Segmenter,
    available_segmenters,
    canonical_class,
    detections_from_torchvision,
    make_exclusive,
    make_segmenter,
)
from objmap.world.render import SceneObject, default_intrinsics, render

CONF = Path(__file__).resolve().parents[2] / "conf" / "segmentation"
HAS_TORCHVISION = importlib.util.find_spec("torchvision") is not None


def make_frame(inst: np.ndarray | None, classes: dict[int, str] | None, index: int = 4) -> Frame:
    H, W = (12, 16) if inst is None else inst.shape
    g = torch.Generator().manual_seed(index)
    return Frame(
        index=index,
        timestamp=0.1 * index,
        rgb=torch.randint(0, 256, (H, W, 3), dtype=torch.uint8, generator=g),
        depth=torch.ones(H, W),
        K=torch.tensor(default_intrinsics(W, H)),
        masks=None if inst is None else torch.from_numpy(inst.astype(np.int64)),
        instance_classes=classes,
    )


@pytest.fixture
def three_instances() -> Frame:
    inst = np.zeros((20, 30), np.int64)
    inst[2:12, 3:13] = 1  # chair, 100 px
    inst[5:17, 20:25] = 2  # human, 60 px
    inst[18:20, 0:5] = 3  # chair fragment, 10 px
    return make_frame(inst, {1: "chair", 2: "human", 3: "chair"})


class TestClassNames:
    @pytest.mark.parametrize(
        "name, expected",
        [
            ("human", "person"),
            ("Human ", "person"),
            ("person", "person"),
            ("chair", "chair"),
            ("Dining  Table", "dining table"),
            ("sofa", "couch"),
        ],
    )
    def test_canonical(self, name, expected):
        assert canonical_class(name) == expected

    def test_user_aliases_first(self):
        assert canonical_class("armchair", {"armchair": "chair"}) == "chair"
        assert canonical_class("Human", {"human": "pedestrian"}) == "person"  # user alias, then the built-in one

    def test_coco_labels(self):
        # torchvision's COCO list: 91 entries with the background; the two classes the mapper uses.
        assert len(COCO_CATEGORIES) == 91
        assert COCO_CATEGORIES[0] == "__background__"
        assert COCO_CATEGORIES.index("person") == 1
        assert COCO_CATEGORIES.index("chair") == 62
        assert COCO_CATEGORIES[63] == "couch" and COCO_CATEGORIES[67] == "dining table"


class TestDetections:
    def test_validation(self):
        m = torch.zeros(2, 4, 5, dtype=torch.bool)
        with pytest.raises(ValueError, match="masks: expected a .K, H, W. torch.bool"):
            Detections(m.float(), ["a", "b"], torch.ones(2))
        with pytest.raises(ValueError, match="classes: expected a list of 2"):
            Detections(m, ["a"], torch.ones(2))
        with pytest.raises(ValueError, match="scores: expected a .2,. floating"):
            Detections(m, ["a", "b"], torch.ones(3))
        with pytest.raises(ValueError, match="scores: expected finite"):
            Detections(m, ["a", "b"], torch.tensor([1.0, float("nan")]))
        with pytest.raises(ValueError, match="ids"):
            Detections(m, ["a", "b"], torch.ones(2), ids=torch.ones(2))

    def test_empty_and_select(self):
        e = Detections.empty(6, 7)
        assert len(e) == 0 and e.image_size == (6, 7) and e.masks.dtype == torch.bool
        m = torch.zeros(3, 4, 4, dtype=torch.bool)
        m[0, 0] = True
        m[1, 1:3] = True
        m[2, :, 0] = True
        d = Detections(m, ["a", "b", "c"], torch.tensor([0.1, 0.2, 0.3]), ids=torch.tensor([7, 8, 9]))
        s = d.select([2, 0])
        assert s.classes == ["c", "a"] and s.ids.tolist() == [9, 7] and torch.equal(s.masks, m[[2, 0]])
        s = d.select(torch.tensor([False, True, False]))
        assert s.classes == ["b"] and s.areas.tolist() == [8]
        assert len(d.select([])) == 0
        img = d.instance_image()
        assert img[0, 1] == 1 and img[1, 1] == 2 and img[1, 0] == 3 and img[3, 3] == 0  # the last mask wins


class TestMakeExclusive:
    def test_against_per_pixel_argmax(self):
        g = torch.Generator().manual_seed(3)
        m = torch.rand(5, 9, 11, generator=g) > 0.6
        scores = torch.tensor([0.3, 0.9, 0.5, 0.7, 0.1])
        d = Detections(m, list("abcde"), scores)
        out = make_exclusive(d, min_pixels=1)
        # Reference: each pixel to the highest-scoring covering mask.
        ref = torch.zeros_like(m)
        for y in range(9):
            for x in range(11):
                cover = [k for k in range(5) if m[k, y, x]]
                if cover:
                    ref[max(cover, key=lambda k: float(scores[k])), y, x] = True
        keep = [k for k in range(5) if ref[k].any()]
        assert out.classes == [list("abcde")[k] for k in keep]
        assert torch.equal(out.masks, ref[keep])
        assert int(out.masks.sum(0).max()) <= 1

    def test_min_pixels_after_overlap(self):
        m = torch.zeros(2, 4, 4, dtype=torch.bool)
        m[0] = True
        m[1, :2, :2] = True  # fully covered by the stronger mask 0
        d = Detections(m, ["chair", "chair"], torch.tensor([0.9, 0.8]))
        assert make_exclusive(d, min_pixels=1).classes == ["chair"]


class TestGTSegmenter:
    def test_one_detection_per_instance(self, three_instances):
        f = three_instances
        d = GTSegmenter(min_pixels=1)(f)
        assert d.ids.tolist() == [1, 2, 3]
        assert d.classes == ["chair", "person", "chair"]  # "human" in the COCO vocabulary
        assert d.scores.dtype == torch.float32 and torch.equal(d.scores, torch.ones(3))
        for k, v in enumerate([1, 2, 3]):
            assert torch.equal(d.masks[k], f.masks == v)
        assert d.areas.tolist() == [100, 60, 10]

    def test_min_pixels_and_class_filter(self, three_instances):
        assert GTSegmenter(min_pixels=50)(three_instances).ids.tolist() == [1, 2]
        assert GTSegmenter(classes=["chair"], min_pixels=1)(three_instances).ids.tolist() == [1, 3]
        # Either spelling of people selects the person.
        for spelling in ("human", "person", "Human"):
            d = GTSegmenter(classes=[spelling])(three_instances)
            assert d.ids.tolist() == [2] and d.classes == ["person"]
        assert GTSegmenter(classes=["human"]).classes == ("person",)
        assert GTSegmenter().classes is None

    def test_class_map(self, three_instances):
        d = GTSegmenter(min_pixels=1, class_map={"chair": "stool"})(three_instances)
        assert d.classes == ["stool", "person", "stool"]

    def test_on_a_rendered_frame(self):
        # Two boxes rendered by the project's renderer: one detection per box, masks equal to where it is hit.
        W, H = 64, 48
        K = default_intrinsics(W, H)
        box = trimesh.creation.box(extents=(0.5, 0.5, 0.5))
        objs = [
            SceneObject(
                box,
                np.array([[1, 0, 0, -0.4], [0, 1, 0, 0], [0, 0, 1, 2.0], [0, 0, 0, 1.0]]),
                instance_id=5,
                cls="chair",
            ),
            SceneObject(
                box,
                np.array([[1, 0, 0, 0.4], [0, 1, 0, 0], [0, 0, 1, 2.5], [0, 0, 0, 1.0]]),
                instance_id=9,
                cls="human",
            ),
        ]
        frame = render(None, objs, [], K, np.eye(4), W, H).to_frame(0, 0.0, K, np.eye(4))
        d = GTSegmenter(min_pixels=1)(frame)
        assert d.ids.tolist() == [5, 9] and d.classes == ["chair", "person"]
        # The left box projects around u = cx - f * 0.4 / 2.
        f, cx, cy = K[0, 0], K[0, 2], K[1, 2]
        assert bool(d.masks[0, int(cy), int(round(cx - f * 0.4 / 2.0))])
        assert bool(d.masks[1, int(cy), int(round(cx + f * 0.4 / 2.5))])
        assert not bool((d.masks[0] & d.masks[1]).any())

    def test_empty_frame(self):
        d = GTSegmenter()(make_frame(np.zeros((8, 9), np.int64), {}))
        assert len(d) == 0 and d.masks.shape == (0, 8, 9)

    def test_no_masks_is_a_clear_error(self):
        with pytest.raises(DataError, match=r"frame 4 .*no instance masks.*segmentation=maskrcnn"):
            GTSegmenter()(make_frame(None, None))

    def test_unknown_instance_id(self):
        inst = np.zeros((8, 9), np.int64)
        inst[:4] = 3
        with pytest.raises(DataError, match="instance id 3"):
            GTSegmenter(min_pixels=1)(make_frame(inst, {1: "chair"}))

    def test_check_sequence_names_the_folder(self, tmp_path):
        class NoMasks:
            root = tmp_path / "rgbd_dataset_freiburg1_xyz"
            has_masks = False

        with pytest.raises(DataError, match=r"rgbd_dataset_freiburg1_xyz: no masks/ folder.*segmentation=maskrcnn"):
            GTSegmenter().check_sequence(NoMasks())

    def test_check_sequence_on_real_tum(self, shared_data):
        from objmap.data.tum import TUMSequence

        root = shared_data / "tum_fr1_xyz_10"
        if not root.is_dir():
            pytest.skip(f"{root} not present")
        seq = TUMSequence(root)
        assert not seq.has_masks
        with pytest.raises(DataError, match="tum_fr1_xyz_10: no masks/"):
            GTSegmenter().check_sequence(seq)
        with pytest.raises(DataError, match="no instance masks"):
            GTSegmenter()(seq[0])

    def test_scores_from_a_detector_json_and_min_score(self, three_instances):
        f = three_instances._replace(instance_scores={1: 0.9, 2: 0.4})  # id 3: no score given -> 1
        d = GTSegmenter(min_pixels=1)(f)
        assert d.ids.tolist() == [1, 2, 3]
        torch.testing.assert_close(d.scores, torch.tensor([0.9, 0.4, 1.0]))
        assert GTSegmenter(min_pixels=1, min_score=0.5)(f).ids.tolist() == [1, 3]

    def test_scores_read_from_a_tum_folder(self, tmp_path):
        """An 8-bit mask PNG with its frame's JSON, read through TUMSequence, scores the detections."""
        from PIL import Image

        from objmap.data.tum import TUMSequence

        root = tmp_path / "seq"
        for d in ("rgb", "depth", "masks"):
            (root / d).mkdir(parents=True)
        inst = np.zeros((12, 16), np.uint8)
        inst[2:8, 2:8], inst[6:11, 10:15] = 4, 7
        Image.fromarray(np.zeros((12, 16, 3), np.uint8)).save(root / "rgb/0.png")
        Image.fromarray(np.full((12, 16), 5000, np.uint16)).save(root / "depth/0.png")
        Image.fromarray(inst, mode="L").save(root / "masks/0.png")
        (root / "masks/0.json").write_text(
            '{"4": {"class": "chair", "score": 0.8}, "7": {"class": "human", "score": 0.6}}'
        )
        (root / "rgb.txt").write_text("0.0 rgb/0.png\n")
        (root / "depth.txt").write_text("0.0 depth/0.png\n")
        (root / "camera.json").write_text(
            '{"width": 16, "height": 12, "fx": 20, "fy": 20, "cx": 7.5, "cy": 5.5, "depth_factor": 5000}'
        )
        d = GTSegmenter(min_pixels=1)(TUMSequence(root)[0])
        assert d.ids.tolist() == [4, 7] and d.classes == ["chair", "person"]
        torch.testing.assert_close(d.scores, torch.tensor([0.8, 0.6]))

    @pytest.mark.parametrize("bad", [-0.1, 1.5, True, "high"])
    def test_bad_min_score(self, bad):
        with pytest.raises(ValueError, match="min_score"):
            GTSegmenter(min_score=bad)

    @pytest.mark.parametrize("bad", [0, -1, 2.5, True])
    def test_bad_min_pixels(self, bad):
        with pytest.raises(ValueError, match="min_pixels"):
            GTSegmenter(min_pixels=bad)

    def test_classes_must_be_a_list(self):
        with pytest.raises(TypeError, match=r"classes: expected a list.*\['chair'\]"):
            GTSegmenter(classes="chair")


# ------------------------------------------------------------------------------------------------ maskrcnn
class FakeMaskRCNN:
    """torchvision's inference interface: ``model([image]) -> [dict]``; records what it was given."""

    def __init__(self, output: dict[str, torch.Tensor]):
        self.output = output
        self.inputs: list[list[torch.Tensor]] = []

    def __call__(self, images):
        self.inputs.append(images)
        return [self.output]


def soft_box(H, W, y0, y1, x0, x1, p=0.9):
    m = torch.full((1, H, W), 0.1)
    m[0, y0:y1, x0:x1] = p
    return m


@pytest.fixture
def fake_output():
    H, W = 20, 30
    masks = torch.stack(
        [
            soft_box(H, W, 2, 12, 3, 13),  # chair 0.9 (100 px)
            soft_box(H, W, 5, 17, 20, 25),  # person 0.8 (60 px)
            soft_box(H, W, 0, 20, 0, 30),  # car 0.95: not a wanted class
            soft_box(H, W, 14, 20, 0, 10),  # chair 0.3: under the score threshold
            soft_box(H, W, 0, 5, 26, 30, p=0.45),  # chair 0.7: soft mask under the mask threshold everywhere
        ]
    )
    return {
        "boxes": torch.zeros(5, 4),
        "labels": torch.tensor([62, 1, 3, 62, 62]),
        "scores": torch.tensor([0.9, 0.8, 0.95, 0.3, 0.7]),
        "masks": masks,
    }


class TestMaskRCNNPostprocessing:
    def test_labels_scores_masks(self, fake_output):
        d = detections_from_torchvision(fake_output, (20, 30), min_pixels=1)
        assert d.classes == ["chair", "person"]
        assert torch.allclose(d.scores, torch.tensor([0.9, 0.8]))
        assert torch.equal(d.masks[0], fake_output["masks"][0, 0] >= 0.5)
        assert torch.equal(d.masks[1], fake_output["masks"][1, 0] >= 0.5)
        assert d.areas.tolist() == [100, 60] and d.ids is None

    def test_thresholds(self, fake_output):
        d = detections_from_torchvision(fake_output, (20, 30), score_threshold=0.2, mask_threshold=0.4, min_pixels=1)
        assert d.classes == ["chair", "person", "chair", "chair"]  # sorted by score: 0.9, 0.8, 0.7, 0.3
        assert torch.allclose(d.scores, torch.tensor([0.9, 0.8, 0.7, 0.3]))
        assert d.areas.tolist() == [100, 60, 20, 60]

    def test_all_classes_and_min_pixels(self, fake_output):
        d = detections_from_torchvision(fake_output, (20, 30), classes=None, min_pixels=1, exclusive=False)
        assert d.classes == ["car", "chair", "person"]
        d = detections_from_torchvision(fake_output, (20, 30), classes=None, min_pixels=1, exclusive=True)
        # The car covers the whole image but scores highest: exclusive gives it every pixel.
        assert d.classes == ["car"] and d.areas.tolist() == [600]
        d = detections_from_torchvision(fake_output, (20, 30), min_pixels=80)
        assert d.classes == ["chair"]

    def test_bad_output(self, fake_output):
        with pytest.raises(ValueError, match="'labels', 'scores' and 'masks'"):
            detections_from_torchvision({"boxes": torch.zeros(0, 4)}, (20, 30))
        with pytest.raises(ValueError, match="masks of shape"):
            detections_from_torchvision(fake_output, (21, 30))
        bad = dict(fake_output, labels=torch.tensor([62, 1, 3, 62, 95]))
        with pytest.raises(ValueError, match="out of range"):
            detections_from_torchvision(bad, (20, 30))

    def test_no_detection(self):
        out = {"labels": torch.zeros(0, dtype=torch.long), "scores": torch.zeros(0), "masks": torch.zeros(0, 1, 5, 6)}
        d = detections_from_torchvision(out, (5, 6))
        assert len(d) == 0 and d.masks.shape == (0, 5, 6)

    def test_segmenter_with_injected_model(self, fake_output):
        model = FakeMaskRCNN(fake_output)
        seg = MaskRCNNSegmenter(model=model, classes=["chair", "human"], min_pixels=1)
        assert seg.classes == ("chair", "person")
        frame = make_frame(np.zeros((20, 30), np.int64), {})
        d = seg(frame)
        assert d.classes == ["chair", "person"]
        # The model got one (3, H, W) float image in [0, 1]: the frame's rgb / 255.
        (images,) = model.inputs
        assert len(images) == 1 and images[0].shape == (3, 20, 30) and images[0].dtype == torch.float32
        assert torch.allclose(images[0], frame.rgb.permute(2, 0, 1).float() / 255)

    def test_bad_options(self, fake_output):
        with pytest.raises(ValueError, match="score_threshold"):
            MaskRCNNSegmenter(model=FakeMaskRCNN(fake_output), score_threshold=1.5)
        with pytest.raises(ValueError, match=r"classes: \['unicorn'\]"):
            MaskRCNNSegmenter(model=FakeMaskRCNN(fake_output), classes=["unicorn"])
        with pytest.raises(TypeError, match="model: expected a callable"):
            MaskRCNNSegmenter(model=3)

    def test_missing_torchvision_is_a_clear_error(self, monkeypatch):
        # Whether or not torchvision is installed, hide it: building the model must say how to install it.
        monkeypatch.setitem(sys.modules, "torchvision", None)
        monkeypatch.setitem(sys.modules, "torchvision.models.detection", None)
        with pytest.raises(ImportError, match=r"install torchvision \(pip install objmap\[maskrcnn\]"):
            MaskRCNNSegmenter()
        with pytest.raises(ImportError, match="segmentation=gt"):
            make_segmenter("maskrcnn")

    @pytest.mark.skipif(not HAS_TORCHVISION, reason="torchvision not installed")
    def test_missing_weights_file(self, tmp_path):
        with pytest.raises(FileNotFoundError, match="weights: .*nope.pth not found"):
            MaskRCNNSegmenter(weights=str(tmp_path / "nope.pth"))


# ------------------------------------------------------------------------------------- registry / configs
class TestRegistry:
    def test_shipped_backends(self):
        assert {"gt", "maskrcnn", "none"} <= set(available_segmenters())
        assert SEGMENTERS["gt"] is GTSegmenter and SEGMENTERS["maskrcnn"] is MaskRCNNSegmenter

    def test_none_detects_nothing(self, three_instances):
        d = make_segmenter("none")(three_instances)
        assert len(d) == 0 and d.masks.shape == (0, three_instances.height, three_instances.width)
        assert d.masks.dtype == torch.bool and d.classes == [] and d.scores.shape == (0,)

    def test_make_segmenter(self, three_instances):
        seg = make_segmenter("gt", classes=["chair"], min_pixels=1)
        assert isinstance(seg, GTSegmenter) and seg(three_instances).ids.tolist() == [1, 3]
        with pytest.raises(ValueError, match=r"unknown backend 'nope'.*'gt'"):
            make_segmenter("nope")

    def test_a_new_backend_is_one_class(self, three_instances):
        class Everything(Segmenter, name="test_everything"):
            @property
            def classes(self):
                return ("thing",)

            def __call__(self, frame):
                return Detections(torch.ones(1, frame.height, frame.width, dtype=torch.bool), ["thing"], torch.ones(1))

        try:
            d = make_segmenter("test_everything")(three_instances)
            assert d.classes == ["thing"] and d.areas.tolist() == [600]
            with pytest.raises(ValueError, match="already taken"):

                class Clash(Segmenter, name="test_everything"):
                    pass

        finally:
            SEGMENTERS.pop("test_everything", None)

    def test_every_config_names_a_registered_backend(self):
        files = sorted(CONF.glob("*.yaml"))
        assert {p.stem for p in files} >= {"gt", "maskrcnn"}
        for p in files:
            cfg = OmegaConf.load(p)
            module, _, cls = cfg._target_.rpartition(".")
            target = getattr(__import__(module, fromlist=[cls]), cls)
            assert SEGMENTERS[p.stem] is target, f"{p}: _target_ {cfg._target_} is not the backend named {p.stem!r}"

    def test_gt_config_instantiates(self, three_instances):
        seg = instantiate(OmegaConf.load(CONF / "gt.yaml"))
        assert isinstance(seg, GTSegmenter) and seg.classes == ("chair", "person")
        assert seg(three_instances).ids.tolist() == [1, 2]  # the 10-pixel fragment is under min_pixels

    def test_maskrcnn_config(self, monkeypatch):
        cfg = OmegaConf.load(CONF / "maskrcnn.yaml")
        assert cfg.weights == "DEFAULT" and list(cfg.classes) == ["chair", "person"]
        monkeypatch.setitem(sys.modules, "torchvision", None)
        monkeypatch.setitem(sys.modules, "torchvision.models.detection", None)
        with pytest.raises(Exception, match=r"pip install objmap\[maskrcnn\]"):
            instantiate(cfg)
