"""The knobs of a synthetic sequence: :class:`SequenceConfig`, checked by :meth:`SequenceConfig.validate`.

What the knobs do is described in :mod:`objmap.world.sequence` (the folder written) and
:mod:`objmap.world.simulation` (layout, motion, camera); :mod:`objmap.world.presets` holds named configs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional

import numpy as np

from objmap.world.render import default_intrinsics
from objmap.world.shapes.chairs import chair_split

__all__ = ["SequenceConfig", "CAMERA_MOTIONS", "WORLDS", "LAYOUTS", "TABLE_SLOTS"]

CAMERA_MOTIONS = ("static", "orbit", "handheld", "sphere", "pan")
WORLDS = ("first_camera", "room")
LAYOUTS = ("row", "table")
# static chair slots around the table of layout=table: (side, position along it); far = beyond the table
TABLE_SLOTS = (("far", -0.25), ("far", 0.25), ("near", -0.25), ("near", 0.25), ("left", 0.0), ("right", 0.0))


@dataclass
class SequenceConfig:
    """Every knob of a synthetic sequence (lengths in metres, angles in degrees, motion per frame).

    Attributes:
        preset: name of the preset this config came from (informational, written to ``sequence.json``).
        seed: the seed of everything random (chairs, layout, motion, lights, viewpoint, noise).
        frames: number of frames. fps: frame rate (timestamps ``i / fps``).
        width, height: image size. fov_x_deg: horizontal field of view of the default intrinsics;
            fx, fy, cx, cy: override them (``None`` = from the field of view, centred).
        n_chairs: chairs in the scene. n_moving: how many of them move (the first ``n_moving``).
        chair_split: split of :func:`~objmap.world.shapes.chairs.chair_split` the chair seeds come from.
        chair_seeds: explicit chair seeds (overrides the split; length ``n_chairs``).
        chair_voxel: marching-cubes spacing of the chair meshes, canonical units.
        scale_range: ``[lo, hi]`` of the chair scale (= its bounding-box diagonal in metres).
        trans_per_frame: mean translation step of a moving chair, metres per frame.
        rot_per_frame: mean rotation step (about the vertical) of a moving chair, degrees per frame.
        motion_extent: lateral excursion of a moving chair around its lane position, metres.
        tilt_deg: amplitude of a sinusoidal tilt of moving chairs (0 = upright).
        chair_spacing: distance between chairs in a row, metres.
        camera_motion: ``static``, ``orbit``, ``handheld`` or ``sphere``.
        camera_distance: horizontal distance of the camera from the scene centre (``sphere``: from the chair's
            centre, along the view ray), metres.
        camera_height_range: ``[lo, hi]`` of the camera height above the floor (drawn once).
        azimuth_deg: the camera's azimuth around the scene centre; ``None`` = random.
        orbit_deg_per_frame: azimuth swept by ``orbit`` per frame (centred on ``azimuth_deg``).
        pan_m, pan_period: ``pan`` keeps the camera where it stands and turns it to look at a point that swings
            sideways by ``pan_m`` metres around the scene centre (a sinusoid of ``pan_period`` frames), so that
            the chairs leave the view and come back.
        jitter_m, jitter_deg: amplitude of the smooth hand-held jitter of ``handheld`` and ``orbit``
            (0 for none; ``static`` and ``sphere`` never jitter).
        sphere_elevation_deg: ``[lo, hi]`` elevation of the ``sphere`` views.
        human: a person walks through the scene. human_speed: m/s. human_height: metres.
        occlusions: arrange moving chairs and the person to pass in front of the static chairs.
        noise: Kinect-like depth noise (:class:`~objmap.world.depth_noise.DepthNoise` defaults).
        n_lights: random point lights. shadows: cast shadow rays.
        world: ``first_camera`` (poses relative to frame 0's camera) or ``room``.
        layout: ``row`` (static chairs in a row, the layout above) or ``table`` (static chairs around a table,
            see "Table layout" in :mod:`objmap.world.simulation`).
        n_clutter: textured boxes (``table`` layout): half on the table top, half on the floor along the walls.
        chair_models: a folder of real chair meshes (:class:`~objmap.data.mesh_folders.MeshFolder`, e.g.
            ``../shared/data/chairs/modelnet10/test``) that ``real_ratio`` of the chairs are drawn from.
        real_ratio: the fraction of the chairs that are real models (rounded to a whole number of chairs).
    """

    preset: str = "custom"
    seed: int = 0
    frames: int = 60
    fps: float = 30.0
    width: int = 320
    height: int = 240
    fov_x_deg: float = 60.0
    fx: Optional[float] = None
    fy: Optional[float] = None
    cx: Optional[float] = None
    cy: Optional[float] = None
    n_chairs: int = 1
    n_moving: int = 1
    chair_split: str = "test"
    chair_seeds: Optional[List[int]] = None
    chair_voxel: float = 1.0 / 256
    scale_range: List[float] = field(default_factory=lambda: [0.9, 1.3])
    trans_per_frame: float = 0.02
    rot_per_frame: float = 3.0
    motion_extent: float = 0.5
    tilt_deg: float = 0.0
    chair_spacing: float = 0.9
    camera_motion: str = "static"
    camera_distance: float = 2.3
    camera_height_range: List[float] = field(default_factory=lambda: [1.2, 1.5])
    azimuth_deg: Optional[float] = None
    orbit_deg_per_frame: float = 0.5
    pan_m: float = 3.5
    pan_period: float = 200.0
    jitter_m: float = 0.01
    jitter_deg: float = 0.5
    sphere_elevation_deg: List[float] = field(default_factory=lambda: [10.0, 60.0])
    human: bool = False
    human_speed: float = 1.2
    human_height: float = 1.75
    occlusions: bool = True
    noise: bool = False
    n_lights: int = 4
    shadows: bool = False
    world: str = "first_camera"
    layout: str = "row"
    n_clutter: int = 0
    chair_models: Optional[str] = None
    real_ratio: float = 0.0

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first knob with an invalid value."""

        def bad(key: str, expected: str) -> None:
            raise ValueError(f"{key}={getattr(self, key)!r}: expected {expected}")

        for key in ("frames", "width", "height", "n_chairs"):
            if int(getattr(self, key)) < 1:
                bad(key, "an integer >= 1")
        if not 0 <= self.n_moving <= self.n_chairs:
            bad("n_moving", f"0 <= n_moving <= n_chairs={self.n_chairs}")
        if self.occlusions and self.n_moving > 2:
            bad("n_moving", "at most 2 moving chairs with occlusions=true (two lanes in front of the row)")
        if self.camera_motion not in CAMERA_MOTIONS:
            bad("camera_motion", f"one of {list(CAMERA_MOTIONS)}")
        if self.world not in WORLDS:
            bad("world", f"one of {list(WORLDS)}")
        if self.layout not in LAYOUTS:
            bad("layout", f"one of {list(LAYOUTS)}")
        if self.layout == "table":
            if self.n_moving > 1:
                bad("n_moving", "at most 1 moving chair with layout=table (one lane in front of the table)")
            free = len(TABLE_SLOTS) - 2 * self.n_moving  # a moving chair takes the near side
            if self.n_chairs - self.n_moving > free:
                bad(
                    "n_chairs",
                    f"at most {free} static chairs around the table with n_moving={self.n_moving} (layout=table)",
                )
            if self.camera_motion == "sphere":
                bad("camera_motion", "not sphere with layout=table (the sphere is around one chair)")
        elif self.n_clutter:
            bad("n_clutter", "0 with layout=row (clutter is placed around the table of layout=table)")
        if int(self.n_clutter) < 0:
            bad("n_clutter", "an integer >= 0")
        if not 0.0 <= self.real_ratio <= 1.0:
            bad("real_ratio", "a fraction in [0, 1]")
        if self.real_ratio > 0 and (self.chair_models is None or not Path(str(self.chair_models)).is_dir()):
            bad(
                "chair_models",
                "a folder of chair meshes for real_ratio > 0 (e.g. ../shared/data/chairs/modelnet10/test), "
                "or real_ratio=0",
            )
        if self.chair_seeds is not None and len(self.chair_seeds) != self.n_chairs:
            bad("chair_seeds", f"{self.n_chairs} seeds (n_chairs)")
        if self.chair_seeds is None and self.n_chairs > len(chair_split(self.chair_split)):
            bad("n_chairs", f"at most {len(chair_split(self.chair_split))} chairs of split {self.chair_split!r}")
        for key in ("scale_range", "camera_height_range", "sphere_elevation_deg"):
            v = list(getattr(self, key))
            if len(v) != 2 or v[0] > v[1]:
                bad(key, "[lo, hi] with lo <= hi")
        if min(self.scale_range) <= 0:
            bad("scale_range", "positive scales")
        for key in ("fps", "chair_voxel", "camera_distance", "fov_x_deg", "human_speed", "human_height", "pan_period"):
            if not getattr(self, key) > 0:
                bad(key, "a positive number")
        for key in ("trans_per_frame", "rot_per_frame", "motion_extent", "tilt_deg", "jitter_m", "jitter_deg", "pan_m"):
            if not getattr(self, key) >= 0:
                bad(key, "a number >= 0")
        limit = 2.5 if self.camera_motion == "sphere" else 2.8
        if self.camera_distance > limit:
            bad("camera_distance", f"at most {limit} m (the camera must stay inside the 6 x 6 m room)")
        if self.n_lights < 0:
            bad("n_lights", "an integer >= 0")
        if not (-89.0 <= self.sphere_elevation_deg[0] and self.sphere_elevation_deg[1] <= 89.0):
            bad("sphere_elevation_deg", "elevations within [-89, 89] degrees")

    def intrinsics(self) -> np.ndarray:
        """The :math:`(3, 3)` ``K``: the field-of-view default with any of fx, fy, cx, cy overridden."""
        K = default_intrinsics(self.width, self.height, self.fov_x_deg)
        for (i, j), v in zip(((0, 0), (1, 1), (0, 2), (1, 2)), (self.fx, self.fy, self.cx, self.cy)):
            if v is not None:
                K[i, j] = float(v)
        return K
