"""Time the trajectory's refinement at the end of a sequence (``objmap.pipeline.objects.refine_trajectory``).

    python bench/bench_refine_trajectory.py [--frames 600] [--held 200] [--reps 3]

A moved object's trajectory as the mapper records it: ``--held`` frames held still at one pose, then a pose
a frame while it moves, then the rest held again at its last pose (a moving chair held still between its
moves); each frame keeps 500 object points (the mapper's ``REFINE_VIEW_POINTS``), samples of an asymmetric
box chair at its true pose, and every recorded pose is off by a known error (1-1.5 cm an axis, up to 2
degrees). The refinement aligns them to 40,000 samples of the chair's surface (the mapper's two meshes'
20,000 each). Each repetition times it with the long held runs aligned on at most ``REFINE_RUN_POINTS`` of
their points (the default) and on all of them, alternating, so a change of machine load hits both; prints
the median seconds, the median and the largest position error left (the recorded poses' above them) and the
machine. Plain script, not a test; run it alone on the machine.
"""

from __future__ import annotations

import math
import statistics
import sys
import time
from pathlib import Path

import torch

from objmap.cli import ArgumentParser, run_main


def _case(frames: int, held: int):
    """(trajectory, views, surface, truth) of the benchmark's moved chair."""
    import trimesh

    from objmap.geometry.lie import se3_exp

    parts = [
        trimesh.creation.box((0.45, 0.05, 0.45), trimesh.transformations.translation_matrix((0, 0.45, 0))),
        trimesh.creation.box((0.45, 0.5, 0.05), trimesh.transformations.translation_matrix((0, 0.72, -0.2))),
        trimesh.creation.box((0.05, 0.45, 0.05), trimesh.transformations.translation_matrix((0.2, 0.22, 0.2))),
    ]
    mesh = trimesh.util.concatenate(parts)
    surface = torch.from_numpy(trimesh.sample.sample_surface(mesh, 40000, seed=0)[0])
    moving = max(1, (frames - held) // 2)

    def pose(j: int) -> torch.Tensor:
        a = math.radians(0.5 * j)
        T = torch.eye(4, dtype=torch.float64)
        T[:3, :3] = torch.tensor([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
        T[:3, 3] = torch.tensor([0.3 + 0.01 * j, 0.0, 2.0], dtype=torch.float64)
        return T

    trajectory, views, truth, error = {}, {}, {}, None
    for k in range(frames):
        j = min(max(k - held, 0), moving)
        T = pose(j)
        if error is None or j != min(max(k - 1 - held, 0), moving):  # a new error where the pose changes
            g = torch.Generator().manual_seed(k)
            t = 0.01 * (1 + 0.5 * torch.rand(3, generator=g)) * torch.sign(torch.randn(3, generator=g))
            xi = torch.cat([t, math.radians(1.5) * torch.randn(3, generator=g).clamp(-1.3, 1.3)])
            error = se3_exp(xi.double())
        truth[k] = T
        trajectory[k] = (k / 30.0, T @ error)
        p = torch.from_numpy(trimesh.sample.sample_surface(mesh, 500, seed=k + 1)[0])
        views[k] = (p @ T[:3, :3].T + T[:3, 3]).float()
    return trajectory, views, surface, truth


def _gap(T: torch.Tensor, truth: torch.Tensor) -> float:
    """Metres between the positions of two poses."""
    return float((T[:3, 3] - truth[:3, 3]).norm())


def main() -> None:
    p = ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=600, help="frames of the trajectory")
    p.add_argument("--held", type=int, default=200, help="frames held still at the start")
    p.add_argument("--reps", type=int, default=3, help="repetitions of each setting")
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    args = p.parse_args()
    if args.frames < 2 or not 0 <= args.held < args.frames or args.reps < 1 or args.threads < 1:
        p.error("--frames must be >= 2, --held in [0, frames), --reps and --threads >= 1")
    torch.set_num_threads(args.threads)

    import objmap.pipeline.objects as objects
    from objmap.runtime import cpu_name

    trajectory, views, surface, truth = _case(args.frames, args.held)
    default = objects.REFINE_RUN_POINTS
    settings = {f"held runs on at most {default} points (default)": default, "held runs on all points": 10**12}
    times: dict[str, list[float]] = {name: [] for name in settings}
    errors: dict[str, list[float]] = {"recorded (before)": [_gap(trajectory[k][1], truth[k]) for k in truth]}
    for _ in range(args.reps):
        for name, cap in settings.items():
            objects.REFINE_RUN_POINTS = cap
            t0 = time.perf_counter()
            out = objects.refine_trajectory(trajectory, views, surface, 0.03)
            times[name].append(time.perf_counter() - t0)
            errors[name] = [_gap(out.get(k, trajectory[k][1]), truth[k]) for k in truth]
    objects.REFINE_RUN_POINTS = default
    print(f"{cpu_name()}; torch {torch.__version__}, CPU capability {torch.backends.cpu.get_cpu_capability()}, "
          f"{args.threads} thread(s); {args.frames} frames, {args.held} held at the start")  # fmt: skip
    print("| poses | median s | runs | position error mm: median / largest |")
    print("|---|---:|---:|---:|")
    for name, e in errors.items():
        t = times.get(name)
        cost = f"{statistics.median(t):.2f} | {len(t)}" if t else "- | -"
        print(f"| {name} | {cost} | {1000 * statistics.median(e):.1f} / {1000 * max(e):.1f} |")


if __name__ == "__main__":
    sys.exit(run_main(Path(__file__).name, main))
