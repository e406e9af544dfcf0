"""The reconstruction benchmark: free space from a TSDF against an analytic plane, the code fit, a tiny run."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from objmap.bench.reconstruction import fit_code, free_space_points, main
from objmap.networks.io import load_weights

SCHEMA = {"benchmark", "quick", "command", "machine", "date", "n", "results", "paper"}


def test_free_space_of_a_plane_is_bounded_by_its_distance():
    R, size, trunc, x0 = 32, 1.1, 0.1, 0.05
    c = (torch.arange(R) + 0.5) * size / R - size / 2
    x = c[:, None, None].expand(R, R, R)
    obs = {
        "tsdf": ((x - x0) / trunc).clamp(-1, 1),  # a plane at x = x0 seen from +x
        "weight": (x > x0 - trunc).float(),
        "truncation": trunc,
        "volume_size": size,
    }
    pts, bound = free_space_points(obs, 500, 0, far=False)
    assert len(pts) == 500
    assert (pts[:, 0] > x0).all()  # in front of the surface only
    assert torch.allclose(bound, pts[:, 0] - x0, atol=1e-5)  # the distance to the plane
    assert (bound > 0.2 * trunc - 1e-6).all() and (bound < trunc).all()
    # with the far free space: half beyond the truncation band, unbounded; none behind the surface
    pts, bound = free_space_points(obs, 500, 0)
    far = torch.isinf(bound)
    assert len(pts) == 500 and int(far.sum()) == 250 and (pts[far, 0] >= x0 + trunc - 1e-6).all()
    assert torch.allclose(bound[~far], pts[~far, 0] - x0, atol=1e-5) and (pts[:, 0] > x0).all()
    unseen = {**obs, "weight": torch.zeros_like(obs["weight"])}
    assert len(free_space_points(unseen, 500, 0)[0]) == 0  # nothing observed, no free space


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rec")
    argv = [f"root={tmp / 'cache'}", f"out={tmp / 'out'}", "limit=1", "views=1,3", "n_iou=2000", "deepsdf_iters=20"]
    assert main(argv + ["profile=proc32"]) == 0  # the 32³ F1 (the default profile's 64³ is tested below)
    return tmp


def test_ours_is_the_mappers_f1_with_its_estimator_settings(run):
    """By default ``ours`` is the F1 and the z1 prior of infer.py's default profile, fused at that F1's
    resolution; ``profile=proc32`` gives the 32³ F1 and its prior; ``lambda_z1=`` given here wins."""
    from objmap.pipeline.run import compose_infer

    proc32 = json.loads((run / "out/results.json").read_text())["n"]
    mapper = compose_infer(["profile=proc32"]).mapper
    assert (proc32["lambda_z1"], proc32["completion_weights"]) == (
        mapper.estimator.lambda_z1,
        mapper.weights.completion,
    )
    out = run / "default"
    argv = [f"root={run / 'cache'}", f"out={out}", "limit=1", "views=1", "n_iou=2000", "methods=tsdf,ours"]
    assert main(argv) == 0
    doc = json.loads((out / "results.json").read_text())
    n, default, default_row = doc["n"], compose_infer([]).mapper, doc["results"]["per_shape"][0]
    assert (n["lambda_z1"], n["completion_weights"]) == (default.estimator.lambda_z1, default.weights.completion)
    res = load_weights(default.weights.completion, "completion").resolution
    assert res != 32 and (run / f"cache/bench/reconstruction/views-1_res{res}").is_dir()
    assert main(argv + ["lambda_z1=2.5", f"out={run / 'given'}"]) == 0
    assert json.loads((run / "given/results.json").read_text())["n"]["lambda_z1"] == 2.5
    # without ours the volumes are still the profile's F1's: the TSDF of the 64³ cache, not of the 32³ one
    tsdf = [f"root={run / 'cache'}", "limit=1", "views=1", "n_iou=2000", "methods=tsdf"]
    assert main(tsdf + [f"out={run / 't64'}"]) == 0 and main(tsdf + [f"out={run / 't32'}", "profile=proc32"]) == 0
    t64, t32 = (json.loads((run / f"{d}/results.json").read_text())["results"]["per_shape"][0] for d in ("t64", "t32"))
    assert t64["views_1"]["tsdf"] == default_row["views_1"]["tsdf"] != t32["views_1"]["tsdf"]


def test_a_tiny_run_writes_every_method(run):
    doc = json.loads((run / "out/results.json").read_text())
    assert set(doc) == SCHEMA and doc["benchmark"] == "reconstruction" and doc["n"]["shapes"] == 1
    for k in (1, 3):
        r = doc["results"][f"views_{k}"]
        assert set(r) == {"tsdf", "deepsdf", "conet", "ours", "ours_z0"}  # every method asked for
        for m in r.values():
            assert 0.0 <= m["iou"] <= 1.0 and m["n_shapes"] == 1
            assert m["completeness"] is None or m["completeness"] > 0
    (row,) = doc["results"]["per_shape"]
    assert set(row["views_1"]) == {"tsdf", "deepsdf", "conet", "ours", "ours_z0"}
    assert (run / "out/plot.png").read_bytes().startswith(b"\x89PNG")
    assert "| views |" in (run / "out/results.md").read_text()


def test_the_code_fit_lowers_its_cost(run):
    (f,) = sorted((run / "cache/bench/reconstruction/views-1_3/completion/test").glob("shape_*.npz"))
    with np.load(f) as z:
        j = list(z["n_views"]).index(1)
        obs = {
            "tsdf": torch.from_numpy(z["tsdf"][j].astype(np.float32)),
            "weight": torch.from_numpy(z["weight"][j].astype(np.float32)),
            "cloud": torch.from_numpy(z["cloud"][j]),
            "cloud_valid": torch.from_numpy(z["cloud_valid"][j]),
            "truncation": float(z["truncation"]),
            "volume_size": float(z["volume_size"]),
        }
    net = load_weights(None, "completion").eval()
    with torch.no_grad():
        feats = net.encode(obs["tsdf"][None], obs["weight"][None])
        z1, info = fit_code(net, feats, obs)
    assert torch.isfinite(z1).all() and z1.abs().sum() > 0
    costs = info.cost_history[torch.isfinite(info.cost_history)]
    assert costs[-1] < costs[0]
    empty = {**obs, "cloud_valid": torch.zeros_like(obs["cloud_valid"])}
    z0, none = fit_code(net, feats, empty)
    assert none is None and (z0 == 0).all()  # nothing observed: no fit, the prior's code
    # the estimator's prior weight (lambda_z1=...): a much heavier prior keeps the code near zero
    from objmap.tracking.objects import ObjectEstimatorConfig

    with torch.no_grad():
        z_heavy, _ = fit_code(net, feats, obs, ObjectEstimatorConfig(lambda_z1=1e4))
    assert 0 < z_heavy.norm() < 0.1 * z1.norm()


def test_a_stopped_run_resumes_from_its_rows(run, capsys):
    """Every shape's row is checkpointed: ``resume=true`` keeps the rows already written (a value planted in
    one is reported unchanged, so that shape was not evaluated again) and evaluates the others as a fresh run
    does; rows of other settings are refused in one line; without ``resume`` the run starts afresh."""
    out = run / "resume"
    argv = [f"root={run / 'cache'}", f"out={out}", "limit=2", "views=1,3", "n_iou=2000", "methods=tsdf"]
    assert main(argv) == 0
    fresh = json.loads((out / "results.json").read_text())["results"]["per_shape"]
    assert len(fresh) == 2
    doc = json.loads((out / "rows.json").read_text())
    assert [r["shape"] for r in doc["rows"]] == [r["shape"] for r in fresh]
    doc["rows"] = doc["rows"][:1]  # stopped after the first shape ...
    doc["rows"][0]["views_1"]["tsdf"]["iou"] = 0.123456  # ... whose row is marked
    (out / "rows.json").write_text(json.dumps(doc))
    assert main(argv + ["resume=true"]) == 0
    got = json.loads((out / "results.json").read_text())["results"]
    assert got["per_shape"][0]["views_1"]["tsdf"]["iou"] == 0.123456  # kept, not evaluated again
    assert got["per_shape"][1] == fresh[1]  # the rest evaluated as before
    mean = (0.123456 + fresh[1]["views_1"]["tsdf"]["iou"]) / 2
    assert got["views_1"]["tsdf"]["iou"] == pytest.approx(mean)  # the means over the kept and the new rows
    capsys.readouterr()
    assert main([a for a in argv if not a.startswith("n_iou")] + ["n_iou=3000", "resume=true"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "rows.json: written by an evaluation with other settings (n_iou" in err[0]
    assert main(argv) == 0  # no resume: evaluated afresh
    again = json.loads((out / "results.json").read_text())["results"]["per_shape"]
    assert again == fresh


@pytest.mark.parametrize(
    "argv, match",
    [
        (["methods=tsdf,icp"], r"methods: expected some of tsdf,deepsdf,conet,ours"),
        (["views=0"], r"views: expected integers >= 1"),
        (["limit=x"], r"limit: expected an integer >= 1"),
        (["quick=ture"], r"quick: expected true or false"),
        (["colour=red"], r"unknown key 'colour'"),
        (["lambda_z1=-1"], r"lambda_z1: expected a number > 0"),
        (["lambda_z1=nan"], r"lambda_z1: expected a number > 0"),
        (["fused_weight=-1"], r"fused_weight: expected a number >= 0"),
        (["profile=nope"], r"profile=nope: .*profile/nope.*Available options in 'profile': .*clean64"),
    ],
)
def test_bad_arguments_are_one_line(argv, match, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("objmap.bench.reconstruction: error: ")
    assert __import__("re").search(match, err[0])


def test_the_cache_folder_names_a_volume_resolution_other_than_32(tmp_path):
    """A 64³ F1 is benchmarked on 64³ volumes, cached apart from the 32³ ones (whose folder is unchanged)."""
    from objmap.bench.reconstruction import cache_root

    assert cache_root(tmp_path, None, (1, 3)) == tmp_path / "bench/reconstruction/views-1_3"
    assert cache_root(tmp_path, None, (1, 3), 64) == tmp_path / "bench/reconstruction/views-1_3_res64"
    assert cache_root(tmp_path, "a/b", (1,), 64).parent == tmp_path / "bench/reconstruction/views-1_res64"
