r"""Object tracking against five baselines at frame gaps 1, 2 and 4 (the paper's Sec. IV-B, Table I).

::

    python -m objmap.bench.object_tracking [quick=true] [out=DIR] [seeds=0-9] [sequences=DIR[,DIR...]]
        [gaps=1,2,4] [methods=ours,prior,nocs,icp_point_to_plane,icp_colored,rgbd_odometry] [frames=N]
        [threads=auto|N] [resume=true] [root=.cache/objmap] [profile=NAME] [mapper.KEY=VALUE ...]

Sequences: the ``tracking`` preset of the synthetic world (:func:`objmap.world.presets.tracking_preset`: one
test-split chair moving in front of a static camera, 200 frames, four random lights, Kinect-like depth noise),
one per seed of ``seeds`` (``0-9``: ten chairs; ``quick=true``: seeds 0 and 1, the first 40 frames), built once
into ``<root>/sequences/tracking_seed<k>`` (where ``infer.py data.demo.preset=tracking`` finds them too); or
the TUM-layout folders of ``sequences=DIR`` with ``objects/`` ground truth, every chair of each. Each sequence is
subsampled at each gap of ``gaps`` (frames ``0, g, 2g, ...`` of the first ``frames``) and every method tracks
every ground-truth chair on the same frames, from the ground-truth masks:

- ``ours``: the mapper (``infer.py``'s :func:`~objmap.pipeline.run.run_sequence`: initialisation, coarse
  estimation, dense refinement with :math:`F_1`, fusion, completion; its own camera tracking), the map object
  the mapper's evaluation associates with the chair;
- ``prior``: the same mapper without the dense refinement (``mapper.estimator.dense_iters=0``): the pose from the
  coarse estimation with :math:`F_0` alone, the paper's "Prior" (DSP-SLAM-like) ablation;
- ``nocs``: :math:`F_n` + the weighted Umeyama solve on every frame alone (the mapper's initialisation,
  :meth:`~objmap.tracking.objects.ObjectEstimator.initialise` on :func:`~objmap.tracking.objects.observe`'s
  points), the paper's NOCS ablation;
- ``icp_point_to_plane``, ``icp_colored``: Open3D's point-to-plane ICP and coloured ICP (Park et al. 2017) of the
  chair's masked points of one frame onto the next (voxel size ``voxel``, 1 cm; normals from a 3 cm
  neighbourhood; correspondences within ``max_distance``, 5 cm), and ``rgbd_odometry``: Open3D's RGB-D odometry
  (Steinbrücker et al. 2011, the hybrid photometric and geometric term) on the masked RGB-D pair — each run
  frame to frame, initialised with the identity (two views, no motion model, as the paper's baselines), the
  relative motions chained from the first frame and taken to the world with the ground-truth camera poses (the
  re-parametrisation for object tracking: the object moves, the camera is known).

Every estimate is expressed in the first frame's camera (the mapper's world); a frame without an estimate
keeps the method's last one (a lost tracker reports where it last saw the chair, so losing it costs in every
metric), and a sequence where a method has no estimate for more than 10% of the frames counts as one of its
``failures``. Metrics (:func:`~objmap.metrics.trajectory.object_metrics`, the paper's definitions, its
first-frame alignment to the ground-truth canonical frame): ATE [m], RPE_t [m], RPE_R [deg] (between
consecutive subsampled frames), R_err [deg], t_err [m], averaged over the chairs (sequences);
``results["gap_<g>"][method] = {"ate", "rpe_t", "rpe_r", "r_err", "t_err", "n_sequences", "failures"}``,
``results["targets"]``: :func:`targets`; ``results["per_sequence"]``: one row per chair, gap and method;
``paper``: Table I of the paper (labelled).
Every trajectory is written as TUM lines to ``<out>/trajectories/<sequence>/<object>/<method>_gap<g>.txt``
(and ``gt_gap<g>.txt``), so any tool (evo) can re-score it; ``<out>/runs/`` holds the mapper's run folders.
``mapper.KEY=VALUE`` settings and ``profile=NAME`` (``conf/profile/``) go to the mapper of ``ours`` and
``prior`` (as ``infer.py``'s). ``resume=true``
keeps the rows already in ``<out>/rows.json`` (written after every one) and runs the rest.
"""

