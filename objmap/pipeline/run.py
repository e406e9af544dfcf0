r"""Map a whole RGB-D sequence and write the outputs: what ``python infer.py`` runs.

:func:`run_sequence` reads a folder in the TUM layout (:class:`~objmap.data.tum.TUMSequence`; the embedded demo
sequence of the synthetic world is built into the cache on first use when ``data.root`` is null), steps an
:class:`~objmap.pipeline.mapper.ObjectMapper` through its frames with a progress bar, and writes, crash-safely
(:class:`~objmap.pipeline.outputs.MapWriter`: a crash or Ctrl-C leaves the outputs of the frames done):
``camera.txt``, ``objects/<id>/...``, ``timing.json``, ``summary.png``, TensorBoard events, and
``metrics.json`` when the sequence has ground truth (:func:`evaluate_map`).

Metrics, as the paper defines them (Sec. IV): camera ATE (RMSE, the first poses aligned: the map's world is the
first mapped camera, and the ground truth, a motion-capture world for real TUM data, is taken into it through that
frame's ground-truth pose; object ground truth too) and RPE; per ground-truth object, the mapped object associated
with it (Hungarian on the mean distance of their centres over common frames) with ATE, RPE_t, RPE_R, R_err, t_err
after aligning the first frame to the ground-truth canonical pose (:func:`objmap.metrics.trajectory.object_metrics`),
and IoU (100k points uniform in the ground-truth mesh's box), Chamfer-L1 and completeness (100k surface points each
way) of the completed and of the TSDF mesh, both taken into the ground truth's canonical frame through the first
tracked frame's poses. Objects mapped more than once (duplicates) are counted.
"""

from __future__ import annotations

import logging
import math
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
import trimesh
from omegaconf import DictConfig, OmegaConf
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from objmap.data.frame import DataError
from objmap.data.tum import TUMSequence
from objmap.metrics.surface import KDTREE, chamfer_to_reference, tsdf_occupancy
from objmap.metrics.trajectory import ate, object_metrics, rpe
from objmap.pipeline.mapper import MapperConfig, ObjectMapper
from objmap.pipeline.outputs import MapWriter
from objmap.runtime import describe, peak_rss_mb, resolve_threads, rss_mb
from objmap.tracking.camera import CameraTrackerConfig
from objmap.tracking.objects import ObjectEstimatorConfig

__all__ = ["compose_infer", "data_frames", "mapper_config", "mapper_settings_error", "open_sequence", "run_sequence",
           "evaluate_map"]  # fmt: skip

log = logging.getLogger("objmap.infer")


def _dataclass_from(cls, values: dict | None, where: str):
    values = dict(values or {})
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(f"{where}: unknown settings {unknown}; valid: {sorted(names)}")
    return cls(**values)


def mapper_config(cfg: DictConfig | dict) -> MapperConfig:
    """A :class:`MapperConfig` from the ``mapper`` node of ``conf/infer.yaml`` (unknown keys are an error)."""
    d = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
    est = _dataclass_from(ObjectEstimatorConfig, d.pop("estimator", None), "mapper.estimator")
    cam = _dataclass_from(CameraTrackerConfig, d.pop("camera", None), "mapper.camera")
    m = _dataclass_from(MapperConfig, d, "mapper")
    m.estimator, m.camera = est, cam
    return m


