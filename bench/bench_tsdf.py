"""Time TSDF integration of one 320x240 frame: objmap's TSDFVolume against Open3D's UniformTSDFVolume.

    python bench/bench_tsdf.py [--reps 50] [--warmup 10]

Both integrate the same analytic depth image (rendered by ray-sphere/plane intersection) into a 1 m cube at
64^3 and 128^3, truncation 3 voxels, in the same process; the repetitions alternate in blocks between them
so that a change of machine load hits all. Prints the median milliseconds per frame as a markdown table.
``objmap`` is TSDFVolume as constructed by default (``num_threads=1``), the last column the same with
``num_threads=None`` (torch's intra-op threads); torch itself is left at its default thread count.

Scenes: ``object`` is a sphere of radius 0.3 m filling the middle of the view, the background empty (as an
object's volume sees its masked frames); ``wall`` adds a wall behind the sphere, so every pixel holds a depth.
"""

from __future__ import annotations

import os
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np
import torch

from objmap.cli import ArgumentParser, run_main
from objmap.fusion import TSDFVolume

H, W = 240, 320
K = np.array([[262.5, 0.0, 159.5], [0.0, 262.5, 119.5], [0.0, 0.0, 1.0]])


def look_at(eye, target=(0.0, 0.0, 0.0)) -> np.ndarray:
    eye = np.asarray(eye, float)
    f = np.asarray(target, float) - eye
    f /= np.linalg.norm(f)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = r, np.cross(f, r), f, eye
    return T


def render(T_w_c: np.ndarray, wall: bool) -> np.ndarray:
    """z-depth of a sphere of radius 0.3 at the origin (and of the plane 0.45 m behind it, seen from the eye)."""
    v, u = np.mgrid[0:H, 0:W].astype(float)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1) @ T_w_c[:3, :3].T
    o = T_w_c[:3, 3]
    a, b, c = (rays * rays).sum(-1), 2 * rays @ o, o @ o - 0.3**2
    disc = b * b - 4 * a * c
    depth = np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
    if wall:
        n = -o / np.linalg.norm(o)  # the wall faces the camera, 0.45 m beyond the sphere's centre
        p0 = 0.45 * n
        t = ((p0 - o) @ n) / (rays @ n)
        depth = np.minimum(depth, np.where(t > 0, t, np.inf))
    return np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)


def timed(fn, n: int) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def main() -> None:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=50)
    parser.add_argument("--warmup", type=int, default=10)
    parser.add_argument("--block", type=int, default=10, help="repetitions per alternation")
    args = parser.parse_args()
    try:
        import open3d as o3d
    except ImportError:  # still time ours
        o3d = None

    T = look_at([0.9, -0.7, 0.4])
    rows = []
    for scene in ("object", "wall"):
        depth = render(T, wall=scene == "wall")
        depth_t, K_t, T_t = torch.from_numpy(depth), torch.tensor(K, dtype=torch.float32), torch.tensor(T).float()
        for R in (64, 128):
            size, trunc = 1.0, 3.0 / R
            vol = TSDFVolume(R, size, trunc)  # num_threads=1, its default
            vol_mt = TSDFVolume(R, size, trunc, num_threads=None)  # torch's intra-op threads
            fns = {
                "objmap": partial(vol.integrate, depth_t, K_t, T_t),
                "objmap_mt": partial(vol_mt.integrate, depth_t, K_t, T_t),
            }
            if o3d is not None:
                ref = o3d.pipelines.integration.UniformTSDFVolume(
                    size, R, trunc, o3d.pipelines.integration.TSDFVolumeColorType.NoColor, np.full(3, -size / 2)
                )
                rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
                    o3d.geometry.Image(np.zeros((H, W, 3), np.uint8)),
                    o3d.geometry.Image(depth),
                    depth_scale=1.0,
                    depth_trunc=1e3,
                    convert_rgb_to_intensity=False,
                )
                intr = o3d.camera.PinholeCameraIntrinsic(W, H, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
                extr = np.linalg.inv(T)
                fns["open3d"] = partial(ref.integrate, rgbd, intr, extr)
            times = {k: [] for k in fns}
            for f in fns.values():
                timed(f, args.warmup)
            while min(len(t) for t in times.values()) < args.reps:
                for k, f in fns.items():
                    times[k] += timed(f, args.block)
            med = {k: 1e3 * float(np.median(t[: args.reps])) for k, t in times.items()}
            rows.append((scene, R, med.get("open3d"), med["objmap"], med["objmap_mt"]))

    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, load average {load}; "
        f"frame {W}x{H}; median of {args.reps} ms per frame"
    )
    print()
    threads = torch.get_num_threads()
    print(f"| scene | voxels | Open3D ms | objmap ms | objmap / Open3D | objmap, {threads} torch threads ms |")
    print("|---|---|---|---|---|---|")
    for scene, R, ref, ours, ours_mt in rows:
        ratio = f"{ours / ref:.2f}" if ref else "-"
        ref_s = f"{ref:.2f}" if ref else "-"
        print(f"| {scene} | {R}^3 | {ref_s} | {ours:.2f} | {ratio} | {ours_mt:.2f} |")


if __name__ == "__main__":
    sys.exit(run_main(Path(__file__).name, main))
