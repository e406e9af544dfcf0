r"""SO(3), SE(3) and Sim(3) on plain tensors.

Conventions (used everywhere in objmap):

- A transform ``T_a_b`` is a :math:`(*, 4, 4)` tensor mapping points in frame ``b`` into frame ``a``:
  :math:`p_a = T_{ab} p_b`. A Sim(3) element has :math:`sR` in its top-left block, so
  :math:`p_a = s R p_b + t`.
- Tangent vectors put translation first: SE(3) :math:`\xi = [v, \omega] \in \mathbb{R}^6`,
  Sim(3) :math:`\xi = [v, \omega, \sigma] \in \mathbb{R}^7` with scale :math:`e^\sigma`.
- Updates on the manifold are left-multiplied: :math:`T \leftarrow \exp(\delta) T`.

Every function is batched over leading dimensions, keeps values *and gradients* finite at exactly zero
rotation (Taylor branches selected with ``torch.where`` on safe arguments), and has no data-dependent
Python control flow, so it can be used under ``torch.func.vmap`` / ``jacrev``.
"""

from __future__ import annotations

import torch

from objmap.geometry.checks import check_shape

__all__ = [
    "skew",
    "vee",
    "so3_exp",
    "so3_log",
    "se3_exp",
    "se3_log",
    "sim3_exp",
    "sim3_log",
    "compose",
    "invert_transform",
    "transform_points",
    "make_transform",
    "orthonormalise",
    "split_transform",
]

_SMALL = 1e-4  # squared-angle threshold below which Taylor series are used (error ~ theta^6)


def skew(v: torch.Tensor) -> torch.Tensor:
    r"""Skew-symmetric matrix :math:`[v]_\times` of ``v`` :math:`(*, 3)`, shape :math:`(*, 3, 3)`."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(v.shape[:-1] + (3, 3))


def vee(m: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`skew` for :math:`(*, 3, 3)` (uses the antisymmetric part)."""
    return 0.5 * torch.stack(
        [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], dim=-1
    )


def _coeffs(theta_sq: torch.Tensor):
    """sin(t)/t, (1-cos t)/t^2, (t-sin t)/t^3 with Taylor branches near zero."""
    small = theta_sq < _SMALL
    ts = torch.where(small, torch.ones_like(theta_sq), theta_sq)
    t = ts.sqrt()
    a = torch.where(small, 1 - theta_sq / 6 + theta_sq**2 / 120, torch.sin(t) / t)
    b = torch.where(small, 0.5 - theta_sq / 24 + theta_sq**2 / 720, (1 - torch.cos(t)) / ts)
    c = torch.where(small, 1.0 / 6 - theta_sq / 120 + theta_sq**2 / 5040, (t - torch.sin(t)) / (ts * t))
    return a, b, c


def so3_exp(omega: torch.Tensor) -> torch.Tensor:
    r"""Rotation matrix :math:`(*, 3, 3)` of the axis-angle vector ``omega`` :math:`(*, 3)` (Rodrigues)."""
    check_shape(omega, ["*", "3"], "omega")
    theta_sq = (omega * omega).sum(-1)[..., None, None]
    a, b, _ = _coeffs(theta_sq)
    K = skew(omega)
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device)
    return eye + a * K + b * (K @ K)


