r"""Camera tracking in dynamic scenes: objmap's tracker on the background against Open3D's RGB-D odometry.

::

    python -m objmap.bench.camera_tracking [quick=true] [out=DIR] [seeds=0-2|none] [sequences=DIR[,DIR...]]
        [real=DIR|none] [frames=N] [downsample=auto|N] [root=.cache/objmap]

Sequences: the ``demo`` preset of the synthetic world for each seed of ``seeds`` (a hand-held camera orbiting
three chairs, one of them moving, and a person walking through; built once into
``<root>/sequences/demo_seed<k>``, where ``infer.py`` finds them), the TUM-layout folders of ``sequences=DIR``,
and a real TUM sequence (``real``: ``$OBJMAP_DATA/tum_fr1_xyz_10``, ten real frames of TUM RGB-D fr1/xyz;
skipped, and said so, where absent; ``real=none`` leaves it out). ``quick=true``: seed 0, the first 20 frames.
Methods, each on every frame of the sequence (the first ``frames``) at 320x240 (``downsample=auto``: every
second pixel of a 640x480 sequence, as ``infer.py data.downsample=2``):

- ``objmap``: :class:`~objmap.tracking.camera.CameraTracker` (frame-to-model ICP and photometric alignment
  against its background TSDF), with every instance of the ground-truth masks (chairs and people) excluded —
  the mapper's camera tracking on the background only; a sequence without masks is tracked on the whole frame;
- ``rgbd_odometry``: Open3D's RGB-D odometry (Steinbrücker et al. 2011, hybrid photometric and geometric term)
  frame to frame on the whole frame, chained (a failed pair keeps the last pose).

Metrics (:mod:`objmap.metrics.trajectory`): ATE [m] (RMSE, the first poses aligned: both worlds are the first
camera), RPE_t [m] and RPE_R [deg] (RMSE between consecutive frames). ``results[sequence][method] = {"ate",
"rpe_t", "rpe_r", "frames"}``; ``results["ratio"][sequence]``: RGB-D odometry's ATE over objmap's. The paper
reports no camera-tracking table; ``paper`` says so.
"""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from objmap.bench.results import default_out, parse_args, parse_bool, plot_writer, write_results
from objmap.cli import fail, run_main
from objmap.data.frame import DataError
from objmap.eval.mapper import parse_seeds
from objmap.world.sequence import preset_sequence

__all__ = ["METHODS", "track_objmap", "track_rgbd_odometry", "main"]

PROG = "objmap.bench.camera_tracking"
_USAGE = (
    "usage: python -m objmap.bench.camera_tracking [quick=true] [out=DIR] [seeds=0-2] [sequences=DIR[,DIR...]] "
    "[real=DIR|none] [frames=N] [downsample=auto|N] [root=DIR]"
)
METHODS = ("objmap", "rgbd_odometry")


def _log(message: str) -> None:
    print(f"{PROG}: {message}", file=sys.stderr, flush=True)


def track_objmap(frames) -> np.ndarray:
    """``T_world_camera`` :math:`(N, 4, 4)` of objmap's camera tracker, instances excluded (module docstring)."""
    from objmap.tracking.camera import CameraTracker, CameraTrackerConfig

    tracker = CameraTracker(CameraTrackerConfig())
    out = []
    for f in frames:
        exclude = f.masks > 0 if f.masks is not None else None
        out.append(tracker.track(f.depth.float(), f.K, rgb=f.rgb, exclude=exclude).cpu().numpy())
    return np.stack(out)


def _open3d_rgbd(frame):
    import open3d as o3d

    depth = torch.nan_to_num(frame.depth.float(), nan=0.0, posinf=0.0).numpy()
    return o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(np.ascontiguousarray(frame.rgb.numpy())), o3d.geometry.Image(depth),
        depth_scale=1.0, depth_trunc=1e3, convert_rgb_to_intensity=True,
    )  # fmt: skip


