r"""The object-level mapper: one RGB-D frame at a time (Sec. III, Fig. pipeline of the paper).

For each frame :meth:`ObjectMapper.step`:

1. **segments** it (a :class:`~objmap.segmentation.Segmenter`: ``gt`` or ``maskrcnn``);
2. **tracks the camera** against the static background (:class:`~objmap.tracking.camera.CameraTracker`), with
   every detected instance (objects and people) masked out;
3. finds the **visible objects** (their canonical cube, under the predicted pose, tested against the view by the
   ray–AABB test of its projected box) and **renders their masks** from their current meshes;
4. **associates** detections with them by mask IoU (Hungarian, same class, threshold ``iou_threshold``);
5. for each matched object runs **coarse estimation** (pose and :math:`z_0` with :math:`F_0`) and **dense
   refinement** (pose and :math:`z_1` with :math:`F_1`), see :mod:`objmap.tracking.objects`, then **integrates**
   the frame into the object's canonical TSDF with the refined Sim(3);
6. starts a **new object** for an unmatched detection of a mapped class (:math:`F_n` + weighted Umeyama,
   :math:`z_0 = z_1 = 0`, coarse estimation with the scale free) — unless the new estimate lands on an object
   already in the map (re-entry after occlusion, a missed association), which is then **relocalised** instead;
7. marks an object **lost** when its refined model no longer overlaps its detection (IoU under ``lost_iou``)
   or the solver failed; a lost object is not fused and is relocalised from its prior node when it is detected
   again.

People (``ignored_classes``) are excluded from tracking and fusion. Objects are never deleted.

Poses: ``T_world_object`` is rigid, a canonical point :math:`p` lands in the world at
:math:`T_{W,O}(s\,p)` (the ground truth's convention). The canonical frame is the networks' (unit bounding-box
diagonal, centred, y up, front +z), so the TSDF volume of an object is the cube of side ``volume_size`` the
completion network was trained on.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import torch
import trimesh

from objmap.data.frame import Frame
from objmap.fusion.tsdf import TSDFVolume
from objmap.geometry.aabb import ray_aabb
from objmap.networks.io import load_weights
from objmap.pipeline.outputs import MapState, ObjectRecord
from objmap.pipeline.timing import Timer
from objmap.segmentation.base import Detections, Segmenter, canonical_class
from objmap.tracking.association import associate_iou, mask_iou
from objmap.tracking.camera import CameraTracker, CameraTrackerConfig
from objmap.tracking.masks import MaskCaster
from objmap.tracking.objects import (
    CANONICAL_HALF,
    ObjectEstimator,
    ObjectEstimatorConfig,
    observe,
    pose_to_sim3,
    sim3_to_pose,
)

__all__ = ["MapperConfig", "MappedObject", "ObjectMapper", "StepResult"]

log = logging.getLogger("objmap.mapper")


@dataclass
class MapperConfig:
    """Settings of :class:`ObjectMapper` (``conf/mapper/default.yaml`` mirrors them).

    Attributes:
        mapped_classes: detection classes that become objects.
        ignored_classes: classes excluded from tracking and fusion (people).
        iou_threshold: least mask IoU of an association. The rendered masks come from completed meshes of
            partly seen chairs, so even a well-tracked chair overlaps its detection by only 0.2-0.6 on the demo;
            at 0.3 a chair failed association in 27 of 60 frames (and was relocalised each time), at 0.15 in
            12, with lower object ATEs (1.52 / 1.06 / 0.98 cm against 1.94 / 1.45 / 1.39) and 6% less time.
        lost_iou: a matched object whose refined model overlaps its detection less than this is lost.
        min_pixels: fewest mask pixels (with depth) to start or update an object.
        duplicate_distance: a new detection whose estimated centre lies within this many object scales of an
            unmatched object of the same class relocalises that object instead of starting a new one.
        volume_resolution, volume_size, truncation_voxels: each object's canonical TSDF (must match the
            completion network's training volume).
        visibility_stride: pixels between the rays of the visibility test (ray against the object's box).
        mesh_every: frames between updates of an object's meshes (also done at the end).
        mesh_resolution: marching-cubes grid of the completed mesh.
        coarse_every: frames between coarse re-estimations of a tracked object (1: every frame, the paper's).
        weights: network weights files (``None``: the shipped ones).
        device: where the networks run.
        estimator, camera: settings of the object estimator and the camera tracker.
    """

    mapped_classes: list = field(default_factory=lambda: ["chair"])
    ignored_classes: list = field(default_factory=lambda: ["person"])
    iou_threshold: float = 0.15
    lost_iou: float = 0.2
    min_pixels: int = 300
    duplicate_distance: float = 0.5
    volume_resolution: int = 32
    volume_size: float = 1.1
    truncation_voxels: float = 1.5
    visibility_stride: int = 8
    mesh_every: int = 10
    mesh_resolution: int = 48
    coarse_every: int = 1
    weights: dict = field(default_factory=lambda: {"nocs": None, "deepsdf": None, "completion": None})
    device: str = "cpu"
    estimator: ObjectEstimatorConfig = field(default_factory=ObjectEstimatorConfig)
    camera: CameraTrackerConfig = field(default_factory=CameraTrackerConfig)


@dataclass
class MappedObject:
    """One object of the map.

    Attributes:
        id, cls: the mapper's id (from 1) and the class.
        scale: metric size (bounding-box diagonal), fixed after the object is started.
        T_world_object: rigid pose at the last frame it was tracked.
        velocity: ``T_world_object`` of the last frame relative to the one before (constant-velocity prediction).
        z0, z1: latent codes of the prior and the posterior node.
        volume: the canonical TSDF.
        status: ``"tracked"``, ``"lost"`` or ``"relocalised"``.
        first_frame, last_frame: frames the object was first and last tracked.
        mesh_completed, mesh_tsdf: the latest meshes (canonical frame).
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
    features: Any = None

    def centre_world(self) -> torch.Tensor:
        return self.T_world_object[:3, 3]


@dataclass
class StepResult:
    """What one :meth:`ObjectMapper.step` did."""

    frame: int
    T_world_camera: torch.Tensor
    camera_lost: bool
    detections: int
    matched: list
    created: list
    relocalised: list
    lost: list


class ObjectMapper:
    """Build an object map from RGB-D frames (module docstring).

    Args:
        cfg: a :class:`MapperConfig`.
        segmenter: the segmentation backend.
        nets: optional ``{"nocs", "deepsdf", "completion"}`` networks (default: loaded from ``cfg.weights``).

    Attributes:
        objects: id -> :class:`MappedObject`, readable at any time.
        state: the :class:`~objmap.pipeline.outputs.MapState` the writer writes.
        timer: per-component timings.

    Example:
        >>> mapper = ObjectMapper(MapperConfig(), GTSegmenter())  # doctest: +SKIP
        >>> for frame in TUMSequence("seq"):  # doctest: +SKIP
        ...     mapper.step(frame)
        >>> mapper.objects[1].T_world_object, mapper.completed_mesh(1)  # doctest: +SKIP
    """

    def __init__(self, cfg: MapperConfig, segmenter: Segmenter, nets: dict | None = None) -> None:
        self.cfg = cfg
        self.segmenter = segmenter
        nets = dict(nets or {})
        for name in ("nocs", "deepsdf", "completion"):
            if name not in nets:
                nets[name] = load_weights((cfg.weights or {}).get(name), name, cfg.device)
        self.nets = nets
        comp = nets["completion"].config
        if (
            int(comp.get("resolution", cfg.volume_resolution)) != cfg.volume_resolution
            or abs(float(comp.get("volume_size", cfg.volume_size)) - cfg.volume_size) > 1e-9
        ):
            raise ValueError(
                f"volume_resolution/volume_size ({cfg.volume_resolution}, {cfg.volume_size}) must match the "
                f"completion network's ({comp.get('resolution')}, {comp.get('volume_size')})"
            )
        self.estimator = ObjectEstimator(nets["nocs"], nets["deepsdf"], nets["completion"], cfg.estimator)
        self.camera = CameraTracker(cfg.camera)
        self.mapped = {canonical_class(c) for c in cfg.mapped_classes}
        self.ignored = {canonical_class(c) for c in cfg.ignored_classes}
        self.objects: dict[int, MappedObject] = {}
        self.state = MapState()
        self.timer = Timer()
        self.frame_count = 0
        self._next_id = 1
        self.last_detections: Detections | None = None
        self.last_frame: Frame | None = None
        self.mask_caster = MaskCaster(CANONICAL_HALF)
        self._vis_rays: tuple | None = None

    # ------------------------------------------------------------------------------------------ helpers
    def _new_volume(self) -> TSDFVolume:
        c = self.cfg
        return TSDFVolume(c.volume_resolution, c.volume_size, c.truncation_voxels * c.volume_size / c.volume_resolution)

    def _P(self, obj: MappedObject, T_wc: torch.Tensor, T_wo: torch.Tensor | None = None) -> torch.Tensor:
        """Camera-to-canonical Sim(3) of ``obj`` seen from ``T_wc``."""
        T_co = torch.linalg.inv(T_wc) @ (obj.T_world_object if T_wo is None else T_wo)
        return pose_to_sim3(T_co, obj.scale)

    def _features(self, obj: MappedObject):
        if obj.features is None:
            with torch.no_grad():
                obj.features = self.nets["completion"].encode(obj.volume.tsdf.float(), obj.volume.weight.float())
        return obj.features

    def _completed_logits(self, obj: MappedObject):
        feats = self._features(obj)
        z1 = obj.z1.float()

        def fn(points: torch.Tensor) -> torch.Tensor:
            with torch.no_grad():
                return self.nets["completion"].decode(feats, points.float()[None], z1[None])[0]

        return fn

    def completed_mesh(self, object_id: int) -> trimesh.Trimesh:
        """The completed mesh (canonical frame) of an object now: marching cubes of :math:`F_1`'s occupancy."""
        from objmap.eval.completion import occupancy_mesh

        obj = self.objects[object_id]
        return occupancy_mesh(self._completed_logits(obj), self.cfg.volume_size, self.cfg.mesh_resolution)

    def _update_meshes(self, obj: MappedObject) -> None:
        with self.timer("meshing"):
            obj.mesh_completed = self.completed_mesh(obj.id)
            obj.mesh_tsdf = obj.volume.extract_mesh()
            obj.mesh_frame = self.frame_count

    def _render_mesh(self, obj: MappedObject) -> trimesh.Trimesh | None:
        m = obj.mesh_completed
        if m is None or len(m.faces) == 0:
            m = obj.mesh_tsdf
        if m is None or len(m.faces) == 0:
            return None
        return m

    def _visible(self, obj: MappedObject, T_wc: torch.Tensor, K: torch.Tensor, H: int, W: int) -> bool:
        """The paper's visibility test: a ray of the image hits the object's axis-aligned canonical box
        (:func:`~objmap.geometry.aabb.ray_aabb`), the rays taken into the canonical frame; rays every
        ``visibility_stride`` pixels (and along the last row and column), so a box projecting onto fewer pixels
        than that may be missed (such a detection is below ``min_pixels`` anyway)."""
        step = max(int(self.cfg.visibility_stride), 1)
        key = (H, W, step, tuple(K.flatten().tolist()))
        if self._vis_rays is None or self._vis_rays[0] != key:
            us = torch.unique(torch.cat([torch.arange(0, W, step), torch.tensor([W - 1])])).double()
            vs = torch.unique(torch.cat([torch.arange(0, H, step), torch.tensor([H - 1])])).double()
            v, u = torch.meshgrid(vs, us, indexing="ij")
            pix = torch.stack([u.flatten(), v.flatten(), torch.ones(u.numel(), dtype=torch.float64)], -1)
            self._vis_rays = (key, pix @ torch.linalg.inv(K.double()).T)  # unit-z directions
        dirs = self._vis_rays[1]
        A = self._P(obj, T_wc)  # camera -> canonical Sim(3)
        half = torch.full((3,), CANONICAL_HALF, dtype=torch.float64)
        _, _, hit = ray_aabb(A[:3, 3].expand_as(dirs), dirs @ A[:3, :3].T, -half, half)
        return bool(hit.any())

    def _render_masks(self, objs: list[MappedObject], T_wc, K, H, W) -> torch.Tensor:
        """Instance masks :math:`(M, H, W)` of ``objs`` cast from their meshes under their current poses
        (:class:`~objmap.tracking.masks.MaskCaster`: one acceleration structure per mesh, kept while the
        mesh is unchanged; occlusions between the objects resolved)."""
        items = [(obj.id, self._render_mesh(obj), self._P(obj, T_wc)) for obj in objs]
        return self.mask_caster.masks(items, K, H, W)

    # ------------------------------------------------------------------------------------------ objects
    def _track_object(self, obj, T_wc, frame, mask, coarse: bool) -> tuple[bool, float]:
        """Coarse + dense estimation and fusion of one matched object; returns (ok, model IoU)."""
        cfg = self.cfg
        P = self._P(obj, T_wc)
        obs = observe(frame.depth, frame.K, mask, cfg.estimator, P, seed=self.frame_count * 1000 + obj.id)
        if obs is None:
            return False, 0.0
        ok = True
        if coarse:
            with self.timer("coarse"):
                # the solver returns its last good parameters, also when it stops early
                P, obj.z0, _ = self.estimator.coarse(P, obj.z0, obs, pose_dof=6)
        with self.timer("dense"):
            feats = self._features(obj)
            P_d, z1, info = self.estimator.refine(P, obj.z1, feats, obs)
        P, obj.z1 = P_d, z1
        T_co, _ = sim3_to_pose(P)
        T_wo = T_wc @ T_co
        # the refined model must still overlap the detection
        with self.timer("verify"):
            prev = obj.T_world_object
            obj.T_world_object = T_wo
            rendered = self._render_masks([obj], T_wc, frame.K, *frame.depth.shape)[0]
            iou = float(mask_iou(mask[None], rendered[None])[0, 0]) if rendered.any() else 1.0
        if iou < cfg.lost_iou:
            obj.T_world_object = prev
            return False, iou
        obj.velocity = torch.linalg.inv(prev) @ T_wo
        with self.timer("fusion"):
            obj.volume.integrate(frame.depth, frame.K.to(torch.float64), P, mask=mask)
            obj.features = None
            obj.n_fused += 1
        return ok, iou

    def _start_object(self, frame, T_wc, mask, cls) -> tuple[torch.Tensor, float, torch.Tensor] | None:
        """F_n + Umeyama, then coarse estimation with the scale free: ``(T_world_object, scale, z0)``."""
        cfg = self.cfg
        obs = observe(frame.depth, frame.K, mask, cfg.estimator, None, seed=self.frame_count)
        if obs is None:
            return None
        with self.timer("init"):
            P = self.estimator.initialise(obs.points)
        z0 = torch.zeros(self.estimator.z0_dim, dtype=torch.float64)
        obs = observe(frame.depth, frame.K, mask, cfg.estimator, P, seed=self.frame_count + 1)
        with self.timer("coarse"):
            P, z0, _ = self.estimator.coarse(P, z0, obs, pose_dof=7)
        T_co, s = sim3_to_pose(P)
        if not (torch.isfinite(T_co).all() and 0.05 < float(s) < 10.0):
            return None
        return T_wc @ T_co, float(s), z0

    def _record(self, obj: MappedObject, frame: Frame) -> None:
        rec = self.state.objects.get(obj.id)
        if rec is None:
            rec = self.state.add_object(ObjectRecord(obj.id, obj.cls, obj.scale))
        rec.add_pose(frame.index, frame.timestamp, obj.T_world_object)
        rec.status = obj.status
        rec.extra.update({"n_fused": obj.n_fused, "z0_norm": float(obj.z0.norm()), "z1_norm": float(obj.z1.norm())})

    def finish(self) -> None:
        """Extract every object's meshes now (call at the end of a sequence, before writing)."""
        for obj in self.objects.values():
            if obj.mesh_frame != self.frame_count:
                self._update_meshes(obj)
            rec = self.state.objects.get(obj.id)
            if rec is not None:
                rec.mesh_completed, rec.mesh_tsdf = obj.mesh_completed, obj.mesh_tsdf

    # ------------------------------------------------------------------------------------------ the loop
    @torch.no_grad()
    def step(self, frame: Frame) -> StepResult:
        """Process one frame (module docstring); the map is updated in place."""
        cfg = self.cfg
        H, W = frame.depth.shape
        with self.timer.frame(self.frame_count):
            with self.timer("segmentation"):
                det = self.segmenter(frame)
            self.last_detections, self.last_frame = det, frame
            depth_ok = torch.isfinite(frame.depth) & (frame.depth > 0)
            exclude = det.masks.any(0) if len(det) else torch.zeros(H, W, dtype=torch.bool)
            with self.timer("camera_tracking"):
                T_wc = self.camera.track(frame.depth, frame.K, frame.rgb, exclude=exclude)
            camera_lost = bool(self.camera.last_info.lost)
            self.state.add_camera_pose(frame.index, frame.timestamp, T_wc)

            keep = [i for i, c in enumerate(det.classes) if canonical_class(c) in self.mapped]
            keep = [i for i in keep if int((det.masks[i] & depth_ok).sum()) >= cfg.min_pixels]
            det_masks = det.masks[keep] if keep else torch.zeros(0, H, W, dtype=torch.bool)
            det_classes = [canonical_class(det.classes[i]) for i in keep]

            # predict, find the visible objects, render their masks, associate
            with self.timer("association"):
                for obj in self.objects.values():
                    if obj.status != "lost":
                        obj.T_world_object = obj.T_world_object @ obj.velocity
                visible = [
                    o for o in self.objects.values() if o.status != "lost" and self._visible(o, T_wc, frame.K, H, W)
                ]
                model_masks = self._render_masks(visible, T_wc, frame.K, H, W)
                iou = (
                    mask_iou(det_masks, model_masks)
                    if len(visible) and len(keep)
                    else torch.zeros(len(keep), len(visible))
                )
                assoc = associate_iou(iou, det_classes, [o.cls for o in visible], cfg.iou_threshold)

            matched, created, relocalised, lost = [], [], [], []
            coarse = self.frame_count % max(cfg.coarse_every, 1) == 0
            for di, mi in assoc.matches:
                obj = visible[mi]
                ok, _ = self._track_object(obj, T_wc, frame, det_masks[di], coarse)
                if ok:
                    obj.status, obj.last_frame = "tracked", frame.index
                    matched.append(obj.id)
                    self._record(obj, frame)
                else:
                    obj.status = "lost"
                    lost.append(obj.id)
            for mi in assoc.unmatched_models:
                visible[mi].velocity = torch.eye(4, dtype=torch.float64)  # not seen: hold it where it was

            # unmatched detections: relocalise an object of the map, or start a new one
            taken = {visible[mi].id for _, mi in assoc.matches}
            for di in assoc.unmatched_dets:
                est = self._start_object(frame, T_wc, det_masks[di], det_classes[di])
                if est is None:
                    continue
                T_wo, s, z0 = est
                cands = [o for o in self.objects.values() if o.id not in taken and o.cls == det_classes[di]]
                near = [
                    o
                    for o in cands
                    if float((o.centre_world() - T_wo[:3, 3]).norm()) < cfg.duplicate_distance * max(o.scale, s)
                ]
                if near:
                    obj = min(near, key=lambda o: float((o.centre_world() - T_wo[:3, 3]).norm()))
                    obj.T_world_object, obj.velocity = T_wo, torch.eye(4, dtype=torch.float64)
                    ok, _ = self._track_object(obj, T_wc, frame, det_masks[di], coarse=True)
                    if ok:
                        obj.status, obj.last_frame = "relocalised", frame.index
                        relocalised.append(obj.id)
                        self._record(obj, frame)
                    taken.add(obj.id)
                    continue
                obj = MappedObject(
                    self._next_id,
                    det_classes[di],
                    s,
                    T_wo,
                    z0,
                    torch.zeros(self.estimator.z1_dim, dtype=torch.float64),
                    self._new_volume(),
                    first_frame=frame.index,
                    last_frame=frame.index,
                )
                self._next_id += 1
                with self.timer("fusion"):
                    obj.volume.integrate(frame.depth, frame.K.to(torch.float64), self._P(obj, T_wc), mask=det_masks[di])
                    obj.n_fused = 1
                self.objects[obj.id] = obj
                self._update_meshes(obj)
                taken.add(obj.id)
                created.append(obj.id)
                self._record(obj, frame)

            for obj in self.objects.values():
                if obj.status != "lost" and self.frame_count - obj.mesh_frame >= cfg.mesh_every:
                    self._update_meshes(obj)
        self.frame_count += 1
        return StepResult(frame.index, T_wc, camera_lost, len(det), matched, created, relocalised, lost)
