r"""Camera tracking against the static background: frame-to-model ICP plus a photometric term, on a raycast TSDF.

The paper tracks the camera against the static background with objects and people masked out (Sec. III,
"camera tracking"). :class:`CameraTracker` does it KinectFusion-style, with a dense photometric term:

1. **Background model.** A :class:`~objmap.fusion.TSDFVolume` (a cube of ``volume_size`` metres at
   ``volume_resolution``\ :sup:`3`, axes those of the world = the first camera, centred on the first frame's
   background, see :attr:`CameraTrackerConfig.volume_center`) into which every tracked frame's depth is fused
   at its estimated pose, **without** the pixels of ``exclude`` (objects and people, dilated by
   ``exclude_dilation_px``) and without depth outside ``[min_depth, max_depth]``.
2. **Prediction.** Constant velocity: :math:`T_{pred} = T_{k-1} (T_{k-2}^{-1} T_{k-1})` (``motion_model``).
3. **Model view.** The volume is raycast (:func:`objmap.fusion.raycast.raycast_tsdf`) from the pose of the
   last fused frame (normally :math:`T_{k-1}`) at ``raycast_scale`` of the image size, each ray starting near
   the depth measured in that frame (``hint_depth``): vertex and normal maps in that camera's frame.
4. **Alignment.** Coarse to fine over a ``pyramid_levels`` depth pyramid (2 x 2 block means of consistent
   depths; the finest level is the input), Gauss-Newton on the relative pose :math:`T = T_{k-1}^{-1} T_k`
   with two terms:

   - *point-to-plane ICP*: each valid background pixel's point :math:`p` is moved, :math:`q = T p`, projected
     into the model view (projective data association, nearest model pixel) and paired with the model vertex
     :math:`m` and normal :math:`n` there if :math:`\lVert q - m \rVert` is below the level's ``max_distance``
     and the angle between :math:`n` and the rotated data normal is below ``max_normal_angle_deg``;
     :math:`r = n^\top (q - m)`, weighted by :math:`1/\sigma^2` with
     :math:`\sigma^2 = \sigma_z(z)^2 + \sigma_{model}^2`, :math:`\sigma_z(z) = a + b (z - z_0)^2` (Nguyen et
     al., the simulator's noise model), :math:`J = [n^\top, (q \times n)^\top]`
     (:func:`objmap.optim.residuals.dx_point_to_plane`);
   - *photometric* (with ``rgb``): the pixels of a keyframe with an intensity gradient, at their model
     vertices, are warped into the current image; :math:`r = I_k(\pi(\cdot)) - I_{kf}`, weighted by
     ``photometric_weight`` :math:`/\sigma_I^2`, only where the current pixel is usable background at the
     predicted depth. Images are blurred by ``photometric_blur`` pixels first (the renders are aliased).

   Both are robustly reweighted (Huber or Cauchy, ``robust``, threshold ``robust_k`` in standard deviations).
   Each iteration solves the 6 x 6 normal equations :math:`(J^\top W J)\,\delta = -J^\top W r` (float64) and
   updates :math:`T \leftarrow \exp(\delta) T`. Direct normal equations rather than
   :func:`objmap.optim.solve`: one step on 61k correspondences took 13 ms vs 34 ms (its analytic-Jacobian
   path) and 49 ms (torch.func Jacobians) here (``bench/bench_camera_tracking.py --compare-solver``).
5. **Keyframes.** The photometric reference is a keyframe, replaced once the camera is
   ``keyframe_translation`` / ``keyframe_rotation_deg`` away from it. Why: the TSDF surface carries its own
   discretisation bias (projective distances, nearest-pixel integration: ~5 mm RMS at 6 cm voxels), which the
   ICP term alone follows by ~1-2 mm per frame even for a static camera; a fixed photometric reference holds
   it. And the demo room's background (floor + back wall) leaves the translation along the wall almost
   unconstrained by geometry: depth only, the demo ATE is 5-6 cm.
6. **Health.** The frame is *lost* when fewer than ``min_inliers`` pixels or a fraction below
   ``min_inlier_fraction`` of the valid background pixels are ICP inliers at the finest level, when the
   system is singular or non-finite, or when the estimate moved more than ``max_translation`` /
   ``max_rotation_deg`` away from the prediction. A lost frame returns the prediction (constant velocity, or
   the previous pose with ``motion_model="static"``) and is not fused. :attr:`CameraTracker.last_info` says
   what happened.

Measured (``OMP_NUM_THREADS=1 python bench/bench_camera_tracking.py``, default config, ground-truth masks
excluding every instance, 320 x 240, one thread on a loaded 2-core machine): ``demo`` (60 frames) ATE
0.29 cm RMSE / 0.45 cm max, ``tracking`` (200 frames, static camera) ATE 0.07 cm; 130-200 ms CPU per frame
(raycast ~1/3, ICP ~1/2, fusion the rest).

The settings and the per-frame report are in :mod:`objmap.tracking.camera_config`, the depth and intensity
pyramids and the image sampling in :mod:`objmap.tracking.image_pyramid`; both are re-exported here.

Conventions: depth in metres along the camera z axis, 0 / NaN / inf = no measurement; ``K`` the
:math:`(3, 3)` pinhole matrix; poses ``T_world_camera`` :math:`(4, 4)` float64 with world = the first camera.
"""