def track_rgbd_odometry(frames) -> np.ndarray:
    r"""``T_world_camera`` of Open3D's RGB-D odometry chained frame to frame (world = the first camera)."""
    import open3d as o3d

    odo = o3d.pipelines.odometry
    H, W = frames[0].depth.shape
    K = frames[0].K.numpy()
    intrinsic = o3d.camera.PinholeCameraIntrinsic(W, H, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    out, T, prev = [np.eye(4)], np.eye(4), _open3d_rgbd(frames[0])
    for f in frames[1:]:
        cur = _open3d_rgbd(f)
        ok, T_ts, _ = odo.compute_rgbd_odometry(
            prev, cur, intrinsic, np.eye(4), odo.RGBDOdometryJacobianFromHybridTerm(), odo.OdometryOption()
        )
        if ok:  # x_cur = T_ts x_prev: the new camera is T_world_prev T_ts^-1
            T = T @ np.linalg.inv(np.asarray(T_ts))
        out.append(T.copy())
        prev = cur
    return np.stack(out)


def _metrics(est: np.ndarray, gt: np.ndarray) -> dict:
    from objmap.metrics.trajectory import ate, rpe

    r = rpe(est, gt)
    return {"ate": ate(est, gt, align="first")["rmse"], "rpe_t": r["trans_rmse"], "rpe_r": r["rot_rmse_deg"]}


def _table(results: dict, names: list[str]) -> str:
    lines = [
        "Camera tracking (ATE m, first poses aligned; RPE between consecutive frames)",
        "",
        "| sequence | frames | objmap ATE | RGB-D odometry ATE | ratio | objmap RPE_t, RPE_R | odometry RPE_t, RPE_R |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for s in names:
        a, b = results[s]["objmap"], results[s]["rgbd_odometry"]
        lines.append(
            f"| {s} | {a['frames']} | {a['ate']:.4f} | {b['ate']:.4f} | {results['ratio'][s]:.1f}x | "
            f"{a['rpe_t']:.4f}, {a['rpe_r']:.2f} | {b['rpe_t']:.4f}, {b['rpe_r']:.2f} |"
        )
    return "\n".join(lines)


def _plot(results: dict, names: list[str]):
    def draw(ax) -> None:
        x = np.arange(len(names))
        for i, m in enumerate(METHODS):
            ax.bar(x + 0.4 * i, [results[s][m]["ate"] for s in names], 0.4, label=m)
        ax.set(xticks=x + 0.2, ylabel="camera ATE [m] (log)", yscale="log")
        ax.set_xticklabels(names, fontsize=7, rotation=15)
        ax.legend(fontsize=8)

    return plot_writer(draw, (6, 3.2))


def main(argv: list[str] | None = None) -> int:
    """The command line (module docstring); 2 with one line on stderr for a bad argument or sequence."""
    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__)
        return 0
    keys = ["quick", "out", "seeds", "sequences", "real", "frames", "downsample", "root"]
    try:
        args = parse_args(argv, dict.fromkeys(keys, ""), _USAGE)
        quick = parse_bool(args.get("quick", "false"), "quick")
        if "seeds" in args:
            seeds = [] if args["seeds"] in ("", "none") else parse_seeds(args["seeds"])
        else:
            seeds = [0] if quick else [0, 1, 2]
        frames_arg = args.get("frames", "20" if quick else "all")
        if frames_arg != "all" and not (frames_arg.isdigit() and int(frames_arg) >= 2):
            raise ValueError(f"frames: expected an integer >= 2 or all, got {frames_arg!r}")
        ds = args.get("downsample", "auto")
        if ds != "auto" and not (ds.isdigit() and int(ds) >= 1):
            raise ValueError(f"downsample: expected auto or an integer >= 1, got {ds!r}")
    except ValueError as e:
        return fail(PROG, str(e))
    root = Path(args.get("root", os.environ.get("OBJMAP_CACHE", ".cache/objmap")))
    out = Path(args.get("out") or default_out("camera_tracking"))
    data = Path(os.environ.get("OBJMAP_DATA", os.path.join("..", "shared", "data")))
    real = args.get("real", str(data / "tum_fr1_xyz_10"))
    from objmap.data.tum import TUMSequence

    skipped = []
    try:
        folders = [Path(p.strip()) for p in args.get("sequences", "").split(",") if p.strip()]
        for p in folders:
            if not p.is_dir():
                raise DataError(f"sequences: {p} is not a folder (expected a TUM-layout sequence)")
        if real != "none":
            if Path(real).is_dir():
                folders.append(Path(real))
            elif "real" in args:
                raise DataError(f"real: {real} is not a folder (expected a TUM-layout sequence, or none)")
            else:
                skipped.append(real)
                print(f"{PROG}: {real} not found: the real sequence is skipped", file=sys.stderr)
        folders = [preset_sequence(root / "sequences", "demo", s, log=_log) for s in seeds] + folders
        seqs = [TUMSequence(p) for p in folders]
        for p, s in zip(folders, seqs):
            if s.gt_poses is None:
                raise DataError(f"{p}: no ground-truth camera poses (expected groundtruth.txt)")
    except DataError as e:
        return fail(PROG, e)
    if not folders:
        return fail(PROG, "no sequence: give seeds=, sequences= or real=")
    results: dict = {"ratio": {}}
    names = []
    t0 = time.perf_counter()
    for folder, seq in zip(folders, seqs):
        n = len(seq) if frames_arg == "all" else min(int(frames_arg), len(seq))
        W = seq[0].depth.shape[1]
        f = max(1, W // 320) if ds == "auto" else int(ds)
        frames = [seq[i].downsample(f) if f > 1 else seq[i] for i in range(n)]
        gt = seq.gt_poses[:n].numpy().astype(np.float64)
        gt = np.linalg.inv(gt[0]) @ gt  # the first camera's world, as both estimates
        name = folder.name
        names.append(name)
        results[name] = {}
        for m, fn in (("objmap", track_objmap), ("rgbd_odometry", track_rgbd_odometry)):
            results[name][m] = {**_metrics(fn(frames), gt), "frames": n}
            print(f"{PROG}: {name} {m}: ATE {results[name][m]['ate']:.4f} m [{time.perf_counter() - t0:.0f} s]",
                  file=sys.stderr, flush=True)  # fmt: skip
        a, b = results[name]["objmap"]["ate"], results[name]["rgbd_odometry"]["ate"]
        results["ratio"][name] = b / a if a > 0 and math.isfinite(a) else float("nan")
    table = _table(results, names)
    paper = {"note": "the paper reports no camera-tracking table; nothing is copied"}
    nd = {"sequences": names, "skipped": skipped, "seconds": time.perf_counter() - t0}
    command = " ".join(["python -m", PROG, *argv])
    path = write_results(out, "camera_tracking", quick, command, nd, results, paper, table, _plot(results, names))
    print(table)
    print(f"\n{PROG}: {len(names)} sequences -> {path.parent}")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(PROG, main))
