r"""Evaluate the trained networks on the held-out test split of the procedural chairs.

::

    python -m objmap.eval.nets net=nocs        [weights=PATH] [root=.cache/objmap] [split=test] [out=JSON] [limit=N]
    python -m objmap.eval.nets net=deepsdf     [weights=PATH] [partial=true] ...
    python -m objmap.eval.nets net=completion  [weights=PATH] [conet_weights=PATH] ...

With ``shapes=DIR[,DIR...]`` (folders of meshes, :mod:`objmap.data.mesh_folders`; ``shapes_up=auto|y|z``) the
networks are evaluated on those real models instead: a test cache of them (every readable model, or the first
``limit``) is built, or reused, under ``<root>/shapes-<hash of the folders>/`` with the settings of
:data:`TEST_CACHES`, e.g. ``python -m objmap.eval.nets net=completion
shapes=../shared/data/chairs/modelnet10/test`` (ModelNet's own test split).

``weights`` defaults to the shipped file (``objmap/weights/<net>.pt``); a ``train.py`` checkpoint works too.
Prints the metrics and the issue's targets with PASS/FAIL and writes them as JSON (``out``, default
``outputs/eval/<net>.json``). The test caches are built once with (:data:`TEST_CACHES`)::

    python -m objmap.data.prepare task=nocs out=.cache/objmap split=test limit=100 samples_per_shape=4
    python -m objmap.data.prepare task=deepsdf out=.cache/objmap split=test limit=50
    python -m objmap.data.prepare task=completion out=.cache/objmap split=test limit=50 views=1,2,5,10

Metrics (as the paper defines them, Sec. IV): F_n + weighted Umeyama: rotation error (degrees), translation
error (fraction of the object's size, its bbox diagonal), scale error, success at 10 degrees / 5 cm, with 0%
and 10% outliers. F0: Chamfer-L1 of shapes reconstructed by latent optimisation from full SDF samples and from
one partial view. F1: IoU (100k uniform points in the box), Chamfer-L1 and completeness (100k surface points
each way, KD-tree) at 1, 2, 5, 10 views, beside the raw TSDF and the ConvONet-style baseline. With
``pose_jitter=DEG,TRANS,SCALE`` (e.g. ``4,0.015,0.03``, the spread the mapper's poses have) F1 is also scored on
each volume resampled in a canonical frame off by a random similarity of those standard deviations, read back
where the truth is (``completion_jittered``,
:func:`objmap.eval.completion.evaluate_completion`): how much of F1's offline accuracy survives the mapper's pose
errors.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable

import torch

from objmap.cli import fail, run_main
from objmap.data.frame import DataError
from objmap.networks.io import WeightsError, load_weights

__all__ = ["TEST_CACHES", "TARGETS", "evaluate", "check_targets", "ensure_shapes_cache", "shapes_root", "main"]

TEST_CACHES = {
    "nocs": "python -m objmap.data.prepare task=nocs out={root} split={split} limit=100 samples_per_shape=4",
    "deepsdf": "python -m objmap.data.prepare task=deepsdf out={root} split={split} limit=50",
    "completion": "python -m objmap.data.prepare task=completion out={root} split={split} limit=50 views=1,2,5,10",
}


def _get(d: dict, path: str) -> Any:
    for k in path.split("."):
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def _above_baselines(metrics: dict, views: tuple[int, ...]) -> tuple[bool, str]:
    rows = []
    ok = True
    for n in views:
        f1 = _get(metrics, f"views_{n}.completion.iou")
        others = [_get(metrics, f"views_{n}.{m}.iou") for m in ("tsdf", "conet")]
        if f1 is None or any(o is None for o in others):
            return False, f"missing views_{n} results"
        ok &= all(f1 > o for o in others)
        rows.append(f"{n} views: F1 {f1:.3f} vs TSDF {others[0]:.3f}, ConvONet {others[1]:.3f}")
    return ok, "; ".join(rows)


#: The issue's targets: (description, check(metrics) -> (passed, measured)).
TARGETS: dict[str, list[tuple[str, Callable[[dict], tuple[bool, str]]]]] = {
    "nocs": [
        (
            "median rotation error <= 10 deg at 10% outliers",
            lambda m: (
                _get(m, "outliers_10pct.rot_median_deg") <= 10,
                f"{_get(m, 'outliers_10pct.rot_median_deg'):.2f} deg",
            ),
        ),
        (
            "median translation error <= 3% of size at 10% outliers",
            lambda m: (_get(m, "outliers_10pct.trans_median") <= 0.03, f"{_get(m, 'outliers_10pct.trans_median'):.4f}"),
        ),
        (
            "median scale error <= 5% at 10% outliers",
            lambda m: (_get(m, "outliers_10pct.scale_median") <= 0.05, f"{_get(m, 'outliers_10pct.scale_median'):.4f}"),
        ),
    ],
    "deepsdf": [
        (
            "Chamfer-L1 <= 0.01 from full samples",
            lambda m: (
                _get(m, "full.chamfer_l1.mean") <= 0.01 and _get(m, "full.chamfer_l1.n_empty") == 0,
                f"{_get(m, 'full.chamfer_l1.mean'):.4f} (empty meshes: {_get(m, 'full.chamfer_l1.n_empty')})",
            ),
        ),
    ],
    "completion": [
        (
            "F1 IoU at 1 view >= 0.6",
            lambda m: (_get(m, "views_1.completion.iou") >= 0.6, f"{_get(m, 'views_1.completion.iou'):.3f}"),
        ),
        ("F1 IoU above the TSDF and ConvONet at 1, 5, 10 views", lambda m: _above_baselines(m, (1, 5, 10))),
    ],
}


def check_targets(net: str, metrics: dict) -> list[dict]:
    """``[{"target", "passed", "measured"}]`` for ``net``'s targets (a missing metric fails)."""
    rows = []
    for desc, fn in TARGETS[net]:
        try:
            passed, measured = fn(metrics)
        except (TypeError, KeyError) as e:
            passed, measured = False, f"not measured ({e})"
        rows.append({"target": desc, "passed": bool(passed), "measured": measured})
    return rows


