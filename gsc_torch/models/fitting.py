"""Fitting shared by the human and the robot model: one optimiser loop, one scatter-matrix likelihood.

* :func:`minimize`: full-batch L-BFGS (strong Wolfe line search) on a scalar loss of some
  parameters; every model in :mod:`gsc_torch.models` fits through it
  (:func:`~gsc_torch.models.human.fitting.fit_base_noise`,
  :func:`~gsc_torch.models.human.fitting.fit_human_model`,
  :meth:`~gsc_torch.models.human_kalman.KalmanFilterCV.fit`,
  :meth:`~gsc_torch.models.robot.RobotIntentModel.fit_kernel`).
* :func:`scatter_nll`: the exact negative log marginal likelihood of ``count`` zero-mean series
  that share one covariance, from their scatter matrix alone (the cost does not grow with the
  number of series).
"""

from __future__ import annotations

from typing import Callable, Sequence

import torch

from ..linalg import LOG_2PI

__all__ = ["minimize", "scatter_nll"]


def minimize(
    loss_fn: Callable[[], torch.Tensor],
    params: Sequence[torch.Tensor],
    *,
    max_iter: int = 100,
    steps: int = 1,
) -> list[float]:
    """Minimise ``loss_fn()`` over ``params`` by full-batch L-BFGS (``lr=1``, strong Wolfe).

    Args:
        loss_fn: returns the scalar loss of the current parameter values (differentiable).
        params: the tensors to optimise (``requires_grad`` is set on them for the duration and
            restored afterwards).
        max_iter: L-BFGS iterations per step.
        steps: optimiser steps (each one a fresh call of ``LBFGS.step``, history kept).

    Returns:
        the loss at every evaluation, in order.
    """
    params = list(params)
    was = [p.requires_grad for p in params]
    for p in params:
        p.requires_grad_(True)
    opt = torch.optim.LBFGS(params, lr=1.0, max_iter=max_iter, line_search_fn="strong_wolfe")
    losses: list[float] = []

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss = loss_fn()
        loss.backward()
        losses.append(float(loss.detach()))
        return loss

    try:
        for _ in range(steps):
            opt.step(closure)
    finally:
        for p, w in zip(params, was):
            p.requires_grad_(w)
    return losses


def scatter_nll(cov: torch.Tensor, scatter: torch.Tensor, count: float | torch.Tensor) -> torch.Tensor:
    r"""``-sum_s log N(y_s | 0, cov)`` of ``count`` series ``y_s`` of length ``n`` from ``S = sum_s y_s y_s^T``.

    .. math:: \tfrac12 \left(\mathrm{tr}(K^{-1} S) + N \log\det K + N n \log 2\pi\right)

    Args:
        cov: ``(... x n x n)`` the shared covariance ``K`` (positive definite).
        scatter: ``(... x n x n)`` the scatter matrix ``S``.
        count: ``N``, the number of series.
    """
    L = torch.linalg.cholesky(cov)
    n = cov.shape[-1]
    Linv_S = torch.linalg.solve_triangular(L, scatter, upper=False)
    quad = torch.linalg.solve_triangular(L, Linv_S.transpose(-1, -2), upper=False).diagonal(dim1=-2, dim2=-1).sum(-1)
    half_logdet = L.diagonal(dim1=-2, dim2=-1).log().sum(-1)
    return 0.5 * quad + count * (half_logdet + 0.5 * n * LOG_2PI)
