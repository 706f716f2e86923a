"""The one shape/dtype check of ``sfmdepth`` (geometry, losses and models use it).

``check_tensor`` validates a tensor against a symbolic shape such as ``("B", 3, "H", "W")``:
integers must match exactly, strings bind a name to a size the first time they are seen and must
agree afterwards (across all the arguments of one call, through the shared ``dims`` dict).
Wrong types or dtypes raise ``TypeError``; wrong shapes raise ``ValueError`` naming the argument,
the expected and the actual shape.

``full_precision`` is the autocast guard of the image-formation model and the photometric terms:
inside it autocast is off and half/bfloat16 inputs are promoted to float32, so those computations
always run in (at least) float32, while float64 inputs (gradcheck) stay float64.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, Optional, Sequence, TypeVar, Union

import torch

Dim = Union[int, str]
F = TypeVar("F", bound=Callable[..., Any])

_LOW_PRECISION = (torch.float16, torch.bfloat16)
#: Key of ``dims`` that records the dtype/device of the first floating argument of a call.
_FIRST = "<first floating argument>"


def check_tensor(
    name: str,
    value: Any,
    shape: Sequence[Dim],
    dims: Optional[dict[str, int]] = None,
    floating: bool = True,
) -> dict[str, int]:
    """Check that ``value`` is a tensor of the given symbolic shape.

    Args:
        name: argument name, used in the error message (e.g. ``"depth_tgt"``).
        value: the object to check.
        shape: expected shape; ints are exact sizes, strings are named sizes bound on first use.
        dims: named sizes bound so far (updated in place); pass the same dict for all the
            arguments of one call so that ``"H"`` means the same everywhere.
        floating: require a floating-point dtype.

    Returns:
        The ``dims`` dict, with the names of ``shape`` bound.

    Raises:
        TypeError: ``value`` is not a tensor, or not floating point when ``floating``.
        ValueError: the rank or a size does not match.
    """
    if dims is None:
        dims = {}
    if not isinstance(value, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(value).__name__}")
    if floating and not value.is_floating_point():
        raise TypeError(f"{name}: expected a floating-point tensor, got dtype {value.dtype}")
    if floating:
        # All floating arguments of one call share a dtype and a device (first one seen wins).
        first = dims.setdefault(_FIRST, (name, value.dtype, value.device))  # type: ignore[arg-type]
        if (value.dtype, value.device) != first[1:]:  # type: ignore[index]
            raise TypeError(
                f"{name}: dtype {value.dtype} on {value.device} differs from {first[0]} "  # type: ignore[index]
                f"({first[1]} on {first[2]}); convert the inputs to one dtype and device"  # type: ignore[index]
            )
    expected = "(" + ", ".join(str(d) for d in shape) + ")"
    if value.dim() != len(shape):
        raise ValueError(f"{name}: expected shape {expected}, got {tuple(value.shape)}")
    for axis, (want, got) in enumerate(zip(shape, value.shape)):
        if isinstance(want, int):
            ok = got == want
        elif want in dims:
            ok = got == dims[want]
        else:
            dims[want] = int(got)
            ok = True
        if not ok:
            bound = {k: v for k, v in dims.items() if k in [d for d in shape if isinstance(d, str)] and k != _FIRST}
            raise ValueError(f"{name}: expected shape {expected} with {bound}, got {tuple(value.shape)} (axis {axis})")
    return dims


def promote(value: torch.Tensor) -> torch.Tensor:
    """float16/bfloat16 → float32; other dtypes unchanged (float64 stays float64)."""
    return value.float() if value.dtype in _LOW_PRECISION else value


def full_precision(fn: F) -> F:
    """Run ``fn`` with autocast disabled and low-precision tensor arguments promoted to float32.

    Tensors inside list/tuple arguments (e.g. the disparity pyramid) are promoted too.
    """

    def _promote_any(value: Any) -> Any:
        if isinstance(value, torch.Tensor):
            return promote(value)
        if isinstance(value, (list, tuple)):
            return type(value)(_promote_any(v) for v in value)
        return value

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        device_types = {a.device.type for a in list(args) + list(kwargs.values()) if isinstance(a, torch.Tensor)} or {
            "cpu"
        }
        args = tuple(_promote_any(a) for a in args)
        kwargs = {k: _promote_any(v) for k, v in kwargs.items()}
        with _autocast_off(device_types):
            return fn(*args, **kwargs)

    return wrapper  # type: ignore[return-value]


class _autocast_off:
    """Disable autocast for every device type involved (a no-op where it is not enabled)."""

    def __init__(self, device_types: set[str]) -> None:
        self._contexts = [torch.autocast(device_type=d, enabled=False) for d in sorted(device_types)]

    def __enter__(self) -> None:
        for ctx in self._contexts:
            ctx.__enter__()

    def __exit__(self, *exc: Any) -> None:
        for ctx in reversed(self._contexts):
            ctx.__exit__(*exc)
