r"""Shape completion on the held-out test chairs: :math:`F_1`, the ConvONet-style baseline and the raw TSDF.

A test cache holds, per shape, one fused observation per view count (``python -m objmap.data.prepare
task=completion out=ROOT split=test limit=50 views=1,2,5,10``). For every observation three reconstructions
are compared with the ground-truth chair (:func:`~objmap.world.shapes.chairs.make_chair` of the shape's seed, or
for a cache of real models, ``shapes=DIR``, the repaired model, :func:`~objmap.data.prepare.entry_shape`):

- ``completion``: :math:`F_1` with :math:`z_1 = 0` (the mapper's starting code), occupancy ``logit > 0``;
- ``conet``: the ConvONet-style baseline from the same views' partial point cloud;
- ``tsdf``: the fused volume itself, occupied where observed (trilinear weight > 0) and ``tsdf < 0``
  (trilinear, :func:`~objmap.fusion.sampling.tsdf_sample`); its mesh is the observed zero level
  (:func:`~objmap.fusion.meshing.tsdf_extract_mesh`).

Metrics, as the paper defines them (Sec. IV-A):

- ``iou``: volumetric IoU from ``n_iou`` (100k) points uniform in the ground-truth bounding box, inside or
  outside from the chair's exact SDF;
- ``chamfer_l1`` = (``accuracy`` + ``completeness``) / 2 from ``n_surface`` (100k) surface samples each way,
  nearest neighbours by KD-tree: ``accuracy`` the mean distance from the reconstruction to the truth,
  ``completeness`` from the truth to the reconstruction (the definitions of
  :func:`~objmap.metrics.surface.chamfer_l1`; here the ground truth's samples and KD-tree are built once per
  shape and reused by the 12 reconstructions of that shape). The networks' meshes are marching cubes of the
  logits at level 0 on a ``mesh_resolution``:sup:`3` grid of the cube.

A reconstruction without surface (an empty mesh) has no Chamfer distance: it is left out of the Chamfer means
and counted in ``n_empty``; its IoU still counts.

Cost (measured, 5 test shapes x 4 view counts x 3 methods, one thread on a 2-core machine shared with ~5 other
jobs): ~50 s a shape, of which ~45% the 12 Chamfer distances (KD-tree queries, 100k points each way), ~40% the
networks (100k IoU points and the coarse-to-fine 64^3 mesh grid, ~80k points, per network and view count),
the rest the ground-truth mesh and occupancy. ``n_surface`` trades the Chamfer's sampling noise for time.
"""

from __future__ import annotations

import functools
import json
import math
import os
import time
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from objmap.data.prepare import entry_seed, entry_shape, read_manifest
from objmap.fusion.meshing import tsdf_extract_mesh
from objmap.geometry.meshing import occupancy_grid, occupancy_mesh  # re-export
from objmap.metrics.surface import KDTREE, chamfer_to_reference, occupancy_iou, tsdf_occupancy  # re-export
from objmap.world.shapes.chairs import make_chair

__all__ = [
    "METHODS",
    "KDTREE",
    "occupancy_iou",
    "occupancy_grid",
    "occupancy_mesh",
    "chamfer_to_reference",
    "tsdf_occupancy",
    "evaluate_completion",
]

METHODS = ("completion", "conet", "tsdf")


@functools.lru_cache(maxsize=4)
def _chair(seed: int):
    """The ground-truth chair with its mesh built (1-4 s a chair here), kept for repeated evaluations."""
    chair = make_chair(seed)
    _ = chair.mesh
    return chair


