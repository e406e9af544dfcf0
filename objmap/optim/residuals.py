r"""Residual functions for :func:`objmap.optim.solve`.

Every residual here has the solver's per-residual signature ``fn(pose, latent, datum) -> (k,)``: ``pose`` is
the :math:`(4, 4)` transform being estimated (object or camera to world), ``latent`` a code :math:`(n,)` or
``None``, ``datum`` one correspondence. The solver applies it with ``torch.func.vmap`` over the data; the
functions also broadcast over leading dimensions when called directly.

Where a closed-form Jacobian exists it sits beside the function as ``dx_<name>``, with respect to the solver's
increment: the left SE(3) perturbation :math:`T \leftarrow \exp(\delta) T`, :math:`\delta = [v, \omega]`
(translation first). Each is tested against ``torch.func.jacrev``.
"""

from __future__ import annotations

import torch

__all__ = ["point_to_plane", "dx_point_to_plane"]


def _apply(pose: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """``A p + t`` for ``pose`` :math:`(*, 4, 4)` and ``p`` :math:`(*, 3)`, broadcasting leading dims."""
    return torch.einsum("...ij,...j->...i", pose[..., :3, :3], p) + pose[..., :3, 3]


def point_to_plane(
    pose: torch.Tensor,
    latent: torch.Tensor | None,
    datum: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
) -> torch.Tensor:
    r"""Point-to-plane residual :math:`r = n^\top (T p - d)`.

    Args:
        pose: :math:`(*, 4, 4)` transform :math:`T` taking the source point into the frame of the target.
        latent: unused (present for the solver's signature).
        datum: ``(src, dst, normal)``, each :math:`(*, 3)`: the source point :math:`p`, its corresponding
            target point :math:`d` and the target's unit normal :math:`n`.

    Returns:
        :math:`(*, 1)` signed distance of :math:`T p` to the target's tangent plane.
    """
    src, dst, normal = datum
    return ((_apply(pose, src) - dst) * normal).sum(-1, keepdim=True)


def dx_point_to_plane(
    pose: torch.Tensor,
    latent: torch.Tensor | None,
    datum: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
) -> torch.Tensor:
    r"""Jacobian of :func:`point_to_plane` w.r.t. the left SE(3) increment :math:`\delta = [v, \omega]`.

    With :math:`q = T p` and :math:`\exp(\delta) q \approx q + v + \omega \times q`:

    .. math::
        \frac{\partial r}{\partial v} = n^\top, \qquad
        \frac{\partial r}{\partial \omega} = (q \times n)^\top .

    Args:
        pose, latent, datum: as for :func:`point_to_plane`.

    Returns:
        :math:`(*, 1, 6)`, columns ordered ``[v, omega]``.
    """
    src, _, normal = datum
    q = _apply(pose, src)
    q, normal = torch.broadcast_tensors(q, normal)
    return torch.cat([normal, torch.linalg.cross(q, normal)], -1)[..., None, :]
