"""The object mapper's settings: :class:`MapperConfig`, documented field by field and checked when it is made."""

from __future__ import annotations

from dataclasses import dataclass, field

from objmap.tracking.camera_config import CameraTrackerConfig
from objmap.tracking.objects import ObjectEstimatorConfig

__all__ = ["MapperConfig"]


@dataclass
class MapperConfig:
    """Settings of :class:`~objmap.pipeline.mapper.ObjectMapper` (``conf/infer.yaml``'s ``mapper`` mirrors them).

    Attributes:
        mapped_classes: detection classes that become objects.
        ignored_classes: classes excluded from tracking and fusion (people).
        iou_threshold: least mask IoU of an association. The rendered masks come from completed meshes of
            partly seen chairs, so even a well-tracked chair overlaps its detection by only 0.2-0.6 on the demo;
            at 0.3 a chair failed association in 27 of 60 frames (and was relocalised each time), at 0.15 in
            12, with lower object ATEs (1.52 / 1.06 / 0.98 cm against 1.94 / 1.45 / 1.39) and 6% less time.
        lost_iou: a matched object whose refined model overlaps its detection less than this is not tracked
            in that frame.
        lost_after: frames in a row without a usable estimate (too few points, a failed solve, an empty or
            non-overlapping re-rendered model) after which an object is lost.
        min_pixels: fewest mask pixels (with depth) to start or update an object. A smaller detection of a
            mapped class is not used, but it still shows its object is there (its place is not seen empty).
            At 150 (300 before session 25) the two far chairs of the ``cluttered`` rooms that are never mapped
            at 300 (120-225 pixels behind the table at 3 m) are mapped: rooms' targets 37 -> 43 of 50. A static
            chair mostly hidden by a person is then seen on 140-280 pixels; it keeps its pose (``min_visible``).
        confirm_frames: a new object is tentative until it has been tracked in this many frames (the frame that
            started it included); a tentative object in view and not tracked in a frame with usable detections is
            removed from the map and from the outputs (a frame without usable detections, e.g. no valid depth,
            decides nothing). A one-frame object (on the
            600-frame ``long`` run, the detection of a badly tracked moving chair that started a fourth object
            at frame 320, never seen again) does not stay in the map. 1: every object is kept.
        reloc_iou: least IoU between an unmatched detection and a lost object's model placed at the
            detection's estimated pose (at the object's own scale) for the object to be fitted to the detection
            (and relocalised if the fit verifies) rather than a new object started. Low, because a completed
            model of a partly seen chair overlaps its own detection by only 0.1-0.6 and the fit decides; at 0.3
            the 600-frame ``long`` sequence mapped its three chairs as seven objects.
        reloc_scale_ratio: the detection's estimated scale must agree with the candidate's within this factor.
        duplicate_distance: an unmatched detection whose estimated centre lies within this many object scales of
            an object not tracked this frame (its detection failed association, e.g. half hidden by a person, or
            it was lost where it stands) is fitted to that object first; farther objects are matched by shape
            (``reloc_iou``).
        reloc_max_candidates: most objects fitted to one unmatched detection in a frame (each fit is a coarse
            and a dense solve).
        static_frames, static_translation, static_rotation_deg: an object is static once its world pose has
            moved by at most ``static_translation`` metres and ``static_rotation_deg`` degrees over its last
            ``static_frames`` tracked frames. Static objects join the camera tracker's background and are
            predicted not to move.
        static_solve_every: frames between the pose solves (coarse and dense) of a static object; in between it
            keeps its pose, verified against its detection, and is fused there; 1: solved every frame.
        static_average: a static object's pose is the mean of its last this many solves that stayed within the
            static thresholds of it (the motion test: such a solve is noise, not motion); 1: each solve as is.
        motion_confirm: solves in a row beyond the static thresholds of a static object's pose, each within the
            thresholds of the one before, that it takes to move it (the motion test); the first ones are held
            as suspect (its pose kept, fused there) and it is solved again at the next frame, so one bad solve
            (a far chair's noisy view, a partial one) does not move it. 1: a single solve moves it.
        motion_evidence: a solve moves an object only where the frames say that it moved (the motion evidence
            test, :func:`~objmap.pipeline.objects.no_motion_evidence`): the frame's points, aligned rigidly
            (ICP, from the object still and from the solve's motion) to the object's reference view (its
            masked depth at the frame its pose was last set by a solve, taken to the world by the camera's
            pose), must fit it better after that motion than where they are, by more than this fraction of the
            mean point distance (capped at ``static_translation``), and the motion must move them by more than
            half of ``static_translation``; else it stays where it was (with the solve's codes; its velocity
            kept, so that the next solve starts where a moving object would be). A held pose counts towards
            the static test (its points moved by under half of ``static_translation`` since the reference);
            where the points show motion, the pose follows them (``motion_solve_weight``; no static object's
            averaging or ``motion_confirm``), and a static object between its solves (or cut by the border, or
            mostly hidden) is solved at once where they do, or no longer overlap its reference. So a pose that the
            evidence does not pin down (a partial view, a shape prior that fits the object poorly) does not
            random-walk from frame to frame, while an object that moves, even slowly, moves once its motion
            since the reference shows. 0: every solve is taken.
        motion_wide_reach: where the motion evidence test's alignment within ``static_translation`` fits no
            better than the object still, a second look aligns coarse to fine, first with correspondences
            within this multiple of ``static_translation``, then within it, from both starts; its evidence
            stands where it finds motion (:func:`~objmap.pipeline.objects.motion_evidence_test`): a chair that
            turned by 37 degrees and moved 7 cm between two frames (object tracking at gap 4) while the solve
            lagged it fitted neither hypothesis within ``static_translation`` and was held. Not for a static
            object (it starts to move from rest, which the first look sees build up; tested in every frame, its
            second look cost 30 ms a frame on the demo). ``None``: no second look.
        motion_solve_weight: where the motion evidence test says that the object moved, its pose is the
            alignment's (the reference view's pose moved by the points' rigid motion: millimetres off per step,
            but chained from reference to reference) pulled this fraction of the way towards the solve's
            (absolute, but centimetres off in a frame); 1: the solve's.
        motion_solve_weight_rotation: the same fraction for the rotation (the geodesic); ``None``: the
            translation's.
        reference_overlap: a static object that the motion evidence test holds where its reference view saw
            it, in a frame whose points lie under this fraction within reach of that view's (the camera has
            moved on and sees another side of it), takes this frame's view as its reference, at the same pose.
            Else the reference ages: two views that share part of a chair align with a slide, which reads as
            motion (on cluttered seed 3 a static chair was moved 3.8 cm at frame 44, where 45% of its points
            were within reach of its frame-0 view). A moving object's points lie within reach after its motion
            is aligned, so its reference does not change this way; a view cut by the border or mostly hidden
            never becomes one. 0 (the default): never, only a solve's pose sets one — at 0.6 that chair held,
            but with the guard on partial views it no longer did, and without it the 600-frame ``long`` run's
            static chairs moved 9 and 2 cm (README, session 25).
        reference_surface: the motion evidence test of a static object compares a frame's points with its
            reference view and its fused surface (the TSDF mesh's vertices, at most ``REFERENCE_POINTS``,
            placed at the reference pose): every side seen so far, not only the view of the frame its pose
            was last set in (default since session 27: on cluttered seeds 0-9 targets 45 -> 47 of 50, seed 3's
            static chair 2.16 -> 0.00 cm; README). An object not (or no longer) static is tested against its
            reference view alone (session 29): a chair turning fast shows every side to its fused surface,
            which then lies near the frame's points wherever it went, and held the tracking chair of seed 1
            that moved (gap 4: 0.124 -> 0.065 m; README). False: the view alone for every object.
        settle_new: a new object's first pose (F_n + Umeyama, then coarse with the scale free) is solved again
            on its first frame as the next frame would solve it (coarse with the scale fixed, then dense against
            the volume just fused), and that frame re-fused there; so a static object's trajectory does not jump
            at its first step (``ObjectMapper._settle_new``).
        border_pixels: a detection with a pixel this close to the image border is cut by it; a static object
            so seen is not re-solved (its pose is kept, verified and fused; unless its points show motion,
            ``motion_evidence``): a partial view pulls the solve towards the visible part (0: no such rule).
        border_start_frames: a detection cut by the border that no object explains starts an object only after
            cut detections of its class, estimated at the same place, have stayed unexplained this many frames
            in a row (persistent evidence of an object that is never seen whole); 0: never.
        rescale_views: an object started from a detection cut by the border has a scale (and a canonical frame)
            estimated from a part of it; once it has been tracked in this many frames seen whole (not cut, not
            mostly hidden), each estimated as a new object would be (F_n + Umeyama, coarse with the scale
            free), it takes the estimate of the median scale — if that differs from its own by more than
            ``rescale_ratio`` — with its volume resampled and its recorded poses re-expressed in the new
            canonical frame (``ObjectMapper._rescale_view``); 0: never.
        rescale_ratio: the least relative change of the scale that ``rescale_views`` acts on.
        min_visible: a static object whose detection covers less than this fraction of what its detections
            usually cover of its model's projection (with depth; the other mapped objects' occlusion resolved)
            is mostly hidden — by a person passing, clutter — and is not re-solved on the few points it shows:
            its pose is kept, verified and fused (0: no such rule; solved where its points show motion,
            ``motion_evidence``); where the check fails it is held, not missed. Relative to its own recent
            views, so a chair always seen in part (behind a table) is still solved. An unassociated detection
            near a static object with fewer pixels than this times what its detections covered lately of its
            projection shows only a part of it: the object is not re-solved on it, and nothing is started.
        partial_containment: a detection that no object matched by IoU but that lies, by at least this
            fraction of its pixels, inside the projection of one unmatched visible object of its class is that
            object seen in part (mostly hidden, or cut) and is associated with it; it starts nothing (1: off).
        nocs_restart: a moving object's coarse solve starts from :math:`F_n` + Umeyama's pose of the frame
            (with the object's scale) instead of the constant-velocity prediction where :math:`F_0` fits the
            frame's points better there (:meth:`~objmap.tracking.objects.ObjectEstimator.sdf_misfit`): a chair
            that turned further than the prediction is caught by the single-frame estimate. Moving means not
            static and tracked farther than ``static_translation`` from where it was first seen, so a chair
            that has not moved is never restarted in the frames before it is judged static (a restart there
            only adds F_n's noise to its pose and its volume).
        start_yaws: a new object's coarse solve starts from :math:`F_n` + Umeyama's pose turned about the
            canonical up axis by k * 360 / n degrees, k = 0 ... n - 1: a coarse solve from each with F_n's scale
            (with the scale free a larger scale lowers the cost, so costs would not compare), and the scale-free
            solve from the one that ends at the lowest cost (eq. coarse_loss); 1: F_n's pose alone. F_n confuses
            a chair's front with its back or side on some views, and a static object keeps the orientation it
            starts with. A relocalisation searches the same turns of the detection's estimate with the
            object's own shape and scale and tries them in the order they fit, until one explains the
            detection (``ObjectMapper._relocalisation_starts``; session 30: the ``long`` run's moving chair
            9.25 -> 5.28 cm; README).
        reorient_margin: at the end of a sequence, a static object's canonical frame is turned by the multiple
            of 90 degrees about up whose turn :math:`F_0` fits its fused surface best, where that fit is better
            than the unturned one's by more than this fraction (``ObjectMapper._reorient``; its volume turned
            exactly, its trajectory re-expressed: positions unchanged); ``None``: never. The start yaws choose
            the orientation from one view; the fused surface of all its views (a backrest seen from behind
            and from the side) tells front from back more often.
        static_in_camera: track the camera against the static objects' pixels too (else: against the
            background only, every detection of a mapped class excluded).
        volume_resolution, volume_size, truncation_voxels: each object's canonical TSDF (must match the
            completion network's training volume).
        mesh_code: the latent code :math:`z_1` that each object's final completed mesh (the one written and
            evaluated) is decoded with: ``fitted``, the code of the dense refinement (eq. fine loss), or
            ``prior``, :math:`z_1 = 0` (the volume alone conditions :math:`F_1`, as in the offline
            evaluation). The refinement fits the code either way, and the meshes of the run (the masks rendered
            for association and verification) use the fitted one, so the trajectories do not depend on it.
        mesh_fused_weight: > 0: each object's final completed mesh (written and evaluated) keeps the fused
            surface where the volume saw it this many times or more: the surface and a shell of half the
            truncation behind it are inside whatever :math:`F_1` says, and :math:`F_1` adds the rest
            (:func:`~objmap.fusion.sampling.fused_logits`); 0: :math:`F_1` alone (the paper's). 8 (the
            default since session 27): on cluttered seeds 0-9 completed IoU +0.02, completeness -0.005, every
            chair's completed mesh more complete than its TSDF mesh. The trajectories do not depend on it
            (README: measured).
        refine_trajectory: at the end of the sequence (:meth:`~objmap.pipeline.mapper.ObjectMapper.finish`),
            the trajectory of every object that moved (``travelled`` beyond ``static_translation``) is aligned
            frame by frame to its final surface (samples of its final TSDF and completed meshes): each frame's
            object points, kept as it was tracked (at most 500, 6 kB a frame), fitted rigidly
            (:func:`~objmap.pipeline.objects.refine_trajectory`); frames held at one pose move together. The
            online poses (``step``'s) and the meshes do not change; the written trajectories and the metrics
            do (README: measured). ``false``: the online poses are the trajectory, and no points are kept.
        fusion_interpolation: how the objects' fusion (:class:`~objmap.fusion.TSDFFusion`) reads the depth at
            a voxel's projection: ``nearest`` (Open3D's), ``bilinear`` or ``edge_aware`` (bilinear within a
            surface, the nearest pixel across a depth edge: :func:`~objmap.fusion.tsdf.depth_lookup`); the
            completion network should meet volumes fused as it was trained (``train.py task=pipeline`` trains
            through ``model.interpolation``).
        visibility_stride: pixels between the rays of the visibility test (ray against the object's box).
        mesh_every: frames between updates of an object's meshes (also done at the end); an object that fused
            nothing since its last meshes (out of view, lost) keeps them.
        mesh_resolution: marching-cubes grid of the completed meshes of the run (association and verification
            masks).
        final_mesh_resolution: marching-cubes grid of each object's final completed mesh (the one written and
            evaluated; decoded once, coarse to fine, so a fine grid is cheap). It does not change the trajectories.
        coarse_every: frames between coarse re-estimations of a tracked object (1: every frame, the paper's).
        weights: network weights files (``None``: the shipped ones).
        device: where the networks, the volumes and the frames' tensors live: ``"auto"`` (CUDA when present),
            ``"cpu"``, ``"cuda"``, ``"cuda:N"``.
        estimator, camera: settings of the object estimator and the camera tracker.
    """

    mapped_classes: list = field(default_factory=lambda: ["chair"])
    ignored_classes: list = field(default_factory=lambda: ["person"])
    iou_threshold: float = 0.15
    lost_iou: float = 0.2
    lost_after: int = 3
    min_pixels: int = 150
    confirm_frames: int = 3
    reloc_iou: float = 0.1
    reloc_scale_ratio: float = 1.3
    duplicate_distance: float = 0.5
    reloc_max_candidates: int = 3
    static_frames: int = 5
    static_translation: float = 0.03
    static_rotation_deg: float = 5.0
    static_solve_every: int = 5
    static_in_camera: bool = True
    nocs_restart: bool = True
    start_yaws: int = 4
    border_pixels: int = 2
    border_start_frames: int = 10
    rescale_views: int = 3
    rescale_ratio: float = 0.1
    static_average: int = 10
    motion_confirm: int = 2
    motion_evidence: float = 0.3
    motion_wide_reach: float | None = 3.0
    motion_solve_weight: float = 0.1
    motion_solve_weight_rotation: float | None = 0.3
    reference_overlap: float = 0.0
    reference_surface: bool = True
    settle_new: bool = True
    reorient_margin: float | None = 0.2
    min_visible: float = 0.5
    partial_containment: float = 0.8
    volume_resolution: int = 32
    volume_size: float = 1.1
    truncation_voxels: float = 1.5
    fusion_interpolation: str = "nearest"
    mesh_code: str = "prior"
    mesh_fused_weight: float = 8.0
    refine_trajectory: bool = True
    visibility_stride: int = 8
    mesh_every: int = 10
    mesh_resolution: int = 48
    final_mesh_resolution: int = 96
    coarse_every: int = 1
    weights: dict = field(default_factory=lambda: {"nocs": None, "deepsdf": None, "completion": None})
    device: str = "auto"
    estimator: ObjectEstimatorConfig = field(default_factory=ObjectEstimatorConfig)
    camera: CameraTrackerConfig = field(default_factory=CameraTrackerConfig)

    def __post_init__(self) -> None:
        for name in (
            "lost_after",
            "static_solve_every",
            "static_average",
            "motion_confirm",
            "reloc_max_candidates",
            "mesh_every",
            "mesh_resolution",
            "final_mesh_resolution",
            "coarse_every",
            "start_yaws",
            "min_pixels",
            "confirm_frames",
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"mapper.{name}: expected an integer >= 1, got {v!r}")
        for name in ("border_pixels", "border_start_frames", "rescale_views"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"mapper.{name}: expected an integer >= 0, got {v!r}")
        for name in ("static_in_camera", "nocs_restart", "settle_new", "reference_surface", "refine_trajectory"):
            v = getattr(self, name)
            if not isinstance(v, bool):
                raise ValueError(f"mapper.{name}: expected true or false, got {v!r}")
        v = self.static_frames
        if isinstance(v, bool) or not isinstance(v, int) or v < 2:
            raise ValueError(f"mapper.static_frames: expected an integer >= 2 (poses compared), got {v!r}")
        for name in ("iou_threshold", "lost_iou", "reloc_iou", "min_visible", "partial_containment"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ValueError(f"mapper.{name}: expected a mask IoU in [0, 1], got {v!r}")
        v = self.reference_overlap
        if isinstance(v, bool) or not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
            raise ValueError(f"mapper.reference_overlap: expected a fraction in [0, 1], got {v!r}")
        if not (isinstance(self.reloc_scale_ratio, (int, float)) and self.reloc_scale_ratio >= 1.0):
            raise ValueError(f"mapper.reloc_scale_ratio: expected a factor >= 1, got {self.reloc_scale_ratio!r}")
        if self.mesh_code not in ("fitted", "prior"):
            raise ValueError(f"mapper.mesh_code: expected fitted or prior, got {self.mesh_code!r}")
        if self.fusion_interpolation not in ("nearest", "bilinear", "edge_aware"):
            got = self.fusion_interpolation
            raise ValueError(f"mapper.fusion_interpolation: expected nearest, bilinear or edge_aware, got {got!r}")
        numbers = ("static_translation", "static_rotation_deg", "motion_evidence", "rescale_ratio", "mesh_fused_weight")
        for name in numbers:
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and v >= 0):
                raise ValueError(f"mapper.{name}: expected a number >= 0, got {v!r}")
        v = self.motion_wide_reach
        if v is not None and (isinstance(v, bool) or not (isinstance(v, (int, float)) and v > 1)):
            raise ValueError(f"mapper.motion_wide_reach: expected a factor > 1 or null, got {v!r}")
        v = self.reorient_margin
        if v is not None and not (isinstance(v, (int, float)) and not isinstance(v, bool) and 0 <= v < 1):
            raise ValueError(f"mapper.reorient_margin: expected a fraction in [0, 1) or null, got {v!r}")
        for name in ("motion_solve_weight", "motion_solve_weight_rotation"):
            v = getattr(self, name)
            if v is None and name == "motion_solve_weight_rotation":
                continue
            if not (isinstance(v, (int, float)) and 0 <= v <= 1):
                raise ValueError(f"mapper.{name}: expected a number in [0, 1], got {v!r}")
