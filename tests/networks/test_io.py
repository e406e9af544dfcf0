"""Weights files: round trip, and a clear error for a missing, corrupt or mismatched file."""

from __future__ import annotations

import pytest
import torch

from objmap.networks.blocks import MLP
from objmap.networks.io import WeightsError, load_weights, save_weights


def _net():
    torch.manual_seed(0)
    return MLP(3, 16, 1, n_layers=3, skip_at=[1])


def test_round_trip_restores_outputs_and_meta(tmp_path):
    net = _net()
    path = save_weights(tmp_path / "w.pt", net, "deepsdf", {"val": 0.5})
    loaded, meta = load_weights(path, "deepsdf", with_meta=True)
    x = torch.randn(10, 3)
    assert torch.equal(loaded(x), net(x))
    assert meta == {"val": 0.5}
    assert not any(p.requires_grad for p in loaded.parameters()) and not loaded.training


def test_missing_file_names_it(tmp_path):
    with pytest.raises(WeightsError, match=r"nope\.pt: no such weights file"):
        load_weights(tmp_path / "nope.pt", "deepsdf")


def test_corrupt_file_names_it(tmp_path):
    path = tmp_path / "bad.pt"
    path.write_bytes(b"not a torch file at all")
    with pytest.raises(WeightsError, match=r"bad\.pt: not a readable objmap weights file"):
        load_weights(path, "deepsdf")


def test_truncated_file_is_an_error(tmp_path):
    path = save_weights(tmp_path / "w.pt", _net(), "deepsdf")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(WeightsError, match="not a readable"):
        load_weights(path, "deepsdf")


def test_other_network_is_refused_with_the_fix(tmp_path):
    path = save_weights(tmp_path / "w.pt", _net(), "nocs")
    with pytest.raises(WeightsError, match=r"holds the 'nocs' network, expected 'deepsdf'"):
        load_weights(path, "deepsdf")


def test_tensor_shape_mismatch_is_reported(tmp_path):
    path = save_weights(tmp_path / "w.pt", _net(), "deepsdf")
    payload = torch.load(path, weights_only=True)
    payload["config"]["hidden"] = 8  # the file's tensors no longer fit the network its config builds
    torch.save(payload, path)
    with pytest.raises(WeightsError, match=r"shape mismatch layers\.0\.weight: file \(16, 3\) vs net \(8, 3\)"):
        load_weights(path, "deepsdf")


def test_missing_tensors_are_reported(tmp_path):
    path = save_weights(tmp_path / "w.pt", _net(), "deepsdf")
    payload = torch.load(path, weights_only=True)
    del payload["state_dict"]["layers.2.bias"]
    torch.save(payload, path)
    with pytest.raises(WeightsError, match=r"missing \['layers\.2\.bias'\]"):
        load_weights(path, "deepsdf")


def test_unknown_name_is_a_value_error(tmp_path):
    with pytest.raises(ValueError, match="name: expected one of"):
        save_weights(tmp_path / "w.pt", _net(), "resnet")
