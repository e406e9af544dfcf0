r"""The Gauss–Newton model of residual blocks: residuals, Jacobians w.r.t. the increment ``[delta, dz]`` (from
``torch.func``, or a block's analytic ``jacobian_fn``), robust costs and IRLS weights, and the normal equations
(:class:`Linearization`); :func:`retract` applies an increment to the pose. See :mod:`objmap.optim.solver`."""

from __future__ import annotations

from typing import Any, NamedTuple

import torch
from torch.func import jacrev, vmap

from objmap.geometry.checks import ShapeError
from objmap.geometry.lie import se3_exp, sim3_exp
from objmap.optim.problem import ResidualBlock, SolverParams
from objmap.optim.robust import L2, Huber, RobustLoss

__all__ = ["Linearization", "retract"]


class Linearization(NamedTuple):
    """The Gauss–Newton model at the current parameters (from :func:`~objmap.optim.solver.linearize`).

    Attributes:
        cost: :math:`([B])` robust weighted cost.
        hessian: :math:`([B,] P, P)` :math:`H = \\sum_i w_i \\omega_i J_i^\\top J_i`.
        gradient: :math:`([B,] P)` :math:`g = \\sum_i w_i \\omega_i J_i^\\top r_i` (half the cost's gradient).
        residuals: per block, :math:`([B,] M, k)`.
        jacobians: per block, :math:`([B,] M, k, P)` w.r.t. the increment ``[delta, dz]``.
    """

    cost: torch.Tensor
    hessian: torch.Tensor
    gradient: torch.Tensor
    residuals: list[torch.Tensor]
    jacobians: list[torch.Tensor]


def retract(pose: torch.Tensor | None, delta: torch.Tensor, pose_dof: int) -> torch.Tensor | None:
    r"""Left update :math:`\exp(\delta) T` of ``pose`` :math:`(*, 4, 4)`, ``delta``: :math:`(*, \text{dof})`.

    ``pose_dof`` 6 is SE(3) (``[v, omega]``), 7 is Sim(3) (``[v, omega, sigma]``), 0 leaves the pose as is.
    """
    if pose_dof == 6:
        return se3_exp(delta) @ pose
    if pose_dof == 7:
        return sim3_exp(delta) @ pose
    return pose


def _flat(r: torch.Tensor) -> torch.Tensor:
    return r.reshape(-1)


def _in_dim(x: Any) -> int | None:
    return None if x is None else 0


def _block_eval(block: ResidualBlock, pose, latent) -> torch.Tensor:
    """Residuals :math:`(B, M, k)` of one block for batched ``pose`` / ``latent``."""
    fn = block.fn

    def one(T, z, datum):
        return _flat(fn(T, z, datum))

    if block.data is None:
        r = vmap(lambda T, z: one(T, z, None), in_dims=(_in_dim(pose), _in_dim(latent)))(pose, latent)
        return r[:, None]
    inner = vmap(one, in_dims=(None, None, 0))
    return vmap(inner, in_dims=(_in_dim(pose), _in_dim(latent), 0))(pose, latent, block.data)


def _tangent_map(pose, pose_dof: int, dtype, device) -> torch.Tensor:
    """:math:`(B, 16, \\text{pose\\_dof})` derivative of :math:`\\exp(\\delta) T` at :math:`\\delta = 0`."""
    d0 = torch.zeros(pose_dof, dtype=dtype, device=device)
    D = vmap(jacrev(lambda d, T: retract(T, d, pose_dof)), in_dims=(None, 0))(d0, pose)
    return D.reshape(pose.shape[0], 16, pose_dof)