def _mean(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def _paired(rows: dict[str, dict[str, list]], methods: list[str]) -> dict:
    """Per-shape IoU of :math:`F_1` minus each other method's: mean, its standard error, shapes where F1 is
    better, shapes (the same points and shapes for every method, so the difference is paired)."""
    f1 = np.asarray(rows["completion"]["iou"])
    out = {}
    for m in methods:
        if m == "completion":
            continue
        d = f1 - np.asarray(rows[m]["iou"])
        se = float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else None
        out[f"completion_minus_{m}"] = {
            "iou_mean": float(d.mean()) if len(d) else None,
            "iou_se": se,
            "wins": int((d > 0).sum()),
            "n": int(len(d)),
        }
    return out


class _Checkpoint:
    """The per-shape rows of one evaluation in a JSON file (``{"settings": ..., "rows": [...]}``), rewritten
    atomically after every shape (a stopped run loses at most the shape it was on)."""

    def __init__(self, path: str | os.PathLike, settings: dict):
        self.path, self.settings = Path(path), json.loads(json.dumps(settings))
        self.rows: dict = {}
        if self.path.is_file():
            try:
                data = json.loads(self.path.read_text())
                saved, rows = data["settings"], data["rows"]
            except (OSError, ValueError, KeyError, TypeError) as e:
                raise ValueError(f"{self.path}: expected the rows of an earlier evaluation ({e}); remove it") from e
            if saved != self.settings:
                diff = sorted(k for k in set(saved) | set(self.settings) if saved.get(k) != self.settings.get(k))
                raise ValueError(
                    f"{self.path}: written by an evaluation with other settings ({', '.join(diff)}); remove it or "
                    "write elsewhere"
                )
            self.rows = {json.dumps(r["shape"]): r for r in rows}

    def done(self, key, views: tuple[int, ...], methods: list[str]) -> bool:
        row = self.rows.get(json.dumps(key))
        return row is not None and all(m in row.get(f"views_{n}", {}) for n in views for m in methods)

    def row(self, key) -> dict:
        return self.rows[json.dumps(key)]

    def add(self, row: dict) -> None:
        self.rows[json.dumps(row["shape"])] = row
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps({"settings": self.settings, "rows": list(self.rows.values())}, indent=1))
        os.replace(tmp, self.path)


