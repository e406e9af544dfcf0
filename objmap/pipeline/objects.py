r"""The objects of the map: :class:`MappedObject`, one object's state, and the tests the mapper
(:class:`~objmap.pipeline.mapper.ObjectMapper`) runs on it with its :class:`~objmap.pipeline.config.MapperConfig`:
on its pose history, the static test (:func:`update_static`) and the motion test (:func:`static_motion_test`);
on its views, whether a solve shows motion at all (:func:`no_motion_evidence`),
whether a detection shows it mostly hidden (:func:`mostly_hidden`), and at the end of a sequence its
trajectory aligned to its final surface (:func:`refine_trajectory`)."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from objmap.fusion import TSDFVolume
from objmap.geometry.camera import backproject_depth
from objmap.geometry.lie import orthonormalise, se3_exp, se3_log, so3_exp, so3_log
from objmap.geometry.umeyama import umeyama
from objmap.pipeline.config import MapperConfig

__all__ = [
    "MappedObject",
    "MotionEvidence",
    "ReferenceView",
    "align_to_reference",
    "blend_poses",
    "frame_motion",
    "mostly_hidden",
    "shows_small_part",
    "motion_evidence",
    "motion_evidence_test",
    "motion_verdict",
    "no_motion_evidence",
    "pose_change",
    "reference_view",
    "refine_trajectory",
    "static_motion_test",
    "update_static",
]


@dataclass
class MappedObject:
    """One object of the map.

    Attributes:
        id, cls: the mapper's id (from 1) and the class.
        scale: metric size (bounding-box diagonal), fixed after the object is started.
        T_world_object: rigid pose at the last frame it was tracked.
        velocity: the motion of a frame (constant-velocity prediction): ``T_world_object`` of the last frame its
            pose changed relative to the one before, over the frames between (see ``held``).
        held: frames in a row its pose was held at its reference view's (no evidence of motion); the next
            change of its pose spans ``held + 1`` frames of its motion.
        z0, z1: latent codes of the prior and the posterior node.
        volume: the canonical TSDF.
        status: ``"tracked"``, ``"relocalised"``, ``"untracked"`` (no usable estimate in the last frame it
            was matched) or ``"lost"``.
        first_frame, last_frame: frames the object was first and last tracked.
        missed: frames in a row without a usable estimate (``lost_after`` of them: lost).
        history: world poses of its last tracked frames (the static test).
        static: its pose held still over the last ``static_frames`` tracked frames.
        solves: its last solved poses while static (the motion test's mean).
        suspect: the solves in a row beyond the static thresholds of its pose while static, not yet taken as
            motion (``motion_confirm``).
        seen: the fraction of its model's projection its detection covered in its last frames not mostly hidden
            (the reference of :func:`mostly_hidden`).
        anchor, travelled: where it was first seen (world) and the farthest it has been tracked from there.
        vanished: its place was seen empty (:func:`~objmap.pipeline.relocalisation.seen_empty`; until tracked
            again).
        last_solve: the mapper's frame count at its last pose solve.
        reference: its :class:`ReferenceView` (the motion evidence test), or ``None``.
        tracked_frames: frames it was tracked in (the frame that started it included): tentative while fewer than
            ``confirm_frames`` (see :class:`~objmap.pipeline.config.MapperConfig`).
        cut_start: started from a detection cut by the image border, its scale not yet estimated from whole
            views; rescale: those views' estimates so far, ``(scale, D, z0)`` (``rescale_views``).
        views: frame index -> that frame's object points in the world :math:`(n, 3)` (``refine_trajectory``:
            the trajectory's refinement at the end; empty without it).
        surface_reference: ``(reference, mesh_tsdf, ReferenceView)``: its reference with its fused surface
            added, as last built (``reference_surface``).
        mesh_completed, mesh_tsdf: the latest meshes (canonical frame); mesh_frame, mesh_fused: the frame count
            and ``n_fused`` when they were made.
    """

    id: int
    cls: str
    scale: float
    T_world_object: torch.Tensor
    z0: torch.Tensor
    z1: torch.Tensor
    volume: TSDFVolume
    velocity: torch.Tensor = field(default_factory=lambda: torch.eye(4, dtype=torch.float64))
    status: str = "tracked"
    first_frame: int = 0
    last_frame: int = 0
    n_fused: int = 0
    mesh_completed: trimesh.Trimesh | None = None
    mesh_tsdf: trimesh.Trimesh | None = None
    mesh_frame: int = -1
    mesh_fused: int = -1
    features: Any = None
    reference: ReferenceView | None = None
    missed: int = 0
    history: deque = field(default_factory=deque)
    solves: deque = field(default_factory=deque)
    suspect: list = field(default_factory=list)
    seen: deque = field(default_factory=lambda: deque(maxlen=10))
    anchor: torch.Tensor | None = None
    travelled: float = 0.0
    vanished: bool = False

    static: bool = False
    held: int = 0
    cut_start: bool = False
    rescale: list = field(default_factory=list)
    surface_reference: Any = None
    last_solve: int = -(10**9)
    tracked_frames: int = 1
    views: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.anchor is None:
            self.anchor = self.T_world_object[:3, 3].clone()

    def centre_world(self) -> torch.Tensor:
        return self.T_world_object[:3, 3]

    def render_mesh(self) -> trimesh.Trimesh | None:
        """The mesh its masks are rendered from: the completed mesh, else the TSDF mesh (``None``: neither has a
        face yet)."""
        m = self.mesh_completed
        if m is None or len(m.faces) == 0:
            m = self.mesh_tsdf
        if m is None or len(m.faces) == 0:
            return None
        return m


def tentative(obj: MappedObject, cfg: MapperConfig) -> bool:
    """Whether ``obj`` is still tentative (tracked in fewer than ``confirm_frames`` frames)."""
    return obj.tracked_frames < cfg.confirm_frames


def pose_change(A: torch.Tensor, B: torch.Tensor) -> tuple[float, float]:
    """Translation (metres) and rotation (degrees) between two rigid poses."""
    dT = torch.linalg.inv(A) @ B
    return float(dT[:3, 3].norm()), math.degrees(float(so3_log(dT[:3, :3].cpu()).norm()))


def update_static(obj: MappedObject, cfg: MapperConfig) -> None:
    """Push the object's pose to its history; it is static when the last ``static_frames`` poses stay within
    ``static_translation`` / ``static_rotation_deg`` of the newest."""
    obj.history.append(obj.T_world_object.clone())
    while len(obj.history) > cfg.static_frames:
        obj.history.popleft()
    if len(obj.history) < cfg.static_frames:
        obj.static = False
        return
    last = obj.history[-1]
    still = True
    for T in obj.history:
        dt, dr = pose_change(T, last)
        if dt > cfg.static_translation or dr > cfg.static_rotation_deg:
            still = False
            break
    obj.static = still


def static_motion_test(obj: MappedObject, T_wo: torch.Tensor, cfg: MapperConfig) -> tuple[torch.Tensor, bool]:
    """The pose a solve of ``obj`` gives it, and whether the solve was held as suspect. A static object's
    solve within ``static_translation`` / ``static_rotation_deg`` of its held pose is not evidence of
    motion: the pose becomes the mean of its last ``static_average`` such solves (translations averaged,
    rotations by the chordal mean), so a static object's pose does not jump with each solve's noise. A
    solve beyond the thresholds is motion once ``motion_confirm`` such solves in a row agree (each within
    the thresholds of the one before): then it is taken as it is (its static test then fails and the
    averaging restarts); before that it is suspect and the held pose stays."""
    if not obj.static:
        obj.solves.clear()
        obj.suspect.clear()
        return T_wo, False
    dt, dr = pose_change(obj.T_world_object, T_wo)
    if dt > cfg.static_translation or dr > cfg.static_rotation_deg:
        if obj.suspect:
            dt, dr = pose_change(obj.suspect[-1], T_wo)
            if dt > cfg.static_translation or dr > cfg.static_rotation_deg:
                obj.suspect.clear()  # not the motion the last suspect solve showed: a new run starts
        obj.suspect.append(T_wo.clone())
        if len(obj.suspect) < cfg.motion_confirm:
            return obj.T_world_object, True
        obj.suspect.clear()
        obj.solves.clear()
        return T_wo, False
    obj.suspect.clear()
    if cfg.static_average <= 1:
        obj.solves.clear()
        return T_wo, False
    kept = []  # only the earlier solves that agree with this one (e.g. not those of before a relocalisation)
    for T in obj.solves:
        dt, dr = pose_change(T, T_wo)
        if dt <= cfg.static_translation and dr <= cfg.static_rotation_deg:
            kept.append(T)
    obj.solves = deque(kept + [T_wo.clone()])
    while len(obj.solves) > cfg.static_average:
        obj.solves.popleft()
    Ts = torch.stack(list(obj.solves))
    out = T_wo.clone()
    out[:3, :3], out[:3, 3] = Ts[:, :3, :3].mean(0), Ts[:, :3, 3].mean(0)
    return orthonormalise(out), False


class ReferenceView(NamedTuple):
    """An object's points in the world at the frame its pose was last set by a solve (the motion evidence
    test's reference): ``T_world_object`` then, and a KD-tree of the points."""

    T_world_object: torch.Tensor
    tree: cKDTree


def reference_view(
    depth: torch.Tensor, K: torch.Tensor, mask: torch.Tensor, T_wc: torch.Tensor, T_wo: torch.Tensor, n: int, seed: int
) -> ReferenceView | None:
    """The :class:`ReferenceView` of an object from one frame: at most ``n`` of its mask's points with depth
    (a deterministic random subset), taken to the world by the camera pose ``T_wc``; ``None`` without any."""
    pts, valid = backproject_depth(torch.nan_to_num(depth.double(), nan=0.0, posinf=0.0), K.double())
    pts = pts[mask & valid]
    if len(pts) == 0:
        return None
    if len(pts) > n:
        g = torch.Generator().manual_seed(seed)
        pts = pts[torch.randperm(len(pts), generator=g)[:n].to(pts.device)]
    world = pts @ T_wc[:3, :3].T.to(pts) + T_wc[:3, 3].to(pts)
    return ReferenceView(T_wo.clone(), cKDTree(world.cpu().numpy()))


#: iterations of the rigid alignment of a frame's object points to the reference view (each: a KD-tree query
#: and a Kabsch solve), at most; it stops once a step moves the points by less than ``ALIGN_CONVERGED`` (metres
#: and radians, the largest entry of the step minus the identity)
ALIGN_ITERS = 20
ALIGN_CONVERGED = 1e-7
#: iterations of :func:`refine_trajectory`'s alignments, at most (once a sequence, so more than the test's)
REFINE_ITERS = 60
#: points of a run of frames held at one pose beyond which :func:`refine_trajectory` aligns it alone, not in
#: its batch (four frames' views)
REFINE_BATCH_POINTS = 2000
#: points a run of frames held at one pose is aligned on, at most (a fixed random subset of its frames' views):
#: a long held run's views see the same surfaces again, and each point costs a KD-tree query an iteration
REFINE_RUN_POINTS = 4000


def align_to_reference(
    ref: ReferenceView,
    points: torch.Tensor,
    A0: torch.Tensor,
    reach: float,
    iters: int = ALIGN_ITERS,
    mask: torch.Tensor | None = None,
) -> torch.Tensor:
    r"""The rigid motion :math:`A` (4, 4) that brings the frame's object points ``points`` (world, :math:`(N, 3)`)
    onto the reference view's: point-to-point ICP from ``A0``, each step the rigid Kabsch solve
    (:func:`~objmap.geometry.umeyama.umeyama` without scale) between the points and their nearest reference
    points within ``reach``; at most ``iters`` steps, stops early once converged, or where fewer than 10
    points are within reach.
    ``A0`` :math:`(B, 4, 4)` aligns from ``B`` starts at once (one batched solve a step), returning
    :math:`(B, 4, 4)`; ``points`` :math:`(B, N, 3)` aligns ``B`` point sets at once, one from each start, with
    ``mask`` :math:`(B, N)` marking the real points of each (sets of different sizes, padded)."""
    single = A0.dim() == 2
    A = (A0[None] if single else A0).to(points).clone()
    B, N = A.shape[0], points.shape[-2]
    real = mask.to(points.device) if mask is not None else None
    ref_pts = torch.from_numpy(ref.tree.data).to(points)
    eye = torch.eye(4, dtype=points.dtype, device=points.device)
    active = torch.ones(B, dtype=torch.bool, device=points.device)
    every = torch.arange(B, device=points.device)
    for _ in range(iters):
        # the point sets still going (of one set from B starts, all B: the few starts cost nothing to keep)
        rows = active.nonzero()[:, 0] if points.dim() == 3 else every
        Ar = A[rows]
        x = points[rows] if points.dim() == 3 else points
        y = x @ Ar[:, :3, :3].transpose(1, 2) + Ar[:, None, :3, 3]  # (b, N, 3)
        if real is None:
            d, j = ref.tree.query(y.reshape(-1, 3).cpu().numpy(), distance_upper_bound=reach)
        else:  # the real points only: padding costs no query
            sel = real[rows].reshape(-1).cpu().numpy()
            d, j = np.full(sel.shape, np.inf), np.zeros(sel.shape, dtype=np.int64)
            d[sel], j[sel] = ref.tree.query(y.reshape(-1, 3)[torch.from_numpy(sel)].cpu().numpy(),
                                            distance_upper_bound=reach)  # fmt: skip
        ok = torch.from_numpy(d < reach).to(points.device).reshape(len(rows), N)
        going = active[rows] & (ok.sum(1) >= 10)
        if not bool(going.any()):
            break
        target = ref_pts[torch.from_numpy(j.clip(max=len(ref_pts) - 1)).to(points.device)].reshape(len(rows), N, 3)
        _, R, t, valid = umeyama(y, target, ok.to(points.dtype), with_scale=False, allow_degenerate=True,
                                 return_valid=True)  # fmt: skip
        going &= valid
        step = eye.repeat(len(rows), 1, 1)
        step[going, :3, :3], step[going, :3, 3] = R[going], t[going]
        A[rows] = step @ Ar
        moved = (step - eye).abs().amax(dim=(1, 2))
        active[rows] = going & (moved >= ALIGN_CONVERGED)  # converged: the correspondences no longer change
        if not bool(active.any()):
            break
    return A[0] if single else A


class MotionEvidence(NamedTuple):
    """What a frame's object points say about the object's motion since its reference view
    (:func:`motion_evidence`)."""

    #: the mean capped distance of the points to the reference with the object still, over that after the
    #: best-fitting rigid motion (>= 1 where the alignment helps)
    ratio: float
    #: the best-fitting rigid motion (4, 4), frame points to the reference, and how far it moves them (mean)
    A: torch.Tensor
    motion: float
    #: the fraction of the points within reach of the reference under either hypothesis
    overlap: float


def motion_evidence(
    ref: ReferenceView, T_moved: torch.Tensor, points_world: torch.Tensor, reach: float,
    wide_reach: float | None = None,
) -> MotionEvidence:  # fmt: skip
    r"""The frame's object points ``points_world`` (world, :math:`(N, 3)`) against the object's reference view:
    each point's distance to the nearest reference point, capped at ``reach``, where it is (the object still)
    and after the rigid motion :math:`A` that fits the points best to the reference (:func:`align_to_reference`,
    started from the object still and from where the solve put it, :math:`A_0 = T_{ref} T_{moved}^{-1}`; the
    best fit counts). Only the points within ``reach`` of the reference under either hypothesis enter the
    ratio (the parts both views saw).

    ``wide_reach`` (metres, > ``reach``): the alignment from both starts runs coarse to fine instead, first
    with correspondences within ``wide_reach``, then within ``reach`` (the second look of
    :func:`motion_evidence_test`)."""
    x = points_world.double()

    def capped(A: torch.Tensor) -> torch.Tensor:
        y = x @ A[:3, :3].T + A[:3, 3]
        d = torch.from_numpy(ref.tree.query(y.cpu().numpy(), distance_upper_bound=reach)[0])
        return d.clamp_max(reach).to(x.device)  # inf (none within reach) -> reach

    eye = torch.eye(4, dtype=x.dtype, device=x.device)
    d_still = capped(eye)
    A, d_moved = eye, d_still
    A_solve = ref.T_world_object.to(x) @ torch.linalg.inv(T_moved.to(x))
    # one start where the solve did not move it (a static object tested between its solves): the same ICP twice
    starts = eye[None] if torch.allclose(A_solve, eye, rtol=0.0, atol=1e-12) else torch.stack([eye, A_solve])
    if wide_reach is not None and wide_reach > reach:
        starts = align_to_reference(ref, x, starts, wide_reach)
    for A1 in align_to_reference(ref, x, starts, reach):
        d = capped(A1)
        if d.mean() < d_moved.mean():
            A, d_moved = A1, d
    near = (d_still < reach) | (d_moved < reach)
    motion = float((x @ A[:3, :3].T + A[:3, 3] - x).norm(dim=-1).mean()) if len(x) else 0.0
    ratio = float(d_still[near].mean() / d_moved[near].mean().clamp_min(1e-12)) if bool(near.any()) else 1.0
    return MotionEvidence(ratio, A, motion, float(near.double().mean()) if len(near) else 0.0)


def no_motion_evidence(
    ref: ReferenceView, T_moved: torch.Tensor, points_world: torch.Tensor, tol: float, reach: float,
    min_motion: float = 0.0, wide_reach: float | None = None,
) -> bool | None:  # fmt: skip
    r"""Whether a frame's object points show no motion of the object since its reference view (the motion
    evidence test, on :func:`motion_evidence`). The object moved when the points fit the reference more than
    ``1 + tol`` times better (mean capped distance) after the best-fitting rigid motion than where they are,
    **and** that motion moves them by more than ``min_motion`` (mean). The alignment measures the motion
    from the raw depth of both views, so neither a solve that wandered off a still object nor one that lags a
    moving one decides (distances at the solve alone miss a wrong solve's motion and motion along a surface:
    a chair sliding along its seat plane); no shape prior and no fused volume enters, so the test depends on
    neither's fit.

    Args:
        ref: the object's :class:`ReferenceView`.
        T_moved: the object's world pose :math:`(4, 4)` by the solve (the alignment's second start).
        points_world: the frame's object points :math:`(N, 3)` in the world.
        tol: the fraction by which the moved object must fit better to be evidence of motion (> 0).
        reach: metres; beyond it a point is not in the reference's view.
        min_motion: metres; a smaller mean motion of the points is no evidence (what sensor noise fits).
        wide_reach: metres; where the alignment within ``reach`` fits no better than the object still, a
            second look aligns coarse to fine from this reach (:func:`motion_evidence_test`).

    Returns:
        ``True``: no evidence of motion; ``False``: motion; ``None``: too little overlap to judge (under a
        quarter of the points within ``reach``).
    """
    return motion_evidence_test(ref, T_moved, points_world, tol, reach, min_motion, wide_reach)[0]


def motion_evidence_test(
    ref: ReferenceView, T_moved: torch.Tensor, points_world: torch.Tensor, tol: float, reach: float,
    min_motion: float = 0.0, wide_reach: float | None = None,
) -> tuple[bool | None, MotionEvidence]:  # fmt: skip
    r"""The motion evidence test (:func:`no_motion_evidence`, same arguments): its verdict and the evidence it
    rests on. Where the alignment within ``reach`` fits the points no better than the object still (by under
    ``1 + tol``: no motion found) and ``wide_reach`` is given, a second look aligns coarse to fine from
    ``wide_reach`` (:func:`motion_evidence`); its evidence stands only where it finds motion. A motion that
    takes most points beyond ``reach`` (a chair that turned 37 degrees and moved 7 cm between two frames while
    the solve lagged it) leaves the alignment within ``reach`` near its start and the points fitting neither
    hypothesis, which reads as no evidence of motion; the wider search finds it. Where the first look finds
    motion, or a better fit by a motion under ``min_motion`` (a small motion it measured, not one it missed),
    or too little overlap to judge, its evidence is the test's, as without the second."""
    ev = motion_evidence(ref, T_moved, points_world, reach)
    verdict = motion_verdict(ev, tol, min_motion)
    if verdict is True and ev.ratio <= 1.0 + tol and wide_reach is not None and wide_reach > reach:
        wide = motion_evidence(ref, T_moved, points_world, reach, wide_reach)
        if motion_verdict(wide, tol, min_motion) is False:
            return False, wide
    return verdict, ev


def motion_verdict(ev: MotionEvidence, tol: float, min_motion: float = 0.0) -> bool | None:
    """:func:`no_motion_evidence`'s verdict on a :class:`MotionEvidence` already measured."""
    if 4 * ev.overlap < 1:
        return None
    return not (ev.ratio > 1.0 + tol and ev.motion > min_motion)


def frame_motion(step: torch.Tensor, frames: int) -> torch.Tensor:
    r"""The constant motion of one frame :math:`(4, 4)` whose ``frames``-th power is the rigid ``step``
    :math:`(4, 4)`: :math:`\exp(\log(\text{step}) / n)` on SE(3) (a constant twist). ``frames = 1``: ``step``."""
    if int(frames) < 1:
        raise ValueError(f"frames: expected an integer >= 1, got {frames}")
    if frames == 1:
        return step
    return orthonormalise(se3_exp(se3_log(step.cpu()) / int(frames)).to(step))


def blend_poses(T_a: torch.Tensor, T_b: torch.Tensor, w: float, w_rotation: float | None = None) -> torch.Tensor:
    r"""The rigid pose a fraction ``w`` of the way from ``T_a`` to ``T_b`` (4, 4): the translations
    interpolated linearly, the rotation :math:`R_a \exp(w_R \log(R_a^\top R_b))` (the geodesic), with
    :math:`w_R` = ``w_rotation`` (default ``w``). ``w = 0``: ``T_a``; ``w = 1``: ``T_b``."""
    w_r = w if w_rotation is None else w_rotation
    out = T_a.clone()
    out[:3, 3] = (1 - w) * T_a[:3, 3] + w * T_b[:3, 3]
    dR = T_a[:3, :3].T @ T_b[:3, :3]
    out[:3, :3] = T_a[:3, :3] @ so3_exp(w_r * so3_log(dR.cpu()).to(dR)).to(dR)
    return orthonormalise(out)


def mostly_hidden(obj: MappedObject, det_mask: torch.Tensor, model_mask: torch.Tensor, cfg: MapperConfig) -> bool:
    """Whether a detection shows less than ``min_visible`` of what the object's detections usually show:
    the fraction of its model's projection (``model_mask``, the pixels with depth) that the detection covers,
    against the largest such fraction of its last frames that were not mostly hidden (``obj.seen``). The
    rest is hidden by something in front that is not mapped (a person passing, clutter). Relative, so an
    object always seen in part (behind a table) is still solved, and its pose improves with each view; the
    fraction is recorded when not hidden."""
    n = int(model_mask.sum())
    if n == 0 or cfg.min_visible <= 0:
        return False
    frac = float((det_mask & model_mask).sum()) / n
    hidden = bool(obj.seen) and frac < cfg.min_visible * max(obj.seen)
    if not hidden:
        obj.seen.append(frac)
    return hidden


def shows_small_part(obj: MappedObject, det_mask: torch.Tensor, model_mask: torch.Tensor, cfg: MapperConfig) -> bool:
    """Whether a detection that no association gave to ``obj`` is too small to be more than a part of it: its
    pixels with depth (``det_mask``) number fewer than ``min_visible`` times the largest fraction of its
    model's projection its detections covered lately (``obj.seen``, as :func:`mostly_hidden`) times that
    projection (``model_mask``, with depth, where it is held). Such a detection near a static object — the
    legs its model lacks, seen under a person walking by — is no evidence to re-solve it on (step 6); one of
    its usual size is (a chair pushed aside). The detection's size, not its overlap with the model, is
    compared: a detection beside the model overlaps it little either way. Records nothing."""
    n = int(model_mask.sum())
    if n == 0 or cfg.min_visible <= 0 or not obj.seen:
        return False
    return int(det_mask.sum()) < cfg.min_visible * max(obj.seen) * n


def refine_trajectory(
    trajectory: dict[int, tuple[float, Any]], views: dict[int, torch.Tensor], surface: torch.Tensor, reach: float
) -> dict[int, torch.Tensor]:
    r"""An object's trajectory aligned, frame by frame, to its final surface: each frame's pose
    :math:`T_k` becomes :math:`T_k A_k^{-1}`, where :math:`A_k` is the rigid motion that brings that frame's
    object points (``views[k]``, world, taken into the object frame by :math:`T_k^{-1}`) onto ``surface``
    (points in the object frame, metres) by :func:`align_to_reference` within ``reach``. Online, each pose
    was solved against the model of its own frame; the final surface has fused every frame, so the early
    poses, solved against the first views' model, are the ones it corrects most. Frames in a row at one and
    the same pose (held still) are aligned together and keep one pose; a run of frames without 10 points
    within ``reach`` of the surface keeps its pose. The runs of a few frames are aligned at once (one batched
    ICP), longer ones alone, on at most ``REFINE_RUN_POINTS`` of their points.

    Args:
        trajectory: frame index -> ``(timestamp, T_world_object (4, 4))``.
        views: frame index -> the frame's object points in the world :math:`(n, 3)`.
        surface: the object's surface points :math:`(M, 3)` in its frame (metres).
        reach: metres; a point farther from the surface has no correspondence.

    Returns:
        frame index -> the refined pose (4, 4) float64, for the frames whose pose changed.
    """
    if len(surface) == 0:
        return {}
    ref = ReferenceView(torch.eye(4, dtype=torch.float64), cKDTree(torch.as_tensor(surface).double().cpu().numpy()))
    groups: list[tuple[torch.Tensor, list[int]]] = []  # runs of frames in a row at one pose
    for k in sorted(trajectory):
        T = torch.as_tensor(trajectory[k][1], dtype=torch.float64).cpu()
        if groups and torch.equal(groups[-1][0], T):
            groups[-1][1].append(k)
        else:
            groups.append((T, [k]))
    sets, poses, frames_of = [], [], []
    for T, frames in groups:
        pts = [torch.as_tensor(views[k], dtype=torch.float64).cpu() for k in frames if k in views]
        x = torch.cat(pts) if pts else torch.zeros(0, 3, dtype=torch.float64)
        if len(x) > REFINE_RUN_POINTS:
            g = torch.Generator().manual_seed(frames[0])
            x = x[torch.randperm(len(x), generator=g)[:REFINE_RUN_POINTS]]
        if len(x) >= 10:
            sets.append((x - T[:3, 3]) @ T[:3, :3])  # the object frame
            poses.append(T)
            frames_of.append(frames)
    eye = torch.eye(4, dtype=torch.float64)
    A: list[torch.Tensor | None] = [None] * len(sets)
    small = [i for i, x in enumerate(sets) if len(x) <= REFINE_BATCH_POINTS]
    if small:  # one batched ICP for the runs of a few frames, padded to the largest
        n = max(len(sets[i]) for i in small)
        points = torch.zeros(len(small), n, 3, dtype=torch.float64)
        mask = torch.zeros(len(small), n, dtype=torch.bool)
        for r, i in enumerate(small):
            points[r, : len(sets[i])], mask[r, : len(sets[i])] = sets[i], True
        for i, A_i in zip(small, align_to_reference(ref, points, eye.repeat(len(small), 1, 1), reach,
                                                    REFINE_ITERS, mask=mask)):  # fmt: skip
            A[i] = A_i
    for i, x in enumerate(sets):  # a long held run alone (no padding to its size)
        if A[i] is None:
            A[i] = align_to_reference(ref, x, eye, reach, REFINE_ITERS)
    out = {}
    for T, frames, A_i in zip(poses, frames_of, A):
        if torch.equal(A_i, eye):
            continue
        T_new = orthonormalise(T @ torch.linalg.inv(A_i))
        for k in frames:
            out[k] = T_new
    return out