def _safe_sqrt(x: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    return torch.sqrt(torch.clamp(x, min=eps))


def _matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """Unit quaternion ``(w, x, y, z)`` with ``w >= 0`` of a rotation matrix (Shepperd's method)."""
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    # Four candidates, each well conditioned where it is chosen.
    s0 = 2 * _safe_sqrt(1 + tr)
    q0 = torch.stack([0.25 * s0, (m21 - m12) / s0, (m02 - m20) / s0, (m10 - m01) / s0], -1)
    s1 = 2 * _safe_sqrt(1 + m00 - m11 - m22)
    q1 = torch.stack([(m21 - m12) / s1, 0.25 * s1, (m01 + m10) / s1, (m02 + m20) / s1], -1)
    s2 = 2 * _safe_sqrt(1 + m11 - m00 - m22)
    q2 = torch.stack([(m02 - m20) / s2, (m01 + m10) / s2, 0.25 * s2, (m12 + m21) / s2], -1)
    s3 = 2 * _safe_sqrt(1 + m22 - m00 - m11)
    q3 = torch.stack([(m10 - m01) / s3, (m02 + m20) / s3, (m12 + m21) / s3, 0.25 * s3], -1)
    diag = torch.stack([tr, m00, m11, m22], -1)
    idx = diag.argmax(-1, keepdim=True)[..., None].expand(diag.shape[:-1] + (1, 4))
    q = torch.gather(torch.stack([q0, q1, q2, q3], -2), -2, idx).squeeze(-2)
    q = q * torch.where(q[..., :1] < 0, -1.0, 1.0).to(q.dtype)
    return q / q.norm(dim=-1, keepdim=True)


def so3_log(R: torch.Tensor) -> torch.Tensor:
    r"""Axis-angle vector :math:`(*, 3)` of a rotation matrix :math:`(*, 3, 3)`, angle in :math:`[0, \pi]`.

    Goes through the quaternion, so it is accurate near :math:`0` and near :math:`\pi`.
    """
    check_shape(R, ["*", "3", "3"], "R")
    q = _matrix_to_quaternion(R)
    w, xyz = q[..., :1], q[..., 1:]
    n_sq = (xyz * xyz).sum(-1, keepdim=True)
    small = n_sq < _SMALL
    n = _safe_sqrt(torch.where(small, torch.ones_like(n_sq), n_sq))
    # 2 atan2(n, w) / n, and its series 2/w (1 - n^2 / (3 w^2)) for small n (w ~ 1 there).
    factor = torch.where(small, 2.0 / w * (1 - n_sq / (3 * w * w)), 2 * torch.atan2(n, w) / n)
    return factor * xyz


def se3_exp(xi: torch.Tensor) -> torch.Tensor:
    r"""SE(3) exponential of :math:`\xi = [v, \omega]` :math:`(*, 6)`, a :math:`(*, 4, 4)` transform."""
    check_shape(xi, ["*", "6"], "xi")
    v, omega = xi[..., :3], xi[..., 3:]
    theta_sq = (omega * omega).sum(-1)[..., None, None]
    a, b, c = _coeffs(theta_sq)
    K = skew(omega)
    K2 = K @ K
    eye = torch.eye(3, dtype=xi.dtype, device=xi.device)
    R = eye + a * K + b * K2
    V = eye + b * K + c * K2
    t = (V @ v[..., None])[..., 0]
    return make_transform(R, t)


def se3_log(T: torch.Tensor) -> torch.Tensor:
    r"""SE(3) logarithm :math:`[v, \omega]` :math:`(*, 6)` of a rigid transform :math:`(*, 4, 4)`."""
    check_shape(T, ["*", "4", "4"], "T")
    R, t = split_transform(T)
    omega = so3_log(R)
    theta_sq = (omega * omega).sum(-1)[..., None, None]
    small = theta_sq < _SMALL
    ts = torch.where(small, torch.ones_like(theta_sq), theta_sq)
    th = ts.sqrt()
    # V^-1 = I - K/2 + d K^2 with d = (1 - (t sin t) / (2 (1 - cos t))) / t^2
    d = torch.where(
        small,
        1.0 / 12 + theta_sq / 720 + theta_sq**2 / 30240,
        (1 - th * torch.sin(th) / (2 * (1 - torch.cos(th)))) / ts,
    )
    K = skew(omega)
    eye = torch.eye(3, dtype=T.dtype, device=T.device)
    V_inv = eye - 0.5 * K + d * (K @ K)
    v = (V_inv @ t[..., None])[..., 0]
    return torch.cat([v, omega], -1)


def _sim3_blocks(omega: torch.Tensor, sigma: torch.Tensor):
    """``(exp(A), V)`` for ``A = [omega]x + sigma I`` with ``V = int_0^1 exp(sA) ds``, via one 6x6 matrix_exp."""
    A = skew(omega) + sigma[..., None, None] * torch.eye(3, dtype=omega.dtype, device=omega.device)
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device).expand(A.shape)
    top = torch.cat([A, eye], -1)
    bottom = torch.zeros_like(top)
    E = torch.linalg.matrix_exp(torch.cat([top, bottom], -2))
    return E[..., :3, :3], E[..., :3, 3:]


