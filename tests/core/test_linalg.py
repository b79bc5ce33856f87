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
        return (x.sin().sum() + L.diagonal(dim1=-2, dim2=-1).log().sum())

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