from __future__ import annotations

import json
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

__all__ = ["METHODS", "GAPS", "PAPER", "track_open3d", "track_nocs", "track_mapper", "score", "main"]

PROG = "objmap.bench.object_tracking"
_USAGE = (
    "usage: python -m objmap.bench.object_tracking [quick=true] [out=DIR] [seeds=0-9] [sequences=DIR[,DIR...]] "
    "[gaps=1,2,4] [methods=...] [frames=N] [threads=auto|N] [resume=true] [root=DIR] [profile=NAME] "
    "[mapper.KEY=VALUE ...]"
)
METHODS = ("ours", "prior", "nocs", "icp_point_to_plane", "icp_colored", "rgbd_odometry")
GAPS = (1, 2, 4)
METRICS = {"ate": "ATE", "rpe_t": "RPE_t", "rpe_r": "RPE_R", "r_err": "R_err", "t_err": "t_err"}
MISSING_FAILURE = 0.1  # a method without an estimate on more than this fraction of the frames failed there

_P = ("ate", "rpe_t", "rpe_r", "r_err", "t_err")
#: Table I of the paper (its ten ShapeNet chairs rendered with Blender, 200 frames each), by our method names.
PAPER = {
    "source": "the paper's Table I (its synthetic ShapeNet sequences), metres and degrees",
    "gap_1": {
        "ours": dict(zip(_P, (0.030, 0.027, 3.845, 3.931, 0.040))),
        "prior": dict(zip(_P, (0.044, 0.047, 8.200, 6.269, 0.068))),
        "rgbd_odometry": dict(zip(_P, (0.254, 0.106, 18.47, 32.25, 0.314))),
        "icp_point_to_plane": dict(zip(_P, (0.047, 0.035, 4.672, 5.970, 0.064))),
        "icp_colored": dict(zip(_P, (0.254, 0.114, 29.12, 56.18, 0.320))),
        "nocs": dict(zip(_P, (0.074, 0.059, 23.46, 37.87, 0.085))),
    },
    "gap_2": {
        "ours": dict(zip(_P, (0.033, 0.032, 5.243, 4.224, 0.043))),
        "prior": dict(zip(_P, (0.046, 0.052, 11.91, 8.063, 0.063))),
        "rgbd_odometry": dict(zip(_P, (1.068, 0.403, 30.89, 50.95, 1.309))),
        "icp_point_to_plane": dict(zip(_P, (0.070, 0.056, 8.570, 9.384, 0.087))),
        "icp_colored": dict(zip(_P, (0.536, 0.351, 36.69, 60.56, 0.568))),
        "nocs": dict(zip(_P, (0.074, 0.074, 21.65, 37.78, 0.084))),
    },
    "gap_4": {
        "ours": dict(zip(_P, (0.034, 0.038, 6.767, 4.834, 0.044))),
        "prior": dict(zip(_P, (0.043, 0.050, 17.20, 9.885, 0.061))),
        "rgbd_odometry": dict(zip(_P, (1.942, 0.866, 43.34, 68.86, 2.177))),
        "icp_point_to_plane": dict(zip(_P, (0.807, 0.442, 18.22, 20.16, 0.892))),
        "icp_colored": dict(zip(_P, (2.786, 1.885, 42.73, 77.89, 2.802))),
        "nocs": dict(zip(_P, (0.073, 0.085, 26.95, 35.41, 0.083))),
    },
}


def _log(message: str) -> None:
    print(f"{PROG}: {message}", file=sys.stderr, flush=True)


# ------------------------------------------------------------------------------------------------ sequences
def chair_ids(seq) -> list[int]:
    """The sequence's ground-truth chairs (``objects/`` of class ``chair``)."""
    return sorted(oid for oid, o in seq.objects.items() if o.cls == "chair")


