"""Camera tracking against the static background on a synthetic sequence: ATE and time per frame.

    OMP_NUM_THREADS=1 python bench/bench_camera_tracking.py [--root .cache/seq/demo] [--frames N]
        [--set key=value ...] [--compare-solver]

Builds a :class:`objmap.tracking.CameraTracker` (``--set`` overrides :class:`CameraTrackerConfig` fields, e.g.
``--set volume_resolution=192 --set raycast_scale=1.0``), tracks every frame of a sequence in the TUM layout
(``python -m objmap.world.make_sequence out=DIR preset=demo seed=0``) with the ground-truth instance masks
excluded (all instances: chairs and the person), and prints the camera ATE (no alignment: world = the first
camera in both), the RPE and the milliseconds per frame per stage (median and mean over the frames after
the first). With ``--compare-solver`` it also times one point-to-plane Gauss-Newton step on the last frame's
correspondences with the direct 6 x 6 normal equations and with :func:`objmap.optim.solve`.

Measured here (2 shared cores, load average ~7, one torch thread; CPU time is the process's, wall time
includes waiting for the cores), default config:

| sequence | ATE rmse / max (no alignment) | RPE trans / rot | CPU ms/frame (median) | wall ms/frame |
|---|---|---|---|---|
| demo (60 frames, orbit, noise, person) | 0.29 / 0.45 cm | 0.73 mm / 0.013 deg | 163 | 329 |
| demo, depth only (``--no-rgb``) | 5.27 / 7.77 cm | 5.35 mm / 0.096 deg | 146 | 302 |
| tracking (200 frames, static camera) | 0.07 / 0.08 cm | 0.05 mm / 0.001 deg | 193 | 436 |

Per stage (wall, demo): raycast 92 ms, ICP + photometric 160 ms, fusion 56 ms. ``--compare-solver``: one
Gauss-Newton step on 61k correspondences, direct 6 x 6 normal equations 13 ms, objmap.optim.solve with the
analytic Jacobian 34 ms, with torch.func Jacobians 49 ms (wall).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from objmap.cli import ArgumentParser, run_main
from objmap.data.tum import TUMSequence
from objmap.metrics.trajectory import ate, rpe
from objmap.tracking.camera import CameraTracker, CameraTrackerConfig


def _parse_sets(items: list[str]) -> dict:
    fields = {f.name: f for f in dataclasses.fields(CameraTrackerConfig)}
    out = {}
    for item in items:
        key, _, value = item.partition("=")
        if key not in fields:
            raise ValueError(f"--set {item}: unknown CameraTrackerConfig field {key!r}; valid: {sorted(fields)}")
        try:
            out[key] = json.loads(value)  # numbers, lists, true / false
        except json.JSONDecodeError:
            out[key] = value  # a plain string such as huber or float64
    return out


def compare_solver(tracker: CameraTracker, depth: torch.Tensor, K: torch.Tensor, exclude: torch.Tensor) -> None:
    """Time one GN step on point-to-plane correspondences: direct normal equations vs objmap.optim.solve."""
    from objmap.fusion.raycast import raycast_tsdf
    from objmap.geometry.lie import se3_exp
    from objmap.optim import ResidualBlock, SolverParams, solve
    from objmap.optim.residuals import dx_point_to_plane, point_to_plane
    from objmap.optim.robust import Huber

    T = tracker.poses[-1]
    H, W = depth.shape
    res = raycast_tsdf(tracker.volume, K, tracker.T_volume_world @ T, H, W, hint_depth=depth)
    ok = res.valid & (depth > 0) & ~exclude
    v, u = torch.nonzero(ok, as_tuple=True)
    Kf = K.float()
    z = depth[ok]
    p = torch.stack([(u - Kf[0, 2]) / Kf[0, 0] * z, (v - Kf[1, 2]) / Kf[1, 1] * z, z], -1)
    m = (
        torch.stack([(u - Kf[0, 2]) / Kf[0, 0], (v - Kf[1, 2]) / Kf[1, 1], torch.ones_like(z)], -1)
        * res.depth[ok][:, None]
    )
    n = res.normals[ok]
    pose = se3_exp(torch.tensor([0.01, 0, 0, 0, 0.01, 0], dtype=torch.float64)).float()
    print(f"solver comparison on {len(p)} correspondences (one Gauss-Newton step):")
    for _ in range(2):
        t0 = time.perf_counter()
        q = p @ pose[:3, :3].T + pose[:3, 3]
        r = ((q - m) * n).sum(-1)
        J = torch.cat([n, torch.linalg.cross(q, n, dim=-1)], -1).double()
        w = Huber(0.02).weight(r).double()
        delta = -torch.linalg.solve((J * w[:, None]).T @ J, (J * (w * r.double())[:, None]).sum(0))
        t_direct = time.perf_counter() - t0
        block = ResidualBlock(point_to_plane, (p, m, n), robust=Huber(0.02), jacobian_fn=dx_point_to_plane)
        t0 = time.perf_counter()
        _, _, info = solve([block], pose=pose, params=SolverParams(max_iters=1, method="gn"))
        t_solve = time.perf_counter() - t0
        block_ad = ResidualBlock(point_to_plane, (p, m, n), robust=Huber(0.02))
        t0 = time.perf_counter()
        solve([block_ad], pose=pose, params=SolverParams(max_iters=1, method="gn"))
        t_ad = time.perf_counter() - t0
    print(
        f"  direct 6x6: {t_direct * 1e3:.1f} ms | optim.solve analytic Jacobian: {t_solve * 1e3:.1f} ms | "
        f"optim.solve torch.func Jacobian: {t_ad * 1e3:.1f} ms (|delta| {float(delta.norm()):.2e}, "
        f"solver status {info.status_names})"
    )


def main() -> None:
    ap = ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", default=".cache/seq/demo")
    ap.add_argument("--frames", type=int, default=None, help="track only the first N frames")
    ap.add_argument("--set", action="append", default=[], help="CameraTrackerConfig field=value")
    ap.add_argument("--no-exclude", action="store_true", help="do not mask the instances out")
    ap.add_argument("--no-rgb", action="store_true", help="depth only (no photometric term)")
    ap.add_argument("--compare-solver", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)

    seq = TUMSequence(args.root)
    n = len(seq) if args.frames is None else min(args.frames, len(seq))
    cfg = CameraTrackerConfig(**_parse_sets(args.set))
    tracker = CameraTracker(cfg)
    est, gt, times, cpu, lost = [], [], [], [], []
    stages: dict[str, list[float]] = {}
    for i in range(n):
        f = seq[i]
        depth = torch.as_tensor(np.asarray(f.depth), dtype=torch.float32)
        K = torch.as_tensor(np.asarray(f.K), dtype=torch.float64)
        rgb = None if args.no_rgb else torch.as_tensor(np.asarray(f.rgb))
        exclude = None
        if f.masks is not None and not args.no_exclude:
            exclude = torch.as_tensor(np.asarray(f.masks)) > 0
        t0, c0 = time.perf_counter(), time.process_time()
        T = tracker.track(depth, K, rgb=rgb, exclude=exclude)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        info = tracker.last_info
        for k, v in info.timing_ms.items():
            stages.setdefault(k, []).append(v)
        lost.append(info.lost)
        est.append(T.numpy())
        gt.append(np.asarray(f.T_world_camera, dtype=np.float64))
        err = np.linalg.norm(est[-1][:3, 3] - gt[-1][:3, 3])
        print(
            f"frame {i:3d}: {info.status:16s} err {err * 100:6.2f} cm  inliers {info.inlier_fraction:5.2f}  "
            f"rms {info.residual_rms * 1000:5.1f} mm  it {info.iterations}  "
            f"{times[-1] * 1e3:5.0f} ms wall, {cpu[-1] * 1e3:5.0f} ms CPU",
            flush=True,
        )
    est_a, gt_a = np.stack(est), np.stack(gt)
    a = ate(est_a, gt_a, align="none")
    a_se3 = ate(est_a, gt_a, align="se3")
    r = rpe(est_a, gt_a)
    print(f"\n{args.root}: {n} frames, config {json.dumps(_parse_sets(args.set))}")
    print(
        f"camera ATE (no alignment) rmse {a['rmse'] * 100:.2f} cm, max {a['max'] * 100:.2f} cm; "
        f"ATE (se3) rmse {a_se3['rmse'] * 100:.2f} cm; RPE trans rmse {r['trans_rmse'] * 1000:.2f} mm, "
        f"rot rmse {r['rot_rmse_deg']:.3f} deg; lost frames {sum(lost)}"
    )
    later = slice(1, None)
    wall_ms, cpu_ms = np.array(times[later]) * 1e3, np.array(cpu[later]) * 1e3
    print(
        f"ms/frame (frames 1..): wall median {np.median(wall_ms):.0f}, mean {wall_ms.mean():.0f}; "
        f"CPU time median {np.median(cpu_ms):.0f}, mean {cpu_ms.mean():.0f} "
        "(one thread; wall > CPU when other processes share the cores)"
    )
    for k, v in stages.items():
        print(f"  {k:10s} median {np.median(v[later]):6.1f} ms, mean {np.mean(v[later]):6.1f} ms")
    if args.compare_solver:
        compare_solver(tracker, depth, K, exclude if exclude is not None else torch.zeros_like(depth, dtype=torch.bool))


if __name__ == "__main__":
    sys.exit(run_main(Path(__file__).name, main))
