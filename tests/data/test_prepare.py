"""Training-set generation and caches (objmap.data.prepare) and their datasets (objmap.data.training_sets).

Tiny configs (two shapes, a few samples, coarse chair meshes) so the whole file runs in seconds.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from objmap.data.frame import DataError
from objmap.data.prepare import (
    FORMAT_VERSION,
    CompletionConfig,
    DeepSdfConfig,
    NocsConfig,
    config_hash,
    main,
    prepare,
    task_dir,
)
from objmap.data.training_sets import CompletionDataset, NocsDataset, SdfSamplesDataset
from objmap.world.shapes.chairs import chair_split, make_chair

VOXEL = 1.0 / 96  # coarse chair meshes: fast to build, faceting error ~ VOXEL / 2

NOCS = NocsConfig(limit=2, samples_per_shape=2, n_points=256, mesh_voxel=VOXEL, outlier_fraction=0.2)
SDF = DeepSdfConfig(limit=2, n_points=3000, mesh_voxel=VOXEL)
COMPLETION = CompletionConfig(
    limit=2, samples_per_shape=3, view_pool=6, min_views=1, max_views=5, resolution=32, n_query=2000, mesh_voxel=VOXEL
)


def _load(directory: Path) -> dict[str, dict[str, np.ndarray]]:
    out = {}
    for f in sorted(directory.glob("shape_*.npz")):
        with np.load(f) as z:
            out[f.name] = {k: z[k] for k in z.files}
    return out


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    r = tmp_path_factory.mktemp("cache")
    for cfg in (NOCS, SDF, COMPLETION):
        prepare(cfg, r)
    return r


@pytest.fixture(scope="module")
def chairs():
    return {seed: make_chair(seed) for seed in chair_split("train")[:2]}  # SDF only: no mesh built


# ------------------------------------------------------------------------------------------------ nocs
class TestNocs:
    def test_canonical_is_exact(self, root, chairs):
        for a in _load(task_dir(root, "nocs", "train")).values():
            for i in range(len(a["R"])):
                v = a["valid"][i]
                inl = v & ~a["is_outlier"][i]
                x = a["points"][i].astype(np.float64)
                mapped = (x - a["t"][i]) @ a["R"][i] / a["s"][i]
                err = np.abs(mapped - a["canonical"][i])
                assert err[inl].max() < 1e-4
                sdf = chairs[int(a["shape_seed"])].sdf(torch.as_tensor(a["canonical"][i][inl], dtype=torch.float64))
                assert sdf.abs().max().item() < VOXEL  # on the mesh, within its faceting error
                assert (~v).sum() == 0 or np.all(a["points"][i][~v] == 0)

    def test_outliers(self, root, chairs):
        far = []
        for a in _load(task_dir(root, "nocs", "train")).values():
            n_valid, n_out = a["valid"].sum(1), a["is_outlier"].sum(1)
            assert np.all(n_out == np.round(NOCS.outlier_fraction * n_valid))
            assert not np.any(a["is_outlier"] & ~a["valid"])
            chair = chairs[int(a["shape_seed"])]
            for i in range(len(a["R"])):
                can = torch.as_tensor(a["canonical"][i][a["is_outlier"][i]], dtype=torch.float64)
                far.append(chair.sdf(can).abs().numpy())
        # outliers are off the surface (a few land on it by chance)
        assert np.mean(np.concatenate(far) > 2 * VOXEL) > 0.7

    def test_pose(self, root):
        for a in _load(task_dir(root, "nocs", "train")).values():
            R = a["R"]
            assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-9)
            assert np.allclose(np.linalg.det(R), 1.0)
            assert np.all((a["s"] >= NOCS.scale_min) & (a["s"] <= NOCS.scale_max))
            assert np.all(a["t"][:, 2] > 0)  # in front of the camera

    def test_dataset(self, root):
        ds = NocsDataset(root, "train", config=NOCS)
        assert len(ds) == 2 * NOCS.samples_per_shape
        item = ds[3]
        assert item["points"].shape == (NOCS.n_points, 3) and item["canonical"].shape == (NOCS.n_points, 3)
        assert item["valid"].dtype == torch.bool and item["R"].shape == (3, 3) and item["s"].shape == ()
        assert int(item["shape_index"]) == 1 and int(item["shape_seed"]) == chair_split("train")[1]


# ------------------------------------------------------------------------------------------------ deepsdf
class TestDeepSdf:
    def test_sdf_exact_and_near_surface(self, root, chairs):
        for a in _load(task_dir(root, "deepsdf", "train")).values():
            chair = chairs[int(a["shape_seed"])]
            ref = chair.sdf(torch.as_tensor(a["points"], dtype=torch.float64)).numpy()
            assert np.abs(ref - a["sdf"]).max() < 1e-6
            kind = a["kind"]
            assert abs(np.mean(kind == 2) - SDF.uniform_fraction) < 0.01
            # |sdf| <= |perturbation| (the surface sample is that far), so a few sigma bounds it
            for k, var in ((0, SDF.sigma2_coarse), (1, SDF.sigma2_fine)):
                d = np.abs(a["sdf"][kind == k])
                assert d.max() < 5 * np.sqrt(var) + VOXEL
                assert np.median(d) < 1.5 * np.sqrt(var)
            assert np.median(np.abs(a["sdf"][kind == 1])) < np.median(np.abs(a["sdf"][kind == 0]))

    def test_dataset_balanced(self, root):
        ds = SdfSamplesDataset(root, "train", n_points_per_item=500, config=SDF)
        assert len(ds) == 2
        item = ds[1]
        assert item["points"].shape == (500, 3) and item["sdf"].shape == (500,)
        assert (item["sdf"] < 0).sum() == 250 and int(item["shape_index"]) == 1


# ------------------------------------------------------------------------------------------------ completion
def _zero_crossings(tsdf: np.ndarray, weight: np.ndarray, size: float) -> np.ndarray:
    """Linearly interpolated sign changes between observed neighbours inside the truncation band."""
    R = tsdf.shape[0]
    vs = size / R
    out = []
    for ax in range(3):
        a = np.take(tsdf, np.arange(R - 1), ax)
        b = np.take(tsdf, np.arange(1, R), ax)
        ok = (np.take(weight, np.arange(R - 1), ax) > 0) & (np.take(weight, np.arange(1, R), ax) > 0)
        ok &= (a > 0) != (b > 0)
        ok &= (np.abs(a) < 1) & (np.abs(b) < 1)
        idx = np.argwhere(ok).astype(np.float64)
        f = a[ok] / (a[ok] - b[ok])
        idx[:, ax] += f
        out.append(-size / 2 + (idx + 0.5) * vs)
    return np.concatenate(out)


class TestCompletion:
    def test_tsdf_zero_crossing_on_surface(self, root, chairs):
        vs = COMPLETION.volume_size / COMPLETION.resolution
        for a in _load(task_dir(root, "completion", "train")).values():
            chair = chairs[int(a["shape_seed"])]
            for j in range(len(a["n_views"])):
                zc = _zero_crossings(a["tsdf"][j].astype(np.float32), a["weight"][j], COMPLETION.volume_size)
                assert len(zc) > 50
                d = chair.sdf(torch.as_tensor(zc)).abs().numpy()
                assert np.median(d) < 0.5 * vs and np.quantile(d, 0.9) < vs

    def test_tsdf_at_visible_surface(self, root, chairs):
        """Surface points seen in front of observed free space read |tsdf * trunc| < a voxel."""
        vs = COMPLETION.volume_size / COMPLETION.resolution
        from objmap.fusion.tsdf import tsdf_sample

        checked = 0
        for a in _load(task_dir(root, "completion", "train")).values():
            chair = chairs[int(a["shape_seed"])]
            pts = torch.as_tensor(a["points"][a["points"].shape[0] // 2 :], dtype=torch.float64)  # near-surface
            pts.requires_grad_(True)
            sdf = chair.sdf(pts)
            (grad,) = torch.autograd.grad(sdf.sum(), pts)
            pts, sdf = pts.detach(), sdf.detach()
            surf = pts - sdf[:, None] * grad  # one Newton step onto the surface
            front = surf + 1.5 * vs * grad
            for j in range(len(a["n_views"])):
                tsdf = torch.as_tensor(a["tsdf"][j].astype(np.float32))
                w = torch.as_tensor(a["weight"][j].astype(np.float32))
                t_s, w_s = tsdf_sample(tsdf, w, surf.float(), COMPLETION.volume_size)
                t_f, w_f = tsdf_sample(tsdf, w, front.float(), COMPLETION.volume_size)
                seen = (w_s > 0.99) & (w_f > 0.99) & (t_f > 0.2) & (t_f < 0.99)
                if seen.sum() < 20:
                    continue
                err = (t_s[seen] * float(a["truncation"])).abs()
                assert np.quantile(err.numpy(), 0.9) < vs
                checked += 1
        assert checked >= 3

    def test_occupancy_and_views(self, root, chairs):
        for a in _load(task_dir(root, "completion", "train")).values():
            chair = chairs[int(a["shape_seed"])]
            occ = chair.occupancy(torch.as_tensor(a["points"], dtype=torch.float64)).numpy()
            assert np.array_equal(occ, a["occ"]) and 0.02 < occ.mean() < 0.9
            n = a["n_views"]
            assert np.all((n >= 1) & (n <= 10) & (n >= COMPLETION.min_views) & (n <= COMPLETION.max_views))
            assert np.array_equal((a["view_ids"] >= 0).sum(1), n)
            assert a["tsdf"].dtype == np.float16 and a["tsdf"].shape[1:] == (COMPLETION.resolution,) * 3

    def test_dataset_shares_shape_index(self, root):
        ds = CompletionDataset(root, "train", n_points=512, config=COMPLETION)
        assert len(ds) == 2 * COMPLETION.samples_per_shape
        idx = [int(ds[i]["shape_index"]) for i in range(len(ds))]
        assert idx == [0] * COMPLETION.samples_per_shape + [1] * COMPLETION.samples_per_shape
        item = ds[0]
        assert item["tsdf"].shape == (32, 32, 32) and item["points"].shape == (512, 3) and item["occ"].shape == (512,)


# ------------------------------------------------------------------------------------------------ caches
class TestCache:
    def test_manifest(self, root):
        m = json.loads((task_dir(root, "nocs", "train") / "manifest.json").read_text())
        assert m["format_version"] == FORMAT_VERSION and m["config_hash"] == config_hash(NOCS)
        assert m["counts"] == {"shapes": 2, "samples": 4}
        assert [f["file"] for f in m["files"]] == ["shape_00000.npz", "shape_00001.npz"]
        assert m["config"]["outlier_fraction"] == NOCS.outlier_fraction and "objmap_version" in m

    def test_same_seeds_same_arrays_and_resume(self, root, tmp_path):
        again = prepare(NOCS, tmp_path)
        assert again["generated"] == 2
        a, b = _load(task_dir(root, "nocs", "train")), _load(task_dir(tmp_path, "nocs", "train"))
        assert a.keys() == b.keys()
        for name in a:
            for k in a[name]:
                assert np.array_equal(a[name][k], b[name][k]), (name, k)
        resumed = prepare(NOCS, tmp_path)
        assert resumed["generated"] == 0 and resumed["skipped"] == 2
        other = prepare(dataclasses.replace(NOCS, seed=1), tmp_path)  # other settings: regenerated
        assert other["generated"] == 2
        c = _load(task_dir(tmp_path, "nocs", "train"))
        assert not np.array_equal(c["shape_00000.npz"]["points"], a["shape_00000.npz"]["points"])

    def test_missing_and_stale(self, root, tmp_path):
        with pytest.raises(DataError, match=r"python -m objmap.data.prepare task=nocs out="):
            NocsDataset(tmp_path, "train")
        with pytest.raises(DataError, match=r"stale.*outlier_fraction.*python -m objmap.data.prepare task=nocs"):
            NocsDataset(root, "train", config=dataclasses.replace(NOCS, outlier_fraction=0.3))
        NocsDataset(root, "train", config=dataclasses.replace(NOCS, limit=1, workers=2))  # not in the hash
        # an old format, and an interrupted run (no manifest)
        d = task_dir(tmp_path, "deepsdf", "train")
        d.mkdir(parents=True)
        with pytest.raises(DataError, match="incomplete.*task=deepsdf"):
            SdfSamplesDataset(tmp_path, "train", 10)
        (d / "manifest.json").write_text(json.dumps({"task": "deepsdf", "format_version": FORMAT_VERSION - 1}))
        with pytest.raises(DataError, match="stale.*format version.*task=deepsdf"):
            SdfSamplesDataset(tmp_path, "train", 10)


class TestCli:
    def _run(self, *args: str, cwd: Path) -> subprocess.CompletedProcess:
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        cmd = [sys.executable, "-m", "objmap.data.prepare", *args]
        return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=120)

    def test_cli_generates(self, tmp_path):
        r = self._run(
            "task=nocs", "out=tmp", "limit=1", "samples_per_shape=1", "n_points=64", f"mesh_voxel={VOXEL}", cwd=tmp_path
        )
        assert r.returncode == 0, r.stderr
        m = json.loads((tmp_path / "tmp" / "nocs" / "train" / "manifest.json").read_text())
        assert m["counts"] == {"shapes": 1, "samples": 1} and m["config"]["n_points"] == 64
        assert len(NocsDataset(tmp_path / "tmp", "train")) == 1

    def test_cli_rejects_unknown_key(self, tmp_path):
        r = self._run("task=nocs", "out=tmp", "n_pionts=64", cwd=tmp_path)
        assert r.returncode != 0 and "unknown key 'n_pionts'" in r.stderr and "n_points" in r.stderr
        assert not (tmp_path / "tmp").exists()

    def test_main_rejects_bad_arguments(self, tmp_path, capsys):
        assert main(["task=sdf", f"out={tmp_path}"]) != 0
        assert "unknown task 'sdf'" in capsys.readouterr().err
        assert main(["task=nocs", f"out={tmp_path}", "limit=abc"]) != 0
        assert "limit" in capsys.readouterr().err
        assert main(["task=completion", f"out={tmp_path}", "max_views=20"]) != 0
        assert "max_views" in capsys.readouterr().err
        assert main(["task=deepsdf", f"out={tmp_path}", "split=dev"]) != 0
        assert "split" in capsys.readouterr().err
        assert not any(tmp_path.iterdir())
