"""Input checks used at the public entry points of every stage.

One helper per kind of check, each raising an error that names the argument and says what was expected,
so that a user error fails at the door instead of five layers down (see ``STYLE.md``).
"""

from __future__ import annotations

from typing import Sequence

import torch

__all__ = [
    "ShapeError",
    "check_shape",
    "check_floating",
    "check_finite",
    "check_same_device_dtype",
    "check_transform",
    "check_intrinsics",
    "is_concrete",
]


class ShapeError(ValueError):
    """A tensor argument has the wrong number of dimensions or the wrong size along one of them."""


def check_shape(x: torch.Tensor, shape: Sequence[str | int], name: str = "input") -> dict[str, int]:
    """Check that ``x`` has the given symbolic shape.

    Args:
        x: the tensor to check.
        shape: one entry per dimension. An ``int`` or a string of digits must match exactly; a name such as
            ``"B"`` or ``"N"`` matches any size but must match the same size wherever it appears; a leading
            ``"*"`` matches zero or more leading dimensions.
        name: the argument's name, used in the error message.

    Returns:
        The sizes bound to each named dimension (``{"B": 4, "N": 1000}``), so callers can check
        several arguments against one another.

    Raises:
        ShapeError: if ``x`` is not a tensor or does not have the expected shape.

    Example:
        >>> check_shape(torch.zeros(2, 5, 3), ["B", "N", "3"], "points")
        {'B': 2, 'N': 5}
    """
    if not isinstance(x, torch.Tensor):
        raise ShapeError(f"{name}: expected a torch.Tensor of shape {_fmt(shape)}, got {type(x).__name__}")
    spec = list(shape)
    wildcard = len(spec) > 0 and spec[0] == "*"
    if wildcard:
        spec = spec[1:]
    actual = tuple(x.shape)
    if (wildcard and len(actual) < len(spec)) or (not wildcard and len(actual) != len(spec)):
        raise ShapeError(f"{name}: expected shape {_fmt(shape)}, got {list(actual)}")
    bound: dict[str, int] = {}
    tail = actual[len(actual) - len(spec) :] if spec else ()
    for want, got in zip(spec, tail):
        if isinstance(want, int) or (isinstance(want, str) and want.isdigit()):
            if int(want) != got:
                raise ShapeError(f"{name}: expected shape {_fmt(shape)}, got {list(actual)}")
        else:
            if want in bound and bound[want] != got:
                raise ShapeError(f"{name}: expected shape {_fmt(shape)} with one size for {want}, got {list(actual)}")
            bound[want] = got
    return bound


def check_floating(x: torch.Tensor, name: str = "input") -> None:
    """Raise ``TypeError`` unless ``x`` is a floating-point tensor."""
    if not torch.is_floating_point(x):
        raise TypeError(f"{name}: expected a floating-point tensor (float32 or float64), got {x.dtype}")


def check_finite(x: torch.Tensor, name: str = "input") -> None:
    """Raise ``ValueError`` if ``x`` holds a NaN or an infinity."""
    if not bool(torch.isfinite(x).all()):
        bad = int((~torch.isfinite(x)).sum())
        raise ValueError(f"{name}: expected finite values, found {bad} NaN or infinite entries")


def check_same_device_dtype(name_a: str, a: torch.Tensor, name_b: str, b: torch.Tensor) -> None:
    """Raise ``TypeError`` if two tensors differ in dtype or device."""
    if a.dtype != b.dtype or a.device != b.device:
        raise TypeError(f"{name_b}: expected dtype {a.dtype} on {a.device} like {name_a}, got {b.dtype} on {b.device}")


def check_transform(T: torch.Tensor, name: str = "pose", atol: float = 1e-5) -> None:
    """Check a homogeneous transform of shape :math:`(*, 4, 4)` with last row ``[0, 0, 0, 1]``.

    Rigid and similarity transforms both pass; only the shape, finiteness and the last row are checked.
    """
    check_shape(T, ["*", "4", "4"], name)
    check_floating(T, name)
    check_finite(T, name)
    last = T[..., 3, :]
    ref = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=T.dtype, device=T.device)
    if not torch.allclose(last, ref.expand_as(last), atol=atol):
        raise ValueError(f"{name}: expected a homogeneous 4x4 transform with last row [0, 0, 0, 1]")


def check_intrinsics(K: torch.Tensor, name: str = "K") -> None:
    """Check a pinhole intrinsic matrix of shape :math:`(*, 3, 3)` with positive focal lengths."""
    check_shape(K, ["*", "3", "3"], name)
    check_floating(K, name)
    check_finite(K, name)
    if not bool((K[..., 0, 0] > 0).all() and (K[..., 1, 1] > 0).all()):
        raise ValueError(f"{name}: expected positive focal lengths K[0,0] and K[1,1]")


def is_concrete(x: torch.Tensor) -> bool:
    """Whether ``x`` is a plain tensor, not one wrapped by ``torch.func`` (vmap, grad, jacrev).

    Checks that read tensor values (finiteness, positive focal lengths) are data-dependent control flow, which
    ``torch.func`` transforms cannot trace; callers skip them when this is ``False`` (shape and dtype checks
    still run).
    """
    return not torch._C._functorch.is_functorch_wrapped_tensor(x)


def _fmt(shape: Sequence[str | int]) -> str:
    return "[" + ", ".join(str(s) for s in shape) + "]"
