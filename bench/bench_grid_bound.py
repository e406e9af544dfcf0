"""Benchmark: the IoU that the exact shape keeps when it is known only on an R^3 grid of F1's cube.

    python bench/bench_grid_bound.py [--root .cache/objmap] [--shapes DIR] [--limit 20] [--resolutions 32,64]

For every shape of a completion test cache (``<root>/completion/test``, or with ``--shapes DIR`` the test cache
that ``python -m objmap.eval.nets net=completion shapes=DIR`` builds), the ground truth's signed distance and its
occupancy are evaluated at the centres of an R^3 grid of the cache's cube (side ``volume_size``, the cube F1's
volume covers), sampled back trilinearly at the evaluation's own 100k uniform points in the shape's box (the
same points and seed as :func:`objmap.eval.completion.evaluate_completion`), thresholded (SDF < 0, occupancy >
0.5) and compared with the exact occupancy there.

Both are what a field that is trilinear in an R^3 grid of exact values reaches in that IoU: the SDF one is the
resolution's own limit (thin parts, legs and slats about a voxel wide, are where it loses), the occupancy one
that of a grid of inside/outside labels. F1 decodes 32 feature channels interpolated from its 32^3 volume with an
MLP, so neither bounds it strictly. Prints a markdown table and the per-shape values. Plain script, not a test.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from objmap.cli import ArgumentParser, run_main


def grid_iou(shape, points: torch.Tensor, gt: torch.Tensor, size: float, resolution: int) -> dict[str, float]:
    """IoU against ``gt`` at ``points`` of the SDF and of the occupancy sampled trilinearly from their values at
    the ``resolution``^3 cell centres of the cube of side ``size`` centred at the origin."""
    c = (torch.arange(resolution, dtype=torch.float64) + 0.5) * size / resolution - size / 2
    grid = torch.stack(torch.meshgrid(c, c, c, indexing="ij"), -1).reshape(-1, 3)
    # grid_sample's last coordinate indexes the first volume axis: flip (x, y, z) -> (z, y, x)
    uvw = (points.double() / (size / 2)).flip(-1).reshape(1, 1, 1, -1, 3)
    out = {}
    for field, values, inside in (
        ("sdf", shape.sdf(grid).double(), lambda v: v < 0),
        ("occupancy", shape.occupancy(grid).double(), lambda v: v > 0.5),
    ):
        vol = values.reshape(1, 1, resolution, resolution, resolution)
        pred = inside(F.grid_sample(vol, uvw, align_corners=False, padding_mode="border").reshape(-1))
        union = int((pred | gt).sum())
        out[field] = float(int((pred & gt).sum()) / union) if union else 1.0
    return out


def main() -> None:
    p = ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", default=".cache/objmap", help="cache root holding completion/test")
    p.add_argument("--shapes", default=None, help="folders of meshes: the eval.nets test cache of them")
    p.add_argument("--limit", type=int, default=20, help="the first N shapes of the cache")
    p.add_argument("--resolutions", default="32,64", help="grid resolutions, comma-separated")
    p.add_argument("--n", type=int, default=100_000, help="uniform points in each shape's box")
    p.add_argument("--seed", type=int, default=0, help="the evaluation's seed")
    args = p.parse_args()
    try:
        res = [int(r) for r in args.resolutions.split(",") if r.strip()]
    except ValueError:
        p.error(f"--resolutions: expected integers separated by commas, got {args.resolutions!r}")
    if not res or min(res) < 2 or args.limit < 1 or args.n < 1:
        p.error("--resolutions must be integers >= 2, --limit and --n >= 1")

    from objmap.data.prepare import entry_seed, entry_shape, read_manifest
    from objmap.eval.nets import shapes_root

    root = shapes_root(args.root, args.shapes) if args.shapes else Path(args.root)
    directory, manifest = read_manifest(root, "completion", "test")
    size = float(manifest["config"]["volume_size"])
    files = manifest["files"][: args.limit]
    rows: dict[tuple[int, str], list[float]] = {(r, k): [] for r in res for k in ("sdf", "occupancy")}
    t0 = time.perf_counter()
    for f in files:
        shape = entry_shape(manifest, f)
        lo, hi = shape.bounds
        rng = np.random.default_rng([args.seed, entry_seed(f)])
        q = torch.as_tensor(rng.uniform(lo, hi, (args.n, 3)))
        gt = shape.occupancy(q).bool()
        vals = {r: grid_iou(shape, q, gt, size, r) for r in res}
        for r, v in vals.items():
            for k, x in v.items():
                rows[r, k].append(x)
        name = f.get("shape_key", f.get("shape_seed"))
        text = ", ".join(f"{r}^3 sdf {v['sdf']:.3f} occ {v['occupancy']:.3f}" for r, v in vals.items())
        print(f"{name}: {text}", flush=True)
    print(f"\n{directory}: {len(files)} shapes, cube {size}, {time.perf_counter() - t0:.0f} s\n")
    print("| grid | field | IoU mean | median | min | max |")
    print("|---|---|---:|---:|---:|---:|")
    for (r, k), v in rows.items():
        print(f"| {r}^3 | {k} | {statistics.mean(v):.3f} | {statistics.median(v):.3f} | {min(v):.3f} | {max(v):.3f} |")


if __name__ == "__main__":
    sys.exit(run_main(Path(__file__).name, main))
