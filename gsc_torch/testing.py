"""Test utilities in the GPyTorch ``gpytorch.test`` manner: importable by users' own tests.

* :data:`BATCH_SHAPES` / :data:`DTYPES`: the grid every core check runs over;
* :func:`assert_close` compares with dtype-aware tolerances and says what differed and where;
* :func:`random_spd` / :func:`random_mixture` build well-conditioned random problems;
"""

from __future__ import annotations

import numpy as np
import torch

from .mixture import GaussianMixture

__all__ = ["BATCH_SHAPES", "DTYPES", "TOLERANCES", "assert_close", "random_spd", "random_mixture"]

BATCH_SHAPES = [(), (3,), (2, 3)]
DTYPES = [torch.float32, torch.float64]
TOLERANCES = {torch.float32: (1e-4, 1e-5), torch.float64: (1e-9, 1e-11)}


def assert_close(actual: torch.Tensor, expected: torch.Tensor, what: str = "value", scale: float = 1.0) -> None:
    """Compare with tolerances chosen by dtype (scaled by ``scale``) and an informative message."""
    expected = torch.as_tensor(expected, dtype=actual.dtype)
    rtol, atol = TOLERANCES.get(actual.dtype, (1e-4, 1e-5))
    rtol, atol = rtol * scale, atol * scale
    if actual.shape != expected.shape:
        raise AssertionError(f"{what}: shape {tuple(actual.shape)} != expected {tuple(expected.shape)}")
    if not torch.allclose(actual, expected, rtol=rtol, atol=atol, equal_nan=False):
        err = (actual - expected).abs()
        i = int(err.argmax())
        raise AssertionError(
            f"{what} ({actual.dtype}): max abs error {float(err.max()):.3e} at flat index {i} "
            f"(actual {float(actual.flatten()[i]):.6g}, expected {float(expected.flatten()[i]):.6g}); "
            f"rtol={rtol:.0e}, atol={atol:.0e}"
        )


def random_spd(shape: tuple[int, ...], n: int, dtype: torch.dtype, scale: float = 1.0, cond: float = 10.0) -> torch.Tensor:
    """Random SPD matrices ``shape x n x n`` with eigenvalues in ``scale * [1/cond, 1]``."""
    q, _ = torch.linalg.qr(torch.randn(*shape, n, n, dtype=torch.float64))
    eig = scale * torch.exp(torch.rand(*shape, n, dtype=torch.float64) * -np.log(cond))
    m = q @ torch.diag_embed(eig) @ q.transpose(-1, -2)
    return (0.5 * (m + m.transpose(-1, -2))).to(dtype)


def random_mixture(
    batch_shape: tuple[int, ...],
    K: int,
    D: int,
    dtype: torch.dtype = torch.float64,
    blocks: int = 1,
    spread: float = 1.0,
    scale: float = 1.0,
) -> GaussianMixture:
    """A random valid mixture; ``blocks > 1`` gives a block-diagonal (trajectory-style) one."""
    logits = torch.randn(*batch_shape, K, dtype=torch.float64).to(dtype)
    loc = (spread * torch.randn(*batch_shape, K, D, dtype=torch.float64)).to(dtype)
    if blocks == 1:
        return GaussianMixture(logits, loc, covariance_matrix=random_spd((*batch_shape, K), D, dtype, scale))
    cov = random_spd((*batch_shape, K, blocks), D // blocks, dtype, scale)
    return GaussianMixture(logits, loc, block_covariance=cov)
