"""Benchmark: ray-marched expected depth through an MLP occupancy field.

Renders ``--rays`` rays x ``--samples`` samples through a ``--width``-wide ReLU MLP (3 -> W -> ... -> 1,
sigmoid), the size of the completion / prior decoders used in Gauss-Newton, and reports the median wall time
of

- forward (no grad): ``render_depth`` under ``torch.no_grad()``;
- forward (grad): the same with autograd recording (what a training step or a GN linearisation pays first);
- forward+backward: ``depth.sum().backward()`` to the MLP weights and an object translation.

in float32 and under CPU bf16 autocast (``torch.autocast("cpu", torch.bfloat16)``: the Linear layers run in
bf16, the compositing in float32). Plain script, not a test::

    python bench/bench_render.py            # 2,000 rays x 64 samples, 256 wide, 4 Linear layers
    python bench/bench_render.py --threads 2 --reps 20
"""

from __future__ import annotations

import contextlib
import platform
import statistics
import sys
import time
from pathlib import Path

import torch
from torch import nn

from objmap.cli import ArgumentParser, run_main
from objmap.geometry.aabb import ray_aabb
from objmap.rendering import RayBundle, rays_from_pixels, render_depth, sdf_to_occupancy


def make_mlp(width: int, n_linear: int) -> nn.Module:
    layers: list[nn.Module] = [nn.Linear(3, width), nn.ReLU()]
    for _ in range(n_linear - 2):
        layers += [nn.Linear(width, width), nn.ReLU()]
    layers += [nn.Linear(width, 1), nn.Sigmoid()]
    return nn.Sequential(*layers)


def make_rays(n_rays: int, gen: torch.Generator) -> tuple[RayBundle, torch.Tensor, torch.Tensor]:
    K = torch.tensor([[525.0, 0.0, 319.5], [0.0, 525.0, 239.5], [0.0, 0.0, 1.0]])
    uv = torch.rand(n_rays, 2, generator=gen) * torch.tensor([200.0, 200.0]) + torch.tensor([220.0, 140.0])
    rays = rays_from_pixels(uv, K)
    box_min = torch.tensor([-0.5, -0.5, 1.5])
    box_max = torch.tensor([0.5, 0.5, 2.5])
    return rays, box_min, box_max


def timed(fn, reps: int, warmup: int) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def main() -> None:
    p = ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rays", type=int, default=2000)
    p.add_argument("--samples", type=int, default=64)
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--linear", type=int, default=4, help="number of Linear layers (>= 2)")
    p.add_argument("--reps", type=int, default=7)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--threads", type=int, default=0, help="torch.set_num_threads (0: leave the default)")
    p.add_argument("--modes", default="float32,bf16-autocast")
    p.add_argument("--no-sphere", action="store_true", help="skip the analytic-sphere (no network) row")
    args = p.parse_args()
    if args.threads > 0:
        torch.set_num_threads(args.threads)

    gen = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    mlp = make_mlp(args.width, args.linear)
    cam_rays, box_min, box_max = make_rays(args.rays, gen)
    translation = torch.zeros(3, requires_grad=True)  # object pose parameter, moves the field and its box

    def render(field: str = "mlp"):
        o, d = cam_rays.origins, cam_rays.directions
        near, far, _ = ray_aabb(o, d, box_min + translation, box_max + translation)
        rays = RayBundle(o, d, near, far)
        centre = (box_min + box_max) / 2 + translation
        if field == "mlp":
            occ_fn = lambda x: mlp(x - centre).squeeze(-1)  # noqa: E731
        else:  # analytic sphere: the renderer's own cost, without a network
            occ_fn = lambda x: sdf_to_occupancy((x - centre).norm(dim=-1) - 0.4, 0.01)  # noqa: E731
        return render_depth(occ_fn, rays, args.samples).depth

    n_points = args.rays * args.samples
    macs = n_points * (3 * args.width + (args.linear - 2) * args.width**2 + args.width)
    print(
        f"render_depth: {args.rays} rays x {args.samples} samples = {n_points} points; MLP 3->"
        f"{'->'.join([str(args.width)] * (args.linear - 1))}->1 ({args.linear} Linear, ReLU, sigmoid), "
        f"{2 * macs / 1e9:.1f} GFLOP per forward"
    )
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, "
        f"{platform.processor() or platform.machine()}"
        f", median of {args.reps} after {args.warmup} warm-up\n"
    )

    rows = []
    cases = [("mlp", m) for m in args.modes.split(",")] + ([] if args.no_sphere else [("sphere", "float32")])
    for field, mode in cases:
        if mode == "float32":
            ctx = contextlib.nullcontext
        elif mode == "bf16-autocast":
            ctx = lambda: torch.autocast("cpu", dtype=torch.bfloat16)  # noqa: E731
        else:
            raise ValueError(f"--modes: unknown mode {mode!r} (float32, bf16-autocast)")

        def fwd_nograd(ctx=ctx, field=field):
            with torch.no_grad(), ctx():
                render(field)

        def fwd_grad(ctx=ctx, field=field):
            with ctx():
                render(field)

        def fwd_bwd(ctx=ctx, field=field):
            with ctx():
                depth = render(field)
            depth.float().sum().backward()
            mlp.zero_grad(set_to_none=True)
            translation.grad = None

        with torch.no_grad(), ctx():
            d = render(field)
        assert torch.isfinite(d).all()
        name = f"{args.width}-wide MLP" if field == "mlp" else "analytic sphere (no network)"
        rows.append(
            (
                name,
                mode,
                timed(fwd_nograd, args.reps, args.warmup),
                timed(fwd_grad, args.reps, args.warmup),
                timed(fwd_bwd, args.reps, args.warmup),
            )
        )

    print("| occupancy field | mode | forward, no grad (ms) | forward, grad (ms) | forward+backward (ms) |")
    print("|---|---|---:|---:|---:|")
    for name, mode, a, b, c in rows:
        print(f"| {name} | {mode} | {a:.1f} | {b:.1f} | {c:.1f} |")


if __name__ == "__main__":
    sys.exit(run_main(Path(__file__).name, main))
