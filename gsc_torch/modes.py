"""Modes of a Gaussian mixture by batched fixed-point (mean-shift) iteration.

For :math:`p(x) = \\sum_k w_k \\mathcal{N}(x \\mid \\mu_k, \\Sigma_k)` a stationary point satisfies
:math:`x = \\big(\\sum_k r_k(x) \\Sigma_k^{-1}\\big)^{-1} \\sum_k r_k(x) \\Sigma_k^{-1} \\mu_k` with
responsibilities :math:`r_k(x) \\propto w_k \\mathcal{N}(x \\mid \\mu_k, \\Sigma_k)`; iterating this map
from each component mean is the Gaussian mean-shift of Carreira-Perpiñán (2000), which climbs the
density without step sizes. The paper (Sec. VI) notes the arg max of the joint needs "gradient or
EM" methods when modes are close; this module is that step, batched and block-structured.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from .linalg import block_half_log_det, block_mahalanobis, cholesky_solve
from .mixture import GaussianMixture

__all__ = ["ModeSearchResult", "find_modes"]


class ModeSearchResult(NamedTuple):
    """``modes (... x S x D)``, their mixture ``log_prob (... x S)``, and ``iterations`` (int)."""

    modes: torch.Tensor
    log_prob: torch.Tensor
    iterations: int


def find_modes(
    mixture: GaussianMixture,
    starts: torch.Tensor | None = None,
    *,
    max_iter: int = 100,
    tol: float | None = None,
) -> ModeSearchResult:
    """Climb to local maxima of ``mixture`` from ``starts``.

    Args:
        mixture: ``(... x K x D)`` mixture.
        starts: ``(... x S x D)`` initial points; defaults to the component means (``S = K``).
        max_iter: iteration cap.
        tol: stop when every point moves less than ``tol * (1 + |x|)``; default 1e-5 (float32) or
            1e-9 (float64).

    Returns:
        :class:`ModeSearchResult`. Differentiable (the iterations are unrolled).
    """
    if tol is None:
        tol = 1e-9 if mixture.dtype == torch.float64 else 1e-5
    C, D = mixture.num_blocks, mixture.event_size
    n = D // C
    mu = mixture.loc_blocks
    tril = mixture.block_scale_tril
    log_w = mixture.log_weights
    prec = torch.cholesky_inverse(tril)
    prec_mu = (prec @ mu.unsqueeze(-1)).squeeze(-1)
    x = mu if starts is None else starts.reshape(*starts.shape[:-1], C, n)
    batch, K = mu.shape[:-3], mu.shape[-3]
    S = x.shape[-3]
    P = batch.numel()
    # Work on a flat active set: only points that still move are updated (each point's iterates
    # are independent of what else is batched, and converged points cost nothing).
    flat = x.expand(*batch, S, C, n).reshape(P * S, C, n)
    mu_f, tril_f = mu.reshape(P, K, C, n), tril.reshape(P, K, C, n, n)
    lw_f, hl_f = log_w.reshape(P, K), block_half_log_det(tril).reshape(P, K)
    prec_f, prec_mu_f = prec.reshape(P, K, C, n, n), prec_mu.reshape(P, K, C, n)
    owner = torch.arange(P, device=mu.device).repeat_interleave(S)
    active = torch.arange(P * S, device=mu.device)
    it = 0
    for it in range(1, max_iter + 1):
        pts, o = flat[active], owner[active]
        # log w_k + log N(x | mu_k, Sigma_k) up to the shared constant (softmax drops it)
        lp = lw_f[o] - hl_f[o] - 0.5 * block_mahalanobis(pts.unsqueeze(-3) - mu_f[o], tril_f[o])  # A K
        r = torch.softmax(lp, dim=-1)  # A K
        A = torch.einsum("ak,akcij->acij", r, prec_f[o])
        b = torch.einsum("ak,akci->aci", r, prec_mu_f[o])
        LA, _ = torch.linalg.cholesky_ex(A)
        new = cholesky_solve(b.unsqueeze(-1), LA).squeeze(-1)
        step = (new - pts).detach().abs().amax((-1, -2))
        flat = flat.index_copy(0, active, new)
        active = active[step > tol * (1.0 + new.detach().abs().amax((-1, -2)))]
        if active.numel() == 0:
            break
    x = flat.reshape(*batch, S, D)
    log_prob = mixture.log_prob(x.movedim(-2, 0)).movedim(0, -1)  # ... S
    return ModeSearchResult(x, log_prob, it)
