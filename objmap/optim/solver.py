r"""Gauss–Newton / Levenberg–Marquardt over a pose on SE(3) or Sim(3) and a latent code.

Minimises, for each of ``B`` independent problems,

.. math::
    E(T, z) = \sum_{\text{blocks}} \sum_i w_i \, \rho\big(\| r_i(T, z) \|\big)

(no factor 1/2; :math:`\rho(s) = s^2` unless the block has a robust loss, see :mod:`objmap.optim.robust`).
Parameters are a pose :math:`T` updated on the manifold by left multiplication,
:math:`T \leftarrow \exp(\delta) T` with :math:`\delta \in \mathbb{R}^6` (SE(3), ``[v, omega]``) or
:math:`\mathbb{R}^7` (Sim(3), ``[v, omega, sigma]``), and a latent code :math:`z \in \mathbb{R}^n` updated
additively. The increment is ordered ``[delta, dz]``, of size :math:`P = \text{pose\_dof} + n`.

Jacobians come from ``torch.func`` (STYLE.md, "Jacobians and solvers"): ``vmap(jacrev)`` over the residuals,
vmapped once more over the ``B`` problems. By default each residual is differentiated w.r.t. the entries of
:math:`T` and :math:`z` and chained with :math:`\partial(\exp(\delta) T)/\partial\delta` at
:math:`\delta = 0`, taken once per problem — the same as differentiating :math:`r_i(\exp(\delta) T, z + dz)`
at 0 (``SolverParams.jacobian="tangent"``), without the exponential inside the per-residual transform. A
block may supply an analytic ``jacobian_fn`` instead. Each step solves the batched :math:`(B, P, P)` normal
equations with a Cholesky factorisation (``cholesky_ex``: never raises), and every problem keeps its own
damping, acceptance and convergence.

Failures are reported, never propagated as NaN: a non-finite cost or Jacobian, a singular Gauss–Newton
system or a damping that ran away stops that problem, keeps its last good parameters and says why in
:attr:`SolverInfo.status`.

The solver is not differentiable (it runs under ``torch.no_grad``); it is meant for test-time estimation.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple

import torch
from torch.func import jacrev, vmap
from torch.utils._pytree import tree_flatten, tree_map

from objmap.geometry.checks import ShapeError, check_finite, check_floating, check_transform
from objmap.geometry.lie import se3_exp, sim3_exp
from objmap.optim.robust import L2, Huber, RobustLoss

__all__ = [
    "ResidualBlock",
    "SolverParams",
    "SolverStatus",
    "SolverInfo",
    "Linearization",
    "solve",
    "linearize",
    "retract",
]

ResidualFn = Callable[[Any, Any, Any], torch.Tensor]


class ResidualBlock(NamedTuple):
    r"""A set of residuals of the same form.

    Attributes:
        fn: ``fn(pose, latent, datum) -> (k,)`` (or a scalar), the residual of one datum. ``pose`` is a
            :math:`(4, 4)` transform (``None`` if ``solve`` got no pose), ``latent`` a :math:`(n,)` code or
            ``None``. It is applied with ``vmap`` over the leading dimension of ``data``, so it must be
            ``torch.func``-friendly: tensor ops only, no ``.item()``, no Python branching on values.
        data: a tensor or a tuple (any pytree) of tensors sharing the leading size ``M`` — :math:`(M, \ldots)`
            for one problem, :math:`(B, M, \ldots)` for ``B`` batched problems — one row per residual.
            ``None`` for a single residual that needs no data (a prior such as
            :math:`\sqrt{\lambda} z`); ``fn`` then gets ``datum=None``.
        weight: a non-negative float, or a tensor broadcastable to :math:`(M,)` / :math:`(B, M)`: the
            factor :math:`w_i` of each squared residual.
        robust: a :class:`~objmap.optim.robust.RobustLoss` on the residual norm; ``None`` uses
            ``SolverParams.huber_k`` if set (pass :class:`~objmap.optim.robust.L2` to opt out of it).
        jacobian_fn: optional analytic Jacobian, same signature as ``fn``, returning :math:`(k, P)` w.r.t.
            the increment ``[delta, dz]`` — or :math:`(k, \text{pose\_dof})` if the residual does not depend
            on the latent (the latent columns are then zero).
        name: a label used in error messages.
    """

    fn: ResidualFn
    data: Any = None
    weight: float | torch.Tensor = 1.0
    robust: RobustLoss | None = None
    jacobian_fn: ResidualFn | None = None
    name: str = ""


@dataclass
class SolverParams:
    """Settings of :func:`solve`.

    Attributes:
        max_iters: most iterations (linearise + solve + try the step) per problem.
        method: ``"lm"`` (Levenberg–Marquardt: a step is taken only if it lowers the cost) or ``"gn"``
            (Gauss–Newton: every finite step is taken; a rank-deficient system stops with ``SINGULAR``).
        damping: initial LM damping :math:`\\lambda`.
        damping_up, damping_down: factors applied to :math:`\\lambda` after a rejected / accepted step.
        damping_min, damping_max: bounds on :math:`\\lambda`; exceeding ``damping_max`` stops the problem with
            ``DAMPING_LIMIT``.
        marquardt: scale the damping by :math:`\\operatorname{diag}(H)` (clamped below at ``1e-6`` of its
            largest entry) instead of the identity.
        huber_k: Huber threshold applied to every block whose ``robust`` is ``None``; ``None``: plain squares.
        abs_tol: converged once the cost is at most this.
        rel_tol: converged once a step changes the cost by at most ``rel_tol * cost`` (raised to ``10 eps`` of
            the dtype, so float32 problems can converge too).
        step_tol: converged once the increment's norm is at most this (raised to ``100 eps`` of the dtype).
        ridge: a ridge of ``ridge * max(diag H)`` (+ the dtype's ``tiny``) added to every system, for safety.
        rank_tol: :math:`H` counts as rank deficient where its smallest eigenvalue is at most ``rank_tol``
            times its largest; ``None`` means ``10 * P * eps`` of the dtype.
        jacobian: how ``torch.func`` builds the Jacobian of blocks without ``jacobian_fn``. ``"ambient"``
            (default): ``vmap(jacrev)`` of :math:`r_i(T, z)` w.r.t. the 16 entries of :math:`T` and :math:`z`,
            chained with :math:`\\partial (\\exp(\\delta) T) / \\partial \\delta` computed once per problem
            (the exponential, a matrix exponential for Sim(3), is then not differentiated per residual).
            ``"tangent"``: ``vmap(jacrev)`` of :math:`r_i(\\exp(\\delta) T, z + dz)` w.r.t. ``[delta, dz]``
            at 0.
            Both give the same Jacobian (chain rule).
    """

    max_iters: int = 10
    damping: float = 1e-4
    damping_up: float = 10.0
    damping_down: float = 0.1
    method: str = "lm"
    huber_k: float | None = None
    abs_tol: float = 1e-12
    rel_tol: float = 1e-8
    step_tol: float = 1e-10
    damping_min: float = 1e-12
    damping_max: float = 1e10
    marquardt: bool = False
    ridge: float = 1e-10
    rank_tol: float | None = None
    jacobian: str = "ambient"

    def __post_init__(self) -> None:
        if self.method not in ("lm", "gn"):
            raise ValueError(f"SolverParams.method: expected 'lm' or 'gn', got {self.method!r}")
        if self.jacobian not in ("ambient", "tangent"):
            raise ValueError(f"SolverParams.jacobian: expected 'ambient' or 'tangent', got {self.jacobian!r}")
        if not (isinstance(self.max_iters, int) and self.max_iters >= 0):
            raise ValueError(f"SolverParams.max_iters: expected a non-negative int, got {self.max_iters!r}")
        for name in ("damping", "damping_min", "damping_max"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SolverParams.{name}: expected > 0, got {getattr(self, name)!r}")
        if not self.damping_up > 1:
            raise ValueError(f"SolverParams.damping_up: expected > 1, got {self.damping_up!r}")
        if not 0 < self.damping_down < 1:
            raise ValueError(f"SolverParams.damping_down: expected in (0, 1), got {self.damping_down!r}")
        for name in ("abs_tol", "rel_tol", "step_tol", "ridge"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"SolverParams.{name}: expected >= 0, got {getattr(self, name)!r}")
        if self.huber_k is not None and not self.huber_k > 0:
            raise ValueError(f"SolverParams.huber_k: expected None or > 0, got {self.huber_k!r}")


class SolverStatus(enum.IntEnum):
    """Why a problem stopped (``SolverInfo.status``)."""

    RUNNING = 0  #: internal: not stopped yet
    CONVERGED = 1  #: a tolerance (abs_tol, rel_tol or step_tol) was met
    MAX_ITERS = 2  #: max_iters reached without meeting a tolerance
    SINGULAR = 3  #: Gauss–Newton system rank deficient or not positive definite (GN), parameters kept
    NON_FINITE = 4  #: cost, residual or Jacobian NaN/inf at the current or trial point; last good kept
    DAMPING_LIMIT = 5  #: LM damping exceeded damping_max without an accepted step


@dataclass
class SolverInfo:
    """What :func:`solve` did. Shapes are :math:`(B,)`-prefixed for batched input, unbatched otherwise.

    Attributes:
        pose: final pose :math:`([B,] 4, 4)` (``None`` if none was given).
        latent: final latent :math:`([B,] n)` or ``None``.
        cost_history: :math:`(I + 1, [B])` cost before the first and after every iteration (a stopped problem
            repeats its cost), ``I`` the number of iterations the longest-running problem took.
        cost: :math:`([B])` final cost.
        converged: :math:`([B])` bool, status is ``CONVERGED``.
        iterations: :math:`([B])` int, iterations run by each problem.
        status: :math:`([B])` int codes of :class:`SolverStatus`; see :attr:`status_names`.
        damping: :math:`([B])` final LM damping.
        rank_deficient: :math:`([B])` bool, :math:`H` was rank deficient at the last linearisation
            (see ``SolverParams.rank_tol``) — LM still steps then, so check it where observability matters.
    """

    pose: torch.Tensor | None
    latent: torch.Tensor | None
    cost_history: torch.Tensor
    cost: torch.Tensor
    converged: torch.Tensor
    iterations: torch.Tensor
    status: torch.Tensor
    damping: torch.Tensor
    rank_deficient: torch.Tensor
    batched: bool = field(default=True, repr=False)

    @property
    def status_names(self) -> list[str] | str:
        """The status as names (``"CONVERGED"``, ...): a list for batched input, one string otherwise."""
        names = [SolverStatus(int(s)).name for s in self.status.reshape(-1)]
        return names if self.batched else names[0]

    @property
    def failed(self) -> torch.Tensor:
        """:math:`([B])` bool: stopped for ``SINGULAR``, ``NON_FINITE`` or ``DAMPING_LIMIT``."""
        return self.status >= int(SolverStatus.SINGULAR)


class Linearization(NamedTuple):
    """The Gauss–Newton model at the current parameters (from :func:`linearize`).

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


# ------------------------------------------------------------------------------------------------------------
# Parameterisation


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


# ------------------------------------------------------------------------------------------------------------
# Input handling


class _Problem(NamedTuple):
    blocks: list[ResidualBlock]  # data batched (B, M, ...)
    weights: list[torch.Tensor]  # (B, M)
    pose: torch.Tensor | None  # (B, 4, 4)
    latent: torch.Tensor | None  # (B, n)
    batched: bool
    B: int
    P: int
    dtype: torch.dtype
    device: torch.device


def _prepare(blocks, pose, latent, pose_dof) -> _Problem:
    if pose_dof not in (0, 6, 7):
        raise ValueError(f"pose_dof: expected 6 (SE(3)), 7 (Sim(3)) or 0 (fixed pose), got {pose_dof!r}")
    if pose is None and pose_dof != 0:
        raise ValueError(f"pose: None is only allowed with pose_dof=0, got pose_dof={pose_dof}")
    if pose is None and latent is None:
        raise ValueError("solve: nothing to estimate, both pose and latent are None")
    if isinstance(blocks, ResidualBlock):
        blocks = [blocks]
    blocks = list(blocks)
    if not blocks or not all(isinstance(b, ResidualBlock) for b in blocks):
        raise TypeError("blocks: expected a non-empty list of ResidualBlock")

    batched = None
    B = 1
    ref = None
    if pose is not None:
        check_transform(pose, "pose")
        batched = pose.ndim == 3
        if pose.ndim not in (2, 3):
            raise ShapeError(f"pose: expected shape [4, 4] or [B, 4, 4], got {list(pose.shape)}")
        B = pose.shape[0] if batched else 1
        ref = pose
    if latent is not None:
        check_floating(latent, "latent")
        check_finite(latent, "latent")
        if latent.ndim not in (1, 2):
            raise ShapeError(f"latent: expected shape [n] or [B, n], got {list(latent.shape)}")
        if batched is None:
            batched = latent.ndim == 2
            B = latent.shape[0] if batched else 1
            ref = latent
        elif latent.ndim != (2 if batched else 1) or (batched and latent.shape[0] != B):
            want = f"[{B}, n]" if batched else "[n]"
            raise ShapeError(
                f"latent: expected shape {want} to match pose {list(pose.shape)}, got {list(latent.shape)}"
            )
        if ref is not latent and (latent.dtype != ref.dtype or latent.device != ref.device):
            raise TypeError(
                f"latent: expected {ref.dtype} on {ref.device} (as pose), got {latent.dtype} on {latent.device}"
            )
    dtype, device = ref.dtype, ref.device
    n = 0 if latent is None else latent.shape[-1]
    P = pose_dof + n
    if P == 0:
        raise ValueError("solve: nothing to estimate (pose_dof=0 and no latent)")

    pose_b = None if pose is None else (pose if batched else pose[None]).detach()
    latent_b = None if latent is None else (latent if batched else latent[None]).detach()

    out_blocks, weights = [], []
    for i, block in enumerate(blocks):
        label = f"blocks[{i}]" + (f" ({block.name})" if block.name else "")
        if not callable(block.fn):
            raise TypeError(f"{label}: fn must be callable")
        data = block.data
        if data is None:
            M = 1
        else:
            leaves, _ = tree_flatten(data)
            if not leaves or not all(isinstance(x, torch.Tensor) for x in leaves):
                raise TypeError(f"{label}: data must be a tensor or a tuple of tensors")
            lead = 2 if batched else 1
            for x in leaves:
                if x.ndim < lead:
                    raise ShapeError(
                        f"{label}: data tensors need leading dims {'[B, M]' if batched else '[M]'}, got {list(x.shape)}"
                    )
            heads = {tuple(x.shape[:lead]) for x in leaves}
            if len(heads) != 1:
                raise ShapeError(f"{label}: data tensors disagree on their leading dims: {sorted(heads)}")
            head = heads.pop()
            if batched and head[0] != B:
                raise ShapeError(f"{label}: data leading dim {head[0]} does not match the batch size B={B}")
            M = head[-1]
            if M == 0:
                raise ShapeError(f"{label}: data holds no residuals (M = 0)")
            if not batched:
                data = tree_map(lambda x: x[None], data)
        w = torch.as_tensor(block.weight, dtype=dtype, device=device)
        if not bool(torch.isfinite(w).all()) or bool((w < 0).any()):
            raise ValueError(f"{label}: weight must be finite and non-negative")
        if batched or w.ndim == 0:
            wb = w
        else:
            wb = w[None]
        try:
            wb = torch.broadcast_to(wb, (B, M))
        except RuntimeError:
            want = "[B, M] or [M]" if batched else "[M]"
            raise ShapeError(
                f"{label}: weight of shape {list(w.shape)} does not broadcast to {want} = {[B, M] if batched else [M]}"
            ) from None
        out_blocks.append(block._replace(data=data))
        weights.append(wb)
    return _Problem(out_blocks, weights, pose_b, latent_b, bool(batched), B, P, dtype, device)


# ------------------------------------------------------------------------------------------------------------
# Public entry points


def linearize(
    blocks: list[ResidualBlock] | ResidualBlock,
    pose: torch.Tensor | None,
    latent: torch.Tensor | None = None,
    pose_dof: int = 6,
    params: SolverParams | None = None,
) -> Linearization:
    """Residuals, Jacobians and normal equations at ``(pose, latent)``, as :func:`solve` builds them.

    Arguments as for :func:`solve` (``params`` only matters for ``huber_k``). Useful to check a residual's
    Jacobian or to time one Gauss–Newton step.
    """
    params = params or SolverParams()
    prob = _prepare(blocks, pose, latent, pose_dof)
    with torch.no_grad():
        lin = _linearize(
            prob.blocks,
            prob.weights,
            prob.pose,
            prob.latent,
            pose_dof,
            prob.P,
            params,
            prob.dtype,
            prob.device,
        )
    if prob.batched:
        return lin
    return Linearization(
        lin.cost[0],
        lin.hessian[0],
        lin.gradient[0],
        [r[0] for r in lin.residuals],
        [J[0] for J in lin.jacobians],
    )


def solve(
    blocks: list[ResidualBlock] | ResidualBlock,
    pose: torch.Tensor | None,
    latent: torch.Tensor | None = None,
    pose_dof: int = 6,
    params: SolverParams | None = None,
) -> tuple[torch.Tensor | None, torch.Tensor | None, SolverInfo]:
    r"""Minimise the blocks' cost over the pose (on the manifold) and the latent code.

    Args:
        blocks: residual blocks (a list, or one block); see :class:`ResidualBlock`.
        pose: initial pose :math:`(4, 4)` or :math:`(B, 4, 4)` for ``B`` independent problems (rigid for
            ``pose_dof=6``, similarity for 7). ``None`` only with ``pose_dof=0``.
        latent: initial latent code :math:`(n,)` or :math:`(B, n)`, or ``None`` to estimate the pose only.
        pose_dof: 6 (SE(3)), 7 (Sim(3)) or 0 (pose held fixed, latent only).
        params: :class:`SolverParams` (default settings if ``None``).

    Returns:
        ``(pose, latent, info)``: the final parameters (same shapes as given; the last good ones for a problem
        that failed) and a :class:`SolverInfo`.

    Raises:
        ShapeError, TypeError, ValueError: malformed arguments (before any computation). Failures during the
        iterations are not raised but reported in ``info.status``.

    Example:
        >>> blocks = [ResidualBlock(point_to_plane, (src, dst, normals))]
        >>> pose, _, info = solve(blocks, torch.eye(4), pose_dof=6, params=SolverParams(method="gn"))
    """
    params = params or SolverParams()
    prob = _prepare(blocks, pose, latent, pose_dof)
    with torch.no_grad():
        out = _run(prob, pose_dof, params)
    T, z, info = out
    if not prob.batched:
        T = None if T is None else T[0]
        z = None if z is None else z[0]
        info = SolverInfo(
            pose=T,
            latent=z,
            cost_history=info.cost_history[:, 0],
            cost=info.cost[0],
            converged=info.converged[0],
            iterations=info.iterations[0],
            status=info.status[0],
            damping=info.damping[0],
            rank_deficient=info.rank_deficient[0],
            batched=False,
        )
    return T, z, info


def _bmask(mask: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``mask`` :math:`(B,)` reshaped to broadcast against ``x`` :math:`(B, ...)`."""
    return mask.reshape(mask.shape + (1,) * (x.ndim - 1))


def _select(mask, new, old):
    if old is None:
        return None
    return torch.where(_bmask(mask, old), new, old)


def _all_finite(x: torch.Tensor) -> torch.Tensor:
    return torch.isfinite(x).reshape(x.shape[0], -1).all(-1)


def _run(prob: _Problem, pose_dof: int, params: SolverParams):
    blocks, weights, B, P = prob.blocks, prob.weights, prob.B, prob.P
    dtype, device = prob.dtype, prob.device
    finfo = torch.finfo(dtype)
    rel_tol = max(params.rel_tol, 10 * finfo.eps)
    step_tol = max(params.step_tol, 100 * finfo.eps)
    rank_tol = params.rank_tol if params.rank_tol is not None else 10 * P * finfo.eps
    lm = params.method == "lm"
    S = SolverStatus

    T, z = prob.pose, prob.latent
    lam = torch.full((B,), params.damping, dtype=dtype, device=device)
    status = torch.full((B,), int(S.RUNNING), dtype=torch.long, device=device)
    iters = torch.zeros(B, dtype=torch.long, device=device)
    rank_def = torch.zeros(B, dtype=torch.bool, device=device)
    eye = torch.eye(P, dtype=dtype, device=device)

    def lin_at(T, z):
        lin = _linearize(blocks, weights, T, z, pose_dof, P, params, dtype, device)
        ok = torch.isfinite(lin.cost) & _all_finite(lin.hessian) & _all_finite(lin.gradient)
        return lin.cost, lin.hessian, lin.gradient, ok

    cost, H, g, ok = lin_at(T, z)
    status = torch.where(~ok, int(S.NON_FINITE), status)
    status = torch.where(ok & (cost <= params.abs_tol), int(S.CONVERGED), status)
    history = [cost.clone()]

    for it in range(params.max_iters):
        active = status == int(S.RUNNING)
        if not bool(active.any()):
            break
        # Safe copies: stopped problems get a harmless identity system so linalg never sees NaN.
        Hs = torch.where(_bmask(active, H), H, eye)
        gs = torch.where(_bmask(active, g), g, torch.zeros_like(g))
        diag = Hs.diagonal(dim1=-2, dim2=-1)
        dmax = diag.max(-1).values.clamp_min(finfo.tiny)

        try:
            ev = torch.linalg.eigvalsh(Hs)
            rank_def_now = ev[..., 0] <= rank_tol * ev[..., -1].clamp_min(finfo.tiny)
        except RuntimeError:  # eigensolver failed to converge: treat as singular, do not raise
            rank_def_now = torch.ones(B, dtype=torch.bool, device=device)
        rank_def = torch.where(active, rank_def_now, rank_def)

        A = Hs + (params.ridge * dmax + finfo.tiny)[:, None, None] * eye
        if lm:
            D = diag.clamp_min(1e-6 * dmax[:, None]) if params.marquardt else torch.ones_like(diag)
            A = A + torch.diag_embed(lam[:, None] * D)
        L, chol_info = torch.linalg.cholesky_ex(A)
        solvable = chol_info == 0
        if not lm:
            solvable = solvable & ~rank_def_now
        L = torch.where(_bmask(solvable, L), L, eye)
        dx = -torch.cholesky_solve(gs[..., None], L)[..., 0]
        solvable = solvable & _all_finite(dx)
        dx = torch.where(_bmask(solvable, dx), dx, torch.zeros_like(dx))
        trying = active & solvable

        T_try = retract(T, dx[:, :pose_dof], pose_dof) if T is not None else None
        z_try = None if z is None else z + dx[:, pose_dof:]
        cost_try = _cost(blocks, weights, T_try, z_try, params)
        finite_try = torch.isfinite(cost_try) & (True if T_try is None else _all_finite(T_try))
        if z_try is not None:
            finite_try = finite_try & _all_finite(z_try)

        decrease = cost - cost_try
        accept = trying & finite_try & ((decrease > 0) if lm else torch.ones_like(finite_try))
        step_norm = torch.linalg.vector_norm(dx, dim=-1)
        conv = (
            trying
            & finite_try
            & ((decrease.abs() <= rel_tol * cost) | (step_norm <= step_tol) | (accept & (cost_try <= params.abs_tol)))
        )

        T = _select(accept, T_try, T)
        z = _select(accept, z_try, z)
        cost = torch.where(accept, cost_try, cost)
        iters = iters + active.long()

        new_status = status.clone()
        if not lm:
            new_status = torch.where(active & ~solvable, int(S.SINGULAR), new_status)
        new_status = torch.where(trying & ~finite_try, int(S.NON_FINITE), new_status)
        if lm:
            rejected = active & ~accept
            lam = torch.where(accept, (lam * params.damping_down).clamp_min(params.damping_min), lam)
            lam = torch.where(rejected, lam * params.damping_up, lam)
            new_status = torch.where(
                rejected & (lam > params.damping_max) & (new_status == int(S.RUNNING)),
                int(S.DAMPING_LIMIT),
                new_status,
            )
        new_status = torch.where(conv & (new_status == int(S.RUNNING)), int(S.CONVERGED), new_status)
        status = new_status
        history.append(cost.clone())

        still = status == int(S.RUNNING)
        if bool((accept & still).any()) and it + 1 < params.max_iters:
            cost_l, H_l, g_l, ok_l = lin_at(T, z)
            relin = accept & still
            status = torch.where(relin & ~ok_l, int(S.NON_FINITE), status)
            H = torch.where(_bmask(relin, H), H_l, H)
            g = torch.where(_bmask(relin, g), g_l, g)

    status = torch.where(status == int(S.RUNNING), int(S.MAX_ITERS), status)
    info = SolverInfo(
        pose=T,
        latent=z,
        cost_history=torch.stack(history, 0),
        cost=cost,
        converged=status == int(S.CONVERGED),
        iterations=iters,
        status=status,
        damping=lam,
        rank_deficient=rank_def,
    )
    return T, z, info
