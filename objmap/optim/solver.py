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

import torch

from objmap.optim.linearization import Linearization, _cost, _linearize, retract  # re-export (the public two)
from objmap.optim.problem import ResidualBlock, ResidualFn, SolverParams, _prepare, _Problem  # noqa: F401 (re-export)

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