def _block_jac(block: ResidualBlock, pose, latent, pose_dof: int, P: int, mode: str, D, dtype, device):
    """Residuals :math:`(B, M, k)` and Jacobians :math:`(B, M, k, P)` of one block."""
    fn = block.fn
    has_data = block.data is not None
    outer_dims = (_in_dim(pose), _in_dim(latent), 0 if has_data else None)
    if block.jacobian_fn is None and mode == "tangent":

        def g(x, T, z, datum):
            Tn = retract(T, x[:pose_dof], pose_dof)
            zn = None if z is None else z + x[pose_dof:]
            r = _flat(fn(Tn, zn, datum))
            return r, r

        x0 = torch.zeros(P, dtype=dtype, device=device)
        f = jacrev(g, has_aux=True)
        if has_data:
            f = vmap(f, in_dims=(None, None, None, 0))
        J, r = vmap(f, in_dims=(None,) + outer_dims)(x0, pose, latent, block.data)
    elif block.jacobian_fn is None:  # "ambient": dr/dT per residual, chained with D once per problem

        def h(T, z, datum):
            r = _flat(fn(T, z, datum))
            return r, r

        argnums = ((0,) if pose_dof else ()) + ((1,) if latent is not None else ())
        f = jacrev(h, argnums=argnums, has_aux=True)
        if has_data:
            f = vmap(f, in_dims=(None, None, 0))
        Js, r = vmap(f, in_dims=outer_dims)(pose, latent, block.data)
        if not has_data:
            r = r[:, None]
            Js = tuple(j[:, None] for j in Js)
        parts = []
        if pose_dof:
            JT = Js[0].reshape(r.shape + (16,))
            parts.append(torch.einsum("bmkf,bfd->bmkd", JT, D))
        if latent is not None:
            parts.append(Js[-1])
        J = torch.cat(parts, -1) if len(parts) > 1 else parts[0]
        return r, J
    else:
        jfn = block.jacobian_fn

        def h(T, z, datum):
            r = _flat(fn(T, z, datum))
            return r, jfn(T, z, datum).reshape(r.shape[0], -1)

        f = vmap(h, in_dims=(None, None, 0)) if has_data else h
        r, J = vmap(f, in_dims=outer_dims)(pose, latent, block.data)
        if J.shape[-1] == pose_dof and P > pose_dof:
            J = torch.cat([J, J.new_zeros(J.shape[:-1] + (P - pose_dof,))], -1)
        if J.shape[-1] != P:
            raise ShapeError(
                f"ResidualBlock {block.name or block.fn.__name__!r}: jacobian_fn gave {J.shape[-1]} columns, "
                f"expected P = pose_dof + latent size = {P} (or pose_dof = {pose_dof})"
            )
    if not has_data:
        J, r = J[:, None], r[:, None]
    return r, J


def _robust_of(block: ResidualBlock, params: SolverParams) -> RobustLoss:
    if block.robust is not None:
        return block.robust
    return Huber(params.huber_k) if params.huber_k is not None else L2()


def _block_cost_weights(block, r, w, params):
    """Per-residual cost :math:`w \\rho(|r|)` and IRLS weight :math:`w \\omega(|r|)`, both :math:`(B, M)`."""
    s = torch.linalg.vector_norm(r, dim=-1)
    loss = _robust_of(block, params)
    return w * loss.cost(s), w * loss.weight(s)


def _cost(blocks, weights, pose, latent, params) -> torch.Tensor:
    total = 0.0
    for block, w in zip(blocks, weights, strict=True):
        c, _ = _block_cost_weights(block, _block_eval(block, pose, latent), w, params)
        total = total + c.sum(-1)
    return total


def _linearize(blocks, weights, pose, latent, pose_dof, P, params, dtype, device) -> Linearization:
    B = weights[0].shape[0]
    cost = torch.zeros(B, dtype=dtype, device=device)
    H = torch.zeros(B, P, P, dtype=dtype, device=device)
    g = torch.zeros(B, P, dtype=dtype, device=device)
    rs, Js = [], []
    D = _tangent_map(pose, pose_dof, dtype, device) if pose_dof and params.jacobian == "ambient" else None
    for block, w in zip(blocks, weights, strict=True):
        r, J = _block_jac(block, pose, latent, pose_dof, P, params.jacobian, D, dtype, device)
        c, W = _block_cost_weights(block, r, w, params)
        cost = cost + c.sum(-1)
        Jf = J.reshape(B, -1, P)  # (B, M k, P)
        Wf = W[..., None].expand(r.shape).reshape(B, -1)  # (B, M k)
        JW = Jf * Wf[..., None]
        H = H + JW.transpose(-1, -2) @ Jf
        g = g + (JW * r.reshape(B, -1, 1)).sum(-2)
        rs.append(r)
        Js.append(J)
    return Linearization(cost, H, g, rs, Js)