def compose_infer(overrides: list[str]) -> DictConfig:
    """``conf/infer.yaml`` composed with Hydra ``overrides`` (as ``python infer.py OVERRIDES`` would)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    with initialize_config_dir(str(Path(__file__).resolve().parents[2] / "conf"), version_base="1.3"):
        return compose("infer", overrides=overrides)


def mapper_settings_error(overrides: list[str]) -> str | None:
    """``None`` where ``infer.py`` would accept these overrides' mapper settings, else one line naming the
    override and what is wrong; so a command that runs ``infer.py`` many times says so before any work."""
    from hydra.errors import HydraException

    try:
        mapper_config(compose_infer(overrides).mapper)
    except (HydraException, ValueError, TypeError) as e:
        from objmap.cli import error_message, one_line

        return error_message(e) or f"{' '.join(overrides)}: {one_line(str(e)) or type(e).__name__}"
    return None


def data_downsample(data: DictConfig | dict) -> int:
    """``data.downsample`` (default 1), checked: an integer >= 1."""
    f = data.get("downsample", 1)
    if isinstance(f, bool) or not isinstance(f, int) or f < 1:
        raise ValueError(f"data.downsample: expected an integer >= 1 (2 maps 640x480 at 320x240), got {f!r}")
    return f


def _index_setting(data: DictConfig | dict, key: str, default: int | None, least: int) -> int | None:
    v = data.get(key, default)
    if v is None and default is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int) or v < least:
        raise ValueError(
            f"data.{key}: expected an integer >= {least}{' or null' if default is None else ''}, got {v!r}"
        )
    return v


def data_frames(data: DictConfig | dict, n: int, root: Path | str = "the sequence") -> np.ndarray:
    """The frame indices ``data.start``, ``data.stop`` and ``data.stride`` select from a sequence of ``n``
    frames (``start`` default 0, ``stop`` null for the end, ``stride`` default 1).

    Raises:
        ValueError: a setting that is not an integer (``start >= 0``, ``stop >= 1`` or null, ``stride >= 1``).
        DataError: the settings select no frame (``start`` at or beyond the end, or ``stop <= start``).
    """
    start = _index_setting(data, "start", 0, 0)
    stop = _index_setting(data, "stop", None, 1)
    stride = _index_setting(data, "stride", 1, 1)
    end = n if stop is None else min(stop, n)
    if start >= n:
        raise DataError(f"data.start={start}: beyond the last frame of {root} ({n} frames: 0..{n - 1})")
    if end <= start:
        raise DataError(f"data.stop={stop}: selects no frame after data.start={start} of {root} ({n} frames)")
    return np.arange(start, end, stride)


def open_sequence(data: DictConfig | dict) -> TUMSequence:
    """The sequence ``data.root`` names, or the demo sequence (built into ``data.demo.cache`` once)."""
    root = data.get("root")
    if root is None:
        from objmap.world.sequence import preset_sequence

        demo = data["demo"]
        try:
            root = preset_sequence(demo["cache"], demo["preset"], int(demo["seed"]), log=log.info)
        except ValueError as e:
            raise ValueError(f"data.demo.{e}") from None
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"data.root: {root} is not a folder (expected a TUM-layout sequence)")
    return TUMSequence(root, depth_factor=data.get("depth_factor"), intrinsics=data.get("intrinsics"))


# ------------------------------------------------------------------------------------------------ metrics
def _gt_object_poses(seq: TUMSequence, oid: int, frames: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Ground-truth ``T_world_object`` at ``frames``, in the map's world (``W @ T``), NaN where unknown."""
    info = seq.objects[oid]
    out = np.full((len(frames), 4, 4), np.nan)
    for k, f in enumerate(frames):
        T = info.pose_at(float(seq.timestamps[f]))
        if T is not None:
            out[k] = W @ T.numpy()
    return out


def _est_poses(rec, frames: np.ndarray) -> np.ndarray:
    out = np.full((len(frames), 4, 4), np.nan)
    for k, f in enumerate(frames):
        if int(f) in rec.trajectory:
            out[k] = rec.trajectory[int(f)][1]
    return out


def _to_gt_canonical(mesh: trimesh.Trimesh, s_est: float, T_est: np.ndarray, s_gt: float, T_gt: np.ndarray):
    A = np.linalg.inv(T_gt) @ T_est
    m = mesh.copy()
    m.apply_scale(s_est)
    m.apply_transform(A)
    m.apply_scale(1.0 / s_gt)
    return m