from __future__ import annotations

import math
import time

import numpy as np
import torch
import torch.nn.functional as F

from objmap.fusion import TSDFVolume
from objmap.fusion.raycast import raycast_tsdf
from objmap.geometry.camera import BackProject, DepthToNormals, pixel_grid
from objmap.geometry.checks import check_intrinsics, check_shape, check_transform
from objmap.geometry.lie import orthonormalise, se3_exp, so3_log
from objmap.optim.robust import Cauchy, Huber
from objmap.tracking.camera_config import CameraTrackerConfig, TrackingInfo
from objmap.tracking.image_pyramid import (
    box_smooth_depth,
    depth_pyramid,
    image_pyramid,
    sample_bilinear,
    scale_intrinsics,
    to_gray,
    with_gradients,
)

__all__ = ["CameraTrackerConfig", "CameraTracker", "TrackingInfo", "depth_pyramid", "scale_intrinsics"]


class _Reference:
    """The last fused frame: its pose and the depth hint of the next raycast (model resolution)."""

    def __init__(self, pose: torch.Tensor, hint: torch.Tensor):
        self.pose = pose
        self.hint = hint


class _Keyframe:
    """The photometric reference: pose, intensity pyramid and model view (vertices in its camera frame).

    The model view is filled by the first raycast from its pose (the next frame's)."""

    def __init__(self, pose: torch.Tensor, gray: list):
        self.pose = pose
        self.gray = gray  # per level, (3, H_l, W_l) image + gradients
        self.vertices: torch.Tensor | None = None  # (Hm, Wm, 3)
        self.valid: torch.Tensor | None = None  # (Hm, Wm)


