r"""What :func:`objmap.optim.solver.solve` is given: :class:`ResidualBlock` s, its settings
(:class:`SolverParams`), and the batched problem they make with the initial pose and latent (``_prepare``: every
argument checked, before any computation, and batched to :math:`B` problems)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, NamedTuple

import torch
from torch.utils._pytree import tree_flatten, tree_map

from objmap.geometry.checks import ShapeError, check_finite, check_floating, check_transform
from objmap.optim.robust import RobustLoss

__all__ = ["ResidualBlock", "SolverParams"]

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
