"""Modes of a Gaussian mixture by batched fixed-point (mean-shift) iteration.

For :math:`p(x) = \\sum_k w_k \\mathcal{N}(x \\mid \\mu_k, \\Sigma_k)` a stationary point satisfies
:math:`x = \\big(\\sum_k r_k(x) \\Sigma_k^{-1}\\big)^{-1} \\sum_k r_k(x) \\Sigma_k^{-1} \\mu_k` with
responsibilities :math:`r_k(x) \\propto w_k \\mathcal{N}(x \\mid \\mu_k, \\Sigma_k)`; iterating this map
from each component mean is the Gaussian mean-shift of Carreira-Perpiñán (2000), which climbs the
density without step sizes. The paper (Sec. VI) notes the arg max of the joint needs "gradient or
EM" methods when modes are close; this module is that step, batched and block-structured.

Numerics. The map is evaluated in residual form, :math:`x \\leftarrow x + A^{-1} \\sum_k r_k
\\Sigma_k^{-1}(\\mu_k - x)` with :math:`A = \\sum_k r_k \\Sigma_k^{-1}`, and relative to a per-problem
origin (the mean of the mixture's heaviest component), so the fixed point is as exact as the
residuals are: float32 finds the same modes at 10 km or at a UTM northing as at the origin.

Tracing. Eagerly, only points that still move are updated (an active set) and the loop ends when
none moves. Under ``torch.compile`` / ``torch.export`` the same iteration runs as a
``while_loop`` over all points with a convergence mask (a converged point is frozen, exactly as
the active set drops it), so the default arbiter compiles with ``fullgraph=True``, exports and
packages with AOTInductor, giving the eager result.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from .linalg import LOG_2PI, _is_tracing, block_half_log_det, cholesky_solve
from .mixture import GaussianMixture

__all__ = ["ModeSearchResult", "find_modes"]


class ModeSearchResult(NamedTuple):
    """Result of :func:`find_modes`.

    Attributes:
        modes: ``(... x S x D)`` the local maxima reached from each start.
        log_prob: ``(... x S)`` the mixture's log density there.
        iterations: the number of iterations run (the most any point needed; ``max_iter`` under
            tracing, where the count is data-dependent).
        point_iterations: ``(... x S)`` int64, iterations each point took until it stopped moving
            (``max_iter`` if it never did).
    """

    modes: torch.Tensor
    log_prob: torch.Tensor
    iterations: int
    point_iterations: torch.Tensor | None = None


def local_origin(logits: torch.Tensor, loc: torch.Tensor) -> torch.Tensor:
    """``(... x K), (... x K x D) -> (... x D)``: the mean of the heaviest component.

    A per-problem origin for translation-invariant arithmetic (never a padded component).
    """
    best = logits.argmax(-1)
    return loc.gather(-2, best[..., None, None].expand(*best.shape, 1, loc.shape[-1])).squeeze(-2)


def _precisions(tril: torch.Tensor) -> torch.Tensor:
    """``(... x n x n)`` lower factors -> the inverse matrices ``(L L^T)^{-1}``."""
    if tril.shape[-1] == 2:
        l11, l21, l22 = tril[..., 0, 0], tril[..., 1, 0], tril[..., 1, 1]
        i11, i22 = 1.0 / l11, 1.0 / l22
        i21 = -l21 * i11 * i22  # L^{-1} = [[i11, 0], [i21, i22]], P = L^{-T} L^{-1}
        p11, p12, p22 = i11 * i11 + i21 * i21, i21 * i22, i22 * i22
        return torch.stack([p11, p12, p12, p22], -1).unflatten(-1, (2, 2))
    return torch.cholesky_inverse(tril)


def _solve_spd(A: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """``A^{-1} g`` for SPD ``A (... x n x n)``, ``g (... x n)``; ``n = 2`` in closed form."""
    if A.shape[-1] == 2:
        a, b, c = A[..., 0, 0], A[..., 0, 1], A[..., 1, 1]
        g1, g2 = g[..., 0], g[..., 1]
        det = a * c - b * b
        return torch.stack([c * g1 - b * g2, a * g2 - b * g1], -1) / det.unsqueeze(-1)
    L, _ = torch.linalg.cholesky_ex(A)
    return cholesky_solve(g.unsqueeze(-1), L).squeeze(-1)


def _step(x: torch.Tensor, mu: torch.Tensor, prec: torch.Tensor, lw: torch.Tensor) -> torch.Tensor:
    """One mean-shift step for points ``x (... x S x C x n)``.

    ``mu (... x K x C x n)`` component means, ``prec (... x K x C x n x n)`` their precisions,
    ``lw (... x K)`` log weights minus half log-determinants. Returns the new points.
    """
    diff = mu.unsqueeze(-4) - x.unsqueeze(-3)  # ... S K C n
    pd = (prec.unsqueeze(-5) @ diff.unsqueeze(-1)).squeeze(-1)  # ... S K C n: Σ_k^{-1}(μ_k - x)
    lp = lw.unsqueeze(-2) - 0.5 * (diff * pd).sum((-1, -2))  # ... S K
    r = torch.softmax(lp, dim=-1)
    A = torch.einsum("...sk,...kcij->...scij", r, prec)
    g = torch.einsum("...sk,...skci->...sci", r, pd)
    return x + _solve_spd(A, g)


def _log_prob(x: torch.Tensor, mu: torch.Tensor, prec: torch.Tensor, lw: torch.Tensor) -> torch.Tensor:
    """``(... x S)`` the mixture's log density at ``x (... x S x C x n)`` (arguments as :func:`_step`)."""
    diff = mu.unsqueeze(-4) - x.unsqueeze(-3)  # ... S K C n
    maha = (diff * (prec.unsqueeze(-5) @ diff.unsqueeze(-1)).squeeze(-1)).sum((-1, -2))
    D = x.shape[-1] * x.shape[-2]
    return torch.logsumexp(lw.unsqueeze(-2) - 0.5 * maha, dim=-1) - 0.5 * D * LOG_2PI


