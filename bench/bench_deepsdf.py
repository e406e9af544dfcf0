"""Training throughput of the DeepSDF decoder F0 on one CPU thread: points/s of forward + backward.

    OMP_NUM_THREADS=1 python bench/bench_deepsdf.py [--points 16384] [--seconds 3] [--rounds 3]

For each width (128, 192, 256), activation (relu, softplus beta 100) and precision (float32, bf16 autocast)
it times one training step's forward and backward (clamped L1 loss, gradients for the network and the
codes; no optimizer step) on a batch of ``--points`` points split over 16 codes, for ``--seconds`` per
configuration, in ``--rounds`` interleaved rounds (so a change of machine load hits every configuration),
and prints the best round per configuration as a markdown table. torch runs with one intra-op thread; the
clock is the process's CPU time (``time.process_time``), so other jobs sharing the machine change the
numbers less than they change wall time.

Measured here (2-core Xeon with AMX-bf16, 2026-12-15, load average 5-6 from other jobs; ``--seconds 2
--rounds 2``; CPU-time clock):

| width | activation | float32 pts/s | bf16 pts/s | bf16 speed-up |
|---|---|---|---|---|
| 128 | relu | 90k | 187k | 2.1x |
| 128 | softplus | 72k | 139k | 1.9x |
| 192 | relu | 48k | 122k | 2.5x |
| 192 | softplus | 44k | 93k | 2.1x |
| 256 | relu | 30k | 79k | 2.7x |
| 256 | softplus | 28k | 65k | 2.3x |

(16384 points a step, 8 hidden layers, skip at layer 4, no weight norm.) An earlier wall-clock run at load
average ~3 gave 256/relu 33k f32 and 113k bf16 (3.5x), 256/softplus 27k and 49k. Softplus (beta 100) costs
1.1-1.3x ReLU here (up to 2x in the wall-clock run); bf16 autocast gives 2.1-3.5x, most at width 256. The
shipped F0 is width 256, ReLU, bf16 autocast (``conf/model/deepsdf.yaml``): 256 keeps DeepSDF's capacity
closest (it uses 512) for thin chair parts, and at ~0.54 CPU-s per training step (16 shapes x 2048 samples,
measured in ``train.py``) 3760 steps fit ~35 min of one core; evaluating the same network in float32 or
bf16 gave the same test Chamfer-L1 (0.0080 vs 0.0080 on 5 shapes).
"""

from __future__ import annotations

import contextlib
import sys
import time
from pathlib import Path

import torch

from objmap.cli import ArgumentParser, run_main
from objmap.networks.deepsdf import DeepSDF


def step(net: DeepSDF, points: torch.Tensor, z: torch.Tensor, sdf: torch.Tensor, bf16: bool) -> None:
    ctx = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()
    with ctx:
        pred = net(points, z)
    loss = (pred.float().clamp(-0.1, 0.1) - sdf.clamp(-0.1, 0.1)).abs().mean()
    loss.backward()


def rate(net: DeepSDF, n_points: int, bf16: bool, seconds: float) -> float:
    g = torch.Generator().manual_seed(0)
    points = torch.rand(16, n_points // 16, 3, generator=g) - 0.5
    sdf = points.norm(dim=-1) - 0.3
    z = (0.01 * torch.randn(16, 64, generator=g)).requires_grad_(True)
    for _ in range(2):
        step(net, points, z, sdf, bf16)
    n, t0 = 0, time.process_time()
    while time.process_time() - t0 < seconds:
        step(net, points, z, sdf, bf16)
        n += 1
    return n * points.shape[0] * points.shape[1] / (time.process_time() - t0)


def main() -> None:
    ap = ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=16384)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--widths", type=str, default="128,192,256")
    args = ap.parse_args()
    torch.set_num_threads(1)
    widths = [int(w) for w in args.widths.split(",")]
    configs = [(w, a, bf) for w in widths for a in ("relu", "softplus") for bf in (False, True)]
    nets = {(w, a): DeepSDF(hidden=w, activation=a) for w, a, _ in configs}
    best: dict = {}
    for r in range(args.rounds):
        for c in configs:
            v = rate(nets[c[:2]], args.points, c[2], args.seconds)
            best[c] = max(best.get(c, 0.0), v)
            print(f"round {r} width {c[0]} {c[1]:8s} {'bf16' if c[2] else 'f32 '}: {v / 1e3:.1f}k pts/s", flush=True)
    print("\n| width | activation | float32 pts/s | bf16 pts/s | bf16 speed-up |\n|---|---|---|---|---|")
    for w in map(int, args.widths.split(",")):
        for a in ("relu", "softplus"):
            f, b = best[(w, a, False)], best[(w, a, True)]
            print(f"| {w} | {a} | {f / 1e3:.0f}k | {b / 1e3:.0f}k | {b / f:.1f}x |")


if __name__ == "__main__":
    sys.exit(run_main(Path(__file__).name, main))