def _ground_truth_samples(gt_mesh: trimesh.Trimesh, n: int = 100_000) -> dict:
    """What the shape metrics compare with, drawn once per chair: ``n`` points uniform in its box and whether
    they are inside, and ``n`` surface samples with their KD-tree (:func:`chamfer_to_reference`)."""
    lo, hi = gt_mesh.bounds
    pts = np.random.default_rng(0).uniform(lo, hi, (n, 3))
    surface, _ = trimesh.sample.sample_surface(gt_mesh, n, seed=1)
    return {"n": n, "pts": pts, "inside": gt_mesh.contains(pts), "surface": surface, "tree": cKDTree(surface, **KDTREE)}


def _shape_metrics(
    mapper: ObjectMapper, obj_id: int, gt: dict, s_gt: float, T_gt: np.ndarray, T_est: np.ndarray
) -> dict:
    obj = mapper.objects[obj_id]
    pts, inside_gt, n = gt["pts"], gt["inside"], gt["n"]
    out: dict[str, Any] = {}
    # points of the gt canonical frame -> our canonical frame
    A = np.linalg.inv(T_est) @ T_gt
    ours = ((pts * s_gt) @ A[:3, :3].T + A[:3, 3]) / obj.scale
    for name, mesh in (("completed", obj.mesh_completed), ("tsdf", obj.mesh_tsdf)):
        if mesh is None or len(mesh.faces) == 0:
            out[name] = {"iou": 0.0, "chamfer_l1": float("nan"), "completeness": float("nan"), "empty": True}
            continue
        if name == "completed":
            field = mapper._completed_logits(obj, mapper.cfg.mesh_code, fused=True)  # the final mesh's field
            logits = field(torch.as_tensor(ours, dtype=torch.float32))
            inside = (logits > 0).numpy()
        else:
            q = torch.as_tensor(ours, dtype=torch.float32, device=obj.volume.tsdf.device)
            inside = tsdf_occupancy(obj.volume.tsdf, obj.volume.weight, q, obj.volume.size).cpu().numpy()
        union = np.logical_or(inside, inside_gt).sum()
        iou = float(np.logical_and(inside, inside_gt).sum() / union) if union else 0.0
        c = chamfer_to_reference(_to_gt_canonical(mesh, obj.scale, T_est, s_gt, T_gt), gt["surface"], gt["tree"], n)
        out[name] = {
            "iou": iou,
            "chamfer_l1": c["chamfer_l1"],
            "completeness": c["completeness"],
            "accuracy": c["accuracy"],
        }
    return out


