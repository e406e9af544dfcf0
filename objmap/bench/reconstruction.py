r"""Reconstruction against the number of views (the paper's Sec. IV-A): TSDF, DeepSDF, ConvONet and ours.

::

    python -m objmap.bench.reconstruction [quick=true] [out=DIR] [shapes=DIR[,DIR...]] [shapes_up=auto|y|z]
        [limit=N] [views=1,2,3,5,10] [methods=tsdf,deepsdf,conet,ours] [root=.cache/objmap]
        [profile=NAME] [completion_weights=PATH] [conet_weights=PATH] [deepsdf_weights=PATH] [deepsdf_iters=300]
        [n_iou=100000] [lambda_z1=W] [fused_weight=0] [resume=true]

Per shape, depth is rendered from a pool of viewpoints spread around the object (known poses; the ``completion``
cache generator, :func:`objmap.data.prepare.generate_completion_shape`: azimuths around the circle, elevations
and distances drawn as in training) and one observation per view count is fused from consecutive viewpoints of
the pool. The cache is built once (progress bar, resumable) under ``<root>/bench/reconstruction/views-<list>``
(the 50 procedural test chairs; ``quick=true``: the first 5) or, with ``shapes=DIR`` (folders of ``.obj`` /
``.off`` / ``.ply`` files or ShapeNet's ``<id>/models/model_normalized.obj``, :mod:`objmap.data.mesh_folders`: y
up unless ``shapes_up`` says otherwise, turned about the up axis into the canonical frame by the backrest rule,
centred, scaled to a unit diagonal, repaired where not watertight; unreadable files skipped and named), under
``<root>/bench/reconstruction/views-<list>/shapes-<hash of the folders>``; every method's volumes are fused
at the resolution of the profile's completion network, whether ``ours`` runs or not (64³ for the default
``e2e64_replay``: ``views-<list>_res64``). Methods, each on the same observation:

- ``tsdf``: the fused volume (occupied where observed and ``tsdf < 0``; its mesh the observed zero level);
- ``deepsdf``: the prior :math:`F_0` alone, its code fitted to the observation (the paper's DeepSDF baseline):
  :func:`~objmap.networks.latent.fit_latent_partial` (``deepsdf_iters`` Adam steps, 300) on the observed surface
  points (the views' fused cloud) and free-space points (observed voxels in front of the surface, their SDF
  bounded by the TSDF's distance, and observed empty voxels beyond the truncation band);
- ``conet``: the ConvONet-style baseline from the views' point cloud;
- ``ours``: :math:`F_1` from the fused TSDF, its code :math:`z_1` optimised on the observation as the mapper's
  dense refinement does (the pose known here, so the code alone: Gauss–Newton on the occupancy residuals of eq.
  fine loss — observed surface points at 0.5, free points at 0 — with the :math:`z_1` prior, the estimator's
  weights and iterations, :mod:`objmap.tracking.objects`; ``lambda_z1`` the weight of its prior, the
  estimator's ``lambda_z1``, as ``mapper.estimator.lambda_z1``). F1 and the estimator's settings are the mapper's:
  those of ``infer.py``'s ``profile=NAME`` (``conf/profile/``; by default ``infer.py``'s own default,
  ``e2e64_replay``: the 64³ F1 fine-tuned end to end, with ``lambda_z1=300``; ``profile=proc32``: the 32³ F1 with
  ``lambda_z1=1``), and ``completion_weights`` / ``lambda_z1`` given here override them; ``fused_weight > 0``: its
  occupancy made to keep the fused surface where the views saw it that many times, as ``mapper.mesh_fused_weight``
  makes the mapper's final meshes: :func:`~objmap.fusion.sampling.fused_logits`); ``ours_z0`` is the same network
  with
  :math:`z_1 = 0` (the offline evaluation's setting), reported beside it.

Metrics (:func:`objmap.eval.completion.evaluate_completion`, as the paper defines them): IoU from 100k uniform
points in the ground truth's bounding box, Chamfer-L1 from 100k surface samples each way, completeness (ground
truth to reconstruction), in the unit-diagonal canonical frame. ``results["views_<k>"][method] = {"iou",
"chamfer_l1", "completeness", "n_shapes"}`` (the methods asked for, and ``ours_z0`` with ``ours``),
``results["per_shape"]``: one entry a shape, ``{"shape", "views_<k>": {method: {"iou", ...}}}``; ``paper``: the
paper's reconstruction figure is a plot without a table of numbers, so nothing is copied from it.

Every shape's row is written to ``<out>/rows.json`` once the shape is done; ``resume=true`` (with the same
``out``) keeps the rows already there and evaluates the rest, so a full run stopped part-way continues where it
stopped (rows written with other settings — weights files, view counts, methods, points — are refused, named).

Cost (measured on a 2-core CPU): see the README's Results section; ``quick=true`` (5 shapes, 10k IoU points and
surface samples) is the routine run.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import replace
from pathlib import Path
from typing import Callable

import torch

from objmap.bench.results import default_out, parse_args, parse_bool, plot_writer, write_results
from objmap.cli import fail, run_main
from objmap.data.frame import DataError
from objmap.fusion.sampling import fused_logits
from objmap.networks.io import WeightsError, load_weights

__all__ = ["METHODS", "VIEWS", "cache_root", "deepsdf_method", "fit_code", "free_space_points", "ours_method", "main"]

PROG = "objmap.bench.reconstruction"
_USAGE = (
    "usage: python -m objmap.bench.reconstruction [quick=true] [out=DIR] [shapes=DIR] [limit=N] "
    "[views=1,2,3,5,10] [methods=tsdf,deepsdf,conet,ours] [root=DIR] [profile=NAME] [completion_weights=PATH] "
    "[conet_weights=PATH] [deepsdf_weights=PATH] [shapes_up=auto|y|z] [n_iou=N] [deepsdf_iters=N] [lambda_z1=W] "
    "[fused_weight=W] [resume=true]"
)
METHODS = ("tsdf", "deepsdf", "conet", "ours")
VIEWS = (1, 2, 3, 5, 10)
_NETS = ("completion", "conet", "deepsdf")
_NAMES = {"completion": "ours_z0"}  # evaluate_completion's name -> the benchmark's


def cache_root(
    root: str | os.PathLike, shapes: str | None, views: tuple[int, ...] = VIEWS, resolution: int = 32
) -> Path:
    """Where the benchmark's observations are cached:
    ``<root>/bench/reconstruction/views-<k_k_...>[_res<n>][/shapes-<hash>]`` (the view counts and a volume
    resolution other than 32 are part of the cache's settings, so each has its own folder)."""
    from objmap.eval.nets import shapes_root

    name = "views-" + "_".join(map(str, views)) + ("" if resolution == 32 else f"_res{resolution}")
    base = Path(root) / "bench" / "reconstruction" / name
    return shapes_root(base, shapes) if shapes else base


def free_space_points(obs: dict, n: int, seed: int, far: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """Observed free space from the fused TSDF: voxel centres seen in front of the surface (weight > 0 and
    0.2 < tsdf < 1), whose SDF is bounded by the TSDF's distance ``tsdf * truncation`` (approximately: the cache
    fuses depth differences along the optical axis, which are shorter than along the pixel's ray by its cosine,
    at most ~4% at the image corners here), and with ``far`` also the observed empty space beyond the truncation
    band (weight > 0, tsdf = 1; bound ``inf``), half and half; at most ``n``.

    Returns:
        ``(points (F, 3), bound (F,))`` in the volume's canonical frame (``F`` may be 0: nothing observed).
    """
    tsdf, weight, size = obs["tsdf"], obs["weight"], obs["volume_size"]
    R = tsdf.shape[0]
    g = torch.Generator().manual_seed(seed)
    seen = weight > 0
    groups = [torch.nonzero(seen & (tsdf > 0.2) & (tsdf < 1.0))]
    if far:
        groups.append(torch.nonzero(seen & (tsdf >= 1.0)))
    per = n // len(groups)
    picked = []
    for i, idx in enumerate(groups):
        k = per if i < len(groups) - 1 else n - per * (len(groups) - 1)
        picked.append(idx[torch.randperm(len(idx), generator=g)[:k]] if len(idx) > k else idx)
    idx = torch.cat(picked)
    pts = (idx.float() + 0.5) * (size / R) - size / 2
    vals = tsdf[idx[:, 0], idx[:, 1], idx[:, 2]]
    bound = torch.where(vals < 1.0, vals * obs["truncation"], torch.full_like(vals, math.inf))
    return pts, bound


def _surface_points(obs: dict, n: int, seed: int) -> torch.Tensor:
    pts = obs["cloud"][obs["cloud_valid"]].float()
    if len(pts) > n:
        g = torch.Generator().manual_seed(seed)
        pts = pts[torch.randperm(len(pts), generator=g)[:n]]
    return pts


def deepsdf_method(net: torch.nn.Module, n_iters: int = 300) -> Callable[[dict], Callable]:
    """The ``deepsdf`` method: :math:`F_0`'s code fitted to the observation; the logit is :math:`-F_0`."""
    from objmap.networks.latent import fit_latent_partial

    def make(obs: dict):
        surface = _surface_points(obs, 2048, 0)
        free, free_max = free_space_points(obs, 2048, 1)
        if len(surface) == 0:
            return lambda p: torch.full((len(p),), -1.0)  # nothing observed: nothing reconstructed
        if len(free) == 0:  # no observed free space: the surface term alone (a mean over no point would be NaN)
            free, free_max = surface[:1], torch.full((1,), math.inf)
            z = fit_latent_partial(net, surface, free, free_max, n_iters=n_iters, free_weight=0.0)
        else:
            z = fit_latent_partial(net, surface, free, free_max, n_iters=n_iters)
        return lambda p, z=z: -net(p.float()[None], z[None])[0].float()

    return make


def fit_code(net: torch.nn.Module, feats, obs: dict, estimator_cfg=None):
    r""":math:`z_1` fitted to an observation with the pose known: Gauss–Newton on the occupancy residuals of
    eq. fine loss (observed surface points at 0.5, free points at 0) and the :math:`z_1` prior, with the
    estimator's weights, point counts and iterations (:class:`~objmap.tracking.objects.ObjectEstimatorConfig`).
    The free points are observed voxels within the truncation band in front of the surface
    (:func:`free_space_points` without ``far``); the mapper samples them along its pixels' rays, 3 cm and more in
    front of the measured depth — the same residuals on a fused volume instead of one frame.

    Returns:
        ``(z1 (L,) float32, info)``: zeros and ``None`` when nothing was observed; the solver's
        :class:`~objmap.optim.solver.SolverInfo` otherwise (a failed or non-finite solve keeps zeros).
    """
    from objmap.optim.problem import ResidualBlock
    from objmap.optim.solver import SolverParams, solve
    from objmap.tracking.objects import ObjectEstimatorConfig

    cfg = estimator_cfg or ObjectEstimatorConfig()
    z1 = torch.zeros(net.latent_dim, dtype=torch.float64)
    surface = _surface_points(obs, cfg.n_points, 0)
    if len(surface) == 0:
        return z1.float(), None
    free, _ = free_space_points(obs, cfg.n_free, 1, far=False)
    pts = torch.cat([surface, free]).double()
    target = torch.cat([torch.full((len(surface),), 0.5), torch.zeros(len(free))]).double()
    data = torch.cat([pts, target[:, None]], -1)
    wo, wz = (cfg.lambda_o / len(data)) ** 0.5, cfg.lambda_z1**0.5

    def r_occ(_, z_, datum):
        logit = net.decode(feats, datum[None, :3].float(), z_.float()[None])[0]
        return wo * (torch.sigmoid(logit).to(datum.dtype) - datum[3])

    blocks = [
        ResidualBlock(r_occ, data, name="occupancy"),
        ResidualBlock(lambda _P, z_, _d: wz * z_, None, name="z1_prior"),
    ]
    params = SolverParams(max_iters=cfg.dense_iters, rel_tol=cfg.rel_tol)
    _, z_fit, info = solve(blocks, None, z1, pose_dof=0, params=params)
    if bool(info.failed) or not torch.isfinite(z_fit).all():
        return z1.float(), info  # never a NaN code
    return z_fit.float(), info


def ours_method(net: torch.nn.Module, estimator_cfg=None, fused_weight: float = 0.0) -> Callable[[dict], Callable]:
    """The ``ours`` method: :math:`F_1`'s features of the TSDF and its code fitted by :func:`fit_code`;
    ``fused_weight > 0``: its logits made to keep the fused surface where the views saw it, as the mapper's
    final meshes with ``mapper.mesh_fused_weight`` (:func:`~objmap.fusion.sampling.fused_logits`)."""

    def make(obs: dict):
        tsdf, weight = obs["tsdf"], obs["weight"]
        feats = net.encode(tsdf[None], weight[None])
        z1, _ = fit_code(net, feats, obs, estimator_cfg)

        def fn(p, z1=z1):
            logits = net.decode(feats, p.float()[None], z1[None])[0]
            if fused_weight > 0:
                logits = fused_logits(logits, tsdf.float(), weight.float(), p.float(), obs["volume_size"], fused_weight)
            return logits

        return fn

    return make


def _table(results: dict, views: tuple[int, ...], methods: list[str], n_shapes: int, what: str) -> str:
    rows = [
        f"Reconstruction on {n_shapes} {what} (IoU higher is better; Chamfer-L1 and completeness lower; "
        "unit-diagonal frame):",
        "",
        "| views | " + " | ".join(f"{m} IoU" for m in methods) + " | "
        + " | ".join(f"{m} compl." for m in methods) + " |",
        "|---:|" + "---:|" * (2 * len(methods)),
    ]  # fmt: skip
    for k in views:
        r = results[f"views_{k}"]
        best_iou = max(r[m]["iou"] for m in methods)
        best_c = min((r[m]["completeness"] for m in methods if math.isfinite(r[m]["completeness"])), default=None)

        def cell(v, best):
            return f"**{v:.3f}**" if v == best else (f"{v:.3f}" if math.isfinite(v) else "—")

        rows.append(
            f"| {k} | " + " | ".join(cell(r[m]["iou"], best_iou) for m in methods) + " | "
            + " | ".join(cell(r[m]["completeness"], best_c) for m in methods) + " |"
        )  # fmt: skip
    return "\n".join(rows)


def _plot(results: dict, views: tuple[int, ...], methods: list[str]):
    def draw(axes) -> None:
        for m in methods:
            axes[0].plot(views, [results[f"views_{k}"][m]["iou"] for k in views], "o-", label=m)
            axes[1].plot(views, [results[f"views_{k}"][m]["completeness"] for k in views], "o-", label=m)
        axes[0].set(xlabel="views", ylabel="IoU")
        axes[1].set(xlabel="views", ylabel="completeness (lower is better)")
        axes[0].legend(fontsize=8)

    return plot_writer(draw, (9, 3.5), ncols=2)


def _int(text: str, key: str) -> int:
    if not (text.strip().isdigit() and int(text) >= 1):
        raise ValueError(f"{key}: expected an integer >= 1, got {text!r}")
    return int(text)


def _number(text: str, key: str, zero: bool = False) -> float:
    """A finite number > 0 (``zero``: >= 0) from ``text``; a ``ValueError`` naming ``key`` otherwise."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (math.isfinite(value) and (value >= 0 if zero else value > 0)):
        raise ValueError(f"{key}: expected a number {'>=' if zero else '>'} 0, got {text!r}")
    return value


def _ints(text: str, key: str) -> tuple[int, ...]:
    try:
        vals = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ValueError(f"{key}: expected integers separated by commas, got {text!r}") from None
    if not vals or min(vals) < 1:
        raise ValueError(f"{key}: expected integers >= 1, got {text!r}")
    return vals


def _weights_id(path: str | None, name: str) -> str:
    """What identifies a weights file in the rows' settings: its SHA-256 (the shipped file where ``path`` is
    not given; a file that does not exist is left to :func:`~objmap.networks.io.load_weights` to name)."""
    import hashlib

    from objmap.networks.io import resolve_weights

    p = resolve_weights(path or None, name)
    return hashlib.sha256(p.read_bytes()).hexdigest()[:16] if p.is_file() else str(p)


def _profile_estimator(profile: str | None):
    """The object estimator's settings and the completion weights of ``infer.py``'s ``profile`` (``None``: its
    default profile), as the mapper would run them."""
    from objmap.cli import error_message, one_line
    from objmap.pipeline.run import compose_infer, mapper_config

    try:
        cfg = mapper_config(compose_infer([f"profile={profile}"] if profile else []).mapper)
    except Exception as e:  # Hydra's "Could not find 'profile/...'", with the options
        raise ValueError(f"profile={profile}: {error_message(e) or one_line(str(e))}") from e
    return cfg.estimator, (cfg.weights or {}).get("completion")


def main(argv: list[str] | None = None) -> int:
    """The command line (module docstring); 2 with one line on stderr for a bad argument, data or weights."""
    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__)
        return 0
    keys = ["quick", "out", "shapes", "shapes_up", "limit", "views", "methods", "root"]
    keys += ["completion_weights", "conet_weights", "deepsdf_weights", "n_iou", "deepsdf_iters", "lambda_z1", "resume"]
    keys += ["fused_weight", "profile"]
    try:
        args = parse_args(argv, dict.fromkeys(keys, ""), _USAGE)
        quick = parse_bool(args.get("quick", "false"), "quick")
        resume = parse_bool(args.get("resume", "false"), "resume")
        views = _ints(args.get("views", ",".join(map(str, VIEWS))), "views")
        limit = _int(args["limit"], "limit") if "limit" in args else (5 if quick else None)
        n_iou = _int(args["n_iou"], "n_iou") if "n_iou" in args else (10_000 if quick else 100_000)
        iters = _int(args.get("deepsdf_iters", "300"), "deepsdf_iters")
        estimator, profile_weights = _profile_estimator(args.get("profile"))
        lambda_z1 = _number(args["lambda_z1"], "lambda_z1") if "lambda_z1" in args else estimator.lambda_z1
        completion_weights = args.get("completion_weights", profile_weights)
        fused_weight = _number(args.get("fused_weight", "0"), "fused_weight", zero=True)
        methods = [m.strip() for m in args.get("methods", ",".join(METHODS)).split(",") if m.strip()]
        bad = [m for m in methods if m not in METHODS]
        if bad or not methods:
            raise ValueError(f"methods: expected some of {','.join(METHODS)}, got {args.get('methods')!r}")
    except ValueError as e:
        return fail(PROG, str(e))
    shapes = args.get("shapes")
    root = args.get("root", os.environ.get("OBJMAP_CACHE", ".cache/objmap"))
    out = Path(args.get("out") or default_out("reconstruction"))
    torch.manual_seed(0)
    try:
        from objmap.data.prepare import ensure_cache
        from objmap.eval.completion import evaluate_completion

        # every method's volumes at the resolution of the profile's F1 (64: the default's), whether or not ours runs
        profile_f1 = load_weights(completion_weights, "completion")
        resolution = int(profile_f1.resolution)
        f1 = profile_f1 if "ours" in methods else None
        croot = cache_root(root, shapes, views, resolution)
        n_shapes = limit if limit is not None else (None if shapes else 50)
        ensure_cache(
            "completion", croot, split="test", limit=n_shapes, views=",".join(map(str, views)),
            **({"resolution": resolution} if resolution != 32 else {}),
            **({"shapes": shapes, "shapes_up": args.get("shapes_up", "auto")} if shapes else {}),
        )  # fmt: skip
        conet = load_weights(args.get("conet_weights"), "conet") if "conet" in methods else None
        extra = {}
        if "deepsdf" in methods:
            extra["deepsdf"] = deepsdf_method(load_weights(args.get("deepsdf_weights"), "deepsdf").eval(), iters)
        if "ours" in methods:
            extra["ours"] = ours_method(f1.eval(), replace(estimator, lambda_z1=lambda_z1), fused_weight)
        rows_path = out / "rows.json"
        if not resume:
            rows_path.unlink(missing_ok=True)
        given = {**args, "completion_weights": completion_weights}
        weights = {f"{m}_weights": _weights_id(given.get(f"{m}_weights"), m) for m in _NETS}
        settings = {**weights, "deepsdf_iters": iters, "lambda_z1": lambda_z1, "fused_weight": fused_weight}
        metrics = evaluate_completion(
            f1, conet, croot, views=views, limit=n_shapes, n_iou=n_iou, n_surface=n_iou, extra=extra,
            progress=True, rows_path=rows_path, settings=settings,
        )  # fmt: skip
    except (DataError, WeightsError) as e:
        return fail(PROG, e)
    except ValueError as e:
        return fail(PROG, str(e))
    shown = [m for m in ("tsdf", "deepsdf", "conet", "ours") if m in methods] + (["ours_z0"] if f1 is not None else [])
    results = {}
    for k in views:
        r = metrics[f"views_{k}"]
        results[f"views_{k}"] = {
            _NAMES.get(m, m): {key: r[m][key] for key in ("iou", "chamfer_l1", "completeness", "n_shapes")}
            for m in r
            if _NAMES.get(m, m) in shown
        }

    def renamed(cell):
        if not isinstance(cell, dict):
            return cell
        return {_NAMES.get(m, m): v for m, v in cell.items() if _NAMES.get(m, m) in shown}

    results["per_shape"] = [{k: renamed(v) for k, v in row.items()} for row in metrics.get("per_shape", [])]
    n = {
        "shapes": int(metrics["meta"]["shapes"]),
        "views": list(views),
        "iou_points": n_iou,
        "deepsdf_iters": iters,
        "lambda_z1": lambda_z1,
        "fused_weight": fused_weight,
        "completion_weights": completion_weights,  # None: the shipped completion.pt
    }
    what = f"models of {shapes}" if shapes else "procedural test chairs"
    table = _table(results, views, shown, n["shapes"], what)
    paper = {"note": "the paper's reconstruction figure has no table of numbers; none is copied"}
    command = " ".join(["python -m", PROG, *argv])
    path = write_results(out, "reconstruction", quick, command, n, results, paper, table, _plot(results, views, shown))
    print(table)
    print(f"\n{PROG}: {n['shapes']} shapes -> {path.parent}")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(PROG, main))