@torch.no_grad()
def evaluate_completion(
    completion_net: torch.nn.Module | None,
    conet_net: torch.nn.Module | None,
    root: str | os.PathLike,
    split: str = "test",
    views: Iterable[int] = (1, 2, 5, 10),
    limit: int | None = None,
    n_iou: int = 100_000,
    n_surface: int = 100_000,
    mesh_resolution: int = 64,
    seed: int = 0,
    device: torch.device | str | None = None,
    progress: bool = False,
    extra: dict[str, Callable[[dict], Callable[[torch.Tensor], torch.Tensor]]] | None = None,
    rows_path: str | os.PathLike | None = None,
    settings: dict | None = None,
    pose_jitter: tuple[float, float, float] | None = None,
) -> dict:
    r"""IoU, Chamfer-L1 and completeness of :math:`F_1`, the ConvONet baseline and the raw TSDF per view count.

    Args:
        completion_net: a :class:`~objmap.networks.completion.CompletionNet` (``None``: skipped).
        conet_net: a :class:`~objmap.networks.completion.ConvONet` (``None``: skipped).
        root: the cache root holding ``completion/<split>`` built with ``views=1,2,5,10``.
        split: the split (``test``).
        views: view counts to evaluate (each must be in the cache's ``views``).
        limit: the first ``limit`` shapes (``None``: all).
        n_iou: uniform points in the ground-truth box for the IoU.
        n_surface: surface samples each way for the Chamfer distance.
        mesh_resolution: marching-cubes grid of the networks' meshes.
        seed: seed of the IoU points and of the surface samples.
        device: where the networks run (default: the device of their parameters).
        progress: print one line per shape.
        extra: more methods, evaluated the same way: name -> ``make(observation)`` returning a logit function
            of canonical points :math:`(N, 3)` -> :math:`(N,)` (inside where the logit is > 0; its mesh is the
            level 0 on the ``mesh_resolution`` grid). ``observation`` holds one view count's arrays of the
            cache: ``tsdf``, ``weight`` (float32 tensors), ``cloud`` :math:`(C, 3)`, ``cloud_valid``,
            ``n_views``, ``truncation`` and ``volume_size`` (canonical units).
        rows_path: a JSON file that checkpoints the evaluation shape by shape (a long run stopped and started
            again continues where it stopped): each shape's ``per_shape`` row is written to it (atomically)
            once the shape is done, and a shape whose row is already there, with every view count and method
            asked for, is not evaluated again. The file also holds the evaluation's settings (the
            arguments above and ``settings``); a file written with other settings is an error.
        settings: what else decides the results, for ``rows_path`` (e.g. the weights files).
        pose_jitter: ``(rotation_deg, translation, scale)``: also evaluate ``completion_jittered``, :math:`F_1`
            on each volume as the mapper fuses it, in a canonical frame off by a random similarity
            :math:`J: p \mapsto s R p + t` (:class:`~objmap.training.completion.PoseJitter` with these standard
            deviations, drawn per shape and view count from ``seed``; the volume resampled by
            :func:`~objmap.training.completion.jitter_volume`), read back at :math:`J p`: the shape it completes
            there, scored against the truth at :math:`p` (the pose error itself undone). The mapper's own
            errors are of this size (F_n + Umeyama: a median 5-6 degrees, 2-2.5% of the size, 2% in scale).

    Returns:
        ``{"views_<n>": {method: {"iou", "chamfer_l1", "completeness", "accuracy", "n_empty", "n_shapes"}}}``
        (plain floats and ints, means over shapes), ``"paired"`` (with :math:`F_1`: per view count and other
        method, the per-shape IoU difference ``completion_minus_<method>``: ``iou_mean``, ``iou_se`` (its
        standard error, ``None`` for one shape), ``wins``, ``n``) and ``"meta"`` (split, shapes, settings,
        seconds), and ``"per_shape"``: one entry a shape in the cache's order, ``{"shape": its key (a real
        model) or seed, "views_<n>": {method: {"iou", and where the mesh is not empty "chamfer_l1",
        "completeness", "accuracy"}}}``, so that two evaluations of the same cache can be compared shape by
        shape.

    Raises:
        objmap.data.frame.DataError: a missing or incomplete cache (the message names the command).
        ValueError: a view count the cache does not hold, or a ``rows_path`` written with other settings.
    """
    t0 = time.perf_counter()
    directory, manifest = read_manifest(root, "completion", split)
    views = tuple(int(v) for v in views)
    files = manifest["files"][: limit if limit is not None else None]
    size = float(manifest["config"]["volume_size"])
    nets = {"completion": completion_net, "conet": conet_net}
    for name, net in nets.items():
        if net is not None:
            net.eval()
            if not math.isclose(float(net.volume_size), size, rel_tol=1e-6):
                raise ValueError(f"{name}: the network covers a cube of {net.volume_size}, the cache's volumes {size}")
    extra = dict(extra or {})
    clash = sorted(set(extra) & set(METHODS))
    if clash:
        raise ValueError(f"extra: {clash} are built-in methods; give the extra methods other names")
    if pose_jitter is not None:
        from objmap.training.completion import PoseJitter, jitter_volume

        if completion_net is None:
            raise ValueError("pose_jitter: needs the completion network")
        if len(pose_jitter) != 3:
            raise ValueError(f"pose_jitter: expected (rotation_deg, translation, scale), got {pose_jitter!r}")
        jitter = PoseJitter(1.0, *(float(v) for v in pose_jitter))
        extra["completion_jittered"] = None  # built per observation below (its draw is the shape's)
    methods = [m for m in METHODS if m == "tsdf" or nets[m] is not None] + list(extra)
    keyed = {
        "root": str(root), "split": split, "views": list(views), "methods": methods, "n_iou": int(n_iou),
        "n_surface": int(n_surface), "mesh_resolution": int(mesh_resolution), "seed": int(seed),
        **({"pose_jitter": [float(v) for v in pose_jitter]} if pose_jitter is not None else {}),
        **(settings or {}),
    }  # fmt: skip
    checkpoint = _Checkpoint(rows_path, keyed) if rows_path is not None else None
    per_shape: list[dict] = []
    for si, f in enumerate(files):
        ts = time.perf_counter()
        key = f.get("shape_key", int(f["shape_seed"]))
        if checkpoint is not None and checkpoint.done(key, views, methods):
            per_shape.append(checkpoint.row(key))
            continue
        with np.load(directory / f["file"]) as z:
            a = {k: z[k] for k in ("tsdf", "weight", "n_views", "cloud", "cloud_valid", "shape_seed", "truncation")}
        have = [int(v) for v in a["n_views"]]
        missing = [n for n in views if n not in have]
        if missing:
            raise ValueError(
                f"views: {directory / f['file']} holds observations of {have} views, not {missing}; build the "
                f"cache with views=1,2,5,10"
            )
        chair = _chair(int(a["shape_seed"])) if "shape_key" not in f else entry_shape(manifest, f)
        gt_mesh = chair.mesh
        lo, hi = chair.bounds
        rng = np.random.default_rng([seed, entry_seed(f)])
        q = torch.as_tensor(rng.uniform(lo, hi, (n_iou, 3)))
        gt_occ = chair.occupancy(q)
        q = q.float()
        ref_pts, _ = trimesh.sample.sample_surface(gt_mesh, n_surface, seed=seed + 1)
        ref_tree = cKDTree(ref_pts, **KDTREE)
        shape_row: dict = {"shape": key}
        for n in views:
            j = have.index(n)
            tsdf = torch.from_numpy(a["tsdf"][j].astype(np.float32))
            weight = torch.from_numpy(a["weight"][j].astype(np.float32))
            for m in methods:
                if m == "tsdf":
                    pred = tsdf_occupancy(tsdf, weight, q, size)
                    mesh = tsdf_extract_mesh(tsdf, weight, size)
                elif m == "completion_jittered":
                    net = nets["completion"]
                    dev = device if device is not None else next(net.parameters()).device
                    draw_seed = int(np.random.default_rng([seed, entry_seed(f), n]).integers(2**62))
                    g = torch.Generator().manual_seed(draw_seed)
                    rot, shift, scale = jitter.draw(g)
                    moved_tsdf, moved_weight = jitter_volume(tsdf, weight, rot, shift, scale, size)
                    feats = net.encode(moved_tsdf.to(dev)[None], moved_weight.to(dev)[None])
                    rot, shift = rot.to(dev), shift.to(dev)

                    def fn(p, net=net, feats=feats, dev=dev, rot=rot, shift=shift, scale=scale):
                        return net.decode(feats, (scale * p.to(dev) @ rot.T + shift)[None])[0]

                    pred = torch.cat([fn(c).cpu() > 0 for c in q.split(65536)])
                    mesh = occupancy_mesh(fn, size, mesh_resolution, device=dev)
                elif m in extra:
                    obs = {
                        "tsdf": tsdf,
                        "weight": weight,
                        "cloud": torch.from_numpy(a["cloud"][j]),
                        "cloud_valid": torch.from_numpy(a["cloud_valid"][j]),
                        "n_views": n,
                        "truncation": float(a["truncation"]),
                        "volume_size": size,
                    }
                    fn = extra[m](obs)
                    pred = torch.cat([fn(c).cpu() > 0 for c in q.split(65536)])
                    mesh = occupancy_mesh(fn, size, mesh_resolution)
                else:
                    net = nets[m]
                    dev = device if device is not None else next(net.parameters()).device
                    if m == "completion":
                        feats = net.encode(tsdf.to(dev)[None], weight.to(dev)[None])
                        fn = lambda p, net=net, feats=feats, dev=dev: net.decode(feats, p.to(dev)[None])[0]  # noqa: E731
                    else:
                        cloud = torch.from_numpy(a["cloud"][j]).to(dev)[None]
                        valid = torch.from_numpy(a["cloud_valid"][j]).to(dev)[None]
                        vol = net.encode(cloud, valid)
                        fn = lambda p, net=net, vol=vol, dev=dev: net.decode(vol, p.to(dev)[None])[0]  # noqa: E731
                    pred = torch.cat([fn(c).cpu() > 0 for c in q.split(65536)])
                    mesh = occupancy_mesh(fn, size, mesh_resolution, device=dev)
                cell = shape_row.setdefault(f"views_{n}", {}).setdefault(m, {})
                cell["iou"] = float(occupancy_iou(pred, gt_occ))
                if len(mesh.faces):  # an empty mesh has no Chamfer distance (counted in n_empty)
                    cd = chamfer_to_reference(mesh, ref_pts, ref_tree, n_surface, seed=seed + 2)
                    cell.update({k: cd[k] for k in ("chamfer_l1", "completeness", "accuracy")})
        per_shape.append(shape_row)
        if checkpoint is not None:
            checkpoint.add(shape_row)
        if progress:
            first = shape_row[f"views_{views[0]}"]
            print(
                f"[completion eval] {si + 1}/{len(files)} shape {key}: "
                + ", ".join(f"{m} {first[m]['iou']:.3f}" for m in methods)
                + f" (IoU at {views[0]} view{'s' if views[0] > 1 else ''}) {time.perf_counter() - ts:.1f} s",
                flush=True,
            )
    # the means from the shapes' rows (those evaluated now and those read back from rows_path alike)
    rows: dict[int, dict[str, dict[str, list]]] = {
        n: {m: {"iou": [], "chamfer_l1": [], "completeness": [], "accuracy": []} for m in methods} for n in views
    }
    empty = {n: {m: 0 for m in methods} for n in views}
    for shape_row in per_shape:
        for n in views:
            for m in methods:
                cell, r = shape_row[f"views_{n}"][m], rows[n][m]
                r["iou"].append(cell["iou"])
                if "chamfer_l1" in cell:
                    for k in ("chamfer_l1", "completeness", "accuracy"):
                        r[k].append(cell[k])
                else:
                    empty[n][m] += 1
    out: dict = {}
    for n in views:
        out[f"views_{n}"] = {
            m: {
                **{k: _mean(v) for k, v in rows[n][m].items()},
                "n_empty": int(empty[n][m]),
                "n_shapes": len(rows[n][m]["iou"]),
            }
            for m in methods
        }
    if "completion" in methods:
        out["paired"] = {f"views_{n}": _paired(rows[n], methods) for n in views}
    out["per_shape"] = per_shape
    out["meta"] = {
        "split": split,
        "root": str(root),
        "shapes": len(files),
        "views": list(views),
        "n_iou": int(n_iou),
        "n_surface": int(n_surface),
        "mesh_resolution": int(mesh_resolution),
        "z1": "zeros",
        "seconds": time.perf_counter() - t0,
    }
    return out