def evaluate_map(mapper: ObjectMapper, seq: TUMSequence, frames: np.ndarray) -> dict | None:
    """Metrics of the map against the sequence's ground truth (module docstring); ``None`` without any."""
    if seq.gt_poses is None and not seq.objects:
        return None
    metrics: dict[str, Any] = {}
    _, _, T_cam = mapper.state.camera_poses()
    # the map's world is the first mapped camera; ground truth (a motion-capture world for real TUM data) is
    # taken into it through the first frame's ground-truth camera pose, where there is one
    W = np.eye(4)
    if seq.gt_poses is not None:
        gt = seq.gt_poses[frames].numpy()
        if np.isfinite(gt[0]).all():
            W = np.linalg.inv(gt[0])
        metrics["camera"] = {
            "ATE": ate(T_cam, gt, align="first")["rmse"],
            **{f"RPE_{k}": v for k, v in rpe(T_cam, gt).items() if k in ("trans_rmse", "rot_rmse_deg")},
        }
    gt_ids = [oid for oid, o in seq.objects.items() if o.cls in mapper.mapped or o.cls == "chair"]
    ours = list(mapper.state.objects.values())
    if not gt_ids:
        return metrics
    # associate mapped objects with ground-truth objects by the mean distance of their centres
    cost = np.full((len(ours), len(gt_ids)), 1e6)
    for i, rec in enumerate(ours):
        E = _est_poses(rec, frames)
        for j, oid in enumerate(gt_ids):
            G = _gt_object_poses(seq, oid, frames, W)
            both = ~np.isnan(E[:, 0, 0]) & ~np.isnan(G[:, 0, 0])
            if both.any():
                cost[i, j] = float(np.linalg.norm(E[both, :3, 3] - G[both, :3, 3], axis=-1).mean())
    rows, cols = linear_sum_assignment(cost) if len(ours) else ([], [])
    pairs = {gt_ids[c]: ours[r] for r, c in zip(rows, cols) if cost[r, c] < 0.5}
    per = {}
    for oid in gt_ids:
        info = seq.objects[oid]
        rec = pairs.get(oid)
        entry: dict[str, Any] = {"class": info.cls, "mapped_id": None if rec is None else rec.id}
        # duplicates: other mapped objects whose centre follows this ground-truth object
        G = _gt_object_poses(seq, oid, frames, W)
        entry["duplicates"] = 0
        for i, other in enumerate(ours):
            if rec is not None and other.id == rec.id:
                continue
            j = gt_ids.index(oid)
            if cost[i, j] < 0.3 * info.scale and np.argmin(cost[i]) == j:
                entry["duplicates"] += 1
        if rec is not None:
            E = _est_poses(rec, frames)
            entry.update(object_metrics(E, G))
            common = [k for k in range(len(frames)) if not np.isnan(E[k, 0, 0]) and not np.isnan(G[k, 0, 0])]
            # "shape": at the first common frame, first-frame aligned as the trajectory metrics (the estimate's
            # canonical frame taken onto the ground truth's there); "shape_last": the same at the last common
            # frame, so a moving object's shape is judged where the map holds it at the end too
            gt = _ground_truth_samples(trimesh.load(info.mesh_path, force="mesh"))
            for key, k in (("shape", common[0]), ("shape_last", common[-1])):
                try:
                    entry[key] = _shape_metrics(mapper, rec.id, gt, info.scale, G[k], E[k])
                except Exception as e:  # a degenerate mesh must not lose the other metrics
                    entry[key] = {"error": f"{type(e).__name__}: {e}"}
        # moving: its ground truth leaves its first place by more than 5 cm at some frame (a chair pulled out and
        # pushed back too), known whether or not it was mapped
        entry["moving"] = (
            bool(np.linalg.norm(G[:, :3, 3] - G[0, :3, 3], axis=-1).max() > 0.05) if not np.isnan(G).any() else None
        )
        per[str(oid)] = entry
    metrics["objects"] = per
    metrics["n_mapped"] = len(ours)
    metrics["n_gt"] = len(gt_ids)
    return metrics