class CameraTracker:
    """Frame-to-model camera tracking against the static background (module docstring for the method).

    Args:
        config: a :class:`CameraTrackerConfig` (default settings when ``None``).
        device: where the volume and the ICP run.

    Attributes:
        volume: the background :class:`~objmap.fusion.TSDFVolume` (frame: :attr:`T_world_volume`).
        T_world_volume: :math:`(4, 4)` float64 pose of the volume's frame in the world, ``None`` before the
            first frame.
        poses: the ``T_world_camera`` returned for every frame so far.
        last_info: the :class:`TrackingInfo` of the last :meth:`track`.

    Example:
        >>> tracker = CameraTracker()
        >>> for frame in sequence:  # doctest: +SKIP
        ...     T_world_camera = tracker.track(frame.depth, frame.K, frame.rgb, exclude=frame.masks > 0)
        ...     if tracker.last_info.lost: ...
    """

    def __init__(self, config: CameraTrackerConfig | None = None, device: torch.device | str = "cpu") -> None:
        self.config = config or CameraTrackerConfig()
        self.device = torch.device(device)
        self.dtype = getattr(torch, self.config.dtype)
        c = self.config
        self.volume = TSDFVolume(
            c.volume_resolution,
            c.volume_size,
            c.truncation_voxels * c.volume_size / c.volume_resolution,
            dtype=self.dtype,
            device=self.device,
        )
        self._robust = Huber(c.robust_k) if c.robust == "huber" else Cauchy(c.robust_k)
        #: the pipeline's back-projection and depth-normal stages (the object branch uses the same)
        self.backproject, self.normals = BackProject(), DepthToNormals()
        self.reset()

    # ------------------------------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget everything: the background volume, the poses, the velocity; the next frame is frame 0."""
        self.volume.reset()
        self.T_world_volume: torch.Tensor | None = None
        self.poses: list[torch.Tensor] = []
        self.last_info = TrackingInfo()
        self._ref: _Reference | None = None
        self._kf: _Keyframe | None = None

    def predict(self) -> torch.Tensor:
        """:math:`(4, 4)` float64 predicted ``T_world_camera`` of the next frame (what :meth:`track` starts
        from): constant velocity (``motion_model``), the previous pose, or the identity before any frame."""
        if not self.poses:
            return torch.eye(4, dtype=torch.float64, device=self.device)
        T_prev = self.poses[-1]
        if self.config.motion_model == "constant_velocity" and len(self.poses) >= 2:
            return T_prev @ (torch.linalg.inv(self.poses[-2]) @ T_prev)
        return T_prev.clone()

    @property
    def T_volume_world(self) -> torch.Tensor:
        """:math:`(4, 4)` float64 transform from the world into the background volume's frame."""
        if self.T_world_volume is None:
            raise RuntimeError("T_volume_world: the tracker has not seen a frame yet")
        return torch.linalg.inv(self.T_world_volume)

    # ------------------------------------------------------------------------------------------ input
    def _prepare(self, depth, K, exclude, rgb=None):
        """``(depth, K, usable mask, gray or None)`` on the tracker's device and dtype, checked."""
        if isinstance(depth, np.ndarray):
            depth = torch.from_numpy(depth)
        if isinstance(K, np.ndarray):
            K = torch.from_numpy(K)
        dims = check_shape(depth, ["H", "W"], "depth")
        if not torch.is_floating_point(depth):
            raise TypeError(f"depth: expected floating-point depth in metres, got {depth.dtype}")
        check_shape(K, ["3", "3"], "K")
        check_intrinsics(K, "K")
        depth = depth.to(self.device, self.dtype)
        if bool((depth < 0).any()):
            raise ValueError("depth: expected depth >= 0 in metres (0 = no measurement), found negative values")
        c = self.config
        ok = torch.isfinite(depth) & (depth > max(c.min_depth, 0.0)) & (depth < c.max_depth)
        if exclude is not None:
            if isinstance(exclude, np.ndarray):
                exclude = torch.from_numpy(exclude)
            check_shape(exclude, [dims["H"], dims["W"]], "exclude")
            if exclude.dtype != torch.bool:
                raise TypeError(f"exclude: expected a bool mask (True = object or person), got {exclude.dtype}")
            ex = exclude.to(self.device)
            if c.exclude_dilation_px > 0:
                r = int(c.exclude_dilation_px)
                ex = F.max_pool2d(ex[None, None].float(), 2 * r + 1, 1, r)[0, 0] > 0
            ok = ok & ~ex
        depth = torch.where(ok, depth, torch.zeros_like(depth))
        gray = None
        if rgb is not None:
            if isinstance(rgb, np.ndarray):
                rgb = torch.from_numpy(rgb)
            check_shape(rgb, [dims["H"], dims["W"], 3], "rgb")
            if not (rgb.dtype == torch.uint8 or torch.is_floating_point(rgb)):
                raise TypeError(f"rgb: expected uint8 or float in [0, 1], got {rgb.dtype}")
            gray = to_gray(rgb.to(self.device)).to(self.dtype)
            if not bool(torch.isfinite(gray).all()):
                raise ValueError("rgb: expected finite values")
        return depth, K.to(self.device, torch.float64), ok, gray

    def _init_volume(self, depth: torch.Tensor, K: torch.Tensor, ok: torch.Tensor) -> None:
        c = self.config
        if c.volume_center is not None:
            centre = torch.tensor([float(x) for x in c.volume_center], dtype=torch.float64)
        elif int(ok.sum()) >= 10:
            pts = self.backproject(depth.double(), K)[0][ok]
            centre = 0.5 * (torch.quantile(pts, 0.02, dim=0) + torch.quantile(pts, 0.98, dim=0))
        else:
            centre = torch.tensor([0.0, 0.0, 0.5 * (c.min_depth + min(c.max_depth, c.volume_size))])
        T = torch.eye(4, dtype=torch.float64)
        T[:3, 3] = centre
        self.T_world_volume = T.to(self.device)

    def _model_size(self, H: int, W: int) -> tuple[int, int]:
        s = self.config.raycast_scale
        return max(1, int(round(H * s))), max(1, int(round(W * s)))

    # ------------------------------------------------------------------------------------------ API
    @torch.no_grad()
    def integrate(
        self,
        depth: torch.Tensor,
        K: torch.Tensor,
        T_world_camera: torch.Tensor,
        exclude: torch.Tensor | None = None,
        rgb: torch.Tensor | None = None,
    ) -> None:
        r"""Fuse a frame's background into the volume at a given pose; it becomes the next frame's reference.

        (With ``auto_integrate`` — the default — :meth:`track` already does this for every frame it tracked.)

        Args:
            depth: :math:`(H, W)` float depth in metres (0 / NaN / inf = none).
            K: :math:`(3, 3)` intrinsics.
            T_world_camera: :math:`(4, 4)` pose of the camera (world = the first camera).
            exclude: :math:`(H, W)` bool, pixels of objects and people (dilated by the config's
                ``exclude_dilation_px``); they are not fused.
            rgb: :math:`(H, W, 3)` colour image, the photometric reference of the next frame.
        """
        depth, K, ok, gray = self._prepare(depth, K, exclude, rgb)
        T = torch.as_tensor(T_world_camera, dtype=torch.float64, device=self.device)
        check_shape(T, ["4", "4"], "T_world_camera")
        check_transform(T, "T_world_camera")
        if self.T_world_volume is None:
            self._init_volume(depth, K, ok)
        self._integrate(depth, K, T, ok, self._gray_pyramid(gray))

    def _gray_pyramid(self, gray: torch.Tensor | None) -> list | None:
        """Per level, the blurred intensity with its gradients :math:`(3, H_l, W_l)`; ``None`` without colour."""
        c = self.config
        if gray is None or c.photometric_weight <= 0:
            return None
        return [with_gradients(g) for g in image_pyramid(gray, c.pyramid_levels, c.photometric_blur)]

    def _integrate(self, depth, K, T, ok, gray_pyr) -> None:
        c = self.config
        T_vol_cam = (self.T_volume_world @ T).to(self.dtype)
        self.volume.integrate(depth, K.to(self.dtype), T_vol_cam, mask=ok, max_weight=c.max_weight)
        H, W = depth.shape
        Hm, Wm = self._model_size(H, W)
        hint = depth if (Hm, Wm) == (H, W) else F.interpolate(depth[None, None], size=(Hm, Wm), mode="nearest")[0, 0]
        self._ref = _Reference(T.clone(), hint)
        if gray_pyr is not None:
            kf = self._kf
            if kf is None or kf.vertices is None or self._far_from(kf.pose, T):
                self._kf = _Keyframe(self._ref.pose, gray_pyr)

    def _far_from(self, T_a: torch.Tensor, T_b: torch.Tensor) -> bool:
        c = self.config
        dT = torch.linalg.inv(T_a) @ T_b
        return bool(
            float(dT[:3, 3].norm()) >= c.keyframe_translation
            or math.degrees(float(so3_log(dT[:3, :3]).norm())) >= c.keyframe_rotation_deg
        )

    @torch.no_grad()
    def track(
        self,
        depth: torch.Tensor,
        K: torch.Tensor,
        rgb: torch.Tensor | None = None,
        exclude: torch.Tensor | None = None,
    ) -> torch.Tensor:
        r"""Estimate the pose of a new frame against the background model (and fuse it, see ``auto_integrate``).

        Args:
            depth: :math:`(H, W)` float32 depth in metres; 0, NaN and inf pixels are ignored.
            K: :math:`(3, 3)` intrinsics.
            rgb: :math:`(H, W, 3)` colour image (uint8, or float in [0, 1]); with it (and with it for the
                previous frame) a photometric term joins the ICP (``photometric_weight``). ``None``: depth only.
            exclude: :math:`(H, W)` bool, True on objects and people (the union of the instance masks); these
                pixels are used neither for tracking nor for the background model.

        Returns:
            :math:`(4, 4)` float64 ``T_world_camera``; the identity for the first frame. Never NaN: a lost
            frame returns the prediction (see :attr:`last_info`).

        Raises:
            ShapeError, TypeError, ValueError: malformed ``depth``, ``K``, ``rgb`` or ``exclude`` (named).
        """
        t_start = time.perf_counter()
        c = self.config
        depth, K, ok, gray = self._prepare(depth, K, exclude, rgb)
        gray = self._gray_pyramid(gray)
        frame = len(self.poses)
        info = TrackingInfo(frame=frame)
        info.n_valid = int(ok.sum())
        if frame == 0:
            T = torch.eye(4, dtype=torch.float64, device=self.device)
            if self.T_world_volume is None:
                self._init_volume(depth, K, ok)
            info.status = "first_frame"
            self._finish(T, depth, K, ok, gray, info, t_start)
            return T.clone()

        T_pred = self.predict()
        cv = c.motion_model == "constant_velocity" and len(self.poses) >= 2
        fallback = "constant_velocity" if cv else "previous_pose"

        # the model seen from the last fused frame (normally the previous frame)
        t0 = time.perf_counter()
        ref = self._ref
        H, W = depth.shape
        Hm, Wm = self._model_size(H, W)
        Km = scale_intrinsics(K, Wm / W, Hm / H)
        model = None
        if ref is not None:
            model = raycast_tsdf(
                self.volume,
                Km,
                self.T_volume_world @ ref.pose,
                Hm,
                Wm,
                hint_depth=ref.hint,
                fallback=c.raycast_fallback,
            )
            kf = self._kf
            if kf is not None and kf.vertices is None and kf.pose is ref.pose:
                kf.vertices = self.backproject(model.depth, Km.to(self.dtype))[0]
                kf.valid = model.valid
        info.timing_ms["raycast"] = 1e3 * (time.perf_counter() - t0)

        t0 = time.perf_counter()
        if info.n_valid < c.min_inliers:
            info.status = "few_valid_pixels"
        elif model is None or int(model.valid.sum()) < c.min_inliers:
            info.status = "no_model"
        else:
            T_rel0 = torch.linalg.inv(ref.pose) @ T_pred
            photo = None
            kf = self._kf
            if gray is not None and kf is not None and kf.vertices is not None:
                # keyframe vertices in the frame of the reference camera, where the ICP estimates T_rel
                T_ref_kf = (torch.linalg.inv(ref.pose) @ kf.pose).to(self.dtype)
                verts = kf.vertices @ T_ref_kf[:3, :3].T + T_ref_kf[:3, 3]
                photo = (kf.gray, gray, verts, kf.valid)
            T_rel, status = self._icp(depth, K, ok, model, Km, T_rel0, info, photo)
            info.status = status
            if status == "ok":
                dT = torch.linalg.inv(T_pred) @ (ref.pose @ T_rel)
                dt = float(dT[:3, 3].norm())
                dr = math.degrees(float(so3_log(dT[:3, :3]).norm()))
                if not (dt <= c.max_translation and dr <= c.max_rotation_deg):
                    info.status = "large_motion"
        info.timing_ms["icp"] = 1e3 * (time.perf_counter() - t0)

        if info.status == "ok":
            T = orthonormalise(ref.pose @ T_rel)
        else:
            info.lost = True
            info.fallback = fallback
            T = T_pred
        self._finish(T, depth, K, ok, gray, info, t_start)
        return T.clone()

    def _finish(self, T, depth, K, ok, gray, info: TrackingInfo, t_start: float) -> None:
        self.poses.append(T.clone())
        t0 = time.perf_counter()
        if self.config.auto_integrate and not info.lost:
            self._integrate(depth, K, T, ok, gray)
            info.integrated = True
        info.timing_ms["integrate"] = 1e3 * (time.perf_counter() - t0)
        info.timing_ms["total"] = 1e3 * (time.perf_counter() - t_start)
        self.last_info = info

    # ------------------------------------------------------------------------------------------ ICP
    def _icp(self, depth, K, ok, model, Km, T_rel0, info: TrackingInfo, photo=None) -> tuple[torch.Tensor, str]:
        """Coarse-to-fine ICP (+ photometric) for :math:`T_{ref}^{-1} T_k`; returns ``(T_rel, status)``."""
        c = self.config
        dt = self.dtype
        Hm, Wm = model.depth.shape
        H, W = depth.shape
        # model vertex, normal and validity per pixel, packed for one gather: (Hm * Wm + 1, 7); the extra last
        # row (all zero: invalid) is the target of points that project outside the view
        m_pts = self.backproject(model.depth, Km.to(dt))[0]
        m_nrm = model.normals.to(dt)
        ones = torch.ones_like(m_pts[..., :1])
        packed = torch.where(
            model.valid[..., None], torch.cat([m_pts, m_nrm, ones], -1), torch.zeros(7, dtype=dt, device=m_pts.device)
        )
        packed = torch.cat([packed.reshape(-1, 7), torch.zeros(1, 7, dtype=dt, device=packed.device)])
        proj = (float(Km[0, 0]), float(Km[1, 1]), float(Km[0, 2]), float(Km[1, 2]), Hm, Wm, Hm * Wm)
        cos_gate = math.cos(math.radians(c.max_normal_angle_deg))
        pyr = depth_pyramid(depth, ok, c.pyramid_levels)
        T = T_rel0.clone()
        status = "ok"
        info.iterations = []
        for level in reversed(range(c.pyramid_levels)):
            li = c.pyramid_levels - 1 - level  # index into the coarsest-first config lists
            d_l, ok_l = pyr[level]
            K_l = (scale_intrinsics(K, 0.5**level) if level else K).to(dt)
            d_s, s_ok = box_smooth_depth(d_l, ok_l, c.min_normal_depth_pixels)
            nrm, n_ok = self.normals(torch.where(s_ok, d_s, torch.zeros_like(d_s)), K_l)
            sel = (ok_l & n_ok).reshape(-1)
            p = self.backproject(d_l, K_l)[0].reshape(-1, 3)[sel]
            n_d = nrm.reshape(-1, 3)[sel]
            z = p[:, 2]
            sig2 = (c.sigma_a + c.sigma_b * (z - c.sigma_z0) ** 2) ** 2 + c.sigma_model**2
            inv_sigma = sig2.rsqrt()
            gate2 = c.max_distance[li] ** 2
            ph = self._photo_level(photo, level, K_l, H, W, d_l, ok_l, c.max_distance[li])
            it_done = 0
            for _ in range(c.iterations[li]):
                q, m, nm, hit = _associate(p, T, packed, proj)
                diff = q - m
                r = (diff * nm).sum(-1)
                R = T[:3, :3].to(dt)
                inl = hit & ((diff * diff).sum(-1) < gate2) & ((nm * (n_d @ R.T)).sum(-1) > cos_gate)
                n_inl = int(inl.sum())
                if n_inl < 6:
                    break  # too little at this level: go on with the next (the finest level decides)
                w = torch.where(inl, self._robust.weight(r * inv_sigma) / sig2, torch.zeros_like(r))
                # [J | r] with J = [n, q x n]; one (7 x 7) product gives H = J^T W J and g = J^T W r
                A = torch.cat([nm, torch.linalg.cross(q, nm, dim=-1), r[:, None]], -1)
                M = ((A * w[:, None]).T @ A).double()
                if ph is not None:
                    M = M + self._photo_system(T, ph)
                Hs, g = M[:6, :6], M[:6, 6]
                Hs = Hs + torch.eye(6, dtype=torch.float64, device=Hs.device) * (
                    1e-9 * float(Hs.diagonal().max()) + 1e-30
                )
                try:
                    delta = -torch.linalg.solve(Hs, g)
                except RuntimeError:
                    status = "solve_failed"
                    break
                if not bool(torch.isfinite(delta).all()):
                    status = "solve_failed"
                    break
                T = se3_exp(delta) @ T
                it_done += 1
                if float(delta.abs().max()) < c.step_tol:
                    break
            info.iterations.append(it_done)
            if status != "ok":
                return T, status

        # inliers and residuals of the final estimate at the finest level
        d0, ok0 = pyr[0]
        p = self.backproject(d0, K.to(dt))[0].reshape(-1, 3)[ok0.reshape(-1)]
        q, m, nm, hit = _associate(p, T, packed, proj)
        diff = q - m
        r = (diff * nm).sum(-1)
        inl = hit & ((diff * diff).sum(-1) < c.max_distance[-1] ** 2)
        n_inl = int(inl.sum())
        info.n_inliers = n_inl
        info.inlier_fraction = n_inl / max(1, int(ok0.sum()))
        r2 = torch.where(inl, r, torch.zeros_like(r)).double().pow(2).sum()
        info.residual_rms = float((r2 / max(n_inl, 1)).sqrt())
        if n_inl < c.min_inliers or info.inlier_fraction < c.min_inlier_fraction:
            status = "low_inliers"
        return T, status

    def _photo_level(self, photo, level, K_l, H, W, d_l, ok_l, gate):
        """The reference pixels of the photometric term at one level, or ``None``.

        Keyframe pixels at a stride of :math:`2^l` (in full-resolution pixels) with a valid model vertex and
        an intensity gradient above ``photometric_min_gradient``: their vertices (in the reference camera's
        frame), intensities, and the current level's image (with gradients), depth and mask.
        """
        if photo is None:
            return None
        c = self.config
        ref_pyr, cur_pyr, m_pts, m_valid = photo
        Hm, Wm = m_valid.shape
        sx, sy = W / Wm, H / Hm  # full-resolution pixels per model pixel
        stride = max(1, int(round((2**level) / sx)))
        uv = pixel_grid(Hm, Wm, m_pts.device, torch.long)[::stride, ::stride]
        um, vm = uv[m_valid[::stride, ::stride]].unbind(-1)
        # model pixel centre -> full resolution -> level l pixel coordinates
        s = 0.5**level
        u_l = ((um.to(K_l.dtype) + 0.5) * sx) * s - 0.5
        v_l = ((vm.to(K_l.dtype) + 0.5) * sy) * s - 0.5
        ref = sample_bilinear(ref_pyr[level], u_l, v_l)  # (N, 3): intensity, gradient u, gradient v
        strong = (ref[:, 1:] * ref[:, 1:]).sum(-1) > c.photometric_min_gradient**2
        if int(strong.sum()) < 6:
            return None
        pts = m_pts[vm[strong], um[strong]]
        return (pts, ref[strong, 0], cur_pyr[level], K_l, d_l, ok_l, gate)

    def _photo_system(self, T: torch.Tensor, ph) -> torch.Tensor:
        r"""The photometric part of the normal equations, :math:`(7, 7)` ``[[H, g], [g^T, r^T W r]]``.

        A reference vertex :math:`m` lands at :math:`p = T^{-1} m` in the current camera; the residual is
        :math:`I_k(\pi(p)) - I_{ref}(m)`. With the left update :math:`T \leftarrow \exp(\delta) T`,
        :math:`\partial p / \partial \delta = R^\top [-I \mid [m]_\times]`, so with
        :math:`b = R\,J_\pi^\top \nabla I_k`: :math:`J = [-b^\top, (b \times m)^\top]`.
        """
        c = self.config
        pts, i_ref, cur, K_l, d_l, ok_l, gate = ph
        dt = pts.dtype
        R = T[:3, :3].to(dt)
        t = T[:3, 3].to(dt)
        p = (pts - t) @ R  # R^T (m - t)
        z = p[:, 2].clamp_min(1e-6)
        fx, fy, cx, cy = float(K_l[0, 0]), float(K_l[1, 1]), float(K_l[0, 2]), float(K_l[1, 2])
        u = p[:, 0] / z * fx + cx
        v = p[:, 1] / z * fy + cy
        Hl, Wl = d_l.shape
        inside = (p[:, 2] > 1e-6) & (u >= 0) & (u <= Wl - 1) & (v >= 0) & (v <= Hl - 1)
        # visible in the current frame: the nearest current pixel is usable background at the predicted depth
        ui = u.round().clamp(0, Wl - 1).long()
        vi = v.round().clamp(0, Hl - 1).long()
        d_cur = d_l[vi, ui]
        vis = inside & ok_l[vi, ui] & ((d_cur - p[:, 2]).abs() < gate)
        s = sample_bilinear(cur, u.clamp(0, Wl - 1), v.clamp(0, Hl - 1))  # (N, 3)
        r = s[:, 0] - i_ref
        gx, gy = s[:, 1], s[:, 2]
        zi = 1.0 / z
        a = torch.stack([gx * fx * zi, gy * fy * zi, -(gx * fx * p[:, 0] + gy * fy * p[:, 1]) * zi * zi], -1)
        b = a @ R.T
        A = torch.cat([-b, torch.linalg.cross(b, pts, dim=-1), r[:, None]], -1)
        sigma = c.photometric_sigma
        w = torch.where(vis, self._robust.weight(r / sigma) * (c.photometric_weight / sigma**2), torch.zeros_like(r))
        return ((A * w[:, None]).T @ A).double()


def _associate(p: torch.Tensor, T: torch.Tensor, packed: torch.Tensor, proj: tuple):
    """Projective data association: ``(q, m, n, hit)`` for points ``p`` :math:`(N, 3)` moved by ``T``.

    ``q = T p`` in the model camera's frame, ``m`` / ``n`` the model vertex and normal at the nearest pixel
    of its projection (zeros and ``hit = False`` outside the view, behind the camera, or on an invalid pixel).
    """
    fx, fy, cx, cy, Hm, Wm, n_model = proj
    R = T[:3, :3].to(p.dtype)
    t = T[:3, 3].to(p.dtype)
    q = torch.addmm(t, p, R.T)
    zi = 1.0 / q[:, 2].clamp_min(1e-6)
    u = torch.round(q[:, 0] * zi * fx + cx)
    v = torch.round(q[:, 1] * zi * fy + cy)
    inside = (q[:, 2] > 1e-6) & (u >= 0) & (u <= Wm - 1) & (v >= 0) & (v <= Hm - 1)
    idx = torch.where(inside, v * Wm + u, torch.full_like(u, n_model)).long()
    mn = packed.index_select(0, idx)
    return q, mn[:, :3], mn[:, 3:6], mn[:, 6] > 0
