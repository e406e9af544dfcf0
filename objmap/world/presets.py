"""Named sequence configs (:data:`PRESETS`): ``tracking`` (Sec. IV-B), ``reconstruction`` (Sec. IV-A), ``demo``,
``long`` (600 frames, the camera panning chairs out of the view and back), ``cluttered`` (scenes like real rooms:
five chairs around a table, one pulled out, clutter, a person, three real models).

:func:`objmap.world.sequence.preset_sequence` builds a preset's sequence once into a cache folder.
"""

from __future__ import annotations

import os

from objmap.world.sequence_config import SequenceConfig

__all__ = [
    "PRESETS",
    "tracking_preset",
    "reconstruction_preset",
    "demo_preset",
    "long_preset",
    "cluttered_preset",
    "default_chair_models",
]


def tracking_preset() -> SequenceConfig:
    """Sec. IV-B: one test-split chair moving in front of a static camera at a random viewpoint, 200 frames,
    4 random lights, Kinect-like noise. 4 cm and 6 degrees per frame on average (16 cm / 24 degrees at the
    paper's subsampling gap 4), so frame-to-frame ICP drifts: ``python -m objmap.bench.object_tracking
    seeds=0 methods=icp_point_to_plane,icp_colored`` (all 200 frames of seed 0, the identity as each pair's
    initial motion) measured Open3D point-to-plane ICP object ATE 0.263 / 0.319 / 0.567 m and coloured ICP
    0.028 / 0.015 / 0.475 m at gaps 1 / 2 / 4 (the paper: 0.047 / 0.070 / 0.807 and 0.254 / 0.536 / 2.786 m).
    (Initialised with the previous relative motion instead, point-to-plane ICP did 0.026 / 0.014 / 0.399 m on
    120 frames.)"""
    return SequenceConfig(
        preset="tracking", frames=200, n_chairs=1, n_moving=1, trans_per_frame=0.04, rot_per_frame=6.0,
        motion_extent=0.45, camera_motion="static", camera_distance=2.0, noise=True, human=False,
    )  # fmt: skip


def reconstruction_preset() -> SequenceConfig:
    """Sec. IV-A: 50 views spread uniformly over a spherical cap (elevation 10-60 degrees) around one static
    test-split chair, 1.6 m away, exact depth, known poses."""
    return SequenceConfig(
        preset="reconstruction", frames=50, n_chairs=1, n_moving=0, camera_motion="sphere",
        camera_distance=1.6, noise=False, human=False,
    )  # fmt: skip


def demo_preset() -> SequenceConfig:
    """Three chairs, one moving in front of the other two, a person walking through between the camera and
    the chairs, an orbiting hand-held camera, 60 frames, depth noise on."""
    return SequenceConfig(
        preset="demo", frames=60, n_chairs=3, n_moving=1, trans_per_frame=0.015, rot_per_frame=2.0,
        motion_extent=0.6, camera_motion="orbit", orbit_deg_per_frame=0.5,
        camera_distance=2.6, human=True, occlusions=True, noise=True,
    )  # fmt: skip


def long_preset() -> SequenceConfig:
    """600 frames for long runs: the demo's three chairs (one moving) and person (crossing again and again),
    the camera panning so that the chairs leave the view and come back three times, depth noise on."""
    return SequenceConfig(
        preset="long", frames=600, n_chairs=3, n_moving=1, trans_per_frame=0.015, rot_per_frame=2.0,
        motion_extent=0.6, camera_motion="pan", pan_m=3.5, pan_period=200.0,
        camera_distance=2.6, human=True, occlusions=True, noise=True,
    )  # fmt: skip


def default_chair_models() -> str:
    """The real chairs of the ``cluttered`` preset: ModelNet10's test chairs in the shared data
    (``$OBJMAP_DATA``, default ``../shared/data``)."""
    return os.path.join(
        os.environ.get("OBJMAP_DATA", os.path.join("..", "shared", "data")), "chairs", "modelnet10", "test"
    )


def cluttered_preset() -> SequenceConfig:
    """Scenes like real rooms: four static chairs around a table (the table and its clutter hide the far
    ones' legs and seats), one moving chair in front of them, close to the camera (0.6-1.5 m), swept out of the
    view by the image border, a person behind the table, eight textured boxes (on the table, along the walls),
    three of the five chairs real models (``chair_models``: ModelNet10's test chairs; pass ``real_ratio=0``
    without them), a hand-held orbiting camera 2.8 m from the table, 60 frames, depth noise on."""
    return SequenceConfig(
        preset="cluttered", frames=60, n_chairs=5, n_moving=1, trans_per_frame=0.012, rot_per_frame=1.5,
        motion_extent=0.4, scale_range=[0.9, 1.15], layout="table", n_clutter=8, camera_motion="orbit",
        orbit_deg_per_frame=0.5, camera_distance=2.3, camera_height_range=[1.2, 1.5], human=True,
        occlusions=True, noise=True, chair_models=default_chair_models(), real_ratio=0.6,
    )  # fmt: skip


PRESETS = {
    "tracking": tracking_preset,
    "reconstruction": reconstruction_preset,
    "demo": demo_preset,
    "long": long_preset,
    "cluttered": cluttered_preset,
}
