"""Data association: mask IoU against a per-pair loop, Hungarian assignment against brute-force enumeration of
every matching, class gating, thresholds and empty inputs."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from objmap.tracking.association import Association, associate, associate_iou, mask_iou


def random_masks(n: int, H: int = 12, W: int = 14, p: float = 0.4, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(n, H, W, generator=g) < p


def box_mask(H, W, y0, y1, x0, x1) -> torch.Tensor:
    m = torch.zeros(H, W, dtype=torch.bool)
    m[y0:y1, x0:x1] = True
    return m


def brute_force(iou: np.ndarray, det_classes, model_classes, thr: float) -> tuple[float, set]:
    """The best total IoU over every matching of allowed pairs, by enumeration, and the matching."""
    K, M = iou.shape
    allowed = [
        (k, m)
        for k in range(K)
        for m in range(M)
        if det_classes[k] == model_classes[m] and iou[k, m] >= thr and iou[k, m] > 0
    ]
    best, best_set = 0.0, set()
    for r in range(min(K, M) + 1):
        for pairs in itertools.combinations(allowed, r):
            ks, ms = [p[0] for p in pairs], [p[1] for p in pairs]
            if len(set(ks)) < r or len(set(ms)) < r:
                continue
            total = sum(iou[k, m] for k, m in pairs)
            if total > best + 1e-12:
                best, best_set = total, set(pairs)
    return best, best_set


class TestMaskIoU:
    def test_against_loop(self):
        a, b = random_masks(4, seed=1), random_masks(3, seed=2)
        iou = mask_iou(a, b)
        assert iou.shape == (4, 3) and iou.dtype == torch.float32
        for k in range(4):
            for m in range(3):
                inter = (a[k] & b[m]).sum().item()
                union = (a[k] | b[m]).sum().item()
                assert iou[k, m].item() == pytest.approx(inter / union, abs=1e-7)

    def test_analytic_boxes(self):
        # Two 4x4 boxes overlapping in a 2x4 strip: IoU = 8 / (16 + 16 - 8) = 1/3.
        a = box_mask(10, 10, 0, 4, 0, 4)[None]
        b = box_mask(10, 10, 2, 6, 0, 4)[None]
        assert mask_iou(a, b).item() == pytest.approx(1 / 3)
        assert mask_iou(a, a).item() == 1.0
        assert mask_iou(a, box_mask(10, 10, 6, 8, 6, 8)[None]).item() == 0.0

    def test_empty_masks_and_sets(self):
        z = torch.zeros(2, 5, 5, dtype=torch.bool)
        assert torch.equal(mask_iou(z, z), torch.zeros(2, 2))
        assert mask_iou(torch.zeros(0, 5, 5, dtype=torch.bool), z).shape == (0, 2)
        assert mask_iou(z, torch.zeros(0, 5, 5, dtype=torch.bool)).shape == (2, 0)

    def test_bad_input(self):
        with pytest.raises(TypeError, match="a: expected torch.bool"):
            mask_iou(torch.zeros(1, 3, 3), torch.zeros(1, 3, 3, dtype=torch.bool))
        with pytest.raises(ValueError, match=r"b: expected masks of size \[3, 3\]"):
            mask_iou(torch.zeros(1, 3, 3, dtype=torch.bool), torch.zeros(1, 3, 4, dtype=torch.bool))
        with pytest.raises(ValueError, match=r"\(K, H, W\)"):
            mask_iou(torch.zeros(3, 3, dtype=torch.bool), torch.zeros(1, 3, 3, dtype=torch.bool))


class TestAssociate:
    @pytest.mark.parametrize("seed", range(40))
    def test_against_brute_force(self, seed):
        rng = np.random.default_rng(seed)
        K, M = int(rng.integers(0, 5)), int(rng.integers(0, 5))
        classes = ["chair", "person"]
        dc = [classes[i] for i in rng.integers(0, 2, K)]
        mc = [classes[i] for i in rng.integers(0, 2, M)]
        # Sparse random IoUs (many zeros, some under the threshold), as overlapping masks give.
        iou = rng.uniform(0, 1, (K, M)) * (rng.uniform(0, 1, (K, M)) < 0.6)
        thr = 0.3
        res = associate_iou(torch.tensor(iou), dc, mc, thr)
        best, best_set = brute_force(iou, dc, mc, thr)
        assert sum(iou[k, m] for k, m in res.matches) == pytest.approx(best, abs=1e-12)
        assert set(res.matches) == best_set  # continuous random IoUs: the optimum is unique
        for k, m in res.matches:
            assert dc[k] == mc[m] and iou[k, m] >= thr
        assert sorted(res.unmatched_dets + [k for k, _ in res.matches]) == list(range(K))
        assert sorted(res.unmatched_models + [m for _, m in res.matches]) == list(range(M))

    @pytest.mark.parametrize("seed", range(10))
    def test_masks_against_brute_force(self, seed):
        # Model masks are detections shifted by a pixel or two and shuffled: association undoes the shuffle.
        g = torch.Generator().manual_seed(seed)
        H, W, n = 40, 60, 4
        dets = torch.zeros(n, H, W, dtype=torch.bool)
        for k in range(n):
            y, x = 2 + 9 * k, int(torch.randint(0, 40, (1,), generator=g))
            dets[k, y : y + 8, x : x + 15] = True
        perm = torch.randperm(n, generator=g)
        models = torch.roll(dets[perm], shifts=(1, 2), dims=(1, 2))
        res = associate(dets, ["chair"] * n, models, ["chair"] * n, iou_threshold=0.3)
        assert sorted(res.matches) == sorted((int(perm[m]), m) for m in range(n))
        best, _ = brute_force(mask_iou(dets, models).double().numpy(), ["chair"] * n, ["chair"] * n, 0.3)
        iou = mask_iou(dets, models)
        assert sum(iou[k, m].item() for k, m in res.matches) == pytest.approx(best, abs=1e-6)

    def test_class_gating(self):
        m = box_mask(10, 10, 0, 5, 0, 5)[None]
        res = associate(m, ["chair"], m.clone(), ["person"])
        assert res == Association([], [0], [0])
        # A perfect cross-class overlap does not steal a weaker same-class match.
        dets = torch.stack([box_mask(10, 10, 0, 5, 0, 5), box_mask(10, 10, 5, 10, 5, 10)])
        models = torch.stack([box_mask(10, 10, 0, 5, 0, 5), box_mask(10, 10, 1, 5, 0, 5)])
        res = associate(dets, ["person", "chair"], models, ["chair", "person"])
        assert res.matches == [(0, 1)] and res.unmatched_dets == [1] and res.unmatched_models == [0]

    def test_threshold(self):
        iou = torch.tensor([[0.29]])
        assert associate_iou(iou, ["chair"], ["chair"], 0.3).matches == []
        assert associate_iou(iou, ["chair"], ["chair"], 0.2).matches == [(0, 0)]
        assert associate_iou(torch.tensor([[0.3]]), ["chair"], ["chair"], 0.3).matches == [(0, 0)]  # inclusive
        assert associate_iou(torch.tensor([[0.0]]), ["chair"], ["chair"], 0.0).matches == []  # never on no overlap

    def test_gate_before_assignment(self):
        # Unconstrained Hungarian takes the cross pairs (0.45 + 0.40); the 0.40 pair is under the threshold, and
        # dropping it afterwards would leave detection 0 with its weaker model. Gating first gives (0, 0).
        iou = torch.tensor([[0.50, 0.45], [0.40, 0.0]])
        res = associate_iou(iou, ["chair", "chair"], ["chair", "chair"], 0.42)
        assert res.matches == [(0, 0)] and res.unmatched_dets == [1] and res.unmatched_models == [1]
        res = associate_iou(iou, ["chair", "chair"], ["chair", "chair"], 0.3)
        assert res.matches == [(0, 1), (1, 0)]

    def test_empty_inputs(self):
        z = torch.zeros(0, 6, 7, dtype=torch.bool)
        m = random_masks(3, 6, 7)
        assert associate(z, [], m, ["chair"] * 3) == Association([], [], [0, 1, 2])
        assert associate(m, ["chair"] * 3, z, []) == Association([], [0, 1, 2], [])
        assert associate(z, [], z, []) == Association([], [], [])
        matches, unmatched_dets, unmatched_models = associate(m, ["a", "b", "c"], m, ["a", "b", "c"])
        assert matches == [(0, 0), (1, 1), (2, 2)] and unmatched_dets == [] and unmatched_models == []

    def test_bad_input(self):
        m = random_masks(2)
        with pytest.raises(ValueError, match="det_classes: expected 2 names"):
            associate(m, ["chair"], m, ["chair", "chair"])
        with pytest.raises(ValueError, match="model_classes: expected 2 names"):
            associate(m, ["chair"] * 2, m, ["chair"])
        with pytest.raises(ValueError, match="iou_threshold"):
            associate(m, ["chair"] * 2, m, ["chair"] * 2, iou_threshold=1.5)
        with pytest.raises(ValueError, match=r"iou: expected shape \[2, 1\]"):
            associate_iou(torch.zeros(2, 2), ["a", "b"], ["a"])
        with pytest.raises(ValueError, match="iou: expected finite"):
            associate_iou(torch.tensor([[float("nan")]]), ["a"], ["a"])