def sim3_exp(xi: torch.Tensor) -> torch.Tensor:
    r"""Sim(3) exponential of :math:`\xi = [v, \omega, \sigma]` :math:`(*, 7)`.

    Returns the :math:`(*, 4, 4)` transform with top-left block :math:`e^\sigma R(\omega)` and translation
    :math:`V v`, where :math:`V = \int_0^1 e^{s\sigma} R(s\omega) ds`. Computed exactly with one
    matrix exponential, so there is no singular branch at zero rotation or zero log-scale.
    """
    check_shape(xi, ["*", "7"], "xi")
    sR, V = _sim3_blocks(xi[..., 3:6], xi[..., 6])
    return make_transform(sR, (V @ xi[..., :3, None])[..., 0])


def sim3_log(T: torch.Tensor) -> torch.Tensor:
    r"""Sim(3) logarithm :math:`[v, \omega, \sigma]` :math:`(*, 7)` of a similarity transform :math:`(*, 4, 4)`."""
    check_shape(T, ["*", "4", "4"], "T")
    sR, t = split_transform(T)
    s_sq = (sR * sR).sum((-1, -2)) / 3
    sigma = 0.5 * torch.log(s_sq)
    omega = so3_log(sR / s_sq.sqrt()[..., None, None])
    _, V = _sim3_blocks(omega, sigma)
    v = torch.linalg.solve(V, t[..., None])[..., 0]
    return torch.cat([v, omega, sigma[..., None]], -1)


def make_transform(A: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Homogeneous :math:`(*, 4, 4)` from a linear block :math:`(*, 3, 3)` and a translation :math:`(*, 3)`."""
    top = torch.cat([A, t[..., None]], -1)
    bottom = torch.zeros_like(top[..., :1, :])
    bottom = torch.cat([bottom[..., :3], torch.ones_like(bottom[..., 3:])], -1)
    return torch.cat([top, bottom], -2)


def split_transform(T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The linear block :math:`(*, 3, 3)` and translation :math:`(*, 3)` of :math:`(*, 4, 4)`."""
    return T[..., :3, :3], T[..., :3, 3]


def compose(T1: torch.Tensor, T2: torch.Tensor) -> torch.Tensor:
    """``T1 @ T2`` for transforms :math:`(*, 4, 4)` (broadcasting leading dimensions)."""
    return T1 @ T2


def invert_transform(T: torch.Tensor) -> torch.Tensor:
    r"""Inverse of a rigid or Sim(3) transform :math:`(*, 4, 4)` in closed form.

    For :math:`A = sR`, :math:`A^{-1} = A^\top / s^2` with :math:`s^2 = \|A\|_F^2 / 3`.
    """
    A, t = split_transform(T)
    s_sq = (A * A).sum((-1, -2)) / 3
    A_inv = A.transpose(-1, -2) / s_sq[..., None, None]
    return make_transform(A_inv, -(A_inv @ t[..., None])[..., 0])


def transform_points(T: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    r"""Apply :math:`(*, 4, 4)` transforms to points :math:`(*, N, 3)`: :math:`p' = A p + t`."""
    A, t = split_transform(T)
    return points @ A.transpose(-1, -2) + t[..., None, :]


def orthonormalise(T: torch.Tensor) -> torch.Tensor:
    r"""``T`` (4, 4) with its rotation block projected onto SO(3) (the nearest rotation, by SVD), removing the
    round-off drift that products of poses accumulate (a pose chained over hundreds of frames, a rotation from a
    float32 solve). For poses outside autograd: the SVD's gradient is undefined at a rotation (equal singular
    values)."""
    U, _, Vh = torch.linalg.svd(T[:3, :3])
    if float(torch.det(U @ Vh)) < 0:
        U = U.clone()
        U[:, -1] = -U[:, -1]
    out = T.clone()
    out[:3, :3] = U @ Vh
    return out
