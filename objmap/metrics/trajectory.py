r"""Trajectory metrics: ATE and RPE (Sturm et al., IROS 2012) and the paper's object tracking metrics.

Every function takes an estimated and a ground-truth trajectory of the same length ``N``, as :math:`(N, 4, 4)`
arrays or tensors of rigid transforms (``T_world_camera`` or ``T_world_object``, frame ``i`` of one against
frame ``i`` of the other), or as a list whose entries are :math:`(4, 4)` arrays or ``None``. A frame that the
estimate (or the ground truth) lacks is a ``None`` entry or a row holding a NaN: it is skipped, and the result
counts it (``n_missing``). Everything is computed in float64 NumPy; distances are in the trajectories' units
(metres), angles in degrees.

Definitions (:math:`Q_i` ground truth, :math:`P_i` estimate, both :math:`(4, 4)`):

* **ATE** (:func:`ate`): :math:`\lVert \mathrm{trans}(Q_i) - \mathrm{trans}(S P_i) \rVert` per frame, with the
  alignment :math:`S` chosen by ``align``: ``"none"`` (identity), ``"first"`` (:math:`S = Q_0 P_0^{-1}`, the
  estimate's first valid pose moved onto the ground truth's; evo's ``align_origin``), ``"se3"`` (the rigid
  least-squares fit of the positions, Horn / Umeyama: Sturm's ATE and evo's ``--align``) or ``"sim3"`` (the
  same with scale, evo's ``--align --correct_scale``). Reported as ``rmse``, ``mean``, ``median``, ``std``,
  ``max``, ``min``.
* **RPE** (:func:`rpe`): :math:`E_i = (Q_i^{-1} Q_{i+\Delta})^{-1} (P_i^{-1} P_{i+\Delta})` for every pair of
  frames ``(i, i + delta)`` (indices of the full sequence) where both frames are present in both
  trajectories (every ``i``, as in Sturm et al., not only multiples of ``delta``); ``trans_*`` are statistics
  of :math:`\lVert \mathrm{trans}(E_i) \rVert` and ``rot_*_deg`` of the rotation angle of :math:`E_i` (evo's
  ``RPE`` with ``delta_unit=frames, all_pairs=True``, ``translation_part`` and ``rotation_angle_deg``; for
  ``delta = 1`` the same as evo's default ``all_pairs=False``).
* **Object metrics** (:func:`object_metrics`, the paper's Sec. IV-B "Metrics"): "we align the first frame of
  the estimated object pose to the ground-truth canonical space". An object's estimated canonical frame is
  its own (from :math:`F_n` + Umeyama), so the estimate is re-expressed in the ground truth's canonical frame
  by the one transform :math:`C = P_0^{-1} Q_0` that maps its first pose onto the ground truth's:
  :math:`P'_i = P_i C` (``first_align="canonical"``, the default; ``"world"`` instead uses
  :math:`P'_i = Q_0 P_0^{-1} P_i`, a change of the world frame). Then

  - ``ATE``: Sturm's ATE (RMSE, metres) of :math:`P'` — with the rigid least-squares alignment that Sturm's
    definition (and TUM's ``evaluate_ate.py``) includes (``ate_align="se3"``, default; ``"none"`` to skip it);
  - ``RPE_t`` [m], ``RPE_R`` [deg]: RMSE of the RPE of :math:`P'` with ``delta`` frames, as defined above;
  - ``R_err`` [deg]: the mean over frames of the angle of :math:`R(Q_i)^\top R(P'_i)`;
  - ``t_err`` [m]: the mean over frames of :math:`\lVert \mathrm{trans}(P'_i) - \mathrm{trans}(Q_i) \rVert`.

  (With the SE(3) fit in ATE, ATE <= the RMSE of the frame errors, which matches the paper's tables where
  every ATE is below its t_err.)
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from objmap.geometry.umeyama import umeyama

__all__ = ["ate", "rpe", "object_metrics", "align_first", "rotation_angle_deg", "as_trajectory"]

_ALIGN = ("none", "first", "se3", "sim3")


def as_trajectory(poses, name: str = "poses") -> tuple[np.ndarray, np.ndarray]:
    """``(poses (N, 4, 4) float64 with NaN rows for missing frames, present (N,) bool)`` from any accepted input.

    Args:
        poses: :math:`(N, 4, 4)` array or tensor (NaN anywhere in a row = missing frame), or a sequence of
            :math:`(4, 4)` arrays / tensors / ``None``.
        name: the argument's name for error messages.

    Raises:
        ValueError: wrong shape, a present pose with an infinity, or a last row other than ``[0, 0, 0, 1]``.
    """
    if isinstance(poses, torch.Tensor):
        arr = poses.detach().cpu().to(torch.float64).numpy()
    elif isinstance(poses, np.ndarray):
        arr = poses.astype(np.float64)
    elif isinstance(poses, Sequence):
        rows = []
        for i, p in enumerate(poses):
            if p is None:
                rows.append(np.full((4, 4), np.nan))
                continue
            p = p.detach().cpu().numpy() if isinstance(p, torch.Tensor) else np.asarray(p, dtype=np.float64)
            if p.shape != (4, 4):
                raise ValueError(f"{name}[{i}]: expected a (4, 4) transform or None, got shape {list(p.shape)}")
            rows.append(p.astype(np.float64))
        arr = np.stack(rows) if rows else np.zeros((0, 4, 4))
    else:
        raise TypeError(f"{name}: expected an (N, 4, 4) array/tensor or a list of (4, 4) / None, got {type(poses)}")
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        raise ValueError(f"{name}: expected shape (N, 4, 4), got {list(arr.shape)}")
    present = ~np.isnan(arr).any(axis=(1, 2))
    good = arr[present]
    if not np.isfinite(good).all():
        raise ValueError(f"{name}: a present pose holds an infinity (mark a missing frame with NaN or None)")
    if len(good) and np.abs(good[:, 3] - np.array([0.0, 0.0, 0.0, 1.0])).max() > 1e-6:
        raise ValueError(f"{name}: expected homogeneous transforms with last row [0, 0, 0, 1]")
    return arr, present


def _pair(est, gt) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    P, p_ok = as_trajectory(est, "est")
    Q, q_ok = as_trajectory(gt, "gt")
    if len(P) != len(Q):
        raise ValueError(f"est, gt: expected trajectories of the same length, got {len(P)} and {len(Q)}")
    both = p_ok & q_ok
    counts = {"n_frames": int(len(P)), "n_missing": int((~p_ok).sum()), "n_missing_gt": int((~q_ok).sum())}
    return P, Q, both, counts


def _inv(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms :math:`(*, 4, 4)`."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    r"""Rotation angles in degrees of rotation matrices :math:`(*, 3, 3)`, accurate near 0 and near 180.

    :math:`\theta = \operatorname{atan2}(\lVert \operatorname{vee}(R - R^\top) \rVert / 2, (\operatorname{tr} R
    - 1) / 2)`.
    """
    R = np.asarray(R, dtype=np.float64)
    s = 0.5 * np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    return np.degrees(np.arctan2(np.linalg.norm(s, axis=-1), c))


def _stats(e: np.ndarray, prefix: str = "", suffix: str = "") -> dict:
    keys = ("rmse", "mean", "median", "std", "max", "min")
    if len(e) == 0:
        return {f"{prefix}{k}{suffix}": float("nan") for k in keys}
    vals = (np.sqrt(np.mean(e**2)), np.mean(e), np.median(e), np.std(e), np.max(e), np.min(e))
    return {f"{prefix}{k}{suffix}": float(v) for k, v in zip(keys, vals)}


def _alignment(P: np.ndarray, Q: np.ndarray, align: str) -> np.ndarray:
    """The :math:`(4, 4)` transform ``S`` (Sim(3) for ``"sim3"``) applied on the left of the valid poses."""
    if align == "none":
        return np.eye(4)
    if align == "first":
        return Q[0] @ _inv(P[0])
    src = torch.as_tensor(P[:, :3, 3])
    dst = torch.as_tensor(Q[:, :3, 3])
    s, R, t = umeyama(src, dst, allow_degenerate=True)
    S = np.eye(4)
    scale = float(s) if align == "sim3" else 1.0
    S[:3, :3] = scale * R.numpy()
    S[:3, 3] = t.numpy() if align == "sim3" else (dst.mean(0) - R @ src.mean(0)).numpy()
    return S


def ate(est, gt, align: str = "none") -> dict:
    r"""Absolute trajectory error of the positions (see the module docstring for the definitions).

    Args:
        est: the estimated trajectory, :math:`(N, 4, 4)` (NaN rows / ``None`` = missing frames).
        gt: the ground truth, :math:`(N, 4, 4)`.
        align: ``"none"``, ``"first"``, ``"se3"`` or ``"sim3"``.

    Returns:
        ``rmse``, ``mean``, ``median``, ``std``, ``max``, ``min`` (NaN when no frame is present in both),
        ``n`` (frames compared), ``n_frames``, ``n_missing`` (frames the estimate lacks), ``n_missing_gt``,
        ``scale`` (the fitted scale, 1 unless ``sim3``) and ``alignment`` (the :math:`(4, 4)` ``S`` as a list).
    """
    if align not in _ALIGN:
        raise ValueError(f"align: expected one of {_ALIGN}, got {align!r}")
    P, Q, both, counts = _pair(est, gt)
    P, Q = P[both], Q[both]
    S = _alignment(P, Q, align) if len(P) else np.eye(4)
    pos = P[:, :3, 3] @ S[:3, :3].T + S[:3, 3]
    err = np.linalg.norm(pos - Q[:, :3, 3], axis=-1)
    out = _stats(err)
    out.update(counts, n=int(len(err)), scale=float(np.cbrt(np.linalg.det(S[:3, :3]))), alignment=S.tolist())
    return out


def rpe(est, gt, delta: int = 1) -> dict:
    r"""Relative pose error over ``delta`` frames (see the module docstring for the definitions).

    Args:
        est: the estimated trajectory, :math:`(N, 4, 4)` (NaN rows / ``None`` = missing frames).
        gt: the ground truth, :math:`(N, 4, 4)`.
        delta: the frame gap, a positive int.

    Returns:
        ``trans_rmse``, ``trans_mean``, ``trans_median``, ``trans_std``, ``trans_max``, ``trans_min`` (metres),
        ``rot_rmse_deg``, ``rot_mean_deg``, ... (degrees), ``n_pairs``, ``n_frames``, ``n_missing``,
        ``n_missing_gt``. NaN statistics when no pair is present.
    """
    if not (isinstance(delta, (int, np.integer)) and delta >= 1):
        raise ValueError(f"delta: expected a positive int number of frames, got {delta!r}")
    P, Q, both, counts = _pair(est, gt)
    i = np.nonzero(both[:-delta] & both[delta:])[0] if len(P) > delta else np.zeros(0, dtype=np.int64)
    j = i + delta
    dQ = _inv(Q[i]) @ Q[j]
    dP = _inv(P[i]) @ P[j]
    E = _inv(dQ) @ dP
    out = _stats(np.linalg.norm(E[:, :3, 3], axis=-1), "trans_")
    out.update(_stats(rotation_angle_deg(E[:, :3, :3]), "rot_", "_deg"))
    out.update(counts, n_pairs=int(len(i)))
    return out


def align_first(est, gt, first_align: str = "canonical") -> np.ndarray:
    r"""The estimate with its first pose (present in both) moved onto the ground truth's.

    Args:
        est, gt: :math:`(N, 4, 4)` trajectories as for :func:`ate`.
        first_align: ``"canonical"``: :math:`P_i C` with :math:`C = P_0^{-1} Q_0` (a change of the object's
            canonical frame); ``"world"``: :math:`Q_0 P_0^{-1} P_i` (a change of the world frame).

    Returns:
        :math:`(N, 4, 4)` float64, NaN rows where ``est`` is missing; the input unchanged when no frame is
        present in both.
    """
    if first_align not in ("canonical", "world"):
        raise ValueError(f"first_align: expected 'canonical' or 'world', got {first_align!r}")
    P, Q, both, _ = _pair(est, gt)
    idx = np.nonzero(both)[0]
    if len(idx) == 0:
        return P
    k = idx[0]
    if first_align == "canonical":
        return P @ (_inv(P[k]) @ Q[k])
    return (Q[k] @ _inv(P[k])) @ P


def object_metrics(est, gt, delta: int = 1, first_align: str = "canonical", ate_align: str = "se3") -> dict:
    r"""The paper's object tracking metrics ATE, RPE_t, RPE_R, R_err, t_err (module docstring).

    Args:
        est: estimated ``T_world_object`` per frame, :math:`(N, 4, 4)`; NaN rows / ``None`` where the object was
            not tracked (skipped and counted).
        gt: ground-truth ``T_world_object``, :math:`(N, 4, 4)`.
        delta: frame gap of the RPE.
        first_align: ``"canonical"`` (default) or ``"world"``, see :func:`align_first`.
        ate_align: the alignment inside ATE, ``"se3"`` (Sturm's definition, default) or any of :func:`ate`'s.

    Returns:
        ``ATE`` [m], ``RPE_t`` [m], ``RPE_R`` [deg], ``R_err`` [deg], ``t_err`` [m], ``n`` (frames compared),
        ``n_pairs``, ``n_frames``, ``n_missing``, ``n_missing_gt``; NaN metrics when nothing is comparable.
    """
    aligned = align_first(est, gt, first_align)
    P, Q, both, counts = _pair(aligned, gt)
    a = ate(aligned, gt, align=ate_align)
    r = rpe(aligned, gt, delta=delta)
    Pv, Qv = P[both], Q[both]
    R_err = rotation_angle_deg(np.swapaxes(Qv[:, :3, :3], -1, -2) @ Pv[:, :3, :3])
    t_err = np.linalg.norm(Pv[:, :3, 3] - Qv[:, :3, 3], axis=-1)
    nan = float("nan")
    return {
        "ATE": a["rmse"],
        "RPE_t": r["trans_rmse"],
        "RPE_R": r["rot_rmse_deg"],
        "R_err": float(R_err.mean()) if len(R_err) else nan,
        "t_err": float(t_err.mean()) if len(t_err) else nan,
        "n": int(both.sum()),
        "n_pairs": r["n_pairs"],
        **counts,
    }