def shapes_root(root: str | os.PathLike, shapes: str) -> Path:
    """Where the test caches of the real models of ``shapes`` go: ``<root>/shapes-<12 hex digits of the folders>``."""
    import hashlib

    folders = ",".join(os.path.abspath(f.strip()) for f in str(shapes).split(",") if f.strip())
    return Path(root) / f"shapes-{hashlib.sha256(folders.encode()).hexdigest()[:12]}"


#: Settings of the test caches (the commands of :data:`TEST_CACHES`), used with ``shapes``.
TEST_SETTINGS = {"nocs": {"samples_per_shape": 4}, "deepsdf": {}, "completion": {"views": "1,2,5,10"}}


def ensure_shapes_cache(
    net: str, root: str | os.PathLike, shapes: str, shapes_up: str = "auto", limit: int | None = None
) -> Path:
    """Build (or reuse) the test cache of ``net``'s task for the real models of ``shapes``; returns its root."""
    from objmap.data.prepare import ensure_cache

    out = shapes_root(root, shapes)
    ensure_cache(net, out, split="test", limit=limit, shapes=shapes, shapes_up=shapes_up, **TEST_SETTINGS[net])
    return out


def evaluate(
    net: str,
    root: str | os.PathLike,
    split: str = "test",
    weights: str | None = None,
    conet_weights: str | None = None,
    limit: int | None = None,
    partial: bool = True,
    device: str = "cpu",
    pose_jitter: tuple[float, float, float] | None = None,
) -> dict:
    """Metrics of ``net`` on ``root/<task>/<split>`` (see the module docstring)."""
    if net == "nocs":
        from objmap.eval.nocs import evaluate_nocs

        model = load_weights(weights, "nocs", device)
        if limit is not None:
            raise ValueError("limit: the nocs evaluation uses the whole cached split (build a smaller one instead)")
        return evaluate_nocs(model, root, split=split)
    if net == "deepsdf":
        from objmap.eval.deepsdf import evaluate_deepsdf

        model = load_weights(weights, "deepsdf", device)
        return evaluate_deepsdf(model, root, split=split, limit=limit, partial=partial)
    if net == "completion":
        from objmap.eval.completion import evaluate_completion

        f1 = load_weights(weights, "completion", device)
        conet = load_weights(conet_weights, "conet", device)
        return evaluate_completion(f1, conet, root, split=split, limit=limit, pose_jitter=pose_jitter)
    raise ValueError(f"net: expected one of {', '.join(TEST_CACHES)}, got {net!r}")