def ground_truth(seq, oid: int, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(T_c0_object, T_c0_camera)`` of ``frames``, :math:`(N, 4, 4)` each, in the first frame's camera
    (NaN where the sequence has no pose); the cameras are the identity without camera ground truth."""
    cams = np.tile(np.eye(4), (len(frames), 1, 1))
    if seq.gt_poses is not None:
        cams = seq.gt_poses[frames].numpy().astype(np.float64)
    W = np.linalg.inv(cams[0]) if np.isfinite(cams[0]).all() else np.eye(4)
    obj = np.full((len(frames), 4, 4), np.nan)
    for k, f in enumerate(frames):
        T = seq.objects[oid].pose_at(float(seq.timestamps[f]))
        if T is not None:
            obj[k] = W @ T.numpy()
    return obj, W @ cams


# ------------------------------------------------------------------------------------------------ baselines
def _masked(frame, oid: int) -> tuple[np.ndarray, np.ndarray]:
    depth = torch.nan_to_num(frame.depth.double(), nan=0.0, posinf=0.0).numpy()
    mask = (frame.masks == oid).numpy() if frame.masks is not None else np.zeros(depth.shape, bool)
    return np.where(mask, depth, 0.0), mask


def _rgbd(frame, oid: int, intensity: bool = True):
    """The frame's masked RGB-D image for Open3D: intensity (odometry) or colour (coloured point clouds)."""
    import open3d as o3d

    depth, _ = _masked(frame, oid)
    color = o3d.geometry.Image(np.ascontiguousarray(frame.rgb.numpy()))
    return o3d.geometry.RGBDImage.create_from_color_and_depth(
        color, o3d.geometry.Image(depth.astype(np.float32)), depth_scale=1.0, depth_trunc=1e3,
        convert_rgb_to_intensity=intensity,
    )  # fmt: skip


def _intrinsic(frame):
    import open3d as o3d

    H, W = frame.depth.shape
    K = frame.K.numpy()
    return o3d.camera.PinholeCameraIntrinsic(W, H, K[0, 0], K[1, 1], K[0, 2], K[1, 2])


def _cloud(frame, oid: int, voxel: float):
    import open3d as o3d

    pc = o3d.geometry.PointCloud.create_from_rgbd_image(_rgbd(frame, oid, intensity=False), _intrinsic(frame))
    pc = pc.voxel_down_sample(voxel)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel, max_nn=30))
    pc.orient_normals_towards_camera_location(np.zeros(3))
    return pc