# ------------------------------------------------------------------------------------------------ run
def run_sequence(cfg: DictConfig, out: Path, progress: bool = True) -> dict:
    """Map the sequence ``cfg.data`` names with ``cfg.mapper`` and write every output into ``out``."""
    from hydra.utils import instantiate
    from tqdm import tqdm

    viz = cfg.get("viz")
    if viz not in (None, "rerun"):
        raise ValueError(f"viz: expected null or 'rerun', got {viz!r}")
    if viz == "rerun":
        from objmap.viz.recording import RerunRecorder, require_rerun

        require_rerun()  # before any work: a missing extra is named at the door
    downsample = data_downsample(cfg.data)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(int(cfg.get("seed", 0)))
    seq = open_sequence(cfg.data)
    frames = data_frames(cfg.data, len(seq), seq.root)
    segmenter = instantiate(cfg.segmentation)
    if hasattr(segmenter, "check_sequence"):
        segmenter.check_sequence(seq)
    torch.set_num_threads(resolve_threads(cfg.get("threads", "auto")))
    mapper = ObjectMapper(mapper_config(cfg.mapper), segmenter)
    mapper.state.runtime = describe(mapper.device, f0_autocast=mapper.estimator.f0_autocast)
    log.info(
        "running on %s (%s, native bf16: %s): %d thread(s), F0 autocast %s",
        mapper.state.runtime.get("gpu", mapper.state.runtime["cpu"]),
        mapper.state.runtime["cpu_capability"],
        mapper.state.runtime["native_bf16"],
        torch.get_num_threads(),
        mapper.estimator.f0_autocast,
    )
    writer = MapWriter(out, flush_every=int(cfg.output.get("flush_every", 10)))
    recorder = RerunRecorder(out / "map.rrd") if viz == "rerun" else None
    tb = None
    if cfg.output.get("tensorboard", True):
        from torch.utils.tensorboard import SummaryWriter

        tb = SummaryWriter(str(out / "tensorboard"))

    def prepare(_state=None) -> None:
        for obj in mapper.objects.values():
            rec = mapper.state.objects.get(obj.id)
            if rec is not None:
                rec.mesh_completed, rec.mesh_tsdf = obj.mesh_completed, obj.mesh_tsdf
        mapper.state.timing = mapper.timer

    it = tqdm(frames, desc="mapping", unit="frame", disable=not progress)
    try:
        with writer.autoflush(lambda: mapper.state, prepare):
            rss = mapper.state.runtime.setdefault("rss_mb", [])
            for f in it:
                r = mapper.step(seq[int(f)].downsample(downsample))
                rss.append(round(rss_mb(), 1))
                mapper.state.runtime["peak_rss_mb"] = round(peak_rss_mb(), 1)
                writer.step(mapper.state, prepare)
                it.set_postfix(objects=len(mapper.objects), lost=len(r.lost))
                if recorder is not None:
                    recorder.log_frame(mapper.last_frame, r.T_world_camera, mapper.last_detections, mapper.objects)
                if tb is not None:
                    tb.add_scalar("camera/lost", float(r.camera_lost), int(f))
                    tb.add_scalar("map/objects", len(mapper.objects), int(f))
                    tb.add_scalar("time/frame_s", mapper.timer.frame_total(mapper.frame_count - 1), int(f))
                    tb.add_scalar("memory/rss_mb", rss[-1], int(f))
            mapper.finish()
            if recorder is not None:
                recorder.log_meshes(mapper.objects)
            prepare()
            metrics = evaluate_map(mapper, seq, frames)
            mapper.state.metrics = metrics
    finally:
        if recorder is not None:
            recorder.close()  # also after a crash or Ctrl-C: the recording of the frames done stays readable
    writer.flush(mapper.state)
    if cfg.output.get("summary", True) and mapper.last_frame is not None:
        from objmap.pipeline.summary import summary_objects, write_summary_png

        _, _, T_cam = mapper.state.camera_poses()
        last = mapper.last_frame
        write_summary_png(
            out / "summary.png",
            last.rgb.cpu().numpy(),
            mapper.last_detections,
            summary_objects(mapper.state.objects, last.index),
            last.K.cpu().numpy(),
            T_cam[-1],
            T_cam,
            title=f"{seq.root.name}: {len(mapper.objects)} objects, {len(frames)} frames",
        )
    if tb is not None:
        tb.close()
    log.info("timing per frame:\n%s", mapper.timer.table())
    if metrics:
        cam = metrics.get("camera", {})
        if cam:
            log.info("camera ATE %.2f cm", 100 * cam["ATE"])
        for oid, e in (metrics.get("objects") or {}).items():
            if e.get("mapped_id") is not None and not math.isnan(e.get("ATE", float("nan"))):
                sh = e.get("shape", {})
                log.info(
                    "gt object %s -> mapped %s: ATE %.2f cm, IoU completed %.3f / tsdf %.3f, duplicates %d",
                    oid,
                    e["mapped_id"],
                    100 * e["ATE"],
                    sh.get("completed", {}).get("iou", float("nan")),
                    sh.get("tsdf", {}).get("iou", float("nan")),
                    e["duplicates"],
                )
    log.info("outputs in %s", out)
    return metrics or {}
