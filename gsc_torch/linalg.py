"""One safe Cholesky for the whole package, and the few factor-based helpers built on it.

All factorisations in gsc_torch go through :func:`psd_safe_cholesky`: it calls
``torch.linalg.cholesky_ex``, and only where that fails it adds jitter to the failing batch
members, growing tenfold per try (the GPyTorch / linear_operator scheme), warns with
:class:`~gsc_torch.errors.NumericalWarning` naming what was jittered, and raises
:class:`~gsc_torch.errors.NotPSDError` if the matrix is still not positive definite.
"""

from __future__ import annotations

import math
import warnings

import torch

from ._validation import describe, first_index
from .errors import NotPSDError, NumericalWarning

__all__ = [
    "psd_safe_cholesky",
    "cholesky_solve",
    "solve_lower",
    "solve_lower_t",
    "default_jitter",
    "block_mahalanobis",
    "block_half_log_det",
]


def default_jitter(dtype: torch.dtype) -> float:
    """Initial jitter: 1e-6 for float32 (and lower precisions), 1e-8 for float64."""
    return 1e-8 if dtype == torch.float64 else 1e-6


def _is_tracing() -> bool:
    return torch.compiler.is_compiling() or torch.jit.is_tracing()


def psd_safe_cholesky(
    matrix: torch.Tensor,
    *,
    name: str = "matrix",
    batch_ndim: int | None = None,
    jitter: float | None = None,
    max_tries: int = 3,
) -> torch.Tensor:
    """Lower Cholesky factor of a batch of symmetric PD matrices ``(... x n x n)``.

    Args:
        matrix: ``(... x n x n)`` symmetric matrices.
        name: what to call the matrix in warnings and errors (an argument name).
        batch_ndim: how many leading dimensions are the user's batch (for error messages);
            defaults to all leading dimensions.
        jitter: first jitter value (absolute, added to the diagonal); default by dtype.
        max_tries: jitter attempts, each ten times the previous one.

    Under ``torch.compile`` / ``torch.export`` no data-dependent check can run: the factor is
    returned as computed (failures surface as NaN). Validate inputs eagerly first in that case.
    """
    if matrix.shape[-1] == 2:  # traced: no check (as below), and no LAPACK call for AOTInductor to proxy
        L2 = _cholesky_2x2(matrix, check=not _is_tracing())
        if L2 is not None:
            return L2
    L, info = torch.linalg.cholesky_ex(matrix)
    if _is_tracing():
        return L
    failed = info > 0
    if not bool(failed.any()):
        return L
    nb = matrix.dim() - 2 if batch_ndim is None else batch_ndim
    jitter = default_jitter(matrix.dtype) if jitter is None else jitter
    eye = torch.eye(matrix.shape[-1], dtype=matrix.dtype, device=matrix.device)
    where = describe(first_index(failed, nb)) if failed.dim() else describe(())
    for attempt in range(max_tries):
        value = jitter * (10.0**attempt)
        shift = torch.where(failed[..., None, None], value * eye, torch.zeros_like(eye))
        L_try, info_try = torch.linalg.cholesky_ex(matrix + shift)
        still = info_try > 0
        if not bool(still.any()):
            warnings.warn(
                f"{name} was not numerically positive definite at {where} "
                f"({int(failed.sum())} matrix(es)); added jitter {value:.1e} to the diagonal",
                NumericalWarning,
                stacklevel=3,
            )
            return torch.where(failed[..., None, None], L_try, L)
    bad = describe(first_index(still, nb)) if still.dim() else describe(())
    raise NotPSDError(
        f"{name} is not positive definite at {bad}, even after adding jitter "
        f"{jitter * 10.0 ** (max_tries - 1):.1e}; check that it is a valid covariance"
    )


def _cholesky_2x2(matrix: torch.Tensor, check: bool = True) -> torch.Tensor | None:
    """Closed-form factor of ``(... x 2 x 2)`` SPD matrices (elementwise: LAPACK's per-matrix call
    overhead dominates at this size); ``None`` if any matrix is not PD, so the caller falls back to
    the jittered path with its diagnostics."""
    a, b1, b2, c = matrix.flatten(-2).unbind(-1)
    # the off-diagonal as the mean of both triangles: gradients come out symmetric, as LAPACK's do
    l11 = a.sqrt()  # NaN where a < 0, then r is NaN and the check below fails
    l21 = 0.5 * (b1 + b2) / l11
    r = c - l21 * l21
    if check and not bool((r > 0).all()):
        return None
    return torch.stack([l11, torch.zeros_like(l11), l21, r.sqrt()], -1).unflatten(-1, (2, 2))


