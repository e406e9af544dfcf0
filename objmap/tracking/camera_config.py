r"""The settings of the camera tracker (:class:`CameraTrackerConfig`, documented in
:mod:`objmap.tracking.camera`) and what one tracked frame reports (:class:`TrackingInfo`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

__all__ = ["CameraTrackerConfig", "TrackingInfo"]


@dataclass
class CameraTrackerConfig:
    """Settings of :class:`CameraTracker` (defaults measured on the ``demo`` sequence at 320 x 240).

    Attributes:
        volume_resolution: voxels along each axis of the background TSDF.
        volume_size: side of the background cube in metres (the demo room is 6 x 6 x 3 m, seen from ~2.6 m
            outside its centre: depths up to ~7 m).
        volume_center: centre of the cube in world (= first camera) coordinates, metres; ``None`` places it
            at the middle of the 2nd-98th percentile box of the first frame's background points.
        truncation_voxels: TSDF truncation in voxels.
        max_weight: cap of the TSDF weights (the model adapts at rate ``1 / (max_weight + 1)``).
        min_depth, max_depth: depths outside this range (metres) are not used, neither for tracking nor fusion.
        exclude_dilation_px: the caller's ``exclude`` mask is dilated by this many pixels (square).
        raycast_scale: the model view is rendered at this fraction of the image size.
        raycast_fallback: also march the model rays that have no depth hint (pixels excluded or invalid in the
            previous frame) over the whole volume; adds background seen behind moving objects, but measured
            slower and less accurate on the demo (ATE 0.37 vs 0.23 cm).
        pyramid_levels: levels of the depth pyramid (1 = the input only).
        iterations: ICP iterations per level, coarsest first (one entry per level).
        max_distance: association gate in metres per level, coarsest first.
        max_normal_angle_deg: association gate on the angle between model and data normals.
        robust: ``"huber"`` or ``"cauchy"`` weight of the noise-normalised residual.
        robust_k: its threshold, in units of the residual's standard deviation.
        sigma_a, sigma_b, sigma_z0: the axial depth noise model :math:`\\sigma_z = a + b (z - z_0)^2` (metres).
        sigma_model: standard deviation of the model surface (metres), added in quadrature.
        min_normal_depth_pixels: data normals are computed on a copy of the depth smoothed by a box of
            ``2 * this + 1`` pixels (normalised over valid pixels); 0 for none.
        photometric_weight: weight of the photometric term relative to the geometric one (both are
            normalised by their standard deviations); 0 switches it off. It needs ``rgb`` in :meth:`track`.
        photometric_sigma: standard deviation of the intensity residual (intensities in [0, 1]).
        photometric_min_gradient: reference pixels with an intensity gradient below this (per pixel of the
            level) carry no photometric residual.
        photometric_blur: Gaussian blur (pixels) of the intensity images before their pyramids (the renders
            are aliased: one ray per pixel).
        keyframe_translation, keyframe_rotation_deg: the photometric reference is a keyframe (an earlier
            fused frame, its intensities and its model view), replaced by the newest fused frame once that is
            this far from it; 0 and 0 make every frame the reference of the next. A fixed reference stops
            the pose from creeping along the model's own discretisation bias (a static camera otherwise
            drifts by ~1 mm per frame over the first frames).
        step_tol: a level stops once the update is below this (metres / radians).
        motion_model: ``"constant_velocity"`` or ``"static"`` (the prediction and the initial guess).
        min_inliers: fewer inliers at the finest level -> lost.
        min_inlier_fraction: fewer inliers than this fraction of the valid background pixels -> lost.
        max_translation, max_rotation_deg: a correction of the prediction larger than this -> lost.
        auto_integrate: :meth:`CameraTracker.track` fuses every frame it tracked (not the lost ones) at the
            estimated pose; ``False`` leaves it to the caller (:meth:`CameraTracker.integrate`).
        dtype: dtype of the volume and of the ICP data (the normal equations are float64).
    """

    volume_resolution: int = 128
    volume_size: float = 7.6
    volume_center: Optional[list] = None
    truncation_voxels: float = 6.0
    max_weight: float = 64.0
    min_depth: float = 0.3
    max_depth: float = 8.0
    exclude_dilation_px: int = 2
    raycast_scale: float = 0.5
    raycast_fallback: bool = False
    pyramid_levels: int = 3
    iterations: list = field(default_factory=lambda: [6, 4, 2])
    max_distance: list = field(default_factory=lambda: [0.3, 0.15, 0.08])
    max_normal_angle_deg: float = 45.0
    robust: str = "huber"
    robust_k: float = 2.0
    sigma_a: float = 0.0012
    sigma_b: float = 0.0019
    sigma_z0: float = 0.4
    sigma_model: float = 0.005
    min_normal_depth_pixels: int = 1
    photometric_weight: float = 30.0
    photometric_sigma: float = 0.02
    photometric_min_gradient: float = 0.01
    photometric_blur: float = 1.0
    keyframe_translation: float = 0.1
    keyframe_rotation_deg: float = 5.0
    step_tol: float = 1e-5
    motion_model: str = "constant_velocity"
    min_inliers: int = 300
    min_inlier_fraction: float = 0.2
    max_translation: float = 0.3
    max_rotation_deg: float = 20.0
    auto_integrate: bool = True
    dtype: str = "float32"

    def __post_init__(self) -> None:
        def bad(name: str, want: str) -> None:
            raise ValueError(f"CameraTrackerConfig.{name}: expected {want}, got {getattr(self, name)!r}")

        if not (int(self.volume_resolution) == self.volume_resolution >= 8):
            bad("volume_resolution", "an int >= 8")
        if self.photometric_weight < 0 or not self.photometric_sigma > 0 or self.photometric_min_gradient < 0:
            bad("photometric_weight", ">= 0 (with photometric_sigma > 0, photometric_min_gradient >= 0)")
        for name in ("volume_size", "truncation_voxels", "max_weight", "raycast_scale", "robust_k", "sigma_a"):
            if not getattr(self, name) > 0:
                bad(name, "> 0")
        if not 0 < self.raycast_scale <= 1:
            bad("raycast_scale", "in (0, 1]")
        if not 0 <= self.min_depth < self.max_depth:
            bad("min_depth", f"0 <= min_depth < max_depth = {self.max_depth}")
        if self.volume_center is not None and len(self.volume_center) != 3:
            bad("volume_center", "None or 3 numbers (metres)")
        if not (int(self.pyramid_levels) == self.pyramid_levels >= 1):
            bad("pyramid_levels", "an int >= 1")
        if len(self.iterations) != self.pyramid_levels or min(self.iterations) < 0:
            bad("iterations", f"{self.pyramid_levels} non-negative ints (one per level, coarsest first)")
        if len(self.max_distance) != self.pyramid_levels or min(self.max_distance) <= 0:
            bad("max_distance", f"{self.pyramid_levels} positive distances (one per level, coarsest first)")
        if self.robust not in ("huber", "cauchy"):
            bad("robust", "'huber' or 'cauchy'")
        if self.motion_model not in ("constant_velocity", "static"):
            bad("motion_model", "'constant_velocity' or 'static'")
        if self.dtype not in ("float32", "float64"):
            bad("dtype", "'float32' or 'float64'")
        if not 0 <= self.min_inlier_fraction < 1:
            bad("min_inlier_fraction", "in [0, 1)")
        if self.keyframe_translation < 0 or self.keyframe_rotation_deg < 0:
            bad("keyframe_translation", ">= 0 (and keyframe_rotation_deg >= 0)")
        if self.exclude_dilation_px < 0 or self.min_normal_depth_pixels < 0:
            bad("exclude_dilation_px", "non-negative pixel counts (also min_normal_depth_pixels)")


@dataclass
class TrackingInfo:
    """What the last :meth:`CameraTracker.track` did.

    Attributes:
        frame: index of the frame (0 for the first call after construction or :meth:`CameraTracker.reset`).
        status: ``"first_frame"``, ``"ok"``, ``"few_valid_pixels"``, ``"no_model"``, ``"low_inliers"``,
            ``"solve_failed"`` or ``"large_motion"``.
        lost: the estimate was rejected (every status but ``"first_frame"`` and ``"ok"``); the returned pose is
            then the prediction, named by ``fallback``.
        fallback: ``None``, ``"constant_velocity"`` or ``"previous_pose"``.
        iterations: ICP iterations run, per level (coarsest first).
        residual_rms: RMS of the point-to-plane residual of the inliers at the finest level, metres (0 if none).
        inlier_fraction: inliers / valid background pixels at the finest level (0 if none).
        n_inliers: inliers at the finest level.
        n_valid: valid background pixels at the finest level.
        integrated: the frame was fused into the background volume.
        timing_ms: milliseconds per stage (``raycast``, ``icp``, ``integrate``, ``total``).
    """

    frame: int = 0
    status: str = "first_frame"
    lost: bool = False
    fallback: Optional[str] = None
    iterations: list = field(default_factory=list)
    residual_rms: float = 0.0
    inlier_fraction: float = 0.0
    n_inliers: int = 0
    n_valid: int = 0
    integrated: bool = False
    timing_ms: dict = field(default_factory=dict)
