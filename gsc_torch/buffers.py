"""Reusable buffers for iterations that would otherwise allocate every intermediate afresh.

An iteration over large tensors (a mode search, an optimiser's steps) that writes each
intermediate into a new tensor asks the allocator for the same sizes again and again; on Linux,
glibc serves every request above its mmap threshold (128 KiB by default) with a fresh mapping,
whose pages fault on first touch. :class:`Workspace` hands out named buffers once and the same
memory on every later request, for ``out=`` and in-place ATen calls: the same kernels on the
same operands give the same values.
"""

from __future__ import annotations

import math

import torch

__all__ = ["Workspace"]


class Workspace:
    """Named flat buffers handed out as views of the requested shape.

    ``ws(name, shape)`` returns the same memory for the same name on every call (a smaller shape
    reuses the storage, e.g. a working set that shrinks); a larger one allocates once more. A
    caller must not hold two live values under one name.

    Example:
        >>> import torch
        >>> from gsc_torch.buffers import Workspace
        >>> ws = Workspace(torch.float64, torch.device("cpu"))
        >>> a = torch.ones(3, 4, dtype=torch.float64)
        >>> out = torch.mul(a, 2.0, out=ws("twice", (3, 4)))
        >>> out.data_ptr() == ws("twice", (3, 4)).data_ptr(), float(out.sum())
        (True, 24.0)
    """

    def __init__(self, dtype: torch.dtype, device: torch.device | str = "cpu") -> None:
        self.dtype, self.device = dtype, torch.device(device)
        self._flat: dict[tuple[str, torch.dtype], torch.Tensor] = {}
        self._views: dict[tuple[str, tuple[int, ...], torch.dtype | None], torch.Tensor] = {}

    def __call__(self, name: str, shape: tuple[int, ...], dtype: torch.dtype | None = None) -> torch.Tensor:
        v = self._views.get((name, shape, dtype))  # the common case: the shape of the last iteration
        if v is None:
            dt = self.dtype if dtype is None else dtype
            n = math.prod(shape)
            f = self._flat.get((name, dt))
            if f is None or f.numel() < n:
                f = self._flat[(name, dt)] = torch.empty(n, dtype=dt, device=self.device)
            v = self._views[(name, shape, dtype)] = f[:n].view(shape)
        return v
