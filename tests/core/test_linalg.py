"""The one safe Cholesky and its closed-form 2 x 2 path, against LAPACK."""

from __future__ import annotations

import pytest
import torch

from gsc_torch import NotPSDError, NumericalWarning, psd_safe_cholesky
from gsc_torch.linalg import cholesky_solve
from gsc_torch.testing import assert_close, random_spd


@pytest.mark.parametrize("n", [2, 3])
def test_factor_and_solve_match_lapack(batch_shape, dtype, n):
    A = random_spd((*batch_shape, 4), n, dtype, cond=100.0)
    L = psd_safe_cholesky(A)
    assert_close(L, torch.linalg.cholesky(A), "factor vs torch.linalg.cholesky", scale=100)
    rhs = torch.randn(*batch_shape, 4, n, 3, dtype=dtype)
    assert_close(cholesky_solve(rhs, L), torch.linalg.solve(A, rhs), "solve vs torch.linalg.solve", scale=1000)


def test_closed_form_gradients_match_lapack():
    A0 = random_spd((5,), 2, torch.float64)
    rhs = torch.randn(5, 2, 2, dtype=torch.float64)

    def f(A, use_closed_form):
        L = psd_safe_cholesky(A) if use_closed_form else torch.linalg.cholesky(A)
        x = cholesky_solve(rhs, L) if use_closed_form else torch.cholesky_solve(rhs, L)
        return x.sin().sum() + L.diagonal(dim1=-2, dim2=-1).log().sum()

    A1, A2 = A0.clone().requires_grad_(), A0.clone().requires_grad_()
    (g1,) = torch.autograd.grad(f(A1, True), [A1])
    (g2,) = torch.autograd.grad(f(A2, False), [A2])
    assert_close(g1, g2, "gradient closed form vs LAPACK")


def test_2x2_failures_fall_back_to_jitter_or_error():
    singular = torch.tensor([[[1.0, 1.0], [1.0, 1.0]], [[2.0, 0.0], [0.0, 2.0]]], dtype=torch.float64)
    with pytest.warns(NumericalWarning, match=r"batch element \(0,\)"):
        L = psd_safe_cholesky(singular, name="S")
    assert torch.isfinite(L).all()
    indefinite = torch.tensor([[[2.0, 0.0], [0.0, 2.0]], [[1.0, 2.0], [2.0, 1.0]]])
    with pytest.raises(NotPSDError, match=r"S is not positive definite at batch element \(1,\)"):
        psd_safe_cholesky(indefinite, name="S")


@pytest.mark.parametrize("n", [2, 3])
def test_triangular_solves_and_log_det_match_lapack(dtype, n):
    from gsc_torch.linalg import block_half_log_det, solve_lower, solve_lower_t

    A = random_spd((5, 2), n, dtype, cond=50.0)  # 5 problems x 2 blocks
    L = psd_safe_cholesky(A)
    b = torch.randn(5, 2, n, dtype=dtype)
    ref_lower = torch.linalg.solve_triangular(L, b.unsqueeze(-1), upper=False).squeeze(-1)
    ref_upper = torch.linalg.solve_triangular(L.mT, b.unsqueeze(-1), upper=True).squeeze(-1)
    assert_close(solve_lower(L, b), ref_lower, "L^-1 b", scale=100)
    assert_close(solve_lower_t(L, b), ref_upper, "L^-T b", scale=100)
    assert_close(block_half_log_det(L), 0.5 * torch.logdet(A).sum(-1), "half log det of the blocks", scale=100)


@pytest.mark.parametrize("shape", [(3, 4), (2000, 4), (600, 16)], ids=["few", "many-short", "many-long"])
def test_logsumexp_and_log_softmax_match_aten(shape):
    """Both dispatch branches (ATen log_softmax / written out), with -inf (padded) entries."""
    from gsc_torch.linalg import log_softmax, logsumexp

    x = torch.randn(*shape, dtype=torch.float64)
    x[::3, 1] = float("-inf")
    assert_close(logsumexp(x), torch.logsumexp(x, -1), "logsumexp")
    got, want = log_softmax(x), torch.log_softmax(x, -1)
    assert torch.equal(torch.isinf(got), torch.isinf(want))
    fin = torch.isfinite(want)
    assert_close(got[fin], want[fin], "log_softmax")
