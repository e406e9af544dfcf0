r"""The object-level mapper: one RGB-D frame at a time (Sec. III, Fig. pipeline of the paper).

For each frame :meth:`ObjectMapper.step`:

1. **segments** it (a :class:`~objmap.segmentation.Segmenter`: ``gt``, ``maskrcnn`` or ``none``);
2. **tracks the camera** (:class:`~objmap.tracking.camera.CameraTracker`) against the background **plus the
   static objects**: the pixels of people (``ignored_classes``), of moving objects and of detections of a
   mapped class that no static object explains are masked out. An object is *static* once its world pose has
   stayed within ``static_translation`` / ``static_rotation_deg`` over its last ``static_frames`` tracked
   frames; its detection is recognised before the camera is tracked by rendering the static objects at the
   camera's predicted pose and associating them with the detections. Detections of classes that are neither
   mapped nor ignored (a table, a screen) are part of the background;
3. finds the **visible objects** (their canonical cube, under the predicted pose, tested against the view by the
   ray–AABB test of its projected box) and **renders their masks** from their current meshes;
4. **associates** detections with them by mask IoU (Hungarian, same class, threshold ``iou_threshold``; a
   model's pixels where the frame's surface lies ``OCCLUSION_MARGIN`` in front of it are hidden and left out,
   here, in the verification of step 7 and in the "seen empty" test of step 6);
   a detection left over that lies mostly inside a left-over object's projection (``partial_containment``)
   is that object seen in part (hidden or cut) and goes to it;
5. for each matched object runs **coarse estimation** (pose and :math:`z_0` with :math:`F_0`) and **dense
   refinement** (pose and :math:`z_1` with :math:`F_1`), see :mod:`objmap.tracking.objects`, then
   **integrates** the frame into the object's canonical TSDF with the refined Sim(3). A static object is
   solved only every ``static_solve_every`` frames: in between it keeps its pose — its model must still overlap
   its detection — and is fused there, so its pose changes only where a solve says so;
6. for an unmatched detection of a mapped class estimates a pose (:math:`F_n` + weighted Umeyama,
   :math:`z_0 = 0`, coarse estimation with the scale free, from F_n's pose and, with ``start_yaws`` > 1, from it
   turned about the up axis; the lowest cost wins) and either **relocalises** an object of the map
   that is not tracked in this frame or starts a **new object**. An object whose detection failed association
   is found near the estimate (``duplicate_distance`` of its scale); farther objects **by shape, not by where
   they were**, but only *displaced* ones (**object permanence**): an object never tracked farther than
   ``duplicate_distance`` from where it was first seen is, while out of view, where it was — unless its place
   has since been seen empty (its model rendered there lies on no detection). A displaced object's own model
   (its completed mesh at its own scale) placed at the new estimate must overlap the detection by ``reloc_iou``,
   its scale agree within ``reloc_scale_ratio``, and the model, fitted there (coarse + dense; from the estimate
   turned about up in the order the object's own shape fits each turn, until one fit explains the detection),
   must explain the detection (``lost_iou``), so a chair carried across the room keeps its id. A detection that
   some object fits by position or shape but whose fit fails starts nothing (it would be a duplicate) and
   decides nothing that frame; nor does a detection cut by the image border (``border_pixels``): a partial
   view's scale and pose are unreliable, the object is started once seen whole — or, for an object never seen
   whole (a chair beside the camera), once cut detections of its class have been estimated at the same place (within
   ``duplicate_distance`` of its scale) in ``border_start_frames`` frames in a row; such an object, once
   tracked in ``rescale_views`` frames seen whole, takes the median-scale estimate of those views if its scale
   is off by more than ``rescale_ratio`` (its volume resampled, its poses re-expressed). A new object's first frame
   is fused, solved again as the next frame would solve it (coarse, then dense against that volume) and
   re-fused there (``settle_new``), and is its first reference view (step 9);
7. never decides on missing evidence: an object whose frame gives too few points, whose solve failed or went
   non-finite, whose re-rendered model is empty or no longer overlaps its detection (IoU under ``lost_iou``)
   is **not tracked** in that frame (not fused, no pose recorded, its codes unchanged) and is **lost** after
   ``lost_after`` such frames in a row; a lost object is still associated where it was (step 4), and
   relocalised (step 6) when it is detected elsewhere;
8. keeps a static object's pose still: a static object cut by the image border, or mostly hidden (its
   detection covers under ``min_visible`` of what it usually covers of its model's projection), is not re-solved
   (its pose is kept, verified and fused; where that check fails, the few pixels it shows decide nothing: it
   is held, not missed), nor is it re-solved by step 6 on a detection near it too small to be more than a part
   of it (:func:`~objmap.pipeline.objects.shows_small_part`: the legs its model lacks, seen under a person
   passing; nothing is started from that detection), and a solve within the static thresholds of its pose is noise, not
   motion — the pose becomes the mean of its last ``static_average`` such solves (the motion test); a solve
   beyond them moves it only when the next solve (``motion_confirm``) agrees, so one bad solve does not;
9. with ``motion_evidence`` > 0, moves any object only where the frames say that it moved: the frame's object
   points are aligned rigidly to the object's reference view (its masked depth in the world at the frame its
   pose was last set by a solve; where that fits no better than the object still, a second look aligns coarse
   to fine from ``motion_wide_reach`` times the reach, so that a large motion between two frames is found,
   unless the object is static); unless they fit it better after that motion than where they are, by that
   fraction, and the motion exceeds half of ``static_translation``, the object stays where it was
   (:func:`~objmap.pipeline.objects.motion_evidence_test`). Where they do, the object's pose is the reference
   pose moved by that alignment, pulled ``motion_solve_weight`` of the way towards the solve's (the
   alignment follows each step within millimetres, the solve is centimetres off), and no static object's
   hold of step 8 applies. Held frames count towards the static test (the object's points moved by under half
   of ``static_translation`` since the reference), so a chair the evidence holds becomes static and joins the
   camera tracker; a static object is tested in every frame, also where step 8 would keep it unsolved, and is
   solved at once where its points show motion or no longer overlap its reference view.

At the end of a sequence, :meth:`ObjectMapper.finish` extracts the final meshes and, with
``refine_trajectory``, aligns the recorded trajectory of every object that moved to its final surface, frame
by frame (:func:`~objmap.pipeline.objects.refine_trajectory`: the points each frame kept, fitted rigidly to
samples of the final TSDF and completed meshes; frames held at one pose move together): online, each pose was
solved against the model of that moment, the first ones against a single view's.

Objects are never deleted. Every object-level decision that drops evidence is logged (``objmap.mapper``).

Poses: ``T_world_object`` is rigid, a canonical point :math:`p` lands in the world at
:math:`T_{W,O}(s\,p)` (the ground truth's convention). The canonical frame is the networks' (unit bounding-box
diagonal, centred, y up, front +z), so the TSDF volume of an object is the cube of side ``volume_size`` the
completion network was trained on.

Device: ``device`` (``"auto"``: CUDA when present) holds the networks, the objects' volumes and every tensor of
a frame; ray casting of the masks runs on the CPU (Embree) and its masks are moved to the device.

Where the parts live: the settings in :mod:`objmap.pipeline.config`; an object's state and its static, motion
and mostly-hidden tests in :mod:`objmap.pipeline.objects`; the rules of step 6 (object permanence, the
candidates, detections cut by the border) in :mod:`objmap.pipeline.relocalisation`; the association (IoU and
partial containment) in :mod:`objmap.tracking.association`. This module is the loop and the per-object steps
that need the mapper's networks, renderer and map.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from objmap.data.frame import Frame
from objmap.fusion import TSDFVolume, fused_logits
from objmap.geometry.aabb import ray_aabb
from objmap.geometry.camera import pixel_rays
from objmap.geometry.lie import orthonormalise, so3_exp
from objmap.geometry.meshing import occupancy_mesh
from objmap.networks.io import load_weights
from objmap.pipeline.config import MapperConfig  # re-export
from objmap.pipeline.objects import (
    MappedObject,  # re-export
    MotionEvidence,
    ReferenceView,
    blend_poses,
    frame_motion,
    mostly_hidden,
    motion_evidence_test,
    reference_view,
    refine_trajectory,
    shows_small_part,
    static_motion_test,
    tentative,
    update_static,
)
from objmap.pipeline.outputs import MapState, ObjectRecord
from objmap.pipeline.relocalisation import (
    at_border,
    border_persists,
    displaced,
    relocalisation_candidates,
    seen_empty,
)
from objmap.pipeline.timing import Timer
from objmap.runtime import resolve_device
from objmap.segmentation.base import Detections, Segmenter, canonical_class
from objmap.tracking.association import associate_iou, associate_partial, mask_iou
from objmap.tracking.camera import CameraTracker
from objmap.tracking.masks import MaskCaster
from objmap.tracking.objects import (
    CANONICAL_HALF,
    ObjectEstimator,
    ObjectObservation,
    observe,
    pose_to_sim3,
    sim3_to_pose,
)

__all__ = ["MapperConfig", "MappedObject", "ObjectMapper", "StepResult"]

log = logging.getLogger("objmap.mapper")

#: points of an object's fused surface that :meth:`ObjectMapper._reorient` fits F0 to
REORIENT_POINTS = 1000
#: points of an object's reference view (the motion evidence test): a random subset of its mask's depths
REFERENCE_POINTS = 4000
#: points of a frame's view of an object kept for the trajectory's refinement at the end (float32: 6 kB a
#: frame an object), and points sampled on each of its final meshes to align them to
REFINE_VIEW_POINTS = 500
REFINE_SURFACE_POINTS = 20000
#: metres: where the frame's depth is this much nearer than a model's surface, the model is hidden there
#: (by something in front of it), so its place is not seen empty (Kinect-like noise at 3 m: 2-4 cm)
OCCLUSION_MARGIN = 0.1


class Tracked(NamedTuple):
    """What :meth:`ObjectMapper._track_object` did with one object and its detection: ``ok`` (tracked,
    fused), else ``why`` not; ``solved``: whether its pose was solved (else only verified where it was)."""

    ok: bool
    why: str
    solved: bool


@dataclass
class StepResult:
    """What one :meth:`ObjectMapper.step` did (object ids; ``untracked``: matched but no usable estimate this
    frame, not yet lost; ``held``: static objects mostly hidden this frame whose few visible pixels decided
    nothing — held where they were, neither tracked nor missed; ``static``: the static objects whose pixels
    joined camera tracking)."""

    frame: int
    T_world_camera: torch.Tensor
    camera_lost: bool
    detections: int
    matched: list
    created: list
    relocalised: list
    lost: list
    untracked: list = field(default_factory=list)
    static: list = field(default_factory=list)
    held: list = field(default_factory=list)


def _yaw(angle: float, like: torch.Tensor) -> torch.Tensor:
    """The (4, 4) rotation by ``angle`` radians about the canonical up axis (y), as ``like``."""
    D = torch.eye(4, dtype=like.dtype, device=like.device)
    D[:3, :3] = so3_exp(torch.tensor([0.0, angle, 0.0], dtype=torch.float64)).to(like)
    return D


class ObjectMapper:
    """Build an object map from RGB-D frames (module docstring).

    Args:
        cfg: a :class:`MapperConfig`.
        segmenter: the segmentation backend.
        nets: optional ``{"nocs", "deepsdf", "completion"}`` networks (default: loaded from ``cfg.weights``;
            given ones are moved to the mapper's device).

    Attributes:
        objects: id -> :class:`MappedObject`, readable at any time.
        state: the :class:`~objmap.pipeline.outputs.MapState` the writer writes.
        timer: per-component timings.
        device: where the networks, volumes and frame tensors live.

    Example:
        >>> mapper = ObjectMapper(MapperConfig(), GTSegmenter())  # doctest: +SKIP
        >>> for frame in TUMSequence("seq"):  # doctest: +SKIP
        ...     mapper.step(frame)
        >>> mapper.objects[1].T_world_object, mapper.completed_mesh(1)  # doctest: +SKIP
    """

    def __init__(self, cfg: MapperConfig, segmenter: Segmenter, nets: dict | None = None) -> None:
        self.cfg = cfg
        self.segmenter = segmenter
        self.device = resolve_device(cfg.device)
        nets = dict(nets or {})
        for name in ("nocs", "deepsdf", "completion"):
            if name not in nets:
                nets[name] = load_weights((cfg.weights or {}).get(name), name, self.device)
            else:
                nets[name] = nets[name].to(self.device)
        self.nets = nets
        comp = nets["completion"].config
        if (
            int(comp.get("resolution", cfg.volume_resolution)) != cfg.volume_resolution
            or abs(float(comp.get("volume_size", cfg.volume_size)) - cfg.volume_size) > 1e-9
        ):
            raise ValueError(
                f"volume_resolution/volume_size ({cfg.volume_resolution}, {cfg.volume_size}) must match the "
                f"completion network's ({comp.get('resolution')}, {comp.get('volume_size')}): set "
                f"mapper.volume_resolution={comp.get('resolution')} (each profile in conf/profile/ sets both)"
            )
        self.estimator = ObjectEstimator(nets["nocs"], nets["deepsdf"], nets["completion"], cfg.estimator)
        self.camera = CameraTracker(cfg.camera, device=self.device)
        self.mapped = {canonical_class(c) for c in cfg.mapped_classes}
        self.ignored = {canonical_class(c) for c in cfg.ignored_classes}
        self.mapped -= self.ignored  # an ignored class is never an object, whatever else says so
        self.objects: dict[int, MappedObject] = {}
        self.state = MapState()
        sync = functools.partial(torch.cuda.synchronize, self.device) if self.device.type == "cuda" else None
        self.timer = Timer(sync=sync)
        self.frame_count = 0
        self._next_id = 1
        self._border_pending: list[dict] = []  # unexplained cut detections, by place (border_start_frames)
        self.last_detections: Detections | None = None
        self.last_frame: Frame | None = None
        self.last_exclude: torch.Tensor | None = None
        self.mask_caster = MaskCaster(CANONICAL_HALF)
        self._vis_rays: tuple | None = None
        self._prev_index: int | None = None  # the index of the last frame stepped

    # ------------------------------------------------------------------------------------------ helpers
    def _f64(self, x: torch.Tensor) -> torch.Tensor:
        return x.to(device=self.device, dtype=torch.float64)

    def _eye(self) -> torch.Tensor:
        return torch.eye(4, dtype=torch.float64, device=self.device)

    def _new_volume(self) -> TSDFVolume:
        c = self.cfg
        trunc = c.truncation_voxels * c.volume_size / c.volume_resolution
        return TSDFVolume(
            c.volume_resolution, c.volume_size, trunc, device=self.device, interpolation=c.fusion_interpolation
        )

    def _P(self, obj: MappedObject, T_wc: torch.Tensor, T_wo: torch.Tensor | None = None) -> torch.Tensor:
        """Camera-to-canonical Sim(3) of ``obj`` seen from ``T_wc``."""
        T_co = torch.linalg.inv(T_wc) @ (obj.T_world_object if T_wo is None else T_wo)
        return pose_to_sim3(T_co, obj.scale)

    def _features(self, obj: MappedObject):
        if obj.features is None:
            with torch.no_grad():
                obj.features = self.nets["completion"].encode(obj.volume.tsdf.float(), obj.volume.weight.float())
        return obj.features

    def _completed_logits(self, obj: MappedObject, code: str, fused: bool = False):
        """:math:`F_1`'s occupancy logits at canonical points, decoded with ``code``'s :math:`z_1`; ``fused``
        (the final meshes, where ``mesh_fused_weight > 0``): made to keep the fused surface where the volume
        saw it (:func:`~objmap.fusion.sampling.fused_logits`)."""
        feats = self._features(obj)
        z1 = obj.z1.float() if code == "fitted" else torch.zeros_like(obj.z1, dtype=torch.float32)
        full = float(self.cfg.mesh_fused_weight) if fused else 0.0
        vol = obj.volume

        def fn(points: torch.Tensor) -> torch.Tensor:
            with torch.no_grad():
                q = points.to(z1.device).float()
                logits = self.nets["completion"].decode(feats, q[None], z1[None])[0]
                if full > 0:
                    logits = fused_logits(logits, vol.tsdf.float(), vol.weight.float(), q, vol.size, full)
                return logits.cpu()

        return fn

    def completed_mesh(
        self, object_id: int, code: str | None = None, resolution: int | None = None, fused: bool = False
    ) -> trimesh.Trimesh:
        """The completed mesh (canonical frame) of an object now: marching cubes of :math:`F_1`'s occupancy,
        decoded with the fitted code :math:`z_1` (``code="fitted"``) or with :math:`z_1 = 0` (``"prior"``);
        ``None``: ``mesh_code``'s; on a ``resolution``:sup:`3` grid (``None``: ``mesh_resolution``); ``fused``:
        keeping the fused surface as the final meshes do (``mesh_fused_weight``)."""
        obj = self.objects[object_id]
        logits = self._completed_logits(obj, code or self.cfg.mesh_code, fused)
        return occupancy_mesh(logits, self.cfg.volume_size, resolution or self.cfg.mesh_resolution)

    def _update_meshes(self, obj: MappedObject, code: str = "fitted") -> None:
        with self.timer("meshing"):  # the run's completed mesh (masks, verification) has the fitted code
            obj.mesh_completed = self.completed_mesh(obj.id, code)
            obj.mesh_tsdf = obj.volume.extract_mesh()
            obj.mesh_frame = self.frame_count
            obj.mesh_fused = obj.n_fused

    def _visible(self, obj: MappedObject, T_wc: torch.Tensor, K: torch.Tensor, H: int, W: int) -> bool:
        """The paper's visibility test: a ray of the image hits the object's axis-aligned canonical box
        (:func:`~objmap.geometry.aabb.ray_aabb`), the rays taken into the canonical frame; rays every
        ``visibility_stride`` pixels (and along the last row and column), so a box projecting onto fewer pixels
        than that may be missed (such a detection is below ``min_pixels`` anyway)."""
        step = max(int(self.cfg.visibility_stride), 1)
        key = (H, W, step, tuple(K.flatten().tolist()))
        if self._vis_rays is None or self._vis_rays[0] != key:
            us = torch.unique(torch.cat([torch.arange(0, W, step), torch.tensor([W - 1])]))
            vs = torch.unique(torch.cat([torch.arange(0, H, step), torch.tensor([H - 1])]))
            rays = pixel_rays(K.double().cpu(), H, W, torch.float64)[vs][:, us]  # unit-z directions
            self._vis_rays = (key, rays.reshape(-1, 3))
        dirs = self._vis_rays[1]
        A = self._P(obj, T_wc).cpu()  # camera -> canonical Sim(3)
        half = torch.full((3,), CANONICAL_HALF, dtype=torch.float64)
        _, _, hit = ray_aabb(A[:3, 3].expand_as(dirs), dirs @ A[:3, :3].T, -half, half)
        return bool(hit.any())

    def _render_masks(
        self, objs: list[MappedObject], T_wc, K, H, W, poses: list | None = None, depth: bool = False
    ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """Instance masks :math:`(M, H, W)` of ``objs`` cast from their meshes under their current poses (or
        ``poses``, world poses one per object) (:class:`~objmap.tracking.masks.MaskCaster`: one acceleration
        structure per mesh, kept while the mesh is unchanged; occlusions between the objects resolved); with
        ``depth``, also the depth of the models' nearest surface :math:`(H, W)` (inf where none)."""
        poses = poses or [None] * len(objs)
        items = [(obj.id, obj.render_mesh(), self._P(obj, T_wc, T)) for obj, T in zip(objs, poses)]
        masks, z = self.mask_caster.masks_and_depth(items, K, H, W)
        return (masks.to(self.device), z.to(self.device)) if depth else masks.to(self.device)

    @staticmethod
    def _hidden_by_depth(depth: torch.Tensor, model_depth: torch.Tensor) -> torch.Tensor:
        """Pixels :math:`(H, W)` where the frame's surface (valid depth only) lies more than ``OCCLUSION_MARGIN``
        in front of the models' nearest surface (``model_depth``, inf where none): something hides them there."""
        return torch.isfinite(depth) & (depth > 0) & (depth < model_depth.to(depth) - OCCLUSION_MARGIN)

    def _update_static(self, obj: MappedObject) -> None:
        """The static test (:func:`~objmap.pipeline.objects.update_static`) with this mapper's settings."""
        update_static(obj, self.cfg)

    def _static_motion_test(self, obj: MappedObject, T_wo: torch.Tensor) -> tuple[torch.Tensor, bool]:
        """The motion test (:func:`~objmap.pipeline.objects.static_motion_test`) with this mapper's settings."""
        return static_motion_test(obj, T_wo, self.cfg)

    def _miss(self, obj: MappedObject, reason: str) -> str:
        """No usable estimate for ``obj`` this frame: not tracked, lost after ``lost_after`` in a row."""
        obj.missed += 1
        obj.velocity = self._eye()
        obj.status = "lost" if obj.missed >= self.cfg.lost_after else "untracked"
        # its history and static flag stay: a static chair that fails while leaving the view is still where
        # it stood when it comes back (the next tracked pose joins the history and decides)
        rec = self.state.objects.get(obj.id)
        if rec is not None:
            rec.status = obj.status
        log.info(
            "frame %d: object %d not tracked (%s), %d frame(s) in a row%s",
            self.frame_count,
            obj.id,
            reason,
            obj.missed,
            ": lost" if obj.status == "lost" else "",
        )
        return obj.status

    # ------------------------------------------------------------------------------------------ objects
    def _track_object(
        self, obj, T_wc, frame, mask, coarse: bool, solve: bool = True, solve_if_moved: bool = False,
        partial: bool = False,
    ) -> Tracked:  # fmt: skip
        """Coarse (``coarse``) + dense estimation (``solve``: else the pose is kept, unless ``solve_if_moved``
        and the motion evidence test says that the object moved since its reference view), verification and
        fusion of one matched object. ``partial``: the detection shows the object in part (cut by the border,
        mostly hidden), so its view does not become a reference by ``reference_overlap``.

        Returns :class:`Tracked`; on failure nothing of the object changes (pose, codes, volume)."""
        cfg = self.cfg
        P = self._P(obj, T_wc)
        obs = observe(frame.depth, frame.K, mask, cfg.estimator, P, seed=self.frame_count * 1000 + obj.id)
        if obs is None:
            return Tracked(False, "too few points with depth", solve)
        still = None  # the evidence of a frame whose points show the object where its reference saw it
        if not solve and solve_if_moved:
            verdict, ev = self._no_motion_evidence(obj, T_wc, obj.T_world_object, obs)
            still = ev if verdict is True else None
            if verdict is False or (verdict is None and ev is not None):  # motion, or too far to tell
                log.info("frame %d: object %d: its points show motion since its reference view: solved",
                         self.frame_count, obj.id)  # fmt: skip
                solve = True
        if coarse and solve and cfg.nocs_restart and not obj.static and obj.travelled > cfg.static_translation:
            P, obs = self._restart(obj, P, obs, frame, mask)
        z0, z1, P_d = obj.z0, obj.z1, P
        if coarse and solve:
            with self.timer("coarse"):
                P_c, z0_c, info = self.estimator.coarse(P, obj.z0, obs, pose_dof=6)
            if bool(info.failed) or not (torch.isfinite(P_c).all() and torch.isfinite(z0_c).all()):
                return Tracked(False, f"coarse solve failed ({info.status_names})", solve)
            P, z0 = P_c, z0_c
        if solve:
            with self.timer("completion"):  # F1's encoding of the volume (once per fusion: cached)
                feats = self._features(obj)
            with self.timer("dense"):
                P_d, z1, info = self.estimator.refine(P, obj.z1, feats, obs)
            if bool(info.failed) or not (torch.isfinite(P_d).all() and torch.isfinite(z1).all()):
                return Tracked(False, f"dense solve failed ({info.status_names})", solve)
        T_co, _ = sim3_to_pose(P_d)
        # kept exactly where no solve says otherwise; a solved pose is kept rigid (products of poses drift)
        T_wo = orthonormalise(T_wc @ T_co) if solve else obj.T_world_object
        verdict, ev = self._no_motion_evidence(obj, T_wc, T_wo, obs) if solve else (None, None)
        held, moved = verdict is True, verdict is False
        if held:  # the frame does not say that the object moved: it stays where it was, with the solve's codes
            still = ev
            T_wo = obj.reference.T_world_object
            P_d = self._P(obj, T_wc, T_wo)
        elif moved and (cfg.motion_solve_weight < 1 or cfg.motion_solve_weight_rotation not in (None, 1)):
            # the reference pose moved by the points' rigid motion (millimetres per step, but chained), pulled
            # towards the solve's (absolute, but centimetres off)
            T_al = orthonormalise(torch.linalg.inv(ev.A).to(T_wo) @ obj.reference.T_world_object)
            T_wo = blend_poses(T_al, T_wo, cfg.motion_solve_weight, cfg.motion_solve_weight_rotation)
            P_d = self._P(obj, T_wc, T_wo)
        # the refined model must still be seen, and overlap the detection
        with self.timer("verify"):
            rendered, z = self._render_masks([obj], T_wc, frame.K, *frame.depth.shape, poses=[T_wo], depth=True)
            rendered = rendered[0]
            if not bool(rendered.any()):
                return Tracked(False, "the refined model renders no pixel", solve)
            seen = rendered & ~self._hidden_by_depth(frame.depth, z)  # what is not hidden of it
            iou = float(mask_iou(mask[None], seen[None])[0, 0])
        if iou < cfg.lost_iou:
            why = f"the refined model overlaps its detection by {iou:.2f} < lost_iou {cfg.lost_iou}"
            return Tracked(False, why, solve)
        pred = obj.T_world_object  # the prediction: the last tracked pose times the velocity
        if held:
            obj.suspect.clear()
        elif moved:  # the frame's points show this motion: no static object's hold (the motion test) applies
            obj.suspect.clear()
            obj.solves.clear()
        elif solve:
            T_wo, suspect = self._static_motion_test(obj, T_wo)
            if suspect:  # fused where it is held, not where the suspect solve put it
                log.info("frame %d: object %d: a solve beyond the static thresholds, held as suspect (%d of %d)",
                         self.frame_count, obj.id, len(obj.suspect), cfg.motion_confirm)  # fmt: skip
                P_d, z0, z1 = self._P(obj, T_wc, T_wo), obj.z0, obj.z1
        obj.T_world_object, obj.z0, obj.z1 = T_wo, z0, z1
        obj.travelled = max(obj.travelled, float((T_wo[:3, 3] - obj.anchor).norm()))
        obj.missed, obj.vanished = 0, False
        if solve:
            obj.last_solve = self.frame_count
        # a held pose counts towards the static test: held, the object's points moved by under half of
        # static_translation since its reference view, a tighter bound than the poses' static_translation
        self._update_static(obj)
        # the motion from the last tracked pose: the velocity the prediction used, times its correction
        # (held: the velocity stays, so that the next solve starts where a moving object would be). After
        # frames held at the reference pose, that motion spans them too: a frame's is its fraction (a slow chair,
        # held every other frame, was otherwise predicted at twice its speed; the solves and the points'
        # alignment followed the prediction along the seat plane: 11 cm ahead after 40 frames, seed 0)
        if obj.static:
            obj.velocity = self._eye()
        elif not held:
            step = orthonormalise(obj.velocity @ torch.linalg.inv(pred) @ T_wo)
            obj.velocity = frame_motion(step, obj.held + 1)
        obj.held = obj.held + 1 if held else 0
        if cfg.motion_evidence > 0 and not held and (solve or obj.reference is None):
            # this frame's view is the reference of the next motion evidence tests
            obj.reference = reference_view(frame.depth, frame.K, mask, T_wc, T_wo, REFERENCE_POINTS, self.frame_count)
        elif obj.static and not partial and still is not None and still.overlap < cfg.reference_overlap:
            # still where its reference saw it, from a view that shares too little with that one: this view, at
            # the same pose, is the reference from now on (an aged one aligns to this with a slide)
            log.debug("frame %d: object %d: %.0f%% of its points near its reference view: this view is the new one",
                      self.frame_count, obj.id, 100 * still.overlap)  # fmt: skip
            obj.reference = reference_view(
                frame.depth, frame.K, mask, T_wc, obj.reference.T_world_object, REFERENCE_POINTS, self.frame_count
            )
        self._keep_view(obj, frame, T_wc, mask, T_wo)
        with self.timer("fusion"):
            obj.volume.integrate(frame.depth, self._f64(frame.K), P_d, mask=mask)
            obj.features = None
            obj.n_fused += 1
        return Tracked(True, "", solve)

    def _keep_view(self, obj: MappedObject, frame, T_wc: torch.Tensor, mask: torch.Tensor, T_wo: torch.Tensor) -> None:
        """Keep the frame's object points (world; at most ``REFINE_VIEW_POINTS``) for the trajectory's refinement
        at the end (``refine_trajectory``)."""
        if not self.cfg.refine_trajectory:
            return
        view = reference_view(frame.depth, frame.K, mask, T_wc, T_wo, REFINE_VIEW_POINTS, self.frame_count + 7)
        if view is not None:
            obj.views[frame.index] = torch.from_numpy(view.tree.data).float()

    def _no_motion_evidence(self, obj, T_wc, T_wo: torch.Tensor, obs) -> tuple[bool | None, MotionEvidence | None]:
        """:func:`~objmap.pipeline.objects.no_motion_evidence` of the solved world pose ``T_wo`` against ``obj``
        still being where its reference view saw it, with this mapper's ``motion_evidence`` and
        ``static_translation`` (the reach; half of it the least motion), and the evidence: verdict ``True``
        no evidence of motion, ``False`` motion, ``None`` (no verdict: the solve is taken as the motion test
        finds it) without a reference, where the object's pose was changed since by something else (a
        relocalisation) and where the views overlap too little to judge."""
        tol, ref = self.cfg.motion_evidence, obj.reference
        if tol <= 0 or ref is None:
            return None, None
        last = obj.history[-1] if obj.history else None
        if last is None or not torch.equal(last, ref.T_world_object):
            obj.reference = None
            return None, None
        with self.timer("motion_evidence"):
            if self.cfg.reference_surface and obj.static:
                ref = self._surface_reference(obj)
            x = obs.points @ T_wc[:3, :3].T + T_wc[:3, 3]
            reach = self.cfg.static_translation
            # a static object is not looked at again: it starts to move from rest, which the first look sees
            # build up, and it is tested in every frame, where the second look cost 30 ms a frame (demo)
            wide = None if self.cfg.motion_wide_reach is None or obj.static else self.cfg.motion_wide_reach * reach
            held, ev = motion_evidence_test(ref, T_wo, x, tol, reach, min_motion=reach / 2, wide_reach=wide)
        if held:
            log.debug("frame %d: object %d: its points show no motion since its reference view: pose kept",
                      self.frame_count, obj.id)  # fmt: skip
        return held, ev

    def _surface_reference(self, obj: MappedObject) -> ReferenceView:
        """``obj``'s reference view with its fused surface added (``reference_surface``, a static object's
        test): the TSDF mesh's vertices (at most ``REFERENCE_POINTS``, a deterministic subset) taken to the
        world at the reference pose; kept while the reference and the mesh are the same."""
        ref, mesh = obj.reference, obj.mesh_tsdf
        cached = obj.surface_reference
        if cached is not None and cached[0] is ref and cached[1] is mesh:
            return cached[2]
        out = ref
        if mesh is not None and len(mesh.vertices):
            v = torch.as_tensor(mesh.vertices, dtype=torch.float64)
            if len(v) > REFERENCE_POINTS:
                g = torch.Generator().manual_seed(obj.id)
                v = v[torch.randperm(len(v), generator=g)[:REFERENCE_POINTS]]
            T = ref.T_world_object.double().cpu()
            world = (obj.scale * v) @ T[:3, :3].T + T[:3, 3]
            out = ref._replace(tree=cKDTree(np.concatenate([ref.tree.data, world.numpy()])))
        obj.surface_reference = (ref, mesh, out)
        return out

    def _restart(self, obj, P: torch.Tensor, obs, frame, mask):
        """``(P, obs)``: the prediction ``P`` or :math:`F_n` + Umeyama's pose of this frame (the object's scale),
        whichever :math:`F_0` fits the frame's points better at (``nocs_restart``); the observation re-sampled at
        the start chosen (its free-space rays depend on it)."""
        with self.timer("init"):
            P_n = self.estimator.initialise(obs.points, seed=self.frame_count)
            if not torch.isfinite(P_n).all():
                return P, obs
            T_co, _ = sim3_to_pose(P_n)
            P_n = pose_to_sim3(orthonormalise(T_co), obj.scale)  # F_n's float32 rotation made exactly rigid
            if self.estimator.sdf_misfit(P_n, obj.z0, obs.points) >= self.estimator.sdf_misfit(P, obj.z0, obs.points):
                return P, obs
        log.debug("frame %d: object %d: the coarse solve starts from F_n's pose", self.frame_count, obj.id)
        new = observe(frame.depth, frame.K, mask, self.cfg.estimator, P_n, seed=self.frame_count * 1000 + obj.id)
        return (P_n, new) if new is not None else (P, obs)

    def _start_object(
        self, frame, T_wc, mask, cls, verdict: str = "not mapped"
    ) -> tuple[torch.Tensor, float, torch.Tensor] | None:
        """F_n + Umeyama, then coarse estimation with the scale free: ``(T_world_object, scale, z0)``, or
        ``None`` where the detection gives no usable estimate (logged, ending with ``verdict``)."""
        cfg = self.cfg
        obs = observe(frame.depth, frame.K, mask, cfg.estimator, None, seed=self.frame_count)
        if obs is None:
            log.info("frame %d: a %s detection has too few points with depth; %s", self.frame_count, cls, verdict)
            return None
        with self.timer("init"):
            P = self.estimator.initialise(obs.points)
        if not torch.isfinite(P).all():
            log.info("frame %d: a %s detection: F_n + Umeyama gave no finite pose; %s", self.frame_count, cls,
                     verdict)  # fmt: skip
            return None
        zero = torch.zeros(self.estimator.z0_dim, dtype=torch.float64, device=self.device)
        if cfg.start_yaws > 1:
            P = self._best_yaw(frame, mask, P, zero, cls)
        obs = observe(frame.depth, frame.K, mask, cfg.estimator, P, seed=self.frame_count + 1)
        if obs is None:
            return None
        with self.timer("coarse"):
            P, z0, info = self.estimator.coarse(P, zero, obs, pose_dof=7)
        if bool(info.failed) or not (torch.isfinite(P).all() and torch.isfinite(z0).all()):
            log.info(
                "frame %d: a %s detection: coarse solve failed (%s); %s",
                self.frame_count,
                cls,
                info.status_names,
                verdict,
            )
            return None
        T_co, s = sim3_to_pose(P)
        if not 0.05 < float(s) < 10.0:
            log.info(
                "frame %d: a %s detection estimated at scale %.3g m, outside (0.05, 10); %s",
                self.frame_count,
                cls,
                float(s),
                verdict,
            )
            return None
        return T_wc @ T_co, float(s), z0

    def _yaw_starts(
        self, frame, mask: torch.Tensor, P: torch.Tensor, z0: torch.Tensor
    ) -> list[tuple[float, torch.Tensor, int]]:
        """Coarse solves (``start_yaws``) from the pose ``P`` and from it turned about the canonical up axis by
        k * 360 / ``start_yaws`` degrees, each with the shape ``z0`` and ``P``'s scale (so that their costs
        compare: with the scale free a larger scale lowers the cost): ``(cost, solved pose, k)`` of each that
        succeeded, the lowest cost first."""
        cfg, out = self.cfg, []
        for k in range(cfg.start_yaws):
            P_k = _yaw(2 * math.pi * k / cfg.start_yaws, P) @ P if k else P
            obs = observe(frame.depth, frame.K, mask, cfg.estimator, P_k, seed=self.frame_count + 1)
            if obs is None:
                continue
            with self.timer("coarse"):
                P_c, z_c, info = self.estimator.coarse(P_k, z0, obs, pose_dof=6)
            if not bool(info.failed) and bool(torch.isfinite(P_c).all() and torch.isfinite(z_c).all()):
                out.append((float(info.cost), P_c, k))
        return sorted(out, key=lambda c: c[0])

    def _best_yaw(self, frame, mask: torch.Tensor, P: torch.Tensor, z0: torch.Tensor, cls: str) -> torch.Tensor:
        """The start of a new object's coarse solve (``start_yaws``): of F_n's pose ``P`` and its turns about
        up, each solved coarse with the mean shape ``z0`` (:meth:`_yaw_starts`), the solved pose whose cost is
        lowest (``P`` where every solve failed)."""
        starts = self._yaw_starts(frame, mask, P, z0)
        if not starts:
            return P
        if starts[0][2]:
            log.debug("frame %d: a %s detection: the start turned by %.0f degrees fits best", self.frame_count, cls,
                      360.0 * starts[0][2] / self.cfg.start_yaws)  # fmt: skip
        return starts[0][1]

    def _relocalisation_starts(self, obj: MappedObject, frame, T_wc, mask: torch.Tensor, T_wo) -> list[torch.Tensor]:
        """The world poses a relocalisation of ``obj`` tries, in order, until its fit explains the detection:
        the detection's estimate ``T_wo`` (F_n + Umeyama, its yaw chosen with the mean shape) turned about up by
        each multiple of 360 / ``start_yaws`` degrees, in the order of their coarse costs with the object's
        *own* shape and scale (:meth:`_yaw_starts`; the unturned one is ``T_wo`` itself), and ``T_wo`` last
        where its own solve failed; ``[T_wo]`` with ``start_yaws`` = 1. Only the yaw is taken from the search,
        not its solved pose: the relocalisation's own coarse solve starts from the turned estimate. On a
        partial view the mean shape's best yaw is ambiguous where the object's own shape is not: the ``long``
        run's moving chair, back in view turned after 30 frames away, was relocalised 45-57 degrees off its
        rotation from the mean shape's (README)."""
        if self.cfg.start_yaws <= 1:
            return [T_wo]
        P = pose_to_sim3(orthonormalise(torch.linalg.inv(T_wc) @ T_wo), obj.scale)
        # P turned by Y is (T_co Y^-1 diag(s))^-1: the world pose turned by Y^-1 on the right
        out = [T_wo @ _yaw(-2 * math.pi * k / self.cfg.start_yaws, T_wo) if k else T_wo
               for _, _, k in self._yaw_starts(frame, mask, P, obj.z0)]  # fmt: skip
        return out if any(T is T_wo for T in out) else [*out, T_wo]

    def _settle_new(self, obj: MappedObject, T_wc: torch.Tensor, frame, mask: torch.Tensor) -> bool:
        """A new object's first frame solved again as the next frame would solve it (coarse with the scale
        fixed, then dense against the volume just fused) and re-fused at that pose (``settle_new``). The start's
        pose is coarse alone, without the completion; the next frame's solve moved static chairs by 1-11 cm
        from it, a jump at the first step of every trajectory. Where a solve fails the start's pose stays
        (``False``)."""
        cfg = self.cfg
        P = self._P(obj, T_wc)
        obs = observe(frame.depth, frame.K, mask, cfg.estimator, P, seed=self.frame_count * 1000 + obj.id + 500)
        if obs is None:
            return False
        with self.timer("coarse"):
            P_c, z0, info = self.estimator.coarse(P, obj.z0, obs, pose_dof=6)
        if bool(info.failed) or not (torch.isfinite(P_c).all() and torch.isfinite(z0).all()):
            return False
        with self.timer("completion"):
            feats = self._features(obj)
        with self.timer("dense"):
            P_d, z1, info = self.estimator.refine(P_c, obj.z1, feats, obs)
        if bool(info.failed) or not (torch.isfinite(P_d).all() and torch.isfinite(z1).all()):
            return False
        T_co, _ = sim3_to_pose(P_d)
        obj.T_world_object, obj.z0, obj.z1 = orthonormalise(T_wc @ T_co), z0, z1
        obj.anchor = obj.T_world_object[:3, 3].clone()
        obj.volume = self._new_volume()
        with self.timer("fusion"):
            obj.volume.integrate(frame.depth, self._f64(frame.K), self._P(obj, T_wc), mask=mask)
        obj.features = None
        log.debug("frame %d: object %d: its first pose solved again (%.1f cm from the start's)",
                  self.frame_count, obj.id, 100 * float((T_co[:3, 3] - sim3_to_pose(P)[0][:3, 3]).norm()))  # fmt: skip
        return True

    def _first_reference(self, obj: MappedObject, T_wc: torch.Tensor, frame, mask: torch.Tensor) -> None:
        """A settled new object's first frame as its reference view (the motion evidence test's), where its
        model there explains its detection (mask IoU at least ``iou_threshold``, as association asks): the
        next frames then hold it unless its points show motion. A model that does not (a chair mostly hidden
        behind a table: its completed model covers much more than the detection) needs the next frame's solve,
        as before (held there, it would fail verification and be lost)."""
        H, W = frame.depth.shape
        rendered, z = self._render_masks([obj], T_wc, frame.K, H, W, depth=True)
        seen = rendered[0] & ~self._hidden_by_depth(frame.depth, z)
        iou = float(mask_iou(mask[None], seen[None])[0, 0]) if bool(seen.any()) else 0.0
        log.debug("frame %d: object %d: its model overlaps its detection by %.2f", self.frame_count, obj.id, iou)
        if iou >= self.cfg.iou_threshold:
            obj.reference = reference_view(
                frame.depth, frame.K, mask, T_wc, obj.T_world_object, REFERENCE_POINTS, self.frame_count
            )

    def _at_border(self, mask: torch.Tensor) -> bool:
        """:func:`~objmap.pipeline.relocalisation.at_border` with this mapper's ``border_pixels``."""
        return at_border(mask, self.cfg)

    def _border_persists(self, cls: str, T_wo: torch.Tensor, s: float) -> bool:
        """:func:`~objmap.pipeline.relocalisation.border_persists` in this frame, on this mapper's pending runs."""
        persists, self._border_pending = border_persists(self._border_pending, cls, T_wo, s, self.frame_count, self.cfg)
        return persists

    def _mostly_hidden(self, obj: MappedObject, det_mask: torch.Tensor, model_mask: torch.Tensor) -> bool:
        """:func:`~objmap.pipeline.objects.mostly_hidden` with this mapper's ``min_visible``."""
        return mostly_hidden(obj, det_mask, model_mask, self.cfg)

    def _associate_partial(self, assoc, det_masks, det_classes, model_masks, visible):
        """``assoc`` with the detections seen in part inside a visible object's projection
        (:func:`~objmap.tracking.association.associate_partial`, ``partial_containment``), each pair logged."""
        classes, c = [o.cls for o in visible], self.cfg.partial_containment
        assoc, added = associate_partial(assoc, det_masks, det_classes, model_masks, classes, c)
        for inside, di, mi in added:
            log.info(
                "frame %d: a %s detection %.0f%% inside object %d's model is that object seen in part",
                self.frame_count,
                det_classes[di],
                100 * inside,
                visible[mi].id,
            )
        return assoc

    def _small_part_of(self, cands, det_mask, visible, model_masks, depth_ok) -> MappedObject | None:
        """The first of the relocalisation candidates ``cands`` of a detection (``det_mask``) that is static,
        not displaced (so it is a candidate for being near the estimate), in view, and of which the detection
        shows only a small part (:func:`~objmap.pipeline.objects.shows_small_part`, against its model's
        projection ``model_masks`` among the ``visible`` objects); else ``None``."""
        index = {o.id: i for i, o in enumerate(visible)}
        for o in cands:
            if not o.static or displaced(o, self.cfg) or o.id not in index:
                continue
            if shows_small_part(o, det_mask & depth_ok, model_masks[index[o.id]] & depth_ok, self.cfg):
                return o
        return None

    def _seen_empty(self, rendered: torch.Tensor, dets: torch.Tensor, others: torch.Tensor) -> bool:
        """:func:`~objmap.pipeline.relocalisation.seen_empty` with this mapper's ``min_pixels``."""
        return seen_empty(rendered, dets, others, self.cfg)

    def _relocalisation_candidates(self, frame, T_wc, mask, cls, T_wo, s, taken) -> list[MappedObject]:
        """The objects of the map that an unmatched detection may show again, best first
        (:func:`~objmap.pipeline.relocalisation.relocalisation_candidates`); a model placed at ``T_wo`` is
        rendered alone (nothing occludes it) and compared with ``mask``."""
        H, W = frame.depth.shape

        def overlap(o: MappedObject) -> float:
            r = self._render_masks([o], T_wc, frame.K, H, W, poses=[T_wo])[0]
            iou = float(mask_iou(mask[None], r[None])[0, 0]) if bool(r.any()) else 0.0
            log.debug("frame %d: relocalisation candidate %d overlaps %.2f", self.frame_count, o.id, iou)
            return iou

        return relocalisation_candidates(self.objects.values(), cls, T_wo, s, taken, self.cfg, overlap)

    def _record(self, obj: MappedObject, frame: Frame) -> None:
        rec = self.state.objects.get(obj.id)
        if rec is None:
            rec = self.state.add_object(ObjectRecord(obj.id, obj.cls, obj.scale))
        rec.add_pose(frame.index, frame.timestamp, obj.T_world_object.cpu())
        rec.status = obj.status
        rec.extra.update({"n_fused": obj.n_fused, "z0_norm": float(obj.z0.norm()), "z1_norm": float(obj.z1.norm())})

    def tentative(self, obj: MappedObject) -> bool:
        """:func:`~objmap.pipeline.objects.tentative` with this mapper's ``confirm_frames``."""
        return tentative(obj, self.cfg)

    def _drop_tentative(self, tracked: set, in_view: set, reason: str = "in view and not tracked") -> None:
        """Remove the tentative objects ``in_view`` but not ``tracked`` from the map and from the outputs."""
        drop = [o for o in self.objects.values() if self.tentative(o) and o.id in in_view and o.id not in tracked]
        for obj in drop:
            del self.objects[obj.id]
            self.state.objects.pop(obj.id, None)
            log.info(
                "frame %d: tentative object %d removed (%s; tracked in %d of the %d frames that confirm an object)",
                self.frame_count,
                obj.id,
                reason,
                obj.tracked_frames,
                self.cfg.confirm_frames,
            )

    def _reexpress(self, obj: MappedObject, D: torch.Tensor, scale: float, z0: torch.Tensor) -> None:
        """Give ``obj`` a new canonical frame: the body-fixed rigid change ``D`` (new frame to old,
        :math:`T' = T D`) and the scale ``scale``, with the prior code ``z0`` of the new frame. Every pose it
        keeps — its pose, history, solves, reference view and recorded trajectory — is re-expressed, its
        velocity conjugated (:math:`D^{-1} v D`), its anchor moved with its origin; its encoded features are
        dropped (the caller changes the volume to match)."""
        D = self._f64(D)
        obj.T_world_object = orthonormalise(obj.T_world_object @ D)
        obj.anchor = obj.anchor + obj.T_world_object[:3, :3] @ torch.linalg.inv(D)[:3, :3] @ D[:3, 3]
        obj.velocity = orthonormalise(torch.linalg.inv(D) @ obj.velocity @ D)
        obj.history = type(obj.history)((T @ D for T in obj.history), maxlen=obj.history.maxlen)
        obj.solves = type(obj.solves)((T @ D for T in obj.solves), maxlen=obj.solves.maxlen)
        if obj.reference is not None:
            obj.reference = obj.reference._replace(T_world_object=obj.reference.T_world_object @ D)
        obj.scale, obj.z0, obj.features = float(scale), z0.to(obj.z0), None
        rec = self.state.objects.get(obj.id)
        if rec is not None:
            Dn = D.cpu().numpy()
            rec.scale = obj.scale
            rec.trajectory = {f: (t, T @ Dn) for f, (t, T) in rec.trajectory.items()}

    def _rescale_view(self, obj: MappedObject, T_wc: torch.Tensor, frame, mask: torch.Tensor) -> None:
        """One whole view of an object started from a cut one (``rescale_views``): estimated as a new object
        would be; once there are ``rescale_views`` estimates, the one of the median scale is taken if it
        differs from the object's by more than ``rescale_ratio``: the volume is resampled into its canonical
        frame (:meth:`~objmap.fusion.TSDFVolume.transform_`; what fell outside the old cube is unobserved),
        every pose re-expressed (:meth:`_reexpress`). The scale of a view cut by the border is that of its
        visible part: seed 6 of the rooms started a 1.00 m chair at 0.77 m, its whole views said 1.00."""
        cfg = self.cfg
        est = self._start_object(frame, T_wc, mask, obj.cls, verdict=f"no scale estimate for object {obj.id}")
        if est is None:
            return
        T_new, s_new, z0 = est
        obj.rescale.append((s_new, torch.linalg.inv(obj.T_world_object) @ T_new, z0))
        if len(obj.rescale) < cfg.rescale_views:
            return
        views, obj.rescale, obj.cut_start = sorted(obj.rescale, key=lambda v: v[0]), [], False
        s_new, D, z0 = views[len(views) // 2]
        scales = " / ".join(f"{v[0]:.2f}" for v in views)
        if abs(s_new / obj.scale - 1) <= cfg.rescale_ratio:
            log.info("frame %d: object %d, started from a cut view at scale %.2f m, is estimated at %s m in whole "
                     "views: kept", self.frame_count, obj.id, obj.scale, scales)  # fmt: skip
            return
        log.info("frame %d: object %d, started from a cut view at scale %.2f m, is estimated at %s m in whole "
                 "views: rescaled to %.2f m", self.frame_count, obj.id, obj.scale, scales, s_new)  # fmt: skip
        # new canonical p' from old p: s_old p = R_D s_new p' + t_D
        R_D, t_D = D[:3, :3].float(), D[:3, 3].float()
        obj.volume.transform_(R_D.T, -(R_D.T @ t_D) / s_new, obj.scale / s_new)
        self._reexpress(obj, D, s_new, z0)
        self.mask_caster.forget(obj.id)
        self._update_meshes(obj)

    def _reorient(self, obj: MappedObject) -> bool:
        """Turn a static object's canonical frame by the multiple of 90 degrees about up that :math:`F_0` fits
        its fused surface best at (``reorient_margin``); ``True`` where it was turned. The surface is the
        observed TSDF's zero level (all its views, canonical units), turned by each of the four quarter turns;
        :math:`F_0` is fitted to each (the coarse solve's SDF term, the shape code from zero and the pose
        free to settle, no rays), and the mean distance of the points to its surface compared. Turning
        changes the volume exactly (:meth:`~objmap.fusion.TSDFVolume.turn_about_y_`) and every pose of its
        trajectory by the inverse turn, :math:`T' = T R_y^{-1}`: where it stands (positions) is unchanged."""
        mesh = obj.volume.extract_mesh()
        if len(mesh.vertices) < 50:
            return False
        g = torch.Generator().manual_seed(obj.id)
        pts = torch.as_tensor(mesh.vertices, dtype=torch.float64)
        pts = pts[torch.randperm(len(pts), generator=g)[:REORIENT_POINTS]].to(self.device)
        empty = pts.new_zeros(0, 3)
        zero = torch.zeros(self.estimator.z0_dim, dtype=torch.float64, device=self.device)
        costs = []
        for k in range(4):
            R = _yaw(math.pi / 2 * k, self._eye())
            x = pts @ R[:3, :3].T
            obs = ObjectObservation(x, empty, pts.new_zeros(0), empty)
            with self.timer("reorient"):
                P, z0, info = self.estimator.coarse(self._eye(), zero, obs, pose_dof=6)
            ok = not bool(info.failed) and bool(torch.isfinite(P).all() and torch.isfinite(z0).all())
            costs.append((self.estimator.sdf_misfit(P, z0, x) if ok else math.inf, z0))
        k = min(range(4), key=lambda i: costs[i][0])
        log.info("object %d: F0 fits its fused surface turned by 0/90/180/270 deg at %s", obj.id,
                 " / ".join(f"{c:.4f}" for c, _ in costs))  # fmt: skip
        if k == 0 or not math.isfinite(costs[0][0]) or not costs[k][0] < (1 - self.cfg.reorient_margin) * costs[0][0]:
            return False  # (no turn without the unturned fit to compare with)
        R = _yaw(math.pi / 2 * k, self._eye())
        obj.volume.turn_about_y_(k)
        self._reexpress(obj, R.T, obj.scale, costs[k][1])
        obj.reference = None
        log.info("object %d: its canonical frame turned by %d degrees about up (its fused surface fits F0 %.0f%% "
                 "better)", obj.id, 90 * k, 100 * (1 - costs[k][0] / costs[0][0]))  # fmt: skip
        return True

    def finish(self) -> None:
        """Extract every object's meshes now (call at the end of a sequence, before writing); the completed
        mesh is decoded with ``mesh_code``'s code on the ``final_mesh_resolution`` grid. Static objects are
        turned first where their fused surface says so (``reorient_margin``, :meth:`_reorient`); with
        ``refine_trajectory`` the trajectory of each object that moved is then aligned to those meshes
        (:meth:`_refine_trajectory`)."""
        final = self.cfg.final_mesh_resolution
        for obj in self.objects.values():
            turned = self.cfg.reorient_margin is not None and obj.static and self._reorient(obj)
            stale = turned or (obj.mesh_frame != self.frame_count and obj.mesh_fused != obj.n_fused)
            if stale:
                with self.timer("meshing"):
                    obj.mesh_tsdf = obj.volume.extract_mesh()
                    obj.mesh_frame = self.frame_count
                    obj.mesh_fused = obj.n_fused
            redo = final != self.cfg.mesh_resolution or self.cfg.mesh_fused_weight > 0
            if stale or self.cfg.mesh_code != "fitted" or redo:
                with self.timer("meshing"):
                    obj.mesh_completed = self.completed_mesh(obj.id, resolution=final, fused=True)
            rec = self.state.objects.get(obj.id)
            if rec is not None:
                rec.mesh_completed, rec.mesh_tsdf = obj.mesh_completed, obj.mesh_tsdf
                if self.cfg.refine_trajectory and obj.travelled > self.cfg.static_translation:
                    with self.timer("refine_trajectory"):
                        self._refine_trajectory(obj, rec)
            obj.views = {}  # used: released (a second call refines nothing twice)

    def _refine_trajectory(self, obj: MappedObject, rec) -> None:
        """``obj``'s recorded trajectory aligned to its final surface
        (:func:`~objmap.pipeline.objects.refine_trajectory` on ``REFINE_SURFACE_POINTS`` samples of each of its
        final TSDF and completed meshes, in metres, within ``static_translation``); its current pose follows its
        last frame's."""
        parts = [
            trimesh.sample.sample_surface(m, REFINE_SURFACE_POINTS, seed=obj.id)[0]
            for m in (obj.mesh_tsdf, obj.mesh_completed)
            if m is not None and len(m.faces)
        ]
        if not parts:
            return
        surface = obj.scale * torch.from_numpy(np.concatenate(parts)).double()
        poses = refine_trajectory(rec.trajectory, obj.views, surface, self.cfg.static_translation)
        moved = 0.0
        for k, T in poses.items():
            t, T_old = rec.trajectory[k]
            moved = max(moved, float((T[:3, 3] - torch.as_tensor(T_old, dtype=T.dtype)[:3, 3]).norm()))
            rec.add_pose(k, t, T)
        last = max(rec.trajectory) if rec.trajectory else None
        if last in poses:
            obj.T_world_object = poses[last].to(obj.T_world_object)
        log.info("object %d: %d of its %d poses aligned to its final surface (moved by %.1f cm at most)", obj.id,
                 len(poses), len(rec.trajectory), 100 * moved)  # fmt: skip

    # ------------------------------------------------------------------------------------------ the loop
    def _camera_exclude(self, det: Detections, det_classes: list, frame: Frame) -> tuple[torch.Tensor, list]:
        """Pixels the camera tracker must not use: people (ignored classes), and detections of mapped classes
        that no static object explains at the camera's predicted pose; ``(mask (H, W), static object ids)``."""
        H, W = frame.depth.shape
        exclude = torch.zeros(H, W, dtype=torch.bool, device=self.device)
        if not len(det):
            return exclude, []
        mapped_idx = [i for i, c in enumerate(det_classes) if c in self.mapped]
        static_det: dict[int, int] = {}
        statics = [
            o for o in self.objects.values() if o.static and o.status == "tracked" and o.last_frame == self._prev_index
        ]
        if not self.cfg.static_in_camera:
            statics = []
        if statics and mapped_idx:
            T_pred = self._f64(self.camera.predict())
            vis = [o for o in statics if self._visible(o, T_pred, frame.K, H, W)]
            if vis:
                rendered = self._render_masks(vis, T_pred, frame.K, H, W)
                iou = mask_iou(det.masks[mapped_idx], rendered)
                a = associate_iou(
                    iou, [det_classes[i] for i in mapped_idx], [o.cls for o in vis], self.cfg.iou_threshold
                )
                static_det = {mapped_idx[di]: vis[mi].id for di, mi in a.matches}
                static_px = {mapped_idx[di]: rendered[mi] for di, mi in a.matches}
        for i, c in enumerate(det_classes):
            if c in self.ignored or (c in self.mapped and i not in static_det):
                exclude |= det.masks[i]
            elif i in static_det:
                # only the pixels that both the detection and the static model explain
                exclude |= det.masks[i] & ~static_px[i]
        return exclude, sorted(static_det.values())

    @torch.no_grad()
    def step(self, frame: Frame) -> StepResult:
        """Process one frame (module docstring); the map is updated in place."""
        cfg = self.cfg
        frame = frame.to(self.device)
        H, W = frame.depth.shape
        with self.timer.frame(self.frame_count):
            with self.timer("segmentation"):
                det = self.segmenter(frame)
                if det.masks.device != self.device:
                    det = dataclasses.replace(det, masks=det.masks.to(self.device))
            self.last_detections, self.last_frame = det, frame
            depth_ok = torch.isfinite(frame.depth) & (frame.depth > 0)
            all_classes = [canonical_class(c) for c in det.classes]
            with self.timer("camera_tracking"):
                exclude, static_ids = self._camera_exclude(det, all_classes, frame)
                self.last_exclude = exclude
                T_wc = self._f64(self.camera.track(frame.depth, frame.K, frame.rgb, exclude=exclude))
            camera_lost = bool(self.camera.last_info.lost)
            self.state.add_camera_pose(frame.index, frame.timestamp, T_wc.cpu())

            keep = []
            for i, c in enumerate(all_classes):
                if c not in self.mapped:
                    continue
                n = int((det.masks[i] & depth_ok).sum())
                if n < cfg.min_pixels:
                    log.debug(
                        "frame %d: a %s detection has %d pixels with depth < min_pixels; skipped",
                        self.frame_count,
                        c,
                        n,
                    )
                    continue
                keep.append(i)
            det_masks = det.masks[keep] if keep else torch.zeros(0, H, W, dtype=torch.bool, device=self.device)
            det_classes = [all_classes[i] for i in keep]

            # predict, find the visible objects, render their masks, associate
            with self.timer("association"):
                held = {o.id: o.T_world_object for o in self.objects.values()}  # the last tracked poses
                for obj in self.objects.values():
                    if obj.status != "lost":
                        obj.T_world_object = obj.T_world_object @ obj.velocity
                # lost objects too, where they were last tracked: a static object that failed while leaving
                # the view is found again where it stands
                visible = [o for o in self.objects.values() if self._visible(o, T_wc, frame.K, H, W)]
                model_masks, model_depth = self._render_masks(visible, T_wc, frame.K, H, W, depth=True)
                # where the frame's surface lies well in front of the models' (a table, clutter: not
                # detections) they are hidden: those pixels are neither compared with a detection nor seen empty
                unseen = self._hidden_by_depth(frame.depth, model_depth)
                iou = (
                    mask_iou(det_masks, model_masks & ~unseen)
                    if len(visible) and len(keep)
                    else torch.zeros(len(keep), len(visible))
                )
                assoc = associate_iou(iou, det_classes, [o.cls for o in visible], cfg.iou_threshold)
                assoc = self._associate_partial(assoc, det_masks, det_classes, model_masks, visible)

            matched, created, relocalised, lost, untracked, held_hidden = [], [], [], [], [], []
            every = self.frame_count % max(cfg.coarse_every, 1) == 0
            for di, mi in assoc.matches:
                obj = visible[mi]
                was_lost = obj.status == "lost"
                hidden = cut = False
                if obj.static and self._at_border(det_masks[di]):
                    solve, cut = False, True  # a static object seen cut by the border keeps its pose (verified)
                elif self._mostly_hidden(obj, det_masks[di], model_masks[mi] & depth_ok) and obj.static:
                    solve, hidden = False, True  # ... and so does one mostly hidden (by a table, clutter, a person)
                else:
                    due = self.frame_count - obj.last_solve >= cfg.static_solve_every
                    solve = not obj.static or obj.missed > 0 or due or bool(obj.suspect)
                # ... unless its points show motion: a static object between its solves is solved at once where
                # they do (a chair that starts to move; one moving out of its model's projection looks hidden)
                ok, why, solved = self._track_object(obj, T_wc, frame, det_masks[di], every or obj.missed > 0, solve,
                                                     solve_if_moved=not solve, partial=cut or hidden)  # fmt: skip
                if ok:
                    obj.tracked_frames += 1
                if ok and was_lost:
                    log.info("frame %d: object %d found again where it was lost", self.frame_count, obj.id)
                    obj.status, obj.last_frame = "relocalised", frame.index
                    relocalised.append(obj.id)
                    self._record(obj, frame)
                    continue
                if ok:
                    obj.status, obj.last_frame = "tracked", frame.index
                    matched.append(obj.id)
                    if obj.cut_start and cfg.rescale_views and not (cut or hidden or self._at_border(det_masks[di])):
                        self._rescale_view(obj, T_wc, frame, det_masks[di])
                    self._record(obj, frame)
                    continue
                obj.T_world_object = held[obj.id]  # no evidence: back where it was last tracked
                if hidden and not solved and not was_lost:
                    # its pose, held, checked against the few pixels a passer-by leaves of it: no evidence
                    # either way (its legs, which its model lacks, under a person: overlap 0.17 on the demo)
                    log.info("frame %d: object %d mostly hidden, not verified (%s): held",
                             self.frame_count, obj.id, why)  # fmt: skip
                    held_hidden.append(obj.id)
                    continue
                if self._miss(obj, why) == "lost":
                    lost.append(obj.id)
                else:
                    untracked.append(obj.id)
            for obj in self.objects.values():
                if obj.id not in matched:
                    obj.velocity = self._eye()  # not seen: hold it where it was

            # unmatched detections: relocalise an object of the map (by shape), or start a new one
            taken = set(matched) | set(relocalised)
            # the places of the visible objects that no detection took: seen empty there, they have vanished
            # (a detection too small to track from, under min_pixels, still shows that something is there)
            dets_any = torch.zeros(H, W, dtype=torch.bool, device=self.device)
            others = torch.zeros(H, W, dtype=torch.bool, device=self.device)
            for i, c in enumerate(all_classes):
                if c in self.mapped:
                    dets_any |= det.masks[i]
                else:
                    others |= det.masks[i]
            hit = {mi for _, mi in assoc.matches}
            for mi, o in enumerate(visible):
                if mi not in hit and self._seen_empty(model_masks[mi] & depth_ok & ~unseen, dets_any, others):
                    o.vanished = True
            for di in assoc.unmatched_dets:
                est = self._start_object(frame, T_wc, det_masks[di], det_classes[di])
                if est is None:
                    continue
                T_wo, s, z0 = est
                cands = self._relocalisation_candidates(frame, T_wc, det_masks[di], det_classes[di], T_wo, s, taken)
                part_of = self._small_part_of(cands, det_masks[di], visible, model_masks, depth_ok)
                if part_of is not None:
                    # a static object near the estimate that this detection shows too little of to re-solve
                    # it on keeps its pose (object permanence); nothing is started from the detection either
                    log.info(
                        "frame %d: a %d-pixel %s detection near static object %d shows only a part of it: held",
                        self.frame_count,
                        int((det_masks[di] & depth_ok).sum()),
                        det_classes[di],
                        part_of.id,
                    )
                    if part_of.id not in held_hidden and part_of.status != "lost":
                        held_hidden.append(part_of.id)
                    continue
                for obj in cands:
                    kept = (obj.T_world_object, obj.velocity)  # a failed fit changes nothing else of the object
                    # from the turn its own shape fits best; where that fit does not explain the detection, the next
                    for T_0 in self._relocalisation_starts(obj, frame, T_wc, det_masks[di], T_wo):
                        obj.T_world_object, obj.velocity = T_0, self._eye()
                        ok, why, _ = self._track_object(obj, T_wc, frame, det_masks[di], coarse=True)
                        if ok:
                            break
                    if ok:
                        log.info(
                            "frame %d: object %d relocalised (last seen at frame %d, %.2f m away)",
                            self.frame_count,
                            obj.id,
                            obj.last_frame,
                            float((kept[0][:3, 3] - obj.T_world_object[:3, 3]).norm()),
                        )
                        obj.status, obj.last_frame = "relocalised", frame.index
                        obj.tracked_frames += 1
                        relocalised.append(obj.id)
                        taken.add(obj.id)
                        self._record(obj, frame)
                        break
                    obj.T_world_object, obj.velocity = kept
                    log.info("frame %d: relocalising object %d failed (%s)", self.frame_count, obj.id, why)
                if cands:
                    # the detection shows an object of the map (its shape fits) that could not be fitted here: no
                    # new object from it (it would be a duplicate), and no decision on it this frame
                    continue
                if self._at_border(det_masks[di]):
                    # a partial view: its scale and pose are unreliable (on the long run such a start estimated
                    # a 1 m chair at 2.9 m, a duplicate); the object is started once it is seen whole, or once
                    # the cut view has persisted, unexplained, for border_start_frames frames
                    if not self._border_persists(det_classes[di], T_wo, s):
                        log.info(
                            "frame %d: a %s detection cut by the image border matches no object; not started",
                            self.frame_count,
                            det_classes[di],
                        )
                        continue
                    log.info(
                        "frame %d: a %s detection cut by the image border, unexplained for %d frames: started",
                        self.frame_count,
                        det_classes[di],
                        cfg.border_start_frames,
                    )
                obj = MappedObject(
                    self._next_id,
                    det_classes[di],
                    s,
                    T_wo,
                    z0,
                    torch.zeros(self.estimator.z1_dim, dtype=torch.float64, device=self.device),
                    self._new_volume(),
                    velocity=self._eye(),
                    first_frame=frame.index,
                    last_frame=frame.index,
                    cut_start=self._at_border(det_masks[di]),
                )
                self._next_id += 1
                with self.timer("fusion"):
                    obj.volume.integrate(frame.depth, self._f64(frame.K), self._P(obj, T_wc), mask=det_masks[di])
                    obj.n_fused = 1
                settled = cfg.settle_new and self._settle_new(obj, T_wc, frame, det_masks[di])
                obj.history.append(obj.T_world_object.clone())
                self.objects[obj.id] = obj
                self._update_meshes(obj)
                if settled and cfg.motion_evidence > 0:
                    self._first_reference(obj, T_wc, frame, det_masks[di])
                self._keep_view(obj, frame, T_wc, det_masks[di], obj.T_world_object)
                taken.add(obj.id)
                created.append(obj.id)
                log.info("frame %d: new object %d (%s, scale %.2f m)", self.frame_count, obj.id, obj.cls, s)
                self._record(obj, frame)

            if keep:  # evidence this frame: usable detections; a tentative object in view and not tracked goes
                seen = {o.id for o in visible}
                self._drop_tentative(set(matched) | set(relocalised) | set(created) | set(held_hidden), seen)
            for obj in self.objects.values():
                # (an object fused nothing since its last meshes, e.g. out of view, keeps them)
                stale = obj.n_fused != obj.mesh_fused
                if obj.status != "lost" and stale and self.frame_count - obj.mesh_frame >= cfg.mesh_every:
                    self._update_meshes(obj)
        self.frame_count += 1
        self._prev_index = frame.index
        return StepResult(
            frame.index, T_wc, camera_lost, len(det), matched, created, relocalised, lost, untracked, static_ids,
            held_hidden,
        )  # fmt: skip