def solve_lower(scale_tril: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """``L^{-1} rhs`` for ``scale_tril (... x n x n)`` and a vector ``rhs (... x n)`` (broadcast)."""
    if scale_tril.shape[-1] == 2:
        l11, _, l21, l22 = scale_tril.flatten(-2).unbind(-1)
        r1, r2 = rhs.unbind(-1)
        z1 = r1 / l11
        return torch.stack([z1, (r2 - l21 * z1) / l22], -1)
    return torch.linalg.solve_triangular(scale_tril, rhs.unsqueeze(-1), upper=False).squeeze(-1)


def solve_lower_t(scale_tril: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """``L^{-T} rhs`` for ``scale_tril (... x n x n)`` and a vector ``rhs (... x n)`` (broadcast)."""
    if scale_tril.shape[-1] == 2:
        l11, _, l21, l22 = scale_tril.flatten(-2).unbind(-1)
        r1, r2 = rhs.unbind(-1)
        x2 = r2 / l22
        return torch.stack([(r1 - l21 * x2) / l11, x2], -1)
    return torch.linalg.solve_triangular(scale_tril.transpose(-1, -2), rhs.unsqueeze(-1), upper=True).squeeze(-1)


def cholesky_solve(rhs: torch.Tensor, scale_tril: torch.Tensor) -> torch.Tensor:
    """``(L L^T)^{-1} rhs`` for ``rhs (... x n x k)``, ``scale_tril (... x n x n)`` (broadcast).

    Same as ``torch.cholesky_solve``; ``n = 2`` is solved in closed form (elementwise).
    """
    if scale_tril.shape[-1] != 2:
        return torch.cholesky_solve(rhs, scale_tril)
    l11, _, l21, l22 = (t.unsqueeze(-1) for t in scale_tril.flatten(-2).unbind(-1))
    r1, r2 = rhs.unbind(-2)
    y1 = r1 / l11
    x2 = (r2 - l21 * y1) / (l22 * l22)
    return torch.stack([(y1 - l21 * x2) / l11, x2], -2)


def block_mahalanobis(diff: torch.Tensor, scale_tril: torch.Tensor) -> torch.Tensor:
    """Squared Mahalanobis norm summed over independent blocks.

    Args:
        diff: ``(... x C x n)`` residuals per block.
        scale_tril: ``(... x C x n x n)`` lower Cholesky factors of the block covariances.

    Returns:
        ``(...)`` sum over blocks of ``diff_c^T (L_c L_c^T)^{-1} diff_c``.
    """
    return solve_lower(scale_tril, diff).pow(2).sum((-1, -2))


def block_half_log_det(scale_tril: torch.Tensor) -> torch.Tensor:
    """``(... x C x n x n) -> (...)``: half the log-determinant of the block-diagonal covariance."""
    n = scale_tril.shape[-1]
    if n == 1:
        return scale_tril[..., 0, 0].log().sum(-1)
    if n == 2:  # log(l11 l22): elementwise, 7x cheaper than a strided diagonal reduction
        return (scale_tril[..., 0, 0] * scale_tril[..., 1, 1]).log().sum(-1)
    return scale_tril.diagonal(dim1=-2, dim2=-1).log().sum((-1, -2))


_EXP_FLOOR_ARG = {torch.float64: -700.0, torch.float32: -80.0}
_EXP_FLOOR: dict[torch.dtype, float] = {}


def exp_shifted(d: torch.Tensor) -> torch.Tensor:
    """``exp(d)`` for ``d <= 0`` (``-inf`` allowed), the terms below ``e^-80`` (float32) or
    ``e^-700`` (float64) set to exactly zero.

    What softmax and logsumexp need after subtracting the maximum. On CPU, ATen's vectorised
    ``exp`` leaves its fast path for arguments whose result underflows (or ``-inf``): 20-100x
    slower, which is most entries of a mixture's far components. The argument is clamped at the
    floor and the floor's own value (from the same kernel) subtracted, so clamped terms are 0 and
    the others change by less than the floor. Traced programs keep the plain ``exp``.
    """
    lo = _EXP_FLOOR_ARG.get(d.dtype)
    if lo is None or _is_tracing():
        return d.exp()
    return d.clamp_min(lo).exp() - _exp_floor(d.dtype, lo)


def exp_shifted_(d: torch.Tensor) -> torch.Tensor:
    """:func:`exp_shifted` in place (eagerly; the same values): ``d`` overwritten and returned."""
    lo = _EXP_FLOOR_ARG.get(d.dtype)
    if lo is None:
        return d.exp_()
    return d.clamp_min_(lo).exp_().sub_(_exp_floor(d.dtype, lo))


def _exp_floor(dtype: torch.dtype, lo: float) -> float:
    """``e^lo`` as the vectorised kernel computes it (a lane of a 64-vector), cached per dtype."""
    floor = _EXP_FLOOR.get(dtype)
    if floor is None:
        floor = _EXP_FLOOR[dtype] = float(torch.full((64,), lo, dtype=dtype).exp()[0])
    return floor


def _small_rows(x: torch.Tensor) -> bool:
    """Whether ATen's ``log_softmax`` is the fast choice: few rows, or long ones (on CPU its
    kernel is several times slower than a few elementwise ops for many short rows)."""
    return x.numel() <= 4096 or x.shape[-1] >= 8


def logsumexp(x: torch.Tensor) -> torch.Tensor:
    """``torch.logsumexp(x, -1)`` for rows with at least one finite entry (what mixtures have),
    by whichever of two exact forms dispatches faster for the shape (ATen's own kernel is slow
    for the few entries of a mixture row)."""
    m = x.amax(-1)
    if _small_rows(x):
        return m - torch.log_softmax(x, -1).amax(-1)  # max_i (x_i - lse) = m - lse
    return exp_shifted(x - m.unsqueeze(-1)).sum(-1).log() + m


def log_softmax(x: torch.Tensor) -> torch.Tensor:
    """``torch.log_softmax(x, -1)``, written out for many short rows (see :func:`logsumexp`)."""
    if _small_rows(x):
        return torch.log_softmax(x, -1)
    m = x.amax(-1, keepdim=True)
    return x - (exp_shifted(x - m).sum(-1, keepdim=True).log() + m)


LOG_2PI = math.log(2.0 * math.pi)