def _relative_open3d(method: str, a, b, intrinsic, max_distance: float, voxel: float) -> np.ndarray | None:
    r"""The object's motion :math:`T_{ab}` (points of frame a's camera to frame b's, :math:`x_b = T_{ab} x_a`)
    from two masked frames, or ``None`` where the method fails (too few points, odometry not converged)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    if method == "rgbd_odometry":
        odo = o3d.pipelines.odometry
        ok, T, _ = odo.compute_rgbd_odometry(
            a, b, intrinsic, np.eye(4), odo.RGBDOdometryJacobianFromHybridTerm(), odo.OdometryOption()
        )
        return np.asarray(T) if ok else None
    if len(a.points) < 10 or len(b.points) < 10:
        return None
    crit = reg.ICPConvergenceCriteria(max_iteration=50)
    try:
        if method == "icp_point_to_plane":
            estimation = reg.TransformationEstimationPointToPlane()
            res = reg.registration_icp(a, b, max_distance, np.eye(4), estimation, crit)
        else:
            estimation = reg.TransformationEstimationForColoredICP()
            res = reg.registration_colored_icp(a, b, max_distance, np.eye(4), estimation, crit)
    except RuntimeError:  # Open3D gives up on a degenerate pair (coloured ICP without enough correspondences)
        return None
    return np.asarray(res.transformation) if res.fitness > 0 else None


def track_open3d(
    method: str, seq, oid: int, frames: np.ndarray, cams: np.ndarray, max_distance: float = 0.05, voxel: float = 0.01
) -> np.ndarray:
    r"""``T_c0_object`` :math:`(N, 4, 4)` of ``frames`` by one of Open3D's frame-to-frame methods (module
    docstring), NaN where it failed (the chain goes on from the last pose); the first pose is the identity (the
    first-frame alignment of the metrics takes it onto the ground truth)."""
    if method not in ("icp_point_to_plane", "icp_colored", "rgbd_odometry"):
        raise ValueError(f"method: expected an Open3D baseline, got {method!r}")
    intrinsic = _intrinsic(seq[int(frames[0])])
    grab = (lambda f: _rgbd(f, oid)) if method == "rgbd_odometry" else (lambda f: _cloud(f, oid, voxel))
    est = np.full((len(frames), 4, 4), np.nan)
    P, prev = np.eye(4), grab(seq[int(frames[0])])
    est[0] = P
    for k in range(1, len(frames)):
        cur = grab(seq[int(frames[k])])
        T_ab = _relative_open3d(method, prev, cur, intrinsic, max_distance, voxel)
        if T_ab is not None:
            # x_b = T_ab x_a in the cameras of a and b: in the first camera, P_b = C_b T_ab C_a^-1 P_a
            P = cams[k] @ T_ab @ np.linalg.inv(cams[k - 1]) @ P
            est[k] = P
        prev = cur
    return est


def track_nocs(estimator, seq, oid: int, frames: np.ndarray, cams: np.ndarray) -> np.ndarray:
    """``T_c0_object`` of ``frames`` from :math:`F_n` + Umeyama on each frame alone (NaN: too few points)."""
    from objmap.tracking.objects import observe, sim3_to_pose

    est = np.full((len(frames), 4, 4), np.nan)
    for k, f in enumerate(frames):
        frame = seq[int(f)]
        if frame.masks is None:
            continue
        obs = observe(frame.depth, frame.K, frame.masks == oid, estimator.cfg, seed=int(f))
        if obs is None:
            continue
        T_co, _ = sim3_to_pose(estimator.initialise(obs.points, seed=int(f)))
        if torch.isfinite(T_co).all():
            est[k] = cams[k] @ T_co.cpu().numpy()
    return est


def track_mapper(
    seq, root: Path, frames: np.ndarray, run_dir: Path, threads: str = "auto", extra: list[str] | None = None
) -> dict[int, np.ndarray]:
    """Per ground-truth chair, ``T_c0_object`` of ``frames`` from the mapper on those frames (NaN where the map
    object the mapper's evaluation associates with it has no pose; all NaN where none is associated)."""
    from objmap.data.tum import read_tum_trajectory
    from objmap.pipeline.run import compose_infer, run_sequence

    stride = int(frames[1] - frames[0]) if len(frames) > 1 else 1
    cfg = compose_infer([
        f"data.root={root}", f"data.stride={stride}", f"data.stop={int(frames[-1]) + 1}", f"threads={threads}",
        "output.summary=false", "output.tensorboard=false", "segmentation=gt", *(extra or []),
    ])  # fmt: skip
    metrics = run_sequence(cfg, run_dir, progress=False)
    stamps = seq.timestamps.numpy()[frames]
    out = {}
    for oid in chair_ids(seq):
        est = np.full((len(frames), 4, 4), np.nan)
        mapped = ((metrics.get("objects") or {}).get(str(oid)) or {}).get("mapped_id")
        path = run_dir / "objects" / str(mapped) / "trajectory.txt"
        if mapped is not None and path.is_file():
            t, T = read_tum_trajectory(path)
            for ti, Ti in zip(t, T):
                k = int(np.argmin(np.abs(stamps - ti)))
                if abs(stamps[k] - ti) < 1e-4:
                    est[k] = Ti
        out[oid] = est
    return out


# ------------------------------------------------------------------------------------------------ scoring
def hold_last(est: np.ndarray) -> tuple[np.ndarray, int]:
    """The trajectory with each missing frame after the first estimate holding the last estimate, and how many
    frames (from the first frame on) had none."""
    out = est.copy()
    have = np.isfinite(est).all(axis=(1, 2))
    missing = int((~have).sum())
    last = None
    for k in range(len(out)):
        if have[k]:
            last = out[k]
        elif last is not None:
            out[k] = last
    return out, missing


def score(est: np.ndarray, gt: np.ndarray) -> dict:
    """The paper's metrics of one trajectory (module docstring) with ``missing`` and ``failed``."""
    from objmap.metrics.trajectory import object_metrics

    filled, missing = hold_last(est)
    m = object_metrics(filled, gt, delta=1)
    row = {k: float(m[v]) for k, v in METRICS.items()}
    row["missing"] = missing
    row["frames"] = len(est)
    row["failed"] = bool(missing > MISSING_FAILURE * len(est) or not all(math.isfinite(row[k]) for k in METRICS))
    return row


def aggregate(rows: list[dict], gaps, methods) -> dict:
    """``results["gap_<g>"][method]``: the metrics averaged over the sequences (finite ones), with
    ``n_sequences`` and ``failures``."""
    out = {}
    for g in gaps:
        out[f"gap_{g}"] = {}
        for m in methods:
            sel = [r for r in rows if r["gap"] == g and r["method"] == m]
            cell = {}
            for k in METRICS:
                v = [r[k] for r in sel if r.get(k) is not None and math.isfinite(r[k])]
                cell[k] = float(np.mean(v)) if v else float("nan")
            cell["n_sequences"] = len(sel)
            cell["failures"] = sum(bool(r.get("failed", True)) for r in sel)
            out[f"gap_{g}"][m] = cell
    return out


def targets(results: dict, gaps, methods) -> dict:
    """Issue 14's targets on a run: ``ours_best_ate`` (ours has the lowest mean ATE at every gap) and
    ``ours_ate_3cm`` (ours' mean ATE at most 0.030 m at every gap); ``None`` where ours was not run."""
    if "ours" not in methods:
        return {"ours_best_ate": None, "ours_ate_3cm": None}
    ates = {g: {m: results[f"gap_{g}"][m]["ate"] for m in methods} for g in gaps}
    ok = lambda x: x is not None and math.isfinite(x)  # noqa: E731
    best = all(ok(a["ours"]) and all(not ok(v) or a["ours"] <= v for v in a.values()) for a in ates.values())
    return {"ours_best_ate": best, "ours_ate_3cm": all(ok(a["ours"]) and a["ours"] <= 0.030 for a in ates.values())}


def _write_tum(path: Path, stamps: np.ndarray, T: np.ndarray) -> None:
    from objmap.data.tum import write_tum_trajectory

    keep = np.isfinite(T).all(axis=(1, 2))
    path.parent.mkdir(parents=True, exist_ok=True)
    write_tum_trajectory(path, stamps[keep], T[keep])


def _table(results: dict, gaps, methods, n_seq: int, what: str) -> str:
    lines = [f"Object tracking on {n_seq} {what} (mean over sequences; the paper's Table I in brackets)", ""]
    for g in gaps:
        lines += [f"gap {g}:", "", "| method | ATE m | RPE_t m | RPE_R deg | R_err deg | t_err m | failures |"]
        lines.append("|---|---:|---:|---:|---:|---:|---:|")
        for m in methods:
            c, p = results[f"gap_{g}"][m], PAPER[f"gap_{g}"].get(m, {})
            cells = [
                f"{c[k]:.3f}" + (f" ({p[k]:.3f})" if k in p else "") if k in ("ate", "rpe_t", "t_err") else
                f"{c[k]:.2f}" + (f" ({p[k]:.2f})" if k in p else "")
                for k in METRICS
            ]  # fmt: skip
            lines.append(f"| {m} | " + " | ".join(cells) + f" | {c['failures']}/{c['n_sequences']} |")
        lines.append("")
    return "\n".join(lines)


def _plot(results: dict, gaps, methods):
    def draw(ax) -> None:
        w = 0.8 / max(len(methods), 1)
        for i, m in enumerate(methods):
            ys = [results[f"gap_{g}"][m]["ate"] for g in gaps]
            ax.bar(np.arange(len(gaps)) + i * w, ys, w, label=m)
        ax.set(xticks=np.arange(len(gaps)) + 0.4 - w / 2, xticklabels=[f"gap {g}" for g in gaps])
        ax.set(ylabel="object ATE [m] (log)", yscale="log")
        ax.legend(fontsize=7)

    return plot_writer(draw, (7, 3.5))


def _ints(text: str, key: str, least: int = 1) -> list[int]:
    out = []
    for part in text.split(","):
        part = part.strip()
        lo, _, hi = part.partition("-")
        if not (lo.isdigit() and (not hi or hi.isdigit())):
            raise ValueError(f"{key}: expected integers like 1,2,4 or 0-9, got {text!r}")
        out += list(range(int(lo), int(hi or lo) + 1))
    if not out or min(out) < least:
        raise ValueError(f"{key}: expected integers >= {least}, got {text!r}")
    return out


# ------------------------------------------------------------------------------------------------ main
def main(argv: list[str] | None = None) -> int:
    """The command line (module docstring); 2 with one line on stderr for a bad argument or sequence."""
    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__)
        return 0
    keys = ["quick", "out", "seeds", "sequences", "gaps", "methods", "frames", "threads", "resume", "root"]
    passthrough = [a for a in argv if a.startswith(("mapper.", "profile=")) and "=" in a]
    try:
        args = parse_args([a for a in argv if a not in passthrough], dict.fromkeys(keys, ""), _USAGE)
        quick = parse_bool(args.get("quick", "false"), "quick")
        resume = parse_bool(args.get("resume", "false"), "resume")
        gaps = _ints(args.get("gaps", "1,2,4"), "gaps")
        seeds = parse_seeds(args.get("seeds", "0-1" if quick else "0-9"))
        n_frames = _ints(args["frames"], "frames", least=2)[0] if "frames" in args else (40 if quick else None)
        methods = [m.strip() for m in args.get("methods", ",".join(METHODS)).split(",") if m.strip()]
        bad = [m for m in methods if m not in METHODS]
        if bad or not methods:
            raise ValueError(f"methods: expected some of {','.join(METHODS)}, got {args.get('methods')!r}")
        threads = args.get("threads", "auto")
        if threads != "auto" and not (threads.isdigit() and int(threads) >= 1):
            raise ValueError(f"threads: expected auto or an integer >= 1, got {threads!r}")
    except ValueError as e:
        return fail(PROG, str(e))
    if passthrough and {"ours", "prior"} & set(methods):  # a bad setting: named before any work
        from objmap.pipeline.run import mapper_settings_error

        if (err := mapper_settings_error(passthrough)) is not None:
            return fail(PROG, err)
    root = Path(args.get("root", os.environ.get("OBJMAP_CACHE", ".cache/objmap")))
    out = Path(args.get("out") or default_out("object_tracking"))
    from objmap.data.tum import TUMSequence

    try:
        if "sequences" in args:
            folders = [Path(p.strip()) for p in args["sequences"].split(",") if p.strip()]
            for p in folders:
                if not p.is_dir():
                    raise DataError(f"sequences: {p} is not a folder (expected a TUM-layout sequence with objects/)")
        else:
            folders = [preset_sequence(root / "sequences", "tracking", s, log=_log) for s in seeds]
        seqs = [TUMSequence(p) for p in folders]
        for p, s in zip(folders, seqs):
            if not chair_ids(s):
                raise DataError(f"sequences: {p} has no chair in objects/ (expected object ground truth)")
            if not s.has_masks:
                raise DataError(f"sequences: {p} has no instance masks (expected masks/ with objects/)")
    except DataError as e:
        return fail(PROG, e)
    rows_path = out / "rows.json"
    rows = json.loads(rows_path.read_text()) if resume and rows_path.is_file() else []
    done = {(r["sequence"], r["object"], r["gap"], r["method"]) for r in rows}
    estimator = None
    if "nocs" in methods:
        from objmap.networks.io import load_weights
        from objmap.tracking.objects import ObjectEstimator, ObjectEstimatorConfig

        nets = [load_weights(None, n) for n in ("nocs", "deepsdf", "completion")]
        estimator = ObjectEstimator(*nets, ObjectEstimatorConfig())
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    for folder, seq in zip(folders, seqs):
        name = folder.name
        n = len(seq) if n_frames is None else min(n_frames, len(seq))
        for g in gaps:
            frames = np.arange(0, n, g)
            stamps = seq.timestamps.numpy()[frames]
            gts = {oid: ground_truth(seq, oid, frames) for oid in chair_ids(seq)}
            for oid, (G, _) in gts.items():
                _write_tum(out / "trajectories" / name / str(oid) / f"gt_gap{g}.txt", stamps, G)
            for m in methods:
                todo = [oid for oid in gts if (name, oid, g, m) not in done]
                if not todo:
                    continue
                t0 = time.perf_counter()
                ests: dict[int, np.ndarray] = {}
                try:
                    if m in ("ours", "prior"):
                        extra = passthrough + (["mapper.estimator.dense_iters=0"] if m == "prior" else [])
                        ests = track_mapper(seq, folder, frames, out / "runs" / m / f"{name}_gap{g}", threads, extra)
                    for oid in todo:
                        cams = gts[oid][1]
                        if m == "nocs":
                            ests[oid] = track_nocs(estimator, seq, oid, frames, cams)
                        elif m not in ("ours", "prior"):
                            ests[oid] = track_open3d(m, seq, oid, frames, cams)
                    error = None
                except (DataError, ValueError, RuntimeError) as e:  # one failed run loses only its own rows
                    error = f"{type(e).__name__}: {e}"
                for oid in todo:
                    row = {"sequence": name, "object": oid, "gap": g, "method": m, "seconds": time.perf_counter() - t0}
                    if error is None:
                        E = ests.get(oid, np.full_like(gts[oid][0], np.nan))
                        row.update(score(E, gts[oid][0]))
                        _write_tum(out / "trajectories" / name / str(oid) / f"{m}_gap{g}.txt", stamps, E)
                    else:
                        row.update({"failed": True, "error": error})
                    rows.append(row)
                    ate = row.get("ate")
                    print(
                        f"{PROG}: {name} chair {oid} gap {g} {m}: ATE "
                        + (f"{ate:.3f} m" if ate is not None and math.isfinite(ate) else "-")
                        + (f" ({row['error']})" if "error" in row else "")
                        + f" [{time.perf_counter() - t_start:.0f} s]",
                        file=sys.stderr, flush=True,
                    )  # fmt: skip
                rows_path.write_text(json.dumps(rows, indent=1, allow_nan=True))
    results = aggregate(rows, gaps, methods)
    results["targets"] = targets(results, gaps, methods)
    results["per_sequence"] = rows
    n_seq = len({(r["sequence"], r["object"]) for r in rows})
    what = "sequences of " + ",".join(map(str, folders)) if "sequences" in args else "tracking-preset chairs"
    table = _table(results, gaps, methods, n_seq, what)
    nd = {
        "sequences": n_seq,
        "gaps": gaps,
        "frames": n_frames,
        "methods": methods,
        "seconds": time.perf_counter() - t_start,
    }
    command = " ".join(["python -m", PROG, *argv])
    path = write_results(
        out, "object_tracking", quick, command, nd, results, PAPER, table, _plot(results, gaps, methods)
    )
    print(table)
    print(f"targets: {results['targets']}")
    print(f"\n{PROG}: {n_seq} chairs x {len(gaps)} gaps -> {path.parent}")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(PROG, main))
