"""Benchmark: one Gauss–Newton step of the coarse estimation (pose + DeepSDF latent) on the CPU.

70 parameters (6 SE(3) pose + 64 latent) and 2,000 SDF residuals :math:`r_i = F_0(T^{-1} p_i, z)` through a
DeepSDF-like MLP (3 + 64 -> 256 x 4 layers -> 1). Times the solver's own path (:func:`objmap.optim.linearize`
+ the damped Cholesky solve, and a whole ``solve(max_iters=1)``), and the alternative ways of building the
same Jacobian, each checked against the solver's. Not a test.

    python bench/bench_gauss_newton.py [--points 2000] [--latent 64] [--reps 20] [--dtype float32]
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

import torch
from torch import nn
from torch.func import jacfwd, jacrev, vmap

from objmap.cli import ArgumentParser, run_main
from objmap.geometry.lie import invert_transform, se3_exp
from objmap.optim import ResidualBlock, SolverParams, linearize, retract, solve


def make_sdf_net(n_latent: int, width: int = 256, layers: int = 4) -> nn.Module:
    mods: list[nn.Module] = []
    d = 3 + n_latent
    for _ in range(layers):
        mods += [nn.Linear(d, width), nn.ReLU()]
        d = width
    mods += [nn.Linear(d, 1), nn.Tanh()]
    net = nn.Sequential(*mods)
    for p in net.parameters():
        p.requires_grad_(False)
    return net


def main() -> None:
    ap = ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=2000)
    ap.add_argument("--latent", type=int, default=64)
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    args = ap.parse_args()
    dtype = getattr(torch, args.dtype)
    torch.manual_seed(0)
    M, n = args.points, args.latent
    P = 6 + n

    net = make_sdf_net(n).to(dtype)

    def sdf(pose, latent, p):  # F0(T^-1 p, z): pose is object -> camera/world
        q = invert_transform(pose)
        return net(torch.cat([q[:3, :3] @ p + q[:3, 3], latent]))

    T = se3_exp(torch.randn(6, dtype=dtype) * 0.1)
    z = torch.randn(n, dtype=dtype) * 0.1
    pts = torch.randn(M, 3, dtype=dtype) * 0.5
    blocks = [ResidualBlock(sdf, pts)]
    x0 = torch.zeros(P, dtype=dtype)

    def g(x, T, z, p):  # residual of the increment [delta, dz]
        r = sdf(retract(T, x[:6], 6), z + x[6:], p)
        return r, r

    # --- ways of building the (M, 1, P) Jacobian ------------------------------------------------------------
    def jac_vmap_jacrev():
        return vmap(jacrev(g, has_aux=True), in_dims=(None, None, None, 0))(x0, T, z, pts)[0]

    def jac_sum_trick():  # one copy of the increment per residual; d(sum_i r_i)/dX_i = dr_i/dx
        def G(X):
            r = vmap(g, in_dims=(0, None, None, 0))(X, T, z, pts)[0]
            return r.sum(0), r

        return jacrev(G, has_aux=True)(x0.expand(M, P))[0].transpose(0, 1)

    def jac_autograd_sum():  # same trick with plain autograd
        with torch.enable_grad():
            X = x0.expand(M, P).clone().requires_grad_(True)
            r = vmap(g, in_dims=(0, None, None, 0))(X, T, z, pts)[0]
            (J,) = torch.autograd.grad(r.sum(), X)
        return J[:, None]

    def jac_ambient():  # dr/d(T, z) per residual, then chain with d(exp(delta) T)/d delta once
        D = jacrev(lambda d: retract(T, d, 6))(x0[:6]).reshape(16, 6)

        def h(T_, z_, p):
            r = sdf(T_, z_, p)
            return r, r

        (JT, Jz), _ = vmap(jacrev(h, argnums=(0, 1), has_aux=True), in_dims=(None, None, 0))(T, z, pts)
        return torch.cat([JT.reshape(M, 1, 16) @ D, Jz], -1)

    def jac_vmap_jacfwd():  # forward mode: P tangent passes per residual
        return vmap(jacfwd(g, has_aux=True), in_dims=(None, None, None, 0))(x0, T, z, pts)[0]

    # --- the solver's path ----------------------------------------------------------------------------------
    lin = linearize(blocks, T, z, pose_dof=6)
    H, grad = lin.hessian, lin.gradient

    def normal_solve():  # what one solver iteration does with H, g: rank check + damped Cholesky solve
        eye = torch.eye(P, dtype=dtype)
        torch.linalg.eigvalsh(H)
        L, _ = torch.linalg.cholesky_ex(H + (1e-4 + 1e-10 * H.diagonal().max()) * eye)
        return -torch.cholesky_solve(grad[:, None], L)[:, 0]

    def gn_step():
        lin_ = linearize(blocks, T, z, pose_dof=6)  # default SolverParams: jacobian="ambient"
        eye = torch.eye(P, dtype=dtype)
        torch.linalg.eigvalsh(lin_.hessian)
        L, _ = torch.linalg.cholesky_ex(lin_.hessian + 1e-10 * lin_.hessian.diagonal().max() * eye)
        return -torch.cholesky_solve(lin_.gradient[:, None], L)[:, 0]

    def forward_only():
        with torch.no_grad():
            return vmap(sdf, in_dims=(None, None, 0))(T, z, pts)

    ref = lin.jacobians[0]
    rows = [
        (
            "GN step: `linearize` + solve (solver path)",
            gn_step,
            args.reps,
            "Jacobian, H, g, eigvalsh, Cholesky",
        ),
        (
            "`linearize` (Jacobian + H, g)",
            lambda: linearize(blocks, T, z),
            args.reps,
            "default `jacobian='ambient'`",
        ),
        ("normal equations solve (70 x 70)", normal_solve, args.reps, "eigvalsh + cholesky_ex + solve"),
        (
            "`solve(max_iters=1, method='gn')`",
            lambda: solve(blocks, T, z, params=SolverParams(max_iters=1, method="gn")),
            args.reps,
            "+ input checks, trial-cost forward pass",
        ),
        ("Jacobian: ambient d/d(T, z) + tangent map", jac_ambient, args.reps, "chosen (solver default)"),
        ("Jacobian: vmap(jacrev) w.r.t. [delta, dz]", jac_vmap_jacrev, args.reps, "`jacobian='tangent'`"),
        ("Jacobian: jacrev of sum, per-residual copies", jac_sum_trick, args.reps, ""),
        ("Jacobian: autograd.grad of sum", jac_autograd_sum, args.reps, "not torch.func"),
        ("Jacobian: vmap(jacfwd) (forward mode)", jac_vmap_jacfwd, max(2, args.reps // 10), ""),
        ("residual forward pass only", forward_only, args.reps, "reference"),
    ]
    for name, fn, _, _note in rows:
        if name.startswith("Jacobian"):
            err = float((fn() - ref).abs().max())
            assert err < (1e-4 if dtype == torch.float32 else 1e-9), (name, err)

    print(
        f"objmap Gauss-Newton step: {M} residuals, {P} parameters (6 pose + {n} latent), "
        f"MLP {3 + n}->256x4->1, {args.dtype}, torch {torch.__version__}, {torch.get_num_threads()} threads, "
        f"load avg {os.getloadavg()[0]:.2f}"
    )
    print()
    print("| what | median ms | min ms | reps | notes |")
    print("|---|---:|---:|---:|---|")
    # Round-robin over the rows, so that load from other processes on the machine hits every row alike.
    times: dict[str, list[float]] = {name: [] for name, *_ in rows}
    for _name, fn, _reps, _ in rows:
        fn()  # warm-up
    for rep in range(args.reps):
        for name, fn, reps, _ in rows:
            if rep < reps:
                t0 = time.perf_counter()
                fn()
                times[name].append((time.perf_counter() - t0) * 1e3)
    for name, _, reps, note in rows:
        ts = times[name]
        print(f"| {name} | {statistics.median(ts):.1f} | {min(ts):.1f} | {reps} | {note} |")


if __name__ == "__main__":
    sys.exit(run_main(Path(__file__).name, main))
