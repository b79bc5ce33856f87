"""Argument checks shared by the core (private)."""

from __future__ import annotations

from typing import Sequence

import torch

from .errors import InvalidMixtureError


def first_index(mask: torch.Tensor, batch_ndim: int) -> tuple[int, ...]:
    """Batch index (the leading ``batch_ndim`` coordinates) of the first True entry of ``mask``."""
    idx = torch.nonzero(mask)[0].tolist()
    return tuple(idx[:batch_ndim])


def describe(index: tuple[int, ...]) -> str:
    return f"batch element {index}" if index else "the (unbatched) problem"


def check_finite(name: str, value: torch.Tensor, batch_ndim: int) -> None:
    bad = ~torch.isfinite(value)
    if bool(bad.any()):
        raise InvalidMixtureError(f"{name} contains non-finite values (NaN or inf) at {describe(first_index(bad, batch_ndim))}")


def check_float(name: str, value: torch.Tensor) -> None:
    if not isinstance(value, torch.Tensor):
        raise InvalidMixtureError(f"{name} must be a torch.Tensor, got {type(value).__name__}")
    if not value.is_floating_point():
        raise InvalidMixtureError(f"{name} must be a floating-point tensor, got dtype {value.dtype}")


def check_same_dtype_device(names: Sequence[str], values: Sequence[torch.Tensor]) -> None:
    ref_name, ref = names[0], values[0]
    for n, v in zip(names[1:], values[1:]):
        if v.dtype != ref.dtype:
            raise InvalidMixtureError(
                f"{n} has dtype {v.dtype} but {ref_name} has dtype {ref.dtype}; cast explicitly (gsc_torch never casts silently)"
            )
        if v.device != ref.device:
            raise InvalidMixtureError(f"{n} is on {v.device} but {ref_name} is on {ref.device}")