def _moving(new: torch.Tensor, old: torch.Tensor, tol: float) -> torch.Tensor:
    """``(... x S)`` bool: the point moved more than ``tol * (1 + |x|)`` (max norm, local frame)."""
    d_new = new.detach()
    step = (d_new - old.detach()).abs().amax((-1, -2))
    return step > tol * (1.0 + d_new.abs().amax((-1, -2)))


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
        tol: stop a point when it moves less than ``tol * (1 + |x - origin|)`` (max norms, relative
            to the per-problem origin of :func:`local_origin`); default 1e-5 (float32) or 1e-9
            (float64).

    Returns:
        :class:`ModeSearchResult`. Differentiable eagerly (the iterations are unrolled); under
        tracing the loop is a ``while_loop`` (inference only).
    """
    origin = local_origin(mixture.logits, mixture.loc)
    local = GaussianMixture._raw(mixture.logits, mixture.loc - origin.unsqueeze(-2), mixture._cov, mixture._tril)
    x0 = None if starts is None else starts - origin.unsqueeze(-2)
    modes, log_prob, it, counts = _mode_search(local, x0, max_iter=max_iter, tol=tol)
    return ModeSearchResult(modes + origin.unsqueeze(-2), log_prob, it, counts)


def _mode_search(
    mixture: GaussianMixture,
    starts: torch.Tensor | None,
    *,
    max_iter: int,
    tol: float | None,
    masked: bool | None = None,
) -> tuple[torch.Tensor, torch.Tensor, int, torch.Tensor]:
    """:func:`find_modes` in the mixture's own frame (the caller has translated it).

    ``masked``: run every point for every iteration with a convergence mask (the traced path;
    default under tracing, or eagerly for small problems) instead of the active set.
    """
    if tol is None:
        tol = 1e-9 if mixture.dtype == torch.float64 else 1e-5
    C, D = mixture.num_blocks, mixture.event_size
    n = D // C
    mu = mixture.loc_blocks
    tril = mixture.block_scale_tril
    prec = _precisions(tril)
    lw = mixture.log_weights - block_half_log_det(tril)
    batch = mu.shape[:-3]
    x = mu if starts is None else starts.reshape(*starts.shape[:-1], C, n).expand(*batch, -1, C, n)
    S = x.shape[-3]
    traced = _is_tracing()
    if masked is None:
        masked = traced or batch.numel() * S <= 64
    if traced:
        x, counts = _masked_while(x, mu, prec, lw, max_iter, tol)
        it = max_iter
    elif masked:
        x, counts, it = _masked_loop(x, mu, prec, lw, max_iter, tol)
    else:
        x, counts, it = _active_set(x, mu, prec, lw, max_iter, tol)
    modes = x.reshape(*batch, S, D)
    log_prob = _log_prob(x, mu, prec, lw)
    return modes, log_prob, it, counts


def _masked_loop(
    x: torch.Tensor, mu: torch.Tensor, prec: torch.Tensor, lw: torch.Tensor, max_iter: int, tol: float
) -> tuple[torch.Tensor, torch.Tensor, int]:
    active = torch.ones(x.shape[:-2], dtype=torch.bool, device=x.device)
    counts = torch.zeros(x.shape[:-2], dtype=torch.int64, device=x.device)
    it = 0
    for it in range(1, max_iter + 1):
        new = _step(x, mu, prec, lw)
        counts = counts + active
        moved = _moving(new, x, tol)
        x = torch.where(active[..., None, None], new, x)
        active = active & moved
        if not bool(active.any()):
            break
    return x, counts, it


def _masked_while(
    x: torch.Tensor, mu: torch.Tensor, prec: torch.Tensor, lw: torch.Tensor, max_iter: int, tol: float
) -> tuple[torch.Tensor, torch.Tensor]:
    from torch._higher_order_ops import while_loop

    # fresh buffers: AOTInductor mishandles views of intermediates captured by the loop body
    mu, prec, lw = mu.clone(), prec.clone(), lw.clone()
    active = torch.ones(x.shape[:-2], dtype=torch.bool, device=x.device)
    counts = torch.zeros(x.shape[:-2], dtype=torch.int64, device=x.device)
    i0 = torch.zeros((), dtype=torch.int64, device=x.device)

    def cond(i: torch.Tensor, x: torch.Tensor, active: torch.Tensor, counts: torch.Tensor) -> torch.Tensor:
        return (i < max_iter) & active.any()

    def body(
        i: torch.Tensor, x: torch.Tensor, active: torch.Tensor, counts: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        new = _step(x, mu, prec, lw)
        moved = _moving(new, x, tol)
        return i + 1, torch.where(active[..., None, None], new, x), active & moved, counts + active

    _, x, _, counts = while_loop(cond, body, (i0, x.clone(), active, counts))
    return x, counts


def _active_set(
    x: torch.Tensor, mu: torch.Tensor, prec: torch.Tensor, lw: torch.Tensor, max_iter: int, tol: float
) -> tuple[torch.Tensor, torch.Tensor, int]:
    # Work on a flat active set: only points that still move are updated (each point's iterates
    # are independent of what else is batched, and converged points cost nothing).
    batch, K, C, n = mu.shape[:-3], mu.shape[-3], mu.shape[-2], mu.shape[-1]
    S = x.shape[-3]
    P = batch.numel()
    flat = x.reshape(P * S, 1, C, n)
    mu_f, prec_f, lw_f = mu.reshape(P, K, C, n), prec.reshape(P, K, C, n, n), lw.reshape(P, K)
    owner = torch.arange(P, device=mu.device).repeat_interleave(S)
    active = torch.arange(P * S, device=mu.device)
    counts = torch.zeros(P * S, dtype=torch.int64, device=mu.device)
    it = 0
    for it in range(1, max_iter + 1):
        pts, o = flat[active], owner[active]
        new = _step(pts, mu_f[o], prec_f[o], lw_f[o])
        counts = counts.index_add(0, active, torch.ones_like(active))
        flat = flat.index_copy(0, active, new)
        active = active[_moving(new, pts, tol).squeeze(-1)]
        if active.numel() == 0:
            break
    return flat.reshape(*batch, S, C, n), counts.reshape(*batch, S), it
