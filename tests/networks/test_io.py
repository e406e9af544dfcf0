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


def _lightning_checkpoint(tmp_path, net, name="deepsdf", run_config=None):
    from objmap.networks.io import net_spec

    payload = {
        "pytorch-lightning_version": "2.6.6",
        "epoch": 3,
        "global_step": 40,
        "state_dict": {f"net.{k}": v for k, v in net.state_dict().items()} | {"latents.weight": torch.zeros(5, 4)},
        "objmap": {"net": name, **net_spec(net), "train_seconds": 90.0, "metrics": {"val/chamfer_l1": 0.0123}},
    }
    if run_config is not None:
        payload["objmap"]["run_config"] = run_config
    path = tmp_path / "run" / "checkpoints" / "last.ckpt"
    path.parent.mkdir(parents=True)
    torch.save(payload, path)
    return path


def test_lightning_checkpoint_loads_as_its_network(tmp_path):
    net = _net()
    ckpt = _lightning_checkpoint(tmp_path, net)
    x = torch.randn(7, 3)
    assert torch.equal(load_weights(ckpt, "deepsdf")(x), net(x))
    with pytest.raises(WeightsError, match="holds the 'deepsdf' network, expected 'nocs'"):
        load_weights(ckpt, "nocs")


def test_export_writes_weights_and_a_model_card(tmp_path):
    import json

    from objmap.training.export import export_checkpoint

    net = _net()
    ckpt = _lightning_checkpoint(tmp_path, net)
    (ckpt.parent.parent / "config.yaml").write_text("data:\n  root: null\nseed: 0\n")
    ev = tmp_path / "eval.json"
    ev.write_text(json.dumps({"metrics": {"full": {"chamfer_l1": {"mean": 0.0068}}}}))
    out = export_checkpoint(ckpt, "deepsdf", tmp_path / "deepsdf.pt", ev, command="python train.py experiment=x")
    loaded, meta = load_weights(out, "deepsdf", with_meta=True)
    x = torch.randn(7, 3)
    assert torch.equal(loaded(x), net(x))
    assert meta["epoch"] == 3 and meta["train_seconds"] == 90.0 and meta["val_metrics"]["val/chamfer_l1"] == 0.0123
    card = (tmp_path / "deepsdf.md").read_text()
    assert "python train.py experiment=x" in card and "1.5 min" in card
    assert "| val/chamfer_l1 | 0.0123 |" in card and "0.0068" in card


def test_export_of_a_copied_checkpoint_needs_its_run_config(tmp_path):
    """A checkpoint copied out of its run folder, without the run config inside, is refused (its card would
    not know the data the weights saw) until ``config=`` names the run's file; one written by a module given
    its ``run_config`` (as ``train.py`` does) carries it and exports anywhere."""
    import shutil

    from objmap.training.export import export_checkpoint

    net = _net()
    ckpt = _lightning_checkpoint(tmp_path, net)
    run_config = tmp_path / "run_config.yaml"
    run_config.write_text("data:\n  root: null\nseed: 7\n")
    moved = tmp_path / "copies" / "ckpts" / "last.ckpt"
    moved.parent.mkdir(parents=True)
    shutil.copy(ckpt, moved)
    with pytest.raises(WeightsError, match="no run config in the checkpoint.*pass config="):
        export_checkpoint(moved, "deepsdf", tmp_path / "a.pt")
    assert not (tmp_path / "a.pt").exists() and not (tmp_path / "a.md").exists()
    with pytest.raises(WeightsError, match="config: no run config at"):
        export_checkpoint(moved, "deepsdf", tmp_path / "a.pt", config=tmp_path / "missing.yaml")
    export_checkpoint(moved, "deepsdf", tmp_path / "a.pt", config=run_config)
    assert "seed: 7" in (tmp_path / "a.md").read_text()

    carried = _lightning_checkpoint(tmp_path / "carried", net, run_config={"data": {"root": None}, "seed": 11})
    shutil.copy(carried, moved)
    export_checkpoint(moved, "deepsdf", tmp_path / "b.pt")
    assert "seed: 11" in (tmp_path / "b.md").read_text()


def test_model_card_names_the_real_models_and_their_licence(tmp_path):
    """A run whose caches hold real models (shape_seed -1) gets a card that counts them, names their folder
    and says under which terms (ModelNet: research use only); the validation cache of ``val_root`` is listed."""
    import json

    from objmap.training.export import export_checkpoint

    net = _net()
    ckpt = _lightning_checkpoint(tmp_path, net)
    mix, proc = tmp_path / "mix", tmp_path / "proc"
    files = [
        {"shape_seed": -1, "shape_folder": "/data/chairs/modelnet10/train", "file": "a.npz"},
        {"shape_seed": 4, "file": "b.npz"},
        {"shape_seed": -1, "shape_folder": "/data/chairs/modelnet10/train", "file": "c.npz"},
    ]
    for root, split, fs in ((mix, "train", files), (proc, "val", [{"shape_seed": 7, "file": "v.npz"}])):
        d = root / "deepsdf" / split
        d.mkdir(parents=True)
        manifest = {"task": "deepsdf", "split": split, "config": {}, "config_hash": "h", "files": fs}
        (d / "manifest.json").write_text(json.dumps({**manifest, "counts": {"samples": 10}}))
    (ckpt.parent.parent / "config.yaml").write_text(
        f"data:\n  root: {mix}\n  split: train\n  val_split: val\n  val_root: {proc}\nseed: 0\n"
    )
    export_checkpoint(ckpt, "deepsdf", tmp_path / "deepsdf.pt")
    card = (tmp_path / "deepsdf.md").read_text()
    assert "2 real models from /data/chairs/modelnet10/train and 1 procedural chairs (seeds 4-4)" in card
    assert "research use only" in card and "real chair models and the procedural chair world" in card
    assert "`deepsdf/val` cache (proc), 1 shapes (seeds 7-7)" in card


def test_a_bare_file_name_is_a_shipped_file_from_any_folder(tmp_path, monkeypatch):
    """``mapper.weights.completion=completion.pt`` from another folder: the shipped file; a file of that name in
    the working folder wins; a missing bare name and a path with a folder are left as they are (and named)."""
    from objmap.networks.io import default_weights, resolve_weights

    monkeypatch.chdir(tmp_path)
    shipped = default_weights("deepsdf")
    assert resolve_weights("deepsdf.pt", "deepsdf") == shipped
    assert resolve_weights(None, "deepsdf") == shipped
    assert resolve_weights("sub/deepsdf.pt", "deepsdf") == tmp_path.joinpath("sub/deepsdf.pt").relative_to(tmp_path)
    local = save_weights(tmp_path / "deepsdf.pt", _net(), "deepsdf", {})
    assert resolve_weights("deepsdf.pt", "deepsdf").resolve() == local.resolve()
    with pytest.raises(WeightsError, match=r"^nope\.pt: no such weights file"):
        load_weights("nope.pt", "deepsdf")
