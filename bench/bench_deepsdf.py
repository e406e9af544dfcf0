"""Training throughput of the DeepSDF decoder F0 on one CPU thread: points/s of forward + backward.

    OMP_NUM_THREADS=1 python bench/bench_deepsdf.py [--points 16384] [--seconds 3] [--rounds 3]

For each width (128, 192, 256), activation (relu, softplus beta 100) and precision (float32, bf16 autocast)
it times one training step's forward and backward (clamped L1 loss, gradients for the network and the
codes; no optimizer step) on a batch of ``--points`` points split over 16 codes, for ``--seconds`` per
configuration, in ``--rounds`` interleaved rounds (so a change of machine load hits every configuration),
and prints the best round per configuration as a markdown table. torch runs with one intra-op thread.

Measured on this 2-core Xeon (AMX-bf16 capable) with other jobs loading the machine (3 CPU-bound processes
on 2 cores, so absolute numbers are ~1/2 of a quiet core; the ratios hold):

| width | activation | float32 pts/s | bf16 pts/s | bf16 speed-up |
|---|---|---|---|---|
| 128 | relu | 61k | 133k | 2.2x |
| 128 | softplus | 25k | 42k | 1.7x |
| 192 | relu | 36k | 103k | 2.9x |
| 192 | softplus | 17k | 32k | 1.9x |
| 256 | relu | 22k | 83k | 3.8x |
| 256 | softplus | 12k | 26k | 2.2x |

(16384 points a step, 8 hidden layers, skip at layer 4, no weight norm.) Softplus costs 2.5-3x ReLU in
float32 and more under bf16 (its elementwise work is not accelerated), so ReLU; bf16 autocast makes width 256
about as cheap as float32 width 128, so width 256 with bf16 autocast is what ``conf/model/deepsdf.yaml`` trains.
"""

from __future__ import annotations

import argparse
import contextlib
import time

import torch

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
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        step(net, points, z, sdf, bf16)
        n += 1
    return n * points.shape[0] * points.shape[1] / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=16384)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--widths", type=str, default="128,192,256")
    args = ap.parse_args()
    torch.set_num_threads(1)
    configs = [(w, a, bf) for w in map(int, args.widths.split(",")) for a in ("relu", "softplus") for bf in (False, True)]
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
    main()