PROG = "objmap.eval.nets"
_USAGE = (
    "usage: python -m objmap.eval.nets net=nocs|deepsdf|completion [weights=PATH] [conet_weights=PATH] "
    "[root=DIR] [split=test] [limit=N] [partial=true|false] [out=JSON] [shapes=DIR[,DIR...]] [shapes_up=auto|y|z] "
    "[pose_jitter=DEG,TRANS,SCALE]"
)


def main(argv: list[str] | None = None) -> int:
    """The command line (module docstring); returns the exit status, 2 with one line on stderr for a bad
    argument, a missing cache or unusable weights."""
    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in argv):
        print(_USAGE)
        return 0
    args: dict[str, str] = {}
    for a in argv:
        if "=" not in a:
            return fail(PROG, f"argument {a!r}: expected key=value; {_USAGE}")
        k, v = a.split("=", 1)
        args[k] = v
    allowed = {"net", "weights", "conet_weights", "root", "split", "limit", "partial", "out", "shapes", "shapes_up"}
    allowed.add("pose_jitter")
    bad = sorted(set(args) - allowed)
    if bad:
        return fail(PROG, f"unknown key(s) {', '.join(bad)}; valid keys: {', '.join(sorted(allowed))}; {_USAGE}")
    if args.get("net") not in TEST_CACHES:
        got = f"got net={args['net']!r}" if "net" in args else "net= is missing"
        return fail(PROG, f"need net= one of {', '.join(TEST_CACHES)} ({got}); {_USAGE}")
    net = args["net"]
    root = args.get("root", os.environ.get("OBJMAP_CACHE", ".cache/objmap"))
    split = args.get("split", "test")
    try:
        limit = int(args["limit"]) if "limit" in args else None
    except ValueError:
        return fail(PROG, f"limit: expected an integer, got {args['limit']!r}")
    if limit is not None and limit < 1:
        return fail(PROG, f"limit: expected an integer >= 1, got {limit}")
    partial = args.get("partial", "true").lower() not in ("false", "0", "no")
    pose_jitter = None
    if "pose_jitter" in args:
        try:
            pose_jitter = tuple(float(v) for v in args["pose_jitter"].split(","))
            if len(pose_jitter) != 3 or not all(math.isfinite(v) and v >= 0 for v in pose_jitter):
                raise ValueError
        except ValueError:
            return fail(
                PROG,
                "pose_jitter: expected three numbers >= 0, DEG,TRANS,SCALE (e.g. 4,0.015,0.03), got "
                f"{args['pose_jitter']!r}",
            )
        if net != "completion":
            return fail(PROG, f"pose_jitter: only for net=completion, got net={net}")
    out = Path(args.get("out", f"outputs/eval/{net}.json"))
    torch.manual_seed(0)
    t0 = time.perf_counter()
    shapes = args.get("shapes")
    try:
        if shapes is not None:
            if net == "nocs" and limit is not None:
                return fail(PROG, "limit: the nocs evaluation uses the whole cache; with shapes= it has every model")
            root = ensure_shapes_cache(
                net, root, shapes, args.get("shapes_up", "auto"), None if net == "nocs" else limit
            )
            split = "test"
        metrics = evaluate(
            net, root, split, args.get("weights"), args.get("conet_weights"), limit, partial, pose_jitter=pose_jitter
        )
    except DataError as e:
        if shapes is not None:
            return fail(PROG, str(e))
        return fail(PROG, f"{e}; the {split} cache is built with: {TEST_CACHES[net].format(root=root, split=split)}")
    except ValueError as e:
        if shapes is None:
            raise
        return fail(PROG, str(e))
    except WeightsError as e:
        return fail(PROG, e)
    seconds = time.perf_counter() - t0
    targets = check_targets(net, metrics)
    result = {
        "net": net,
        "split": split,
        "root": str(root),
        "shapes": shapes,
        "weights": args.get("weights") or "shipped",
        "seconds": seconds,
        "metrics": metrics,
        "targets": targets,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(result, indent=2))
    os.replace(tmp, out)
    print(json.dumps({k: v for k, v in metrics.items() if k != "per_shape"}, indent=2))  # per shape: in the JSON
    for t in targets:
        print(f"[{'PASS' if t['passed'] else 'FAIL'}] {t['target']}: {t['measured']}")
    print(f"{net}: evaluated in {seconds:.0f} s -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(PROG, main))
